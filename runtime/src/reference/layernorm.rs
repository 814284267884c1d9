//! f32 LayerNorm of the reference path: `y = (x − μ)/√(σ² + ε)·γ + β` over
//! one token (biased variance, as PyTorch). Two-pass mean/variance in f32,
//! `sqrt` from libm via nalgebra's `ComplexField` (micromath's `sqrt` is 6 %
//! off, see `activations`). Relative error ≲ `d·2^−24`.

use nalgebra::ComplexField;

/// LayerNorm of `x` into `y` with gain `g`, bias `b` (all the same length,
/// debug-asserted).
pub fn layernorm_f32(x: &[f32], g: &[f32], b: &[f32], eps: f32, y: &mut [f32]) {
    debug_assert!(g.len() == x.len() && b.len() == x.len() && y.len() == x.len());
    let d = x.len() as f32;
    let mu = x.iter().sum::<f32>() / d;
    let var = x.iter().map(|v| (v - mu) * (v - mu)).sum::<f32>() / d;
    let inv = 1.0 / ComplexField::sqrt(var + eps);
    for i in 0..x.len() {
        y[i] = (x[i] - mu) * inv * g[i] + b[i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::Requant;
    use crate::kernels::layernorm_s16::{layernorm_s16, LayerNormS16Params};
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    #[test]
    fn layernorm_s16_matches_f32_reference_within_half_lsb_plus_gain_2_pow_minus_12() {
        let mut rng = SmallRng::seed_from_u64(71);
        for _ in 0..500 {
            let d = 32;
            let s_x = 1.0 / 1024.0f64;
            let qx: Vec<i16> = (0..d).map(|_| rng.gen_range(-8000..8000)).collect();
            let s_g = 2.0 / 32767.0;
            let qg: Vec<i16> = (0..d).map(|_| rng.gen_range(8000..32767)).collect();
            let qb: Vec<i32> = (0..d)
                .map(|_| rng.gen_range(-8_000_000..8_000_000))
                .collect();
            let s_y = 16.0 / 32768.0;
            let eps = 1e-5;
            let eps_q = (eps / (s_x * s_x)).round() as u32;
            let p = LayerNormS16Params {
                gain: &qg,
                bias: &qb,
                eps_q,
                rq_out: Requant::from_f64(s_g / 4096.0 / s_y).unwrap(),
            };
            let mut out = std::vec![0i16; d];
            layernorm_s16(&p, &qx, &mut out).unwrap();
            let x: Vec<f32> = qx.iter().map(|&q| (q as f64 * s_x) as f32).collect();
            let g: Vec<f32> = qg.iter().map(|&q| (q as f64 * s_g) as f32).collect();
            let b: Vec<f32> = qb
                .iter()
                .map(|&q| (q as f64 * s_g / 4096.0) as f32)
                .collect();
            let mut y = std::vec![0f32; d];
            layernorm_f32(&x, &g, &b, (eps_q as f64 * s_x * s_x) as f32, &mut y);
            for i in 0..d {
                let got = out[i] as f64 * s_y;
                let bound = s_y / 2.0 + g[i].abs() as f64 * 2f64.powi(-12) + 1e-4;
                assert!(
                    (got - y[i] as f64).abs() <= bound,
                    "i={i}: {got} vs {}",
                    y[i]
                );
            }
        }
    }
}
