//! The loss of model.md §5: the terms (one type, [`Terms`], indexed by
//! [`term`]), their weights from the switches and α, β, and each term's value
//! with its gradient on what it compares.
use super::decoders::Foveal;
use super::{zeros, BatchData, Dims, MOVE_MARGIN};
use crate::api::LossTerms;
use crate::ops::{losses, Scalar};
use a3rnn_runtime::config::{LossSwitches, ModelConfig};

/// The loss terms in [`LossTerms`] order.
pub const N_TERMS: usize = 8;
/// Index of each term in a weight array.
pub mod term {
    /// L_body.
    pub const BODY: usize = 0;
    /// Peripheral reconstruction.
    pub const REC_PER: usize = 1;
    /// Foveal reconstruction, encoder side.
    pub const FOV_ENC: usize = 2;
    /// Foveal reconstruction, decoder side.
    pub const FOV_DEC: usize = 3;
    /// Coordinate consistency.
    pub const REG_COORD: usize = 4;
    /// TD foveal consistency.
    pub const REG_FOV: usize = 5;
    /// Movement hinge.
    pub const REG_MOVE: usize = 6;
    /// Bounds.
    pub const REG_BOUNDS: usize = 7;
}

/// Per-term weights in the total (0 = off), from the switches, α and β.
pub fn term_weights(cfg: &ModelConfig, s: &LossSwitches, alpha: f64, beta: f64) -> [f64; N_TERMS] {
    let on = |b: bool, w: f64| if b { w } else { 0.0 };
    let mut w = [0.0; N_TERMS];
    w[term::BODY] = on(s.body, 1.0);
    w[term::REC_PER] = on(s.peripheral, alpha);
    w[term::FOV_ENC] = on(s.foveal, alpha);
    w[term::FOV_DEC] = on(s.foveal, alpha);
    w[term::REG_COORD] = on(s.consistency, beta);
    // A²RNN's consistency is on TD coordinates only (model.md §6).
    w[term::REG_FOV] = on(s.consistency && s.foveal && cfg.variant.has_bu(), beta);
    w[term::REG_MOVE] = on(s.spatial, beta);
    w[term::REG_BOUNDS] = on(s.spatial, beta);
    w
}

/// The values of the loss terms (f64), indexed by [`term`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Terms(pub [f64; N_TERMS]);

impl std::ops::Index<usize> for Terms {
    type Output = f64;
    fn index(&self, i: usize) -> &f64 {
        &self.0[i]
    }
}

impl std::ops::IndexMut<usize> for Terms {
    fn index_mut(&mut self, i: usize) -> &mut f64 {
        &mut self.0[i]
    }
}

impl Terms {
    /// `Σ weight · term`.
    pub fn total(&self, weights: &[f64; N_TERMS]) -> f64 {
        self.0.iter().zip(weights).map(|(a, b)| a * b).sum()
    }

    /// The harness's record of the terms (f32) with the weighted `total`.
    pub fn loss_terms(&self, total: f64) -> LossTerms {
        let t = self.0.map(|v| v as f32);
        LossTerms {
            body: t[term::BODY],
            rec_per: t[term::REC_PER],
            rec_fov_enc: t[term::FOV_ENC],
            rec_fov_dec: t[term::FOV_DEC],
            reg_coord: t[term::REG_COORD],
            reg_fov: t[term::REG_FOV],
            reg_move: t[term::REG_MOVE],
            reg_bounds: t[term::REG_BOUNDS],
            total: total as f32,
        }
    }
}

/// The loss's gradients on what the terms compare (all frames).
pub(super) struct LossGrads<S> {
    /// On the joint predictions.
    pub(super) djhat: Vec<S>,
    /// On `pt_TD`, `pt_BU`.
    pub(super) dpttd: Vec<S>,
    pub(super) dptbu: Vec<S>,
    /// On the predicted points `p̂_TD`, `p̂_BU`.
    pub(super) dphtd: Vec<S>,
    pub(super) dphbu: Vec<S>,
    /// On each foveal side's output and target.
    pub(super) dfo: [Vec<S>; 2],
    pub(super) dtg: [Vec<S>; 2],
}

/// What the terms compare (all frames).
pub(super) struct Compared<'a, S> {
    pub(super) jhat: &'a [S],
    pub(super) pttd: &'a [S],
    pub(super) ptbu: &'a [S],
    pub(super) phtd: &'a [S],
    pub(super) phbu: &'a [S],
    pub(super) fov: &'a Foveal<S>,
}

impl<S: Scalar> LossGrads<S> {
    /// Zeros, the foveal ones empty until [`LossGrads::size_foveal`].
    pub(super) fn new(dm: &Dims, ptbu_len: usize, phbu_len: usize) -> Self {
        LossGrads {
            djhat: zeros(dm.n * dm.nj),
            dpttd: zeros(dm.n * 2 * dm.ntd),
            dptbu: zeros(ptbu_len),
            dphtd: zeros(dm.n * 2 * dm.ntd),
            dphbu: zeros(phbu_len),
            dfo: Default::default(),
            dtg: Default::default(),
        }
    }

    /// Zeros like the foveal outputs and targets.
    pub(super) fn size_foveal(&mut self, fov: &Foveal<S>) {
        let [f0, f1] = &fov.sides;
        self.dfo = [zeros(f0.out.len()), zeros(f1.out.len())];
        self.dtg = [zeros(f0.target.len()), zeros(f1.target.len())];
    }
}

/// Every term but the peripheral one (fused with its decoder) into `terms`, and
/// its gradient (times its weight) into `lg`. Targets are at tick `t + 1`.
pub(super) fn compute<S: Scalar>(
    dm: &Dims,
    wt: &[f64; N_TERMS],
    data: &BatchData<S>,
    c: &Compared<S>,
    terms: &mut Terms,
    lg: &mut LossGrads<S>,
) {
    let (b, nj, ntd, nbu) = (dm.b, dm.nj, dm.ntd, dm.nbu);
    let nr = (dm.t - 1) * b;
    if nr == 0 {
        return;
    }
    let ws = |i: usize| S::from_f64(wt[i]);
    let want = |i: usize| wt[i] != 0.0;
    if want(term::BODY) {
        let (dj, tgt) = (&mut lg.djhat[..nr * nj], &data.joints[b * nj..]);
        terms[term::BODY] =
            losses::mse(&c.jhat[..nr * nj], tgt, ws(term::BODY), Some(dj), None).to_f64();
    }
    if c.fov.on {
        let [o0, o1] = &c.fov.sides;
        let [d0, d1] = &mut lg.dfo;
        let [t0, t1] = &mut lg.dtg;
        let mut mse = |k: usize, a: &[S], b: &[S], da: &mut [S], db: &mut [S]| {
            if want(k) {
                terms[k] = losses::mse(a, b, ws(k), Some(da), Some(db)).to_f64();
            }
        };
        mse(term::FOV_ENC, &o0.out, &o0.target, d0, t0);
        mse(term::FOV_DEC, &o1.out, &o1.target, d1, t1);
        mse(term::REG_FOV, &o0.out, &o1.out, d0, d1);
    }
    if want(term::REG_COORD) {
        let (pred, tgt, dpred, dtgt) = if dm.bu {
            (
                &c.phbu[..nr * 2 * nbu],
                &c.ptbu[b * 2 * nbu..],
                &mut lg.dphbu[..nr * 2 * nbu],
                &mut lg.dptbu[b * 2 * nbu..],
            )
        } else {
            (
                &c.phtd[..nr * 2 * ntd],
                &c.pttd[b * 2 * ntd..],
                &mut lg.dphtd[..nr * 2 * ntd],
                &mut lg.dpttd[b * 2 * ntd..],
            )
        };
        let w = ws(term::REG_COORD);
        terms[term::REG_COORD] = losses::mse(pred, tgt, w, Some(dpred), Some(dtgt)).to_f64();
    }
    if want(term::REG_MOVE) {
        // a = pt_TD_t (ticks 0..T-1), b = pt_TD_{t+1}; the shifted views overlap.
        let mut dprev = zeros::<S>(nr * 2 * ntd);
        let mut dnext = zeros::<S>(nr * 2 * ntd);
        terms[term::REG_MOVE] = losses::hinge_move(
            &c.pttd[..nr * 2 * ntd],
            &c.pttd[b * 2 * ntd..],
            S::from_f64(MOVE_MARGIN),
            ws(term::REG_MOVE),
            &mut dprev,
            &mut dnext,
        )
        .to_f64();
        for (g, v) in lg.dpttd[..nr * 2 * ntd].iter_mut().zip(&dprev) {
            *g += *v;
        }
        for (g, v) in lg.dpttd[b * 2 * ntd..].iter_mut().zip(&dnext) {
            *g += *v;
        }
    }
    if want(term::REG_BOUNDS) {
        let (p, dp) = (&c.phtd[..nr * 2 * ntd], &mut lg.dphtd[..nr * 2 * ntd]);
        terms[term::REG_BOUNDS] = losses::bounds(p, ws(term::REG_BOUNDS), dp).to_f64();
    }
}
