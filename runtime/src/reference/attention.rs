//! f32 attention: BU pooling, the A² TD step and multi-head attention, the
//! float twins of [`crate::kernels::attention_pool_s16`] and
//! [`crate::kernels::mha_s16`]. Same layouts (features HWC, maps CHW, tokens
//! row-major).
//!
//! nalgebra views carry the linear algebra without allocating: an HWC feature
//! map `[hw][d]` *is* a column-major `d × hw` matrix, so pooling is one `gemv`
//! (`F·m`) and the similarity one `gemv_tr` (`Fᵀ·q`).

use super::softmax::exp_f32;
use super::spatial_softmax::softmax_map_f32;
use crate::kernels::spatial_softmax_s16::MapShape;
use nalgebra::{ComplexField, DMatrixView, DVectorView, DVectorViewMut};

/// BU pooling `q[n] = Σ_hw m[n,hw]·f[hw,:]` for `n_maps` maps (CHW, `h·w` each)
/// over features `f` (HWC, `shape.c = d`); `out` is `[n_maps, d]`.
pub fn bu_pool_f32(maps: &[f32], n_maps: usize, feat: &[f32], shape: MapShape, out: &mut [f32]) {
    let (hw, d) = (shape.hw(), shape.c);
    debug_assert!(maps.len() >= n_maps * hw && feat.len() >= hw * d && out.len() >= n_maps * d);
    let f = DMatrixView::from_slice(&feat[..hw * d], d, hw);
    for (m, q) in maps
        .chunks_exact(hw)
        .zip(out.chunks_exact_mut(d))
        .take(n_maps)
    {
        let mut y = DVectorViewMut::from_slice(q, d);
        y.gemv(1.0, &f, &DVectorView::from_slice(m, hw), 0.0);
    }
}

/// The A² step in f32: `a[n] = softmax_hw(q[n]·f[hw,:] / (√d·τ))` for the
/// `queries.len() / d` queries (`d = shape.c`), maps CHW and points `[x, y]`;
/// `scores` is scratch of `h·w`.
pub fn td_attention_f32(
    queries: &[f32],
    feat: &[f32],
    shape: MapShape,
    tau: f32,
    scores: &mut [f32],
    maps: &mut [f32],
    points: &mut [[f32; 2]],
) {
    let MapShape { h, w, c: d } = shape;
    let hw = h * w;
    let n_q = queries.len() / d.max(1);
    debug_assert!(queries.len() >= n_q * d && feat.len() >= hw * d && scores.len() >= hw);
    debug_assert!(maps.len() >= n_q * hw && points.len() >= n_q);
    let f = DMatrixView::from_slice(&feat[..hw * d], d, hw);
    let inv = 1.0 / (ComplexField::sqrt(d as f32) * tau);
    for ((q, map), pt) in queries
        .chunks_exact(d)
        .zip(maps.chunks_exact_mut(hw))
        .zip(points.iter_mut())
        .take(n_q)
    {
        let mut s = DVectorViewMut::from_slice(&mut scores[..hw], hw);
        s.gemv_tr(inv, &f, &DVectorView::from_slice(q, d), 0.0);
        let sc = &scores[..hw];
        *pt = softmax_map_f32(h, w, |i| sc[i], map);
    }
}

/// Multi-head scaled dot-product attention in f32: queries `[n_q, d]`,
/// keys/values `[n_k, d]` (counts from the slice lengths), `heads` column
/// blocks of `d/heads`, output `[n_q, d]`; `scratch` holds `n_k` floats.
pub fn mha_f32(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    d: usize,
    heads: usize,
    scratch: &mut [f32],
    out: &mut [f32],
) {
    let (n_q, n_k) = (q.len() / d.max(1), k.len() / d.max(1));
    let hd = d / heads.max(1);
    debug_assert!(heads > 0 && d.is_multiple_of(heads) && scratch.len() >= n_k);
    // Column i of these d × n matrices is token i.
    let qm = DMatrixView::from_slice(&q[..n_q * d], d, n_q);
    let km = DMatrixView::from_slice(&k[..n_k * d], d, n_k);
    let vm = DMatrixView::from_slice(&v[..n_k * d], d, n_k);
    let scale = 1.0 / ComplexField::sqrt(hd as f32);
    let wts = &mut scratch[..n_k];
    for head in 0..heads {
        let r0 = head * hd;
        for i in 0..n_q {
            let qi = qm.column(i);
            let qi = qi.rows(r0, hd);
            for (j, s) in wts.iter_mut().enumerate() {
                *s = qi.dot(&km.column(j).rows(r0, hd)) * scale;
            }
            let max = wts.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0.0;
            for s in wts.iter_mut() {
                *s = exp_f32(*s - max);
                sum += *s;
            }
            let vh = vm.rows(r0, hd);
            let mut o = DVectorViewMut::from_slice(&mut out[i * d + r0..i * d + r0 + hd], hd);
            o.gemv(1.0 / sum, &vh, &DVectorView::from_slice(wts, n_k), 0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::attention_pool_s16::{
        bu_pool_requant, bu_pool_s16, td_attention_s16, td_requant, TdParams,
    };
    use crate::kernels::mha_s16::{mha_s16, MhaParams};
    use crate::kernels::spatial_softmax_s16::tests::make_map;
    use crate::kernels::spatial_softmax_s16::{spatial_requant, spatial_softmax_s16, PointQ15};
    use crate::reference::spatial_softmax::spatial_softmax_f32;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    const H: usize = 32;
    const W: usize = 32;
    const HW: usize = H * W;

    #[test]
    fn fixed_bu_pool_matches_f32_pipeline_within_half_an_lsb_plus_2e_3_of_the_feature_range() {
        let mut rng = SmallRng::seed_from_u64(71);
        let (n, d) = (16, 32);
        let mut worst = 0.0f32;
        for &tau in &[1e-4f32, 1e-2, 1.0] {
            let kind = rng.gen_range(0..3);
            let bu = make_map(&mut rng, H, W, n, kind);
            let s_bu = 0.03f32;
            let feat: Vec<i8> = (0..HW * d).map(|_| rng.gen()).collect();
            let (zp, s_f) = (-3, 0.05f32);
            let s_tok = s_f * 256.0 / 32767.0;
            // fixed: int8 BU map → Q15 maps → int16 tokens
            let mut exps = std::vec![0u32; HW];
            let mut maps = std::vec![0i16; n * HW];
            let mut pts = std::vec![PointQ15::default(); n];
            let rq = spatial_requant(s_bu as f64, tau as f64).unwrap();
            spatial_softmax_s16(
                &bu,
                MapShape { h: H, w: W, c: n },
                rq,
                &mut exps,
                &mut maps,
                &mut pts,
            )
            .unwrap();
            let mut tok = std::vec![0i16; n * d];
            let rq = bu_pool_requant(s_f as f64, s_tok as f64).unwrap();
            bu_pool_s16(
                &maps,
                n,
                &feat,
                MapShape { h: H, w: W, c: d },
                zp,
                rq,
                &mut tok,
            )
            .unwrap();
            // f32: the same data dequantized
            let buf: Vec<f32> = bu.iter().map(|&q| q as f32 * s_bu).collect();
            let ff: Vec<f32> = feat.iter().map(|&q| (q as i32 - zp) as f32 * s_f).collect();
            let mut fmaps = std::vec![0.0f32; n * HW];
            let mut fpts = std::vec![[0.0f32; 2]; n];
            spatial_softmax_f32(
                &buf,
                MapShape { h: H, w: W, c: n },
                tau,
                &mut fmaps,
                &mut fpts,
            );
            let mut ftok = std::vec![0.0f32; n * d];
            bu_pool_f32(&fmaps, n, &ff, MapShape { h: H, w: W, c: d }, &mut ftok);
            let fmax = 128.0 + 3.0;
            for (&t, &y) in tok.iter().zip(&ftok) {
                let err = (t as f32 * s_tok - y).abs();
                worst = worst.max((err - 0.5 * s_tok).max(0.0) / (s_f * fmax));
            }
        }
        std::eprintln!("bu_pool fixed vs f32: {worst:e} of the feature range beyond 0.5 LSB");
        assert!(worst <= 2e-3, "worst {worst}");
    }

    #[test]
    fn fixed_td_attention_matches_f32_points_within_5e_5() {
        let mut rng = SmallRng::seed_from_u64(72);
        let (n, d) = (4, 32);
        let mut worst = 0.0f32;
        for &tau in &[1e-4f32, 1e-2, 1.0] {
            let feat = make_map(&mut rng, H, W, d, 1);
            let (zp, s_f, s_q) = (2, 0.05f32, 2.0f32 / 32767.0);
            let queries: Vec<i16> = (0..n * d).map(|_| rng.gen_range(-3000..=3000)).collect();
            let rq = td_requant(s_q as f64, s_f as f64, d, tau as f64).unwrap();
            let mut scores = std::vec![0i32; HW];
            let mut exps = std::vec![0u32; HW];
            let mut maps = std::vec![0i16; n * HW];
            let mut pts = std::vec![PointQ15::default(); n];
            let shape = MapShape { h: H, w: W, c: d };
            let p = TdParams {
                n_q: n,
                shape,
                feat_zp: zp,
                rq,
            };
            td_attention_s16(
                &queries,
                &feat,
                &p,
                &mut scores,
                &mut exps,
                &mut maps,
                &mut pts,
            )
            .unwrap();
            let qf: Vec<f32> = queries.iter().map(|&q| q as f32 * s_q).collect();
            let ff: Vec<f32> = feat.iter().map(|&q| (q as i32 - zp) as f32 * s_f).collect();
            let mut fsc = std::vec![0.0f32; HW];
            let mut fmaps = std::vec![0.0f32; n * HW];
            let mut fpts = std::vec![[0.0f32; 2]; n];
            td_attention_f32(&qf, &ff, shape, tau, &mut fsc, &mut fmaps, &mut fpts);
            for j in 0..n {
                worst = worst.max((pts[j].x as f32 / 32767.0 - fpts[j][0]).abs());
                worst = worst.max((pts[j].y as f32 / 32767.0 - fpts[j][1]).abs());
            }
        }
        std::eprintln!("td_attention fixed vs f32 points {worst:e}");
        assert!(worst <= 5e-5, "worst {worst:e}");
    }

    #[test]
    fn fixed_mha_matches_f32_within_0_6_lsb_self_and_cross() {
        let mut rng = SmallRng::seed_from_u64(73);
        let (d, heads) = (32, 2);
        let s = 4.0f32 / 32767.0;
        let mut worst = 0.0f32;
        for &(n_q, n_k, self_attn) in &[(16, 16, true), (4, 16, false)] {
            for _ in 0..50 {
                let amp = 10f32.powf(rng.gen_range(2.0..4.5)).min(32767.0) as i16;
                let mut tok = |n: usize| -> Vec<i16> {
                    (0..n * d).map(|_| rng.gen_range(-amp..=amp)).collect()
                };
                let q = tok(n_q);
                let k = if self_attn { q.clone() } else { tok(n_k) };
                let v = tok(n_k);
                let (score_rq, out_rq) =
                    MhaParams::requants(s as f64, s as f64, s as f64, s as f64, d / heads).unwrap();
                let p = MhaParams {
                    n_q,
                    n_k,
                    d,
                    heads,
                    score_rq,
                    out_rq,
                };
                let mut scratch = std::vec![0i64; n_k];
                let mut out = std::vec![0i16; n_q * d];
                mha_s16(&q, &k, &v, &p, &mut scratch, &mut out).unwrap();
                let deq = |x: &[i16]| -> Vec<f32> { x.iter().map(|&t| t as f32 * s).collect() };
                let mut fscratch = std::vec![0.0f32; n_k];
                let mut fout = std::vec![0.0f32; n_q * d];
                mha_f32(
                    &deq(&q),
                    &deq(&k),
                    &deq(&v),
                    d,
                    heads,
                    &mut fscratch,
                    &mut fout,
                );
                for (&o, &y) in out.iter().zip(&fout) {
                    worst = worst.max((o as f32 - y / s).abs());
                }
            }
        }
        std::eprintln!("mha fixed vs f32 worst {worst} LSB");
        assert!(worst <= 0.6, "worst {worst} LSB");
    }
}
