//! The CNN's shared trunk (model.md §1): two convolutions with LeakyReLU, over
//! every frame of the batch at once. The two heads on it are the BU head
//! ([`super::bu`]) and the TD head ([`super::td`]).
use super::weights::{Lin, G, W};
use super::{zeros, Dims};
use crate::ops::activations::{leaky_relu, leaky_relu_backward};
use crate::ops::conv2d::{self, ConvGeom, ConvWs};
use crate::ops::Scalar;
use faer::Par;

/// What the trunk's backward reads.
pub(super) struct Trunk<S> {
    g1: ConvGeom,
    g2: ConvGeom,
    /// `LeakyReLU(conv1(x))`, `[N, 32, 32, t1]`.
    pub(super) a1: Vec<S>,
    /// `LeakyReLU(conv2(a1))`, `[N, 32, 32, t2]`: both heads' input.
    pub(super) a2: Vec<S>,
}

/// The trunk over the `N` frames of `x` (`[N, img, img, 3]`).
pub(super) fn forward<S: Scalar>(
    dm: &Dims,
    w: &W<S>,
    x: &[S],
    cws: &mut ConvWs<S>,
    par: Par,
) -> Trunk<S> {
    let (n, hw) = (dm.n, dm.hw);
    let g1 = ConvGeom::new(dm.img, dm.img, 3, dm.t1, 3, 2, 1);
    let g2 = ConvGeom::new(dm.feat, dm.feat, dm.t1, dm.t2, 3, 1, 1);
    let mut a1 = zeros::<S>(n * hw * dm.t1);
    conv2d::forward(&g1, x, n, w.trunk1.w, w.trunk1.b, &mut a1, cws, par);
    leaky_relu(&mut a1);
    let mut a2 = zeros::<S>(n * hw * dm.t2);
    conv2d::forward(&g2, &a1, n, w.trunk2.w, w.trunk2.b, &mut a2, cws, par);
    leaky_relu(&mut a2);
    Trunk { g1, g2, a1, a2 }
}

/// Backward of [`forward`] from `da2` (the heads' gradient on `a2`, consumed).
#[allow(clippy::too_many_arguments)]
pub(super) fn backward<S: Scalar>(
    dm: &Dims,
    w: &W<S>,
    tape: &Trunk<S>,
    x: &[S],
    mut da2: Vec<S>,
    g: &mut G<S>,
    cws: &mut ConvWs<S>,
    par: Par,
) {
    let n = dm.n;
    leaky_relu_backward(&tape.a2, &mut da2);
    let mut da1 = zeros::<S>(tape.a1.len());
    let (g1, g2) = (&tape.g1, &tape.g2);
    conv_bwd(
        &w.trunk2,
        &mut g.trunk2,
        g2,
        &tape.a1,
        n,
        &da2,
        Some(&mut da1),
        cws,
        par,
    );
    leaky_relu_backward(&tape.a1, &mut da1);
    conv_bwd(&w.trunk1, &mut g.trunk1, g1, x, n, &da1, None, cws, par);
}

/// Convolution backward into a weight's gradient view (adds into `dx`).
#[allow(clippy::too_many_arguments)]
pub(super) fn conv_bwd<S: Scalar>(
    w: &Lin<&[S]>,
    g: &mut Lin<&mut [S]>,
    geom: &ConvGeom,
    x: &[S],
    n: usize,
    dy: &[S],
    dx: Option<&mut [S]>,
    ws: &mut ConvWs<S>,
    par: Par,
) {
    conv2d::backward(geom, x, n, w.w, dy, dx, g.w, g.b, ws, par);
}
