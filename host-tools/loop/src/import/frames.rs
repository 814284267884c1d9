//! Stored camera frames to the model's frame: 64×64 RGB, row 0 = top.
//!
//! robomimic's datasets keep `agentview_image` at the resolution they were rendered at
//! (84×84 in its published sets), and in robosuite's default image convention, "opengl":
//! the bottom row first. Which rows come first is not recorded in the file, so the
//! importer renders one replayed state with the plant's camera and keeps the orientation
//! that matches it ([`orientation`]).
use a3rnn_runtime::config::cap;

/// Side of the model's frame, pixels.
pub const SIDE: usize = cap::IMG;

/// How far a stored frame may differ from the plant's render of the same state (mean
/// absolute difference per channel, 0–255) and still be that camera. Other render settings
/// (MSAA, shadows, another resolution resized) differ by a few levels; a frame upside down
/// or from another camera by tens.
pub const SAME_CAMERA_MAD: f64 = 20.0;

/// Area-average resize of an RGB `w×h` frame to `SIDE×SIDE` (each output pixel the mean of
/// the source area it covers, as OpenCV's `INTER_AREA`: no aliasing when shrinking), rows
/// reversed when `flip`. A frame already `SIDE×SIDE` and not flipped comes back unchanged.
pub fn to_model_frame(src: &[u8], w: usize, h: usize, flip: bool) -> Vec<u8> {
    assert_eq!(src.len(), w * h * 3, "frame bytes");
    let mut out = vec![0u8; SIDE * SIDE * 3];
    let (sx, sy) = (w as f64 / SIDE as f64, h as f64 / SIDE as f64);
    for oy in 0..SIDE {
        let (y0, y1) = (oy as f64 * sy, (oy + 1) as f64 * sy);
        for ox in 0..SIDE {
            let (x0, x1) = (ox as f64 * sx, (ox + 1) as f64 * sx);
            let mut acc = [0f64; 3];
            let mut area = 0f64;
            let mut y = y0.floor() as usize;
            while (y as f64) < y1 && y < h {
                let wy = (y1.min(y as f64 + 1.0) - y0.max(y as f64)).max(0.0);
                let mut x = x0.floor() as usize;
                while (x as f64) < x1 && x < w {
                    let wx = (x1.min(x as f64 + 1.0) - x0.max(x as f64)).max(0.0);
                    let a = wx * wy;
                    let row = if flip { h - 1 - y } else { y };
                    let p = &src[(row * w + x) * 3..][..3];
                    for c in 0..3 {
                        acc[c] += a * p[c] as f64;
                    }
                    area += a;
                    x += 1;
                }
                y += 1;
            }
            for c in 0..3 {
                out[(oy * SIDE + ox) * 3 + c] = (acc[c] / area).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// Mean absolute difference of two frames of equal size, per channel value.
pub fn mad(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let s: u64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (x as i32 - y as i32).unsigned_abs() as u64)
        .sum();
    s as f64 / a.len().max(1) as f64
}

/// Whether a stored frame must be flipped to match `rendered` (the plant's frame of the
/// same state), with both differences `(as stored, flipped)`; `Err` with the reason when
/// neither orientation is the plant's camera.
pub fn orientation(
    stored: &[u8],
    w: usize,
    h: usize,
    rendered: &[u8],
) -> Result<(bool, f64, f64), String> {
    let as_is = mad(&to_model_frame(stored, w, h, false), rendered);
    let flipped = mad(&to_model_frame(stored, w, h, true), rendered);
    let best = as_is.min(flipped);
    if best > SAME_CAMERA_MAD {
        return Err(format!(
            "its stored agentview frames do not show the plant's agentview camera: the first \
             differs from the plant's render of the same state by {as_is:.1} levels as stored \
             and {flipped:.1} flipped (at most {SAME_CAMERA_MAD} is the same camera); \
             import it without observations (states only) to render them"
        ));
    }
    Ok((flipped < as_is, as_is, flipped))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: usize, h: usize) -> Vec<u8> {
        let mut v = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                v.extend_from_slice(&[(x * 255 / (w - 1)) as u8, (y * 255 / (h - 1)) as u8, 77]);
            }
        }
        v
    }

    #[test]
    fn a_model_sized_frame_is_unchanged_and_flipping_reverses_its_rows() {
        let f = gradient(SIDE, SIDE);
        assert_eq!(to_model_frame(&f, SIDE, SIDE, false), f);
        let flipped = to_model_frame(&f, SIDE, SIDE, true);
        assert_eq!(&flipped[..SIDE * 3], &f[(SIDE - 1) * SIDE * 3..]);
        assert_eq!(to_model_frame(&flipped, SIDE, SIDE, true), f);
    }

    #[test]
    fn an_84_px_frame_shrinks_by_area_keeping_flat_colours_and_gradients() {
        let flat: Vec<u8> = [10u8, 200, 33].repeat(84 * 84);
        assert_eq!(
            to_model_frame(&flat, 84, 84, false),
            [10u8, 200, 33].repeat(SIDE * SIDE)
        );
        // A gradient stays a gradient: each output within a level of the exact area mean.
        let g = to_model_frame(&gradient(84, 84), 84, 84, false);
        let small = gradient(SIDE, SIDE);
        assert!(mad(&g, &small) < 2.0, "{}", mad(&g, &small));
        assert_eq!(
            g[0], 1,
            "the first output averages the first 1.3125 source columns"
        );
    }

    #[test]
    fn the_orientation_is_the_one_matching_the_render_and_another_camera_is_refused() {
        let rendered = gradient(SIDE, SIDE);
        let upside_down = to_model_frame(&rendered, SIDE, SIDE, true);
        let (flip, as_is, flipped) = orientation(&upside_down, SIDE, SIDE, &rendered).unwrap();
        assert!(flip && flipped == 0.0 && as_is > SAME_CAMERA_MAD);
        assert!(!orientation(&rendered, SIDE, SIDE, &rendered).unwrap().0);
        let other: Vec<u8> = rendered.iter().map(|v| 255 - v).collect();
        let err = orientation(&other, SIDE, SIDE, &rendered).unwrap_err();
        assert!(
            err.contains("do not show the plant's agentview camera"),
            "{err}"
        );
    }
}
