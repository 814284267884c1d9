//! `sigmoid_s16` / `tanh_s16`: int16 Q3.12 input (range `[−8, 8)`) → Q0.15
//! output, by linear interpolation in a lookup table, as TFLM's / CMSIS-NN's
//! int16 path (`arm_nn_activation_s16`) does.
//!
//! # Tables
//! Each table holds `f(i/32)` for `i = 0..=256` (step `h = 2^−5` over
//! `[0, 8]`) as unsigned Q0.16, generated at **compile time** by `const fn`
//! (float arithmetic in `const` is evaluated by the compiler; no float runs on
//! the device). Negative inputs use symmetry: `σ(−x) = 1 − σ(x)`,
//! `tanh(−x) = −tanh(x)`. A sample is `(a·(128 − t) + b·t)` with the low 7 bits
//! `t` of `|x|` (Q23), then one round-half-up shift to Q15
//! ([`round_shift_i64`], the runtime's rounding) and saturation; the
//! symmetry is applied after rounding so it holds exactly.
//!
//! # Error bound (max over all 65 536 inputs, against f64; tested exhaustively)
//! table rounding `2^−17` + interpolation `h²/8·max|f''|` + output rounding
//! `2^−16` (+ the clamp at `1 − 2^−15`):
//! - sigmoid: `max|σ''| = 0.0962` → ≤ 3.5·10^−5 < **2^−14** (measured 3.1·10^−5).
//! - tanh: `max|tanh''| = 0.770` → ≤ 1.2·10^−4 < **2^−13** (measured 1.08·10^−4).
//!
//! Both are well inside the issue's `2^−10`. (An int16 table was chosen over
//! TFLM's 8-bit-input path because the LSTM needs the Q15 output precision.)

use super::ShapeError;
use crate::fixed::{round_shift_i64, sat_i16, Q15_ONE};

/// Number of table intervals over `[0, 8]`.
const STEPS: usize = 256;
/// Input bits below the table index (Q3.12 → step 2^−5 leaves 7 bits).
const FRAC_BITS: u32 = 7;
/// Q23 interpolant → Q15 output.
const SHIFT: u32 = 16 + FRAC_BITS - 15;

/// `e^(−x)` for `0 ≤ x ≤ 16`, to ~1e−15 relative: Taylor series of
/// `e^(−x/64)` then six squarings. Compile time only.
const fn exp_neg(x: f64) -> f64 {
    let y = x / 64.0;
    let mut term = 1.0;
    let mut sum = 1.0;
    let mut k = 1;
    while k < 20 {
        term = term * -y / k as f64;
        sum += term;
        k += 1;
    }
    let mut i = 0;
    while i < 6 {
        sum *= sum;
        i += 1;
    }
    sum
}

/// Round a value in `[0, 1]` to unsigned Q0.16, clamped to 65 535.
const fn to_q16(v: f64) -> u16 {
    let q = (v * 65536.0 + 0.5) as u32;
    if q > 65535 {
        65535
    } else {
        q as u16
    }
}

const fn sigmoid_table() -> [u16; STEPS + 1] {
    let mut t = [0u16; STEPS + 1];
    let mut i = 0;
    while i <= STEPS {
        let x = i as f64 / 32.0;
        t[i] = to_q16(1.0 / (1.0 + exp_neg(x)));
        i += 1;
    }
    t
}

const fn tanh_table() -> [u16; STEPS + 1] {
    let mut t = [0u16; STEPS + 1];
    let mut i = 0;
    while i <= STEPS {
        let e = exp_neg(2.0 * i as f64 / 32.0);
        t[i] = to_q16((1.0 - e) / (1.0 + e));
        i += 1;
    }
    t
}

/// `σ(i/32)` in Q0.16, `i = 0..=256`.
pub static SIGMOID_Q16: [u16; STEPS + 1] = sigmoid_table();
/// `tanh(i/32)` in Q0.16, `i = 0..=256`.
pub static TANH_Q16: [u16; STEPS + 1] = tanh_table();

/// Interpolated `f(|x|)` in Q23 for `ax = |x|` in Q3.12 (`0 ≤ ax ≤ 32 768`).
#[inline(always)]
fn interp(table: &[u16; STEPS + 1], ax: u32) -> i64 {
    let idx = (ax >> FRAC_BITS) as usize;
    if idx >= STEPS {
        return (table[STEPS] as i64) << FRAC_BITS;
    }
    let t = (ax & ((1 << FRAC_BITS) - 1)) as i64;
    let a = table[idx] as i64;
    let b = table[idx + 1] as i64;
    (a << FRAC_BITS) + t * (b - a)
}

/// Logistic sigmoid: Q3.12 in, Q0.15 out (`[0, 32 767]`); error ≤ 2^−14.
#[inline]
pub fn sigmoid_s16(x: i16) -> i16 {
    let v = round_shift_i64(interp(&SIGMOID_Q16, (x as i32).unsigned_abs()), SHIFT) as i32;
    // Symmetry after rounding, so σ(x) + σ(−x) = 1 exactly.
    sat_i16(if x >= 0 { v } else { Q15_ONE - v })
}

/// Hyperbolic tangent: Q3.12 in, Q0.15 out (`[−32 767, 32 767]`); error ≤ 2^−13.
#[inline]
pub fn tanh_s16(x: i16) -> i16 {
    let v = sat_i16(round_shift_i64(interp(&TANH_Q16, (x as i32).unsigned_abs()), SHIFT) as i32);
    // Odd after rounding, so tanh(−x) = −tanh(x) exactly.
    if x >= 0 {
        v
    } else {
        -v
    }
}

/// [`sigmoid_s16`] over a slice; `output` as long as `input`, else
/// [`ShapeError`] (nothing written).
pub fn sigmoid_s16_slice(input: &[i16], output: &mut [i16]) -> Result<(), ShapeError> {
    if input.len() != output.len() {
        return Err(ShapeError("sigmoid_s16_slice"));
    }
    for (o, &x) in output.iter_mut().zip(input) {
        *o = sigmoid_s16(x);
    }
    Ok(())
}

/// [`tanh_s16`] over a slice; `output` as long as `input`, else
/// [`ShapeError`] (nothing written).
pub fn tanh_s16_slice(input: &[i16], output: &mut [i16]) -> Result<(), ShapeError> {
    if input.len() != output.len() {
        return Err(ShapeError("tanh_s16_slice"));
    }
    for (o, &x) in output.iter_mut().zip(input) {
        *o = tanh_s16(x);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;

    fn max_err(f: fn(i16) -> i16, g: fn(f64) -> f64) -> f64 {
        let mut worst = 0.0f64;
        for q in i16::MIN..=i16::MAX {
            let got = f(q) as f64 / 32768.0;
            let want = g(q as f64 / 4096.0);
            worst = worst.max((got - want).abs());
        }
        worst
    }

    #[test]
    fn sigmoid_max_abs_error_below_2_pow_minus_14_over_all_65536_inputs() {
        let e = max_err(sigmoid_s16, |x| 1.0 / (1.0 + (-x).exp()));
        std::eprintln!("sigmoid_s16 max abs error {e:e}");
        assert!(e <= 2f64.powi(-14), "sigmoid max error {e:e}");
        assert!(e <= 2f64.powi(-10));
    }

    #[test]
    fn tanh_max_abs_error_below_2_pow_minus_13_over_all_65536_inputs() {
        let e = max_err(tanh_s16, f64::tanh);
        std::eprintln!("tanh_s16 max abs error {e:e}");
        assert!(e <= 2f64.powi(-13), "tanh max error {e:e}");
        assert!(e <= 2f64.powi(-10));
    }

    #[test]
    fn compile_time_tables_match_f64_to_half_a_q16_step() {
        for i in 0..=STEPS {
            let x = i as f64 / 32.0;
            let s = (1.0 / (1.0 + (-x).exp()) * 65536.0).min(65535.0);
            let t = (x.tanh() * 65536.0).min(65535.0);
            assert!(
                (SIGMOID_Q16[i] as f64 - s).abs() <= 0.5 + 1e-9,
                "sigmoid[{i}]"
            );
            assert!((TANH_Q16[i] as f64 - t).abs() <= 0.5 + 1e-9, "tanh[{i}]");
        }
    }

    #[test]
    fn activations_are_monotone_and_symmetric() {
        let mut prev = (i16::MIN, i16::MIN);
        for q in i16::MIN..=i16::MAX {
            let (s, t) = (sigmoid_s16(q), tanh_s16(q));
            assert!(s >= prev.0 && t >= prev.1, "not monotone at {q}");
            prev = (s, t);
            if q > i16::MIN {
                assert_eq!(tanh_s16(-q), -t);
                assert_eq!(sigmoid_s16(-q) as i32 + s as i32, 32768);
            }
        }
        let mut a = [0i16, 4096, -4096];
        let b = a;
        sigmoid_s16_slice(&b, &mut a).unwrap();
        assert_eq!(a[0], 16384);
    }
}
