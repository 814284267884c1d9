//! Inverse spatial softmax (model.md §4): a Gaussian heatmap per point,
//! `H_n(pos) = exp(−‖pos − p_n‖² / σ²)`, summed over the points, on an `h×w`
//! grid in the one coordinate convention.
use super::Scalar;
use a3rnn_runtime::coords::pos_f32;

/// `out[p] = Σ_n exp(−‖pos_p − pts[n]‖² / σ²)` (overwrites `out`, `h·w` long).
pub fn forward<S: Scalar>(pts: &[S], h: usize, w: usize, sigma2: S, out: &mut [S]) {
    let inv = S::one() / sigma2;
    for (p, o) in out[..h * w].iter_mut().enumerate() {
        let (x, y) = (S::from_f64(pos_f32(p % w, w) as f64), S::from_f64(pos_f32(p / w, h) as f64));
        let mut s = S::zero();
        for q in pts.chunks_exact(2) {
            let (dx, dy) = (x - q[0], y - q[1]);
            s += (-(dx * dx + dy * dy) * inv).exp();
        }
        *o = s;
    }
}

/// Adds `∂L/∂pts` from `dout` (`h·w` long).
pub fn backward<S: Scalar>(pts: &[S], h: usize, w: usize, sigma2: S, dout: &[S], dpts: &mut [S]) {
    let inv = S::one() / sigma2;
    let two = S::from_f64(2.0);
    for (n, q) in pts.chunks_exact(2).enumerate() {
        let (mut gx, mut gy) = (S::zero(), S::zero());
        for (p, &d) in dout[..h * w].iter().enumerate() {
            let (x, y) = (S::from_f64(pos_f32(p % w, w) as f64), S::from_f64(pos_f32(p / w, h) as f64));
            let (dx, dy) = (x - q[0], y - q[1]);
            let e = (-(dx * dx + dy * dy) * inv).exp() * d * two * inv;
            gx += e * dx;
            gy += e * dy;
        }
        dpts[2 * n] += gx;
        dpts[2 * n + 1] += gy;
    }
}
