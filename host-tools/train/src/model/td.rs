//! The TD branch (model.md §1, §2.3, §2.5): the TD head on the trunk, the query
//! MLP on the previous shared state, and the A² attention step of the
//! amalgamated queries on this tick's `f_TD`. The head runs over every frame;
//! the query MLP and the attention run per tick inside the recurrent loop.
use super::cnn::conv_bwd;
use super::fusion::lin_bwd;
use super::weights::{G, W};
use super::{zeros, Dims};
use crate::ops::activations::{leaky_relu, leaky_relu_backward};
use crate::ops::conv2d::{self, ConvGeom, ConvWs};
use crate::ops::spatial_softmax::{self, Scores};
use crate::ops::{linear, Scalar};
use faer::Par;

/// `f_TD = LeakyReLU(conv(a2))` over every frame, `[N, 32, 32, d]`.
pub(super) fn head_forward<S: Scalar>(
    dm: &Dims,
    w: &W<S>,
    a2: &[S],
    cws: &mut ConvWs<S>,
    par: Par,
) -> Vec<S> {
    let mut ftd = zeros::<S>(dm.n * dm.hw * dm.d);
    conv2d::forward(
        &geom(dm),
        a2,
        dm.n,
        w.td_head.w,
        w.td_head.b,
        &mut ftd,
        cws,
        par,
    );
    leaky_relu(&mut ftd);
    ftd
}

/// Backward of [`head_forward`] from `dftd` (turned into the pre-activation
/// gradient in place), adding into `da2`.
#[allow(clippy::too_many_arguments)]
pub(super) fn head_backward<S: Scalar>(
    dm: &Dims,
    w: &W<S>,
    a2: &[S],
    ftd: &[S],
    dftd: &mut [S],
    da2: &mut [S],
    g: &mut G<S>,
    cws: &mut ConvWs<S>,
    par: Par,
) {
    leaky_relu_backward(ftd, dftd);
    let gtd = geom(dm);
    conv_bwd(
        &w.td_head,
        &mut g.td_head,
        &gtd,
        a2,
        dm.n,
        dftd,
        Some(da2),
        cws,
        par,
    );
}

fn geom(dm: &Dims) -> ConvGeom {
    ConvGeom::new(dm.feat, dm.feat, dm.t2, dm.d, 3, 1, 1)
}

/// The query MLP's activations, per frame.
pub(super) struct Query<S> {
    /// `LeakyReLU(W1 h_s + b1)`, `[N, qh]`.
    pub(super) q1: Vec<S>,
    /// `q_TD`, `[N, n_td, d]`.
    pub(super) qtd: Vec<S>,
}

impl<S: Scalar> Query<S> {
    pub(super) fn new(dm: &Dims) -> Self {
        Query {
            q1: zeros(dm.n * dm.qh),
            qtd: zeros(dm.n * dm.ntd * dm.d),
        }
    }

    /// Tick `t`'s TD queries from the previous shared state `hs_prev` (`[B, hs]`).
    pub(super) fn forward(&mut self, dm: &Dims, w: &W<S>, t: usize, hs_prev: &[S]) {
        let (b, qh, nq) = (dm.b, dm.qh, dm.ntd * dm.d);
        let (f0, f1) = (t * b, (t + 1) * b);
        let q1 = &mut self.q1[f0 * qh..f1 * qh];
        linear::forward(hs_prev, b, w.query1.w, w.query1.b, q1, Par::Seq);
        leaky_relu(q1);
        let qtd = &mut self.qtd[f0 * nq..f1 * nq];
        linear::forward(q1, b, w.query2.w, w.query2.b, qtd, Par::Seq);
    }

    /// Backward of tick `t`: `dqtd` (`[B, n_td, d]`) into the weights and into
    /// `dhs_prev`; `dq1` is scratch (`[B, qh]`).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn backward(
        &self,
        dm: &Dims,
        w: &W<S>,
        t: usize,
        hs_prev: &[S],
        dqtd: &[S],
        dq1: &mut [S],
        dhs_prev: &mut [S],
        g: &mut G<S>,
    ) {
        let (b, qh) = (dm.b, dm.qh);
        let q1 = &self.q1[t * b * qh..(t + 1) * b * qh];
        dq1.iter_mut().for_each(|v| *v = S::zero());
        lin_bwd(&w.query2, &mut g.query2, q1, b, dqtd, Some(&mut *dq1));
        leaky_relu_backward(q1, dq1);
        lin_bwd(&w.query1, &mut g.query1, hs_prev, b, dq1, Some(dhs_prev));
    }
}

/// The A² step's activations, per frame.
pub(super) struct Attend<S> {
    pub(super) view: Scores,
    /// `1 / (√d · τ_TD)`.
    pub(super) scale: S,
    /// `q_A · f_TD`, `[N, n_td, hw]`.
    pub(super) scores: Vec<S>,
    /// TD attention maps, `[N, n_td, hw]`.
    pub(super) atd: Vec<S>,
    /// `pt_TD`, `[N, n_td, 2]`.
    pub(super) pttd: Vec<S>,
}

impl<S: Scalar> Attend<S> {
    pub(super) fn new(dm: &Dims, tau_td: S) -> Self {
        let (n, ntd, hw) = (dm.n, dm.ntd, dm.hw);
        Attend {
            view: Scores {
                rows: ntd,
                h: dm.feat,
                w: dm.feat,
                rs: hw,
                ps: 1,
            },
            scale: S::one() / ((S::from_f64(dm.d as f64)).sqrt() * tau_td),
            scores: zeros(n * ntd * hw),
            atd: zeros(n * ntd * hw),
            pttd: zeros(n * ntd * 2),
        }
    }

    /// Tick `t`: the TD maps and points of the amalgamated queries `qa` (all frames).
    pub(super) fn forward(&mut self, dm: &Dims, t: usize, qa: &[S], ftd: &[S]) {
        let (ntd, hw, d) = (dm.ntd, dm.hw, dm.d);
        for f in t * dm.b..(t + 1) * dm.b {
            let sc = &mut self.scores[f * ntd * hw..(f + 1) * ntd * hw];
            S::gemm(
                sc,
                false,
                &qa[f * ntd * d..(f + 1) * ntd * d],
                false,
                &ftd[f * hw * d..(f + 1) * hw * d],
                true,
                ntd,
                hw,
                d,
                Par::Seq,
            );
            spatial_softmax::forward(
                &self.view,
                sc,
                self.scale,
                &mut self.atd[f * ntd * hw..(f + 1) * ntd * hw],
                &mut self.pttd[f * ntd * 2..(f + 1) * ntd * 2],
            );
        }
    }

    /// Backward of tick `t` from `dpttd` (all frames): writes `dqa` (`[B, n_td, d]`),
    /// adds into `dftd` and `∂L/∂scale` into `dscale`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn backward(
        &self,
        dm: &Dims,
        t: usize,
        qa: &[S],
        ftd: &[S],
        dpttd: &[S],
        dqa: &mut [S],
        dftd: &mut [S],
        dscore: &mut [S],
        tmp: &mut [S],
        dscale: &mut S,
    ) {
        let (ntd, hw, d) = (dm.ntd, dm.hw, dm.d);
        for bi in 0..dm.b {
            let f = t * dm.b + bi;
            dscore.iter_mut().for_each(|v| *v = S::zero());
            *dscale += spatial_softmax::backward(
                &self.view,
                &self.scores[f * ntd * hw..(f + 1) * ntd * hw],
                self.scale,
                &self.atd[f * ntd * hw..(f + 1) * ntd * hw],
                None,
                &dpttd[f * 2 * ntd..(f + 1) * 2 * ntd],
                dscore,
                tmp,
            );
            S::gemm(
                &mut dqa[bi * ntd * d..(bi + 1) * ntd * d],
                false,
                dscore,
                false,
                &ftd[f * hw * d..(f + 1) * hw * d],
                false,
                ntd,
                d,
                hw,
                Par::Seq,
            );
            S::gemm(
                &mut dftd[f * hw * d..(f + 1) * hw * d],
                true,
                dscore,
                true,
                &qa[f * ntd * d..(f + 1) * ntd * d],
                false,
                hw,
                d,
                ntd,
                Par::Seq,
            );
        }
    }
}
