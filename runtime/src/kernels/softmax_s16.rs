//! Softmax over a vector of integer logits → Q15 probabilities.
//!
//! # The exponent domain (shared by every softmax kernel)
//! A logit difference `d = x − max(x) ≤ 0` (integer units of the input) is
//! shifted left by the input type's pre-shift and requantized with
//! [`Requant::apply`] into Q5.26, the input of [`exp_neg_q26`]:
//!
//! ```text
//! z = requant(d << pre_shift)   with   rq = real_per_unit · 2^(26 − pre_shift)
//! ```
//!
//! `real_per_unit` is what one input unit means in the exponent, with every
//! scale and temperature folded in host-side (`s_in / τ`, or
//! `s_q·s_f / (√D·τ)`): [`logit_requant`] builds it. The pre-shift
//! ([`PRE_SHIFT_I8`], [`PRE_SHIFT_I16`], [`PRE_SHIFT_I32`]) keeps the Requant
//! mantissa in range for large `1/τ` (int8 maps at τ = 1e−4 need ~500 per
//! unit, beyond a Requant's 2^30 had it to produce Q26 directly). Differences
//! beyond −32 saturate at −32, where `exp` is below 2^−31 anyway.
//!
//! # Normalisation
//! Exps are unsigned Q0.31; the maximum contributes exactly 2^31, so the sum
//! `S ≥ 2^31`. [`Normalizer`] takes one u64 division (`2^62 / S'`, S' the top
//! 32 bits of S) per softmax — `__aeabi_uldivmod` on Cortex-M7, roughly
//! 50–150 cycles, once per row/map — then one multiply and a rounding shift
//! per element.
//!
//! # Error bound ([`softmax_s16`])
//! Each output is within 0.5 + 2^−6 LSB of `round(p·2^15)` computed in f64 on
//! the same integer logits with the exact real scale (saturated to 32767 for
//! p → 1). Contributions: exp ≤ 4·2^−31 absolute, Q26 rounding of the
//! exponent ≤ 2^−27 relative, the reciprocal ≤ 2^−30 relative.

use super::exp_s16::{exp_neg_q26, EXP_IN_FRAC, EXP_ZERO_AT};
use super::ShapeError;
use crate::fixed::{round_shift_i64, Requant};

/// Pre-shift of int8 logit differences (|d| ≤ 255 → < 2^28).
pub const PRE_SHIFT_I8: u32 = 20;
/// Pre-shift of int16 logit differences (|d| ≤ 65535 → < 2^30).
pub const PRE_SHIFT_I16: u32 = 14;
/// Pre-shift of int32 logit differences (the spread must stay below 2^31).
pub const PRE_SHIFT_I32: u32 = 0;

/// Host side: the Requant that maps `d << pre_shift` to the Q5.26 exponent,
/// for a real exponent of `real_per_unit` per input unit (all scales and the
/// temperature folded in). `None` if it falls outside a Requant's range.
pub fn logit_requant(real_per_unit: f64, pre_shift: u32) -> Option<Requant> {
    if pre_shift > EXP_IN_FRAC {
        return None;
    }
    Requant::from_f64(real_per_unit * (1u64 << (EXP_IN_FRAC - pre_shift)) as f64)
}

/// The exponent-domain value of a logit difference `d ≤ 0` (module docs).
#[inline(always)]
pub fn exp_of_diff(d: i32, pre_shift: u32, rq: Requant) -> u32 {
    exp_neg_q26(rq.apply(d << pre_shift))
}

/// The largest logit difference `d ∈ [lo, 0]` whose exp is exactly 0
/// (`rq.apply(d << pre_shift) ≤ EXP_ZERO_AT`), by bisection, once per
/// softmax: every `d ≤` it has exp 0 too, because the requant is monotone in
/// `d` (a multiplier ≥ 0, one floor, saturation) and no shift of a difference
/// in `[lo, 0]` overflows (checked). So `d ≤ cut → 0` skips exps without
/// changing a bit. `None` when `lo` itself has a nonzero exp (nothing to cut).
pub fn zero_cut(lo: i32, pre_shift: u32, rq: Requant) -> Option<i32> {
    if lo > 0 || pre_shift > 31 || ((lo as i64) << pre_shift) < i32::MIN as i64 {
        return None;
    }
    let zero = |d: i64| rq.apply((d as i32) << pre_shift) <= EXP_ZERO_AT;
    if !zero(lo as i64) {
        return None;
    }
    // zero(a) holds, zero(b) does not (apply(0) = 0).
    let (mut a, mut b) = (lo as i64, 0i64);
    while b - a > 1 {
        let mid = a + (b - a) / 2;
        if zero(mid) {
            a = mid;
        } else {
            b = mid;
        }
    }
    Some(a as i32)
}

/// `floor(num/den + 1/2)` for `den > 0`: the half-up rule of
/// [`crate::fixed`] applied to a quotient (the soft-argmax coordinates).
#[inline(always)]
pub fn div_round_u64(num: u64, den: u64) -> u64 {
    debug_assert!(den > 0);
    // num + den/2 cannot overflow for the sums here (num < 2^57).
    (num + den / 2) / den.max(1)
}

/// One reciprocal of a softmax denominator, applied to every exp.
#[derive(Clone, Copy, Debug)]
pub struct Normalizer {
    /// `floor(2^62 / S')`, S' = S >> `shift` ∈ [2^31, 2^32): in (2^30, 2^31].
    recip: u64,
    /// How far S was shifted down to 32 significant bits.
    shift: u32,
}

impl Normalizer {
    /// Build from the sum of Q0.31 exps. The sum of a softmax is ≥ 2^31
    /// (the maximum contributes exactly one); smaller sums are outside the
    /// contract (debug-asserted) and give saturated outputs.
    #[inline]
    pub fn new(sum: u64) -> Normalizer {
        debug_assert!(sum >= 1 << 31, "softmax sum {sum} < 2^31");
        let bits = 64 - sum.leading_zeros();
        let shift = bits.saturating_sub(32);
        let s = (sum >> shift).max(1 << 31);
        Normalizer {
            recip: (1u64 << 62) / s,
            shift,
        }
    }

    /// `round(e / S · 2^frac)` for a Q0.31 exp `e` and `frac ≤ 31`.
    #[inline(always)]
    pub fn scale(&self, e: u32, frac: u32) -> i64 {
        // e ≤ 2^31, recip ≤ 2^31 → product ≤ 2^62 fits i64.
        round_shift_i64(e as i64 * self.recip as i64, 62 + self.shift - frac)
    }

    /// `e / S` in Q15, saturated to 32767 (p = 1 would be 32768).
    #[inline(always)]
    pub fn q15(&self, e: u32) -> i16 {
        self.scale(e, 15).min(i16::MAX as i64) as i16
    }
}

/// Softmax of int32 logits into Q15: `out[i] = p_i · 2^15` (saturated at 32767).
///
/// `rq` comes from [`logit_requant`]`(real_per_unit, PRE_SHIFT_I32)`; the
/// spread `max − min` of the logits must stay below 2^31. No scratch: the exp
/// is recomputed in the second pass. Error bound: module docs (≤ 0.5 + 2^−6 LSB).
/// `out` must be as long as `logits`, else [`ShapeError`] (nothing written).
pub fn softmax_s16(logits: &[i32], rq: Requant, out: &mut [i16]) -> Result<(), ShapeError> {
    softmax_core(logits.len(), |i| logits[i], PRE_SHIFT_I32, rq, out)
}

/// Softmax of int16 logits into Q15 (`rq` from
/// [`logit_requant`]`(real_per_unit, PRE_SHIFT_I16)`). Same bound as [`softmax_s16`].
pub fn softmax_s16_from_i16(
    logits: &[i16],
    rq: Requant,
    out: &mut [i16],
) -> Result<(), ShapeError> {
    softmax_core(logits.len(), |i| logits[i] as i32, PRE_SHIFT_I16, rq, out)
}

fn softmax_core(
    n: usize,
    logit: impl Fn(usize) -> i32,
    pre_shift: u32,
    rq: Requant,
    out: &mut [i16],
) -> Result<(), ShapeError> {
    if out.len() != n {
        return Err(ShapeError("softmax_s16"));
    }
    if n == 0 {
        return Ok(());
    }
    let max = (0..n).map(&logit).max().unwrap_or(0);
    let sum: u64 = (0..n)
        .map(|i| exp_of_diff(logit(i).saturating_sub(max), pre_shift, rq) as u64)
        .sum();
    let norm = Normalizer::new(sum);
    for (i, o) in out.iter_mut().enumerate().take(n) {
        *o = norm.q15(exp_of_diff(logit(i).saturating_sub(max), pre_shift, rq));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// f64 softmax of integer logits scaled by `real_per_unit`.
    fn reference(logits: &[f64], real_per_unit: f64) -> Vec<f64> {
        let max = logits.iter().cloned().fold(f64::MIN, f64::max);
        let e: Vec<f64> = logits
            .iter()
            .map(|&x| ((x - max) * real_per_unit).exp())
            .collect();
        let s: f64 = e.iter().sum();
        e.iter().map(|v| v / s).collect()
    }

    fn worst_lsb(got: &[i16], want: &[f64]) -> f64 {
        got.iter()
            .zip(want)
            .map(|(&g, &p)| (g as f64 - (p * 32768.0).min(32767.0)).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn softmax_s16_is_within_half_an_lsb_of_f64_for_random_i32_logits() {
        let mut rng = SmallRng::seed_from_u64(1);
        let mut worst = 0.0f64;
        for _ in 0..2000 {
            let n = rng.gen_range(1..=64);
            let spread: i32 = rng.gen_range(1..=1 << 24);
            let logits: Vec<i32> = (0..n).map(|_| rng.gen_range(-spread..=spread)).collect();
            // real spread of the exponent: 0.1 .. 60
            let real_spread = 10f64.powf(rng.gen_range(-1.0..1.8));
            let r = real_spread / (2 * spread) as f64;
            let rq = logit_requant(r, PRE_SHIFT_I32).unwrap();
            let mut out = std::vec![0i16; n];
            softmax_s16(&logits, rq, &mut out).unwrap();
            let lf: Vec<f64> = logits.iter().map(|&x| x as f64).collect();
            worst = worst.max(worst_lsb(&out, &reference(&lf, r)));
        }
        std::eprintln!("softmax worst {worst} LSB");
        assert!(worst <= 0.5 + 1.0 / 64.0, "worst {worst} LSB");
    }

    #[test]
    fn softmax_s16_from_i16_is_within_half_an_lsb_of_f64() {
        let mut rng = SmallRng::seed_from_u64(2);
        let mut worst = 0.0f64;
        for _ in 0..2000 {
            let n = rng.gen_range(1..=64);
            let logits: Vec<i16> = (0..n).map(|_| rng.gen()).collect();
            let r = 10f64.powf(rng.gen_range(-6.0..-1.0));
            let rq = logit_requant(r, PRE_SHIFT_I16).unwrap();
            let mut out = std::vec![0i16; n];
            softmax_s16_from_i16(&logits, rq, &mut out).unwrap();
            let lf: Vec<f64> = logits.iter().map(|&x| x as f64).collect();
            worst = worst.max(worst_lsb(&out, &reference(&lf, r)));
        }
        std::eprintln!("softmax worst {worst} LSB");
        assert!(worst <= 0.5 + 1.0 / 64.0, "worst {worst} LSB");
    }

    #[test]
    fn softmax_of_equal_logits_is_uniform_and_a_dominant_logit_saturates() {
        let rq = logit_requant(1e-3, PRE_SHIFT_I32).unwrap();
        let mut out = [0i16; 8];
        softmax_s16(&[5; 8], rq, &mut out).unwrap();
        assert_eq!(out, [4096; 8]);
        softmax_s16(&[0, 0, 1 << 20, 0, 0, 0, 0, 0], rq, &mut out).unwrap();
        assert_eq!(out, [0, 0, 32767, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn logit_requant_refuses_scales_a_requant_cannot_hold() {
        assert!(logit_requant(1e9, PRE_SHIFT_I32).is_none());
        assert!(logit_requant(-1.0, PRE_SHIFT_I8).is_none());
        assert!(logit_requant(500.0, PRE_SHIFT_I8).is_some());
        assert!(logit_requant(1.0, 27).is_none());
    }

    #[test]
    fn zero_cut_is_the_last_difference_whose_exp_is_zero() {
        let mut rng = SmallRng::seed_from_u64(4);
        let mut cuts = 0;
        for case in 0..3000 {
            let (pre, lo, r) = match case % 3 {
                0 => (
                    PRE_SHIFT_I8,
                    -rng.gen_range(0..=255),
                    10f64.powf(rng.gen_range(-2.0..2.5)),
                ),
                1 => (
                    PRE_SHIFT_I16,
                    -rng.gen_range(0..=65535),
                    10f64.powf(rng.gen_range(-5.0..0.0)),
                ),
                _ => (
                    PRE_SHIFT_I32,
                    -rng.gen_range(0..=i32::MAX),
                    10f64.powf(rng.gen_range(-9.0..-3.0)),
                ),
            };
            let rq = logit_requant(r, pre).unwrap();
            let e = |d: i32| exp_of_diff(d, pre, rq);
            match zero_cut(lo, pre, rq) {
                Some(c) => {
                    cuts += 1;
                    assert!(lo <= c && c < 0, "case {case}");
                    assert_eq!(e(c), 0);
                    assert_eq!(e(lo), 0);
                    // The last difference the requant puts at or below EXP_ZERO_AT
                    // (its exp may still round to 0 above it: the cut is safe, not tight).
                    let z = |d: i32| rq.apply(d << pre);
                    assert!(z(c) <= EXP_ZERO_AT && z(c + 1) > EXP_ZERO_AT, "case {case}");
                    for _ in 0..20 {
                        assert_eq!(e(rng.gen_range(lo..=c)), 0, "case {case}");
                    }
                }
                // Nothing at or below EXP_ZERO_AT (an exp may still round to 0).
                None => assert!(rq.apply(lo << pre) > EXP_ZERO_AT, "case {case}: lo {lo}"),
            }
        }
        assert!(cuts > 500, "only {cuts} cuts");
    }

    #[test]
    fn normalizer_rounds_like_an_exact_division() {
        let mut rng = SmallRng::seed_from_u64(3);
        for _ in 0..100_000 {
            let sum: u64 = rng.gen_range(1u64 << 31..1u64 << 47);
            let e: u32 = rng.gen_range(0..=(sum.min(1 << 31)) as u32);
            let got = Normalizer::new(sum).scale(e, 15);
            let exact = e as f64 * 32768.0 / sum as f64;
            assert!((got as f64 - exact).abs() <= 0.5 + 1e-4, "e={e} sum={sum}");
        }
    }
}
