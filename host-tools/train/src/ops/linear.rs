//! Fully connected layer `y = x Wᵀ + b`, `W` in PyTorch's `[out, in]` layout,
//! batched over rows.
use super::{add_bias, add_row_sums, Scalar};
use faer::Par;

/// `y[rows, out] = x[rows, in] · Wᵀ + b` (overwrites `y`).
pub fn forward<S: Scalar>(x: &[S], rows: usize, w: &[S], b: &[S], y: &mut [S], par: Par) {
    let (out, inp) = (b.len(), w.len() / b.len());
    S::gemm(y, false, x, false, w, true, rows, out, inp, par);
    add_bias(&mut y[..rows * out], b);
}

/// Gradients of [`forward`]: adds into `dw`, `db` and (if given) `dx`.
#[allow(clippy::too_many_arguments)]
pub fn backward<S: Scalar>(
    x: &[S],
    rows: usize,
    w: &[S],
    dy: &[S],
    dx: Option<&mut [S]>,
    dw: &mut [S],
    db: &mut [S],
    par: Par,
) {
    let (out, inp) = (db.len(), w.len() / db.len());
    S::gemm(dw, true, dy, true, x, false, out, inp, rows, par);
    add_row_sums(&dy[..rows * out], out, db);
    if let Some(dx) = dx {
        S::gemm(dx, true, dy, false, w, false, rows, inp, out, par);
    }
}
