//! `dense_s16`: matrix × vector for the recurrent part: int16 symmetric
//! activations, int8 symmetric weights (per output row), i32 bias, i32
//! accumulation; output int16 (requantized) or the raw i32 accumulators.
//!
//! Why int16 here: the LSTM hidden state and the attention coordinates are in
//! `[−1, 1]`/`[0, 1]` and feed a 120-tick recurrence. At int8 their step is
//! 2^−7 ≈ 0.008 — larger than the 2^−10 activation error the issue asks for —
//! and the rounding re-enters the state every tick; Q15 has step 3·10^−5.
//!
//! Quantization: `x = s_x·q_x`, `W[r] = s_w[r]·q_w`, `b[r] = s_x·s_w[r]·q_b`,
//! `acc = q_b + Σ q_w·q_x`, output `requant_to_i16(acc, rq[r])` with
//! `rq[r] ≈ s_x·s_w[r]/s_y` (e.g. `s_y = 2^−12` for LSTM gate pre-activations
//! in Q3.12). Weights row-major `[out][in]`.
//!
//! # Overflow (why i32 suffices)
//! `|q_w·q_x| ≤ 128·32 768 = 2^22` (reached only by `−128·−32 768`). With
//! `in_len ≤ DENSE_S16_MAX_IN = 256` the dot product is at most `2^30` in
//! magnitude, and the bias is added with saturation, so nothing wraps. Our
//! longest rows are 96 (LSTM input) and 64 (recurrent), a factor 2.7 below the
//! limit, so i64 accumulation (SMLAL on Cortex-M) buys nothing here.
//!
//! # Error bound
//! The int16 output is exactly the requantization rule applied to the exact
//! integer sum (0 LSB); the i32 output is the exact sum.
//!
//! # Files
//! `mod.rs` (this: shapes, [`dot_s8_s16`], [`dense_s16`], [`dense_s16_acc`]),
//! `dsp.rs` (the Armv7E-M dot product, `SMLAD`), `fused.rs` (rows of any
//! length with a fused epilogue: [`dense_leaky_s16`], [`dense_residual_s16`]).

use crate::kernels::ShapeError;

// The Armv7E-M dot product (`SMLAD`; unsafe: `asm!`, see lib.rs).
#[cfg_attr(not(a3_dsp), allow(dead_code))]
#[allow(unsafe_code)]
mod dsp;
mod fused;

#[cfg(test)]
use crate::fixed::Requant;
use crate::fixed::{requant_to_i16, RequantRows};
pub use fused::{dense_leaky_s16, dense_residual_s16};

/// Longest input row for which the i32 accumulator cannot overflow.
pub const DENSE_S16_MAX_IN: usize = 256;

/// Shape of one int16-activation dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DenseS16Params {
    /// Input length.
    pub in_len: usize,
    /// Output length (weight rows).
    pub out_len: usize,
}

impl DenseS16Params {
    /// Multiply-accumulates of one call.
    pub const fn macs(&self) -> usize {
        self.in_len * self.out_len
    }
    /// Whether slices of these lengths fit (checked once by the caller).
    /// `requant` is the per-row multiplier count (pass `out_len` for the
    /// i32-output variant, which takes none).
    pub const fn shapes_ok(
        &self,
        input: usize,
        weights: usize,
        bias: usize,
        requant: usize,
        output: usize,
    ) -> bool {
        self.in_len > 0
            && self.in_len <= DENSE_S16_MAX_IN
            && input == self.in_len
            && weights == self.in_len * self.out_len
            && bias == self.out_len
            && requant == self.out_len
            && output == self.out_len
    }
}

/// Exact dot product of an int8 weight row and an int16 vector (see the
/// module docs for why it cannot overflow), over `min(row.len(), x.len())`
/// elements. On Armv7E-M the groups of four run on `SMLAD`
/// (bit-identical to [`dot_s8_s16_portable`]: the sum is exact).
#[inline(always)]
pub fn dot_s8_s16(row: &[i8], x: &[i16]) -> i32 {
    #[cfg(a3_dsp)]
    {
        let n = row.len().min(x.len());
        let head = n & !3;
        dsp::dot4_s8_s16(row, x)
            + dot_s8_s16_portable(
                row.get(head..n).unwrap_or(&[]),
                x.get(head..n).unwrap_or(&[]),
            )
    }
    #[cfg(not(a3_dsp))]
    {
        dot_s8_s16_portable(row, x)
    }
}

/// The portable dot product: the reference of [`dot_s8_s16`] and the host's path.
#[inline(always)]
pub fn dot_s8_s16_portable(row: &[i8], x: &[i16]) -> i32 {
    row.iter().zip(x).map(|(&w, &x)| w as i32 * x as i32).sum()
}

/// Raw accumulators: `output[r] = sat(q_b[r] + Σ q_w·q_x)` (exact unless the
/// bias add saturates). For callers that combine several products before one
/// requantization.
pub fn dense_s16_acc(
    p: &DenseS16Params,
    input: &[i16],
    weights: &[i8],
    bias: &[i32],
    output: &mut [i32],
) -> Result<(), ShapeError> {
    let ok = p.shapes_ok(
        input.len(),
        weights.len(),
        bias.len(),
        p.out_len,
        output.len(),
    );
    if !ok {
        return Err(ShapeError("dense_s16_acc"));
    }
    for ((out, row), &b) in output
        .iter_mut()
        .zip(weights.chunks_exact(p.in_len.max(1)))
        .zip(bias)
    {
        *out = dot_s8_s16(row, input).saturating_add(b);
    }
    Ok(())
}

/// `output[r] = requant_to_i16(q_b[r] + Σ q_w·q_x, rq[r])`: exact
/// requantization of the exact sum (0 LSB). Shapes per
/// [`DenseS16Params::shapes_ok`], else [`ShapeError`] (nothing written).
pub fn dense_s16(
    p: &DenseS16Params,
    input: &[i16],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [i16],
) -> Result<(), ShapeError> {
    // The same code built for AVX2 on the host where it runs (same bits).
    if let Some(r) =
        crate::kernels::on_avx2(|| dense_s16_body(p, input, weights, bias, requant, output))
    {
        return r;
    }
    dense_s16_body(p, input, weights, bias, requant, output)
}

#[inline(always)]
fn dense_s16_body(
    p: &DenseS16Params,
    input: &[i16],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [i16],
) -> Result<(), ShapeError> {
    let ok = p.shapes_ok(
        input.len(),
        weights.len(),
        bias.len(),
        requant.len(),
        output.len(),
    );
    if !ok {
        return Err(ShapeError("dense_s16"));
    }
    for (r, ((out, row), &b)) in output
        .iter_mut()
        .zip(weights.chunks_exact(p.in_len.max(1)))
        .zip(bias)
        .enumerate()
    {
        *out = requant_to_i16(dot_s8_s16(row, input).saturating_add(b), requant.at(r));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::conv2d_s8::tests::exact_requant;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    #[test]
    fn dense_s16_equals_requant_of_exact_sum_and_acc_is_exact() {
        let mut rng = SmallRng::seed_from_u64(31);
        for case in 0..400 {
            let p = DenseS16Params {
                in_len: rng.gen_range(1..200),
                out_len: rng.gen_range(1..64),
            };
            let x: Vec<i16> = (0..p.in_len).map(|_| rng.gen()).collect();
            let w: Vec<i8> = (0..p.macs()).map(|_| rng.gen()).collect();
            let b: Vec<i32> = (0..p.out_len)
                .map(|_| rng.gen_range(-1 << 24..1 << 24))
                .collect();
            let rq: Vec<Requant> = (0..p.out_len)
                .map(|_| Requant::from_f64(10f64.powf(rng.gen_range(-7.0..-3.0))).unwrap())
                .collect();
            let mut out = std::vec![0i16; p.out_len];
            let mut acc = std::vec![0i32; p.out_len];
            dense_s16(&p, &x, &w, &b, rq[..].into(), &mut out).unwrap();
            dense_s16_acc(&p, &x, &w, &b, &mut acc).unwrap();
            for r in 0..p.out_len {
                let exact: i64 = b[r] as i64
                    + (0..p.in_len)
                        .map(|i| w[r * p.in_len + i] as i64 * x[i] as i64)
                        .sum::<i64>();
                assert_eq!(acc[r] as i64, exact, "case {case} row {r}");
                assert_eq!(
                    out[r] as i64,
                    exact_requant(exact, rq[r]).clamp(-32768, 32767),
                    "case {case} row {r}"
                );
            }
        }
    }

    #[test]
    fn worst_case_rows_of_max_length_are_exact() {
        let p = DenseS16Params {
            in_len: DENSE_S16_MAX_IN,
            out_len: 2,
        };
        let x = [i16::MIN; DENSE_S16_MAX_IN];
        let mut w = [-128i8; 2 * DENSE_S16_MAX_IN];
        w[DENSE_S16_MAX_IN..].fill(127);
        let mut acc = [0i32; 2];
        // Row 0: 256·(−128)·(−32768) = 2^30, plus a bias of 2^30 − 1: the largest exact sum.
        // Row 1: the most negative sum, plus a bias that must saturate, not wrap.
        dense_s16_acc(&p, &x, &w, &[(1 << 30) - 1, i32::MIN], &mut acc).unwrap();
        assert_eq!(acc[0], i32::MAX);
        assert_eq!(acc[1], i32::MIN);
        let exact1 = DENSE_S16_MAX_IN as i64 * 127 * -32768;
        dense_s16_acc(&p, &x, &w, &[0, 0], &mut acc).unwrap();
        assert_eq!((acc[0] as i64, acc[1] as i64), (1 << 30, exact1));
    }
}
