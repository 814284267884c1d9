//! The epoch loop: shuffled mini-batches of whole sequences, one Adam step
//! per batch, `losses.csv` + `losses.png`, checkpoints, snapshots, `--resume`.
//!
//! Determinism: every random draw of the harness is derived from
//! `(seed, epoch, batch)` alone (the shuffle from `(seed, epoch)`, the model's
//! input noise from `noise_seed(seed, epoch, batch)`), so a run resumed from a
//! checkpoint repeats the uninterrupted run bit for bit, given the same seed,
//! batch size and thread count and a model that is itself deterministic.
use super::adam::{Adam, AdamConfig};
use super::api::{AttnMetrics, Batch, LossTerms, ParamStore, TrainConfig, Trainable};
use super::checkpoint::{Checkpoint, RunInfo};
use super::metrics_log::{EpochRow, LossLog};
use super::plot::plot_losses;
use super::snapshot::{self, CosLog, SnapshotPlan};
use a3rnn_data::dataset::Dataset;
use anyhow::{bail, ensure, Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rand::seq::SliceRandom;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// Name of the latest checkpoint in the run folder.
pub const CKPT_NAME: &str = "ckpt.safetensors";

/// How to drive a training run.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Train until this many epochs are done (counting resumed ones).
    pub epochs: u64,
    /// Sequences per mini-batch (the last batch of an epoch may be smaller).
    pub batch: usize,
    /// Seed of the initialisation, the shuffle and the input noise.
    pub seed: u64,
    /// Worker threads (rayon pool and faer).
    pub threads: usize,
    /// Write the checkpoint every this many epochs (and always at the end); 0 = end only.
    pub ckpt_every: u64,
    /// Snapshots for Fig. 3/4, if any.
    pub snapshots: Option<SnapshotPlan>,
    /// Run folder (created).
    pub out_dir: PathBuf,
    /// Optimizer settings.
    pub adam: AdamConfig,
    /// Checkpoint to continue from.
    pub resume: Option<PathBuf>,
    /// Checkpoint whose parameter values start a new run (fresh optimizer,
    /// epoch 0, this run's recipe): fine-tuning with another recipe.
    pub init_from: Option<PathBuf>,
    /// Draw the progress bar on stderr.
    pub progress: bool,
    /// Start a new run in `out_dir` even if it already holds one (`--force`);
    /// without it only `resume` may write into an existing run folder.
    pub force: bool,
}

/// What a run reports at the end (`--json` prints it).
#[derive(Clone, Debug, Serialize)]
pub struct TrainSummary {
    /// Epochs done in total.
    pub epochs: u64,
    /// Epochs run by this invocation.
    pub epochs_this_run: u64,
    /// Last epoch's body loss.
    pub body: f32,
    /// Last epoch's total loss.
    pub total: f32,
    /// Last epoch's mean TD-point-to-cube distance (px).
    pub td_px_dist: f32,
    /// Last epoch's share of ticks with a TD point within 3 px of the cube.
    pub td_within_3px: f32,
    /// Last epoch's TD map entropy.
    pub td_entropy: f32,
    /// Wall time of this invocation's epochs, seconds.
    pub seconds: f64,
    /// Training throughput: sequence-ticks (forward + backward + Adam) per second
    /// of epoch time (checkpoint and snapshot time excluded).
    pub seq_ticks_per_s: f64,
    /// The checkpoint written last.
    pub checkpoint: PathBuf,
}

/// A finished run: its summary and final state.
pub struct TrainOutcome {
    /// The report.
    pub summary: TrainSummary,
    /// Final parameters.
    pub params: ParamStore,
    /// Final optimizer state.
    pub adam: Adam,
    /// Every epoch's row of this invocation.
    pub rows: Vec<EpochRow>,
}

/// SplitMix64 finaliser: decorrelates nearby seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The model's input-noise seed of batch `batch` of epoch `epoch`.
pub fn noise_seed(seed: u64, epoch: u64, batch: u64) -> u64 {
    mix(mix(mix(seed) ^ epoch) ^ batch)
}

/// The order of the episodes in epoch `epoch`.
pub fn epoch_order(seed: u64, epoch: u64, n: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    // A separate stream from the noise seeds (they use batch indices < 2⁶⁴−1).
    let mut rng = super::init::seeded_rng(noise_seed(seed, epoch, u64::MAX));
    order.shuffle(&mut rng);
    order
}

fn add_scaled(acc: &mut (LossTerms, AttnMetrics), l: &LossTerms, a: &AttnMetrics, w: f32) {
    let (s, m) = acc;
    s.body += w * l.body;
    s.rec_per += w * l.rec_per;
    s.rec_fov_enc += w * l.rec_fov_enc;
    s.rec_fov_dec += w * l.rec_fov_dec;
    s.reg_coord += w * l.reg_coord;
    s.reg_fov += w * l.reg_fov;
    s.reg_move += w * l.reg_move;
    s.reg_bounds += w * l.reg_bounds;
    s.total += w * l.total;
    m.td_px_dist += w * a.td_px_dist;
    m.td_within_3px += w * a.td_within_3px;
    m.td_entropy += w * a.td_entropy;
    m.bu_px_dist += w * a.bu_px_dist;
}

fn progress_message(l: &LossTerms, a: &AttnMetrics) -> String {
    format!(
        "total {:.3e} | body {:.3e} | rec {:.2e}/{:.2e}/{:.2e} | reg {:.2e}/{:.2e}/{:.2e}/{:.2e} | TD {:.1} px, {:.0}% ≤3px, H {:.2}",
        l.total,
        l.body,
        l.rec_per,
        l.rec_fov_enc,
        l.rec_fov_dec,
        l.reg_coord,
        l.reg_fov,
        l.reg_move,
        l.reg_bounds,
        a.td_px_dist,
        100.0 * a.td_within_3px,
        a.td_entropy
    )
}

/// Episodes whose cube starts closer than this (metres) share a place: the
/// demonstrations vary by a centimetre or so around places 10 cm apart.
pub const PLACE_RADIUS: f32 = 0.03;

/// The distinct cube places of the dataset (the mean start of each cluster of
/// episodes within [`PLACE_RADIUS`]), in first-seen order.
pub fn cube_places(data: &Dataset) -> Vec<[f32; 2]> {
    let mut sums: Vec<([f32; 2], f32)> = Vec::new();
    for e in &data.episodes {
        let [x, y] = e.cube_xy;
        let near = sums
            .iter()
            .position(|(s, n)| (s[0] / n - x).hypot(s[1] / n - y) < PLACE_RADIUS);
        match near {
            Some(i) => {
                sums[i].0[0] += x;
                sums[i].0[1] += y;
                sums[i].1 += 1.0;
            }
            None => sums.push(([x, y], 1.0)),
        }
    }
    sums.iter().map(|(s, n)| [s[0] / n, s[1] / n]).collect()
}

/// True when `dir` holds a run: a checkpoint or a `losses.csv`.
pub fn is_run_folder(dir: &std::path::Path) -> bool {
    dir.join(CKPT_NAME).exists() || dir.join("losses.csv").exists()
}

/// Every way a run's recipe and driving options can differ from a checkpoint's,
/// one line per differing field, named by its flag: what `--resume` refuses.
/// (`threads` is not here: it only moves the last bits, and is warned about.)
pub fn resume_differences(c: &Checkpoint, cfg: &TrainConfig, opts: &TrainOptions) -> Vec<String> {
    let mut out = Vec::new();
    let mut cmp = |flag: &str, was: String, now: String| {
        if was != now {
            out.push(format!("{flag}: the checkpoint has {was}, this run {now}"));
        }
    };
    let (a, b) = (&c.train, cfg);
    cmp(
        "--variant",
        a.model.variant.name().into(),
        b.model.variant.name().into(),
    );
    cmp(
        "model dimensions",
        format!("{:?}", a.model.dims()),
        format!("{:?}", b.model.dims()),
    );
    let f = |v: f32| format!("{v:?}");
    cmp("--tau-td", f(a.model.tau_td), f(b.model.tau_td));
    cmp("--tau-bu", f(a.model.tau_bu), f(b.model.tau_bu));
    cmp(
        "loss terms",
        format!("{:?}", a.losses),
        format!("{:?}", b.losses),
    );
    cmp("--alpha", f(a.alpha), f(b.alpha));
    cmp("--beta", f(a.beta), f(b.beta));
    cmp("--joint-noise", f(a.joint_noise), f(b.joint_noise));
    cmp("--image-noise", f(a.image_noise), f(b.image_noise));
    cmp("--heatmap-sigma2", f(a.heatmap_sigma2), f(b.heatmap_sigma2));
    cmp(
        "--fovea-border",
        a.fovea_border.name().into(),
        b.fovea_border.name().into(),
    );
    cmp(
        "--learn-tau-td",
        a.learn_tau_td.to_string(),
        b.learn_tau_td.to_string(),
    );
    cmp(
        "--blind-ticks",
        a.blind_ticks.to_string(),
        b.blind_ticks.to_string(),
    );
    cmp(
        "--blind-frames",
        a.blind_frames.to_string(),
        b.blind_frames.to_string(),
    );
    cmp(
        "--joint-only-epochs",
        a.joint_only_epochs.to_string(),
        b.joint_only_epochs.to_string(),
    );
    cmp("--tau-td-warm", f(a.tau_td_warm), f(b.tau_td_warm));
    cmp(
        "--tau-td-warm-epochs",
        a.tau_td_warm_epochs.to_string(),
        b.tau_td_warm_epochs.to_string(),
    );
    let (x, y) = (c.adam.cfg, opts.adam);
    cmp("--lr", f(x.lr), f(y.lr));
    cmp("Adam beta1", f(x.beta1), f(y.beta1));
    cmp("Adam beta2", f(x.beta2), f(y.beta2));
    cmp("Adam eps", f(x.eps), f(y.eps));
    cmp("--seed", c.run.seed.to_string(), opts.seed.to_string());
    cmp("--batch", c.run.batch.to_string(), opts.batch.to_string());
    out
}

/// The first non-finite parameter value: (name, element, value).
fn first_non_finite(p: &ParamStore) -> Option<(&str, usize, f32)> {
    p.names.iter().zip(&p.values).find_map(|(n, v)| {
        v.iter()
            .position(|x| !x.is_finite())
            .map(|i| (n.as_str(), i, v[i]))
    })
}

/// Check the data can be batched as whole sequences of one length, and that
/// the options that index into it fit.
fn check_dataset(data: &Dataset, batch: usize) -> Result<usize> {
    ensure!(!data.episodes.is_empty(), "the dataset has no episodes");
    ensure!(batch > 0, "--batch must be at least 1");
    let len = data.episodes[0].len();
    ensure!(
        len >= 2,
        "episodes need at least 2 ticks to predict a next step"
    );
    if let Some((i, e)) = data
        .episodes
        .iter()
        .enumerate()
        .find(|(_, e)| e.len() != len)
    {
        bail!(
            "episode {i} has {} ticks, episode 0 has {len}: the trainer batches whole sequences \
             of one length; re-record or trim the demonstrations",
            e.len()
        );
    }
    Ok(len)
}

/// Train `model` on `data`. Writes into `opts.out_dir`: `losses.csv`,
/// `losses.png`, `ckpt.safetensors`, and with snapshots `snapshots/`,
/// `query_bu_cos.{csv,png}`.
pub fn train<M: Trainable + Sync>(
    model: &M,
    data: &Dataset,
    cfg: &TrainConfig,
    opts: &TrainOptions,
) -> Result<TrainOutcome> {
    let threads = opts.threads.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building the worker pool")?;
    // faer's own kernels follow the same thread count, so a run's float
    // reduction order depends only on (seed, threads).
    faer::set_global_parallelism(if threads == 1 {
        faer::Par::Seq
    } else {
        faer::Par::rayon(threads)
    });
    pool.install(|| train_in_pool(model, data, cfg, opts, threads))
}

fn train_in_pool<M: Trainable>(
    model: &M,
    data: &Dataset,
    cfg: &TrainConfig,
    opts: &TrainOptions,
    threads: usize,
) -> Result<TrainOutcome> {
    // Everything is checked before the run folder is touched.
    let (len, init, resumed) = check_run(data, cfg, opts)?;
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("creating run folder {}", opts.out_dir.display()))?;
    let gemm = crate::arith::GemmKernels::detect();
    let run = RunInfo {
        seed: opts.seed,
        batch: opts.batch,
        threads,
        gemm: Some(gemm),
    };
    let ckpt_path = opts.out_dir.join(CKPT_NAME);
    let places = cube_places(data);

    let mut params = model.init(opts.seed);
    if let (Some(c), Some(path)) = (&init, &opts.init_from) {
        ensure!(
            c.train.model.dims() == cfg.model.dims() && c.train.model.variant == cfg.model.variant,
            "{} holds a {:?} model with dimensions {:?}, this run builds {:?} with {:?}",
            path.display(),
            c.train.model.variant,
            c.train.model.dims(),
            cfg.model.variant,
            cfg.model.dims()
        );
        c.load_values_into(&mut params)
            .with_context(|| format!("{} does not fit this model", path.display()))?;
    }
    let (mut adam, done) = match resumed {
        None => (Adam::new(opts.adam, &params), 0),
        Some(c) => {
            if c.run.threads != threads {
                eprintln!(
                    "warning: the checkpoint ran on {} threads, this run on {threads}; the result \
                     may differ in the last bits from an uninterrupted run",
                    c.run.threads
                );
            }
            if let Some(w) = crate::arith::resume_warning(c.run.gemm, gemm) {
                eprintln!("{w}");
            }
            c.load_values_into(&mut params)
                .context("the checkpoint does not fit this model")?;
            (c.adam, c.epoch)
        }
    };

    let csv = opts.out_dir.join("losses.csv");
    let mut log = if opts.resume.is_some() {
        LossLog::resume(&csv, done)?
    } else {
        LossLog::create(&csv)?
    };
    let mut all_rows = log.rows().to_vec();
    let snap_dir = opts.out_dir.join("snapshots");
    let mut cos_log = match &opts.snapshots {
        Some(_) => Some(CosLog::open(
            &opts.out_dir,
            opts.resume.is_some().then_some(done),
        )?),
        None => None,
    };
    let mut snapshot_at = |epoch: u64, params: &ParamStore| -> Result<()> {
        if let (Some(plan), Some(cl)) = (&opts.snapshots, cos_log.as_mut()) {
            if plan.epochs.contains(&epoch) {
                let tuned = model.scheduled(&cfg.at_epoch(epoch));
                let r = snapshot::take(
                    tuned.as_ref().unwrap_or(model),
                    params,
                    &data.episodes[plan.episode],
                    &data.bounds,
                    &plan.frames,
                    epoch,
                    &snap_dir,
                )?;
                cl.push(r)?;
            }
        }
        Ok(())
    };
    if done == 0 {
        snapshot_at(0, &params)?;
    }

    let save = |params: &ParamStore, adam: &Adam, epoch: u64| -> Result<()> {
        let mut p = params.clone();
        p.zero_grad();
        Checkpoint {
            params: p,
            adam: adam.clone(),
            epoch,
            train: cfg.clone(),
            bounds: data.bounds,
            run,
            places: places.clone(),
        }
        .save(&ckpt_path)
    };

    let bar = ProgressBar::new(opts.epochs);
    if !opts.progress {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{bar:24} {pos}/{len} ep {elapsed_precise}<{eta} {msg}")
            .context("progress template")?,
    );
    bar.set_position(done);

    let n = data.episodes.len();
    let mut rows = Vec::new();
    let started = Instant::now();
    for epoch in done + 1..=opts.epochs {
        let row = train_epoch(model, data, cfg, opts, epoch, &mut params, &mut adam)?;
        log.append(&row)?;
        bar.set_message(progress_message(&row.loss, &row.attn));
        bar.inc(1);
        rows.push(row);
        all_rows.push(row);

        let last = epoch == opts.epochs;
        if last || (opts.ckpt_every > 0 && epoch % opts.ckpt_every == 0) {
            save(&params, &adam, epoch)?;
            plot_losses(&all_rows, &opts.out_dir.join("losses.png"))?;
        }
        snapshot_at(epoch, &params)?;
    }
    bar.finish();
    if rows.is_empty() {
        // Nothing left to run (resumed at the end): still leave the checkpoint and plot.
        save(&params, &adam, done)?;
        plot_losses(&all_rows, &opts.out_dir.join("losses.png"))?;
    }
    Ok(TrainOutcome {
        summary: summary(opts, &rows, &all_rows, started, n * len, ckpt_path),
        params,
        adam,
        rows,
    })
}

/// The checks of a run before its folder is touched: the dataset, the recipe,
/// the options, and the `--init-from` / `--resume` checkpoints (loaded). Returns
/// the episode length and those checkpoints.
fn check_run(
    data: &Dataset,
    cfg: &TrainConfig,
    opts: &TrainOptions,
) -> Result<(usize, Option<Checkpoint>, Option<Checkpoint>)> {
    let len = check_dataset(data, opts.batch)?;
    cfg.check()?;
    ensure!(
        cfg.blind_ticks < len,
        "--blind-ticks {} but the episodes have {len} ticks",
        cfg.blind_ticks
    );
    ensure!(
        opts.adam.lr.is_finite() && opts.adam.lr > 0.0 && opts.adam.lr <= 1.0,
        "--lr {}: a learning rate must be a number in (0, 1]",
        opts.adam.lr
    );
    if let Some(plan) = &opts.snapshots {
        ensure!(
            plan.episode < data.episodes.len(),
            "--snapshot-episode {} but the dataset has {} episodes",
            plan.episode,
            data.episodes.len()
        );
        let ep_len = data.episodes[plan.episode].len();
        if let Some(f) = plan.frames.iter().find(|&&f| f >= ep_len) {
            bail!(
                "--snapshot-frames {f} is past the episode's last tick {}",
                ep_len - 1
            );
        }
    }
    if opts.resume.is_none() && !opts.force && is_run_folder(&opts.out_dir) {
        bail!(
            "{} already holds a run (a checkpoint or losses.csv): pass --resume {} to continue \
             it, --force to start over in it, or another --out",
            opts.out_dir.display(),
            opts.out_dir.join(CKPT_NAME).display()
        );
    }
    let init = match &opts.init_from {
        Some(path) => {
            ensure!(
                opts.resume.is_none(),
                "--init-from starts a new run; --resume continues one: pass one of them"
            );
            Some(Checkpoint::load(path)?)
        }
        None => None,
    };
    let resumed = match &opts.resume {
        Some(path) => {
            let c = Checkpoint::load(path)?;
            let diff = resume_differences(&c, cfg, opts);
            if !diff.is_empty() {
                bail!(
                    "{} was trained with another recipe; resume with the same flags:\n  {}",
                    path.display(),
                    diff.join("\n  ")
                );
            }
            ensure!(
                opts.epochs >= c.epoch,
                "the checkpoint has {} epochs done, more than --epochs {}",
                c.epoch,
                opts.epochs
            );
            Some(c)
        }
        None => None,
    };
    Ok((len, init, resumed))
}

/// One epoch: forward + BPTT and an Adam step per batch of the epoch's order;
/// its row holds the loss terms and metrics weighted by batch size.
fn train_epoch<M: Trainable>(
    model: &M,
    data: &Dataset,
    cfg: &TrainConfig,
    opts: &TrainOptions,
    epoch: u64,
    params: &mut ParamStore,
    adam: &mut Adam,
) -> Result<EpochRow> {
    let t0 = Instant::now();
    let n = data.episodes.len();
    let order = epoch_order(opts.seed, epoch, n);
    let recipe = cfg.at_epoch(epoch);
    let mut acc = (LossTerms::default(), AttnMetrics::default());
    for (b, idx) in order.chunks(opts.batch).enumerate() {
        let batch = Batch {
            episodes: idx.iter().map(|&i| &data.episodes[i]).collect(),
            bounds: data.bounds,
        };
        params.zero_grad();
        let (l, a) = model.forward_backward(
            params,
            &batch,
            &recipe,
            noise_seed(opts.seed, epoch, b as u64),
        );
        ensure!(
            l.total.is_finite(),
            "epoch {epoch} batch {b}: the loss is {} — lower --lr or check the data",
            l.total
        );
        adam.update(params);
        if let Some((name, i, v)) = first_non_finite(params) {
            bail!(
                "epoch {epoch} batch {b}: parameter `{name}` element {i} became {v} after \
                 the Adam step — lower --lr; the last checkpoint written is untouched"
            );
        }
        add_scaled(&mut acc, &l, &a, idx.len() as f32 / n as f32);
    }
    Ok(EpochRow {
        epoch,
        loss: acc.0,
        attn: acc.1,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// The report of a run: the last epoch's row, wall time since `started`, and the
/// throughput over this invocation's `rows` (`ep_ticks` sequence-ticks each).
fn summary(
    opts: &TrainOptions,
    rows: &[EpochRow],
    all_rows: &[EpochRow],
    started: Instant,
    ep_ticks: usize,
    ckpt_path: PathBuf,
) -> TrainSummary {
    let seconds = started.elapsed().as_secs_f64();
    let last = all_rows.last().copied().unwrap_or_default();
    let ticks = rows.len() as f64 * ep_ticks as f64;
    // Throughput over the epochs' own time (checkpoints and snapshots excluded).
    let train_seconds: f64 = rows.iter().map(|r| r.seconds).sum();
    TrainSummary {
        epochs: opts.epochs,
        epochs_this_run: rows.len() as u64,
        body: last.loss.body,
        total: last.loss.total,
        td_px_dist: last.attn.td_px_dist,
        td_within_3px: last.attn.td_within_3px,
        td_entropy: last.attn.td_entropy,
        seconds,
        seq_ticks_per_s: if train_seconds > 0.0 {
            ticks / train_seconds
        } else {
            0.0
        },
        checkpoint: ckpt_path,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::api::TickView;
    use crate::init::{seeded_rng, xavier_uniform, zeros};
    use crate::metrics_log::read_csv;
    use a3rnn_data::dataset::{compute_bounds, Episode, FRAME_BYTES};
    use a3rnn_runtime::config::{cap, ModelConfig, Variant};
    use rand::Rng;
    use rand_distr::{Distribution, Normal};
    use std::path::Path;

    /// A stand-in model for testing the harness: linear next-joint regression
    /// `ĵ_{t+1} = W·(j_t + noise) + b` on normalised joints, plus fake
    /// attention outputs for the snapshot path.
    pub struct LinearJoints;

    impl Trainable for LinearJoints {
        fn init(&self, seed: u64) -> ParamStore {
            let mut rng = seeded_rng(seed);
            let mut p = ParamStore::default();
            p.add("lin.weight", &[8, 8], xavier_uniform(&mut rng, &[8, 8]));
            p.add("lin.bias", &[8], zeros(&[8]));
            p
        }

        fn forward_backward(
            &self,
            params: &mut ParamStore,
            batch: &Batch,
            cfg: &TrainConfig,
            noise_seed: u64,
        ) -> (LossTerms, AttnMetrics) {
            let mut rng = seeded_rng(noise_seed);
            let noise = Normal::new(0.0f32, cfg.joint_noise.max(1e-12)).unwrap();
            let (w, b) = (params.values[0].clone(), params.values[1].clone());
            let mut loss = 0.0f64;
            let mut count = 0usize;
            let mut gw = vec![0.0f32; 64];
            let mut gb = vec![0.0f32; 8];
            let mut diffs = Vec::new();
            for e in &batch.episodes {
                for t in 0..e.len() - 1 {
                    let x: Vec<f32> = batch
                        .bounds
                        .normalize(&e.joints[t])
                        .iter()
                        .map(|v| v + noise.sample(&mut rng))
                        .collect();
                    let y = batch.bounds.normalize(&e.joints[t + 1]);
                    for i in 0..8 {
                        let pred: f32 = b[i] + (0..8).map(|k| w[i * 8 + k] * x[k]).sum::<f32>();
                        let d = pred - y[i];
                        loss += (d * d) as f64;
                        count += 1;
                        diffs.push((i, d, x.clone()));
                    }
                }
            }
            let scale = 2.0 / count as f32;
            for (i, d, x) in diffs {
                gb[i] += scale * d;
                for k in 0..8 {
                    gw[i * 8 + k] += scale * d * x[k];
                }
            }
            for (g, d) in params.grads[0].iter_mut().zip(&gw) {
                *g += d;
            }
            for (g, d) in params.grads[1].iter_mut().zip(&gb) {
                *g += d;
            }
            let body = (loss / count as f64) as f32;
            let terms = LossTerms {
                body,
                total: body,
                ..Default::default()
            };
            let attn = AttnMetrics {
                td_px_dist: 10.0 * body,
                ..Default::default()
            };
            (terms, attn)
        }

        type State = usize;

        fn zero_state(&self) -> usize {
            0
        }

        fn step(
            &self,
            params: &ParamStore,
            state: &mut usize,
            _image: &[u8],
            joints: &[f32],
        ) -> TickView {
            *state += 1;
            let (w, b) = (&params.values[0], &params.values[1]);
            let joints_next: Vec<f32> = (0..8)
                .map(|i| b[i] + (0..8).map(|k| w[i * 8 + k] * joints[k]).sum::<f32>())
                .collect();
            let mut bu_maps = vec![0.0; 2 * 32 * 32];
            bu_maps[(*state * 7) % 1024] = 1.0;
            TickView {
                td_points: vec![[
                    joints_next[0].clamp(0.0, 1.0),
                    joints_next[1].clamp(0.0, 1.0),
                ]],
                bu_points: vec![[0.2, 0.3], [0.7, 0.7]],
                bu_maps,
                query_bu_cos: vec![w[0].tanh()],
                joints_next,
            }
        }
    }

    /// Six 16-tick episodes of smooth joint curves with a random texture.
    pub fn tiny_dataset() -> Dataset {
        let mut rng = seeded_rng(99);
        let episodes: Vec<Episode> = (0..6)
            .map(|e| {
                let len = 16;
                let phase = e as f32 * 0.7;
                Episode {
                    images: (0..len * FRAME_BYTES).map(|_| rng.gen()).collect(),
                    joints: (0..len)
                        .map(|t| {
                            let mut j = [0.0; cap::JOINTS];
                            for (i, v) in j.iter_mut().enumerate() {
                                *v = (0.3 * t as f32 + phase + i as f32).sin();
                            }
                            j
                        })
                        .collect(),
                    cube_px: vec![[30.0 + e as f32, 40.0]; len],
                    cube_xy: [0.0, e as f32 * 0.1],
                    ..Default::default()
                }
            })
            .collect();
        let bounds = compute_bounds(&episodes);
        Dataset { episodes, bounds }
    }

    pub fn tiny_cfg() -> TrainConfig {
        TrainConfig {
            joint_noise: 0.01,
            ..TrainConfig::paper(ModelConfig::default())
        }
    }

    pub fn opts(dir: &Path, epochs: u64) -> TrainOptions {
        TrainOptions {
            epochs,
            batch: 4,
            seed: 3,
            threads: 1,
            ckpt_every: 5,
            snapshots: None,
            out_dir: dir.to_path_buf(),
            adam: AdamConfig {
                lr: 1e-2,
                ..Default::default()
            },
            resume: None,
            init_from: None,
            progress: false,
            force: false,
        }
    }

    fn bits(p: &ParamStore) -> Vec<Vec<u32>> {
        p.values
            .iter()
            .map(|v| v.iter().map(|x| x.to_bits()).collect())
            .collect()
    }

    #[test]
    fn the_loop_lowers_the_loss_and_logs_every_epoch() {
        let dir = tempfile::tempdir().unwrap();
        let data = tiny_dataset();
        let out = train(&LinearJoints, &data, &tiny_cfg(), &opts(dir.path(), 40)).unwrap();
        let first = out.rows.first().unwrap().loss.body;
        let last = out.rows.last().unwrap().loss.body;
        assert!(last < 0.3 * first, "loss {first} → {last}");
        let csv = read_csv(&dir.path().join("losses.csv")).unwrap();
        assert_eq!(
            csv.iter().map(|r| r.epoch).collect::<Vec<_>>(),
            (1..=40).collect::<Vec<_>>()
        );
        assert_eq!(csv[39].loss.body, last);
        assert!(
            std::fs::metadata(dir.path().join("losses.png"))
                .unwrap()
                .len()
                > 1000
        );
        let ck = Checkpoint::load(&dir.path().join(CKPT_NAME)).unwrap();
        assert_eq!(ck.epoch, 40);
        assert_eq!(bits(&ck.params), bits(&out.params));
        assert_eq!(ck.adam, out.adam);
        assert_eq!(out.adam.step, 40 * 2, "two batches (4 + 2) per epoch");
    }

    #[test]
    fn resume_continues_bit_identically_to_an_uninterrupted_run() {
        let data = tiny_dataset();
        let cfg = tiny_cfg();
        let full_dir = tempfile::tempdir().unwrap();
        let full = train(&LinearJoints, &data, &cfg, &opts(full_dir.path(), 12)).unwrap();

        let cut_dir = tempfile::tempdir().unwrap();
        train(&LinearJoints, &data, &cfg, &opts(cut_dir.path(), 5)).unwrap();
        let mut o = opts(cut_dir.path(), 12);
        o.resume = Some(cut_dir.path().join(CKPT_NAME));
        let resumed = train(&LinearJoints, &data, &cfg, &o).unwrap();

        assert_eq!(bits(&resumed.params), bits(&full.params));
        assert_eq!(resumed.adam, full.adam);
        assert_eq!(resumed.rows.len(), 7);
        let strip = |rows: Vec<EpochRow>| -> Vec<(u64, LossTerms)> {
            rows.into_iter().map(|r| (r.epoch, r.loss)).collect()
        };
        assert_eq!(
            strip(read_csv(&cut_dir.path().join("losses.csv")).unwrap()),
            strip(read_csv(&full_dir.path().join("losses.csv")).unwrap())
        );
    }

    /// [`LinearJoints`] that records the loss weights and τ_TD of every batch it trains on.
    struct WeightsSeen(std::sync::Mutex<Vec<(f32, f32, f32)>>);

    impl Trainable for WeightsSeen {
        type State = usize;
        fn init(&self, seed: u64) -> ParamStore {
            LinearJoints.init(seed)
        }
        fn forward_backward(
            &self,
            params: &mut ParamStore,
            batch: &Batch,
            cfg: &TrainConfig,
            noise_seed: u64,
        ) -> (LossTerms, AttnMetrics) {
            self.0
                .lock()
                .unwrap()
                .push((cfg.alpha, cfg.beta, cfg.model.tau_td));
            LinearJoints.forward_backward(params, batch, cfg, noise_seed)
        }
        fn zero_state(&self) -> usize {
            0
        }
        fn step(&self, p: &ParamStore, s: &mut usize, i: &[u8], j: &[f32]) -> TickView {
            LinearJoints.step(p, s, i, j)
        }
    }

    #[test]
    fn joint_only_epochs_train_on_the_joint_loss_then_the_whole_loss() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = TrainConfig {
            alpha: 0.3,
            beta: 2.0,
            joint_only_epochs: 2,
            ..tiny_cfg()
        };
        let model = WeightsSeen(Default::default());
        train(&model, &tiny_dataset(), &cfg, &opts(dir.path(), 4)).unwrap();
        // Two batches per epoch (6 episodes, batch 4).
        let seen = model.0.into_inner().unwrap();
        let tau = cfg.model.tau_td;
        assert_eq!(seen, [[(0.0, 0.0, tau); 4], [(0.3, 2.0, tau); 4]].concat());
        assert_eq!(cfg.at_epoch(2).alpha, 0.0);
        assert_eq!(cfg.at_epoch(3), cfg);
    }

    #[test]
    fn tau_td_schedule_falls_geometrically_from_warm_to_the_model_temperature() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = TrainConfig {
            tau_td_warm: 1.0,
            tau_td_warm_epochs: 2,
            ..tiny_cfg()
        };
        cfg.model.tau_td = 0.01;
        let model = WeightsSeen(Default::default());
        train(&model, &tiny_dataset(), &cfg, &opts(dir.path(), 4)).unwrap();
        // Epoch 1 warm, epoch 2 halfway in log τ (√(1 · 0.01)), epochs 3.. cold; two batches each.
        let taus: Vec<f32> = model.0.into_inner().unwrap().iter().map(|s| s.2).collect();
        let want = [1.0, 1.0, 0.1, 0.1, 0.01, 0.01, 0.01, 0.01];
        for (got, want) in taus.iter().zip(want) {
            assert!((got / want - 1.0).abs() < 1e-5, "{taus:?}");
        }
        assert_eq!(taus.len(), want.len());
        // The loss weights are untouched by the temperature schedule.
        assert_eq!(
            (cfg.at_epoch(1).alpha, cfg.at_epoch(1).beta),
            (cfg.alpha, cfg.beta)
        );
        assert_eq!(cfg.at_epoch(3), cfg);
    }

    #[test]
    fn the_seed_decides_the_run() {
        let data = tiny_dataset();
        let cfg = tiny_cfg();
        let run = |seed| {
            let dir = tempfile::tempdir().unwrap();
            let mut o = opts(dir.path(), 3);
            o.seed = seed;
            bits(&train(&LinearJoints, &data, &cfg, &o).unwrap().params)
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
        assert_ne!(noise_seed(1, 2, 3), noise_seed(1, 3, 2));
        assert_ne!(epoch_order(1, 1, 15), epoch_order(1, 2, 15));
    }

    #[test]
    fn init_from_starts_at_the_checkpoints_values_with_a_fresh_optimizer() {
        let data = tiny_dataset();
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let first = train(&LinearJoints, &data, &tiny_cfg(), &opts(a.path(), 3)).unwrap();
        let mut o = opts(b.path(), 0);
        o.seed = 99;
        o.init_from = Some(a.path().join(CKPT_NAME));
        let started = train(&LinearJoints, &data, &tiny_cfg(), &o).unwrap();
        assert_eq!(bits(&started.params), bits(&first.params));
        assert_eq!(started.adam.step, 0, "the optimizer starts afresh");
        assert_ne!(
            bits(&LinearJoints.init(99)),
            bits(&first.params),
            "a fresh init would differ"
        );
    }

    #[test]
    fn resume_with_another_seed_is_refused() {
        let data = tiny_dataset();
        let dir = tempfile::tempdir().unwrap();
        train(&LinearJoints, &data, &tiny_cfg(), &opts(dir.path(), 2)).unwrap();
        let mut o = opts(dir.path(), 4);
        o.seed = 4;
        o.resume = Some(dir.path().join(CKPT_NAME));
        let err = train(&LinearJoints, &data, &tiny_cfg(), &o).err().unwrap();
        assert!(
            format!("{err:#}").contains("\n  --seed: the checkpoint has 3, this run 4"),
            "{err:#}"
        );
    }

    /// [`LinearJoints`] whose gradients turn NaN from call `after` on (a diverging run).
    struct NanAfter(std::sync::atomic::AtomicUsize, usize);

    impl Trainable for NanAfter {
        type State = usize;
        fn init(&self, seed: u64) -> ParamStore {
            LinearJoints.init(seed)
        }
        fn forward_backward(
            &self,
            params: &mut ParamStore,
            batch: &Batch,
            cfg: &TrainConfig,
            noise_seed: u64,
        ) -> (LossTerms, AttnMetrics) {
            let out = LinearJoints.forward_backward(params, batch, cfg, noise_seed);
            let n = self.0.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            if n >= self.1 {
                params.grads[1][5] = f32::NAN;
            }
            out
        }
        fn zero_state(&self) -> usize {
            0
        }
        fn step(&self, p: &ParamStore, s: &mut usize, i: &[u8], j: &[f32]) -> TickView {
            LinearJoints.step(p, s, i, j)
        }
    }

    #[test]
    fn a_run_that_diverges_stops_without_writing_and_leaves_the_old_files_intact() {
        let data = tiny_dataset();
        let dir = tempfile::tempdir().unwrap();
        let mut o = opts(dir.path(), 2);
        o.ckpt_every = 1;
        train(&LinearJoints, &data, &tiny_cfg(), &o).unwrap();
        let ckpt = std::fs::read(dir.path().join(CKPT_NAME)).unwrap();
        let png = std::fs::read(dir.path().join("losses.png")).unwrap();
        // Resume to epoch 6; the gradients go NaN in epoch 5 (two batches per epoch).
        let mut o = opts(dir.path(), 6);
        o.ckpt_every = 10;
        o.resume = Some(dir.path().join(CKPT_NAME));
        let model = NanAfter(Default::default(), 2 * 2);
        let err = format!("{:#}", train(&model, &data, &tiny_cfg(), &o).err().unwrap());
        assert!(
            err.contains("epoch 5 batch 0: parameter `lin.bias` element 5 became NaN"),
            "{err}"
        );
        assert_eq!(std::fs::read(dir.path().join(CKPT_NAME)).unwrap(), ckpt);
        assert_eq!(std::fs::read(dir.path().join("losses.png")).unwrap(), png);
        assert_eq!(
            Checkpoint::load(&dir.path().join(CKPT_NAME)).unwrap().epoch,
            2
        );
        let leftovers: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .contains(".tmp-")
            })
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
    }

    #[test]
    fn an_existing_run_folder_is_refused_unless_resumed_or_forced() {
        let data = tiny_dataset();
        let dir = tempfile::tempdir().unwrap();
        train(&LinearJoints, &data, &tiny_cfg(), &opts(dir.path(), 1)).unwrap();
        let before = std::fs::read(dir.path().join(CKPT_NAME)).unwrap();
        let err = format!(
            "{:#}",
            train(&LinearJoints, &data, &tiny_cfg(), &opts(dir.path(), 2))
                .err()
                .unwrap()
        );
        assert!(err.contains("already holds a run"), "{err}");
        assert_eq!(std::fs::read(dir.path().join(CKPT_NAME)).unwrap(), before);
        let mut o = opts(dir.path(), 2);
        o.force = true;
        let out = train(&LinearJoints, &data, &tiny_cfg(), &o).unwrap();
        assert_eq!(out.summary.epochs_this_run, 2);
    }

    #[test]
    fn resume_names_every_differing_field_on_its_own_line() {
        let data = tiny_dataset();
        let dir = tempfile::tempdir().unwrap();
        train(&LinearJoints, &data, &tiny_cfg(), &opts(dir.path(), 1)).unwrap();
        let before = std::fs::read(dir.path().join("losses.csv")).unwrap();
        let mut o = opts(dir.path(), 3);
        o.resume = Some(dir.path().join(CKPT_NAME));
        o.adam.lr = 3e-3;
        o.batch = 2;
        let cfg = TrainConfig {
            alpha: 0.5,
            blind_ticks: 3,
            ..tiny_cfg()
        };
        let err = format!("{:#}", train(&LinearJoints, &data, &cfg, &o).err().unwrap());
        let lines: Vec<&str> = err.lines().skip(1).map(str::trim).collect();
        assert_eq!(
            lines,
            [
                "--alpha: the checkpoint has 0.1, this run 0.5",
                "--blind-ticks: the checkpoint has 0, this run 3",
                "--lr: the checkpoint has 0.01, this run 0.003",
                "--batch: the checkpoint has 4, this run 2",
            ],
            "{err}"
        );
        assert_eq!(
            std::fs::read(dir.path().join("losses.csv")).unwrap(),
            before
        );
    }

    #[test]
    fn bad_options_are_refused_before_the_run_folder_is_created() {
        let data = tiny_dataset();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        type Edit = Box<dyn Fn(&mut TrainOptions, &mut TrainConfig)>;
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|o, _| o.adam.lr = f32::NAN), "--lr NaN"),
            (Box::new(|o, _| o.adam.lr = -1.0), "--lr -1"),
            (Box::new(|o, _| o.batch = 0), "--batch"),
            (
                Box::new(|_, c| c.heatmap_sigma2 = f32::INFINITY),
                "--heatmap-sigma2 inf",
            ),
            (
                Box::new(|_, c| c.image_noise = f32::NAN),
                "--image-noise NaN",
            ),
            (Box::new(|_, c| c.blind_ticks = 16), "--blind-ticks 16"),
            (
                Box::new(|o, _| {
                    o.snapshots = Some(SnapshotPlan {
                        epochs: vec![0],
                        episode: 0,
                        frames: vec![16],
                    })
                }),
                "--snapshot-frames 16",
            ),
        ];
        for (edit, want) in cases {
            let mut o = opts(&out, 1);
            let mut cfg = tiny_cfg();
            edit(&mut o, &mut cfg);
            let err = format!("{:#}", train(&LinearJoints, &data, &cfg, &o).err().unwrap());
            assert!(err.contains(want), "{want}: {err}");
            assert!(!out.exists(), "{want}: the run folder was created");
        }
    }

    #[test]
    fn cube_places_cluster_nearby_starts() {
        let mut data = tiny_dataset();
        let starts = [
            [0.0, -0.1],
            [0.005, 0.0],
            [0.0, 0.1],
            [0.0, -0.11],
            [-0.005, 0.0],
            [0.0, 0.1],
        ];
        for (e, s) in data.episodes.iter_mut().zip(starts) {
            e.cube_xy = s;
        }
        let p = cube_places(&data);
        assert_eq!(p.len(), 3);
        assert!((p[0][1] + 0.105).abs() < 1e-6 && p[1][0].abs() < 1e-6 && p[2] == [0.0, 0.1]);
    }

    #[test]
    fn episodes_of_different_lengths_are_refused_with_a_reason() {
        let mut data = tiny_dataset();
        data.episodes[2].joints.pop();
        let dir = tempfile::tempdir().unwrap();
        let err = train(&LinearJoints, &data, &tiny_cfg(), &opts(dir.path(), 1))
            .err()
            .unwrap();
        assert!(
            format!("{err:#}").contains("episode 2 has 15 ticks"),
            "{err:#}"
        );
    }

    #[test]
    fn snapshots_are_written_at_the_chosen_epochs() {
        let data = tiny_dataset();
        let dir = tempfile::tempdir().unwrap();
        let mut o = opts(dir.path(), 6);
        o.snapshots = Some(SnapshotPlan {
            epochs: vec![0, 2, 6],
            episode: 1,
            frames: vec![0, 8, 15],
        });
        train(&LinearJoints, &data, &tiny_cfg(), &o).unwrap();
        for e in [0, 2, 6] {
            let png = dir.path().join(format!("snapshots/epoch_{e:05}.png"));
            let img = image::open(&png).unwrap();
            assert_eq!(img.width(), 3 * 256 + 2 * 4);
        }
        assert!(!dir.path().join("snapshots/epoch_00001.png").exists());
        let cos = std::fs::read_to_string(dir.path().join("query_bu_cos.csv")).unwrap();
        let lines: Vec<&str> = cos.lines().collect();
        assert_eq!(lines[0], "epoch,mean,q0");
        assert_eq!(lines.len(), 4);
        assert!(lines[3].starts_with("6,"));
        assert!(
            std::fs::metadata(dir.path().join("query_bu_cos.png"))
                .unwrap()
                .len()
                > 0
        );
        let pts: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("snapshots/epoch_00002.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(pts.as_array().unwrap().len(), 3);
    }

    /// A tiny A³RNN (img 8, a few channels) for fast harness runs of the real model.
    fn tiny_model_cfg(variant: Variant, img: u16) -> ModelConfig {
        ModelConfig {
            variant,
            img,
            trunk1: 3,
            trunk2: 4,
            n_bu: 3,
            d_td: 4,
            n_td: 2,
            heads: 2,
            ffn: 6,
            query_hidden: 5,
            lstm_hidden: 6,
            shared_hidden: 6,
            joints: 8,
            tau_bu: 0.1,
            tau_td: 0.1,
        }
    }

    #[test]
    fn tiny_a3rnn_training_run_lowers_the_loss() {
        use crate::model::{synthetic_episodes, A3Model};
        let episodes = synthetic_episodes(8, 10, 4, 1);
        let data = Dataset {
            bounds: compute_bounds(&episodes),
            episodes,
        };
        let mut cfg = tiny_cfg();
        cfg.model = tiny_model_cfg(Variant::A3rnn, 8);
        let model = A3Model::new(cfg.model, false);
        let dir = tempfile::tempdir().unwrap();
        let mut o = opts(dir.path(), 30);
        o.batch = 2;
        let out = train(&model, &data, &cfg, &o).unwrap();
        let first = out.rows[0].loss;
        let last = out.rows.last().unwrap().loss;
        eprintln!(
            "tiny A3RNN, 30 epochs: total {:.4} → {:.4}, body {:.4} → {:.4}",
            first.total, last.total, first.body, last.body
        );
        assert!(
            last.total < 0.7 * first.total,
            "total {} → {}",
            first.total,
            last.total
        );
        assert!(
            last.body < first.body,
            "body {} → {}",
            first.body,
            last.body
        );
        assert!(
            first.rec_per > 0.0 && first.reg_move >= 0.0,
            "terms are computed: {first:?}"
        );
        let ck = Checkpoint::load(&dir.path().join(CKPT_NAME)).unwrap();
        assert_eq!(ck.train, cfg);
        assert_eq!(bits(&ck.params), bits(&out.params));
    }

    #[test]
    fn real_model_snapshot_draws_its_maps_and_query_similarity() {
        use crate::model::{synthetic_episodes, A3Model};
        let episodes = synthetic_episodes(64, 6, 2, 2);
        let data = Dataset {
            bounds: compute_bounds(&episodes),
            episodes,
        };
        let mut cfg = tiny_cfg();
        cfg.model = tiny_model_cfg(Variant::A3rnn, 64);
        let model = A3Model::new(cfg.model, false);
        let dir = tempfile::tempdir().unwrap();
        let mut o = opts(dir.path(), 1);
        o.snapshots = Some(SnapshotPlan {
            epochs: vec![0, 1],
            episode: 0,
            frames: vec![0, 5],
        });
        train(&model, &data, &cfg, &o).unwrap();
        let cos = std::fs::read_to_string(dir.path().join("query_bu_cos.csv")).unwrap();
        let rows: Vec<Vec<f64>> = cos
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows.len(), 2);
        for r in &rows {
            assert_eq!(r.len(), 2 + 2, "epoch, mean, one column per TD query");
            assert!(r[1].is_finite() && r[1].abs() <= 1.0 + 1e-6, "cosine {r:?}");
        }
        let pts: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("snapshots/epoch_00001.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(pts[0]["td_points"].as_array().unwrap().len(), 2);
        assert_eq!(pts[0]["bu_points"].as_array().unwrap().len(), 3);
    }

    #[test]
    fn real_model_resume_continues_bit_identically() {
        use crate::model::{synthetic_episodes, A3Model};
        let episodes = synthetic_episodes(8, 6, 3, 4);
        let data = Dataset {
            bounds: compute_bounds(&episodes),
            episodes,
        };
        let mut cfg = tiny_cfg();
        cfg.model = tiny_model_cfg(Variant::A3rnn, 8);
        let mut model = A3Model::new(cfg.model, false);
        model.threads = 1;
        let full_dir = tempfile::tempdir().unwrap();
        let full = train(&model, &data, &cfg, &opts(full_dir.path(), 4)).unwrap();
        let cut_dir = tempfile::tempdir().unwrap();
        train(&model, &data, &cfg, &opts(cut_dir.path(), 2)).unwrap();
        let mut o = opts(cut_dir.path(), 4);
        o.resume = Some(cut_dir.path().join(CKPT_NAME));
        let resumed = train(&model, &data, &cfg, &o).unwrap();
        assert_eq!(bits(&resumed.params), bits(&full.params));
        assert_eq!(resumed.adam, full.adam);
    }

    #[test]
    fn real_model_on_two_threads_repeats_itself_for_a_seed() {
        use crate::model::{synthetic_episodes, A3Model};
        let episodes = synthetic_episodes(64, 4, 2, 6);
        let data = Dataset {
            bounds: compute_bounds(&episodes),
            episodes,
        };
        let mut cfg = tiny_cfg();
        cfg.model = tiny_model_cfg(Variant::A3rnn, 64);
        cfg.image_noise = 0.02;
        let mut model = A3Model::new(cfg.model, false);
        model.threads = 2;
        let run = || {
            let dir = tempfile::tempdir().unwrap();
            let mut o = opts(dir.path(), 2);
            o.threads = 2;
            bits(&train(&model, &data, &cfg, &o).unwrap().params)
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn resumed_run_keeps_earlier_snapshot_records_once() {
        let data = tiny_dataset();
        let dir = tempfile::tempdir().unwrap();
        let plan = SnapshotPlan {
            epochs: vec![0, 2, 4],
            episode: 0,
            frames: vec![3],
        };
        let mut o = opts(dir.path(), 3);
        o.ckpt_every = 2;
        o.snapshots = Some(plan.clone());
        train(&LinearJoints, &data, &tiny_cfg(), &o).unwrap();
        // The first run stops at epoch 3 (its last checkpoint); continue it to 4.
        let mut o = opts(dir.path(), 4);
        o.snapshots = Some(plan);
        o.resume = Some(dir.path().join(CKPT_NAME));
        train(&LinearJoints, &data, &tiny_cfg(), &o).unwrap();
        let cos = std::fs::read_to_string(dir.path().join("query_bu_cos.csv")).unwrap();
        let epochs: Vec<&str> = cos
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap())
            .collect();
        assert_eq!(epochs, ["0", "2", "4"]);
        let rows = read_csv(&dir.path().join("losses.csv")).unwrap();
        assert_eq!(
            rows.iter().map(|r| r.epoch).collect::<Vec<_>>(),
            [1, 2, 3, 4]
        );
    }
}
