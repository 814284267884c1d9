//! The prediction heads (model.md §3): `p̂_TD`, `p̂_BU` and `ĵ` of the next tick
//! from the modality cells' hidden states, over every tick at once.
use super::hlstm::{CellTape, Hlstm, HlstmGrad};
use super::weights::{Lin, G, W};
use super::{zeros, Dims};
use crate::ops::{linear, Scalar};
use faer::Par;

/// The heads' outputs, per frame.
pub(super) struct Heads<S> {
    /// `p̂_TD`, `[N, n_td, 2]`.
    pub(super) phtd: Vec<S>,
    /// `p̂_BU`, `[N, n_bu, 2]` (empty without a BU branch).
    pub(super) phbu: Vec<S>,
    /// `ĵ`, `[N, joints]` (normalised).
    pub(super) jhat: Vec<S>,
}

/// The cell's hidden states of ticks `0..T` (slots `1..=T`).
fn hidden<'a, S: Scalar>(dm: &Dims, c: &'a CellTape<S>) -> &'a [S] {
    &c.h[dm.b * dm.h..]
}

/// The three heads over every tick.
pub(super) fn forward<S: Scalar>(dm: &Dims, w: &W<S>, cells: &Hlstm<S>, par: Par) -> Heads<S> {
    let n = dm.n;
    let lin = |c: &CellTape<S>, l: &Lin<&[S]>, y: &mut [S]| {
        linear::forward(hidden(dm, c), n, l.w, l.b, y, par);
    };
    let mut phtd = zeros::<S>(n * 2 * dm.ntd);
    lin(&cells.td, &w.head_td, &mut phtd);
    let mut phbu = zeros::<S>(if dm.bu { n * 2 * dm.nbu } else { 0 });
    if dm.bu {
        lin(&cells.bu, &w.head_bu, &mut phbu);
    }
    let mut jhat = zeros::<S>(n * dm.nj);
    lin(&cells.j, &w.head_j, &mut jhat);
    Heads { phtd, phbu, jhat }
}

/// Backward of [`forward`]: the heads' output gradients into their weights
/// and the cells' hidden-state gradients (slots `1..=T`).
#[allow(clippy::too_many_arguments)]
pub(super) fn backward<S: Scalar>(
    dm: &Dims,
    w: &W<S>,
    cells: &Hlstm<S>,
    dphtd: &[S],
    dphbu: &[S],
    djhat: &[S],
    dg: &mut HlstmGrad<S>,
    g: &mut G<S>,
    par: Par,
) {
    let (n, o) = (dm.n, dm.b * dm.h);
    for (c, wl, gl, dy, dh, on) in [
        (
            &cells.td,
            &w.head_td,
            &mut g.head_td,
            dphtd,
            &mut dg.td.dh,
            true,
        ),
        (
            &cells.bu,
            &w.head_bu,
            &mut g.head_bu,
            dphbu,
            &mut dg.bu.dh,
            dm.bu,
        ),
        (
            &cells.j,
            &w.head_j,
            &mut g.head_j,
            djhat,
            &mut dg.j.dh,
            true,
        ),
    ] {
        if on {
            let dh = Some(&mut dh[o..]);
            linear::backward(hidden(dm, c), n, wl.w, dy, dh, gl.w, gl.b, par);
        }
    }
}

/// `out = W_J h_j + b_J` for one sequence: the joint head, written as a plain
/// loop so training and `step` compute the fed-back prediction identically.
pub(super) fn head_j_row<S: Scalar>(w: &[S], bias: &[S], hj: &[S], out: &mut [S]) {
    let h = hj.len();
    for (i, o) in out.iter_mut().enumerate() {
        let mut acc = bias[i];
        for (k, &x) in hj.iter().enumerate() {
            acc += w[i * h + k] * x;
        }
        *o = acc;
    }
}
