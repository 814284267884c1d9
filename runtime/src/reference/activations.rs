//! f32 activations of the reference path: sigmoid, tanh, LeakyReLU.
//!
//! Accuracy: `exp`/`tanh` come from libm through nalgebra's `ComplexField`
//! (nalgebra is built with its `libm` feature, so this is `no_std`), within a
//! few f32 ulps (≤ 1.2·10^−7 absolute here). micromath was measured on
//! `[−8, 8]` and is *not* used: its `exp` gives sigmoid errors up to
//! 5.3·10^−4 and tanh up to 1.06·10^−3 (≈ 2^−10), and its `sqrt` 6 %
//! relative — coarser than the int16 kernels it is meant to judge
//! (2^−14 / 2^−13, see `kernels::sigmoid_tanh_s16`).

use nalgebra::ComplexField;

/// Logistic sigmoid, `1/(1 + e^−x)`, f32 (libm).
#[inline]
pub fn sigmoid_f32(x: f32) -> f32 {
    1.0 / (1.0 + ComplexField::exp(-x))
}

/// Hyperbolic tangent, f32 (libm).
#[inline]
pub fn tanh_f32(x: f32) -> f32 {
    ComplexField::tanh(x)
}

/// LeakyReLU with negative slope `slope` (0.3 in model.md).
#[inline]
pub fn leaky_relu_f32(x: f32, slope: f32) -> f32 {
    if x >= 0.0 {
        x
    } else {
        x * slope
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::sigmoid_tanh_s16::{sigmoid_s16, tanh_s16};

    #[test]
    fn f32_activations_are_within_2e_7_of_f64() {
        for i in -8000..=8000 {
            let x = i as f32 / 1000.0;
            let xf = x as f64;
            assert!(
                (sigmoid_f32(x) as f64 - 1.0 / (1.0 + (-xf).exp())).abs() <= 2e-7,
                "sigmoid({x})"
            );
            assert!((tanh_f32(x) as f64 - xf.tanh()).abs() <= 2e-7, "tanh({x})");
        }
        assert_eq!(leaky_relu_f32(-1.0, 0.3), -0.3);
        assert_eq!(leaky_relu_f32(2.0, 0.3), 2.0);
    }

    #[test]
    fn int16_lut_activations_match_the_f32_reference_within_2_pow_minus_13() {
        for q in i16::MIN..=i16::MAX {
            let x = q as f32 / 4096.0;
            let s = sigmoid_s16(q) as f32 / 32768.0;
            let t = tanh_s16(q) as f32 / 32768.0;
            assert!(
                (s - sigmoid_f32(x)).abs() <= 2f32.powi(-14) + 2e-7,
                "sigmoid q={q}"
            );
            assert!(
                (t - tanh_f32(x)).abs() <= 2f32.powi(-13) + 2e-7,
                "tanh q={q}"
            );
        }
    }
}
