//! Table I over a sweep: every finished job's last checkpoint judged by
//! [`a3rnn_train::judge`] on demonstrations it was not trained on, the verdict kept in
//! `jobs/<id>/judge.json` (written atomically) for the report.
use crate::status::status;
use crate::sweep::Sweep;
use a3rnn_data::dataset::Dataset;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::judge::{judge, teacher_forced_trace, JudgeRule, Verdict};
use a3rnn_train::model::A3Model;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// File name of a job's judged verdict.
pub const JUDGE_FILE: &str = "judge.json";
/// File name of a job's verdicts while it trained (`[judge]` in the spec).
pub const JUDGE_EPOCHS_FILE: &str = "judge_epochs.csv";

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
    let traces: Vec<_> = demos
        .episodes
        .iter()
        .map(|e| teacher_forced_trace(&model, &params, &ckpt.bounds, e))
        .collect();
    Ok(JudgeRecord::of(&judge(&traces, rule), data, ckpt.epoch))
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
