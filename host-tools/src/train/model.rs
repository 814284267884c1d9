//! The A³RNN model of model.md in the trainer: parameter layout, forward over a
//! batch of whole sequences, full BPTT, every loss term of §5 and the six
//! variants of §6, generic over [`Scalar`] so the f64 gradient checks run the
//! same code as f32 training.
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
use super::ops::activations::{
    leaky_relu, leaky_relu_backward, relu, relu_backward, sigmoid, sigmoid_backward,
};
use super::ops::bilinear::{self, MapDims};
use super::ops::conv2d::{self, ConvGeom, ConvWs};
use super::ops::conv_transpose::{self, ConvTGeom, ConvTWs};
use super::ops::mha::{self, MhaDims};
use super::ops::spatial_softmax::{self, Scores};
use super::ops::{attention_pool, heatmap, layernorm, linear, losses, lstm, Scalar};
use a3rnn_runtime::config::{cap, Fusion, LossSwitches, ModelConfig};
use a3rnn_runtime::coords::feat_to_image_px;
use a3rnn_runtime::params::Param;
use faer::Par;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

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

/// Closed-loop recurrent state (all cells), f32.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepState {
    /// `[h_td, c_td, h_bu, c_bu, h_j, c_j, h_s, c_s]`.
    pub hc: [Vec<f32>; 8],
    /// Ticks stepped since the episode began.
    pub tick: usize,
    /// The last joint prediction (normalised), fed back while `tick < blind_ticks`.
    pub jhat: Vec<f32>,
    /// The episode's first frame, shown again while `tick < blind_ticks` with
    /// `blind_frames`.
    pub first_frame: Vec<u8>,
}

/// Knobs of one run of the network.
#[derive(Clone, Debug)]
pub struct RunOpts {
    /// Weight of each loss term (0 = off, not computed).
    pub weights: [f64; N_TERMS],
    /// σ² of the peripheral heatmaps.
    pub sigma2: f64,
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
    /// Loss terms in [`LossTerms`] order.
    pub terms: [f64; N_TERMS],
    /// Weighted total.
    pub total: f64,
    /// Attention metrics.
    pub metrics: AttnMetrics,
    /// Views of the last tick (used by `step`, B = 1).
    pub last: TickView,
}

fn take<S, const K: usize>(g: &mut [Vec<S>], ids: [usize; K]) -> [Vec<S>; K] {
    ids.map(|i| std::mem::take(&mut g[i]))
}
fn put<S, const K: usize>(g: &mut [Vec<S>], ids: [usize; K], v: [Vec<S>; K]) {
    for (i, x) in ids.into_iter().zip(v) {
        g[i] = x;
    }
}
fn zeros<S: Scalar>(n: usize) -> Vec<S> {
    vec![S::zero(); n]
}
/// Feature-map coordinate → image pixel for any `img` (equals
/// [`feat_to_image_px`] at the project's 64×64): cell `c` covers pixels `2c`, `2c+1`.
pub(crate) fn feat_px<S: Scalar>(x: S, feat: usize) -> S {
    S::from_f64(2.0 * (feat as f64 - 1.0)) * x + S::from_f64(0.5)
}

/// LayerNorm buffers of `rows × d`.
#[derive(Clone, Debug, Default)]
struct Ln<S> {
    y: Vec<S>,
    xhat: Vec<S>,
    rstd: Vec<S>,
}
impl<S: Scalar> Ln<S> {
    fn new(rows: usize, d: usize) -> Self {
        Ln {
            y: zeros(rows * d),
            xhat: zeros(rows * d),
            rstd: zeros(rows),
        }
    }
}
/// Attention sublayer buffers.
#[derive(Clone, Debug, Default)]
struct Att<S> {
    q: Vec<S>,
    k: Vec<S>,
    v: Vec<S>,
    att: Vec<S>,
    o: Vec<S>,
    out: Vec<S>,
}
impl<S: Scalar> Att<S> {
    fn new(m: &MhaDims, kv: bool) -> Self {
        let (rq, rk) = (m.nb * m.lq * m.d, if kv { m.nb * m.lk * m.d } else { 0 });
        Att {
            q: zeros(rq),
            k: zeros(rk),
            v: zeros(rk),
            att: zeros(m.att_len()),
            o: zeros(rq),
            out: zeros(rq),
        }
    }
}
/// One Transformer layer's buffers (encoder: no `ca`; `ln3` unused).
#[derive(Clone, Debug, Default)]
struct Block<S> {
    x0: Vec<S>,
    ln1: Ln<S>,
    sa: Att<S>,
    x1: Vec<S>,
    ln2: Ln<S>,
    ca: Att<S>,
    x2: Vec<S>,
    ln3: Ln<S>,
    fh: Vec<S>,
    fo: Vec<S>,
    x3: Vec<S>,
    lnf: Ln<S>,
}

/// Parameter indices, resolved once per run.
struct Ids {
    p: Vec<usize>,
    per: [usize; 4],
    fov: [usize; 4],
    log_tau: Option<usize>,
}
impl Ids {
    fn new(names: &[String]) -> Self {
        let f = |n: &str| names.iter().position(|x| x == n).unwrap_or(usize::MAX);
        Ids {
            p: Param::ALL.iter().map(|p| f(p.name())).collect(),
            per: [
                f(rec::PER0_W),
                f(rec::PER0_B),
                f(rec::PER2_W),
                f(rec::PER2_B),
            ],
            fov: [
                f(rec::FOV0_W),
                f(rec::FOV0_B),
                f(rec::FOV2_W),
                f(rec::FOV2_B),
            ],
            log_tau: names.iter().position(|x| x == LOG_TAU_TD),
        }
    }
    fn at(&self, p: Param) -> usize {
        let i = self.p[p as usize];
        assert!(
            i != usize::MAX,
            "parameter {} missing from the store",
            p.name()
        );
        i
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
    #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
    pub fn run<S: Scalar>(
        &self,
        names: &[String],
        w: &[Vec<S>],
        mut grads: Option<&mut [Vec<S>]>,
        data: &BatchData<S>,
        opts: &RunOpts,
        state: Option<&mut StepState>,
        par: Par,
    ) -> RunOut {
        let dm = self.dims(data.b, data.t);
        let Dims {
            b,
            t: tt,
            n,
            img,
            feat,
            hw,
            t1,
            t2,
            nbu,
            d,
            ntd,
            heads,
            ffn,
            qh,
            h,
            hs,
            nj,
            bu,
            fusion,
        } = dm;
        let held;
        let data = if opts.blind_frames && opts.blind_ticks > 1 && state.is_none() {
            held = data.hold_first_frame(opts.blind_ticks);
            &held
        } else {
            data
        };
        let ids = Ids::new(names);
        let mut prof = Prof::new();
        let p = |q: Param| &w[ids.at(q)][..];
        let wt = &opts.weights;
        // Input noise (training recipe); zero in closed loop.
        let (x_in, j_in) = self.noisy_inputs(data, opts);

        prof.mark("cnn_fwd");
        // ---------------- CNN over every frame ----------------
        let g1 = ConvGeom::new(img, img, 3, t1, 3, 2, 1);
        let g2 = ConvGeom::new(feat, feat, t1, t2, 3, 1, 1);
        let gbu = ConvGeom::new(feat, feat, t2, nbu, 3, 1, 1);
        let gtd = ConvGeom::new(feat, feat, t2, d, 3, 1, 1);
        let mut cws: ConvWs<S> = ConvWs::default();
        let mut a1 = zeros::<S>(n * hw * t1);
        conv2d::forward(
            &g1,
            &x_in,
            n,
            p(Param::Trunk1W),
            p(Param::Trunk1B),
            &mut a1,
            &mut cws,
            par,
        );
        leaky_relu(&mut a1);
        let mut a2 = zeros::<S>(n * hw * t2);
        conv2d::forward(
            &g2,
            &a1,
            n,
            p(Param::Trunk2W),
            p(Param::Trunk2B),
            &mut a2,
            &mut cws,
            par,
        );
        leaky_relu(&mut a2);
        let mut ftd = zeros::<S>(n * hw * d);
        conv2d::forward(
            &gtd,
            &a2,
            n,
            p(Param::TdHeadW),
            p(Param::TdHeadB),
            &mut ftd,
            &mut cws,
            par,
        );
        leaky_relu(&mut ftd);

        prof.mark("bu_fwd");
        // ---------------- BU maps, points, pseudo-queries ----------------
        let bu_scale = S::from_f64(1.0 / self.cfg.tau_bu as f64);
        let bu_view = Scores {
            rows: nbu,
            h: feat,
            w: feat,
            rs: 1,
            ps: nbu,
        };
        let (mut fbu, mut mbu, mut ptbu, mut qbu) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        if bu {
            fbu = zeros::<S>(n * hw * nbu);
            conv2d::forward(
                &gbu,
                &a2,
                n,
                p(Param::BuHeadW),
                p(Param::BuHeadB),
                &mut fbu,
                &mut cws,
                par,
            );
            mbu = zeros::<S>(n * nbu * hw);
            ptbu = zeros::<S>(n * nbu * 2);
            qbu = zeros::<S>(n * nbu * d);
            // Frames are independent (disjoint writes): split over threads when allowed.
            let min_len = if matches!(par, Par::Rayon(_)) {
                1
            } else {
                usize::MAX
            };
            mbu.par_chunks_mut(nbu * hw)
                .zip(ptbu.par_chunks_mut(nbu * 2))
                .zip(qbu.par_chunks_mut(nbu * d))
                .enumerate()
                .with_min_len(min_len)
                .for_each(|(f, ((m, pt), q))| {
                    spatial_softmax::forward(
                        &bu_view,
                        &fbu[f * hw * nbu..(f + 1) * hw * nbu],
                        bu_scale,
                        m,
                        pt,
                    );
                    attention_pool::forward(m, &ftd[f * hw * d..(f + 1) * hw * d], nbu, hw, d, q);
                });
        }

        prof.mark("enc_fwd");
        // ---------------- Transformer encoder over every frame ----------------
        let enc_m = MhaDims {
            nb: n,
            lq: nbu,
            lk: nbu,
            d,
            heads,
        };
        let mut enc = Block::<S>::default();
        let (mut kc, mut vc) = (Vec::new(), Vec::new());
        if fusion == Fusion::Transformer {
            let r = n * nbu;
            enc.x0 = qbu.clone();
            let emb = p(Param::BuEmbed);
            for row in enc.x0.chunks_exact_mut(nbu * d) {
                for (v, &e) in row.iter_mut().zip(emb) {
                    *v += e;
                }
            }
            enc.ln1 = Ln::new(r, d);
            layernorm::forward(
                &enc.x0,
                p(Param::EncLn1W),
                p(Param::EncLn1B),
                &mut enc.ln1.y,
                &mut enc.ln1.xhat,
                &mut enc.ln1.rstd,
            );
            enc.sa = Att::new(&enc_m, true);
            self_attn_fwd(
                &enc_m,
                &enc.ln1.y,
                p(Param::EncSaInW),
                p(Param::EncSaInB),
                p(Param::EncSaOutW),
                p(Param::EncSaOutB),
                &mut enc.sa,
                par,
            );
            enc.x1 = add(&enc.x0, &enc.sa.out);
            enc.ln2 = Ln::new(r, d);
            layernorm::forward(
                &enc.x1,
                p(Param::EncLn2W),
                p(Param::EncLn2B),
                &mut enc.ln2.y,
                &mut enc.ln2.xhat,
                &mut enc.ln2.rstd,
            );
            enc.fh = zeros(r * ffn);
            enc.fo = zeros(r * d);
            ffn_fwd(
                &enc.ln2.y,
                r,
                p(Param::EncFfnW1),
                p(Param::EncFfnB1),
                p(Param::EncFfnW2),
                p(Param::EncFfnB2),
                &mut enc.fh,
                &mut enc.fo,
                par,
            );
            enc.x2 = add(&enc.x1, &enc.fo);
            enc.lnf = Ln::new(r, d);
            layernorm::forward(
                &enc.x2,
                p(Param::EncNormW),
                p(Param::EncNormB),
                &mut enc.lnf.y,
                &mut enc.lnf.xhat,
                &mut enc.lnf.rstd,
            );
            // Cross-attention K/V of the encoded BU tokens: once per frame.
            kc = zeros(r * d);
            vc = zeros(r * d);
            let (wi, bi) = (p(Param::DecCaInW), p(Param::DecCaInB));
            linear::forward(
                &enc.lnf.y,
                r,
                &wi[d * d..2 * d * d],
                &bi[d..2 * d],
                &mut kc,
                par,
            );
            linear::forward(&enc.lnf.y, r, &wi[2 * d * d..], &bi[2 * d..], &mut vc, par);
        }

        prof.mark("loop_fwd");
        // ---------------- Recurrent loop ----------------
        let tau_td = match (opts.learn_tau_td, ids.log_tau) {
            (true, Some(i)) => w[i][0].exp(),
            (true, None) => panic!("learn_tau_td is set but the store has no {LOG_TAU_TD}"),
            (false, _) => S::from_f64(opts.tau_td),
        };
        let td_scale = S::one() / ((S::from_f64(d as f64)).sqrt() * tau_td);
        let td_view = Scores {
            rows: ntd,
            h: feat,
            w: feat,
            rs: hw,
            ps: 1,
        };
        let nm = if bu { 3 } else { 2 };
        let (xin_td, xin_bu, xin_j) = (2 * ntd + hs, 2 * nbu + hs, nj + hs);
        // h/c arrays hold T+1 slots: slot 0 = initial state.
        let mut hc: Vec<Vec<S>> = [h, h, h, h, h, h, hs, hs]
            .iter()
            .map(|&k| zeros::<S>((tt + 1) * b * k))
            .collect();
        let tick0 = state.as_deref().map_or(0, |st| st.tick);
        let fed_back = |t: usize| {
            let tau = tick0 + t;
            tau > 0 && tau < opts.blind_ticks
        };
        let prev_jhat: Vec<S> = match state.as_deref() {
            Some(st) if st.jhat.len() == nj => {
                st.jhat.iter().map(|&v| S::from_f64(v as f64)).collect()
            }
            _ => zeros::<S>(nj),
        };
        if let Some(st) = state.as_deref() {
            for (dst, src) in hc.iter_mut().zip(&st.hc) {
                if src.len() == dst.len() / (tt + 1) {
                    for (a, &v) in dst.iter_mut().zip(src) {
                        *a = S::from_f64(v as f64);
                    }
                }
            }
        }
        let mut q1 = zeros::<S>(n * qh);
        let mut qtd = zeros::<S>(n * ntd * d);
        let mut qa = zeros::<S>(n * ntd * d);
        let mut scores = zeros::<S>(n * ntd * hw);
        let mut atd = zeros::<S>(n * ntd * hw);
        let mut pttd = zeros::<S>(n * ntd * 2);
        let mut xtd = zeros::<S>(n * xin_td);
        let mut xbu = zeros::<S>(if bu { n * xin_bu } else { 0 });
        let mut xj = zeros::<S>(n * xin_j);
        let mut xs = zeros::<S>(n * nm * h);
        let mut gtd_ = zeros::<S>(n * 4 * h);
        let mut gbu_ = zeros::<S>(if bu { n * 4 * h } else { 0 });
        let mut gj_ = zeros::<S>(n * 4 * h);
        let mut gs_ = zeros::<S>(n * 4 * hs);
        let dec_m = MhaDims {
            nb: b,
            lq: ntd,
            lk: ntd,
            d,
            heads,
        };
        let cross_m = MhaDims {
            nb: b,
            lq: ntd,
            lk: nbu,
            d,
            heads,
        };
        let rb = b * ntd;
        let mut dec: Vec<Block<S>> = Vec::new();
        if fusion == Fusion::Transformer {
            dec = (0..tt)
                .map(|_| Block {
                    x0: zeros(rb * d),
                    ln1: Ln::new(rb, d),
                    sa: Att::new(&dec_m, true),
                    x1: zeros(rb * d),
                    ln2: Ln::new(rb, d),
                    ca: Att::new(&cross_m, false),
                    x2: zeros(rb * d),
                    ln3: Ln::new(rb, d),
                    fh: zeros(rb * ffn),
                    fo: zeros(rb * d),
                    x3: zeros(rb * d),
                    lnf: Ln::new(rb, d),
                })
                .collect();
        }
        let (fin, mut fcat, mut fmh) = ((ntd + nbu) * d, Vec::new(), Vec::new());
        if fusion == Fusion::Mlp {
            fcat = zeros::<S>(n * fin);
            fmh = zeros::<S>(n * ffn);
        }
        for t in 0..tt {
            let (f0, f1) = (t * b, (t + 1) * b);
            let hsr = t * b * hs..(t + 1) * b * hs;
            // TD queries from the previous shared state.
            linear::forward(
                &hc[6][hsr.clone()],
                b,
                p(Param::QueryW1),
                p(Param::QueryB1),
                &mut q1[f0 * qh..f1 * qh],
                Par::Seq,
            );
            leaky_relu(&mut q1[f0 * qh..f1 * qh]);
            linear::forward(
                &q1[f0 * qh..f1 * qh],
                b,
                p(Param::QueryW2),
                p(Param::QueryB2),
                &mut qtd[f0 * ntd * d..f1 * ntd * d],
                Par::Seq,
            );
            let qr = f0 * ntd * d..f1 * ntd * d;
            match fusion {
                Fusion::None => {
                    qa[qr.clone()].copy_from_slice(&qtd[qr.clone()]);
                }
                Fusion::Mlp => {
                    for bi in 0..b {
                        let f = f0 + bi;
                        let row = &mut fcat[f * fin..(f + 1) * fin];
                        row[..ntd * d].copy_from_slice(&qtd[f * ntd * d..(f + 1) * ntd * d]);
                        row[ntd * d..].copy_from_slice(&qbu[f * nbu * d..(f + 1) * nbu * d]);
                    }
                    linear::forward(
                        &fcat[f0 * fin..f1 * fin],
                        b,
                        p(Param::FuseMlpW1),
                        p(Param::FuseMlpB1),
                        &mut fmh[f0 * ffn..f1 * ffn],
                        Par::Seq,
                    );
                    leaky_relu(&mut fmh[f0 * ffn..f1 * ffn]);
                    linear::forward(
                        &fmh[f0 * ffn..f1 * ffn],
                        b,
                        p(Param::FuseMlpW2),
                        p(Param::FuseMlpB2),
                        &mut qa[qr.clone()],
                        Par::Seq,
                    );
                }
                Fusion::Transformer => {
                    let blk = &mut dec[t];
                    blk.x0.copy_from_slice(&qtd[qr.clone()]);
                    let emb = p(Param::TdEmbed);
                    for row in blk.x0.chunks_exact_mut(ntd * d) {
                        for (v, &e) in row.iter_mut().zip(emb) {
                            *v += e;
                        }
                    }
                    layernorm::forward(
                        &blk.x0,
                        p(Param::DecLn1W),
                        p(Param::DecLn1B),
                        &mut blk.ln1.y,
                        &mut blk.ln1.xhat,
                        &mut blk.ln1.rstd,
                    );
                    self_attn_fwd(
                        &dec_m,
                        &blk.ln1.y,
                        p(Param::DecSaInW),
                        p(Param::DecSaInB),
                        p(Param::DecSaOutW),
                        p(Param::DecSaOutB),
                        &mut blk.sa,
                        Par::Seq,
                    );
                    add_into(&blk.x0, &blk.sa.out, &mut blk.x1);
                    layernorm::forward(
                        &blk.x1,
                        p(Param::DecLn2W),
                        p(Param::DecLn2B),
                        &mut blk.ln2.y,
                        &mut blk.ln2.xhat,
                        &mut blk.ln2.rstd,
                    );
                    let (wi, bi) = (p(Param::DecCaInW), p(Param::DecCaInB));
                    linear::forward(
                        &blk.ln2.y,
                        rb,
                        &wi[..d * d],
                        &bi[..d],
                        &mut blk.ca.q,
                        Par::Seq,
                    );
                    let kr = f0 * nbu * d..f1 * nbu * d;
                    mha::forward(
                        &cross_m,
                        &blk.ca.q,
                        &kc[kr.clone()],
                        &vc[kr],
                        &mut blk.ca.att,
                        &mut blk.ca.o,
                    );
                    linear::forward(
                        &blk.ca.o,
                        rb,
                        p(Param::DecCaOutW),
                        p(Param::DecCaOutB),
                        &mut blk.ca.out,
                        Par::Seq,
                    );
                    add_into(&blk.x1, &blk.ca.out, &mut blk.x2);
                    layernorm::forward(
                        &blk.x2,
                        p(Param::DecLn3W),
                        p(Param::DecLn3B),
                        &mut blk.ln3.y,
                        &mut blk.ln3.xhat,
                        &mut blk.ln3.rstd,
                    );
                    ffn_fwd(
                        &blk.ln3.y,
                        rb,
                        p(Param::DecFfnW1),
                        p(Param::DecFfnB1),
                        p(Param::DecFfnW2),
                        p(Param::DecFfnB2),
                        &mut blk.fh,
                        &mut blk.fo,
                        Par::Seq,
                    );
                    add_into(&blk.x2, &blk.fo, &mut blk.x3);
                    layernorm::forward(
                        &blk.x3,
                        p(Param::DecNormW),
                        p(Param::DecNormB),
                        &mut qa[qr.clone()],
                        &mut blk.lnf.xhat,
                        &mut blk.lnf.rstd,
                    );
                }
            }
            // TD attention (the A² step) on this tick's f_TD.
            for f in f0..f1 {
                let sc = &mut scores[f * ntd * hw..(f + 1) * ntd * hw];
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
                    &td_view,
                    sc,
                    td_scale,
                    &mut atd[f * ntd * hw..(f + 1) * ntd * hw],
                    &mut pttd[f * ntd * 2..(f + 1) * ntd * 2],
                );
            }
            // H-LSTM.
            for bi in 0..b {
                let f = f0 + bi;
                let hrow = &hc[6][hsr.start + bi * hs..hsr.start + (bi + 1) * hs];
                let r = &mut xtd[f * xin_td..(f + 1) * xin_td];
                r[..2 * ntd].copy_from_slice(&pttd[f * 2 * ntd..(f + 1) * 2 * ntd]);
                r[2 * ntd..].copy_from_slice(hrow);
                if bu {
                    let r = &mut xbu[f * xin_bu..(f + 1) * xin_bu];
                    r[..2 * nbu].copy_from_slice(&ptbu[f * 2 * nbu..(f + 1) * 2 * nbu]);
                    r[2 * nbu..].copy_from_slice(hrow);
                }
                let r = &mut xj[f * xin_j..(f + 1) * xin_j];
                if fed_back(t) {
                    // The previous tick's prediction, with this tick's noise.
                    let pred = &mut r[..nj];
                    if t == 0 {
                        pred.copy_from_slice(&prev_jhat);
                    } else {
                        let hj = &hc[4][t * b * h + bi * h..t * b * h + (bi + 1) * h];
                        head_j_row(p(Param::HeadJW), p(Param::HeadJB), hj, pred);
                    }
                    for (i, v) in pred.iter_mut().enumerate() {
                        *v += j_in[f * nj + i] - data.joints[f * nj + i];
                    }
                } else {
                    r[..nj].copy_from_slice(&j_in[f * nj..(f + 1) * nj]);
                }
                r[nj..].copy_from_slice(hrow);
            }
            let cells: &[CellSpec<S>] = &[
                (
                    0,
                    Param::LstmTdWih,
                    Param::LstmTdWhh,
                    Param::LstmTdB,
                    &xtd,
                    xin_td,
                    h,
                ),
                (
                    2,
                    Param::LstmBuWih,
                    Param::LstmBuWhh,
                    Param::LstmBuB,
                    &xbu,
                    xin_bu,
                    h,
                ),
                (
                    4,
                    Param::LstmJWih,
                    Param::LstmJWhh,
                    Param::LstmJB,
                    &xj,
                    xin_j,
                    h,
                ),
            ];
            for &(k, pw, ph, pb, x, xin, hd) in cells {
                if k == 2 && !bu {
                    continue;
                }
                let gates = match k {
                    0 => &mut gtd_,
                    2 => &mut gbu_,
                    _ => &mut gj_,
                };
                lstm_step(
                    &mut hc,
                    k,
                    t,
                    b,
                    hd,
                    &x[f0 * xin..f1 * xin],
                    p(pw),
                    p(ph),
                    p(pb),
                    &mut gates[f0 * 4 * hd..f1 * 4 * hd],
                );
            }
            for bi in 0..b {
                let f = f0 + bi;
                let r = &mut xs[f * nm * h..(f + 1) * nm * h];
                let s1 = (t + 1) * b * h + bi * h;
                r[..h].copy_from_slice(&hc[0][s1..s1 + h]);
                if bu {
                    r[h..2 * h].copy_from_slice(&hc[2][s1..s1 + h]);
                }
                r[(nm - 1) * h..].copy_from_slice(&hc[4][s1..s1 + h]);
            }
            lstm_step(
                &mut hc,
                6,
                t,
                b,
                hs,
                &xs[f0 * nm * h..f1 * nm * h],
                p(Param::LstmSWih),
                p(Param::LstmSWhh),
                p(Param::LstmSB),
                &mut gs_[f0 * 4 * hs..f1 * 4 * hs],
            );
        }

        prof.mark("heads_fwd");
        // ---------------- Heads over every tick ----------------
        let mut phtd = zeros::<S>(n * 2 * ntd);
        linear::forward(
            &hc[0][b * h..],
            n,
            p(Param::HeadTdW),
            p(Param::HeadTdB),
            &mut phtd,
            par,
        );
        let mut phbu = zeros::<S>(if bu { n * 2 * nbu } else { 0 });
        if bu {
            linear::forward(
                &hc[2][b * h..],
                n,
                p(Param::HeadBuW),
                p(Param::HeadBuB),
                &mut phbu,
                par,
            );
        }
        let mut jhat = zeros::<S>(n * nj);
        linear::forward(
            &hc[4][b * h..],
            n,
            p(Param::HeadJW),
            p(Param::HeadJB),
            &mut jhat,
            par,
        );

        prof.mark("rec_fwd");
        // ---------------- Reconstruction (ticks 0..T-1, targets at t+1) ----------------
        let nr = (tt - 1) * b;
        let ws = |i: usize| S::from_f64(wt[i]);
        let want = |i: usize| wt[i] != 0.0;
        let per_on = want(term::REC_PER) && nr > 0;
        let fov_on = (want(term::FOV_ENC) || want(term::FOV_DEC) || want(term::REG_FOV)) && nr > 0;
        let img_len = img * img * 3;
        let gper0 = ConvTGeom::new(feat, feat, d, REC_CH, 4, 2, 1);
        let gper2 = ConvGeom::new(img, img, REC_CH, 3, 3, 1, 1);
        let gfov0 = ConvTGeom::new(FOV_FEAT, FOV_FEAT, d, REC_CH, 4, 2, 1);
        let gfov2 = ConvGeom::new(FOV_IMG, FOV_IMG, REC_CH, 3, 3, 1, 1);
        let mut ctws: ConvTWs<S> = ConvTWs::default();
        let sigma2 = S::from_f64(opts.sigma2);
        let (heat_pts, heat_w) = if bu {
            (&phbu, 2 * nbu)
        } else {
            (&phtd, 2 * ntd)
        };
        let mut terms = [0.0f64; N_TERMS];
        let train = grads.is_some();
        let mut dftd = zeros::<S>(if train { n * hw * d } else { 0 });
        let mut dphtd = zeros::<S>(n * 2 * ntd);
        let mut dphbu = zeros::<S>(phbu.len());
        if per_on {
            // Peripheral decoder, fused forward + loss + backward per chunk of frames:
            // its activations are the largest of the model (64×64×8 per frame) and
            // nothing else needs them, so they live in chunk-sized workspaces. The
            // frames are split into one contiguous part per thread (partial weight
            // gradients summed in part order: deterministic for a thread count).
            let pc = PerCtx {
                gper0,
                gper2,
                w: [
                    &w[ids.per[0]][..],
                    &w[ids.per[1]],
                    &w[ids.per[2]],
                    &w[ids.per[3]],
                ],
                ftd: &ftd,
                pts: heat_pts,
                pw: heat_w,
                images: &data.images[b * img_len..],
                feat,
                d,
                img_len,
                sigma2,
                scale: S::from_f64(2.0 * wt[term::REC_PER] / (nr * img_len) as f64),
            };
            let parts = match par {
                Par::Rayon(k) => k.get().min(nr),
                _ => 1,
            };
            let per = nr.div_ceil(parts);
            let dpts_all = if bu { &mut dphbu } else { &mut dphtd };
            let results: Vec<(f64, Option<[Vec<S>; 4]>)> = if train {
                let dft = dftd[..nr * hw * d].par_chunks_mut(per * hw * d);
                let dpt = dpts_all[..nr * heat_w].par_chunks_mut(per * heat_w);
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
                if let (Some(gp), Some(g)) = (gp, grads.as_deref_mut()) {
                    for (k, part) in gp.iter().enumerate() {
                        add_to(&mut g[ids.per[k]], part);
                    }
                }
            }
            terms[term::REC_PER] = sq / (nr * img_len) as f64;
        }
        prof.mark("fov_fwd");
        let fmd = MapDims {
            h: feat,
            w: feat,
            c: d,
        };
        let imd = MapDims {
            h: img,
            w: img,
            c: 3,
        };
        let np = nr * ntd;
        let fpl = FOV_FEAT * FOV_FEAT * d;
        let fil = FOV_IMG * FOV_IMG * 3;
        let fhl = FOV_IMG * FOV_IMG * REC_CH;
        // Foveal: side 0 = encoder-side points pt_TD_t, side 1 = decoder-side p̂_TD_{t+1}.
        let mut fov: [FovBuf<S>; 2] = Default::default();
        if fov_on {
            for (side, fb) in fov.iter_mut().enumerate() {
                let pts = if side == 0 { &pttd } else { &phtd };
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
                        let tgt_img = &data.images[(f + b) * img_len..(f + b + 1) * img_len];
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
                conv_transpose::forward(
                    &gfov0,
                    &fb.patch,
                    np,
                    &w[ids.fov[0]],
                    &w[ids.fov[1]],
                    &mut fb.h1,
                    &mut ctws,
                    par,
                );
                leaky_relu(&mut fb.h1);
                fb.out = zeros(np * fil);
                conv2d::forward(
                    &gfov2,
                    &fb.h1,
                    np,
                    &w[ids.fov[2]],
                    &w[ids.fov[3]],
                    &mut fb.out,
                    &mut cws,
                    par,
                );
                sigmoid(&mut fb.out);
            }
        }

        prof.mark("losses");
        // ---------------- Losses (values and their gradients) ----------------
        let mut djhat = zeros::<S>(n * nj);
        let mut dpttd = zeros::<S>(n * 2 * ntd);
        let mut dptbu = zeros::<S>(ptbu.len());
        let mut dfo: [Vec<S>; 2] = [zeros(fov[0].out.len()), zeros(fov[1].out.len())];
        let mut dtg: [Vec<S>; 2] = [zeros(fov[0].target.len()), zeros(fov[1].target.len())];
        if nr > 0 {
            if want(term::BODY) {
                terms[term::BODY] = losses::mse(
                    &jhat[..nr * nj],
                    &data.joints[b * nj..],
                    ws(term::BODY),
                    Some(&mut djhat[..nr * nj]),
                    None,
                )
                .to_f64();
            }
            if fov_on {
                let [d0, d1] = &mut dfo;
                let [t0, t1] = &mut dtg;
                if want(term::FOV_ENC) {
                    terms[term::FOV_ENC] = losses::mse(
                        &fov[0].out,
                        &fov[0].target,
                        ws(term::FOV_ENC),
                        Some(d0),
                        Some(t0),
                    )
                    .to_f64();
                }
                if want(term::FOV_DEC) {
                    terms[term::FOV_DEC] = losses::mse(
                        &fov[1].out,
                        &fov[1].target,
                        ws(term::FOV_DEC),
                        Some(d1),
                        Some(t1),
                    )
                    .to_f64();
                }
                if want(term::REG_FOV) {
                    terms[term::REG_FOV] = losses::mse(
                        &fov[0].out,
                        &fov[1].out,
                        ws(term::REG_FOV),
                        Some(d0),
                        Some(d1),
                    )
                    .to_f64();
                }
            }
            if want(term::REG_COORD) {
                let (pred, tgt, dpred, dtgt) = if bu {
                    (
                        &phbu[..nr * 2 * nbu],
                        &ptbu[b * 2 * nbu..],
                        &mut dphbu[..nr * 2 * nbu],
                        &mut dptbu[b * 2 * nbu..],
                    )
                } else {
                    (
                        &phtd[..nr * 2 * ntd],
                        &pttd[b * 2 * ntd..],
                        &mut dphtd[..nr * 2 * ntd],
                        &mut dpttd[b * 2 * ntd..],
                    )
                };
                terms[term::REG_COORD] =
                    losses::mse(pred, tgt, ws(term::REG_COORD), Some(dpred), Some(dtgt)).to_f64();
            }
            if want(term::REG_MOVE) {
                // a = pt_TD_t (ticks 0..T-1), b = pt_TD_{t+1}; the shifted views overlap.
                let mut dprev = zeros::<S>(nr * 2 * ntd);
                let mut dnext = zeros::<S>(nr * 2 * ntd);
                terms[term::REG_MOVE] = losses::hinge_move(
                    &pttd[..nr * 2 * ntd],
                    &pttd[b * 2 * ntd..],
                    S::from_f64(MOVE_MARGIN),
                    ws(term::REG_MOVE),
                    &mut dprev,
                    &mut dnext,
                )
                .to_f64();
                for (g, v) in dpttd[..nr * 2 * ntd].iter_mut().zip(&dprev) {
                    *g += *v;
                }
                for (g, v) in dpttd[b * 2 * ntd..].iter_mut().zip(&dnext) {
                    *g += *v;
                }
            }
            if want(term::REG_BOUNDS) {
                terms[term::REG_BOUNDS] = losses::bounds(
                    &phtd[..nr * 2 * ntd],
                    ws(term::REG_BOUNDS),
                    &mut dphtd[..nr * 2 * ntd],
                )
                .to_f64();
            }
        }
        let total: f64 = terms.iter().zip(wt).map(|(a, b)| a * b).sum();

        // ---------------- Metrics ----------------
        let metrics = metrics(&dm, &pttd, &ptbu, &atd, &data.cube_px);

        // ---------------- Views of the last tick (closed loop) ----------------
        let fl = (tt - 1) * b;
        let last = TickView {
            joints_next: jhat[fl * nj..(fl + 1) * nj]
                .iter()
                .map(|v| v.to_f64() as f32)
                .collect(),
            td_points: (0..ntd)
                .map(|k| {
                    [
                        pttd[fl * 2 * ntd + 2 * k].to_f64() as f32,
                        pttd[fl * 2 * ntd + 2 * k + 1].to_f64() as f32,
                    ]
                })
                .collect(),
            bu_points: if bu {
                (0..nbu)
                    .map(|k| {
                        [
                            ptbu[fl * 2 * nbu + 2 * k].to_f64() as f32,
                            ptbu[fl * 2 * nbu + 2 * k + 1].to_f64() as f32,
                        ]
                    })
                    .collect()
            } else {
                Vec::new()
            },
            bu_maps: if bu {
                mbu[fl * nbu * hw..(fl + 1) * nbu * hw]
                    .iter()
                    .map(|v| v.to_f64() as f32)
                    .collect()
            } else {
                Vec::new()
            },
            query_bu_cos: if bu {
                query_bu_cos(
                    &qa[fl * ntd * d..(fl + 1) * ntd * d],
                    &qbu[fl * nbu * d..(fl + 1) * nbu * d],
                    d,
                )
            } else {
                Vec::new()
            },
        };
        if let Some(st) = state {
            for (k, src) in hc.iter().enumerate() {
                let wdt = src.len() / (tt + 1);
                st.hc[k] = src[tt * wdt..].iter().map(|v| v.to_f64() as f32).collect();
            }
            st.tick += tt;
            // The prediction the next tick feeds back, by the same formula as in
            // training (so closed loop and training agree to the bit).
            let mut jp = zeros::<S>(nj);
            let last_b = b - 1;
            let hj = &hc[4][tt * b * h + last_b * h..tt * b * h + (last_b + 1) * h];
            head_j_row(p(Param::HeadJW), p(Param::HeadJB), hj, &mut jp);
            st.jhat = jp.iter().map(|v| v.to_f64() as f32).collect();
        }
        let out = RunOut {
            terms,
            total,
            metrics,
            last,
        };
        let Some(g) = grads else {
            return out;
        };

        prof.mark("bwd_start");
        // ================= Backward =================
        prof.mark("fov_bwd");
        // Foveal decoder, both sides.
        if fov_on {
            for side in 0..2 {
                let fb = &fov[side];
                let mut dout = std::mem::take(&mut dfo[side]);
                sigmoid_backward(&fb.out, &mut dout);
                let mut dh1 = zeros::<S>(fb.h1.len());
                {
                    let [mut gw, mut gb] = take(g, [ids.fov[2], ids.fov[3]]);
                    conv2d::backward(
                        &gfov2,
                        &fb.h1,
                        np,
                        &w[ids.fov[2]],
                        &dout,
                        Some(&mut dh1),
                        &mut gw,
                        &mut gb,
                        &mut cws,
                        par,
                    );
                    put(g, [ids.fov[2], ids.fov[3]], [gw, gb]);
                }
                leaky_relu_backward(&fb.h1, &mut dh1);
                let mut dpatch = zeros::<S>(fb.patch.len());
                {
                    let [mut gw, mut gb] = take(g, [ids.fov[0], ids.fov[1]]);
                    conv_transpose::backward(
                        &gfov0,
                        &fb.patch,
                        np,
                        &w[ids.fov[0]],
                        &dh1,
                        Some(&mut dpatch),
                        &mut gw,
                        &mut gb,
                        &mut ctws,
                        par,
                    );
                    put(g, [ids.fov[0], ids.fov[1]], [gw, gb]);
                }
                let (pts, dpts) = if side == 0 {
                    (&pttd, &mut dpttd)
                } else {
                    (&phtd, &mut dphtd)
                };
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
                        let tgt_img = &data.images[(f + b) * img_len..(f + b + 1) * img_len];
                        let (ty, tx) = bilinear::backward(
                            &imd,
                            tgt_img,
                            feat_px(y, feat),
                            feat_px(x, feat),
                            FOV_IMG,
                            &dtg[side][i * fil..(i + 1) * fil],
                            None,
                        );
                        let ps = S::from_f64(2.0 * (feat as f64 - 1.0));
                        dpts[f * 2 * ntd + 2 * k] += tx * ps;
                        dpts[f * 2 * ntd + 2 * k + 1] += ty * ps;
                    }
                }
            }
        }
        prof.mark("heads_bwd");
        // Heads → gradients on the cells' outputs (slots 1..=T).
        let mut dhc: Vec<Vec<S>> = hc.iter().map(|v| zeros::<S>(v.len())).collect();
        for (k, pw, pb, dy) in [
            (0, Param::HeadTdW, Param::HeadTdB, &dphtd),
            (2, Param::HeadBuW, Param::HeadBuB, &dphbu),
            (4, Param::HeadJW, Param::HeadJB, &djhat),
        ] {
            if k == 2 && !bu {
                continue;
            }
            let (iw, ib) = (ids.at(pw), ids.at(pb));
            let [mut gw, mut gb] = take(g, [iw, ib]);
            linear::backward(
                &hc[k][b * h..],
                n,
                &w[iw],
                dy,
                Some(&mut dhc[k][b * h..]),
                &mut gw,
                &mut gb,
                par,
            );
            put(g, [iw, ib], [gw, gb]);
        }
        prof.mark("loop_bwd");
        // Reverse time.
        let mut dgtd = zeros::<S>(gtd_.len());
        let mut dgbu = zeros::<S>(gbu_.len());
        let mut dgj = zeros::<S>(gj_.len());
        let mut dgs = zeros::<S>(gs_.len());
        let mut dcarry: Vec<Vec<S>> = [h, h, h, hs].iter().map(|&k| zeros::<S>(b * k)).collect();
        let mut dx_s = zeros::<S>(b * nm * h);
        let mut dx_m = zeros::<S>(b * (2 * ntd.max(nbu) + hs).max(nj + hs));
        let mut dscore = zeros::<S>(ntd * hw);
        let mut tmp = zeros::<S>(hw.max(nbu).max(ntd));
        let mut dqa = zeros::<S>(b * ntd * d);
        let mut dqtd = zeros::<S>(b * ntd * d);
        let mut dq1 = zeros::<S>(b * qh);
        let mut dqbu = zeros::<S>(qbu.len());
        let mut dkc = zeros::<S>(kc.len());
        let mut dvc = zeros::<S>(vc.len());
        let mut dtd_scale = S::zero();
        let mut dblk = if fusion == Fusion::Transformer {
            Some(DecGrad::new(rb, d, ffn, &dec_m, &cross_m))
        } else {
            None
        };
        let mut dfmh = zeros::<S>(b * ffn);
        let mut dfcat = zeros::<S>(b * fin);
        for t in (0..tt).rev() {
            let (f0, f1) = (t * b, (t + 1) * b);
            // Shared cell.
            {
                let s_prev = t * b * hs;
                let s_cur = (t + 1) * b * hs;
                dx_s.iter_mut().for_each(|v| *v = S::zero());
                let (lo, hi) = dhc[6].split_at_mut(s_cur);
                let dh = &hi[..b * hs];
                lstm::backward(
                    &gs_[f0 * 4 * hs..f1 * 4 * hs],
                    &hc[7][s_prev..s_prev + b * hs],
                    &hc[7][s_cur..s_cur + b * hs],
                    p(Param::LstmSWih),
                    p(Param::LstmSWhh),
                    b,
                    dh,
                    &mut dcarry[3],
                    &mut dgs[f0 * 4 * hs..f1 * 4 * hs],
                    &mut dx_s,
                    &mut lo[s_prev..s_prev + b * hs],
                );
                for bi in 0..b {
                    let o = (t + 1) * b * h + bi * h;
                    let r = &dx_s[bi * nm * h..(bi + 1) * nm * h];
                    add_to(&mut dhc[0][o..o + h], &r[..h]);
                    if bu {
                        add_to(&mut dhc[2][o..o + h], &r[h..2 * h]);
                    }
                    add_to(&mut dhc[4][o..o + h], &r[(nm - 1) * h..]);
                }
            }
            // Modality cells.
            for (k, pw, ph, x_in, gates, dgates, lead) in [
                (
                    0usize,
                    Param::LstmTdWih,
                    Param::LstmTdWhh,
                    xin_td,
                    &gtd_,
                    &mut dgtd,
                    2 * ntd,
                ),
                (
                    2,
                    Param::LstmBuWih,
                    Param::LstmBuWhh,
                    xin_bu,
                    &gbu_,
                    &mut dgbu,
                    2 * nbu,
                ),
                (
                    4,
                    Param::LstmJWih,
                    Param::LstmJWhh,
                    xin_j,
                    &gj_,
                    &mut dgj,
                    nj,
                ),
            ] {
                if k == 2 && !bu {
                    continue;
                }
                let s_prev = t * b * h;
                let s_cur = (t + 1) * b * h;
                let dx = &mut dx_m[..b * x_in];
                dx.iter_mut().for_each(|v| *v = S::zero());
                let (lo, hi) = dhc[k].split_at_mut(s_cur);
                let dh = &hi[..b * h];
                lstm::backward(
                    &gates[f0 * 4 * h..f1 * 4 * h],
                    &hc[k + 1][s_prev..s_prev + b * h],
                    &hc[k + 1][s_cur..s_cur + b * h],
                    p(pw),
                    p(ph),
                    b,
                    dh,
                    &mut dcarry[k / 2],
                    &mut dgates[f0 * 4 * h..f1 * 4 * h],
                    dx,
                    &mut lo[s_prev..s_prev + b * h],
                );
                for bi in 0..b {
                    let f = f0 + bi;
                    let r = &dx[bi * x_in..(bi + 1) * x_in];
                    match k {
                        0 => add_to(&mut dpttd[f * lead..(f + 1) * lead], &r[..lead]),
                        2 => add_to(&mut dptbu[f * lead..(f + 1) * lead], &r[..lead]),
                        // A fed-back joint input is W_J h_j(t−1) + b_J: its
                        // gradient goes to the joint head and to h_j of tick t−1
                        // (slot t), which is back-propagated next iteration.
                        _ if t > 0 && fed_back(t) => {
                            let dj = &r[..lead];
                            let (iw, ib) = (ids.at(Param::HeadJW), ids.at(Param::HeadJB));
                            let o = t * b * h + bi * h;
                            let wj = p(Param::HeadJW);
                            for (i, &dv) in dj.iter().enumerate() {
                                g[ib][i] += dv;
                                for kk in 0..h {
                                    g[iw][i * h + kk] += dv * hc[4][o + kk];
                                    dhc[4][o + kk] += dv * wj[i * h + kk];
                                }
                            }
                        }
                        _ => {}
                    }
                    let o = t * b * hs + bi * hs;
                    add_to(&mut dhc[6][o..o + hs], &r[lead..]);
                }
            }
            // TD attention.
            for bi in 0..b {
                let f = f0 + bi;
                dscore.iter_mut().for_each(|v| *v = S::zero());
                dtd_scale += spatial_softmax::backward(
                    &td_view,
                    &scores[f * ntd * hw..(f + 1) * ntd * hw],
                    td_scale,
                    &atd[f * ntd * hw..(f + 1) * ntd * hw],
                    None,
                    &dpttd[f * 2 * ntd..(f + 1) * 2 * ntd],
                    &mut dscore,
                    &mut tmp,
                );
                S::gemm(
                    &mut dqa[bi * ntd * d..(bi + 1) * ntd * d],
                    false,
                    &dscore,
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
                    &dscore,
                    true,
                    &qa[f * ntd * d..(f + 1) * ntd * d],
                    false,
                    hw,
                    d,
                    ntd,
                    Par::Seq,
                );
            }
            // Fusion.
            dqtd.iter_mut().for_each(|v| *v = S::zero());
            match fusion {
                Fusion::None => dqtd.copy_from_slice(&dqa),
                Fusion::Mlp => {
                    dfmh.iter_mut().for_each(|v| *v = S::zero());
                    dfcat.iter_mut().for_each(|v| *v = S::zero());
                    lin_bwd(
                        g,
                        &ids,
                        Param::FuseMlpW2,
                        Param::FuseMlpB2,
                        w,
                        &fmh[f0 * ffn..f1 * ffn],
                        b,
                        &dqa,
                        Some(&mut dfmh),
                    );
                    leaky_relu_backward(&fmh[f0 * ffn..f1 * ffn], &mut dfmh);
                    lin_bwd(
                        g,
                        &ids,
                        Param::FuseMlpW1,
                        Param::FuseMlpB1,
                        w,
                        &fcat[f0 * fin..f1 * fin],
                        b,
                        &dfmh,
                        Some(&mut dfcat),
                    );
                    for bi in 0..b {
                        let f = f0 + bi;
                        let r = &dfcat[bi * fin..(bi + 1) * fin];
                        add_to(&mut dqtd[bi * ntd * d..(bi + 1) * ntd * d], &r[..ntd * d]);
                        add_to(&mut dqbu[f * nbu * d..(f + 1) * nbu * d], &r[ntd * d..]);
                    }
                }
                Fusion::Transformer => {
                    let blk = &dec[t];
                    let dg = dblk.as_mut().expect("decoder grads");
                    dg.zero();
                    // Final LN.
                    ln_bwd(
                        g,
                        &ids,
                        Param::DecNormW,
                        Param::DecNormB,
                        w,
                        &blk.lnf,
                        &dqa,
                        &mut dg.dx3,
                    );
                    // x3 = x2 + FFN(LN3(x2)).
                    dg.dx2.copy_from_slice(&dg.dx3);
                    ffn_bwd(
                        g,
                        &ids,
                        [
                            Param::DecFfnW1,
                            Param::DecFfnB1,
                            Param::DecFfnW2,
                            Param::DecFfnB2,
                        ],
                        w,
                        &blk.ln3.y,
                        rb,
                        &blk.fh,
                        &dg.dx3,
                        &mut dg.dln,
                        &mut dg.dfh,
                    );
                    ln_bwd(
                        g,
                        &ids,
                        Param::DecLn3W,
                        Param::DecLn3B,
                        w,
                        &blk.ln3,
                        &dg.dln,
                        &mut dg.dx2,
                    );
                    // x2 = x1 + CA(LN2(x1), enc).
                    dg.dx1.copy_from_slice(&dg.dx2);
                    dg.do_.iter_mut().for_each(|v| *v = S::zero());
                    lin_bwd(
                        g,
                        &ids,
                        Param::DecCaOutW,
                        Param::DecCaOutB,
                        w,
                        &blk.ca.o,
                        rb,
                        &dg.dx2,
                        Some(&mut dg.do_),
                    );
                    dg.dq.iter_mut().for_each(|v| *v = S::zero());
                    let kr = f0 * nbu * d..f1 * nbu * d;
                    {
                        let (dkr, dvr) = (&mut dkc[kr.clone()], &mut dvc[kr.clone()]);
                        mha::backward(
                            &cross_m,
                            &blk.ca.q,
                            &kc[kr.clone()],
                            &vc[kr.clone()],
                            &blk.ca.att,
                            &dg.do_,
                            &mut dg.dq,
                            dkr,
                            dvr,
                            &mut tmp,
                        );
                    }
                    dg.dln.iter_mut().for_each(|v| *v = S::zero());
                    {
                        let (iw, ib) = (ids.at(Param::DecCaInW), ids.at(Param::DecCaInB));
                        let [mut gw, mut gb] = take(g, [iw, ib]);
                        linear::backward(
                            &blk.ln2.y,
                            rb,
                            &w[iw][..d * d],
                            &dg.dq,
                            Some(&mut dg.dln),
                            &mut gw[..d * d],
                            &mut gb[..d],
                            Par::Seq,
                        );
                        put(g, [iw, ib], [gw, gb]);
                    }
                    ln_bwd(
                        g,
                        &ids,
                        Param::DecLn2W,
                        Param::DecLn2B,
                        w,
                        &blk.ln2,
                        &dg.dln,
                        &mut dg.dx1,
                    );
                    // x1 = x0 + SA(LN1(x0)).
                    dg.dx0.copy_from_slice(&dg.dx1);
                    dg.dln.iter_mut().for_each(|v| *v = S::zero());
                    self_attn_bwd(
                        g,
                        &ids,
                        [
                            Param::DecSaInW,
                            Param::DecSaInB,
                            Param::DecSaOutW,
                            Param::DecSaOutB,
                        ],
                        w,
                        &dec_m,
                        &blk.ln1.y,
                        &blk.sa,
                        &dg.dx1,
                        &mut dg.dln,
                        &mut dg.sa,
                        &mut tmp,
                    );
                    ln_bwd(
                        g,
                        &ids,
                        Param::DecLn1W,
                        Param::DecLn1B,
                        w,
                        &blk.ln1,
                        &dg.dln,
                        &mut dg.dx0,
                    );
                    // x0 = q_TD + td_embed.
                    let ie = ids.at(Param::TdEmbed);
                    for row in dg.dx0.chunks_exact(ntd * d) {
                        add_to(&mut g[ie], row);
                    }
                    dqtd.copy_from_slice(&dg.dx0);
                }
            }
            // Query MLP.
            dq1.iter_mut().for_each(|v| *v = S::zero());
            lin_bwd(
                g,
                &ids,
                Param::QueryW2,
                Param::QueryB2,
                w,
                &q1[f0 * qh..f1 * qh],
                b,
                &dqtd,
                Some(&mut dq1),
            );
            leaky_relu_backward(&q1[f0 * qh..f1 * qh], &mut dq1);
            let o = t * b * hs;
            lin_bwd(
                g,
                &ids,
                Param::QueryW1,
                Param::QueryB1,
                w,
                &hc[6][o..o + b * hs],
                b,
                &dq1,
                Some(&mut dhc[6][o..o + b * hs]),
            );
        }
        prof.mark("lstm_w");
        // LSTM weights over all ticks at once (h_prev = slots 0..T).
        for (k, pw, ph, pb, x, dgts, hd) in [
            (
                0usize,
                Param::LstmTdWih,
                Param::LstmTdWhh,
                Param::LstmTdB,
                &xtd,
                &dgtd,
                h,
            ),
            (
                2,
                Param::LstmBuWih,
                Param::LstmBuWhh,
                Param::LstmBuB,
                &xbu,
                &dgbu,
                h,
            ),
            (
                4,
                Param::LstmJWih,
                Param::LstmJWhh,
                Param::LstmJB,
                &xj,
                &dgj,
                h,
            ),
            (
                6,
                Param::LstmSWih,
                Param::LstmSWhh,
                Param::LstmSB,
                &xs,
                &dgs,
                hs,
            ),
        ] {
            if k == 2 && !bu {
                continue;
            }
            let i3 = [ids.at(pw), ids.at(ph), ids.at(pb)];
            let [mut a, mut bb, mut c] = take(g, i3);
            lstm::weight_grads(dgts, x, &hc[k][..n * hd], n, &mut a, &mut bb, &mut c, par);
            put(g, i3, [a, bb, c]);
        }
        if let (true, Some(i)) = (opts.learn_tau_td, ids.log_tau) {
            // scale = 1/(√d·e^{lt}) ⇒ ∂scale/∂lt = −scale.
            g[i][0] += -td_scale * dtd_scale;
        }
        prof.mark("enc_bwd");
        // Encoder side: cross K/V projections, encoder layer, BU embedding.
        if fusion == Fusion::Transformer {
            let r = n * nbu;
            let mut denc = zeros::<S>(r * d);
            {
                let (iw, ib) = (ids.at(Param::DecCaInW), ids.at(Param::DecCaInB));
                let [mut gw, mut gb] = take(g, [iw, ib]);
                linear::backward(
                    &enc.lnf.y,
                    r,
                    &w[iw][d * d..2 * d * d],
                    &dkc,
                    Some(&mut denc),
                    &mut gw[d * d..2 * d * d],
                    &mut gb[d..2 * d],
                    par,
                );
                linear::backward(
                    &enc.lnf.y,
                    r,
                    &w[iw][2 * d * d..],
                    &dvc,
                    Some(&mut denc),
                    &mut gw[2 * d * d..],
                    &mut gb[2 * d..],
                    par,
                );
                put(g, [iw, ib], [gw, gb]);
            }
            let mut dx2 = zeros::<S>(r * d);
            ln_bwd(
                g,
                &ids,
                Param::EncNormW,
                Param::EncNormB,
                w,
                &enc.lnf,
                &denc,
                &mut dx2,
            );
            let mut dx1 = dx2.clone();
            let mut dln = zeros::<S>(r * d);
            let mut dfh = zeros::<S>(r * ffn);
            ffn_bwd(
                g,
                &ids,
                [
                    Param::EncFfnW1,
                    Param::EncFfnB1,
                    Param::EncFfnW2,
                    Param::EncFfnB2,
                ],
                w,
                &enc.ln2.y,
                r,
                &enc.fh,
                &dx2,
                &mut dln,
                &mut dfh,
            );
            ln_bwd(
                g,
                &ids,
                Param::EncLn2W,
                Param::EncLn2B,
                w,
                &enc.ln2,
                &dln,
                &mut dx1,
            );
            let mut dx0 = dx1.clone();
            dln.iter_mut().for_each(|v| *v = S::zero());
            let mut dsa = Att::new(&enc_m, true);
            self_attn_bwd(
                g,
                &ids,
                [
                    Param::EncSaInW,
                    Param::EncSaInB,
                    Param::EncSaOutW,
                    Param::EncSaOutB,
                ],
                w,
                &enc_m,
                &enc.ln1.y,
                &enc.sa,
                &dx1,
                &mut dln,
                &mut dsa,
                &mut tmp,
            );
            ln_bwd(
                g,
                &ids,
                Param::EncLn1W,
                Param::EncLn1B,
                w,
                &enc.ln1,
                &dln,
                &mut dx0,
            );
            let ie = ids.at(Param::BuEmbed);
            for row in dx0.chunks_exact(nbu * d) {
                add_to(&mut g[ie], row);
            }
            add_to(&mut dqbu, &dx0);
        }
        prof.mark("bu_bwd");
        // BU pool and spatial softmax → f_BU, f_TD.
        let mut dfbu = zeros::<S>(fbu.len());
        if bu {
            // Sequential on purpose: split over threads it measured slower
            // (memory-bound; first touches of fresh pages contend in the kernel).
            let mut dmbu = zeros::<S>(nbu * hw);
            for (f, (dft, dfb)) in dftd
                .chunks_mut(hw * d)
                .zip(dfbu.chunks_mut(hw * nbu))
                .enumerate()
            {
                dmbu.iter_mut().for_each(|v| *v = S::zero());
                let m = &mbu[f * nbu * hw..(f + 1) * nbu * hw];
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
                    &bu_view,
                    &fbu[f * hw * nbu..(f + 1) * hw * nbu],
                    bu_scale,
                    m,
                    Some(&dmbu),
                    &dptbu[f * 2 * nbu..(f + 1) * 2 * nbu],
                    dfb,
                    &mut tmp,
                );
            }
        }
        prof.mark("cnn_bwd");
        // CNN.
        leaky_relu_backward(&ftd, &mut dftd);
        let mut da2 = zeros::<S>(a2.len());
        conv_bwd(
            g,
            &ids,
            Param::TdHeadW,
            Param::TdHeadB,
            w,
            &gtd,
            &a2,
            n,
            &dftd,
            Some(&mut da2),
            &mut cws,
            par,
        );
        if bu {
            conv_bwd(
                g,
                &ids,
                Param::BuHeadW,
                Param::BuHeadB,
                w,
                &gbu,
                &a2,
                n,
                &dfbu,
                Some(&mut da2),
                &mut cws,
                par,
            );
        }
        leaky_relu_backward(&a2, &mut da2);
        let mut da1 = zeros::<S>(a1.len());
        conv_bwd(
            g,
            &ids,
            Param::Trunk2W,
            Param::Trunk2B,
            w,
            &g2,
            &a1,
            n,
            &da2,
            Some(&mut da1),
            &mut cws,
            par,
        );
        leaky_relu_backward(&a1, &mut da1);
        conv_bwd(
            g,
            &ids,
            Param::Trunk1W,
            Param::Trunk1B,
            w,
            &g1,
            &x_in,
            n,
            &da1,
            None,
            &mut cws,
            par,
        );
        prof.mark("end");
        prof.report();
        out
    }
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

/// One modality cell of the forward loop: (slot, W_ih, W_hh, b, inputs, input width, hidden).
type CellSpec<'a, S> = (usize, Param, Param, Param, &'a Vec<S>, usize, usize);

/// Foveal buffers of one side.
#[derive(Clone, Debug, Default)]
struct FovBuf<S> {
    patch: Vec<S>,
    target: Vec<S>,
    h1: Vec<S>,
    out: Vec<S>,
}

/// Decoder-layer gradient workspaces (reused every tick).
struct DecGrad<S> {
    dx0: Vec<S>,
    dx1: Vec<S>,
    dx2: Vec<S>,
    dx3: Vec<S>,
    dln: Vec<S>,
    dfh: Vec<S>,
    do_: Vec<S>,
    dq: Vec<S>,
    sa: Att<S>,
}
impl<S: Scalar> DecGrad<S> {
    fn new(rb: usize, d: usize, ffn: usize, m: &MhaDims, _c: &MhaDims) -> Self {
        DecGrad {
            dx0: zeros(rb * d),
            dx1: zeros(rb * d),
            dx2: zeros(rb * d),
            dx3: zeros(rb * d),
            dln: zeros(rb * d),
            dfh: zeros(rb * ffn),
            do_: zeros(rb * d),
            dq: zeros(rb * d),
            sa: Att::new(m, true),
        }
    }
    fn zero(&mut self) {
        for v in [
            &mut self.dx0,
            &mut self.dx1,
            &mut self.dx2,
            &mut self.dx3,
            &mut self.dln,
            &mut self.dfh,
            &mut self.do_,
            &mut self.dq,
        ] {
            v.iter_mut().for_each(|x| *x = S::zero());
        }
    }
}

fn add<S: Scalar>(a: &[S], b: &[S]) -> Vec<S> {
    a.iter().zip(b).map(|(&x, &y)| x + y).collect()
}
fn add_into<S: Scalar>(a: &[S], b: &[S], out: &mut [S]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x + y;
    }
}
/// `out = W_J h_j + b_J` for one sequence: the joint head, written as a plain
/// loop so training and `step` compute the fed-back prediction identically.
fn head_j_row<S: Scalar>(w: &[S], bias: &[S], hj: &[S], out: &mut [S]) {
    let h = hj.len();
    for (i, o) in out.iter_mut().enumerate() {
        let mut acc = bias[i];
        for (k, &x) in hj.iter().enumerate() {
            acc += w[i * h + k] * x;
        }
        *o = acc;
    }
}

fn add_to<S: Scalar>(dst: &mut [S], src: &[S]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += s;
    }
}

/// One LSTM step for cell slot `k` (h in `hc[k]`, c in `hc[k+1]`) at tick `t`.
#[allow(clippy::too_many_arguments)]
fn lstm_step<S: Scalar>(
    hc: &mut [Vec<S>],
    k: usize,
    t: usize,
    b: usize,
    hd: usize,
    x: &[S],
    wih: &[S],
    whh: &[S],
    bias: &[S],
    gates: &mut [S],
) {
    let (s0, s1) = (t * b * hd, (t + 1) * b * hd);
    let (hpart, cpart) = hc.split_at_mut(k + 1);
    let (hl, hr) = hpart[k].split_at_mut(s1);
    let (cl, cr) = cpart[0].split_at_mut(s1);
    lstm::forward(
        x,
        &hl[s0..],
        &cl[s0..],
        wih,
        whh,
        bias,
        b,
        gates,
        &mut cr[..b * hd],
        &mut hr[..b * hd],
    );
}

/// Pre-LN self-attention sublayer output (`att.out`) of `x` (already normalised).
#[allow(clippy::too_many_arguments)]
fn self_attn_fwd<S: Scalar>(
    m: &MhaDims,
    x: &[S],
    wi: &[S],
    bi: &[S],
    wo: &[S],
    bo: &[S],
    a: &mut Att<S>,
    par: Par,
) {
    let (d, r) = (m.d, m.nb * m.lq);
    linear::forward(x, r, &wi[..d * d], &bi[..d], &mut a.q, par);
    linear::forward(x, r, &wi[d * d..2 * d * d], &bi[d..2 * d], &mut a.k, par);
    linear::forward(x, r, &wi[2 * d * d..], &bi[2 * d..], &mut a.v, par);
    mha::forward(m, &a.q, &a.k, &a.v, &mut a.att, &mut a.o);
    linear::forward(&a.o, r, wo, bo, &mut a.out, par);
}

/// Backward of [`self_attn_fwd`]: adds into `dx`; `ws` holds the q/k/v/o gradients.
#[allow(clippy::too_many_arguments)]
fn self_attn_bwd<S: Scalar>(
    g: &mut [Vec<S>],
    ids: &Ids,
    ps: [Param; 4],
    w: &[Vec<S>],
    m: &MhaDims,
    x: &[S],
    a: &Att<S>,
    dout: &[S],
    dx: &mut [S],
    ws: &mut Att<S>,
    tmp: &mut [S],
) {
    let (d, r) = (m.d, m.nb * m.lq);
    for v in [&mut ws.q, &mut ws.k, &mut ws.v, &mut ws.o] {
        v.iter_mut().for_each(|x| *x = S::zero());
    }
    lin_bwd(g, ids, ps[2], ps[3], w, &a.o, r, dout, Some(&mut ws.o));
    let tmp2 = &mut tmp[..m.lk];
    mha::backward(
        m, &a.q, &a.k, &a.v, &a.att, &ws.o, &mut ws.q, &mut ws.k, &mut ws.v, tmp2,
    );
    let (iw, ib) = (ids.at(ps[0]), ids.at(ps[1]));
    let [mut gw, mut gb] = take(g, [iw, ib]);
    for (j, dq) in [&ws.q, &ws.k, &ws.v].into_iter().enumerate() {
        let (wr, br) = (j * d * d..(j + 1) * d * d, j * d..(j + 1) * d);
        linear::backward(
            x,
            r,
            &w[iw][wr.clone()],
            dq,
            Some(&mut *dx),
            &mut gw[wr],
            &mut gb[br],
            Par::Seq,
        );
    }
    put(g, [iw, ib], [gw, gb]);
}

/// Feed-forward `W2·ReLU(W1·x + b1) + b2`.
#[allow(clippy::too_many_arguments)]
fn ffn_fwd<S: Scalar>(
    x: &[S],
    r: usize,
    w1: &[S],
    b1: &[S],
    w2: &[S],
    b2: &[S],
    hbuf: &mut [S],
    out: &mut [S],
    par: Par,
) {
    linear::forward(x, r, w1, b1, hbuf, par);
    relu(hbuf);
    linear::forward(hbuf, r, w2, b2, out, par);
}

/// Backward of [`ffn_fwd`]: writes `dx` (overwrites), uses `dh` as scratch.
#[allow(clippy::too_many_arguments)]
fn ffn_bwd<S: Scalar>(
    g: &mut [Vec<S>],
    ids: &Ids,
    ps: [Param; 4],
    w: &[Vec<S>],
    x: &[S],
    r: usize,
    hbuf: &[S],
    dout: &[S],
    dx: &mut [S],
    dh: &mut [S],
) {
    dh.iter_mut().for_each(|v| *v = S::zero());
    dx.iter_mut().for_each(|v| *v = S::zero());
    lin_bwd(g, ids, ps[2], ps[3], w, hbuf, r, dout, Some(dh));
    relu_backward(hbuf, dh);
    lin_bwd(g, ids, ps[0], ps[1], w, x, r, dh, Some(dx));
}

/// LayerNorm backward into `dx` (adds).
#[allow(clippy::too_many_arguments)]
fn ln_bwd<S: Scalar>(
    g: &mut [Vec<S>],
    ids: &Ids,
    pg: Param,
    pb: Param,
    w: &[Vec<S>],
    ln: &Ln<S>,
    dy: &[S],
    dx: &mut [S],
) {
    let (ig, ib) = (ids.at(pg), ids.at(pb));
    let [mut gg, mut gb] = take(g, [ig, ib]);
    layernorm::backward(&ln.xhat, &ln.rstd, &w[ig], dy, dx, &mut gg, &mut gb);
    put(g, [ig, ib], [gg, gb]);
}

/// Linear backward by parameter names.
#[allow(clippy::too_many_arguments)]
fn lin_bwd<S: Scalar>(
    g: &mut [Vec<S>],
    ids: &Ids,
    pw: Param,
    pb: Param,
    w: &[Vec<S>],
    x: &[S],
    rows: usize,
    dy: &[S],
    dx: Option<&mut [S]>,
) {
    let (iw, ib) = (ids.at(pw), ids.at(pb));
    let [mut gw, mut gb] = take(g, [iw, ib]);
    linear::backward(x, rows, &w[iw], dy, dx, &mut gw, &mut gb, Par::Seq);
    put(g, [iw, ib], [gw, gb]);
}

/// Conv backward by parameter names.
#[allow(clippy::too_many_arguments)]
fn conv_bwd<S: Scalar>(
    g: &mut [Vec<S>],
    ids: &Ids,
    pw: Param,
    pb: Param,
    w: &[Vec<S>],
    geom: &ConvGeom,
    x: &[S],
    n: usize,
    dy: &[S],
    dx: Option<&mut [S]>,
    ws: &mut ConvWs<S>,
    par: Par,
) {
    let (iw, ib) = (ids.at(pw), ids.at(pb));
    let [mut gw, mut gb] = take(g, [iw, ib]);
    conv2d::backward(geom, x, n, &w[iw], dy, dx, &mut gw, &mut gb, ws, par);
    put(g, [iw, ib], [gw, gb]);
}

/// Mean cosine similarity of each amalgamated query with the BU pseudo-queries (Fig. 3).
fn query_bu_cos<S: Scalar>(qa: &[S], qbu: &[S], d: usize) -> Vec<f32> {
    let norm = |v: &[S]| {
        v.iter()
            .map(|x| x.to_f64() * x.to_f64())
            .sum::<f64>()
            .sqrt()
            .max(1e-12)
    };
    qa.chunks_exact(d)
        .map(|q| {
            let nq = norm(q);
            let s: f64 = qbu
                .chunks_exact(d)
                .map(|u| {
                    q.iter()
                        .zip(u)
                        .map(|(a, b)| a.to_f64() * b.to_f64())
                        .sum::<f64>()
                        / (nq * norm(u))
                })
                .sum();
            (s / (qbu.len() / d).max(1) as f64) as f32
        })
        .collect()
}

/// Distance in image pixels from an attention point (`[0,1]²` map coordinates)
/// to a pixel such as the cube's.
pub fn point_px_dist(p: [f32; 2], px: [f32; 2]) -> f64 {
    let (x, y) = (feat_to_image_px(p[0]), feat_to_image_px(p[1]));
    (((x - px[0]).powi(2) + (y - px[1]).powi(2)) as f64).sqrt()
}

/// TD/BU attention metrics against the cube pixel (frames with a NaN cube pixel skipped).
fn metrics<S: Scalar>(
    dm: &Dims,
    pttd: &[S],
    ptbu: &[S],
    atd: &[S],
    cube: &[[f32; 2]],
) -> AttnMetrics {
    let point = |pts: &[S], i: usize| [pts[i].to_f64() as f32, pts[i + 1].to_f64() as f32];
    let (mut dist, mut within, mut cnt, mut ticks, mut bu_d, mut bu_cnt) =
        (0.0f64, 0.0f64, 0usize, 0usize, 0.0f64, 0usize);
    for (f, c) in cube.iter().enumerate().take(dm.n) {
        if !c[0].is_finite() {
            continue;
        }
        let mut nearest = f64::INFINITY;
        for k in 0..dm.ntd {
            let e = point_px_dist(point(pttd, f * 2 * dm.ntd + 2 * k), *c);
            dist += e;
            nearest = nearest.min(e);
            cnt += 1;
        }
        // The issue's metric: a tick counts when any of its TD points is on the cube.
        within += (nearest <= 3.0) as u8 as f64;
        ticks += 1;
        if dm.bu {
            let m = (0..dm.nbu)
                .map(|k| point_px_dist(point(ptbu, f * 2 * dm.nbu + 2 * k), *c))
                .fold(f64::INFINITY, f64::min);
            bu_d += m;
            bu_cnt += 1;
        }
    }
    let c = cnt.max(1) as f64;
    AttnMetrics {
        td_px_dist: (dist / c) as f32,
        td_within_3px: (within / ticks.max(1) as f64) as f32,
        td_entropy: spatial_softmax::mean_entropy(atd, dm.hw) as f32,
        bu_px_dist: (bu_d / bu_cnt.max(1) as f64) as f32,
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
        let t = out.terms.map(|v| v as f32);
        (
            LossTerms {
                body: t[0],
                rec_per: t[1],
                rec_fov_enc: t[2],
                rec_fov_dec: t[3],
                reg_coord: t[4],
                reg_fov: t[5],
                reg_move: t[6],
                reg_bounds: t[7],
                total: out.total as f32,
            },
            out.metrics,
        )
    }

    fn scheduled(&self, recipe: &TrainConfig) -> Option<Self> {
        (recipe.model != self.cfg).then(|| A3Model {
            cfg: recipe.model,
            ..self.clone()
        })
    }

    fn zero_state(&self) -> StepState {
        let (h, hs) = (
            self.cfg.lstm_hidden as usize,
            self.cfg.shared_hidden as usize,
        );
        StepState {
            hc: [h, h, h, h, h, h, hs, hs].map(|k| vec![0.0; k]),
            tick: 0,
            jhat: Vec::new(),
            first_frame: Vec::new(),
        }
    }

    fn step(
        &self,
        params: &ParamStore,
        state: &mut StepState,
        image: &[u8],
        joints: &[f32],
    ) -> TickView {
        let img = self.cfg.img as usize;
        let nj = self.cfg.joints as usize;
        let fl = img * img * 3;
        if self.blind_frames && state.tick == 0 {
            state.first_frame = image[..fl].to_vec();
        }
        let shown = if self.blind_frames && state.tick < self.blind_ticks {
            &state.first_frame[..fl]
        } else {
            &image[..fl]
        };
        let data = BatchData::<f32> {
            b: 1,
            t: 1,
            images: shown.iter().map(|&v| v as f32 / 255.0).collect(),
            joints: joints[..nj].to_vec(),
            cube_px: vec![[f32::NAN; 2]],
        };
        let opts = RunOpts {
            weights: [0.0; N_TERMS],
            sigma2: 0.1,
            learn_tau_td: params.index(LOG_TAU_TD).is_some(),
            tau_td: self.cfg.tau_td as f64,
            joint_noise: 0.0,
            image_noise: 0.0,
            noise_seed: 0,
            blind_ticks: self.blind_ticks,
            blind_frames: false,
        };
        self.run(
            &params.names,
            &params.values,
            None,
            &data,
            &opts,
            Some(state),
            Par::Seq,
        )
        .last
    }
}

/// A tiny synthetic demonstration set for tests and benchmarks: a red square
/// moving across a grey `img×img` table, joints that follow it, and its true
/// pixel as `cube_px`. Deterministic in `seed`.
pub fn synthetic_episodes(
    img: usize,
    ticks: usize,
    count: usize,
    seed: u64,
) -> Vec<crate::dataset::Episode> {
    use rand::Rng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let (x0, y0) = (rng.gen_range(0.2..0.8f32), rng.gen_range(0.2..0.8f32));
            let (vx, vy) = (rng.gen_range(-0.3..0.3f32), rng.gen_range(-0.3..0.3f32));
            let mut images = Vec::with_capacity(ticks * img * img * 3);
            let mut joints = Vec::with_capacity(ticks);
            let mut cube_px = Vec::with_capacity(ticks);
            for t in 0..ticks {
                let s = t as f32 / ticks.max(1) as f32;
                let (cx, cy) = (
                    (x0 + vx * s) * (img - 1) as f32,
                    (y0 + vy * s) * (img - 1) as f32,
                );
                for r in 0..img {
                    for c in 0..img {
                        let inside = (c as f32 - cx).abs() <= img as f32 / 10.0
                            && (r as f32 - cy).abs() <= img as f32 / 10.0;
                        let noise: u8 = rng.gen_range(0..8);
                        if inside {
                            images.extend_from_slice(&[200 + noise, 40, 30]);
                        } else {
                            images.extend_from_slice(&[110 + noise, 110, 100 + noise]);
                        }
                    }
                }
                let mut j = [0.0f32; cap::JOINTS];
                for (i, v) in j.iter_mut().enumerate() {
                    *v = (cx / img as f32) * (i as f32 * 0.3 - 1.0)
                        + (cy / img as f32) * 0.5
                        + s * 0.1 * i as f32;
                }
                j[cap::JOINTS - 1] = if s > 0.5 { 1.0 } else { 0.0 };
                joints.push(j);
                cube_px.push([cx, cy]);
            }
            let joints_copy = joints.clone();
            crate::dataset::Episode {
                images,
                joints,
                cube_px,
                cube_xy: [x0, y0],
                targets: joints_copy,
                ..Default::default()
            }
        })
        .collect()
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
                bounds: crate::dataset::compute_bounds(&[]),
                run: RunInfo {
                    seed: 0,
                    batch: 1,
                    threads: 1,
                },
                places: vec![],
            };
            A3Model::from_checkpoint(&ckpt).unwrap().0.cfg.tau_td
        };
        assert!((tau(1) - 1.0).abs() < 1e-6, "{}", tau(1));
        assert!((tau(2) / 0.1 - 1.0).abs() < 1e-5, "{}", tau(2));
        assert_eq!((tau(3), tau(300)), (0.01, 0.01));
    }

    #[test]
    fn a_tick_counts_as_on_the_cube_when_any_td_point_is_within_3_px() {
        let dm = Dims {
            b: 1,
            t: 2,
            n: 2,
            img: 64,
            feat: 32,
            hw: 4,
            t1: 1,
            t2: 1,
            nbu: 0,
            d: 1,
            ntd: 2,
            heads: 1,
            ffn: 1,
            qh: 1,
            h: 1,
            hs: 1,
            nj: 1,
            bu: false,
            fusion: Fusion::Transformer,
        };
        // The cube at image px (31.5, 31.5) = feature coordinate 0.5.
        let cube = [[31.5, 31.5]; 2];
        // Tick 0: one point on the cube, one 31 px away; tick 1: both far.
        let pttd = [0.5, 0.5, 0.0, 0.5, 0.0, 0.5, 1.0, 0.5];
        let atd = [0.25f64; 16];
        let m = metrics(&dm, &pttd, &[], &atd, &cube);
        assert_eq!(m.td_within_3px, 0.5);
        assert!((m.td_px_dist - (0.0 + 31.0 + 31.0 + 31.0) / 4.0).abs() < 1e-4);
    }
}
