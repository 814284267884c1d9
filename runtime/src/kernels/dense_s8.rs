//! `dense_s8`: matrix × vector, int8 affine activations, int8 weights.
//!
//! Same scheme as [`conv2d_s8`](super::conv2d_s8): input `x = s_x·(q_x − z_x)`,
//! weights `W[r] = s_w[r]·q_w` (symmetric, per output row), bias
//! `b[r] = s_x·s_w[r]·q_b` (i32), output `y = s_y·(q_y − z_y)`.
//! `acc = q_b + Σ q_w·(q_x − z_x)` exactly in i32, optional fused LeakyReLU in
//! the integer domain, then `requant_to_i8(acc, rq[r], z_y)`.
//! Weights are row-major `[out][in]` (PyTorch's linear layout, no reorder).
//!
//! # Overflow
//! `|q_w·(q_x − z_x)| ≤ 32 640`; for `in_len ≤ DENSE_S8_MAX_IN` (= 65 536)
//! the sum stays below `2^31`, and the bias is added with saturation.
//!
//! # Error bound
//! Exact requantization of the exact integer sum (0 LSB) without activation;
//! within 1 LSB with LeakyReLU (the slope is one extra rounding).

use super::ShapeError;
use crate::fixed::{leaky_relu_acc, requant_to_i8, Requant, RequantRows};

/// Longest input for which the i32 accumulator provably cannot overflow.
pub const DENSE_S8_MAX_IN: usize = 65_536;

/// Shape and quantization parameters of one int8 dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DenseS8Params {
    /// Input length.
    pub in_len: usize,
    /// Output length (weight rows).
    pub out_len: usize,
    /// Input zero point `z_x`.
    pub input_zp: i32,
    /// Output zero point `z_y`.
    pub output_zp: i32,
    /// Fused LeakyReLU negative slope, or `None`.
    pub leaky: Option<Requant>,
}

impl DenseS8Params {
    /// Multiply-accumulates of one call.
    pub const fn macs(&self) -> usize {
        self.in_len * self.out_len
    }
    /// Whether slices of these lengths fit this shape (checked once by the caller).
    pub const fn shapes_ok(
        &self,
        input: usize,
        weights: usize,
        bias: usize,
        requant: usize,
        output: usize,
    ) -> bool {
        self.in_len > 0
            && self.in_len <= DENSE_S8_MAX_IN
            && input == self.in_len
            && weights == self.in_len * self.out_len
            && bias == self.out_len
            && requant == self.out_len
            && output == self.out_len
    }
}

/// `output = requant(leaky?(W·(x − z_x) + b))`, see the module docs
/// (error: exact, ≤ 1 LSB with LeakyReLU). Shapes per
/// [`DenseS8Params::shapes_ok`], else [`ShapeError`] (nothing written).
pub fn dense_s8(
    p: &DenseS8Params,
    input: &[i8],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [i8],
) -> Result<(), ShapeError> {
    let ok = p.shapes_ok(
        input.len(),
        weights.len(),
        bias.len(),
        requant.len(),
        output.len(),
    );
    if !ok {
        return Err(ShapeError("dense_s8"));
    }
    let zp = p.input_zp;
    for (r, ((out, row), &b)) in output
        .iter_mut()
        .zip(weights.chunks_exact(p.in_len.max(1)))
        .zip(bias)
        .enumerate()
    {
        let rq = requant.at(r);
        let dot: i32 = row
            .iter()
            .zip(input)
            .map(|(&w, &x)| w as i32 * (x as i32 - zp))
            .sum();
        let mut acc = dot.saturating_add(b);
        if let Some(slope) = p.leaky {
            acc = leaky_relu_acc(acc, slope);
        }
        *out = requant_to_i8(acc, rq, p.output_zp);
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
    fn dense_equals_requant_of_exact_sum_and_leaky_within_1_lsb() {
        let mut rng = SmallRng::seed_from_u64(21);
        for case in 0..400 {
            let leaky = case % 2 == 1;
            let p = DenseS8Params {
                in_len: rng.gen_range(1..150),
                out_len: rng.gen_range(1..40),
                input_zp: rng.gen_range(-128..=127),
                output_zp: rng.gen_range(-128..=127),
                leaky: leaky.then(|| Requant::from_f64(0.3).unwrap()),
            };
            let x: Vec<i8> = (0..p.in_len).map(|_| rng.gen()).collect();
            let w: Vec<i8> = (0..p.in_len * p.out_len).map(|_| rng.gen()).collect();
            let b: Vec<i32> = (0..p.out_len)
                .map(|_| rng.gen_range(-200_000..200_000))
                .collect();
            let rq: Vec<Requant> = (0..p.out_len)
                .map(|_| Requant::from_f64(10f64.powf(rng.gen_range(-5.0..-2.0))).unwrap())
                .collect();
            let mut out = std::vec![0i8; p.out_len];
            dense_s8(&p, &x, &w, &b, rq[..].into(), &mut out).unwrap();
            for r in 0..p.out_len {
                let acc: i64 = b[r] as i64
                    + (0..p.in_len)
                        .map(|i| w[r * p.in_len + i] as i64 * (x[i] as i64 - p.input_zp as i64))
                        .sum::<i64>();
                let got = out[r] as i64;
                if leaky {
                    let real = if acc < 0 {
                        0.3 * acc as f64
                    } else {
                        acc as f64
                    } * rq[r].to_f64();
                    let want = ((real + 0.5).floor() as i64 + p.output_zp as i64).clamp(-128, 127);
                    assert!(
                        (got - want).abs() <= 1,
                        "case {case} row {r}: {got} vs {want}"
                    );
                } else {
                    let want = (exact_requant(acc, rq[r]) + p.output_zp as i64).clamp(-128, 127);
                    assert_eq!(got, want, "case {case} row {r}");
                }
            }
        }
    }

    #[test]
    fn shapes_ok_refuses_mismatched_lengths() {
        let p = DenseS8Params {
            in_len: 64,
            out_len: 128,
            input_zp: 0,
            output_zp: 0,
            leaky: None,
        };
        assert!(p.shapes_ok(64, 64 * 128, 128, 128, 128));
        assert!(!p.shapes_ok(63, 64 * 128, 128, 128, 128));
        assert!(!p.shapes_ok(64, 64 * 128, 128, 127, 128));
    }
}
