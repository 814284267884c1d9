//! One LSTM cell step (PyTorch gate order i, f, g, o; one bias), batched over
//! rows. The caller stores each tick's input, gates and cell state, runs the
//! cell backward in reverse time (BPTT) and forms the weight gradients with one
//! matrix product over all ticks afterwards ([`weight_grads`]).
use super::activations::sigmoid1;
use super::Scalar;
use faer::Par;

/// `gates = x Wihᵀ + h Whhᵀ + b` → activated gates (i, f, g, o), new `c`, new `h`.
/// `gates` is `[rows, 4h]`, stored activated for backward.
#[allow(clippy::too_many_arguments)]
pub fn forward<S: Scalar>(
    x: &[S],
    h_prev: &[S],
    c_prev: &[S],
    wih: &[S],
    whh: &[S],
    b: &[S],
    rows: usize,
    gates: &mut [S],
    c: &mut [S],
    h: &mut [S],
) {
    let g4 = b.len();
    let hd = g4 / 4;
    let inp = wih.len() / g4;
    S::gemm(gates, false, x, false, wih, true, rows, g4, inp, Par::Seq);
    S::gemm(
        gates,
        true,
        h_prev,
        false,
        whh,
        true,
        rows,
        g4,
        hd,
        Par::Seq,
    );
    for r in 0..rows {
        let gr = &mut gates[r * g4..(r + 1) * g4];
        for j in 0..g4 {
            gr[j] += b[j];
        }
        for j in 0..hd {
            let i = sigmoid1(gr[j]);
            let f = sigmoid1(gr[hd + j]);
            let gg = gr[2 * hd + j].tanh();
            let o = sigmoid1(gr[3 * hd + j]);
            gr[j] = i;
            gr[hd + j] = f;
            gr[2 * hd + j] = gg;
            gr[3 * hd + j] = o;
            let cn = f * c_prev[r * hd + j] + i * gg;
            c[r * hd + j] = cn;
            h[r * hd + j] = o * cn.tanh();
        }
    }
}

/// Backward of one step: from `dh`, `dc` (the carried cell gradient, updated in
/// place to the gradient of `c_prev`), writes the pre-activation gate gradients
/// `dgates`, and adds into `dx` and `dh_prev`.
#[allow(clippy::too_many_arguments)]
pub fn backward<S: Scalar>(
    gates: &[S],
    c_prev: &[S],
    c: &[S],
    wih: &[S],
    whh: &[S],
    rows: usize,
    dh: &[S],
    dc: &mut [S],
    dgates: &mut [S],
    dx: &mut [S],
    dh_prev: &mut [S],
) {
    let g4 = gates.len() / rows;
    let hd = g4 / 4;
    let inp = wih.len() / g4;
    for r in 0..rows {
        let gr = &gates[r * g4..(r + 1) * g4];
        let dg = &mut dgates[r * g4..(r + 1) * g4];
        for j in 0..hd {
            let (i, f, gg, o) = (gr[j], gr[hd + j], gr[2 * hd + j], gr[3 * hd + j]);
            let tc = c[r * hd + j].tanh();
            let dhj = dh[r * hd + j];
            let dcj = dc[r * hd + j] + dhj * o * (S::one() - tc * tc);
            dg[j] = dcj * gg * i * (S::one() - i);
            dg[hd + j] = dcj * c_prev[r * hd + j] * f * (S::one() - f);
            dg[2 * hd + j] = dcj * i * (S::one() - gg * gg);
            dg[3 * hd + j] = dhj * tc * o * (S::one() - o);
            dc[r * hd + j] = dcj * f;
        }
    }
    S::gemm(dx, true, dgates, false, wih, false, rows, inp, g4, Par::Seq);
    S::gemm(
        dh_prev,
        true,
        dgates,
        false,
        whh,
        false,
        rows,
        hd,
        g4,
        Par::Seq,
    );
}

/// Weight gradients over all ticks at once: `dWih += dGᵀ X`, `dWhh += dGᵀ H_prev`,
/// `db += Σ dG`, with `rows` = ticks × batch rows.
#[allow(clippy::too_many_arguments)]
pub fn weight_grads<S: Scalar>(
    dgates: &[S],
    x: &[S],
    h_prev: &[S],
    rows: usize,
    dwih: &mut [S],
    dwhh: &mut [S],
    db: &mut [S],
    par: Par,
) {
    let g4 = db.len();
    let hd = g4 / 4;
    let inp = dwih.len() / g4;
    S::gemm(dwih, true, dgates, true, x, false, g4, inp, rows, par);
    S::gemm(dwhh, true, dgates, true, h_prev, false, g4, hd, rows, par);
    super::add_row_sums(&dgates[..rows * g4], g4, db);
}
