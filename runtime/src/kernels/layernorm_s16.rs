//! `layernorm_s16`: LayerNorm over one token, int16 in, int16 out, integer
//! mean and variance and an integer reciprocal square root (Newton).
//!
//! # Quantization
//! Input `x = s_x·q` (int16 symmetric). LayerNorm is invariant to `s_x`, so
//! the statistics are taken on the integers. With `D_i = d·q_i − Σq`
//! (`= d·(q_i − μ)`, exact) the normalised value is
//! `n_i = D_i / √V`, `V = ΣD²/d + d²·ε_q`, `ε_q = ε/s_x²` (the quantizer
//! stores `ε_q`). [`inv_sqrt_requant`] turns `2^12/√V` into a [`Requant`] by
//! Newton iterations, so `n_i = rq.apply(D_i)` lands in Q3.12 (|n| ≤ √(d−1)
//! < 8 for `d ≤ 64`). Gain `γ = s_γ·q_γ` (int16, one scale), bias
//! `β = s_γ·2^−12·q_β` (i32), output `y = s_y·q_y`:
//! `q_y = requant_to_i16(q_γ·n_i + q_β, rq_out)`, `rq_out ≈ s_γ·2^−12/s_y`.
//!
//! # Overflow
//! For `d ≤ LAYERNORM_MAX_LEN = 64`: `|D_i| ≤ 64·65 535 < 2^22`,
//! `ΣD² < 2^50`, `(ΣD² + d³·ε_q)·2^8 < 2^59` in u64 (`ε_q < 2^32`);
//! `|q_γ·n_i| ≤ 2^30`, bias added with saturation.
//!
//! # Error bound
//! The inverse square root is within 2^−28 relative (tested); `n_i` is rounded
//! once to Q3.12 (≤ 2^−13 + that relative error); the output is rounded once.
//! Against an f64 LayerNorm of the same integer input:
//! `|y − y_ref| ≤ s_y/2 + |γ_i|·2^−12` (tested on random tokens, with margin
//! for the gain quantization, which the test accounts separately).

use super::ShapeError;
use crate::fixed::{requant_to_i16, sat_i16, Requant};

/// Longest token the overflow argument covers.
pub const LAYERNORM_MAX_LEN: usize = 64;

/// Fractional bits of the normalised value `n_i` (Q3.12).
pub const NORM_FRAC: u32 = 12;

/// Quantized LayerNorm parameters.
#[derive(Clone, Copy, Debug)]
pub struct LayerNormS16Params<'a> {
    /// Gain `q_γ` per element (scale `s_γ`).
    pub gain: &'a [i16],
    /// Bias `q_β` per element (scale `s_γ·2^−12`).
    pub bias: &'a [i32],
    /// `ε/s_x²`, rounded (PyTorch's ε = 1e−5).
    pub eps_q: u32,
    /// `s_γ·2^−12/s_y`.
    pub rq_out: Requant,
}

impl LayerNormS16Params<'_> {
    /// Whether slices of these lengths fit (checked once by the caller).
    pub const fn shapes_ok(&self, input: usize, output: usize) -> bool {
        input > 0
            && input <= LAYERNORM_MAX_LEN
            && self.gain.len() == input
            && self.bias.len() == input
            && output == input
    }
}

/// `2^frac / √v` as a [`Requant`] (mult in `[2^30, 2^31)`), for `v ≥ 1`;
/// `None` for `v = 0`. Integer only: normalise `v = x·4^e` with
/// `x ∈ [1/4, 1)`, start from the chord `y₀ = 2 − (4/3)(x − 1/4) ≥ 1/√x`,
/// then five Newton steps `y ← y·(3 − x·y²)/2` in Q30 (after the first step
/// the iterates approach `1/√x` from below, so nothing overflows).
/// Relative error ≤ 2^−28. `frac` must be ≤ 16.
pub fn inv_sqrt_requant(v: u64, frac: u32) -> Option<Requant> {
    if v == 0 {
        return None;
    }
    let bits = 64 - v.leading_zeros();
    let e = bits.div_ceil(2); // 4^e > v ≥ 4^e / 4
                              // x in Q31, in [2^29, 2^31).
    let x: u64 = if 2 * e >= 31 {
        v >> (2 * e - 31)
    } else {
        v << (31 - 2 * e)
    };
    // Chord in Q30: 2 − (4/3)(x − 1/4) = 7/3 − (4/3)x.
    let mut y: u64 = (7u64 << 30) / 3 - ((x << 1) / 3);
    for _ in 0..5 {
        let t = (y * y) >> 30; // y² in Q30, ≤ 2^32
        let u = (x * t) >> 31; // x·y² in Q30, < 3·2^30
        y = (y * ((3u64 << 30) - u)) >> 31;
    }
    // Value = (y/2^30)·2^(frac − e) = mult·2^(shift − 31).
    let (mut mult, mut shift) = (y, frac as i32 + 1 - e as i32);
    if mult >= 1 << 31 {
        mult >>= 1;
        shift += 1;
    }
    while mult < 1 << 30 {
        mult <<= 1;
        shift -= 1;
    }
    Requant::new_checked(mult as i32, shift as i8)
}

/// LayerNorm of one token (see the module docs for formats and the bound
/// `|y − y_ref| ≤ s_y/2 + |γ|·2^−12`). Shapes per
/// [`LayerNormS16Params::shapes_ok`], else [`ShapeError`] (nothing
/// written). A constant token
/// with `ε_q = 0` normalises to 0 (output = bias).
pub fn layernorm_s16(
    p: &LayerNormS16Params,
    input: &[i16],
    output: &mut [i16],
) -> Result<(), ShapeError> {
    // The same code built for AVX2 on the host where it runs (same bits).
    if let Some(r) = super::on_avx2(|| layernorm_s16_body(p, input, output)) {
        return r;
    }
    layernorm_s16_body(p, input, output)
}

#[inline(always)]
fn layernorm_s16_body(
    p: &LayerNormS16Params,
    input: &[i16],
    output: &mut [i16],
) -> Result<(), ShapeError> {
    // `shapes_ok` refuses an empty token, so `du` exists.
    let du = core::num::NonZeroU64::new(input.len() as u64);
    let (true, Some(du)) = (p.shapes_ok(input.len(), output.len()), du) else {
        return Err(ShapeError("layernorm_s16"));
    };
    let d = du.get() as i64;
    let sum: i64 = input.iter().map(|&q| q as i64).sum();
    let ss: u64 = input
        .iter()
        .map(|&q| {
            let di = d * q as i64 - sum;
            (di * di) as u64
        })
        .sum();
    // V·2^8 (the 2^8 keeps the division by d exact to 2^−9; the 2^4 it adds to
    // √V is taken out of the exponent below).
    let dd = du.get();
    let v = (((ss + dd * dd * dd * p.eps_q as u64) << 8) + dd / 2) / du;
    let rq = inv_sqrt_requant(v, NORM_FRAC + 4);
    let gain_bias = p.gain.iter().zip(p.bias);
    for ((o, &q), (&g, &b)) in output.iter_mut().zip(input).zip(gain_bias) {
        let di = (d * q as i64 - sum) as i32;
        let n = match rq {
            Some(rq) => sat_i16(rq.apply(di)) as i32,
            None => 0,
        };
        let acc = (g as i32 * n).saturating_add(b);
        *o = requant_to_i16(acc, p.rq_out);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    #[test]
    fn inv_sqrt_is_within_2_pow_minus_28_relative_over_the_range() {
        let mut rng = SmallRng::seed_from_u64(41);
        let mut vals: Vec<u64> = (1..5000u64).collect();
        vals.extend((0..20_000).map(|_| rng.gen_range(1..1u64 << 60)));
        vals.extend([(1u64 << 60) - 1, 1 << 59, 3, 4, 1 << 40]);
        let mut worst = 0.0f64;
        for v in vals {
            let rq = inv_sqrt_requant(v, 12).unwrap();
            let want = 4096.0 / (v as f64).sqrt();
            let rel = (rq.to_f64() - want).abs() / want;
            worst = worst.max(rel);
            assert!(rel <= 2f64.powi(-28), "v={v} rel={rel:e}");
        }
        std::eprintln!("inv_sqrt worst relative error {worst:e}");
        assert!(inv_sqrt_requant(0, 12).is_none());
    }

    #[test]
    fn layernorm_matches_f64_within_half_lsb_plus_gain_times_2_pow_minus_12() {
        let mut rng = SmallRng::seed_from_u64(42);
        let mut worst = 0.0f64;
        for case in 0..2000 {
            let d = [32usize, 64, 16, 7][case % 4];
            // Token scale varies from tiny to full range.
            let amp: f64 = [30000.0, 3000.0, 100.0, 5.0][(case / 4) % 4];
            let off: f64 = rng.gen_range(-0.5..0.5) * amp;
            let x: Vec<i16> = (0..d)
                .map(|_| (off + rng.gen_range(-amp..amp)).clamp(-32768.0, 32767.0) as i16)
                .collect();
            let s_x: f64 = 1.0 / 4096.0;
            let eps = 1e-5;
            let eps_q = (eps / (s_x * s_x)).round() as u32;
            let gr: Vec<f64> = (0..d).map(|_| rng.gen_range(0.5..1.5)).collect();
            let br: Vec<f64> = (0..d).map(|_| rng.gen_range(-0.5..0.5)).collect();
            let s_g = 1.5 / 32767.0;
            let gain: Vec<i16> = gr.iter().map(|g| (g / s_g).round() as i16).collect();
            let bias: Vec<i32> = br
                .iter()
                .map(|b| (b / (s_g / 4096.0)).round() as i32)
                .collect();
            let s_y = 16.0 / 32768.0;
            let p = LayerNormS16Params {
                gain: &gain,
                bias: &bias,
                eps_q,
                rq_out: Requant::from_f64(s_g / 4096.0 / s_y).unwrap(),
            };
            let mut y = std::vec![0i16; d];
            layernorm_s16(&p, &x, &mut y).unwrap();
            // f64 reference on the same integers, with the dequantized gain and bias.
            let xr: Vec<f64> = x.iter().map(|&q| q as f64 * s_x).collect();
            let mu = xr.iter().sum::<f64>() / d as f64;
            let var = xr.iter().map(|v| (v - mu) * (v - mu)).sum::<f64>() / d as f64;
            let eps_used = eps_q as f64 * s_x * s_x;
            for i in 0..d {
                let g = gain[i] as f64 * s_g;
                let want =
                    (xr[i] - mu) / (var + eps_used).sqrt() * g + bias[i] as f64 * s_g / 4096.0;
                let got = y[i] as f64 * s_y;
                let err = (got - want).abs();
                let bound = s_y / 2.0 + g.abs() * 2f64.powi(-12);
                worst = worst.max(err / bound);
                assert!(
                    err <= bound,
                    "case {case} d={d} amp={amp} i={i}: got {got} want {want} bound {bound}"
                );
            }
        }
        std::eprintln!("layernorm worst error / bound = {worst:.3}");
    }

    #[test]
    fn constant_token_without_eps_gives_the_bias() {
        let gain = [4096i16; 4];
        let bias = [0i32, 100, -100, 7];
        let p = LayerNormS16Params {
            gain: &gain,
            bias: &bias,
            eps_q: 0,
            rq_out: Requant::from_f64(1.0).unwrap(),
        };
        let mut y = [0i16; 4];
        layernorm_s16(&p, &[500; 4], &mut y).unwrap();
        assert_eq!(y, [0, 100, -100, 7]);
    }
}
