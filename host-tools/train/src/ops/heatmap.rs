//! Inverse spatial softmax (model.md §4): a Gaussian heatmap per point,
//! `H_n(pos) = exp(−‖pos − p_n‖² / σ²)`, summed over the points, on an `h×w`
//! grid in the one coordinate convention.
//!
//! The Gaussian is separable, `exp(−dx²/σ²)·exp(−dy²/σ²)`, so a point costs
//! `h + w` exponentials, not `h·w`.
use super::Scalar;
use a3rnn_runtime::coords::pos_f32;

/// Per-point row and column factors: `ey[n·h + r]`, `ex[n·w + c]`.
fn factors<S: Scalar>(pts: &[S], h: usize, w: usize, sigma2: S, ey: &mut Vec<S>, ex: &mut Vec<S>) {
    let inv = S::one() / sigma2;
    let floor = S::from_f64(super::EXP_FLOOR);
    // Exactly 0 far from the point (a narrow σ² would otherwise make subnormals).
    let gauss = |d: S| {
        let z = -(d * d) * inv;
        if z < floor {
            S::zero()
        } else {
            z.exp()
        }
    };
    let n = pts.len() / 2;
    ey.clear();
    ex.clear();
    for q in pts.chunks_exact(2).take(n) {
        for r in 0..h {
            let d = S::from_f64(pos_f32(r, h) as f64) - q[1];
            ey.push(gauss(d));
        }
        for c in 0..w {
            let d = S::from_f64(pos_f32(c, w) as f64) - q[0];
            ex.push(gauss(d));
        }
    }
}

/// Scratch of the heatmap (reused between calls).
#[derive(Clone, Debug, Default)]
pub struct HeatWs<S> {
    ey: Vec<S>,
    ex: Vec<S>,
}

/// `out[p] = Σ_n exp(−‖pos_p − pts[n]‖² / σ²)` (overwrites `out`, `h·w` long).
pub fn forward<S: Scalar>(
    pts: &[S],
    h: usize,
    w: usize,
    sigma2: S,
    out: &mut [S],
    ws: &mut HeatWs<S>,
) {
    factors(pts, h, w, sigma2, &mut ws.ey, &mut ws.ex);
    let n = pts.len() / 2;
    out[..h * w].iter_mut().for_each(|v| *v = S::zero());
    for k in 0..n {
        for r in 0..h {
            let y = ws.ey[k * h + r];
            let row = &mut out[r * w..(r + 1) * w];
            for (o, &x) in row.iter_mut().zip(&ws.ex[k * w..(k + 1) * w]) {
                *o += y * x;
            }
        }
    }
}

/// Adds `∂L/∂pts` from `dout` (`h·w` long).
pub fn backward<S: Scalar>(
    pts: &[S],
    h: usize,
    w: usize,
    sigma2: S,
    dout: &[S],
    dpts: &mut [S],
    ws: &mut HeatWs<S>,
) {
    factors(pts, h, w, sigma2, &mut ws.ey, &mut ws.ex);
    let two_inv = S::from_f64(2.0) / sigma2;
    for (k, q) in pts.chunks_exact(2).enumerate() {
        let (ey, ex) = (&ws.ey[k * h..(k + 1) * h], &ws.ex[k * w..(k + 1) * w]);
        let (mut gx, mut gy) = (S::zero(), S::zero());
        for r in 0..h {
            let dy = S::from_f64(pos_f32(r, h) as f64) - q[1];
            let row = &dout[r * w..(r + 1) * w];
            // Σ_c dH·ex and Σ_c dH·ex·dx along the row.
            let (mut s0, mut s1) = (S::zero(), S::zero());
            for c in 0..w {
                let v = row[c] * ex[c];
                s0 += v;
                s1 += v * (S::from_f64(pos_f32(c, w) as f64) - q[0]);
            }
            gx += ey[r] * s1;
            gy += ey[r] * s0 * dy;
        }
        dpts[2 * k] += gx * two_inv;
        dpts[2 * k + 1] += gy * two_inv;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_narrow_heatmap_is_exact_near_its_point_and_zero_not_subnormal_far_away() {
        let (h, w, s2) = (32, 32, 0.001_f32);
        let pts = [0.1_f32, 0.9];
        let mut out = vec![0.0_f32; h * w];
        forward(&pts, h, w, s2, &mut out, &mut Default::default());
        assert!(
            out.iter().all(|v| *v == 0.0 || v.is_normal()),
            "subnormal weights"
        );
        let mut zeros = 0;
        for r in 0..h {
            for c in 0..w {
                let (dx, dy) = (pos_f32(c, w) - pts[0], pos_f32(r, h) - pts[1]);
                let (gx, gy) = ((-dx * dx / s2).exp(), (-dy * dy / s2).exp());
                let got = out[r * w + c];
                if gx.min(gy) > 1e-12 {
                    assert!((got - gx * gy).abs() <= 1e-6 * gx * gy, "({r},{c}) {got}");
                } else {
                    assert!(got <= 1e-12, "({r},{c}) {got}");
                    zeros += (got == 0.0) as usize;
                }
            }
        }
        assert!(zeros > h * w / 2, "only {zeros} exact zeros");
    }
}
