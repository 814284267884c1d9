//! BU pseudo-queries (model.md §2.2): `q[n] = Σ_hw m[n, hw] · f[hw, :]`, one
//! matrix product per frame.
use super::Scalar;
use faer::Par;

/// `q[rows, d] = m[rows, hw] · f[hw, d]` (overwrites `q`).
pub fn forward<S: Scalar>(m: &[S], f: &[S], rows: usize, hw: usize, d: usize, q: &mut [S]) {
    S::gemm(q, false, m, false, f, false, rows, d, hw, Par::Seq);
}

/// Adds `dm += dq · fᵀ` and `df += mᵀ · dq`.
#[allow(clippy::too_many_arguments)]
pub fn backward<S: Scalar>(
    m: &[S],
    f: &[S],
    dq: &[S],
    rows: usize,
    hw: usize,
    d: usize,
    dm: &mut [S],
    df: &mut [S],
) {
    S::gemm(dm, true, dq, false, f, true, rows, hw, d, Par::Seq);
    S::gemm(df, true, m, true, dq, false, hw, d, rows, Par::Seq);
}
