//! The seam between the model (forward/backward, `model/` and `ops/`) and the
//! training harness (optimizer, checkpoints, CLI, metrics, plots, eval).
//!
//! The harness only sees these types, so either side can change inside.
use crate::ops::bilinear::Border;
use a3rnn_data::dataset::Episode;
use a3rnn_runtime::config::{JointBounds, LossSwitches, ModelConfig};

/// Every trainable tensor of the model, by stable name (`a3rnn_runtime::params`
/// names for the control path, `rec.` prefix for the reconstruction decoders,
/// `attn.` for learned temperatures), with its gradient buffer.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParamStore {
    /// Tensor names, in a fixed order (the checkpoint order).
    pub names: Vec<String>,
    /// Shapes (PyTorch conventions).
    pub shapes: Vec<Vec<usize>>,
    /// Values, row-major.
    pub values: Vec<Vec<f32>>,
    /// Gradients, same layout as `values`; zeroed by [`ParamStore::zero_grad`].
    pub grads: Vec<Vec<f32>>,
}

impl ParamStore {
    /// Add a tensor; returns its index.
    pub fn add(&mut self, name: &str, shape: &[usize], value: Vec<f32>) -> usize {
        assert_eq!(shape.iter().product::<usize>(), value.len(), "{name}");
        self.names.push(name.to_string());
        self.shapes.push(shape.to_vec());
        self.grads.push(vec![0.0; value.len()]);
        self.values.push(value);
        self.names.len() - 1
    }

    /// Index of a tensor by name.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Set every gradient to zero.
    pub fn zero_grad(&mut self) {
        for g in &mut self.grads {
            g.iter_mut().for_each(|x| *x = 0.0);
        }
    }

    /// Total number of scalars.
    pub fn numel(&self) -> usize {
        self.values.iter().map(Vec::len).sum()
    }
}

/// Loss weights and switches (model.md §5), plus the recipe knobs.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// The model.
    pub model: ModelConfig,
    /// Which terms are on (a variant's Table II row by default).
    pub losses: LossSwitches,
    /// Weight of the reconstruction terms.
    pub alpha: f32,
    /// Weight of the regularisation terms.
    pub beta: f32,
    /// Joint input noise, as a fraction of the normalised range (std of N(0, ·)).
    pub joint_noise: f32,
    /// Image input noise std, in `[0,1]` pixel units.
    pub image_noise: f32,
    /// σ² of the peripheral heatmaps, in `[0,1]` units.
    pub heatmap_sigma2: f32,
    /// Learn log τ_TD (named option; off = the paper's fixed temperature).
    pub learn_tau_td: bool,
    /// Ticks `1..blind_ticks` feed back the model's own joint prediction
    /// instead of the measured joints (named option; 0 = the paper's teacher
    /// forcing). See `model::RunOpts::blind_ticks`.
    pub blind_ticks: usize,
    /// During the blind ticks, also hold the image at the first frame.
    pub blind_frames: bool,
    /// Epochs `1..=joint_only_epochs` train on `L_body` alone (α = β = 0), the
    /// later ones on the whole loss: a schedule of the loss weights (named
    /// option; 0 = the paper). See [`TrainConfig::at_epoch`].
    pub joint_only_epochs: u64,
    /// Warm start of a TD temperature schedule (named option; 0 = off, the
    /// paper's fixed τ_TD): epoch 1 runs at τ_TD = `tau_td_warm`, and τ_TD falls
    /// geometrically to the model's `tau_td` at epoch `tau_td_warm_epochs + 1`,
    /// then stays there. A warm map passes the joint loss a gradient to the TD
    /// query; a cold one is peaked, as the runtime runs it.
    pub tau_td_warm: f32,
    /// Epochs of the TD temperature schedule (see `tau_td_warm`).
    pub tau_td_warm_epochs: u64,
    /// What the foveal cuts (features and target) read outside the maps: zero,
    /// as the paper's, or the nearest border cell (named option).
    pub fovea_border: Border,
}

impl TrainConfig {
    /// The paper's recipe for `model` (model.md §5, its variant's loss terms):
    /// α 0.1, β 1, joint input noise 0.1, σ² 0.1, every named option off.
    pub fn paper(model: ModelConfig) -> TrainConfig {
        TrainConfig {
            model,
            losses: model.variant.losses(),
            alpha: 0.1,
            beta: 1.0,
            joint_noise: 0.1,
            image_noise: 0.0,
            heatmap_sigma2: 0.1,
            learn_tau_td: false,
            blind_ticks: 0,
            blind_frames: false,
            joint_only_epochs: 0,
            tau_td_warm: 0.0,
            tau_td_warm_epochs: 0,
            fovea_border: Border::Zero,
        }
    }

    /// Check every number of the recipe, naming the flag that sets it: weights
    /// and noise finite and ≥ 0 (weights ≤ [`MAX_LOSS_WEIGHT`], noise ≤ 1), σ² finite
    /// in (0, [`MAX_HEATMAP_SIGMA2`]], the model's dimensions and temperatures
    /// (`ModelConfig::validate`, τ ≤ [`MAX_TEMPERATURE`]), the TD schedule either off
    /// (warm 0, 0 epochs) or a positive warm τ over ≥ 1 epoch, `blind_frames` only
    /// with blind ticks. `a3 train` runs it before anything starts; checkpoints
    /// run it when written and read.
    pub fn check(&self) -> anyhow::Result<()> {
        use anyhow::ensure;
        let m = &self.model;
        for (flag, t) in [("--tau-td", m.tau_td), ("--tau-bu", m.tau_bu)] {
            ensure!(
                t.is_finite() && t > 0.0 && t <= MAX_TEMPERATURE,
                "{flag} {t}: a temperature must be a number in (0, {MAX_TEMPERATURE}]"
            );
        }
        m.validate()
            .map_err(|e| anyhow::anyhow!("model config: {e:?}"))?;
        for (flag, w) in [("--alpha", self.alpha), ("--beta", self.beta)] {
            ensure!(
                w.is_finite() && (0.0..=MAX_LOSS_WEIGHT).contains(&w),
                "{flag} {w}: a loss weight must be a number in [0, {MAX_LOSS_WEIGHT}]"
            );
        }
        for (flag, v) in [
            ("--joint-noise", self.joint_noise),
            ("--image-noise", self.image_noise),
        ] {
            ensure!(
                v.is_finite() && (0.0..=1.0).contains(&v),
                "{flag} {v}: a noise std must be a number in [0, 1]"
            );
        }
        let s2 = self.heatmap_sigma2;
        ensure!(
            s2.is_finite() && s2 > 0.0 && s2 <= MAX_HEATMAP_SIGMA2,
            "--heatmap-sigma2 {s2}: must be a number in (0, {MAX_HEATMAP_SIGMA2}]"
        );
        let (w, n) = (self.tau_td_warm, self.tau_td_warm_epochs);
        if w != 0.0 || n != 0 {
            ensure!(
                w.is_finite() && w > 0.0 && w <= MAX_TEMPERATURE,
                "--tau-td-warm {w}: must be a positive temperature, at most {MAX_TEMPERATURE}"
            );
            ensure!(
                n >= 1,
                "--tau-td-warm-epochs must be at least 1 for the schedule to run"
            );
        }
        ensure!(
            !self.blind_frames || self.blind_ticks > 0,
            "--blind-frames holds the first frame during the blind ticks: it needs --blind-ticks ≥ 1"
        );
        Ok(())
    }

    /// The recipe in force during `epoch` (1-based): the loss-weight and TD
    /// temperature schedules applied. Measured on this task: the reconstruction and regularisation
    /// terms move a BU map off the cube within 10 epochs, while with `L_body`
    /// alone the joint prediction learns to read the cube's place (README "Status").
    pub fn at_epoch(&self, epoch: u64) -> TrainConfig {
        let mut c = self.clone();
        if epoch <= self.joint_only_epochs {
            c.alpha = 0.0;
            c.beta = 0.0;
        }
        if self.tau_td_warm > 0.0 && epoch <= self.tau_td_warm_epochs {
            // Geometric: equal ratios per epoch, so each decade of τ takes as long.
            let t = epoch.saturating_sub(1) as f64 / self.tau_td_warm_epochs as f64;
            let (w, cold) = (self.tau_td_warm as f64, self.model.tau_td as f64);
            c.model.tau_td = (w.ln() * (1.0 - t) + cold.ln() * t).exp() as f32;
        }
        c
    }
}

/// Largest loss weight `--alpha`/`--beta` take.
pub const MAX_LOSS_WEIGHT: f32 = 1e3;
/// Largest temperature (`--tau-td`, `--tau-bu`, `--tau-td-warm`): far flatter than any map needs.
pub const MAX_TEMPERATURE: f32 = 1e3;
/// Largest `--heatmap-sigma2`, in `[0,1]²` units (a σ of 3 images is flat).
pub const MAX_HEATMAP_SIGMA2: f32 = 10.0;

/// One mini-batch: whole sequences, already normalised.
#[derive(Clone, Debug)]
pub struct Batch<'a> {
    /// The sequences (all the same length).
    pub episodes: Vec<&'a Episode>,
    /// Joint normalisation bounds (from the training set).
    pub bounds: JointBounds,
}

/// The loss terms of one batch (means; `total` is the weighted sum trained on).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossTerms {
    /// L_body: joint MSE.
    pub body: f32,
    /// Peripheral reconstruction MSE.
    pub rec_per: f32,
    /// Foveal reconstruction MSE, encoder side.
    pub rec_fov_enc: f32,
    /// Foveal reconstruction MSE, decoder side.
    pub rec_fov_dec: f32,
    /// BU coordinate consistency (A²RNN: TD coordinate consistency).
    pub reg_coord: f32,
    /// TD foveal consistency.
    pub reg_fov: f32,
    /// TD movement hinge.
    pub reg_move: f32,
    /// TD bounds term.
    pub reg_bounds: f32,
    /// `body + α·rec + β·reg`.
    pub total: f32,
}

/// Attention metrics against the dataset's ground-truth cube pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AttnMetrics {
    /// Mean distance (image px) from each TD point to the cube pixel.
    pub td_px_dist: f32,
    /// Share of ticks with at least one TD point within 3 px of the cube.
    pub td_within_3px: f32,
    /// Mean entropy (nats) of the TD attention maps.
    pub td_entropy: f32,
    /// Mean distance (image px) from the nearest BU point to the cube pixel.
    pub bu_px_dist: f32,
}

/// What one tick of the model shows, for snapshots (Fig. 3/4) and closed loop.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TickView {
    /// Predicted next joint vector, normalised.
    pub joints_next: Vec<f32>,
    /// TD points `(x, y)` in the `[0,1]` convention, N_TD of them.
    pub td_points: Vec<[f32; 2]>,
    /// BU points, N_BU of them (empty for A²RNN).
    pub bu_points: Vec<[f32; 2]>,
    /// BU attention maps, N_BU × (feat·feat), row-major.
    pub bu_maps: Vec<f32>,
    /// Mean cosine similarity of each amalgamated query with the BU pseudo-queries (Fig. 3).
    pub query_bu_cos: Vec<f32>,
}

/// A model the harness can train, evaluate and look into.
pub trait Trainable {
    /// Fresh parameters (Xavier-uniform, orthogonal recurrent weights, zero biases).
    fn init(&self, seed: u64) -> ParamStore;
    /// Forward and full BPTT over the batch: adds gradients into `params.grads`,
    /// returns the loss terms and the attention metrics.
    fn forward_backward(
        &self,
        params: &mut ParamStore,
        batch: &Batch,
        cfg: &TrainConfig,
        noise_seed: u64,
    ) -> (LossTerms, AttnMetrics);
    /// Per-tick closed-loop state, starting at zero.
    type State;
    /// A zero state for a new episode.
    fn zero_state(&self) -> Self::State;
    /// One control tick: image (u8 HWC) and normalised joints in, view out, state carried.
    fn step(
        &self,
        params: &ParamStore,
        state: &mut Self::State,
        image: &[u8],
        joints: &[f32],
    ) -> TickView;
    /// This model as `step` must run it under `recipe` (an epoch's
    /// [`TrainConfig::at_epoch`]), when a schedule changes what `step` reads
    /// (τ_TD); `None` when nothing changes.
    fn scheduled(&self, _recipe: &TrainConfig) -> Option<Self>
    where
        Self: Sized,
    {
        None
    }
}
