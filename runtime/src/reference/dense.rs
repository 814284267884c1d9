//! f32 dense layer of the reference path: `y = W·x + b`, optional LeakyReLU.
//!
//! `W` is row-major `[out][in]` (PyTorch's layout, the same buffer the
//! fixed-point kernel reads). Read as a column-major `in × out` nalgebra view
//! it is `Wᵀ`, so `y = Wᵀᵀ·x` is one `gemv_tr` over borrowed slices — no copy,
//! no allocation, shapes taken from the config at run time. For callers with
//! compile-time shapes, [`dense_static`] is the same on `SMatrix`/`SVector`.
//!
//! Accuracy: f32 summation, relative error ≲ `in_len·2^−24` of `Σ|w·x|`.

use super::activations::leaky_relu_f32;
use nalgebra::{DMatrixView, DVectorView, DVectorViewMut, SMatrix, SVector};

/// `y = leaky?(W·x + b)`; lengths: `w = in_len·out_len`, `x = in_len`,
/// `b = y = out_len` (debug-asserted; nalgebra's view constructors check them too).
pub fn dense_f32(w: &[f32], x: &[f32], b: &[f32], leaky: Option<f32>, y: &mut [f32]) {
    let (n, m) = (x.len(), y.len());
    debug_assert!(w.len() == n * m && b.len() == m);
    y.copy_from_slice(b);
    let wt = DMatrixView::from_slice(w, n, m);
    let xv = DVectorView::from_slice(x, n);
    let mut yv = DVectorViewMut::from_slice(y, m);
    yv.gemv_tr(1.0, &wt, &xv, 1.0);
    if let Some(s) = leaky {
        for v in y.iter_mut() {
            *v = leaky_relu_f32(*v, s);
        }
    }
}

/// [`dense_f32`] with compile-time shapes: `W` is `O × I`.
pub fn dense_static<const O: usize, const I: usize>(
    w: &SMatrix<f32, O, I>,
    x: &SVector<f32, I>,
    b: &SVector<f32, O>,
    leaky: Option<f32>,
) -> SVector<f32, O> {
    let y = w * x + b;
    match leaky {
        Some(s) => y.map(|v| leaky_relu_f32(v, s)),
        None => y,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::Requant;
    use crate::kernels::dense_s16::{dense_s16, DenseS16Params};
    use crate::kernels::dense_s8::{dense_s8, DenseS8Params};
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    #[test]
    fn slice_and_static_dense_agree_with_f64() {
        let mut rng = SmallRng::seed_from_u64(51);
        let w: Vec<f32> = (0..64 * 64).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let x: Vec<f32> = (0..64).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..64).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut y = [0f32; 64];
        dense_f32(&w, &x, &b, Some(0.3), &mut y);
        let ws = SMatrix::<f32, 64, 64>::from_row_slice(&w);
        let ys = dense_static(
            &ws,
            &SVector::from_column_slice(&x),
            &SVector::from_column_slice(&b),
            Some(0.3),
        );
        for r in 0..64 {
            let exact: f64 = b[r] as f64
                + (0..64)
                    .map(|i| w[r * 64 + i] as f64 * x[i] as f64)
                    .sum::<f64>();
            let exact = if exact < 0.0 { 0.3 * exact } else { exact };
            assert!((y[r] as f64 - exact).abs() < 1e-4, "row {r}");
            assert!((ys[r] - y[r]).abs() < 1e-4, "row {r}");
        }
    }

    /// The int8 kernel against this f32 path on the same (dequantized) data:
    /// the only difference is the output rounding, ≤ s_y/2 (+ f32 noise), or
    /// one more LSB where the LeakyReLU slope is rounded.
    #[test]
    fn dense_s8_leaky_matches_f32_reference_within_1_5_output_lsb() {
        let mut rng = SmallRng::seed_from_u64(52);
        let (n, m) = (64usize, 128usize);
        let qw: Vec<i8> = (0..n * m).map(|_| rng.gen()).collect();
        let qx: Vec<i8> = (0..n).map(|_| rng.gen()).collect();
        let qb: Vec<i32> = (0..m).map(|_| rng.gen_range(-20_000..20_000)).collect();
        let (s_x, z_x, z_y) = (0.02f64, -5i32, 3i32);
        let s_w: Vec<f64> = (0..m).map(|_| rng.gen_range(0.001..0.004)).collect();
        let s_y = 0.25;
        let rq: Vec<Requant> = s_w
            .iter()
            .map(|s| Requant::from_f64(s_x * s / s_y).unwrap())
            .collect();
        let p = DenseS8Params {
            in_len: n,
            out_len: m,
            input_zp: z_x,
            output_zp: z_y,
            leaky: Some(Requant::from_f64(0.3).unwrap()),
        };
        let mut out = std::vec![0i8; m];
        dense_s8(&p, &qx, &qw, &qb, rq[..].into(), &mut out).unwrap();
        let w: Vec<f32> = (0..n * m)
            .map(|k| (qw[k] as f64 * s_w[k / n]) as f32)
            .collect();
        let x: Vec<f32> = qx
            .iter()
            .map(|&q| ((q as i32 - z_x) as f64 * s_x) as f32)
            .collect();
        let b: Vec<f32> = (0..m)
            .map(|r| (qb[r] as f64 * s_x * s_w[r]) as f32)
            .collect();
        let mut y = std::vec![0f32; m];
        dense_f32(&w, &x, &b, Some(0.3), &mut y);
        for r in 0..m {
            let got = (out[r] as i32 - z_y) as f64 * s_y;
            if out[r] != i8::MIN && out[r] != i8::MAX {
                assert!(
                    (got - y[r] as f64).abs() <= s_y * 1.5 + 1e-4,
                    "row {r}: {got} vs {}",
                    y[r]
                );
            }
        }
    }

    #[test]
    fn dense_s16_matches_f32_reference_within_half_an_output_lsb() {
        let mut rng = SmallRng::seed_from_u64(53);
        let (n, m) = (96usize, 128usize);
        let qw: Vec<i8> = (0..n * m).map(|_| rng.gen()).collect();
        let qx: Vec<i16> = (0..n).map(|_| rng.gen()).collect();
        let qb: Vec<i32> = (0..m).map(|_| rng.gen_range(-1 << 20..1 << 20)).collect();
        let s_x = 1.0 / 32768.0;
        let s_w: Vec<f64> = (0..m).map(|_| rng.gen_range(0.001..0.004)).collect();
        let s_y = 1.0 / 4096.0;
        let rq: Vec<Requant> = s_w
            .iter()
            .map(|s| Requant::from_f64(s_x * s / s_y).unwrap())
            .collect();
        let mut out = std::vec![0i16; m];
        dense_s16(
            &DenseS16Params {
                in_len: n,
                out_len: m,
            },
            &qx,
            &qw,
            &qb,
            rq[..].into(),
            &mut out,
        )
        .unwrap();
        let w: Vec<f32> = (0..n * m)
            .map(|k| (qw[k] as f64 * s_w[k / n]) as f32)
            .collect();
        let x: Vec<f32> = qx.iter().map(|&q| (q as f64 * s_x) as f32).collect();
        let b: Vec<f32> = (0..m)
            .map(|r| (qb[r] as f64 * s_x * s_w[r]) as f32)
            .collect();
        let mut y = std::vec![0f32; m];
        dense_f32(&w, &x, &b, None, &mut y);
        let saturated = out
            .iter()
            .filter(|&&v| v == i16::MIN || v == i16::MAX)
            .count();
        assert!(
            saturated < m / 4,
            "mostly saturated: the test would be vacuous"
        );
        for r in 0..m {
            let got = out[r] as f64 * s_y;
            if out[r] == i16::MIN || out[r] == i16::MAX {
                continue; // saturated: outside the output format
            }
            assert!(
                (got - y[r] as f64).abs() <= s_y * 0.5 + 1e-5,
                "row {r}: {got} vs {}",
                y[r]
            );
        }
    }
}
