//! The reconstruction module (model.md §4, training only): the peripheral
//! decoder (heatmaps of the predicted points mask `f_TD`, decoded to the whole
//! next image), fused with its loss and backward per chunk of frames, and the
//! foveal decoder on bilinear cuts of `f_TD` at the TD points (both sides).
use super::weights::{Rec, G, W};
use super::{add_to, feat_px, zeros, Dims, FOV_FEAT, FOV_IMG, PER_CHUNK, REC_CH};
use crate::ops::activations::{leaky_relu, leaky_relu_backward, sigmoid, sigmoid_backward};
use crate::ops::bilinear::{self, Border, MapDims};
use crate::ops::conv2d::{self, ConvGeom, ConvWs};
use crate::ops::conv_transpose::{self, ConvTGeom, ConvTWs};
use crate::ops::{heatmap, Scalar};
use faer::Par;
use rayon::prelude::*;

/// What the peripheral decoder reads besides its weights.
pub(super) struct PerIn<'a, S> {
    pub(super) ftd: &'a [S],
    /// Heatmap points per frame (`pw` values each): `p̂_BU`, or `p̂_TD` for A²RNN.
    pub(super) pts: &'a [S],
    pub(super) pw: usize,
    /// Target images (frames shifted by one tick).
    pub(super) images: &'a [S],
    pub(super) sigma2: S,
    /// The term's weight.
    pub(super) weight: f64,
}

/// The peripheral decoder over the `(T − 1)·B` frames that have a target,
/// fused with its MSE and (when `grads` holds this run's `dftd` and points'
/// gradient) its backward. Returns the MSE. The frames are split into one
/// contiguous part per thread (partial weight gradients summed in part order:
/// deterministic for a thread count).
pub(super) fn peripheral<S: Scalar>(
    dm: &Dims,
    w: &W<S>,
    x: &PerIn<S>,
    grads: Option<(&mut [S], &mut [S], &mut G<S>)>,
    par: Par,
) -> f64 {
    let (hw, d) = (dm.hw, dm.d);
    let nr = (dm.t - 1) * dm.b;
    let img_len = dm.img * dm.img * 3;
    let Rec { up, out } = &w.per;
    let pc = PerCtx {
        gper0: ConvTGeom::new(dm.feat, dm.feat, d, REC_CH, 4, 2, 1),
        gper2: ConvGeom::new(dm.img, dm.img, REC_CH, 3, 3, 1, 1),
        w: [up.w, up.b, out.w, out.b],
        ftd: x.ftd,
        pts: x.pts,
        pw: x.pw,
        images: x.images,
        feat: dm.feat,
        d,
        img_len,
        sigma2: x.sigma2,
        scale: S::from_f64(2.0 * x.weight / (nr * img_len) as f64),
    };
    let parts = match par {
        Par::Rayon(k) => k.get().min(nr),
        _ => 1,
    };
    let per = nr.div_ceil(parts);
    let mut g = None;
    let results: Vec<(f64, Option<[Vec<S>; 4]>)> = if let Some((dftd, dpts, gw)) = grads {
        g = Some(gw);
        let dft = dftd[..nr * hw * d].par_chunks_mut(per * hw * d);
        let dpt = dpts[..nr * x.pw].par_chunks_mut(per * x.pw);
        dft.zip(dpt)
            .enumerate()
            .map(|(p, (a, c))| pc.run(p * per, (p * per + per).min(nr), Some((a, c))))
            .collect()
    } else {
        (0..nr.div_ceil(per))
            .into_par_iter()
            .map(|p| pc.run(p * per, (p * per + per).min(nr), None))
            .collect()
    };
    let mut sq = 0.0;
    for (v, gp) in results {
        sq += v;
        if let (Some(gp), Some(g)) = (gp, g.as_deref_mut()) {
            let Rec { up, out } = &mut g.per;
            for (dst, part) in [&mut up.w, &mut up.b, &mut out.w, &mut out.b]
                .into_iter()
                .zip(&gp)
            {
                add_to(dst, part);
            }
        }
    }
    sq / (nr * img_len) as f64
}

/// What one part of the fused peripheral decoder reads.
struct PerCtx<'a, S> {
    gper0: ConvTGeom,
    gper2: ConvGeom,
    /// `rec.per.{0,2}.{weight,bias}`.
    w: [&'a [S]; 4],
    ftd: &'a [S],
    /// Heatmap points per frame (`pw` values each).
    pts: &'a [S],
    pw: usize,
    /// Target images (frames shifted by one tick).
    images: &'a [S],
    feat: usize,
    d: usize,
    img_len: usize,
    sigma2: S,
    /// `2·weight / element count` of the MSE.
    scale: S,
}

impl<S: Scalar> PerCtx<'_, S> {
    /// Frames `f_lo..f_hi`: returns the squared-error sum and, if `grads` (this
    /// part's rows of `dftd` and of the points' gradient) is given, the part's
    /// weight gradients.
    fn run(
        &self,
        f_lo: usize,
        f_hi: usize,
        mut grads: Option<(&mut [S], &mut [S])>,
    ) -> (f64, Option<[Vec<S>; 4]>) {
        let (feat, d, img_len) = (self.feat, self.d, self.img_len);
        let hw = feat * feat;
        let h1 = self.gper0.out_len();
        let ch = PER_CHUNK.min(f_hi - f_lo).max(1);
        let mut heat = zeros::<S>(ch * hw);
        let mut masked = zeros::<S>(ch * hw * d);
        let mut pd1 = zeros::<S>(ch * h1);
        let mut pd2 = zeros::<S>(ch * img_len);
        let train = grads.is_some();
        let (mut dpd1, mut dmask, mut dheat) = if train {
            (
                zeros::<S>(pd1.len()),
                zeros::<S>(masked.len()),
                zeros::<S>(hw),
            )
        } else {
            (Vec::new(), Vec::new(), Vec::new())
        };
        let mut gp: [Vec<S>; 4] = self.w.map(|v| {
            if train {
                zeros::<S>(v.len())
            } else {
                Vec::new()
            }
        });
        let (mut hws, mut cws, mut ctws) = (
            heatmap::HeatWs::default(),
            ConvWs::default(),
            ConvTWs::default(),
        );
        let seq = Par::Seq;
        let mut sq = 0.0f64;
        for c0 in (f_lo..f_hi).step_by(ch) {
            let m = ch.min(f_hi - c0);
            for i in 0..m {
                let f = c0 + i;
                heatmap::forward(
                    &self.pts[f * self.pw..(f + 1) * self.pw],
                    feat,
                    feat,
                    self.sigma2,
                    &mut heat[i * hw..(i + 1) * hw],
                    &mut hws,
                );
                for q in 0..hw {
                    let hv = heat[i * hw + q];
                    let (o, oi) = ((f * hw + q) * d, (i * hw + q) * d);
                    for c in 0..d {
                        masked[oi + c] = hv * self.ftd[o + c];
                    }
                }
            }
            conv_transpose::forward(
                &self.gper0,
                &masked,
                m,
                self.w[0],
                self.w[1],
                &mut pd1,
                &mut ctws,
                seq,
            );
            leaky_relu(&mut pd1[..m * h1]);
            conv2d::forward(
                &self.gper2,
                &pd1,
                m,
                self.w[2],
                self.w[3],
                &mut pd2,
                &mut cws,
                seq,
            );
            let out = &mut pd2[..m * img_len];
            sigmoid(out);
            let tgt = &self.images[c0 * img_len..(c0 + m) * img_len];
            for (o, &t) in out.iter_mut().zip(tgt) {
                let e = *o - t;
                sq += (e * e).to_f64();
                if train {
                    // Reuse the output buffer for ∂L/∂(pre-sigmoid).
                    *o = self.scale * e * *o * (S::one() - *o);
                }
            }
            let Some((dftd, dpts)) = grads.as_mut() else {
                continue;
            };
            let [g0w, g0b, g2w, g2b] = &mut gp;
            dpd1[..m * h1].iter_mut().for_each(|v| *v = S::zero());
            conv2d::backward(
                &self.gper2,
                &pd1,
                m,
                self.w[2],
                &pd2,
                Some(&mut dpd1),
                g2w,
                g2b,
                &mut cws,
                seq,
            );
            leaky_relu_backward(&pd1[..m * h1], &mut dpd1[..m * h1]);
            dmask[..m * hw * d].iter_mut().for_each(|v| *v = S::zero());
            conv_transpose::backward(
                &self.gper0,
                &masked,
                m,
                self.w[0],
                &dpd1,
                Some(&mut dmask),
                g0w,
                g0b,
                &mut ctws,
                seq,
            );
            for i in 0..m {
                let f = c0 + i;
                // Rows of this part's gradient buffers start at frame f_lo.
                let fl = f - f_lo;
                for q in 0..hw {
                    let (o, ol, oi) = ((f * hw + q) * d, (fl * hw + q) * d, (i * hw + q) * d);
                    let hv = heat[i * hw + q];
                    let mut acc = S::zero();
                    for c in 0..d {
                        acc += dmask[oi + c] * self.ftd[o + c];
                        dftd[ol + c] += dmask[oi + c] * hv;
                    }
                    dheat[q] = acc;
                }
                heatmap::backward(
                    &self.pts[f * self.pw..(f + 1) * self.pw],
                    feat,
                    feat,
                    self.sigma2,
                    &dheat,
                    &mut dpts[fl * self.pw..(fl + 1) * self.pw],
                    &mut hws,
                );
            }
        }
        (sq, if train { Some(gp) } else { None })
    }
}

/// Foveal buffers of one side.
#[derive(Clone, Debug, Default)]
pub(super) struct FovBuf<S> {
    patch: Vec<S>,
    pub(super) target: Vec<S>,
    h1: Vec<S>,
    pub(super) out: Vec<S>,
}

/// The foveal decoder's activations: side 0 = encoder-side points `pt_TD_t`,
/// side 1 = decoder-side `p̂_TD_{t+1}`.
pub(super) struct Foveal<S> {
    /// Whether a term needs it (else the sides are empty).
    pub(super) on: bool,
    pub(super) sides: [FovBuf<S>; 2],
    /// What the cuts read outside the maps.
    border: Border,
    g0: ConvTGeom,
    g2: ConvGeom,
}

/// The feature and image maps the cuts read (both with the same border rule,
/// so a cut and its target cover the same content).
fn maps(dm: &Dims, border: Border) -> (MapDims, MapDims) {
    let (feat, img) = (dm.feat, dm.img);
    let fmd = MapDims {
        h: feat,
        w: feat,
        c: dm.d,
        border,
    };
    let imd = MapDims {
        h: img,
        w: img,
        c: 3,
        border,
    };
    (fmd, imd)
}

impl<S: Scalar> Foveal<S> {
    /// Both sides over the `(T − 1)·B` frames that have a target: cuts of
    /// `f_TD` at `pts[side]`, targets cut from the next frame's clean image.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn forward(
        dm: &Dims,
        w: &W<S>,
        on: bool,
        border: Border,
        ftd: &[S],
        pts: [&[S]; 2],
        images: &[S],
        cws: &mut ConvWs<S>,
        ctws: &mut ConvTWs<S>,
        par: Par,
    ) -> Self {
        let mut fv = Foveal {
            on,
            sides: Default::default(),
            border,
            g0: ConvTGeom::new(FOV_FEAT, FOV_FEAT, dm.d, REC_CH, 4, 2, 1),
            g2: ConvGeom::new(FOV_IMG, FOV_IMG, REC_CH, 3, 3, 1, 1),
        };
        if !on {
            return fv;
        }
        let (b, feat, hw, d, ntd) = (dm.b, dm.feat, dm.hw, dm.d, dm.ntd);
        let nr = (dm.t - 1) * b;
        let img_len = dm.img * dm.img * 3;
        let (fmd, imd) = maps(dm, border);
        let np = nr * ntd;
        let fpl = FOV_FEAT * FOV_FEAT * d;
        let fil = FOV_IMG * FOV_IMG * 3;
        let fhl = FOV_IMG * FOV_IMG * REC_CH;
        for (fb, pts) in fv.sides.iter_mut().zip(pts) {
            fb.patch = zeros(np * fpl);
            fb.target = zeros(np * fil);
            for f in 0..nr {
                for k in 0..ntd {
                    let (x, y) = (pts[f * 2 * ntd + 2 * k], pts[f * 2 * ntd + 2 * k + 1]);
                    let fs = S::from_f64((feat - 1) as f64);
                    let i = f * ntd + k;
                    bilinear::forward(
                        &fmd,
                        &ftd[f * hw * d..(f + 1) * hw * d],
                        y * fs,
                        x * fs,
                        FOV_FEAT,
                        &mut fb.patch[i * fpl..(i + 1) * fpl],
                    );
                    let tgt_img = &images[(f + b) * img_len..(f + b + 1) * img_len];
                    bilinear::forward(
                        &imd,
                        tgt_img,
                        feat_px(y, feat),
                        feat_px(x, feat),
                        FOV_IMG,
                        &mut fb.target[i * fil..(i + 1) * fil],
                    );
                }
            }
            fb.h1 = zeros(np * fhl);
            let Rec { up, out } = &w.fov;
            conv_transpose::forward(&fv.g0, &fb.patch, np, up.w, up.b, &mut fb.h1, ctws, par);
            leaky_relu(&mut fb.h1);
            fb.out = zeros(np * fil);
            conv2d::forward(&fv.g2, &fb.h1, np, out.w, out.b, &mut fb.out, cws, par);
            sigmoid(&mut fb.out);
        }
        fv
    }

    /// Backward of both sides from the loss's `dfo` (consumed) and `dtg`:
    /// adds into `dftd` and the points' gradients `dpts[side]`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn backward(
        &self,
        dm: &Dims,
        w: &W<S>,
        ftd: &[S],
        pts: [&[S]; 2],
        images: &[S],
        dfo: &mut [Vec<S>; 2],
        dtg: &[Vec<S>; 2],
        dftd: &mut [S],
        dpts: [&mut [S]; 2],
        g: &mut G<S>,
        cws: &mut ConvWs<S>,
        ctws: &mut ConvTWs<S>,
        par: Par,
    ) {
        if !self.on {
            return;
        }
        let np = (dm.t - 1) * dm.b * dm.ntd;
        for (side, dpts) in dpts.into_iter().enumerate() {
            let fb = &self.sides[side];
            let mut dout = std::mem::take(&mut dfo[side]);
            sigmoid_backward(&fb.out, &mut dout);
            let mut dh1 = zeros::<S>(fb.h1.len());
            let (Rec { up, out }, gr) = (&w.fov, &mut g.fov);
            let (gw, gb) = (&mut *gr.out.w, &mut *gr.out.b);
            conv2d::backward(
                &self.g2,
                &fb.h1,
                np,
                out.w,
                &dout,
                Some(&mut dh1),
                gw,
                gb,
                cws,
                par,
            );
            leaky_relu_backward(&fb.h1, &mut dh1);
            let mut dpatch = zeros::<S>(fb.patch.len());
            let (gw, gb) = (&mut *gr.up.w, &mut *gr.up.b);
            let dp = Some(&mut dpatch[..]);
            conv_transpose::backward(&self.g0, &fb.patch, np, up.w, &dh1, dp, gw, gb, ctws, par);
            let cut = (ftd, pts[side], images, self.border);
            cut_backward(dm, cut, &dpatch, &dtg[side], dftd, dpts);
        }
    }
}

/// Backward of one side's cuts: the feature cut into `dftd` and the points,
/// the target cut (its centre depends on the point) into the points.
fn cut_backward<S: Scalar>(
    dm: &Dims,
    (ftd, pts, images, border): (&[S], &[S], &[S], Border),
    dpatch: &[S],
    dtg: &[S],
    dftd: &mut [S],
    dpts: &mut [S],
) {
    let (b, feat, hw, d, ntd) = (dm.b, dm.feat, dm.hw, dm.d, dm.ntd);
    let nr = (dm.t - 1) * b;
    let img_len = dm.img * dm.img * 3;
    let (fmd, imd) = maps(dm, border);
    let fpl = FOV_FEAT * FOV_FEAT * d;
    let fil = FOV_IMG * FOV_IMG * 3;
    let fs = S::from_f64((feat - 1) as f64);
    for f in 0..nr {
        for k in 0..ntd {
            let (x, y) = (pts[f * 2 * ntd + 2 * k], pts[f * 2 * ntd + 2 * k + 1]);
            let i = f * ntd + k;
            let (gy, gx) = bilinear::backward(
                &fmd,
                &ftd[f * hw * d..(f + 1) * hw * d],
                y * fs,
                x * fs,
                FOV_FEAT,
                &dpatch[i * fpl..(i + 1) * fpl],
                Some(&mut dftd[f * hw * d..(f + 1) * hw * d]),
            );
            dpts[f * 2 * ntd + 2 * k] += gx * fs;
            dpts[f * 2 * ntd + 2 * k + 1] += gy * fs;
            // Through the target cut (centre 2·(feat−1)·x + 0.5 in image px).
            let tgt_img = &images[(f + b) * img_len..(f + b + 1) * img_len];
            let (ty, tx) = bilinear::backward(
                &imd,
                tgt_img,
                feat_px(y, feat),
                feat_px(x, feat),
                FOV_IMG,
                &dtg[i * fil..(i + 1) * fil],
                None,
            );
            let ps = S::from_f64(2.0 * (feat as f64 - 1.0));
            dpts[f * 2 * ntd + 2 * k] += tx * ps;
            dpts[f * 2 * ntd + 2 * k + 1] += ty * ps;
        }
    }
}
