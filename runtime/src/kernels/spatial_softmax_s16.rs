//! Spatial softmax with temperature and soft-argmax (model.md §2.1 and §2.6).
//!
//! `m[c] = softmax_hw(f[c] / τ)`, `pt[c] = Σ_hw m[c,hw] · pos(hw)`.
//!
//! # Layouts
//! - input: int8 affine feature map in **HWC** (`f[(row·W + col)·C + c]`), as
//!   the conv kernels write it. The zero point cancels in `x − max(x)`, so only
//!   the scale matters; it is folded with `1/τ` into one Requant host-side:
//!   [`spatial_requant`]`(s_in, τ)`.
//! - output map: Q15 (`p·2^15`, saturated at 32767) in **CHW**
//!   (`m[c·H·W + row·W + col]`): one contiguous map per channel, the order in
//!   which the BU pooling reads it.
//! - output points: [`PointQ15`], coordinates from [`pos_q15`] (the `[0,1]`
//!   convention, `x = col/(W−1)`, `y = row/(H−1)`, 32767 ≙ 1.0).
//!
//! # Method
//! Per channel: max (and min); one pass of exps (Q0.31) accumulating
//! `S = Σe`, `Sx = Σe·pos_q15(col)`, `Sy = Σe·pos_q15(row)` in u64;
//! `x = round(Sx/S)`, `y = round(Sy/S)` (two u64 divisions); then the map
//! through one [`Normalizer`]. The points are computed from the Q0.31 exps,
//! not from the rounded Q15 map, so a near-uniform map (p ≈ 32 LSB) loses
//! nothing to the map's rounding. The exp of a position depends only on its
//! difference to the max, so a map spanning fewer than [`TABLE_SPAN`] values
//! (every int8 map) takes one exp and one normalisation per *distinct* value,
//! into a table, and one lookup per position; wider spans (the TD scores) take
//! one exp per position, kept in the caller's `exps` scratch. Both give the
//! same bits (tested on random maps, [`softmax_map_direct`] the reference).
//!
//! # Error bound
//! Against f64 on the same int8 map with the exact real scale: each
//! coordinate within 4e−5 (= [`pos_q15`]'s rounding, 0.5/32767, plus the final
//! rounding, 0.5/32767, plus < 1e−8 from exp and the exponent's Q26 rounding),
//! for every temperature — nearly one-hot, nearly uniform, several equal peaks.
//! Each map entry within 0.5 + 2^−6 LSB of `round(p·2^15)`.

use super::softmax_s16::{
    div_round_u64, exp_of_diff, logit_requant, zero_cut, Normalizer, PRE_SHIFT_I16, PRE_SHIFT_I32,
    PRE_SHIFT_I8,
};
use super::ShapeError;
use crate::coords::pos_q15;
use crate::fixed::Requant;

/// A soft-argmax point in Q15, `[0,1]` convention of [`crate::coords`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PointQ15 {
    /// `col/(W−1)` in Q15 (32767 ≙ 1.0).
    pub x: i16,
    /// `row/(H−1)` in Q15 (32767 ≙ 1.0).
    pub y: i16,
}

/// Shape of an HWC map: `h` rows, `w` columns, `c` channels per position.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MapShape {
    /// Rows (H).
    pub h: usize,
    /// Columns (W).
    pub w: usize,
    /// Channels per position (C).
    pub c: usize,
}

impl MapShape {
    /// Positions per channel, `h·w`.
    pub const fn hw(&self) -> usize {
        self.h * self.w
    }
}

/// Largest map (H·W) the u64 sums are sized for: `2^31 · 32767 · H·W < 2^64`.
pub const MAX_MAP: usize = 1 << 17;

/// Host side: the Requant of [`spatial_softmax_s16`] for an int8 map of scale
/// `s_in` and temperature `tau` (real exponent per int8 unit = `s_in/τ`).
pub fn spatial_requant(s_in: f64, tau: f64) -> Option<Requant> {
    if tau.is_nan() || tau <= 0.0 {
        return None;
    }
    logit_requant(s_in / tau, PRE_SHIFT_I8)
}

/// Host side: the Requant of [`softmax_map`] for int16 logits of scale `s_in`
/// at temperature `tau`, entering with [`PRE_SHIFT_I16`] (the step's BU maps:
/// an int16 BU head, so the logits' steps are far below τ_BU).
pub fn spatial_requant_i16(s_in: f64, tau: f64) -> Option<Requant> {
    if tau.is_nan() || tau <= 0.0 {
        return None;
    }
    logit_requant(s_in / tau, PRE_SHIFT_I16)
}

/// Host side: the Requant of [`softmax_map`] for int32 logits worth
/// `real_per_unit` each in the exponent.
pub fn map_requant_i32(real_per_unit: f64) -> Option<Requant> {
    logit_requant(real_per_unit, PRE_SHIFT_I32)
}

/// Logit spans (`max − min`) below this run [`softmax_map`]'s table path:
/// every int8 map (spans ≤ 255) takes one exp per distinct value instead of
/// one per position.
pub const TABLE_SPAN: usize = 256;

/// Softmax over one `h × w` map whose logit at position `i = row·w + col` is
/// `logit(i)`, with differences entering the exponent as
/// `rq.apply(d << pre_shift)` (see [`super::softmax_s16`]). Writes the Q15 map
/// (row-major) to `map` and returns the soft-argmax point. `exps` is scratch
/// of at least `h·w` words; `h·w` must be in `1..=MAX_MAP` and `map` hold
/// `h·w` entries, else [`ShapeError`] (nothing written). Error bound: module docs.
///
/// When the logits span fewer than [`TABLE_SPAN`] values (and `exps` holds
/// at least [`TABLE_SPAN`] words, the table's place), the exp of each
/// difference `d = −k` and then its Q15 value are computed once into a table
/// of `span + 1` entries and looked up per position (the int8 BU maps: one
/// exp per distinct value, not per position; exps known to be 0 by
/// [`zero_cut`] are not computed).
/// The table entry is the same function of the same `d` as the per-position
/// exp, and the sums are the same exact u64 sums, so both ways give the same
/// bits.
pub fn softmax_map(
    h: usize,
    w: usize,
    logit: impl Fn(usize) -> i32,
    pre_shift: u32,
    rq: Requant,
    exps: &mut [u32],
    map: &mut [i16],
) -> Result<PointQ15, ShapeError> {
    let n = map_len(h, w, exps.len(), map.len())?;
    let (mut max, mut min) = (i32::MIN, i32::MAX);
    for i in 0..n {
        let v = logit(i);
        max = max.max(v);
        min = min.min(v);
    }
    let span = max.abs_diff(min) as usize;
    if span < TABLE_SPAN {
        if let Some(tab) = exps.first_chunk_mut::<TABLE_SPAN>() {
            return Ok(softmax_map_table(
                h, w, &logit, max, span, pre_shift, rq, tab, map,
            ));
        }
    }
    softmax_map_direct(h, w, &logit, (min, max), pre_shift, rq, exps, map)
}

/// `h·w` if it is in `1..=MAX_MAP` and both buffers hold it.
#[inline(always)]
fn map_len(h: usize, w: usize, exps: usize, map: usize) -> Result<usize, ShapeError> {
    match h.checked_mul(w) {
        Some(n) if n > 0 && n <= MAX_MAP && exps >= n && map >= n => Ok(n),
        _ => Err(ShapeError("softmax_map")),
    }
}

/// [`softmax_map`] with one exp per position, given the logits' `(min, max)`:
/// the path of wide spans (the TD scores, the int16 BU maps), and the
/// reference the table path is tested against. `exps` is scratch of `h·w`
/// words (shapes as [`softmax_map`]). Differences at or below [`zero_cut`]
/// get their exact exp, 0, without computing it.
#[allow(clippy::too_many_arguments)]
pub fn softmax_map_direct(
    h: usize,
    w: usize,
    logit: &impl Fn(usize) -> i32,
    (min, max): (i32, i32),
    pre_shift: u32,
    rq: Requant,
    exps: &mut [u32],
    map: &mut [i16],
) -> Result<PointQ15, ShapeError> {
    let n = map_len(h, w, exps.len(), map.len())?;
    // `map_len` checked both lengths: the views are the first `n` entries.
    let (exps, map) = (
        exps.get_mut(..n).unwrap_or_default(),
        map.get_mut(..n).unwrap_or_default(),
    );
    let cut = zero_cut(min.saturating_sub(max), pre_shift, rq);
    let (mut s, mut sx, mut sy) = (0u64, 0u64, 0u64);
    let mut slots = exps.iter_mut();
    for row in 0..h {
        let mut row_sum = 0u64;
        for col in 0..w {
            let d = logit(row * w + col).saturating_sub(max);
            let e = if cut.is_some_and(|c| d <= c) {
                0
            } else {
                exp_of_diff(d, pre_shift, rq)
            };
            if let Some(x) = slots.next() {
                *x = e;
            }
            row_sum += e as u64;
            sx += e as u64 * pos_q15(col, w) as u16 as u64;
        }
        s += row_sum;
        sy += row_sum * pos_q15(row, h) as u16 as u64;
    }
    let norm = Normalizer::new(s);
    // A cut exp is 0 and so is its Q15 value (`q15(0) = 0`): at τ_BU most
    // positions of a BU map are, and skipping their multiply changes no bit.
    for (m, &e) in map.iter_mut().zip(exps.iter()) {
        *m = if e == 0 { 0 } else { norm.q15(e) };
    }
    Ok(PointQ15 {
        x: div_round_u64(sx, s) as i16,
        y: div_round_u64(sy, s) as i16,
    })
}

/// [`softmax_map`] for logits within `span < TABLE_SPAN` of `max`: position
/// `i` has difference `d = −k`, `k = max − logit(i) ∈ 0..=span`, so
/// `tab[k] = exp_of_diff(−k)` (in the caller's `exps` scratch) is exactly the per-position exp (no
/// saturation: `|d| ≤ span`). `tab` is then rewritten in place with each
/// entry's Q15 value, and the map (which held each position's `k` since the
/// sums' pass) is looked up from it. The index is masked to the table (a no-op
/// for `k ≤ span`), so no access can be out of bounds.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn softmax_map_table(
    h: usize,
    w: usize,
    logit: &impl Fn(usize) -> i32,
    max: i32,
    span: usize,
    pre_shift: u32,
    rq: Requant,
    tab: &mut [u32; TABLE_SPAN],
    map: &mut [i16],
) -> PointQ15 {
    const MASK: usize = TABLE_SPAN - 1;
    // Entries past the cut are exactly 0 ([`zero_cut`]), as are those past the span.
    let live = match zero_cut(-(span as i32), pre_shift, rq) {
        Some(cut) => cut.unsigned_abs() as usize,
        None => span + 1,
    };
    tab.fill(0);
    for (k, e) in tab.iter_mut().enumerate().take(live) {
        *e = exp_of_diff(-(k as i32), pre_shift, rq);
    }
    let (mut s, mut sx, mut sy) = (0u64, 0u64, 0u64);
    // The map holds each position's index `k` until the last pass.
    let mut ks = map.iter_mut();
    for row in 0..h {
        let mut row_sum = 0u64;
        for col in 0..w {
            let k = (max.wrapping_sub(logit(row * w + col)) as usize) & MASK;
            if let Some(m) = ks.next() {
                *m = k as i16;
            }
            let e = tab[k];
            row_sum += e as u64;
            sx += e as u64 * pos_q15(col, w) as u16 as u64;
        }
        s += row_sum;
        sy += row_sum * pos_q15(row, h) as u16 as u64;
    }
    let norm = Normalizer::new(s);
    for e in tab.iter_mut().take(span + 1) {
        *e = norm.q15(*e) as u16 as u32;
    }
    for m in map.iter_mut().take(h * w) {
        *m = tab[*m as usize & MASK] as u16 as i16;
    }
    PointQ15 {
        x: div_round_u64(sx, s) as i16,
        y: div_round_u64(sy, s) as i16,
    }
}

/// Spatial softmax of an int8 HWC map (`h × w × c`) per channel, with the
/// temperature folded into `rq` ([`spatial_requant`]). Writes the Q15 maps
/// (CHW, `c·h·w`) and one [`PointQ15`] per channel; `exps` is scratch of
/// `h·w` words. Every length is checked before anything is written
/// ([`ShapeError`]). Error bound: module docs (points within 4e−5).
pub fn spatial_softmax_s16(
    input: &[i8],
    shape: MapShape,
    rq: Requant,
    exps: &mut [u32],
    maps: &mut [i16],
    points: &mut [PointQ15],
) -> Result<(), ShapeError> {
    let MapShape { h, w, c } = shape;
    let n = map_len(h, w, exps.len(), usize::MAX)?;
    let nc = n.checked_mul(c).ok_or(ShapeError("spatial_softmax_s16"))?;
    if c == 0 || input.len() < nc || maps.len() < nc || points.len() < c {
        return Err(ShapeError("spatial_softmax_s16"));
    }
    for (ch, (map, pt)) in maps.chunks_exact_mut(n).zip(points.iter_mut()).enumerate() {
        *pt = softmax_map(
            h,
            w,
            |i| input[i * c + ch] as i32,
            PRE_SHIFT_I8,
            rq,
            exps,
            map,
        )?;
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// f64 spatial softmax of one row-major map of real logits: (map, x, y).
    pub(crate) fn reference_map(h: usize, w: usize, logits: &[f64]) -> (Vec<f64>, f64, f64) {
        let max = logits.iter().cloned().fold(f64::MIN, f64::max);
        let e: Vec<f64> = logits.iter().map(|&v| (v - max).exp()).collect();
        let s: f64 = e.iter().sum();
        let (mut x, mut y) = (0.0, 0.0);
        for (i, &v) in e.iter().enumerate() {
            x += v / s * (i % w) as f64 / (w - 1) as f64;
            y += v / s * (i / w) as f64 / (h - 1) as f64;
        }
        (e.iter().map(|v| v / s).collect(), x, y)
    }

    /// Random HWC int8 maps of a given structure.
    pub(crate) fn make_map(rng: &mut SmallRng, h: usize, w: usize, c: usize, kind: u8) -> Vec<i8> {
        let mut f = std::vec![0i8; h * w * c];
        for ch in 0..c {
            // blobs: (row, col, sigma, height)
            let peaks: Vec<(f64, f64, f64, f64)> = match kind {
                0 => Vec::new(), // noise only
                1 => std::vec![(
                    rng.gen_range(0.0..h as f64),
                    rng.gen_range(0.0..w as f64),
                    rng.gen_range(0.5..4.0),
                    rng.gen_range(50.0..200.0)
                )],
                _ => {
                    // several near-equal peaks
                    let k = rng.gen_range(2..=4);
                    let hgt = rng.gen_range(60.0..200.0);
                    (0..k)
                        .map(|_| {
                            (
                                rng.gen_range(0.0..h as f64),
                                rng.gen_range(0.0..w as f64),
                                rng.gen_range(0.5..3.0),
                                hgt + rng.gen_range(-1.0..1.0),
                            )
                        })
                        .collect()
                }
            };
            let noise = rng.gen_range(1.0..40.0);
            let base = rng.gen_range(-100.0..0.0);
            for r in 0..h {
                for col in 0..w {
                    let mut v = base + rng.gen_range(-noise..noise);
                    for &(pr, pc, sg, ht) in &peaks {
                        let d2 = (r as f64 - pr).powi(2) + (col as f64 - pc).powi(2);
                        v += ht * (-d2 / (2.0 * sg * sg)).exp();
                    }
                    f[(r * w + col) * c + ch] = v.round().clamp(-128.0, 127.0) as i8;
                }
            }
        }
        f
    }

    const POINT_BOUND: f64 = 4e-5;
    const MAP_BOUND_LSB: f64 = 0.5 + 1.0 / 64.0;

    /// Run fixed vs f64 on one map; return (worst point error, worst map LSB error).
    /// Also returns the smallest and largest peak probability seen, so the
    /// test can show it covered near-uniform and near-one-hot maps.
    fn check(f: &[i8], h: usize, w: usize, c: usize, s_in: f64, tau: f64) -> (f64, f64, f64, f64) {
        let rq = spatial_requant(s_in, tau).unwrap();
        let n = h * w;
        let mut exps = std::vec![0u32; n];
        let mut maps = std::vec![0i16; n * c];
        let mut pts = std::vec![PointQ15::default(); c];
        spatial_softmax_s16(f, MapShape { h, w, c }, rq, &mut exps, &mut maps, &mut pts).unwrap();
        let (mut wp, mut wm) = (0.0f64, 0.0f64);
        let (mut pmin, mut pmax) = (1.0f64, 0.0f64);
        for ch in 0..c {
            let logits: Vec<f64> = (0..n).map(|i| f[i * c + ch] as f64 * s_in / tau).collect();
            let (m, x, y) = reference_map(h, w, &logits);
            let peak = m.iter().cloned().fold(0.0, f64::max);
            (pmin, pmax) = (pmin.min(peak), pmax.max(peak));
            wp = wp.max((pts[ch].x as f64 / 32767.0 - x).abs());
            wp = wp.max((pts[ch].y as f64 / 32767.0 - y).abs());
            for i in 0..n {
                let want = (m[i] * 32768.0).min(32767.0);
                wm = wm.max((maps[ch * n + i] as f64 - want).abs());
            }
        }
        (wp, wm, pmin, pmax)
    }

    #[test]
    fn spatial_softmax_points_are_within_4e_5_of_f64_across_temperatures() {
        let mut rng = SmallRng::seed_from_u64(21);
        let (h, w, c) = (32, 32, 4);
        let mut worst = (0.0f64, 0.0f64);
        let mut peaks = (1.0f64, 0.0f64);
        for &tau in &[1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0] {
            for kind in 0..3u8 {
                for _ in 0..3 {
                    let f = make_map(&mut rng, h, w, c, kind);
                    let s_in = 10f64.powf(rng.gen_range(-2.7..-1.0));
                    let (wp, wm, pmin, pmax) = check(&f, h, w, c, s_in, tau);
                    worst = (worst.0.max(wp), worst.1.max(wm));
                    peaks = (peaks.0.min(pmin), peaks.1.max(pmax));
                    assert!(wp <= POINT_BOUND, "tau={tau} kind={kind} point err {wp:e}");
                    assert!(
                        wm <= MAP_BOUND_LSB,
                        "tau={tau} kind={kind} map err {wm} LSB"
                    );
                }
            }
        }
        std::eprintln!(
            "spatial softmax worst point err {:e}, map err {} LSB, peak p in [{:e}, {}]",
            worst.0,
            worst.1,
            peaks.0,
            peaks.1
        );
        // The sweep covered both regimes: a near-uniform map (peak < 4/1024)
        // and a near-one-hot one (peak > 0.99).
        assert!(peaks.0 < 4.0 / 1024.0 && peaks.1 > 0.99, "peaks {peaks:?}");
    }

    /// The plain method of the module docs, nothing skipped: the reference
    /// of the table path and the zero cut.
    fn one_exp_per_position(
        h: usize,
        w: usize,
        logits: &[i32],
        pre: u32,
        rq: Requant,
        map: &mut [i16],
    ) -> PointQ15 {
        let max = *logits.iter().max().unwrap();
        let e: Vec<u32> = logits
            .iter()
            .map(|&l| exp_of_diff(l.saturating_sub(max), pre, rq))
            .collect();
        let s: u64 = e.iter().map(|&v| v as u64).sum();
        let sx: u64 = (0..h * w)
            .map(|i| e[i] as u64 * pos_q15(i % w, w) as u64)
            .sum();
        let sy: u64 = (0..h * w)
            .map(|i| e[i] as u64 * pos_q15(i / w, h) as u64)
            .sum();
        let norm = Normalizer::new(s);
        for (m, &v) in map.iter_mut().zip(&e) {
            *m = norm.q15(v);
        }
        PointQ15 {
            x: div_round_u64(sx, s) as i16,
            y: div_round_u64(sy, s) as i16,
        }
    }

    /// Wide-span maps (TD-like i32 scores) take one exp per position with
    /// the zero cut: the same bits as nothing skipped, at temperatures where
    /// most, some or no positions fall below the cut.
    #[test]
    fn zero_cut_of_the_direct_path_changes_no_bit() {
        let mut rng = SmallRng::seed_from_u64(23);
        for case in 0..300 {
            let (h, w) = (rng.gen_range(1..=32), rng.gen_range(1..=32));
            let n = h * w;
            let spread: i32 = rng.gen_range(300..=1 << 24);
            let logits: Vec<i32> = (0..n).map(|_| rng.gen_range(-spread..=spread)).collect();
            let real_spread = 10f64.powf(rng.gen_range(-1.0..3.0));
            let rq = map_requant_i32(real_spread / (2 * spread) as f64).unwrap();
            let mut exps = std::vec![0u32; n];
            let (mut got, mut want) = (std::vec![0i16; n], std::vec![1i16; n]);
            let pg =
                softmax_map(h, w, |i| logits[i], PRE_SHIFT_I32, rq, &mut exps, &mut got).unwrap();
            let pw = one_exp_per_position(h, w, &logits, PRE_SHIFT_I32, rq, &mut want);
            assert_eq!((pg, &got), (pw, &want), "case {case} {h}x{w}");
        }
    }

    /// The table path (spans below [`TABLE_SPAN`]) against one exp per
    /// position: the same map and point bits on random int8 maps of every
    /// kind, random scales and temperatures, spans up to the full 255, and
    /// int16-range logits whose span straddles the table limit.
    #[test]
    fn table_path_gives_the_bits_of_one_exp_per_position() {
        let mut rng = SmallRng::seed_from_u64(22);
        let mut tabled = 0;
        for case in 0..600 {
            let (h, w) = (rng.gen_range(1..=33), rng.gen_range(1..=33));
            let n = h * w;
            let logits: Vec<i32> = if case % 3 == 2 {
                let base: i32 = rng.gen_range(-20_000..20_000);
                let spread: i32 = rng.gen_range(0..=300);
                (0..n).map(|_| base + rng.gen_range(0..=spread)).collect()
            } else {
                let f = make_map(&mut rng, h, w, 1, (case % 3) as u8);
                let mut f: Vec<i32> = f.into_iter().map(i32::from).collect();
                if case % 7 == 0 {
                    f[0] = -128;
                    f[n - 1] = 127;
                }
                f
            };
            let (pre, rq) = if case % 3 == 2 {
                let r = 10f64.powf(rng.gen_range(-4.0..0.5));
                (
                    super::super::softmax_s16::PRE_SHIFT_I16,
                    super::super::softmax_s16::logit_requant(
                        r,
                        super::super::softmax_s16::PRE_SHIFT_I16,
                    )
                    .unwrap(),
                )
            } else {
                let tau = 10f64.powf(rng.gen_range(-4.0..0.0));
                let s_in = 10f64.powf(rng.gen_range(-2.7..-1.0));
                (PRE_SHIFT_I8, spatial_requant(s_in, tau).unwrap())
            };
            let max = *logits.iter().max().unwrap();
            let min = *logits.iter().min().unwrap();
            let span = (max - min) as usize;
            tabled += usize::from(span < TABLE_SPAN);
            let logit = |i: usize| logits[i];
            let mut exps = std::vec![0u32; n.max(TABLE_SPAN)];
            let (mut got, mut want) = (std::vec![0i16; n], std::vec![1i16; n]);
            let pg = softmax_map(h, w, logit, pre, rq, &mut exps, &mut got).unwrap();
            let pw = one_exp_per_position(h, w, &logits, pre, rq, &mut want);
            assert_eq!((pg, &got), (pw, &want), "case {case} {h}x{w} span {span}");
        }
        assert!(tabled > 300, "only {tabled} cases took the table path");
    }

    #[test]
    fn spatial_softmax_splits_exactly_equal_peaks_evenly_at_tiny_temperature() {
        // Two equal maxima at (row 3, col 5) and (row 20, col 30); τ = 1e-4 makes
        // everything else vanish: the point is their midpoint, each map entry 1/2.
        let (h, w) = (32, 32);
        let mut f = std::vec![-50i8; h * w];
        f[3 * w + 5] = 100;
        f[20 * w + 30] = 100;
        f[10 * w + 10] = 99;
        let rq = spatial_requant(0.05, 1e-4).unwrap();
        let mut exps = std::vec![0u32; h * w];
        let mut maps = std::vec![0i16; h * w];
        let mut pts = [PointQ15::default()];
        spatial_softmax_s16(
            &f,
            MapShape { h, w, c: 1 },
            rq,
            &mut exps,
            &mut maps,
            &mut pts,
        )
        .unwrap();
        assert_eq!(maps[3 * w + 5], 16384);
        assert_eq!(maps[20 * w + 30], 16384);
        assert_eq!(maps[10 * w + 10], 0);
        let mid_x = (pos_q15(5, w) as i32 + pos_q15(30, w) as i32 + 1) / 2;
        let mid_y = (pos_q15(3, h) as i32 + pos_q15(20, h) as i32 + 1) / 2;
        assert_eq!((pts[0].x as i32, pts[0].y as i32), (mid_x, mid_y));
    }

    #[test]
    fn spatial_softmax_of_a_constant_map_is_uniform_with_the_point_at_the_centre() {
        let (h, w, c) = (32, 32, 2);
        let f = std::vec![17i8; h * w * c];
        let rq = spatial_requant(0.05, 1.0).unwrap();
        let mut exps = std::vec![0u32; h * w];
        let mut maps = std::vec![0i16; h * w * c];
        let mut pts = [PointQ15::default(); 2];
        spatial_softmax_s16(&f, MapShape { h, w, c }, rq, &mut exps, &mut maps, &mut pts).unwrap();
        assert!(maps.iter().all(|&m| m == 32));
        assert_eq!(pts, [PointQ15 { x: 16384, y: 16384 }; 2]);
    }

    #[test]
    fn spatial_softmax_reads_hwc_channels_independently() {
        // Channel 0 peaks top-left, channel 1 bottom-right.
        let (h, w, c) = (8, 8, 2);
        let mut f = std::vec![0i8; h * w * c];
        f[0] = 120;
        f[(h * w - 1) * c + 1] = 120;
        let rq = spatial_requant(0.1, 1e-3).unwrap();
        let mut exps = std::vec![0u32; h * w];
        let mut maps = std::vec![0i16; h * w * c];
        let mut pts = [PointQ15::default(); 2];
        spatial_softmax_s16(&f, MapShape { h, w, c }, rq, &mut exps, &mut maps, &mut pts).unwrap();
        assert_eq!(pts[0], PointQ15 { x: 0, y: 0 });
        assert_eq!(pts[1], PointQ15 { x: 32767, y: 32767 });
        assert_eq!(maps[0], 32767);
        assert_eq!(maps[2 * h * w - 1], 32767);
    }
}
