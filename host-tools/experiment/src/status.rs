//! The state of every job, read from the sweep folder's files alone.
use crate::job::{read_attempt, read_error, read_result, JobResult};
use crate::sweep::Sweep;
use serde::Serialize;
use std::path::Path;

/// Where a job stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    /// `result.json` exists.
    Done,
    /// An attempt is under way: its process lives on this host, or it runs on
    /// another host (a Slurm node) and has not finished or failed.
    Running,
    /// The last attempt ended without a result: an error (`error.json`), or its
    /// process is gone (killed). The next `run` resumes it from its checkpoint.
    Failed,
    /// Never started.
    Pending,
}

impl State {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            State::Done => "done",
            State::Running => "running",
            State::Failed => "failed",
            State::Pending => "pending",
        }
    }
}

/// One job's line of `status`.
#[derive(Clone, Debug, Serialize)]
pub struct JobStatus {
    /// Grid index.
    pub index: usize,
    /// Job id.
    pub id: String,
    /// Variant name.
    pub variant: String,
    /// Seed.
    pub seed: u64,
    /// State.
    pub state: State,
    /// Epochs in its `losses.csv` (what a resume keeps is up to the last checkpoint).
    pub epochs_done: u64,
    /// Epochs it trains in all.
    pub epochs: u64,
    /// Attempts started.
    pub attempts: u32,
    /// The last attempt's error, if it failed with one.
    pub error: Option<String>,
    /// The result, when done.
    #[serde(skip)]
    pub result: Option<JobResult>,
}

/// The whole sweep's status.
#[derive(Clone, Debug, Serialize)]
pub struct SweepStatus {
    /// Jobs by state: done, running, failed, pending.
    pub counts: Counts,
    /// Every job, by index.
    pub jobs: Vec<JobStatus>,
}

/// Jobs per state.
#[derive(Clone, Copy, Debug, Default, Serialize)]
#[allow(missing_docs)]
pub struct Counts {
    pub done: usize,
    pub running: usize,
    pub failed: usize,
    pub pending: usize,
}

/// Whether process `pid` lives on this host and is an `a3` process (a reused pid
/// of another program is not the job).
fn alive(pid: u32) -> bool {
    let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
        return false;
    };
    String::from_utf8_lossy(&cmd).contains("experiment")
}

/// Epochs logged in a job's `losses.csv` (its data lines).
fn epochs_logged(job_dir: &Path) -> u64 {
    std::fs::read_to_string(job_dir.join("losses.csv"))
        .map(|t| t.lines().skip(1).filter(|l| !l.is_empty()).count() as u64)
        .unwrap_or(0)
}

/// The status of every job of `sweep`.
pub fn status(sweep: &Sweep) -> SweepStatus {
    let host = crate::job::host_name();
    let mut counts = Counts::default();
    let jobs = sweep
        .jobs
        .iter()
        .map(|j| {
            let jd = sweep.job_dir(j);
            let result = read_result(&jd);
            let attempt = read_attempt(&jd);
            let error = read_error(&jd);
            let state = match (&result, &attempt) {
                (Some(_), _) => State::Done,
                (None, None) => State::Pending,
                (None, Some(a)) => {
                    if error.as_ref().is_some_and(|e| e.attempt == a.attempt) {
                        State::Failed
                    } else if a.host == host {
                        if alive(a.pid) {
                            State::Running
                        } else {
                            State::Failed
                        }
                    } else {
                        State::Running
                    }
                }
            };
            match state {
                State::Done => counts.done += 1,
                State::Running => counts.running += 1,
                State::Failed => counts.failed += 1,
                State::Pending => counts.pending += 1,
            }
            JobStatus {
                index: j.index,
                id: j.id.clone(),
                variant: j.variant.name().into(),
                seed: j.seed,
                state,
                epochs_done: result
                    .as_ref()
                    .map_or_else(|| epochs_logged(&jd), |r| r.epochs),
                epochs: sweep.spec.epochs,
                attempts: attempt.map_or(0, |a| a.attempt),
                error: error.map(|e| e.message),
                result,
            }
        })
        .collect();
    SweepStatus { counts, jobs }
}
