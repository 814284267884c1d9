//! Layer normalisation over the last dimension (PyTorch `LayerNorm`, eps 1e-5,
//! biased variance), batched over rows.
use super::Scalar;

/// PyTorch's default epsilon.
pub const EPS: f64 = 1e-5;

/// `y = (x − μ)/σ · g + b` per row of width `d`; stores `xhat` and `1/σ` for backward.
pub fn forward<S: Scalar>(x: &[S], g: &[S], b: &[S], y: &mut [S], xhat: &mut [S], rstd: &mut [S]) {
    let d = g.len();
    let inv_d = S::from_f64(1.0 / d as f64);
    for (r, row) in x.chunks_exact(d).enumerate() {
        let mu = row.iter().copied().sum::<S>() * inv_d;
        let var = row.iter().map(|&v| (v - mu) * (v - mu)).sum::<S>() * inv_d;
        let rs = S::one() / (var + S::from_f64(EPS)).sqrt();
        rstd[r] = rs;
        for i in 0..d {
            let xh = (row[i] - mu) * rs;
            xhat[r * d + i] = xh;
            y[r * d + i] = xh * g[i] + b[i];
        }
    }
}

/// Gradients of [`forward`]: adds into `dx`, `dg`, `db`.
pub fn backward<S: Scalar>(
    xhat: &[S],
    rstd: &[S],
    g: &[S],
    dy: &[S],
    dx: &mut [S],
    dg: &mut [S],
    db: &mut [S],
) {
    let d = g.len();
    let inv_d = S::from_f64(1.0 / d as f64);
    for (r, dyr) in dy.chunks_exact(d).enumerate() {
        let xh = &xhat[r * d..(r + 1) * d];
        let mut s1 = S::zero();
        let mut s2 = S::zero();
        for i in 0..d {
            dg[i] += dyr[i] * xh[i];
            db[i] += dyr[i];
            let dxh = dyr[i] * g[i];
            s1 += dxh;
            s2 += dxh * xh[i];
        }
        for i in 0..d {
            let dxh = dyr[i] * g[i];
            dx[r * d + i] += rstd[r] * (dxh - s1 * inv_d - xh[i] * s2 * inv_d);
        }
    }
}
