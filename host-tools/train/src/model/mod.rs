//! The A³RNN model of model.md in the trainer: parameter layout, forward over a
//! batch of whole sequences, full BPTT, every loss term of §5 and the six
//! variants of §6, generic over [`Scalar`] so the f64 gradient checks run the
//! same code as f32 training.
//!
//! The parts, one file each, forward and backward side by side (model.md's
//! names): `cnn.rs` (trunk), `bu.rs` (BU head, maps, points, pseudo-queries),
//! `td.rs` (TD head, query MLP, A² attention), `fusion.rs` (Transformer
//! encoder–decoder or MLP), `hlstm.rs` (the four cells, by name), `heads.rs`,
//! `decoders.rs` (peripheral and foveal reconstruction), `losses.rs`, `metrics.rs`,
//! `step.rs` (closed loop); `weights.rs` resolves every tensor once per run into
//! typed views. This file orchestrates one run: [`A3Model::run`].
//!
//! Layout of a batch: `B` sequences of `T` ticks; every per-frame tensor is
//! stored tick-major (frame `n = t·B + b`) so one tick's rows are contiguous.
//! Everything that does not depend on the recurrent state (CNN, BU maps and
//! points, BU pseudo-queries, the Transformer encoder and the cross-attention's
//! K/V, the prediction heads, the reconstruction decoders) runs over all frames
//! at once outside the recurrent loop; the loop holds only the TD query, the
//! fusion decoder, the TD attention step and the four LSTM cells, on buffers
//! allocated once per batch.
//!
//! Choices the design page leaves to us (documented here, the one place):
//! - Reconstruction decoders (`rec.` names): peripheral `ConvT(D_TD→8, 4, s2, p1)`
//!   → LeakyReLU → `Conv(8→3, 3, p1)` → sigmoid (32×32 → 64×64); foveal the same
//!   layers on a 5×5 cut (→ 10×10). One foveal decoder serves both sides.
//!   Width 8 keeps both decoders near 6 M MAC per tick, the budget of the PyTorch
//!   reference (27.9 M training forward − 20.3 M control path). The peripheral
//!   decoder runs forward, loss and backward fused per chunk of frames.
//! - Foveal targets are bilinear cuts of the clean image of tick t+1 at the same
//!   point; the loss is differentiated exactly, i.e. also through the target cut's
//!   dependence on the point (the image itself is data).
//! - The fusion MLP of variant (4) and the TD query MLP use LeakyReLU(0.3).
//! - LSTM forget-gate bias starts at 0 (EIPL). LayerNorm gains start at 1.
//! - A learned TD temperature is the parameter `attn.log_tau_td` (`[1]`, starts at
//!   `ln τ_TD`), present only when [`A3Model::learn_tau_td`] is set.
use super::api::{AttnMetrics, Batch, LossTerms, ParamStore, TickView, TrainConfig, Trainable};
use super::init;
use super::ops::bilinear::Border;
use super::ops::conv2d::ConvWs;
use super::ops::conv_transpose::ConvTWs;
use super::ops::Scalar;
use a3rnn_runtime::config::{cap, Fusion, ModelConfig};
use a3rnn_runtime::params::Param;
use faer::Par;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

mod bu;
mod cnn;
mod decoders;
mod fusion;
mod heads;
mod hlstm;
mod losses;
mod metrics;
mod step;
mod synthetic;
mod td;
mod weights;

use bu::Bu;
use cnn::Trunk;
use decoders::{Foveal, PerIn};
use fusion::{Fuse, FuseGrad};
use heads::Heads;
use hlstm::{Hlstm, HlstmGrad, JointIn};
pub use losses::{term, term_weights, Terms, N_TERMS};
use losses::{Compared, LossGrads};
pub use metrics::point_px_dist;
use metrics::Shown;
pub use step::{CellState, StepState};
pub use synthetic::{synthetic_episodes, tiny_config};
use td::{Attend, Query};
use weights::{G, W};

/// Name of the learned TD log-temperature (named option, model.md §2.5).
pub const LOG_TAU_TD: &str = "attn.log_tau_td";
/// Channels of the reconstruction decoders' hidden layer (ours).
pub const REC_CH: usize = 8;
/// Side of the foveal feature cut (model.md §4).
pub const FOV_FEAT: usize = 5;
/// Side of the foveal image patch (model.md §4).
pub const FOV_IMG: usize = 10;
/// Frames per chunk of the fused peripheral decoder.
const PER_CHUNK: usize = 32;
/// Largest TD movement per tick before the hinge bites (model.md §5).
pub const MOVE_MARGIN: f64 = 0.1;

/// Names of the reconstruction decoder tensors (PyTorch layouts: ConvTranspose2d
/// `[in, out, k, k]`, Conv2d `[out, in, k, k]`).
pub mod rec {
    /// Peripheral transposed conv weight `[d_td, 8, 4, 4]`.
    pub const PER0_W: &str = "rec.per.0.weight";
    /// `[8]`.
    pub const PER0_B: &str = "rec.per.0.bias";
    /// Peripheral output conv `[3, 8, 3, 3]`.
    pub const PER2_W: &str = "rec.per.2.weight";
    /// `[3]`.
    pub const PER2_B: &str = "rec.per.2.bias";
    /// Foveal transposed conv weight `[d_td, 8, 4, 4]`.
    pub const FOV0_W: &str = "rec.fov.0.weight";
    /// `[8]`.
    pub const FOV0_B: &str = "rec.fov.0.bias";
    /// Foveal output conv `[3, 8, 3, 3]`.
    pub const FOV2_W: &str = "rec.fov.2.weight";
    /// `[3]`.
    pub const FOV2_B: &str = "rec.fov.2.bias";
}

/// The A³RNN model (any variant of Table II) for the trainer.
#[derive(Clone, Debug)]
pub struct A3Model {
    /// Dimensions and variant.
    pub cfg: ModelConfig,
    /// Whether the parameters carry a learned `attn.log_tau_td`.
    pub learn_tau_td: bool,
    /// Threads for the large matrix products (1 = sequential). Results are
    /// deterministic for a given thread count.
    pub threads: usize,
    /// Ticks `1..blind_ticks` of an episode take the model's own previous joint
    /// prediction as their joint input instead of the measured joints (a named
    /// option, 0 = the paper; see [`RunOpts::blind_ticks`]). Set from the
    /// training recipe; `step` follows it so closed loop matches training.
    pub blind_ticks: usize,
    /// During the blind ticks the image input is held at the episode's first
    /// frame too (see [`RunOpts::blind_frames`]).
    pub blind_frames: bool,
}

/// Knobs of one run of the network.
#[derive(Clone, Debug)]
pub struct RunOpts {
    /// Weight of each loss term (0 = off, not computed).
    pub weights: [f64; N_TERMS],
    /// σ² of the peripheral heatmaps.
    pub sigma2: f64,
    /// What the foveal cuts read outside the maps.
    pub fovea_border: Border,
    /// Use the learned `attn.log_tau_td` (must be present).
    pub learn_tau_td: bool,
    /// τ_TD when it is not learned: the model config's, or the epoch's value of
    /// a temperature schedule ([`TrainConfig::at_epoch`]).
    pub tau_td: f64,
    /// Joint input noise std (normalised units).
    pub joint_noise: f64,
    /// Image input noise std (`[0,1]` units).
    pub image_noise: f64,
    /// Noise seed.
    pub noise_seed: u64,
    /// Episode ticks `1..blind_ticks` feed the model's own joint prediction of
    /// the previous tick (`W_J h_j + b_J`, plus that tick's input noise) to LSTM_J
    /// instead of the measured joints; tick 0 always takes the measurement. The
    /// joint history then cannot tell the cube place in the first ticks, so the
    /// joint loss there can only fall by looking. The feedback is differentiated
    /// (BPTT runs through it). 0 = off (the paper's teacher forcing).
    pub blind_ticks: usize,
    /// Also hold the image at the episode's first frame during ticks
    /// `1..blind_ticks` (inputs, reconstruction targets and metrics alike): the
    /// demonstration's arm, moving toward the cube, would otherwise tell the
    /// place through the image just as the measured joints would, and the only
    /// cue left is the cube in the first frame. Training only: `step` holds the
    /// frame itself (its `StepState` keeps it).
    pub blind_frames: bool,
}

/// One batch in the network's own float type, tick-major.
#[derive(Clone, Debug)]
pub struct BatchData<S> {
    /// Sequences.
    pub b: usize,
    /// Ticks.
    pub t: usize,
    /// Clean images in `[0,1]`, `[T·B, img, img, 3]`.
    pub images: Vec<S>,
    /// Normalised joints, `[T·B, joints]`.
    pub joints: Vec<S>,
    /// Cube pixel per frame (metrics only).
    pub cube_px: Vec<[f32; 2]>,
}

impl<S: Scalar> BatchData<S> {
    /// The batch with ticks `1..ticks` showing tick 0's image (per sequence).
    pub fn hold_first_frame(&self, ticks: usize) -> Self {
        let mut held = self.clone();
        let fl = self.images.len() / (self.t * self.b).max(1);
        for t in 1..ticks.min(self.t) {
            for bi in 0..self.b {
                let (src, dst) = (bi * fl, (t * self.b + bi) * fl);
                held.images.copy_within(src..src + fl, dst);
                held.cube_px[t * self.b + bi] = self.cube_px[bi];
            }
        }
        held
    }

    /// Gather a [`Batch`] into tick-major order (all episodes must have the same length).
    pub fn from_batch(cfg: &ModelConfig, batch: &Batch) -> Self {
        let b = batch.episodes.len();
        assert!(b > 0, "empty batch");
        let t = batch.episodes[0].len();
        assert!(
            batch.episodes.iter().all(|e| e.len() == t),
            "all sequences of a batch must have the same length"
        );
        let fl = cfg.img as usize * cfg.img as usize * cap::IMG_C;
        let nj = cfg.joints as usize;
        let mut images = Vec::with_capacity(t * b * fl);
        let mut joints = Vec::with_capacity(t * b * nj);
        let mut cube_px = Vec::with_capacity(t * b);
        for ti in 0..t {
            for e in &batch.episodes {
                assert!(
                    e.images.len() >= t * fl,
                    "episode images do not match cfg.img"
                );
                images.extend(
                    e.images[ti * fl..(ti + 1) * fl]
                        .iter()
                        .map(|&v| S::from_f64(v as f64 / 255.0)),
                );
                let jn = batch.bounds.normalize(&e.joints[ti]);
                joints.extend(jn[..nj].iter().map(|&v| S::from_f64(v as f64)));
                cube_px.push(e.cube_px.get(ti).copied().unwrap_or([f32::NAN; 2]));
            }
        }
        BatchData {
            b,
            t,
            images,
            joints,
            cube_px,
        }
    }
}

/// Result of a run: loss terms (f64), metrics and, per frame, what the model showed.
#[derive(Clone, Debug, Default)]
pub struct RunOut {
    /// Loss terms, by [`term`].
    pub terms: Terms,
    /// Weighted total.
    pub total: f64,
    /// Attention metrics.
    pub metrics: AttnMetrics,
    /// Views of the last tick (closed loop, B = 1: the reference of the step's bit-identity test).
    pub last: TickView,
}
fn zeros<S: Scalar>(n: usize) -> Vec<S> {
    vec![S::zero(); n]
}
/// Feature-map coordinate → image pixel for any `img` (equals
/// [`feat_to_image_px`] at the project's 64×64): cell `c` covers pixels `2c`, `2c+1`.
pub(crate) fn feat_px<S: Scalar>(x: S, feat: usize) -> S {
    S::from_f64(2.0 * (feat as f64 - 1.0)) * x + S::from_f64(0.5)
}

fn add<S: Scalar>(a: &[S], b: &[S]) -> Vec<S> {
    a.iter().zip(b).map(|(&x, &y)| x + y).collect()
}
fn add_into<S: Scalar>(a: &[S], b: &[S], out: &mut [S]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x + y;
    }
}
fn add_to<S: Scalar>(dst: &mut [S], src: &[S]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += s;
    }
}

/// All dimensions of one run.
#[derive(Clone, Copy, Debug)]
struct Dims {
    b: usize,
    t: usize,
    n: usize,
    img: usize,
    feat: usize,
    hw: usize,
    t1: usize,
    t2: usize,
    nbu: usize,
    d: usize,
    ntd: usize,
    heads: usize,
    ffn: usize,
    qh: usize,
    h: usize,
    hs: usize,
    nj: usize,
    bu: bool,
    fusion: Fusion,
}

impl Dims {
    /// Modality cells feeding the shared one (no BU cell for A²RNN).
    fn nm(&self) -> usize {
        if self.bu {
            3
        } else {
            2
        }
    }
}

impl A3Model {
    /// A model of `cfg`; `learn_tau_td` adds the `attn.log_tau_td` parameter.
    pub fn new(cfg: ModelConfig, learn_tau_td: bool) -> Self {
        A3Model {
            cfg,
            learn_tau_td,
            threads: 2,
            blind_ticks: 0,
            blind_frames: false,
        }
    }

    /// The model a checkpoint was trained as (its config, learned temperature and
    /// `blind_ticks`, one thread), with the checkpoint's parameter values.
    pub fn from_checkpoint(
        ckpt: &super::checkpoint::Checkpoint,
    ) -> anyhow::Result<(A3Model, ParamStore)> {
        // The temperature its last epoch trained at (a TD temperature schedule
        // may still have been warm).
        let model_cfg = ckpt.train.at_epoch(ckpt.epoch).model;
        let mut model = A3Model::new(model_cfg, ckpt.train.learn_tau_td);
        model.threads = 1;
        model.blind_ticks = ckpt.train.blind_ticks;
        model.blind_frames = ckpt.train.blind_frames;
        let mut params = model.init(0);
        anyhow::Context::context(
            ckpt.load_values_into(&mut params),
            "the checkpoint does not fit the model its config describes",
        )?;
        Ok((model, params))
    }

    fn par(&self) -> Par {
        if self.threads > 1 {
            Par::rayon(self.threads)
        } else {
            Par::Seq
        }
    }

    fn dims(&self, b: usize, t: usize) -> Dims {
        let c = &self.cfg;
        let u = |v: u16| v as usize;
        let img = u(c.img);
        Dims {
            b,
            t,
            n: b * t,
            img,
            feat: img / 2,
            hw: (img / 2) * (img / 2),
            t1: u(c.trunk1),
            t2: u(c.trunk2),
            nbu: u(c.n_bu),
            d: u(c.d_td),
            ntd: u(c.n_td),
            heads: u(c.heads),
            ffn: u(c.ffn),
            qh: u(c.query_hidden),
            h: u(c.lstm_hidden),
            hs: u(c.shared_hidden),
            nj: u(c.joints),
            bu: c.variant.has_bu(),
            fusion: c.variant.fusion(),
        }
    }

    /// Names and shapes of every tensor, in checkpoint order.
    pub fn layout(&self) -> Vec<(String, Vec<usize>)> {
        let mut out: Vec<(String, Vec<usize>)> = Param::ALL
            .iter()
            .filter(|p| p.used_by(&self.cfg))
            .map(|p| {
                let s = p.shape(&self.cfg);
                (
                    p.name().to_string(),
                    s.dims().iter().map(|&d| d as usize).collect(),
                )
            })
            .collect();
        let d = self.cfg.d_td as usize;
        for (w0, b0, w2, b2) in [
            (rec::PER0_W, rec::PER0_B, rec::PER2_W, rec::PER2_B),
            (rec::FOV0_W, rec::FOV0_B, rec::FOV2_W, rec::FOV2_B),
        ] {
            out.push((w0.into(), vec![d, REC_CH, 4, 4]));
            out.push((b0.into(), vec![REC_CH]));
            out.push((w2.into(), vec![3, REC_CH, 3, 3]));
            out.push((b2.into(), vec![3]));
        }
        if self.learn_tau_td {
            out.push((LOG_TAU_TD.into(), vec![1]));
        }
        out
    }

    /// The noisy network inputs of a batch (images, joints), seeded.
    fn noisy_inputs<S: Scalar>(&self, data: &BatchData<S>, o: &RunOpts) -> (Vec<S>, Vec<S>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(o.noise_seed);
        let mut img = data.images.clone();
        let mut j = data.joints.clone();
        if o.image_noise > 0.0 {
            let nd = Normal::new(0.0, o.image_noise).expect("finite image noise");
            img.iter_mut()
                .for_each(|v| *v += S::from_f64(nd.sample(&mut rng)));
        }
        if o.joint_noise > 0.0 {
            let nd = Normal::new(0.0, o.joint_noise).expect("finite joint noise");
            j.iter_mut()
                .for_each(|v| *v += S::from_f64(nd.sample(&mut rng)));
        }
        (img, j)
    }

    /// Forward over a batch and (if `grads` is given) full BPTT, adding into
    /// `grads` (same layout as `w`). `state` seeds and receives the recurrent state
    /// (closed loop); `None` starts at zero as training does.
    #[allow(clippy::too_many_arguments)]
    pub fn run<S: Scalar>(
        &self,
        names: &[String],
        w: &[Vec<S>],
        grads: Option<&mut [Vec<S>]>,
        data: &BatchData<S>,
        opts: &RunOpts,
        state: Option<&mut StepState>,
        par: Par,
    ) -> RunOut {
        let dm = self.dims(data.b, data.t);
        let held;
        let data = if opts.blind_frames && opts.blind_ticks > 1 && state.is_none() {
            held = data.hold_first_frame(opts.blind_ticks);
            &held
        } else {
            data
        };
        let w = W::view(&self.cfg, names, w);
        let mut g = grads.map(|g| G::resolve(&self.cfg, names, g.iter_mut().map(|v| &mut v[..])));
        let mut prof = Prof::new();
        let mut ws = Ws::default();
        // Input noise (training recipe); zero in closed loop.
        let (x_in, j_in) = self.noisy_inputs(data, opts);
        let tape = self.forward(
            &dm,
            &w,
            data,
            &j_in,
            &x_in,
            opts,
            state.as_deref(),
            &mut ws,
            &mut prof,
            par,
        );
        let (b, nr) = (dm.b, (dm.t - 1) * dm.b);

        prof.mark("rec_fwd");
        // ---------------- Reconstruction (ticks 0..T-1, targets at t+1) ----------------
        let wt = &opts.weights;
        let want = |i: usize| wt[i] != 0.0;
        let per_on = want(term::REC_PER) && nr > 0;
        let fov_on = (want(term::FOV_ENC) || want(term::FOV_DEC) || want(term::REG_FOV)) && nr > 0;
        let img_len = dm.img * dm.img * 3;
        let (ftd, heads, pttd) = (&tape.ftd, &tape.heads, &tape.attend.pttd[..]);
        let mut terms = Terms::default();
        let mut dftd = zeros::<S>(if g.is_some() { dm.n * dm.hw * dm.d } else { 0 });
        let mut lg = LossGrads::new(&dm, tape.bu.ptbu.len(), heads.phbu.len());
        if per_on {
            // Its activations are the largest of the model (64×64×8 per frame) and
            // nothing else needs them: forward, loss and backward fused per chunk.
            let (pts, pw, dpts) = if dm.bu {
                (&heads.phbu, 2 * dm.nbu, &mut lg.dphbu)
            } else {
                (&heads.phtd, 2 * dm.ntd, &mut lg.dphtd)
            };
            let x = PerIn {
                ftd,
                pts,
                pw,
                images: &data.images[b * img_len..],
                sigma2: S::from_f64(opts.sigma2),
                weight: wt[term::REC_PER],
            };
            let gr = g.as_mut().map(|g| (&mut dftd[..], &mut dpts[..], g));
            terms[term::REC_PER] = decoders::peripheral(&dm, &w, &x, gr, par);
        }
        prof.mark("fov_fwd");
        let pts = [pttd, &heads.phtd[..]];
        let (cws, ctws) = (&mut ws.conv, &mut ws.convt);
        let border = opts.fovea_border;
        let fov = Foveal::forward(
            &dm,
            &w,
            fov_on,
            border,
            ftd,
            pts,
            &data.images,
            cws,
            ctws,
            par,
        );

        prof.mark("losses");
        // ---------------- Losses (values and their gradients) ----------------
        lg.size_foveal(&fov);
        let (ptbu, qbu) = (&tape.bu.ptbu[..], &tape.bu.qbu[..]);
        let cmp = Compared {
            jhat: &heads.jhat,
            pttd,
            ptbu,
            phtd: &heads.phtd,
            phbu: &heads.phbu,
            fov: &fov,
        };
        losses::compute(&dm, wt, data, &cmp, &mut terms, &mut lg);
        let total = terms.total(wt);
        let metrics = metrics::metrics(&dm, pttd, ptbu, &tape.attend.atd, &data.cube_px);
        let shown = Shown {
            jhat: &heads.jhat,
            pttd,
            ptbu,
            mbu: &tape.bu.mbu,
            qa: &tape.qa,
            qbu,
        };
        let last = metrics::last_tick(&dm, &shown);
        if let Some(st) = state {
            tape.cells.save(dm.t, st);
            st.tick += dm.t;
            // The prediction the next tick feeds back, by the same formula as in
            // training (so closed loop and training agree to the bit).
            let mut jp = zeros::<S>(dm.nj);
            let hj = tape.cells.j.h_at(dm.t, b, b - 1);
            heads::head_j_row(w.head_j.w, w.head_j.b, hj, &mut jp);
            st.jhat = jp.iter().map(|v| v.to_f64() as f32).collect();
        }
        let out = RunOut {
            terms,
            total,
            metrics,
            last,
        };
        let Some(mut g) = g else {
            return out;
        };
        prof.mark("bwd_start");
        let gr = Bwd { lg, dftd, fov };
        self.backward(
            &dm, &w, &tape, gr, data, &x_in, opts, &mut g, &mut ws, &mut prof, par,
        );
        prof.mark("end");
        prof.report();
        out
    }

    /// The forward of everything the loss reads: CNN, BU branch, encoder over
    /// every frame; the recurrent loop (TD query, fusion decoder, TD attention,
    /// H-LSTM) per tick; the heads over every tick.
    #[allow(clippy::too_many_arguments)]
    fn forward<S: Scalar>(
        &self,
        dm: &Dims,
        w: &W<S>,
        data: &BatchData<S>,
        j_in: &[S],
        x_in: &[S],
        opts: &RunOpts,
        state: Option<&StepState>,
        ws: &mut Ws<S>,
        prof: &mut Prof,
        par: Par,
    ) -> Tape<S> {
        let (b, hs, nq) = (dm.b, dm.hs, dm.ntd * dm.d);
        prof.mark("cnn_fwd");
        let trunk = cnn::forward(dm, w, x_in, &mut ws.conv, par);
        let ftd = td::head_forward(dm, w, &trunk.a2, &mut ws.conv, par);
        prof.mark("bu_fwd");
        let bu = bu::forward(
            dm,
            w,
            self.cfg.tau_bu as f64,
            &trunk.a2,
            &ftd,
            &mut ws.conv,
            par,
        );
        prof.mark("enc_fwd");
        let mut fuse = Fuse::forward_encoder(dm, w, &bu.qbu, par);

        prof.mark("loop_fwd");
        let tau_td = match (opts.learn_tau_td, w.log_tau) {
            (true, Some(lt)) => lt[0].exp(),
            (true, None) => panic!("learn_tau_td is set but the store has no {LOG_TAU_TD}"),
            (false, _) => S::from_f64(opts.tau_td),
        };
        let mut attend = Attend::new(dm, tau_td);
        let mut cells = Hlstm::new(dm);
        if let Some(st) = state {
            cells.load(st, dm.t);
        }
        let tick0 = state.map_or(0, |st| st.tick);
        let prev_jhat: Vec<S> = match state {
            Some(st) if st.jhat.len() == dm.nj => {
                st.jhat.iter().map(|&v| S::from_f64(v as f64)).collect()
            }
            _ => zeros::<S>(dm.nj),
        };
        let mut query = Query::new(dm);
        let mut qa = zeros::<S>(dm.n * nq);
        for t in 0..dm.t {
            query.forward(dm, w, t, &cells.shared.h[t * b * hs..(t + 1) * b * hs]);
            let qr = t * b * nq..(t + 1) * b * nq;
            fuse.forward_tick(dm, w, t, &query.qtd[qr.clone()], &bu.qbu, &mut qa[qr]);
            // TD attention (the A² step) on this tick's f_TD.
            attend.forward(dm, t, &qa, &ftd);
            let ji = JointIn {
                noisy: j_in,
                clean: &data.joints,
                prev_jhat: &prev_jhat,
                fed_back: fed_back(tick0, t, opts.blind_ticks),
            };
            cells.forward_tick(dm, w, t, &attend.pttd, &bu.ptbu, &ji);
        }
        prof.mark("heads_fwd");
        let heads = heads::forward(dm, w, &cells, par);
        Tape {
            tick0,
            trunk,
            ftd,
            bu,
            fuse,
            query,
            qa,
            attend,
            cells,
            heads,
        }
    }

    /// Full BPTT from the loss's gradients, in the reverse order of the forward.
    #[allow(clippy::too_many_arguments)]
    fn backward<S: Scalar>(
        &self,
        dm: &Dims,
        w: &W<S>,
        tape: &Tape<S>,
        gr: Bwd<S>,
        data: &BatchData<S>,
        x_in: &[S],
        opts: &RunOpts,
        g: &mut G<S>,
        ws: &mut Ws<S>,
        prof: &mut Prof,
        par: Par,
    ) {
        let Bwd {
            mut lg,
            mut dftd,
            fov,
        } = gr;
        let (b, hs, ntd, nbu, hw) = (dm.b, dm.hs, dm.ntd, dm.nbu, dm.hw);
        let (ftd, a2) = (&tape.ftd, &tape.trunk.a2);
        let (cells, attend, fuse) = (&tape.cells, &tape.attend, &tape.fuse);
        prof.mark("fov_bwd");
        let pts = [&attend.pttd[..], &tape.heads.phtd[..]];
        let dpts = [&mut lg.dpttd[..], &mut lg.dphtd[..]];
        let (cws, ctws) = (&mut ws.conv, &mut ws.convt);
        let (dfo, dtg) = (&mut lg.dfo, &lg.dtg);
        fov.backward(
            dm,
            w,
            ftd,
            pts,
            &data.images,
            dfo,
            dtg,
            &mut dftd,
            dpts,
            g,
            cws,
            ctws,
            par,
        );
        prof.mark("heads_bwd");
        // Heads → gradients on the cells' outputs (slots 1..=T).
        let mut dcells = HlstmGrad::new(dm, cells);
        let (dphtd, dphbu) = (&lg.dphtd, &lg.dphbu);
        heads::backward(dm, w, cells, dphtd, dphbu, &lg.djhat, &mut dcells, g, par);
        prof.mark("loop_bwd");
        // Reverse time.
        let mut dscore = zeros::<S>(ntd * hw);
        let mut tmp = zeros::<S>(hw.max(nbu).max(ntd));
        let mut dqa = zeros::<S>(b * ntd * dm.d);
        let mut dqtd = zeros::<S>(b * ntd * dm.d);
        let mut dq1 = zeros::<S>(b * dm.qh);
        let mut dqbu = zeros::<S>(tape.bu.qbu.len());
        let mut dfuse = FuseGrad::new(dm, fuse);
        let mut dscale = S::zero();
        for t in (0..dm.t).rev() {
            let fb = fed_back(tape.tick0, t, opts.blind_ticks);
            cells.backward_tick(dm, w, t, fb, &mut dcells, &mut lg.dpttd, &mut lg.dptbu, g);
            let (qa, dpttd) = (&tape.qa, &lg.dpttd);
            let (dsc, tm) = (&mut dscore, &mut tmp);
            attend.backward(
                dm,
                t,
                qa,
                ftd,
                dpttd,
                &mut dqa,
                &mut dftd,
                dsc,
                tm,
                &mut dscale,
            );
            fuse.backward_tick(
                dm, w, t, &dqa, &mut dqtd, &mut dqbu, &mut dfuse, g, &mut tmp,
            );
            let hsr = t * b * hs..(t + 1) * b * hs;
            let (hs_prev, dhs) = (&cells.shared.h[hsr.clone()], &mut dcells.shared.dh[hsr]);
            tape.query
                .backward(dm, w, t, hs_prev, &dqtd, &mut dq1, dhs, g);
        }
        prof.mark("lstm_w");
        // LSTM weights over all ticks at once.
        cells.weight_grads(dm, &dcells, g, par);
        if let (true, Some(lt)) = (opts.learn_tau_td, g.log_tau.as_deref_mut()) {
            // scale = 1/(√d·e^{lt}) ⇒ ∂scale/∂lt = −scale.
            lt[0] += -attend.scale * dscale;
        }
        prof.mark("enc_bwd");
        fuse.backward_encoder(dm, w, &dfuse, &mut dqbu, g, &mut tmp, par);
        prof.mark("bu_bwd");
        let dfbu = tape
            .bu
            .maps_backward(dm, ftd, &dqbu, &lg.dptbu, &mut dftd, &mut tmp);
        prof.mark("cnn_bwd");
        let mut da2 = zeros::<S>(a2.len());
        let cws = &mut ws.conv;
        td::head_backward(dm, w, a2, ftd, &mut dftd, &mut da2, g, cws, par);
        tape.bu
            .head_backward(dm, w, a2, &dfbu, &mut da2, g, cws, par);
        cnn::backward(dm, w, &tape.trunk, x_in, da2, g, cws, par);
    }
}

/// Whether episode tick `tick0 + t` feeds back the previous joint prediction.
fn fed_back(tick0: usize, t: usize, blind_ticks: usize) -> bool {
    let tau = tick0 + t;
    tau > 0 && tau < blind_ticks
}

/// Convolution workspaces of one run.
#[derive(Default)]
struct Ws<S> {
    conv: ConvWs<S>,
    convt: ConvTWs<S>,
}

/// Everything the forward keeps for the backward and the outputs.
struct Tape<S> {
    /// The episode tick of the run's first tick (closed loop).
    tick0: usize,
    trunk: Trunk<S>,
    /// `f_TD`, `[N, 32, 32, d]`.
    ftd: Vec<S>,
    bu: Bu<S>,
    fuse: Fuse<S>,
    query: Query<S>,
    /// Amalgamated queries `q_A`, `[N, n_td, d]`.
    qa: Vec<S>,
    attend: Attend<S>,
    cells: Hlstm<S>,
    heads: Heads<S>,
}

/// What the backward starts from: the loss's gradients, the peripheral
/// decoder's `∂L/∂f_TD`, the foveal activations.
struct Bwd<S> {
    lg: LossGrads<S>,
    dftd: Vec<S>,
    fov: Foveal<S>,
}

/// Phase timer of [`A3Model::run`], on when `A3_PROFILE` is set (profiling aid;
/// prints each phase's wall time to stderr).
struct Prof {
    on: bool,
    last: std::time::Instant,
    phases: Vec<(&'static str, f64)>,
    cur: &'static str,
}
impl Prof {
    fn new() -> Self {
        Prof {
            on: std::env::var_os("A3_PROFILE").is_some(),
            last: std::time::Instant::now(),
            phases: Vec::new(),
            cur: "setup",
        }
    }
    fn mark(&mut self, name: &'static str) {
        if self.on {
            let now = std::time::Instant::now();
            self.phases
                .push((self.cur, (now - self.last).as_secs_f64()));
            self.last = now;
            self.cur = name;
        }
    }
    fn report(&self) {
        if self.on {
            let s: Vec<String> = self
                .phases
                .iter()
                .map(|(n, t)| format!("{n} {:.0}ms", t * 1e3))
                .collect();
            eprintln!("[a3 profile] {}", s.join(", "));
        }
    }
}

impl Trainable for A3Model {
    type State = StepState;

    fn init(&self, seed: u64) -> ParamStore {
        let mut rng = init::seeded_rng(seed);
        let mut ps = ParamStore::default();
        for (name, shape) in self.layout() {
            let is_bias = name.ends_with("bias") || name.ends_with(".bias");
            let is_ln_gain = (name.contains(".ln") || name.ends_with("norm.weight"))
                && name.ends_with(".weight");
            let v = if name == LOG_TAU_TD {
                vec![self.cfg.tau_td.ln()]
            } else if is_ln_gain {
                vec![1.0; shape.iter().product()]
            } else if is_bias {
                init::zeros(&shape)
            } else if name.ends_with("weight_hh") {
                init::orthogonal(&mut rng, &shape)
            } else {
                init::xavier_uniform(&mut rng, &shape)
            };
            ps.add(&name, &shape, v);
        }
        ps
    }

    fn forward_backward(
        &self,
        params: &mut ParamStore,
        batch: &Batch,
        cfg: &TrainConfig,
        noise_seed: u64,
    ) -> (LossTerms, AttnMetrics) {
        let data = BatchData::<f32>::from_batch(&self.cfg, batch);
        let opts = RunOpts {
            weights: term_weights(&self.cfg, &cfg.losses, cfg.alpha as f64, cfg.beta as f64),
            sigma2: cfg.heatmap_sigma2 as f64,
            fovea_border: cfg.fovea_border,
            learn_tau_td: cfg.learn_tau_td,
            tau_td: cfg.model.tau_td as f64,
            joint_noise: cfg.joint_noise as f64,
            image_noise: cfg.image_noise as f64,
            noise_seed,
            blind_ticks: cfg.blind_ticks,
            blind_frames: cfg.blind_frames,
        };
        let par = self.par();
        let out = self.run(
            &params.names,
            &params.values,
            Some(&mut params.grads),
            &data,
            &opts,
            None,
            par,
        );
        (out.terms.loss_terms(out.total), out.metrics)
    }

    fn scheduled(&self, recipe: &TrainConfig) -> Option<Self> {
        (recipe.model != self.cfg).then(|| A3Model {
            cfg: recipe.model,
            ..self.clone()
        })
    }

    fn zero_state(&self) -> StepState {
        self.zero_step_state()
    }

    fn step(
        &self,
        params: &ParamStore,
        state: &mut StepState,
        image: &[u8],
        joints: &[f32],
    ) -> TickView {
        self.forward_step(params, state, image, joints, &mut |_, _| {})
            .clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkpoint_runs_at_the_td_temperature_its_last_epoch_trained_at() {
        use super::super::adam::{Adam, AdamConfig};
        use super::super::checkpoint::{Checkpoint, RunInfo};
        let cfg = ModelConfig {
            tau_td: 0.01,
            ..Default::default()
        };
        let params = A3Model::new(cfg, false).init(1);
        let tau = |epoch| {
            let ckpt = Checkpoint {
                params: params.clone(),
                adam: Adam::new(AdamConfig::default(), &params),
                epoch,
                train: TrainConfig {
                    tau_td_warm: 1.0,
                    tau_td_warm_epochs: 2,
                    ..TrainConfig::paper(cfg)
                },
                bounds: a3rnn_data::dataset::compute_bounds(&[]),
                run: RunInfo {
                    seed: 0,
                    batch: 1,
                    threads: 1,
                    gemm: None,
                },
                places: vec![],
            };
            A3Model::from_checkpoint(&ckpt).unwrap().0.cfg.tau_td
        };
        assert!((tau(1) - 1.0).abs() < 1e-6, "{}", tau(1));
        assert!((tau(2) / 0.1 - 1.0).abs() < 1e-5, "{}", tau(2));
        assert_eq!((tau(3), tau(300)), (0.01, 0.01));
    }
}
