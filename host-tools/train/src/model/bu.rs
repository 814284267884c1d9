//! The BU branch (model.md §1, §2.1, §2.2, §2.6): the BU head on the trunk,
//! the spatial softmax of each of its channels (BU maps and points), and the BU
//! pseudo-queries pooled from `f_TD` under each map. None of it depends on the
//! recurrent state, so it runs over every frame at once.
use super::cnn::conv_bwd;
use super::weights::{G, W};
use super::{zeros, Dims};
use crate::ops::conv2d::{self, ConvGeom, ConvWs};
use crate::ops::spatial_softmax::{self, Scores};
use crate::ops::{attention_pool, Scalar};
use faer::Par;
use rayon::prelude::*;

/// The BU branch's activations (all empty when the variant has no BU branch).
pub(super) struct Bu<S> {
    geom: ConvGeom,
    view: Scores,
    /// `1 / τ_BU`.
    scale: S,
    /// `f_BU`, `[N, 32, 32, n_bu]`.
    pub(super) fbu: Vec<S>,
    /// BU maps, `[N, n_bu, hw]`.
    pub(super) mbu: Vec<S>,
    /// `pt_BU`, `[N, n_bu, 2]`.
    pub(super) ptbu: Vec<S>,
    /// `q_BU`, `[N, n_bu, d]`.
    pub(super) qbu: Vec<S>,
}

/// The BU branch over every frame of the trunk's `a2`, with `f_TD` to pool.
pub(super) fn forward<S: Scalar>(
    dm: &Dims,
    w: &W<S>,
    tau_bu: f64,
    a2: &[S],
    ftd: &[S],
    cws: &mut ConvWs<S>,
    par: Par,
) -> Bu<S> {
    let (n, hw, nbu, d) = (dm.n, dm.hw, dm.nbu, dm.d);
    let mut bu = Bu {
        geom: ConvGeom::new(dm.feat, dm.feat, dm.t2, nbu, 3, 1, 1),
        view: Scores {
            rows: nbu,
            h: dm.feat,
            w: dm.feat,
            rs: 1,
            ps: nbu,
        },
        scale: S::from_f64(1.0 / tau_bu),
        fbu: Vec::new(),
        mbu: Vec::new(),
        ptbu: Vec::new(),
        qbu: Vec::new(),
    };
    if !dm.bu {
        return bu;
    }
    bu.fbu = zeros::<S>(n * hw * nbu);
    let (wb, bb) = (w.bu_head.w, w.bu_head.b);
    conv2d::forward(&bu.geom, a2, n, wb, bb, &mut bu.fbu, cws, par);
    bu.mbu = zeros::<S>(n * nbu * hw);
    bu.ptbu = zeros::<S>(n * nbu * 2);
    bu.qbu = zeros::<S>(n * nbu * d);
    // Frames are independent (disjoint writes): split over threads when allowed.
    let min_len = if matches!(par, Par::Rayon(_)) {
        1
    } else {
        usize::MAX
    };
    let (view, scale, fbu) = (&bu.view, bu.scale, &bu.fbu);
    bu.mbu
        .par_chunks_mut(nbu * hw)
        .zip(bu.ptbu.par_chunks_mut(nbu * 2))
        .zip(bu.qbu.par_chunks_mut(nbu * d))
        .enumerate()
        .with_min_len(min_len)
        .for_each(|(f, ((m, pt), q))| {
            spatial_softmax::forward(view, &fbu[f * hw * nbu..(f + 1) * hw * nbu], scale, m, pt);
            attention_pool::forward(m, &ftd[f * hw * d..(f + 1) * hw * d], nbu, hw, d, q);
        });
    bu
}

impl<S: Scalar> Bu<S> {
    /// Backward of the pool and the spatial softmax from `dqbu` and `dptbu`:
    /// adds into `dftd`, returns `∂L/∂f_BU`.
    pub(super) fn maps_backward(
        &self,
        dm: &Dims,
        ftd: &[S],
        dqbu: &[S],
        dptbu: &[S],
        dftd: &mut [S],
        tmp: &mut [S],
    ) -> Vec<S> {
        let (hw, nbu, d) = (dm.hw, dm.nbu, dm.d);
        let mut dfbu = zeros::<S>(self.fbu.len());
        if !dm.bu {
            return dfbu;
        }
        // Sequential on purpose: split over threads it measured slower
        // (memory-bound; first touches of fresh pages contend in the kernel).
        let mut dmbu = zeros::<S>(nbu * hw);
        for (f, (dft, dfb)) in dftd
            .chunks_mut(hw * d)
            .zip(dfbu.chunks_mut(hw * nbu))
            .enumerate()
        {
            dmbu.iter_mut().for_each(|v| *v = S::zero());
            let m = &self.mbu[f * nbu * hw..(f + 1) * nbu * hw];
            attention_pool::backward(
                m,
                &ftd[f * hw * d..(f + 1) * hw * d],
                &dqbu[f * nbu * d..(f + 1) * nbu * d],
                nbu,
                hw,
                d,
                &mut dmbu,
                dft,
            );
            spatial_softmax::backward(
                &self.view,
                &self.fbu[f * hw * nbu..(f + 1) * hw * nbu],
                self.scale,
                m,
                Some(&dmbu),
                &dptbu[f * 2 * nbu..(f + 1) * 2 * nbu],
                dfb,
                tmp,
            );
        }
        dfbu
    }

    /// Backward of the BU head conv from `dfbu`, adding into `da2`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn head_backward(
        &self,
        dm: &Dims,
        w: &W<S>,
        a2: &[S],
        dfbu: &[S],
        da2: &mut [S],
        g: &mut G<S>,
        cws: &mut ConvWs<S>,
        par: Par,
    ) {
        if dm.bu {
            let (wb, gb) = (&w.bu_head, &mut g.bu_head);
            conv_bwd(wb, gb, &self.geom, a2, dm.n, dfbu, Some(da2), cws, par);
        }
    }
}
