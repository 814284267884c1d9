//! f32 softmax, the float twin of [`crate::kernels::softmax_s16`].
//!
//! # Which exp
//! micromath's `F32Ext::exp` is a 4-term series after a base-2 range
//! reduction: relative error 2.4e−3 at worst on [−30, 0] (measured by the test
//! below; its own tests allow 1e−3). That is ~80× the whole error budget of the fixed-point
//! softmax (a Q15 LSB is 3e−5), so comparing against it would hide fixed-point
//! bugs. We use libm's `expf` instead (< 1 ulp), reached through nalgebra's
//! `libm` feature ([`ComplexField::exp`]) — already a runtime dependency, no
//! hand-written exp.

use nalgebra::ComplexField;

/// `exp(x)` in f32 via libm (< 1 ulp; see the module docs).
#[inline]
pub fn exp_f32(x: f32) -> f32 {
    ComplexField::exp(x)
}

/// Softmax of `logits · inv_temp` into `out` (max subtracted first, so no
/// overflow for any finite input). Empty input writes nothing.
pub fn softmax_f32(logits: &[f32], inv_temp: f32, out: &mut [f32]) {
    debug_assert_eq!(logits.len(), out.len());
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for (o, &x) in out.iter_mut().zip(logits) {
        *o = exp_f32((x - max) * inv_temp);
        sum += *o;
    }
    if sum > 0.0 {
        let inv = 1.0 / sum;
        for o in out.iter_mut() {
            *o *= inv;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::softmax_s16::{logit_requant, softmax_s16, PRE_SHIFT_I32};
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    #[test]
    fn libm_exp_is_within_2_ulp_of_f64_and_micromath_is_too_coarse_for_these_tests() {
        use micromath::F32Ext;
        let (mut worst_libm, mut worst_micro) = (0.0f64, 0.0f64);
        let mut x = -30.0f32;
        while x <= 0.0 {
            let want = (x as f64).exp();
            worst_libm = worst_libm.max((exp_f32(x) as f64 - want).abs() / want);
            worst_micro = worst_micro.max((F32Ext::exp(x) as f64 - want).abs() / want);
            x += 1.0 / 512.0;
        }
        std::eprintln!("exp relative error: libm {worst_libm:e}, micromath {worst_micro:e}");
        assert!(worst_libm <= 2.0 * f32::EPSILON as f64);
        // The fixed-point softmax is good to ~3e-5 (a Q15 LSB); a float
        // reference must be far better than that to judge it.
        assert!(worst_micro > 1e-4);
    }

    #[test]
    fn softmax_f32_sums_to_one_and_orders_like_its_logits() {
        let logits = [1.0f32, 3.0, 2.0, -5.0];
        let mut out = [0.0f32; 4];
        softmax_f32(&logits, 0.7, &mut out);
        assert!((out.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(out[1] > out[2] && out[2] > out[0] && out[0] > out[3]);
    }

    #[test]
    fn fixed_softmax_s16_matches_softmax_f32_to_within_0_6_lsb() {
        let mut rng = SmallRng::seed_from_u64(51);
        let mut worst = 0.0f32;
        for _ in 0..500 {
            let n = rng.gen_range(1..=64);
            let logits: Vec<i32> = (0..n).map(|_| rng.gen_range(-1 << 20..1 << 20)).collect();
            let r = 10f64.powf(rng.gen_range(-7.0..-4.0));
            let rq = logit_requant(r, PRE_SHIFT_I32).unwrap();
            let mut fixed = std::vec![0i16; n];
            softmax_s16(&logits, rq, &mut fixed).unwrap();
            // Same data in float: the logits in their real unit.
            let lf: Vec<f32> = logits.iter().map(|&x| (x as f64 * r) as f32).collect();
            let mut float = std::vec![0.0f32; n];
            softmax_f32(&lf, 1.0, &mut float);
            for (&q, &p) in fixed.iter().zip(&float) {
                worst = worst.max((q as f32 - (p * 32768.0).min(32767.0)).abs());
            }
        }
        std::eprintln!("softmax fixed vs f32 worst {worst} LSB");
        assert!(worst <= 0.6, "worst {worst} LSB");
    }
}
