//! Table I over a sweep: every finished job's last checkpoint judged by
//! [`a3rnn_train::judge`] on demonstrations it was not trained on, the verdict kept in
//! `jobs/<id>/judge.json` (written atomically) for the report.
use crate::status::status;
use crate::sweep::Sweep;
use a3rnn_data::dataset::Dataset;
use a3rnn_train::api::TickView;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::judge::{
    judge, reach_end, teacher_forced_views, trace_of_views, JudgeRule, Verdict,
};
use a3rnn_train::model::A3Model;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// File name of a job's judged verdict.
pub const JUDGE_FILE: &str = "judge.json";
/// File name of a job's verdicts while it trained (`[judge]` in the spec).
pub const JUDGE_EPOCHS_FILE: &str = "judge_epochs.csv";
/// File name of a job's whole judged records while it trained, one JSON line per epoch.
pub const JUDGE_HISTORY_FILE: &str = "judge_epochs.jsonl";

/// Judge the checkpoint at `ckpt_path` on `demos` (named `data` in the record) by the
/// default rule.
pub fn judge_checkpoint(ckpt_path: &Path, demos: &Dataset, data: &Path) -> Result<JudgeRecord> {
    judge_checkpoint_by(ckpt_path, demos, data, JudgeRule::default())
}

fn judge_checkpoint_by(
    ckpt_path: &Path,
    demos: &Dataset,
    data: &Path,
    rule: JudgeRule,
) -> Result<JudgeRecord> {
    let ckpt = Checkpoint::load(ckpt_path)?;
    let (model, params) = A3Model::from_checkpoint(&ckpt)?;
    let views: Vec<Vec<TickView>> = demos
        .episodes
        .iter()
        .map(|e| teacher_forced_views(&model, &params, &ckpt.bounds, e))
        .collect();
    let traces: Vec<_> = views
        .iter()
        .zip(&demos.episodes)
        .map(|(v, e)| trace_of_views(v, e))
        .collect();
    let mut rec = JudgeRecord::of(&judge(&traces, rule), data, ckpt.epoch);
    rec.query_bu_cos = reach_query_bu_cos(&views, demos);
    rec.snapshot = demos
        .episodes
        .first()
        .zip(views.first())
        .map(|(e, v)| Snapshot::of(v, e));
    Ok(rec)
}

/// Fig. 3's measure: per head, the amalgamated query's mean cosine similarity to the BU
/// pseudo-queries over the reach-phase ticks of every episode (empty for a model without
/// BU pseudo-queries).
fn reach_query_bu_cos(views: &[Vec<TickView>], demos: &Dataset) -> Vec<f64> {
    let mut sum: Vec<f64> = Vec::new();
    let mut n = 0usize;
    for (v, e) in views.iter().zip(&demos.episodes) {
        for t in v.iter().take(reach_end(e)) {
            if sum.is_empty() {
                sum = vec![0.0; t.query_bu_cos.len()];
            }
            if t.query_bu_cos.len() == sum.len() && !sum.is_empty() {
                sum.iter_mut()
                    .zip(&t.query_bu_cos)
                    .for_each(|(s, &c)| *s += f64::from(c));
                n += 1;
            }
        }
    }
    sum.iter().map(|s| s / n.max(1) as f64).collect()
}

/// Fig. 4's picture at one judged epoch: where the attention points sit at a few ticks of
/// the first judged episode, beside the cube's ground-truth pixel.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Snapshot {
    /// Index of the episode in the judged demonstrations.
    pub episode: usize,
    /// The ticks shown: the start, mid-reach, the grasp, mid-lift.
    pub ticks: Vec<SnapshotTick>,
}

/// One tick of a [`Snapshot`].
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SnapshotTick {
    /// The tick.
    pub tick: usize,
    /// The cube's ground-truth pixel.
    pub cube_px: [f32; 2],
    /// TD points, `[0, 1]²` map coordinates (as the model reports them).
    pub td_points: Vec<[f32; 2]>,
    /// BU points, the same coordinates (none for A²RNN).
    pub bu_points: Vec<[f32; 2]>,
}

impl Snapshot {
    fn of(views: &[TickView], e: &a3rnn_data::dataset::Episode) -> Snapshot {
        let len = views.len().min(e.cube_px.len());
        let r = reach_end(e).min(len);
        let mut ticks = vec![0, r / 2, r.saturating_sub(1), r + (len - r) / 2];
        ticks.retain(|&t| t < len);
        ticks.dedup();
        Snapshot {
            episode: 0,
            ticks: ticks
                .into_iter()
                .map(|t| SnapshotTick {
                    tick: t,
                    cube_px: e.cube_px[t],
                    td_points: views[t].td_points.clone(),
                    bu_points: views[t].bu_points.clone(),
                })
                .collect(),
        }
    }
}

/// What `judge.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JudgeRecord {
    /// The demonstrations judged on, as given.
    pub data: String,
    /// The epoch of the checkpoint judged.
    pub epoch: u64,
    /// Whether the TD attention settled on the cube.
    pub settled: bool,
    /// Share of reach-phase ticks with a TD point within the radius.
    pub share_within: f64,
    /// Mean nearest-TD-point distance to the cube over the reach phase, px.
    pub mean_nearest_px: f64,
    /// The rule's radius, px.
    pub radius_px: f64,
    /// The rule's share.
    pub share: f64,
    /// `(R px, share within R)`.
    pub curve: Vec<(f64, f64)>,
    /// Per attention head, the mean cosine similarity of the amalgamated query to the BU
    /// pseudo-queries over the reach phase (Fig. 3; empty without BU pseudo-queries).
    #[serde(default)]
    pub query_bu_cos: Vec<f64>,
    /// Where the points sat at a few ticks of the first episode (Fig. 4).
    #[serde(default)]
    pub snapshot: Option<Snapshot>,
}

impl JudgeRecord {
    fn of(v: &Verdict, data: &Path, epoch: u64) -> JudgeRecord {
        JudgeRecord {
            data: data.display().to_string(),
            epoch,
            settled: v.settled,
            share_within: v.share_within,
            mean_nearest_px: v.mean_nearest_px,
            radius_px: v.rule.radius_px,
            share: v.rule.share,
            curve: v.curve.clone(),
            query_bu_cos: Vec::new(),
            snapshot: None,
        }
    }
}

/// A job's verdict, if it was judged.
pub fn read_judge(job_dir: &Path) -> Option<JudgeRecord> {
    let text = std::fs::read_to_string(job_dir.join(JUDGE_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

/// Judge every finished job of `sweep` on the demonstrations in `data` (a job already
/// judged at its final epoch on the same file is not judged again); the verdicts, in
/// job order, with the job's index.
pub fn judge_sweep(
    sweep: &Sweep,
    data: &Path,
    rule: JudgeRule,
    on_job: impl FnMut(usize, &JudgeRecord),
) -> Result<Vec<(usize, JudgeRecord)>> {
    let demos = Dataset::load_mcap(data)
        .with_context(|| format!("loading demonstrations {}", data.display()))?;
    judge_sweep_on(sweep, &demos, data, rule, on_job)
}

/// [`judge_sweep`] on demonstrations already loaded (`data` names them in the records).
pub fn judge_sweep_on(
    sweep: &Sweep,
    demos: &Dataset,
    data: &Path,
    rule: JudgeRule,
    mut on_job: impl FnMut(usize, &JudgeRecord),
) -> Result<Vec<(usize, JudgeRecord)>> {
    anyhow::ensure!(
        !demos.episodes.is_empty(),
        "{} holds no episodes",
        data.display()
    );
    let st = status(sweep);
    let mut out = Vec::new();
    for j in st.jobs.iter().filter(|j| j.result.is_some()) {
        let dir = sweep.job_dir(&sweep.jobs[j.index]);
        let ckpt_path = dir.join(a3rnn_train::trainer::CKPT_NAME);
        let ckpt = Checkpoint::load(&ckpt_path)?;
        if let Some(r) = read_judge(&dir) {
            if r.epoch == ckpt.epoch
                && r.data == data.display().to_string()
                && r.radius_px == rule.radius_px
                && r.share == rule.share
            {
                on_job(j.index, &r);
                out.push((j.index, r));
                continue;
            }
        }
        let rec = judge_checkpoint_by(&ckpt_path, demos, data, rule)?;
        a3rnn_data::fsutil::atomic_write_bytes(
            dir.join(JUDGE_FILE),
            serde_json::to_string_pretty(&rec)?.as_bytes(),
        )?;
        on_job(j.index, &rec);
        out.push((j.index, rec));
    }
    Ok(out)
}

/// The paper's Table I: the share of 12 seeds whose TD attention settled, per variant.
pub fn paper_table_i(variant: &str) -> Option<&'static str> {
    Some(match variant {
        "a3rnn" => "100 %",
        "a2rnn" => "66.7 %",
        "v1" => "8.3 %",
        "v2" => "66.7 %",
        "v3" => "91.6 %",
        "v4" => "100 % (2× the epochs)",
        _ => return None,
    })
}
