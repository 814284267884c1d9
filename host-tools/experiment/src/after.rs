//! The steps after a job's training (`after = ["quantize", "eval"]`):
//!
//! - `quantize`: the job's last checkpoint → `model.a3b`, calibrated on the sweep's
//!   training demonstrations as `a3 quantize` does (all but one in five; the rest measure
//!   fidelity); its figures in `quantize.json`. The blob is a model artefact like the
//!   checkpoint: kept in the job folder, never committed.
//! - `eval`: that blob's fixed-point step (the firmware's `step`, in process) drives the
//!   simulated Panda at the trained and held-out places, as `a3 eval --blob`, and on
//!   `eval.grid` if the spec names one; the reports in `eval.json` and the success map
//!   (the grid's, if any) in `map.png`.
//!
//! Each step's file is written last, so a killed job redoes only what is missing.
use crate::spec::{EvalSpec, Spec};
use a3rnn_data::dataset::Dataset;
use a3rnn_data::fsutil::atomic_write_bytes;
use a3rnn_loop::eval::EvalReport;
use a3rnn_train::checkpoint::Checkpoint;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The blob a job's `quantize` step writes.
pub const BLOB_NAME: &str = "model.a3b";
/// The `quantize` step's figures.
pub const QUANTIZE_FILE: &str = "quantize.json";
/// The `eval` step's report.
pub const EVAL_FILE: &str = "eval.json";
/// The `eval` step's success map.
pub const MAP_FILE: &str = "map.png";

/// What `quantize.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuantizeRecord {
    /// Blob bytes.
    pub flash_bytes: usize,
    /// Worst joint's RMSE, % of its range, fixed vs f32 on the held-out episodes.
    pub joint_rmse_pct: f64,
    /// Mean TD point error, image px.
    pub td_point_err_px: f64,
    /// Mean BU point error, image px.
    pub bu_point_err_px: f64,
    /// Lowest SQNR over the activation points, dB.
    pub min_sqnr_db: f64,
}

/// The closed loop's figures kept in `result.json` (the whole report is `eval.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopRecord {
    /// Episodes at trained places.
    pub episodes: usize,
    /// Of those, lifted.
    pub successes: usize,
    /// Episodes at held-out places.
    pub held_out_episodes: usize,
    /// Of those, lifted.
    pub held_out_successes: usize,
    /// Table I's judge in closed loop: did TD settle on the cube?
    pub attention_settled: bool,
    /// Share of reach-phase ticks with a TD point within the judge's radius.
    pub attention_share_within: f64,
    /// Mean nearest-TD-point distance to the cube, px.
    pub attention_mean_nearest_px: f64,
    /// Episodes on `eval.grid` (one per place), if the spec names a grid.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_episodes: Option<usize>,
    /// Of those, lifted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_successes: Option<usize>,
    /// Grid places outside the training region (the box the training places span).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_outside_region: Option<usize>,
    /// Of those, lifted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_outside_successes: Option<usize>,
}

impl ClosedLoopRecord {
    /// The figures of `r`.
    pub fn of(r: &EvalReport) -> ClosedLoopRecord {
        ClosedLoopRecord {
            episodes: r.episodes,
            successes: r.successes,
            held_out_episodes: r.held_out_episodes,
            held_out_successes: r.held_out_successes,
            attention_settled: r.attention.settled,
            attention_share_within: r.attention.share_within,
            attention_mean_nearest_px: r.attention.mean_nearest_px,
            grid_episodes: None,
            grid_successes: None,
            grid_outside_region: None,
            grid_outside_successes: None,
        }
    }

    /// Add the figures of the grid's report `g`.
    fn with_grid(mut self, g: &EvalReport) -> ClosedLoopRecord {
        let lifted = |e: &&&a3rnn_loop::eval::EpisodeResult| e.lifted_at.is_some();
        let outside: Vec<_> = g
            .per_episode
            .iter()
            .filter(|e| !e.in_training_region)
            .collect();
        self.grid_episodes = Some(g.per_episode.len());
        self.grid_successes = Some(
            g.per_episode
                .iter()
                .filter(|e| e.lifted_at.is_some())
                .count(),
        );
        self.grid_outside_region = Some(outside.len());
        self.grid_outside_successes = Some(outside.iter().filter(lifted).count());
        self
    }
}

/// What the steps after training gave.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct After {
    /// `quantize`'s figures.
    pub quantized: Option<QuantizeRecord>,
    /// `eval`'s figures.
    pub closed_loop: Option<ClosedLoopRecord>,
}

/// Run `spec.after` for the job in `jd` (its checkpoint trained), calibrating on `data`.
pub fn run_after(spec: &Spec, jd: &Path, data: &Dataset) -> Result<After> {
    let mut out = After::default();
    if !spec.after.iter().any(|s| s == "quantize") {
        return Ok(out);
    }
    let ckpt_path = jd.join(a3rnn_train::trainer::CKPT_NAME);
    let ckpt = Checkpoint::load(&ckpt_path)?;
    out.quantized = Some(quantize(&ckpt, jd, data)?);
    if let Some(ev) = &spec.eval {
        out.closed_loop = Some(eval(&ckpt, jd, ev)?);
    }
    Ok(out)
}

fn quantize(ckpt: &Checkpoint, jd: &Path, data: &Dataset) -> Result<QuantizeRecord> {
    let file = jd.join(QUANTIZE_FILE);
    if let Some(r) = read_json(&file) {
        if jd.join(BLOB_NAME).exists() {
            return Ok(r);
        }
    }
    let q = a3rnn_quantize::pipeline::quantize_checkpoint(ckpt, data, None, |_| {})
        .context("after: quantize")?;
    atomic_write_bytes(jd.join(BLOB_NAME), &q.bytes)?;
    let f = &q.fidelity;
    let r = QuantizeRecord {
        flash_bytes: q.bytes.len(),
        joint_rmse_pct: f.worst_joint_pct(),
        td_point_err_px: f.td_point_err_px,
        bu_point_err_px: f.bu_point_err_px,
        min_sqnr_db: f.min_sqnr_db(),
    };
    atomic_write_bytes(&file, serde_json::to_string_pretty(&r)?.as_bytes())?;
    Ok(r)
}

fn eval(ckpt: &Checkpoint, jd: &Path, ev: &EvalSpec) -> Result<ClosedLoopRecord> {
    use a3rnn_loop::control::FixedPolicy;
    use a3rnn_loop::demo::{STEPS_PER_TICK, TICKS};
    use a3rnn_loop::eval::{evaluate, Episodes};
    let file = jd.join(EVAL_FILE);
    if let Some(v) = read_json::<serde_json::Value>(&file) {
        if let Some(r) = v.get("closed_loop").cloned() {
            if let Ok(r) = serde_json::from_value(r) {
                return Ok(r);
            }
        }
    }
    let blob = a3rnn_data::blob_writer::AlignedBlob::read(&jd.join(BLOB_NAME))?;
    let parsed = blob
        .parse()
        .map_err(|e| anyhow::anyhow!("after: eval: the job's blob is refused: {e}"))?;
    ckpt.ensure_blob_matches(&parsed, BLOB_NAME)?;
    let mut policy = FixedPolicy::new(&parsed)?;
    let episodes = Episodes {
        episodes: ev.episodes,
        held_out_episodes: ev.held_out_episodes,
        ticks: TICKS,
        repeat: STEPS_PER_TICK,
        seed: ev.seed,
        places: Vec::new(),
    };
    let grid = ev.grid_places()?;
    let mut plant = a3rnn_loop::plant::start().context("after: eval: starting the simulator")?;
    let report = evaluate(&mut policy, &ckpt.places, &mut plant, &episodes, |_| {});
    // The grid's episodes start from the same seed as `a3 eval --grid` (episode k: seed
    // + k), so a job's grid compares with any model's run there, reset for reset.
    let grid_report = match (&report, grid.is_empty()) {
        (Ok(_), false) => Some(evaluate(
            &mut policy,
            &ckpt.places,
            &mut plant,
            &Episodes {
                places: grid,
                ..episodes.clone()
            },
            |_| {},
        )),
        _ => None,
    };
    let closed = plant.close();
    let report = report.context("after: eval")?;
    let grid_report = grid_report.transpose().context("after: eval: the grid")?;
    closed.context("after: eval: closing the simulator")?;
    // The map is the grid's when there is one: the places people look at.
    let mapped = grid_report.as_ref().unwrap_or(&report);
    let cells = a3rnn_loop::map::cells(&mapped.per_episode);
    let lifted: usize = cells.iter().map(|c| c.successes).sum();
    let title = format!(
        "{} (fixed point){}: {lifted}/{} lifted",
        jd.file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned()),
        if grid_report.is_some() { ", grid" } else { "" },
        mapped.per_episode.len()
    );
    a3rnn_loop::map::write_png(&jd.join(MAP_FILE), &cells, &ckpt.places, &title)?;
    let mut r = ClosedLoopRecord::of(&report);
    if let Some(g) = &grid_report {
        r = r.with_grid(g);
    }
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "closed_loop": r,
        "report": report,
        "grid": grid_report,
    }))?;
    atomic_write_bytes(&file, text.as_bytes())?;
    Ok(r)
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Option<T> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}
