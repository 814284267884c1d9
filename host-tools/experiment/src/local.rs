//! The local executor: up to N jobs at once on this machine, each its own process
//! (`PROGRAM experiment job DIR --index K`), so one job's crash or kill leaves the
//! others running and its folder resumable.
use crate::status::{status, State};
use crate::sweep::Sweep;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// How to run the sweep here.
#[derive(Clone, Debug)]
pub struct LocalOptions {
    /// Jobs at once.
    pub jobs: usize,
    /// The `a3` binary the children run.
    pub program: PathBuf,
    /// Draw a progress bar over jobs on stderr.
    pub progress: bool,
}

/// What a local run did.
#[derive(Clone, Debug, Default)]
pub struct LocalSummary {
    /// Jobs already done before this run.
    pub skipped: usize,
    /// Jobs this run finished.
    pub finished: usize,
    /// Jobs whose process failed: (index, id, exit description).
    pub failed: Vec<(usize, String, String)>,
}

/// Run every job of `sweep` that is not done, `opts.jobs` at a time. Returns an
/// error naming the failed jobs (their `job.log`) after the others finished.
pub fn run_local(sweep: &Sweep, opts: &LocalOptions) -> Result<LocalSummary> {
    let st = status(sweep);
    let mut queue: std::collections::VecDeque<usize> = st
        .jobs
        .iter()
        .filter(|j| j.state != State::Done)
        .map(|j| j.index)
        .collect();
    if let Some(j) = st.jobs.iter().find(|j| j.state == State::Running) {
        bail!(
            "job {} is running already (pid in {}): another `a3 experiment run` is working on \
             this sweep; wait for it or stop it first",
            j.id,
            sweep
                .job_dir(&sweep.jobs[j.index])
                .join("attempt.json")
                .display()
        );
    }
    let mut summary = LocalSummary {
        skipped: st.counts.done,
        ..Default::default()
    };
    let bar = ProgressBar::new(sweep.jobs.len() as u64);
    if !opts.progress {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{bar:24} {pos}/{len} jobs {elapsed_precise}<{eta} {msg}")
            .context("progress template")?,
    );
    bar.set_position(st.counts.done as u64);
    let mut running: Vec<(usize, Child)> = Vec::new();
    let jobs = opts.jobs.max(1);
    while !queue.is_empty() || !running.is_empty() {
        while running.len() < jobs {
            let Some(k) = queue.pop_front() else { break };
            running.push((k, spawn(sweep, opts, k)?));
        }
        let ids: Vec<&str> = running
            .iter()
            .map(|(k, _)| sweep.jobs[*k].id.as_str())
            .collect();
        bar.set_message(ids.join(" "));
        std::thread::sleep(Duration::from_millis(100));
        let mut i = 0;
        while i < running.len() {
            match running[i].1.try_wait()? {
                None => i += 1,
                Some(s) => {
                    let (k, _) = running.remove(i);
                    bar.inc(1);
                    if s.success() {
                        summary.finished += 1;
                    } else {
                        let how = match s.code() {
                            Some(c) => format!("exit status {c}"),
                            None => "killed by a signal".into(),
                        };
                        bar.suspend(|| eprintln!("job {} failed: {how}", sweep.jobs[k].id));
                        summary.failed.push((k, sweep.jobs[k].id.clone(), how));
                    }
                }
            }
        }
    }
    bar.finish_and_clear();
    if !summary.failed.is_empty() {
        let lines: Vec<String> = summary
            .failed
            .iter()
            .map(|(k, id, how)| {
                format!(
                    "{id} (index {k}): {how}; see {}",
                    sweep.job_dir(&sweep.jobs[*k]).join("job.log").display()
                )
            })
            .collect();
        bail!(
            "{} of {} jobs failed:\n  {}\nthe others are done; run the same command again to \
             resume the failed ones from their checkpoints",
            summary.failed.len(),
            sweep.jobs.len(),
            lines.join("\n  ")
        );
    }
    Ok(summary)
}

fn spawn(sweep: &Sweep, opts: &LocalOptions, k: usize) -> Result<Child> {
    let jd = sweep.job_dir(&sweep.jobs[k]);
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(jd.join("job.log"))
        .with_context(|| format!("opening {}", jd.join("job.log").display()))?;
    Command::new(&opts.program)
        .arg("experiment")
        .arg("job")
        .arg(&sweep.dir)
        .arg("--index")
        .arg(k.to_string())
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {} for job {k}", opts.program.display()))
}
