//! The one coordinate convention (model.md "Coordinates").
//!
//! Every attention point is `(x, y)` in `[0, 1]²`: `x = column / (W − 1)`,
//! `y = row / (H − 1)` of the map it was read from. In fixed point the
//! coordinates are Q15 (`i16`, 32767 ≙ 1.0). Trainer, runtime and plots all
//! use these helpers.

/// Q15 coordinate of grid index `i` on an axis of `n` cells: `round(i/(n−1)·32767)`.
pub const fn pos_q15(i: usize, n: usize) -> i16 {
    if n <= 1 {
        return 0;
    }
    let num = (i as u32) * 32767;
    let den = (n - 1) as u32;
    ((num + den / 2) / den) as i16
}

/// f32 coordinate of grid index `i` on an axis of `n` cells.
pub fn pos_f32(i: usize, n: usize) -> f32 {
    if n <= 1 {
        0.0
    } else {
        i as f32 / (n - 1) as f32
    }
}

/// The Q15 coordinate of 1.0 (the coordinates' own scale: 32767, not 2^15).
pub const COORD_ONE: i16 = 32767;

/// A Q15 coordinate in the `[0, 1]` convention (host side: the step never converts).
pub fn q15_to_unit(q: i16) -> f32 {
    q as f32 / COORD_ONE as f32
}

/// [`q15_to_unit`] in f64 (the quantizer's measurements).
pub fn q15_to_unit_f64(q: i16) -> f64 {
    q as f64 / COORD_ONE as f64
}

/// Image pixels per unit of the `[0, 1]` convention: 62 = the distance between the
/// first and last feature cells' centres in a 64-pixel image (see [`feat_to_image_px`]).
pub const IMAGE_PX_PER_UNIT: f32 = 62.0;

/// Map a point read from the 32×32 feature map to 64×64 image pixels.
///
/// Feature column `c` covers image columns `2c` and `2c+1`, so the centre of
/// the feature cell at normalised `x` is image column `62·x + 0.5`.
pub fn feat_to_image_px(x: f32) -> f32 {
    IMAGE_PX_PER_UNIT * x + 0.5
}

/// The same point in Foxglove's pixel convention (origin at the top-left corner of
/// the first pixel, so a pixel's centre is at `k + 0.5`).
pub fn feat_to_foxglove_px(x: f32) -> f32 {
    feat_to_image_px(x) + 0.5
}

/// Inverse of [`feat_to_image_px`]: a pixel position to the `[0,1]` convention.
pub fn image_px_to_feat(px: f32) -> f32 {
    (px - 0.5) / IMAGE_PX_PER_UNIT
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_of_the_axis_are_zero_and_one() {
        assert_eq!(pos_q15(0, 32), 0);
        assert_eq!(pos_q15(31, 32), 32767);
        assert_eq!(pos_f32(31, 32), 1.0);
    }

    #[test]
    fn feature_cell_centres_map_to_pixel_pairs() {
        // Cell 0 covers pixels 0,1 → centre 0.5; cell 31 covers 62,63 → 62.5.
        assert!((feat_to_image_px(0.0) - 0.5).abs() < 1e-6);
        assert!((feat_to_image_px(1.0) - 62.5).abs() < 1e-6);
        assert!((image_px_to_feat(feat_to_image_px(0.3)) - 0.3).abs() < 1e-6);
    }
}
