//! f32 spatial softmax and soft-argmax, the float twin of
//! [`crate::kernels::spatial_softmax_s16`]. Same layouts: input HWC, maps CHW,
//! points `[x, y]` in the `[0,1]` convention of [`crate::coords::pos_f32`].

use super::softmax::exp_f32;
use crate::coords::pos_f32;
use crate::kernels::spatial_softmax_s16::MapShape;

/// Softmax over one `h × w` map of logits `logit(i)` (row-major `i`), already
/// divided by the temperature; writes the map and returns `[x, y]`.
pub fn softmax_map_f32(
    h: usize,
    w: usize,
    logit: impl Fn(usize) -> f32,
    map: &mut [f32],
) -> [f32; 2] {
    let n = h * w;
    debug_assert!(map.len() >= n);
    let max = (0..n).map(&logit).fold(f32::NEG_INFINITY, f32::max);
    let (mut s, mut sx, mut sy) = (0.0f32, 0.0f32, 0.0f32);
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            let e = exp_f32(logit(i) - max);
            map[i] = e;
            s += e;
            sx += e * pos_f32(col, w);
            sy += e * pos_f32(row, h);
        }
    }
    if s.is_nan() || s <= 0.0 {
        return [0.0; 2];
    }
    let inv = 1.0 / s;
    for m in map[..n].iter_mut() {
        *m *= inv;
    }
    [sx * inv, sy * inv]
}

/// Spatial softmax of an f32 HWC map (`h × w × c`) at temperature `tau`:
/// maps `c·h·w` (CHW) and one `[x, y]` per channel.
pub fn spatial_softmax_f32(
    input: &[f32],
    shape: MapShape,
    tau: f32,
    maps: &mut [f32],
    points: &mut [[f32; 2]],
) {
    let MapShape { h, w, c } = shape;
    let n = h * w;
    debug_assert!(input.len() >= n * c && maps.len() >= n * c && points.len() >= c);
    let inv_tau = 1.0 / tau;
    for (ch, (map, pt)) in maps.chunks_exact_mut(n).zip(points.iter_mut()).enumerate() {
        // Divide the difference-friendly way: x/τ per element (max is taken after).
        *pt = softmax_map_f32(h, w, |i| input[i * c + ch] * inv_tau, map);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::spatial_softmax_s16::tests::make_map;
    use crate::kernels::spatial_softmax_s16::{spatial_requant, spatial_softmax_s16, PointQ15};
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    #[test]
    fn fixed_spatial_softmax_matches_f32_points_within_5e_5_and_maps_within_0_6_lsb() {
        let mut rng = SmallRng::seed_from_u64(61);
        let (h, w, c) = (32, 32, 4);
        let n = h * w;
        let (mut wp, mut wm) = (0.0f32, 0.0f32);
        for &tau in &[1e-4f32, 1e-3, 1e-2, 0.1, 1.0] {
            for kind in 0..3u8 {
                let f = make_map(&mut rng, h, w, c, kind);
                let (zp, s_in) = (rng.gen_range(-30..30), 0.02f32);
                let rq = spatial_requant(s_in as f64, tau as f64).unwrap();
                let mut exps = std::vec![0u32; n];
                let mut maps = std::vec![0i16; n * c];
                let mut pts = std::vec![PointQ15::default(); c];
                spatial_softmax_s16(&f, MapShape { h, w, c }, rq, &mut exps, &mut maps, &mut pts)
                    .unwrap();
                // The same map dequantized (with its zero point) in f32.
                let ff: Vec<f32> = f.iter().map(|&q| (q as i32 - zp) as f32 * s_in).collect();
                let mut fmaps = std::vec![0.0f32; n * c];
                let mut fpts = std::vec![[0.0f32; 2]; c];
                spatial_softmax_f32(&ff, MapShape { h, w, c }, tau, &mut fmaps, &mut fpts);
                for ch in 0..c {
                    wp = wp.max((pts[ch].x as f32 / 32767.0 - fpts[ch][0]).abs());
                    wp = wp.max((pts[ch].y as f32 / 32767.0 - fpts[ch][1]).abs());
                }
                for (&q, &p) in maps.iter().zip(&fmaps) {
                    wm = wm.max((q as f32 - (p * 32768.0).min(32767.0)).abs());
                }
            }
        }
        std::eprintln!("spatial softmax fixed vs f32: points {wp:e}, maps {wm} LSB");
        assert!(wp <= 5e-5, "points {wp:e}");
        assert!(wm <= 0.6, "maps {wm} LSB");
    }

    #[test]
    fn f32_soft_argmax_of_a_single_peak_is_its_position() {
        let (h, w) = (4, 8);
        let mut f = std::vec![0.0f32; h * w];
        f[2 * w + 5] = 1.0;
        let mut maps = std::vec![0.0f32; h * w];
        let mut pts = [[0.0f32; 2]];
        spatial_softmax_f32(&f, MapShape { h, w, c: 1 }, 1e-3, &mut maps, &mut pts);
        assert_eq!(pts[0], [pos_f32(5, w), pos_f32(2, h)]);
    }
}
