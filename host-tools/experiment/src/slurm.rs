//! The Slurm executor: one job-array script (`DIR/sweep.sbatch`), task K running
//! `a3 experiment job DIR --index $SLURM_ARRAY_TASK_ID`; submitted with
//! `sbatch --parsable`, followed with `squeue` (and `sacct` where accounting is
//! on), failed or lost tasks resubmitted up to a limit.
//!
//! The script is complete on its own: a user can copy the sweep folder to a
//! cluster this tool never sees and `sbatch DIR/sweep.sbatch` there (with the `a3`
//! path edited). What makes tasks safe to kill, requeue and resubmit is the job
//! runner, not Slurm: each task resumes from its checkpoint and a finished one
//! exits at once, so `--requeue` (preemption, node loss) and a resubmission of
//! the same index both continue where the task stood.
//!
//! Every Slurm command runs with a deadline ([`crate::proc::run`]); a missing
//! `sbatch`, a controller that does not answer and a rejected submission are
//! errors that say what to do next.
use crate::proc;
use crate::sweep::Sweep;
use anyhow::{bail, ensure, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::Duration;

/// How to run the sweep on Slurm.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// The `a3` binary the tasks run (an absolute path on the cluster's nodes).
    pub program: PathBuf,
    /// Tasks at once (`%K` of `--array`); `None` = all.
    pub parallel: Option<usize>,
    /// `--cpus-per-task`.
    pub cpus_per_task: usize,
    /// `--time` (Slurm's `[D-]HH:MM:SS` or minutes).
    pub time: String,
    /// `--mem` (e.g. `2G`).
    pub mem: String,
    /// `--partition`, passed through.
    pub partition: Option<String>,
    /// `--account`, passed through.
    pub account: Option<String>,
    /// Resubmissions of one task at most, after which it counts as failed.
    pub max_resubmits: u32,
    /// Time between two looks at the queue.
    pub poll: Duration,
    /// Deadline of each `sbatch`/`squeue`/`sacct` call.
    pub cmd_timeout: Duration,
    /// Follow the array to its end (false: submit and return).
    pub follow: bool,
    /// Draw a progress bar over jobs.
    pub progress: bool,
}

impl SlurmOptions {
    /// Defaults for `program`: 1 CPU, 4 h, 2 GiB, 3 resubmissions, a look every 10 s,
    /// 60 s per Slurm command.
    pub fn new(program: PathBuf) -> SlurmOptions {
        SlurmOptions {
            program,
            parallel: None,
            cpus_per_task: 1,
            time: "4:00:00".into(),
            mem: "2G".into(),
            partition: None,
            account: None,
            max_resubmits: 3,
            poll: Duration::from_secs(10),
            cmd_timeout: Duration::from_secs(60),
            follow: true,
            progress: false,
        }
    }

    /// Each value that goes into an `#SBATCH` line, checked, the flag named (a
    /// space or newline would break the line or inject another).
    pub fn check(&self) -> Result<()> {
        let ok = |flag: &str, v: &str, allowed: &dyn Fn(char) -> bool, what: &str| {
            ensure!(
                !v.is_empty() && v.len() <= 64 && v.chars().all(allowed),
                "{flag} `{v}`: {what}"
            );
            Ok(())
        };
        ok(
            "--time",
            &self.time,
            &|c| c.is_ascii_digit() || c == ':' || c == '-',
            "Slurm's MINUTES, HH:MM:SS or D-HH:MM:SS",
        )?;
        ok(
            "--mem",
            &self.mem,
            &|c| c.is_ascii_digit() || "KMGT".contains(c),
            "a size such as 2G or 500M",
        )?;
        ensure!(
            self.mem.starts_with(|c: char| c.is_ascii_digit()),
            "--mem `{}`: a size such as 2G or 500M",
            self.mem
        );
        let name = |c: char| c.is_ascii_alphanumeric() || "_-.,".contains(c);
        if let Some(p) = &self.partition {
            ok("--partition", p, &name, "letters, digits and _ - . ,")?;
        }
        if let Some(a) = &self.account {
            ok("--account", a, &name, "letters, digits and _ - . ,")?;
        }
        ensure!(
            (1..=256).contains(&self.cpus_per_task),
            "--cpus-per-task {}: must be in 1..=256 (a job trains on one thread)",
            self.cpus_per_task
        );
        ensure!(
            self.parallel != Some(0),
            "--jobs 0: at least one task at a time"
        );
        Ok(())
    }
}

/// `0-3,5,7-8`: Slurm's array list of `indices`.
pub fn array_list(indices: &BTreeSet<usize>) -> String {
    let mut parts = Vec::new();
    let mut it = indices.iter().copied().peekable();
    while let Some(a) = it.next() {
        let mut b = a;
        while it.peek() == Some(&(b + 1)) {
            b = it.next().unwrap_or(b);
        }
        parts.push(if a == b {
            a.to_string()
        } else {
            format!("{a}-{b}")
        });
    }
    parts.join(",")
}

fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The job-array script of `sweep`: every task of the grid, `%K` at once.
pub fn sbatch_script(sweep: &Sweep, opts: &SlurmOptions) -> Result<String> {
    opts.check()?;
    let dir = sweep.dir.to_string_lossy();
    ensure!(
        !dir.contains(char::is_whitespace),
        "--out {dir}: a sweep for Slurm needs a folder path without spaces (#SBATCH \
         --output cannot quote one)"
    );
    let n = sweep.jobs.len();
    let k = opts.parallel.unwrap_or(n).min(n).max(1);
    let mut s = String::new();
    s.push_str("#!/bin/bash\n");
    s.push_str(&format!(
        "# Generated by `a3 experiment run --executor slurm`: sweep `{}`, {n} jobs \
         (variants × seeds of {dir}/spec.toml).\n",
        sweep.spec.name
    ));
    s.push_str(
        "# Task K trains job K of sweep.json in jobs/<id>/, resuming from its checkpoint; a \
         finished job\n# exits at once, so requeueing or resubmitting a task is always safe. \
         Submit by hand:\n",
    );
    s.push_str(&format!("#   sbatch {dir}/sweep.sbatch\n"));
    s.push_str(&format!("#SBATCH --job-name=a3-{}\n", sweep.spec.name));
    s.push_str(&format!("#SBATCH --array=0-{}%{k}\n", n - 1));
    s.push_str(&format!("#SBATCH --cpus-per-task={}\n", opts.cpus_per_task));
    s.push_str(&format!("#SBATCH --time={}\n", opts.time));
    s.push_str(&format!("#SBATCH --mem={}\n", opts.mem));
    s.push_str("#SBATCH --requeue\n");
    // A requeued task appends to its output instead of truncating it.
    s.push_str("#SBATCH --open-mode=append\n");
    s.push_str(&format!(
        "#SBATCH --output={dir}/tasks/%a/slurm-%A_%a.out\n"
    ));
    if let Some(p) = &opts.partition {
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(a) = &opts.account {
        s.push_str(&format!("#SBATCH --account={a}\n"));
    }
    s.push_str("set -eu\n");
    s.push_str(&format!(
        "exec {} experiment job {} --index \"$SLURM_ARRAY_TASK_ID\"\n",
        sh_quote(&opts.program.to_string_lossy()),
        sh_quote(&dir)
    ));
    Ok(s)
}

/// `slurm.json`: every submission of the sweep.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct SlurmLog {
    /// In order.
    pub submissions: Vec<Submission>,
}

/// One `sbatch`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Submission {
    /// Slurm's job id of the array.
    pub job_id: String,
    /// The indices it ran.
    pub indices: Vec<usize>,
    /// When, seconds since the Unix epoch.
    pub unix: u64,
}

fn controller_down(stderr: &str) -> bool {
    [
        "Unable to contact slurm controller",
        "Connection refused",
        "Socket timed out",
        "Zero Bytes were transmitted",
        "Communication connection failure",
    ]
    .iter()
    .any(|m| stderr.contains(m))
}

/// Run a Slurm client command with the deadline, turning a timeout or a
/// controller that does not answer into one message that says what to check.
fn slurm_cmd(program: &str, args: &[String], opts: &SlurmOptions) -> Result<proc::Output> {
    let out = proc::run(program, args, opts.cmd_timeout).map_err(|e| {
        e.context(format!(
            "{program} did not answer: is the Slurm controller up? (`scontrol ping`; here \
             `scripts/slurm-local.sh start`)"
        ))
    })?;
    if !out.ok() && controller_down(&out.stderr) {
        bail!(
            "the Slurm controller does not answer ({program}: {}): start it (here \
             `scripts/slurm-local.sh start`) or check `scontrol ping`; the sweep's jobs are \
             untouched and resume when run again",
            out.stderr.trim()
        );
    }
    Ok(out)
}

/// Fail with what to do when `sbatch` is not on `PATH`.
fn require_sbatch(sweep: &Sweep) -> Result<()> {
    if proc::which("sbatch").is_none() {
        bail!(
            "sbatch is not on PATH: --executor slurm needs Slurm's client commands (Debian: \
             slurm-client; on a cluster, run this on a login node). The job-array script is \
             written: submit it by hand with `sbatch {}`, or run with --executor local",
            sweep.dir.join("sweep.sbatch").display()
        );
    }
    Ok(())
}

/// Submit the tasks `indices` of the script; returns Slurm's job id.
pub fn submit(sweep: &Sweep, opts: &SlurmOptions, indices: &BTreeSet<usize>) -> Result<String> {
    let script = sweep.dir.join("sweep.sbatch");
    require_sbatch(sweep)?;
    let k = opts.parallel.unwrap_or(indices.len()).max(1);
    let args = vec![
        "--parsable".to_string(),
        format!("--array={}%{k}", array_list(indices)),
        script.to_string_lossy().into_owned(),
    ];
    let out = slurm_cmd("sbatch", &args, opts)?;
    if !out.ok() {
        bail!(
            "sbatch refused the submission of {}: {}\ncheck --partition, --account, --time and \
             --mem against the cluster's limits (`sinfo`, `sacctmgr show assoc`)",
            script.display(),
            out.stderr.trim()
        );
    }
    // `--parsable` prints `jobid` or `jobid;cluster`.
    let id = out
        .stdout
        .trim()
        .split(';')
        .next()
        .unwrap_or_default()
        .to_string();
    ensure!(
        !id.is_empty() && id.chars().all(|c| c.is_ascii_digit()),
        "sbatch --parsable printed `{}`, not a job id",
        out.stdout.trim()
    );
    let path = sweep.dir.join("slurm.json");
    let mut log = read_log(sweep);
    log.submissions.push(Submission {
        job_id: id.clone(),
        indices: indices.iter().copied().collect(),
        unix: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
    });
    a3rnn_data::fsutil::atomic_write_bytes(&path, serde_json::to_string_pretty(&log)?.as_bytes())?;
    Ok(id)
}

/// `DIR/slurm.json` (empty when there is none).
pub fn read_log(sweep: &Sweep) -> SlurmLog {
    std::fs::read_to_string(sweep.dir.join("slurm.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default()
}

/// `123_4|RUNNING` lines → index → state, for lines of `job_id`.
fn parse_states(text: &str, job_id: &str) -> BTreeMap<usize, String> {
    let mut m = BTreeMap::new();
    for line in text.lines() {
        let mut f = line.trim().split('|');
        let (Some(jid), Some(state)) = (f.next(), f.next()) else {
            continue;
        };
        let Some((j, idx)) = jid.split_once('_') else {
            continue;
        };
        if j != job_id {
            continue;
        }
        let state = state
            .split_whitespace()
            .next()
            .unwrap_or_default()
            .to_string();
        if let Ok(i) = idx.parse::<usize>() {
            m.insert(i, state);
        } else if let Some(r) = idx.strip_prefix('[') {
            // A pending range, `[5-7%2]`: every index in it.
            let r = r.trim_end_matches(']');
            let r = r.split('%').next().unwrap_or_default();
            for part in r.split(',') {
                let (a, b) = part.split_once('-').unwrap_or((part, part));
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    for i in a..=b.min(a + 100_000) {
                        m.insert(i, state.clone());
                    }
                }
            }
        }
    }
    m
}

/// The tasks of `job_id` still in the queue (pending, running, requeued).
fn queued(job_id: &str, opts: &SlurmOptions) -> Result<BTreeMap<usize, String>> {
    let args = vec![
        "-h".into(),
        "-r".into(),
        "-j".into(),
        job_id.into(),
        "-o".into(),
        "%i|%T".into(),
    ];
    let out = slurm_cmd("squeue", &args, opts)?;
    if !out.ok() {
        // A finished job leaves the controller's memory: squeue then refuses its id.
        if out.stderr.contains("Invalid job id") {
            return Ok(BTreeMap::new());
        }
        bail!("squeue -j {job_id} failed: {}", out.stderr.trim());
    }
    Ok(parse_states(&out.stdout, job_id))
}

/// Final states from accounting, where the cluster keeps it (informational: a
/// cluster without accounting still works, judged by `result.json`).
fn accounted(job_id: &str, opts: &SlurmOptions) -> BTreeMap<usize, String> {
    if proc::which("sacct").is_none() {
        return BTreeMap::new();
    }
    let args = vec![
        "-n".into(),
        "-P".into(),
        "-X".into(),
        "-j".into(),
        job_id.into(),
        "-o".into(),
        "JobID,State".into(),
    ];
    match slurm_cmd("sacct", &args, opts) {
        Ok(out) if out.ok() => parse_states(&out.stdout, job_id),
        _ => BTreeMap::new(),
    }
}

/// What a Slurm run did.
#[derive(Clone, Debug, Default)]
pub struct SlurmSummary {
    /// Every `sbatch` job id, in order.
    pub job_ids: Vec<String>,
    /// Tasks resubmitted: (index, how the earlier one ended).
    pub resubmitted: Vec<(usize, String)>,
    /// Jobs done at the end.
    pub done: usize,
    /// Submitted and not followed (`follow` off).
    pub submitted_only: bool,
}

/// Write `DIR/sweep.sbatch`, submit every job that is not done, follow the array,
/// resubmit tasks that left the queue without a result (up to `max_resubmits`
/// each), and return when every job is done or out of tries.
pub fn run_slurm(sweep: &Sweep, opts: &SlurmOptions) -> Result<SlurmSummary> {
    let script = sbatch_script(sweep, opts)?;
    a3rnn_data::fsutil::atomic_write_bytes(sweep.dir.join("sweep.sbatch"), script.as_bytes())?;
    let done = |k: usize| sweep.job_dir(&sweep.jobs[k]).join("result.json").exists();
    let todo: BTreeSet<usize> = (0..sweep.jobs.len()).filter(|&k| !done(k)).collect();
    let mut summary = SlurmSummary::default();
    if todo.is_empty() {
        summary.done = sweep.jobs.len();
        return Ok(summary);
    }
    require_sbatch(sweep)?;
    // Tasks of earlier submissions still in the queue (a `run` stopped while
    // following, or `--no-follow`) are followed, not submitted twice: two processes
    // would train the same job folder.
    let mut live: Vec<(String, BTreeSet<usize>)> = Vec::new();
    for sub in read_log(sweep).submissions {
        let q = queued(&sub.job_id, opts)?;
        let idx: BTreeSet<usize> = sub
            .indices
            .iter()
            .copied()
            .filter(|k| q.contains_key(k) && todo.contains(k))
            .collect();
        if !idx.is_empty() {
            live.push((sub.job_id.clone(), idx));
        }
    }
    let queued_before: BTreeSet<usize> = live.iter().flat_map(|(_, i)| i.iter().copied()).collect();
    let fresh: BTreeSet<usize> = todo.difference(&queued_before).copied().collect();
    if !fresh.is_empty() {
        let id = submit(sweep, opts, &fresh)?;
        summary.job_ids.push(id.clone());
        live.push((id, fresh));
    }
    if !opts.follow {
        summary.submitted_only = true;
        return Ok(summary);
    }
    let bar = indicatif::ProgressBar::new(sweep.jobs.len() as u64);
    if !opts.progress {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut resubmits: BTreeMap<usize, u32> = BTreeMap::new();
    let mut gave_up: BTreeMap<usize, String> = BTreeMap::new();
    loop {
        let mut in_queue = BTreeSet::new();
        let mut lost = BTreeMap::new();
        for (jid, idx) in &live {
            let q = queued(jid, opts)?;
            let left: Vec<usize> = idx
                .iter()
                .copied()
                .filter(|k| !q.contains_key(k) && !done(*k))
                .collect();
            in_queue.extend(q.keys().copied().filter(|k| idx.contains(k)));
            if !left.is_empty() {
                let acct = accounted(jid, opts);
                for k in left {
                    let how = acct
                        .get(&k)
                        .cloned()
                        .unwrap_or_else(|| "ended without a result".into());
                    lost.insert(k, format!("task {jid}_{k}: {how}"));
                }
            }
        }
        // Anything that left the queue is either done or lost; stop following it.
        live.retain_mut(|(_, idx)| {
            idx.retain(|k| in_queue.contains(k));
            !idx.is_empty()
        });
        let n_done = (0..sweep.jobs.len()).filter(|&k| done(k)).count();
        bar.set_position(n_done as u64);
        let mut again = BTreeSet::new();
        for (k, how) in lost {
            let n = resubmits.entry(k).or_insert(0);
            if *n < opts.max_resubmits {
                *n += 1;
                // On stderr with or without the bar (a hidden bar drops its println).
                bar.suspend(|| eprintln!("{how}; resubmitting ({n} of {})", opts.max_resubmits));
                summary.resubmitted.push((k, how));
                again.insert(k);
            } else {
                gave_up.insert(k, how);
            }
        }
        if !again.is_empty() {
            let id = submit(sweep, opts, &again)?;
            summary.job_ids.push(id.clone());
            live.push((id, again));
        }
        if live.is_empty() {
            summary.done = n_done;
            break;
        }
        std::thread::sleep(opts.poll);
    }
    bar.finish_and_clear();
    if !gave_up.is_empty() {
        let lines: Vec<String> = gave_up
            .iter()
            .map(|(k, how)| {
                format!(
                    "{} (index {k}): {how}; see {}/",
                    sweep.jobs[*k].id,
                    sweep.job_dir(&sweep.jobs[*k]).display()
                )
            })
            .collect();
        bail!(
            "{} jobs failed {} resubmissions each:\n  {}\nrun again to resume them from their \
             checkpoints",
            gave_up.len(),
            opts.max_resubmits,
            lines.join("\n  ")
        );
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_lists_compress_runs() {
        let s: BTreeSet<usize> = [0, 1, 2, 3, 5, 7, 8].into_iter().collect();
        assert_eq!(array_list(&s), "0-3,5,7-8");
        assert_eq!(array_list(&[4].into_iter().collect()), "4");
    }

    #[test]
    fn queue_lines_parse_into_index_states() {
        let m = parse_states(
            "12_0|RUNNING\n12_[2-4%2]|PENDING\n13_1|RUNNING\n12_5|CANCELLED by 0\n",
            "12",
        );
        let want: BTreeMap<usize, String> = [
            (0, "RUNNING"),
            (2, "PENDING"),
            (3, "PENDING"),
            (4, "PENDING"),
            (5, "CANCELLED"),
        ]
        .into_iter()
        .map(|(k, v)| (k, v.to_string()))
        .collect();
        assert_eq!(m, want);
    }

    #[test]
    fn sbatch_values_are_refused_by_flag() {
        let base = SlurmOptions::new("/bin/a3".into());
        let cases: Vec<(SlurmOptions, &str)> = vec![
            (
                SlurmOptions {
                    time: "1 h".into(),
                    ..base.clone()
                },
                "--time `1 h`",
            ),
            (
                SlurmOptions {
                    mem: "lots".into(),
                    ..base.clone()
                },
                "--mem `lots`",
            ),
            (
                SlurmOptions {
                    mem: "G".into(),
                    ..base.clone()
                },
                "--mem `G`",
            ),
            (
                SlurmOptions {
                    partition: Some("a\n#SBATCH --x".into()),
                    ..base.clone()
                },
                "--partition",
            ),
            (
                SlurmOptions {
                    account: Some("".into()),
                    ..base.clone()
                },
                "--account",
            ),
            (
                SlurmOptions {
                    cpus_per_task: 0,
                    ..base.clone()
                },
                "--cpus-per-task 0",
            ),
        ];
        for (o, want) in cases {
            let err = o.check().unwrap_err().to_string();
            assert!(err.contains(want), "{want}: {err}");
        }
        base.check().unwrap();
    }
}
