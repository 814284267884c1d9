//! Attention over the TD feature map (model.md §2.2 and §2.5).
//!
//! - [`bu_pool_s16`]: BU pseudo-queries `q_BU[n] = Σ_hw m_BU[n,hw] · f_TD[:,hw]`.
//! - [`td_attention_s16`]: the A² step, `a[n] = softmax_hw(q_A[n]·f_TD[:,hw] / (√D·τ_TD))`
//!   and the TD points `pt_TD[n] = Σ_hw a[n,hw]·pos(hw)`.
//!
//! Layouts: `f_TD` int8 affine **HWC** (`f[hw·D + k]`, zero point `zp_f`, scale
//! `s_f`), as the conv kernels write it; maps Q15 **CHW** (`m[n·HW + hw]`), as
//! [`spatial_softmax_s16`](crate::kernels::spatial_softmax_s16) writes them; tokens int16
//! symmetric row-major (`q[n·D + k]`).

use crate::kernels::softmax_s16::PRE_SHIFT_I32;
use crate::kernels::spatial_softmax_s16::{map_requant_i32, softmax_map, MapShape, PointQ15};
use crate::kernels::ShapeError;

// The Armv7E-M path of the pooling sums (`SMLAxy`; unsafe: `asm!`, see lib.rs).
#[cfg_attr(not(a3_dsp), allow(dead_code))]
#[allow(unsafe_code)]
mod dsp;
// The x86-64 host's AVX2 pooling sums (unsafe: intrinsics, see lib.rs).
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[allow(unsafe_code)]
mod x86;
use crate::config::cap;
use crate::fixed::{requant_to_i16, round_shift_i64, sat_i32, Requant};
use nalgebra::ComplexField;

/// Largest map mass `Σm` [`bu_pool_s16`] accepts (`Σm·128 < 2^31`); a softmax
/// map has `Σm = 2^15 ± h·w/2`.
pub const MAX_MAP_MASS: i32 = 1 << 23;

/// Host side: the Requant of [`bu_pool_s16`] for features of scale `s_f` and
/// output tokens of scale `s_tok`: `s_f / (2^15 · s_tok)`.
pub fn bu_pool_requant(s_f: f64, s_tok: f64) -> Option<Requant> {
    if s_tok.is_nan() || s_tok <= 0.0 {
        return None;
    }
    Requant::from_f64(s_f / (32768.0 * s_tok))
}

/// Host side: the Requant of [`td_attention_s16`] for queries of scale `s_q`,
/// features of scale `s_f`, token width `d` and temperature `tau`: one score
/// unit is worth `s_q·s_f/(√D·τ_TD)` in the exponent.
pub fn td_requant(s_q: f64, s_f: f64, d: usize, tau: f64) -> Option<Requant> {
    if tau.is_nan() || tau <= 0.0 || d == 0 {
        return None;
    }
    map_requant_i32(s_q * s_f / (ComplexField::sqrt(d as f64) * tau))
}

/// BU pooling: `q[n] = Σ_hw m[n,hw]·(f[hw,:] − zp_f) / Σ_hw m[n,hw]`, requantized
/// by `rq` ([`bu_pool_requant`]) into int16 tokens `[n_maps, d]`. `feat` has
/// shape `h × w × d` (HWC; `shape.c = d`), `maps` is `n_maps × h·w` (CHW).
/// A map whose mass is outside `(0, MAX_MAP_MASS)` — not a softmax output —
/// gives a zero token.
///
/// Dividing by the map's actual mass `Σm` (≈ 2^15) rather than by 2^15 keeps
/// the Q15 map's rounding (up to ±0.5 LSB per position, i.e. up to ±HW/2 LSB
/// of mass) from scaling the token. Accumulation is exact in i32
/// (`Σm·255 < 2^31`); the normalised sum `Σ m·(f−zp)·2^15/Σm` is rounded once
/// (error 2^−15 of a feature unit) before the one requant.
///
/// Error bound: against f64 of the same formula on the same integers, within
/// 0.5 LSB of the token scale + 2^−15·s_f. Against the f64 pipeline from the
/// logits (f64 softmax, then pooling), the Q15 map adds ≤ 2e−3·s_f·max|f − zp|
/// for 1024-position maps at any temperature (measured worst 5.2e−4).
///
/// On Armv7E-M, with 32 channels, the sums run on `SMLAxy` (two positions per
/// map word), bit-identical to [`bu_pool_s16_portable`] (the same wrapping
/// i32 sums in another order).
pub fn bu_pool_s16(
    maps: &[i16],
    n_maps: usize,
    feat: &[i8],
    shape: MapShape,
    feat_zp: i32,
    rq: Requant,
    out: &mut [i16],
) -> Result<(), ShapeError> {
    bu_pool(
        maps,
        n_maps,
        feat,
        shape,
        feat_zp,
        rq,
        out,
        cfg!(a3_dsp),
        true,
    )
}

/// The portable [`bu_pool_s16`]: its reference and the host's path.
pub fn bu_pool_s16_portable(
    maps: &[i16],
    n_maps: usize,
    feat: &[i8],
    shape: MapShape,
    feat_zp: i32,
    rq: Requant,
    out: &mut [i16],
) -> Result<(), ShapeError> {
    bu_pool(maps, n_maps, feat, shape, feat_zp, rq, out, false, false)
}

/// The host's AVX2 sums for 32 channels (`x86.rs`, `pool32`) where `on` and
/// the CPU runs them; `None` elsewhere.
#[inline(always)]
fn x86_pool32(on: bool, map: &[i16], feat: &[i8]) -> Option<[i32; cap::MAX_D]> {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    if on {
        return x86::pool32(map, feat);
    }
    let _ = (on, map, feat);
    None
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn bu_pool(
    maps: &[i16],
    n_maps: usize,
    feat: &[i8],
    shape: MapShape,
    feat_zp: i32,
    rq: Requant,
    out: &mut [i16],
    dsp: bool,
    x86: bool,
) -> Result<(), ShapeError> {
    let (hw, d) = (shape.hw(), shape.c);
    let short = maps.len() < n_maps * hw || feat.len() < hw * d || out.len() < n_maps * d;
    if short || hw == 0 || d == 0 {
        return Err(ShapeError("bu_pool_s16"));
    }
    for (map, tok) in maps
        .chunks_exact(hw)
        .zip(out.chunks_exact_mut(d))
        .take(n_maps)
    {
        let msum: i32 = map.iter().map(|&m| m as i32).sum();
        // A softmax map has Σm ≈ 2^15; the bound keeps Σm·f inside i32.
        // Maps outside it (not softmax outputs) give zero tokens, not garbage.
        if msum <= 0 || msum >= MAX_MAP_MASS {
            tok.fill(0);
            continue;
        }
        // 2^46/Σm: |v|·recip ≤ Σm·255·2^46/Σm < 2^54, no overflow for any Σm ≥ 1.
        let recip = (1i64 << 46) / msum as i64;
        // Features in chunks of MAX_D accumulators (one pass over the map each).
        for k0 in (0..d).step_by(cap::MAX_D) {
            let kc = (d - k0).min(cap::MAX_D);
            let mut acc = [0i32; cap::MAX_D];
            if dsp && d == 32 && kc % 4 == 0 {
                for (j, a) in acc[..kc].chunks_exact_mut(4).enumerate() {
                    let f = feat.get(k0 + 4 * j..).unwrap_or(&[]);
                    a.copy_from_slice(&dsp::pool4_s16_s8::<32>(map, f));
                }
            } else if let Some(sums) = x86_pool32(x86 && d == 32, map, feat) {
                acc = sums;
            } else {
                for (&m, px) in map.iter().zip(feat.chunks_exact(d)) {
                    let row = px.get(k0..k0 + kc).unwrap_or(&[]);
                    for (a, &f) in acc.iter_mut().zip(row) {
                        *a = a.wrapping_add(m as i32 * f as i32);
                    }
                }
            }
            let tok = tok.get_mut(k0..k0 + kc).unwrap_or_default();
            for (o, &a) in tok.iter_mut().zip(&acc) {
                let v = a as i64 - feat_zp as i64 * msum as i64;
                let norm = sat_i32(round_shift_i64(v * recip, 31));
                *o = requant_to_i16(norm, rq);
            }
        }
    }
    Ok(())
}

/// Shapes and requantization of [`td_attention_s16`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TdParams {
    /// Number of queries (TD maps and points), N_TD.
    pub n_q: usize,
    /// Feature map shape `h × w × d` (HWC; `c = d` = query width).
    pub shape: MapShape,
    /// Zero point of the int8 features.
    pub feat_zp: i32,
    /// Exponent requant of the scores ([`td_requant`]).
    pub rq: Requant,
}

/// The A² step: for each query `n`, scores `s[hw] = q[n]·(f[hw,:] − zp_f)`
/// (exact i32), then a spatial softmax of the scores with `rq`
/// ([`td_requant`], folding `s_q·s_f/(√D·τ_TD)`) into the Q15 map
/// `maps[n·h·w ..]` (CHW) and the TD point `points[n]` ([`PointQ15`]).
///
/// Scratch: `scores` (`h·w` i32) and `exps` (`h·w` u32). `d ≤ 128` keeps the
/// score spread below 2^31. Error bound: as the spatial softmax — points
/// within 4e−5 and map entries within 0.5 + 2^−6 LSB of f64 on the same
/// integers (the scores are exact).
pub fn td_attention_s16(
    queries: &[i16],
    feat: &[i8],
    p: &TdParams,
    scores: &mut [i32],
    exps: &mut [u32],
    maps: &mut [i16],
    points: &mut [PointQ15],
) -> Result<(), ShapeError> {
    // The same code built for AVX2 on the host where it runs (same bits).
    if let Some(r) = crate::kernels::on_avx2(|| {
        td_attention_s16_body(queries, feat, p, scores, exps, maps, points)
    }) {
        return r;
    }
    td_attention_s16_body(queries, feat, p, scores, exps, maps, points)
}

#[inline(always)]
fn td_attention_s16_body(
    queries: &[i16],
    feat: &[i8],
    p: &TdParams,
    scores: &mut [i32],
    exps: &mut [u32],
    maps: &mut [i16],
    points: &mut [PointQ15],
) -> Result<(), ShapeError> {
    let TdParams {
        n_q,
        shape,
        feat_zp,
        rq,
    } = *p;
    let MapShape { h, w, c: d } = shape;
    let hw = h * w;
    if queries.len() < n_q * d
        || feat.len() < hw * d
        || maps.len() < n_q * hw
        || points.len() < n_q
        || scores.len() < hw
        || exps.len() < hw
        || hw == 0
        || hw > crate::kernels::spatial_softmax_s16::MAX_MAP
        || d == 0
        || d > 128
    {
        return Err(ShapeError("td_attention_s16"));
    }
    // Checked just above: the first `hw` scores.
    let scores = scores.get_mut(..hw).unwrap_or_default();
    for ((q, map), pt) in queries
        .chunks_exact(d)
        .zip(maps.chunks_exact_mut(hw))
        .zip(points.iter_mut())
        .take(n_q)
    {
        // Σ q·(f − zp) = Σ q·f − zp·Σq.
        let qsum: i32 = q.iter().map(|&v| v as i32).sum();
        let offset = feat_zp * qsum;
        for (s, row) in scores.iter_mut().zip(feat.chunks_exact(d)) {
            // The DSP dot on Armv7E-M (exact, so the same bits as the portable one).
            let dot = crate::kernels::dense_s16::dot_s8_s16(row, q);
            *s = dot - offset;
        }
        let sc = &*scores;
        let logit = |i: usize| sc.get(i).copied().unwrap_or(0);
        *pt = softmax_map(h, w, logit, PRE_SHIFT_I32, rq, exps, map)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::spatial_softmax_s16::tests::{make_map, reference_map};
    use crate::kernels::spatial_softmax_s16::MapShape;
    use crate::kernels::spatial_softmax_s16::{spatial_requant, spatial_softmax_s16};
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    const H: usize = 32;
    const W: usize = 32;
    const HW: usize = H * W;

    fn random_feat(rng: &mut SmallRng, hw: usize, d: usize) -> Vec<i8> {
        (0..hw * d).map(|_| rng.gen()).collect()
    }

    /// The DSP path's glue (channel groups of four, odd position counts), with
    /// the primitive's plain-Rust twin on the host; under QEMU the real one
    /// is compared by `kernel-check-m7`.
    #[test]
    fn bu_pool_dsp_path_equals_portable_path() {
        let mut rng = SmallRng::seed_from_u64(33);
        for &(h, w) in &[(32usize, 32usize), (3, 5), (1, 1), (7, 4)] {
            let shape = MapShape { h, w, c: 32 };
            let hw = h * w;
            let maps: Vec<i16> = (0..4 * hw).map(|_| rng.gen_range(-200..3000)).collect();
            let feat = random_feat(&mut rng, hw, 32);
            let rq = bu_pool_requant(0.02, 1e-3).unwrap();
            let zp = rng.gen_range(-128..=127);
            let mut want = std::vec![0i16; 4 * 32];
            let mut got = std::vec![1i16; 4 * 32];
            bu_pool(&maps, 4, &feat, shape, zp, rq, &mut want, false, false).unwrap();
            bu_pool(&maps, 4, &feat, shape, zp, rq, &mut got, true, false).unwrap();
            assert_eq!(got, want, "{h}x{w}");
            // The host's AVX2 sums (x86.rs's pool32, where it runs).
            let mut got = std::vec![1i16; 4 * 32];
            bu_pool(&maps, 4, &feat, shape, zp, rq, &mut got, false, true).unwrap();
            assert_eq!(got, want, "x86, {h}x{w}");
        }
    }

    /// The host's AVX2 sums against the portable loop on extremes: features
    /// at −128/127, zero points at both ends, peaked, flat and mixed-sign
    /// maps, the model's 32×32 and odd position counts; other widths than
    /// 32 must take the portable loop and agree too.
    #[test]
    fn bu_pool_x86_path_equals_portable_path_on_extremes() {
        let mut rng = SmallRng::seed_from_u64(34);
        for case in 0..60 {
            let (h, w) = [(32, 32), (1, 1), (3, 5), (7, 9)][case % 4];
            let d = if case % 10 == 9 { 16 } else { 32 };
            let hw = h * w;
            let shape = MapShape { h, w, c: d };
            let maps: Vec<i16> = (0..2 * hw)
                .map(|i| match case % 3 {
                    0 => i16::from(i % hw == case % hw) * i16::MAX,
                    1 => (32768 / hw) as i16,
                    _ => rng.gen_range(-3000..6000),
                })
                .collect();
            let feat: Vec<i8> = (0..hw * d)
                .map(|_| {
                    if case % 2 == 0 {
                        [-128, 127][rng.gen_range(0..2)]
                    } else {
                        rng.gen()
                    }
                })
                .collect();
            let zp = [-128, 127, 0][case % 3];
            let rq = bu_pool_requant(0.02, [1e-3, 1e-5][case % 2]).unwrap();
            let mut want = std::vec![0i16; 2 * d];
            let mut got = std::vec![1i16; 2 * d];
            bu_pool(&maps, 2, &feat, shape, zp, rq, &mut want, false, false).unwrap();
            bu_pool(&maps, 2, &feat, shape, zp, rq, &mut got, false, true).unwrap();
            assert_eq!(got, want, "case {case}");
        }
    }

    #[test]
    fn bu_pool_is_within_half_a_token_lsb_of_f64_on_its_inputs() {
        let mut rng = SmallRng::seed_from_u64(31);
        let (n, d) = (16, 32);
        let mut worst = 0.0f64;
        for &tau in &[1e-4, 1e-2, 1.0] {
            let kind = rng.gen_range(0..3);
            let bu = make_map(&mut rng, H, W, n, kind);
            let mut exps = std::vec![0u32; HW];
            let mut maps = std::vec![0i16; n * HW];
            let mut pts = std::vec![PointQ15::default(); n];
            let rq_sm = spatial_requant(0.03, tau).unwrap();
            spatial_softmax_s16(
                &bu,
                MapShape { h: H, w: W, c: n },
                rq_sm,
                &mut exps,
                &mut maps,
                &mut pts,
            )
            .unwrap();
            let feat = random_feat(&mut rng, HW, d);
            let (zp, s_f) = (rng.gen_range(-20..20), 0.05);
            let s_tok = s_f * 160.0 / 32767.0;
            let rq = bu_pool_requant(s_f, s_tok).unwrap();
            let mut out = std::vec![0i16; n * d];
            bu_pool_s16(
                &maps,
                n,
                &feat,
                MapShape { h: H, w: W, c: d },
                zp,
                rq,
                &mut out,
            )
            .unwrap();
            for j in 0..n {
                let m = &maps[j * HW..(j + 1) * HW];
                let msum: f64 = m.iter().map(|&v| v as f64).sum();
                for k in 0..d {
                    let q: f64 = (0..HW)
                        .map(|p| m[p] as f64 * (feat[p * d + k] as i32 - zp) as f64)
                        .sum::<f64>()
                        * s_f
                        / msum;
                    let want = (q / s_tok).clamp(-32768.0, 32767.0);
                    worst = worst.max((out[j * d + k] as f64 - want).abs());
                }
            }
        }
        std::eprintln!("bu_pool worst {worst} token LSB (on its inputs)");
        assert!(worst <= 0.5 + 0.01, "worst {worst} LSB");
    }

    #[test]
    fn bu_pool_from_logits_tracks_the_f64_pipeline_within_2e_3_of_the_feature_range() {
        // End to end: int8 BU map → fixed spatial softmax → fixed pooling, vs
        // f64 softmax → f64 pooling. The bound covers the Q15 map's rounding.
        let mut rng = SmallRng::seed_from_u64(32);
        let (n, d) = (8, 32);
        let mut worst = 0.0f64; // in units of s_f·max|f − zp|
        for &tau in &[1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0] {
            for kind in 0..3u8 {
                let bu = make_map(&mut rng, H, W, n, kind);
                let s_bu = 0.03;
                let mut exps = std::vec![0u32; HW];
                let mut maps = std::vec![0i16; n * HW];
                let mut pts = std::vec![PointQ15::default(); n];
                let rq_sm = spatial_requant(s_bu, tau).unwrap();
                spatial_softmax_s16(
                    &bu,
                    MapShape { h: H, w: W, c: n },
                    rq_sm,
                    &mut exps,
                    &mut maps,
                    &mut pts,
                )
                .unwrap();
                let feat = random_feat(&mut rng, HW, d);
                let (zp, s_f) = (5, 0.05);
                let s_tok = s_f * 256.0 / 32767.0;
                let rq = bu_pool_requant(s_f, s_tok).unwrap();
                let mut out = std::vec![0i16; n * d];
                bu_pool_s16(
                    &maps,
                    n,
                    &feat,
                    MapShape { h: H, w: W, c: d },
                    zp,
                    rq,
                    &mut out,
                )
                .unwrap();
                let fmax = feat.iter().map(|&f| (f as i32 - zp).abs()).max().unwrap() as f64;
                for j in 0..n {
                    let logits: Vec<f64> =
                        (0..HW).map(|p| bu[p * n + j] as f64 * s_bu / tau).collect();
                    let (p, _, _) = reference_map(H, W, &logits);
                    for k in 0..d {
                        let q: f64 = (0..HW)
                            .map(|i| p[i] * (feat[i * d + k] as i32 - zp) as f64 * s_f)
                            .sum();
                        let err = (out[j * d + k] as f64 * s_tok - q).abs();
                        worst = worst.max((err - 0.5 * s_tok).max(0.0) / (s_f * fmax));
                    }
                }
            }
        }
        std::eprintln!("bu_pool end-to-end worst {worst:e} of s_f·max|f−zp| beyond 0.5 LSB");
        assert!(worst <= 2e-3, "worst {worst}");
    }

    #[test]
    fn bu_pool_of_an_empty_or_overweight_map_gives_zero_tokens() {
        let maps = [0i16; 16];
        let feat = [7i8; 16 * 4];
        let mut out = [1i16; 4];
        let shape = MapShape { h: 4, w: 4, c: 4 };
        let rq = Requant::from_f64(1.0).unwrap();
        bu_pool_s16(&maps, 1, &feat, shape, 0, rq, &mut out).unwrap();
        assert_eq!(out, [0; 4]);
        // 2^10 positions of 2^15 − 1: Σm ≥ 2^23 would overflow Σm·f in i32.
        let shape = MapShape { h: 32, w: 32, c: 1 };
        let heavy = std::vec![i16::MAX; 1024];
        let mut out = [1i16; 1];
        bu_pool_s16(&heavy, 1, &[100i8; 1024], shape, 0, rq, &mut out).unwrap();
        assert_eq!(out, [0]);
        // The same map scaled to a softmax's mass pools to the feature value.
        let light = std::vec![32i16; 1024];
        let rq = bu_pool_requant(1.0, 1.0).unwrap();
        bu_pool_s16(&light, 1, &[100i8; 1024], shape, 0, rq, &mut out).unwrap();
        assert_eq!(out, [100]);
    }

    /// f64 TD scores as real logits for query `q` (integers exact).
    fn td_logits(q: &[i16], feat: &[i8], zp: i32, d: usize, real: f64) -> Vec<f64> {
        (0..HW)
            .map(|p| {
                let s: i64 = (0..d)
                    .map(|k| q[k] as i64 * (feat[p * d + k] as i64 - zp as i64))
                    .sum();
                s as f64 * real
            })
            .collect()
    }

    #[test]
    fn td_attention_points_are_within_4e_5_of_f64_across_temperatures() {
        let mut rng = SmallRng::seed_from_u64(33);
        let (n, d) = (4, 32);
        let mut worst = (0.0f64, 0.0f64);
        for &tau in &[1e-4, 1e-3, 1e-2, 0.1, 1.0] {
            for kind in 0..3u8 {
                // Feature map with blob structure in every channel, so scores
                // have peaks (including several near-equal ones for kind 2).
                let feat = make_map(&mut rng, H, W, d, kind);
                let zp = rng.gen_range(-10..10);
                let (s_q, s_f) = (4.0 / 32767.0, 0.05);
                // Query amplitude from small (near-uniform maps at τ = 1) to full range.
                let amp = 10f64.powf(rng.gen_range(1.5..4.5)).min(32767.0) as i16;
                let queries: Vec<i16> = (0..n * d).map(|_| rng.gen_range(-amp..=amp)).collect();
                let sqrt_d_tau = (d as f64).sqrt() * tau;
                let rq = td_requant(s_q, s_f, d, tau).unwrap();
                let mut scores = std::vec![0i32; HW];
                let mut exps = std::vec![0u32; HW];
                let mut maps = std::vec![0i16; n * HW];
                let mut pts = std::vec![PointQ15::default(); n];
                let p = TdParams {
                    n_q: n,
                    shape: MapShape { h: H, w: W, c: d },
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
                for j in 0..n {
                    let q = &queries[j * d..(j + 1) * d];
                    let logits = td_logits(q, &feat, zp, d, s_q * s_f / sqrt_d_tau);
                    let (p, x, y) = reference_map(H, W, &logits);
                    worst.0 = worst.0.max((pts[j].x as f64 / 32767.0 - x).abs());
                    worst.0 = worst.0.max((pts[j].y as f64 / 32767.0 - y).abs());
                    for i in 0..HW {
                        let want = (p[i] * 32768.0).min(32767.0);
                        worst.1 = worst.1.max((maps[j * HW + i] as f64 - want).abs());
                    }
                }
            }
        }
        std::eprintln!(
            "td_attention worst point {:e}, map {} LSB",
            worst.0,
            worst.1
        );
        assert!(worst.0 <= 4e-5, "point err {:e}", worst.0);
        assert!(worst.1 <= 0.5 + 1.0 / 64.0, "map err {}", worst.1);
    }

    #[test]
    fn td_attention_finds_the_position_whose_feature_matches_the_query() {
        // One position carries exactly the query direction; at small τ the TD
        // point lands on it.
        let (n, d) = (1, 8);
        let mut rng = SmallRng::seed_from_u64(34);
        let mut feat: Vec<i8> = (0..HW * d).map(|_| rng.gen_range(-20..20)).collect();
        let target = 13 * W + 27;
        let q: Vec<i16> = (0..d)
            .map(|k| if k % 2 == 0 { 20000 } else { -20000 })
            .collect();
        for k in 0..d {
            feat[target * d + k] = if k % 2 == 0 { 120 } else { -120 };
        }
        let rq = td_requant(1e-4, 0.05, d, 1e-3).unwrap();
        let mut scores = std::vec![0i32; HW];
        let mut exps = std::vec![0u32; HW];
        let mut maps = std::vec![0i16; HW];
        let mut pts = [PointQ15::default()];
        let p = TdParams {
            n_q: n,
            shape: MapShape { h: H, w: W, c: d },
            feat_zp: 0,
            rq,
        };
        td_attention_s16(&q, &feat, &p, &mut scores, &mut exps, &mut maps, &mut pts).unwrap();
        assert_eq!(maps[target], 32767);
        assert_eq!(pts[0].x, crate::coords::pos_q15(27, W));
        assert_eq!(pts[0].y, crate::coords::pos_q15(13, H));
    }
}
