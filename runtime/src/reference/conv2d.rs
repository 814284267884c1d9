//! f32 3×3 convolution (padding 1, stride 1 or 2) of the reference path, in
//! the kernel's layouts: HWC activations, OHWI weights (see
//! `kernels::conv2d_s8`). Plain loops: a 3×3 window has no matrix shape that
//! nalgebra would serve without an im2col buffer, which would need allocation
//! or a second large static.
//!
//! Accuracy: f32 summation over `9·C_in ≤ 288` taps, relative error
//! ≲ `288·2^−24 ≈ 2·10^−5` of `Σ|w·x|`.

use super::activations::leaky_relu_f32;

/// Shape of one f32 convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dF32Shape {
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// Input channels.
    pub in_c: usize,
    /// Output channels.
    pub out_c: usize,
    /// Stride, 1 or 2.
    pub stride: usize,
}

impl Conv2dF32Shape {
    /// Output height.
    pub const fn out_h(&self) -> usize {
        (self.in_h - 1) / self.stride + 1
    }
    /// Output width.
    pub const fn out_w(&self) -> usize {
        (self.in_w - 1) / self.stride + 1
    }
}

/// `y = leaky?(conv3x3(x, w) + b)`, HWC in/out, OHWI weights; lengths
/// debug-asserted.
pub fn conv2d_3x3_f32(
    s: &Conv2dF32Shape,
    x: &[f32],
    w: &[f32],
    b: &[f32],
    leaky: Option<f32>,
    y: &mut [f32],
) {
    let (oh, ow) = (s.out_h(), s.out_w());
    debug_assert!(x.len() == s.in_h * s.in_w * s.in_c && w.len() == s.out_c * 9 * s.in_c);
    debug_assert!(b.len() == s.out_c && y.len() == oh * ow * s.out_c);
    for oy in 0..oh {
        for ox in 0..ow {
            for o in 0..s.out_c {
                let mut acc = b[o];
                for ky in 0..3 {
                    let iy = oy * s.stride + ky;
                    if iy == 0 || iy > s.in_h {
                        continue; // padding row (iy − 1 outside the image)
                    }
                    for kx in 0..3 {
                        let ix = ox * s.stride + kx;
                        if ix == 0 || ix > s.in_w {
                            continue;
                        }
                        let xr = &x[((iy - 1) * s.in_w + ix - 1) * s.in_c..][..s.in_c];
                        let wr = &w[((o * 3 + ky) * 3 + kx) * s.in_c..][..s.in_c];
                        acc += xr.iter().zip(wr).map(|(a, b)| a * b).sum::<f32>();
                    }
                }
                y[(oy * ow + ox) * s.out_c + o] = match leaky {
                    Some(sl) => leaky_relu_f32(acc, sl),
                    None => acc,
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::Requant;
    use crate::kernels::conv2d_s8::{conv2d_3x3_s8, Conv2dS8Params};
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// The int8 kernel and this f32 path on the same dequantized data, at the
    /// trunk-1 shape (64×64×3 → 32×32×16, stride 2, LeakyReLU 0.3): they differ
    /// by the output rounding plus the slope rounding, ≤ 1.5 output LSB
    /// (+ f32 noise).
    #[test]
    fn conv_s8_matches_f32_reference_within_1_5_lsb_at_trunk1_shape() {
        let mut rng = SmallRng::seed_from_u64(61);
        let s = Conv2dF32Shape {
            in_h: 64,
            in_w: 64,
            in_c: 3,
            out_c: 16,
            stride: 2,
        };
        let qx: Vec<i8> = (0..64 * 64 * 3).map(|_| rng.gen()).collect();
        let qw: Vec<i8> = (0..16 * 27).map(|_| rng.gen()).collect();
        let qb: Vec<i32> = (0..16).map(|_| rng.gen_range(-3000..3000)).collect();
        let (s_x, z_x) = (1.0 / 255.0, -128i32);
        let s_w: Vec<f64> = (0..16).map(|_| rng.gen_range(0.002..0.01)).collect();
        let (s_y, z_y) = (0.02, -20i32);
        let rq: Vec<Requant> = s_w
            .iter()
            .map(|sw| Requant::from_f64(s_x * sw / s_y).unwrap())
            .collect();
        let p = Conv2dS8Params {
            in_h: 64,
            in_w: 64,
            in_c: 3,
            out_c: 16,
            stride: 2,
            input_zp: z_x,
            output_zp: z_y,
            leaky: Some(Requant::from_f64(0.3).unwrap()),
        };
        let mut out = std::vec![0i8; p.output_len()];
        conv2d_3x3_s8(&p, &qx, &qw, &qb, rq[..].into(), &mut out).unwrap();
        let x: Vec<f32> = qx
            .iter()
            .map(|&q| ((q as i32 - z_x) as f64 * s_x) as f32)
            .collect();
        let w: Vec<f32> = (0..qw.len())
            .map(|k| (qw[k] as f64 * s_w[k / 27]) as f32)
            .collect();
        let b: Vec<f32> = (0..16)
            .map(|o| (qb[o] as f64 * s_x * s_w[o]) as f32)
            .collect();
        let mut y = std::vec![0f32; out.len()];
        conv2d_3x3_f32(&s, &x, &w, &b, Some(0.3), &mut y);
        let mut checked = 0;
        for k in 0..out.len() {
            if out[k] == i8::MIN || out[k] == i8::MAX {
                continue; // saturated
            }
            checked += 1;
            let got = (out[k] as i32 - z_y) as f64 * s_y;
            assert!(
                (got - y[k] as f64).abs() <= 1.5 * s_y + 1e-5,
                "output {k}: {got} vs {}",
                y[k]
            );
        }
        assert!(
            checked > out.len() / 2,
            "too many saturated outputs: the test would be vacuous"
        );
    }
}
