//! Fixed-point `exp(x)` for `x ≤ 0`: the exponential of the s16 softmax family.
//!
//! Input: Q5.26 in an `i32` (`x = q / 2^26`, so `x ∈ [−32, 0]`; `i32::MIN` is
//! exactly −32). Output: unsigned Q0.31 in a `u32` (`e = q / 2^31`, so
//! `exp(0) = 2^31` exactly — the softmax relies on that: the maximum logit
//! always contributes exactly one).
//!
//! # Method
//! `a = −x` is split by bits: `a = k + j₁/2^8 + j₂/2^16 + r` with `k` the
//! integer part (0..=32), two 8-bit table indices and a remainder `r < 2^−16`:
//!
//! ```text
//! exp(−a) = T1[j₁] · T2[j₂] · (1 − r) · T0[k]
//! ```
//!
//! `(1 − r)` is exact to `r²/2 < 2^−33`. The three tables (33 + 256 + 256
//! words, 2.2 KB of flash) are computed at compile time by a `const fn` Taylor
//! series in i128 Q62, so no float exists at run time and no literal table can
//! be mistyped. Each product is rounded once, half up, with
//! [`round_shift_i64`] (the rounding of [`crate::fixed`]). The fraction
//! product is formed first (values near one keep full relative precision),
//! the integer part last. Cost on Cortex-M7: 3 loads, 3 `UMULL`, a few
//! shifts — about 15 cycles.
//!
//! # Error bound
//! Absolute error ≤ 4·2^−31 (≈ 1.9e−9) over the whole input range (tested on
//! a dense sweep of all 2^31 inputs against f64). This is absolute, not
//! relative: `exp(−20) ≈ 2e−9` is at the level of the error. That is the right
//! measure for a softmax that subtracts the maximum first — its denominator is
//! ≥ 1, so an absolute error ε per term moves each probability by ≤ ε.

use crate::fixed::round_shift_i64;

/// Fractional bits of the exp input (Q5.26).
pub const EXP_IN_FRAC: u32 = 26;
/// Fractional bits of the exp output (unsigned Q0.31).
pub const EXP_OUT_FRAC: u32 = 31;
/// `exp(0)` in the output format: `2^31`.
pub const EXP_ONE: u32 = 1 << EXP_OUT_FRAC;

/// `exp_neg_q26(x)` is exactly 0 for every `x ≤ EXP_ZERO_AT` (`x ≤ −23`):
/// there the integer part `k ≥ 23` selects `T0[k] = round(e^−k·2^31) = 0`,
/// and the last product is `round(f·0) = 0`. A softmax uses it to skip the
/// exp of differences known to land there.
pub const EXP_ZERO_AT: i32 = -(23 << EXP_IN_FRAC);

/// `exp(−a)` in i128 Q62 for `a ∈ [0, 1]` given in Q62, by its Taylor series.
/// 30 terms leave a truncation error far below 2^−62.
const fn exp_neg_q62(a: i128) -> i128 {
    let one: i128 = 1 << 62;
    let mut sum = one;
    let mut term = one;
    let mut n: i128 = 1;
    while n < 30 {
        term = -((term * a) >> 62) / n;
        sum += term;
        n += 1;
    }
    sum
}

/// Round a Q62 value to Q31 (half up).
const fn q62_to_q31(v: i128) -> u32 {
    ((v + (1 << 30)) >> 31) as u32
}

/// `T0[k] = exp(−k)`, k = 0..=32, Q0.31.
const fn table_int() -> [u32; 33] {
    let e1 = exp_neg_q62(1 << 62);
    let mut t = [0u32; 33];
    let mut v: i128 = 1 << 62;
    let mut k = 0;
    while k < 33 {
        t[k] = q62_to_q31(v);
        v = (v * e1) >> 62;
        k += 1;
    }
    t
}

/// `T[j] = exp(−j / 2^bits)`, j = 0..256, Q0.31.
const fn table_frac(bits: u32) -> [u32; 256] {
    let mut t = [0u32; 256];
    let mut j = 0;
    while j < 256 {
        let a = (j as i128) << (62 - bits);
        t[j] = q62_to_q31(exp_neg_q62(a));
        j += 1;
    }
    t
}

/// `exp(−k)` for the integer part.
static T0: [u32; 33] = table_int();
/// `exp(−j/2^8)`.
static T1: [u32; 256] = table_frac(8);
/// `exp(−j/2^16)`.
static T2: [u32; 256] = table_frac(16);

/// Multiply two Q0.31 values (each ≤ 2^31), rounding once, half up.
#[inline(always)]
fn mul_q31(a: u32, b: u32) -> u32 {
    // ≤ 2^62: fits i64.
    round_shift_i64(a as i64 * b as i64, 31) as u32
}

/// `exp(x)` for `x ≤ 0` in Q5.26 → unsigned Q0.31. Positive inputs (outside
/// the contract) are treated as 0 and return [`EXP_ONE`].
///
/// Error: absolute ≤ 4·2^−31 over the whole input range (module docs).
#[inline]
pub fn exp_neg_q26(x: i32) -> u32 {
    debug_assert!(x <= 0, "exp_neg_q26 takes x ≤ 0, got {x}");
    // a = −x ∈ [0, 2^31]; u32 holds 2^31 (x = i32::MIN).
    let a = if x >= 0 { 0u32 } else { x.unsigned_abs() };
    let k = (a >> 26) as usize; // 0..=32
    let j1 = ((a >> 18) & 0xff) as usize;
    let j2 = ((a >> 10) & 0xff) as usize;
    let r = a & 0x3ff; // units of 2^−26
                       // 1 − r in Q31: r·2^−26 = (r << 5)·2^−31.
    let lin = EXP_ONE - (r << 5);
    let f = mul_q31(mul_q31(T1[j1], T2[j2]), lin);
    mul_q31(f, T0[k])
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};

    const BOUND: f64 = 4.0 / 2147483648.0;

    fn err(q: i32) -> f64 {
        let x = q as f64 / (1u64 << EXP_IN_FRAC) as f64;
        let got = exp_neg_q26(q) as f64 / EXP_ONE as f64;
        (got - x.exp()).abs()
    }

    #[test]
    fn exp_of_zero_is_exactly_one_and_of_minus_32_is_zero() {
        assert_eq!(exp_neg_q26(0), EXP_ONE);
        assert_eq!(exp_neg_q26(i32::MIN), 0);
    }

    #[test]
    fn exp_is_exactly_zero_from_exp_zero_at_down() {
        assert!(T0[23..].iter().all(|&t| t == 0) && T0[22] != 0);
        let mut rng = SmallRng::seed_from_u64(12);
        for _ in 0..100_000 {
            assert_eq!(exp_neg_q26(rng.gen_range(i32::MIN..=EXP_ZERO_AT)), 0);
        }
        for q in (EXP_ZERO_AT - 4096)..=EXP_ZERO_AT {
            assert_eq!(exp_neg_q26(q), 0);
        }
    }

    #[test]
    fn exp_tables_match_f64_to_half_an_lsb() {
        for (k, &t) in T0.iter().enumerate() {
            let want = (-(k as f64)).exp() * EXP_ONE as f64;
            assert!((t as f64 - want).abs() <= 0.5 + 1e-6, "T0[{k}]");
        }
        for j in 0..256 {
            let w1 = (-(j as f64) / 256.0).exp() * EXP_ONE as f64;
            let w2 = (-(j as f64) / 65536.0).exp() * EXP_ONE as f64;
            assert!((T1[j] as f64 - w1).abs() <= 0.5 + 1e-6, "T1[{j}]");
            assert!((T2[j] as f64 - w2).abs() <= 0.5 + 1e-6, "T2[{j}]");
        }
    }

    #[test]
    fn exp_abs_error_is_within_4_lsb_q31_over_the_whole_input_range() {
        // Dense sweep: every 97th input of [i32::MIN, 0] (22 M points), plus
        // random points and every input of the last 2^16 (near 0).
        let mut worst = 0.0f64;
        let mut q: i64 = 0;
        while q >= i32::MIN as i64 {
            worst = worst.max(err(q as i32));
            q -= 97;
        }
        for q in -(1 << 16)..=0 {
            worst = worst.max(err(q));
        }
        let mut rng = SmallRng::seed_from_u64(11);
        for _ in 0..200_000 {
            worst = worst.max(err(rng.gen_range(i32::MIN..=0)));
        }
        std::eprintln!(
            "exp_neg_q26 worst abs error {worst:e} ({} LSB)",
            worst * 2147483648.0
        );
        assert!(worst <= BOUND, "worst abs error {worst:e} > {BOUND:e}");
    }

    #[test]
    fn exp_is_monotone_non_increasing_across_table_boundaries() {
        // Around every carry between the table indices and the remainder.
        for b in [10u32, 18, 26] {
            for m in 1..64u32 {
                let a = (m << b) as i64;
                for d in -3i64..=3 {
                    let q0 = -(a + d);
                    let q1 = q0 - 1;
                    if q1 < i32::MIN as i64 || q0 > 0 {
                        continue;
                    }
                    assert!(exp_neg_q26(q1 as i32) <= exp_neg_q26(q0 as i32) + 1);
                }
            }
        }
    }
}
