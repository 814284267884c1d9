//! Dense layers of int16 activations with a fused epilogue, over input rows of
//! any length (the Transformer's and the query/fusion MLPs' layers):
//! - [`dense_leaky_s16`]: `out[r] = requant_to_i16(leaky(acc[r]), rq[r])`,
//!   LeakyReLU ([`LEAKY_SLOPE`]) on the accumulator (the query MLP's and
//!   variant (4)'s first layers);
//! - [`dense_residual_s16`]: `x[r] ← sat16(requant_to_i16(acc[r], rq[r]) +
//!   res_rq(x[r]))`, a projection added to its residual stream in place (the
//!   attention output projections and FFN2), saturations counted.
//!
//! `acc[r] = sat_i32(q_b[r] + Σ q_w·q_x)`: the row's dot product in chunks of
//! [`DENSE_S16_MAX_IN`] (each exact in i32, see [`dense_s16`](super::dense_s16)'s
//! overflow note) summed in i64 with the bias and saturated once, so a row of
//! any length is exact (variant (4)'s `(n_td + n_bu)·d` inputs exceed 256).
//! Layouts and quantization as [`dense_s16`](super::dense_s16): weights
//! row-major `[out][in]`, per-row multipliers.
//!
//! # Error bound
//! [`dense_residual_s16`]: both terms are the rule on the exact integers
//! (0 LSB each), their sum saturated once. [`dense_leaky_s16`]: exact for a
//! non-negative accumulator; on a negative one the slope is rounded once more,
//! so within 1 LSB of `round(0.3·acc·rq)` (tests against i64/i128 references).

use super::{dot_s8_s16, DenseS16Params, DENSE_S16_MAX_IN};
#[cfg(doc)]
use crate::fixed::LEAKY_SLOPE;
use crate::fixed::{leaky_relu_acc, requant_to_i16, sat_i16, sat_i32, Requant, RequantRows};
use crate::kernels::ShapeError;

impl DenseS16Params {
    /// Whether slices of these lengths fit the fused kernels (rows of any
    /// length > 0, else as [`shapes_ok`](Self::shapes_ok)): the check
    /// [`dense_leaky_s16`] and [`dense_residual_s16`] run first and the plan
    /// runs once at boot.
    pub const fn fused_shapes_ok(
        &self,
        input: usize,
        weights: usize,
        bias: usize,
        requant: usize,
        output: usize,
    ) -> bool {
        self.in_len > 0
            && input == self.in_len
            && weights == self.in_len * self.out_len
            && bias == self.out_len
            && requant == self.out_len
            && output == self.out_len
    }
}

/// Accumulator of one weight row over an input of any length (chunks of the
/// i32-safe length, summed in i64, saturated once), plus the bias.
#[inline(always)]
fn row_acc(row: &[i8], bias: i32, x: &[i16]) -> i32 {
    let mut acc = bias as i64;
    for (wc, xc) in row.chunks(DENSE_S16_MAX_IN).zip(x.chunks(DENSE_S16_MAX_IN)) {
        acc += dot_s8_s16(wc, xc) as i64;
    }
    sat_i32(acc)
}

/// The rows of a layer: weight row, bias, requant (the caller checked the
/// shape: `in_len > 0`, `out_len` rows, biases and multipliers).
#[inline(always)]
fn rows<'l>(
    p: &DenseS16Params,
    weights: &'l [i8],
    bias: &'l [i32],
    requant: RequantRows<'l>,
) -> impl Iterator<Item = (&'l [i8], i32, Requant)> + 'l {
    let rows = weights.chunks_exact(p.in_len.max(1)).zip(bias);
    rows.enumerate()
        .map(move |(r, (w, &b))| (w, b, requant.at(r)))
}

/// `output[r] = requant_to_i16(leaky(acc[r]), rq[r])` (module docs), the
/// slope [`LEAKY_SLOPE`]. Shapes per [`DenseS16Params::fused_shapes_ok`],
/// else [`ShapeError`] (nothing written).
pub fn dense_leaky_s16(
    p: &DenseS16Params,
    input: &[i16],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [i16],
) -> Result<(), ShapeError> {
    let ok = p.fused_shapes_ok(
        input.len(),
        weights.len(),
        bias.len(),
        requant.len(),
        output.len(),
    );
    if !ok {
        return Err(ShapeError("dense_leaky_s16"));
    }
    // Built for AVX2 too on the host where it runs (same bits).
    let run = || dense_leaky_body(p, input, weights, bias, requant, output);
    if crate::kernels::on_avx2(run).is_none() {
        dense_leaky_body(p, input, weights, bias, requant, output);
    }
    Ok(())
}

#[inline(always)]
fn dense_leaky_body(
    p: &DenseS16Params,
    x: &[i16],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    out: &mut [i16],
) {
    let slope = crate::fixed::LEAKY_SLOPE;
    for (o, (w, b, rq)) in out.iter_mut().zip(rows(p, weights, bias, requant)) {
        *o = requant_to_i16(leaky_relu_acc(row_acc(w, b, x), slope), rq);
    }
}

/// `x[r] ← sat16(requant_to_i16(acc[r], rq[r]) + res_rq(x[r]))` (module
/// docs), `acc` over `branch`; returns how many outputs saturated. Shapes per
/// [`DenseS16Params::fused_shapes_ok`] (`branch` the input, `x` the output),
/// else [`ShapeError`] (nothing written).
#[allow(clippy::too_many_arguments)]
pub fn dense_residual_s16(
    p: &DenseS16Params,
    branch: &[i16],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    res_rq: Requant,
    x: &mut [i16],
) -> Result<u32, ShapeError> {
    let ok = p.fused_shapes_ok(
        branch.len(),
        weights.len(),
        bias.len(),
        requant.len(),
        x.len(),
    );
    if !ok {
        return Err(ShapeError("dense_residual_s16"));
    }
    // Built for AVX2 too on the host where it runs (same bits).
    let run = || dense_residual_body(p, branch, weights, bias, requant, res_rq, x);
    if let Some(sat) = crate::kernels::on_avx2(run) {
        return Ok(sat);
    }
    Ok(dense_residual_body(
        p, branch, weights, bias, requant, res_rq, x,
    ))
}

#[inline(always)]
fn dense_residual_body(
    p: &DenseS16Params,
    branch: &[i16],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    res_rq: Requant,
    x: &mut [i16],
) -> u32 {
    let mut sat = 0;
    for (xr, (w, b, rq)) in x.iter_mut().zip(rows(p, weights, bias, requant)) {
        let branch = requant_to_i16(row_acc(w, b, branch), rq) as i32;
        let s = branch + res_rq.apply(*xr as i32);
        let q = sat_i16(s);
        sat += (q as i32 != s) as u32;
        *xr = q;
    }
    sat
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::conv2d_s8::tests::exact_requant;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// A random layer: rows from 1 to 700 values (beyond one i32 chunk),
    /// inputs and weights at both ends every few cases, large biases.
    #[allow(clippy::type_complexity)]
    fn case(
        rng: &mut SmallRng,
        n: usize,
    ) -> (DenseS16Params, Vec<i16>, Vec<i8>, Vec<i32>, Vec<Requant>) {
        let p = DenseS16Params {
            in_len: if n.is_multiple_of(3) {
                rng.gen_range(257..700)
            } else {
                rng.gen_range(1..257)
            },
            out_len: rng.gen_range(1..24),
        };
        let ext = n.is_multiple_of(5);
        let x = (0..p.in_len)
            .map(|_| if ext { i16::MIN } else { rng.gen() })
            .collect();
        let w = (0..p.macs())
            .map(|_| if ext { -128 } else { rng.gen() })
            .collect();
        let b = (0..p.out_len)
            .map(|_| rng.gen_range(-1 << 30..1 << 30))
            .collect();
        let rq = (0..p.out_len)
            .map(|_| Requant::from_f64(10f64.powf(rng.gen_range(-9.0..-3.0))).unwrap())
            .collect();
        (p, x, w, b, rq)
    }

    /// The exact accumulator: the i64 sum, saturated to i32 once.
    fn exact_acc(p: &DenseS16Params, x: &[i16], w: &[i8], b: i32, r: usize) -> i64 {
        let s: i64 = (0..p.in_len)
            .map(|i| w[r * p.in_len + i] as i64 * x[i] as i64)
            .sum();
        (s + b as i64).clamp(i32::MIN as i64, i32::MAX as i64)
    }

    #[test]
    fn dense_leaky_is_the_rule_on_the_exact_sum_within_1_lsb_below_zero() {
        let mut rng = SmallRng::seed_from_u64(51);
        let (mut neg, mut pos) = (0, 0);
        for n in 0..300 {
            let (p, x, w, b, rq) = case(&mut rng, n);
            let mut out = std::vec![0x5555i16; p.out_len];
            dense_leaky_s16(&p, &x, &w, &b, rq[..].into(), &mut out).unwrap();
            for r in 0..p.out_len {
                let acc = exact_acc(&p, &x, &w, b[r], r);
                let got = out[r] as i64;
                if acc >= 0 {
                    let want = exact_requant(acc, rq[r]).clamp(-32768, 32767);
                    assert_eq!(got, want, "case {n} row {r}");
                    pos += 1;
                } else {
                    let real = 0.3 * acc as f64 * rq[r].to_f64();
                    let want = ((real + 0.5).floor() as i64).clamp(-32768, 32767);
                    assert!((got - want).abs() <= 1, "case {n} row {r}: {got} vs {want}");
                    neg += 1;
                }
            }
        }
        assert!(neg > 500 && pos > 500, "{neg} {pos}");
    }

    #[test]
    fn dense_residual_is_the_sum_of_two_exact_requants_saturated_and_counted() {
        let mut rng = SmallRng::seed_from_u64(52);
        let mut saturated = 0;
        for n in 0..300 {
            let (p, branch, w, b, rq) = case(&mut rng, n);
            let res_rq = Requant::from_f64(10f64.powf(rng.gen_range(-1.0..0.5))).unwrap();
            let x0: Vec<i16> = (0..p.out_len).map(|_| rng.gen()).collect();
            let mut x = x0.clone();
            let sat =
                dense_residual_s16(&p, &branch, &w, &b, rq[..].into(), res_rq, &mut x).unwrap();
            let mut want_sat = 0;
            for r in 0..p.out_len {
                let acc = exact_acc(&p, &branch, &w, b[r], r);
                let s = exact_requant(acc, rq[r]).clamp(-32768, 32767)
                    + exact_requant(x0[r] as i64, res_rq);
                want_sat += (s != s.clamp(-32768, 32767)) as u32;
                assert_eq!(x[r] as i64, s.clamp(-32768, 32767), "case {n} row {r}");
            }
            assert_eq!(sat, want_sat, "case {n}");
            saturated += sat;
        }
        assert!(saturated > 0);
    }

    /// Lengths one off the shape are refused, nothing written; the right ones run.
    #[test]
    fn fused_kernels_refuse_a_misfit_and_write_nothing() {
        let p = DenseS16Params {
            in_len: 300,
            out_len: 2,
        };
        let rq = [Requant::from_f64(0.001).unwrap(); 2];
        let (x, w, b) = ([1i16; 300], [1i8; 600], [0i32; 2]);
        let mut y = [7i16; 3];
        fn e<T>(n: &'static str) -> Result<T, ShapeError> {
            Err(ShapeError(n))
        }
        assert_eq!(
            dense_leaky_s16(&p, &x[..299], &w, &b, rq[..].into(), &mut y[..2]),
            e("dense_leaky_s16")
        );
        assert_eq!(
            dense_leaky_s16(&p, &x, &w, &b, rq[..].into(), &mut y),
            e("dense_leaky_s16")
        );
        assert_eq!(
            dense_residual_s16(&p, &x, &w[..599], &b, rq[..].into(), rq[0], &mut y[..2]),
            e("dense_residual_s16")
        );
        assert_eq!(
            dense_residual_s16(&p, &x, &w, &b, rq[..1].into(), rq[0], &mut y[..2]),
            e("dense_residual_s16")
        );
        assert_eq!(y, [7; 3]);
        assert_eq!(
            dense_leaky_s16(&p, &x, &w, &b, rq[..].into(), &mut y[..2]),
            Ok(())
        );
        assert_eq!(
            dense_residual_s16(&p, &x, &w, &b, rq[..].into(), rq[0], &mut y[..2]),
            Ok(0)
        );
    }
}
