//! `a3 experiment`: sweeps of trainings (`a3rnn-experiment`): `run`, `job`,
//! `status`, `report`. Arguments and printing only.
use a3rnn_experiment::job::{run_job, Outcome};
use a3rnn_experiment::local::{run_local, LocalOptions};
use a3rnn_experiment::report::{cost, write_report};
use a3rnn_experiment::slurm::{run_slurm, SlurmOptions};
use a3rnn_experiment::status::status;
use a3rnn_experiment::sweep::Sweep;
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `a3 experiment`.
#[derive(clap::Args, Debug, Clone)]
pub struct ExperimentArgs {
    /// What to do with the sweep.
    #[command(subcommand)]
    pub command: ExperimentCommand,
}

/// The subcommands of `a3 experiment`.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum ExperimentCommand {
    /// Start or continue a sweep: one job per variant × seed of SPEC, in `DIR/jobs/<id>/`.
    Run(RunArgs),
    /// Run one job of a sweep (what the executors start; a Slurm array task runs it
    /// with --index $SLURM_ARRAY_TASK_ID). Resumes from the job's checkpoint; a done
    /// job exits at once.
    Job(JobArgs),
    /// Print each job's state: done, running, failed or pending.
    Status(StatusArgs),
    /// Write DIR/report.md: results over variants × seeds, cost, loss curves, Table I.
    Report(ReportArgs),
    /// Judge every finished job's attention (Table I's rule, `a3 judge`) on
    /// demonstrations the models were not trained on; kept in `jobs/<id>/judge.json`.
    Judge(JudgeSweepArgs),
}

/// Arguments of `a3 experiment judge`.
#[derive(clap::Args, Debug, Clone)]
pub struct JudgeSweepArgs {
    /// The sweep folder.
    pub dir: PathBuf,
    /// Demonstrations to judge on (e.g. `a3 collect --seed 2`), not the training set.
    #[arg(long)]
    pub data: PathBuf,
}

/// Which executor runs the jobs.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Executor {
    /// Child processes on this machine, --jobs at once.
    Local,
    /// A Slurm job array (DIR/sweep.sbatch), submitted with sbatch and followed.
    Slurm,
}

/// Arguments of `a3 experiment run`.
#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "\
The spec (TOML; README \"Sweeps\" has every key):
  name = \"look\"
  variants = [\"a3rnn\", \"a2rnn\"]
  seeds = [0, 1, 2, 3]
  epochs = 300
  batch = 1
  ckpt_every = 10
  [data]
  demos = \"runs/demos.mcap\"        # or: synthetic = { episodes = 4, ticks = 10, seed = 1 }
  [recipe]                          # a3 train's flags, - as _
  blind_ticks = 40
  blind_frames = true

Running the same command again continues the sweep: done jobs are skipped, the others
resume from their checkpoints. Another spec into the same --out is refused.

Examples:
  a3 experiment run sweep.toml --out runs/sweep --jobs 2
  a3 experiment run sweep.toml --out /shared/sweep --executor slurm --jobs 8 --time 1:00:00 --partition cpu
  a3 experiment status runs/sweep")]
pub struct RunArgs {
    /// The sweep spec (TOML).
    pub spec: PathBuf,
    /// Sweep folder (created): spec.toml, sweep.json, `jobs/<id>/`, sweep.sbatch.
    #[arg(long)]
    pub out: PathBuf,
    /// Where the jobs run.
    #[arg(long, value_enum, default_value = "local")]
    pub executor: Executor,
    /// Jobs at once: local, child processes (default: one per core); slurm, the
    /// array's %K (default: all).
    #[arg(long, value_parser = crate::limits::jobs)]
    pub jobs: Option<usize>,
    /// Slurm: --cpus-per-task of each task (a job trains on one thread).
    #[arg(long, default_value_t = 1, value_parser = crate::limits::threads)]
    pub cpus_per_task: usize,
    /// Slurm: --time of each task (MINUTES, HH:MM:SS or D-HH:MM:SS).
    #[arg(long, default_value = "4:00:00")]
    pub time: String,
    /// Slurm: --mem of each task.
    #[arg(long, default_value = "2G")]
    pub mem: String,
    /// Slurm: --partition, passed through.
    #[arg(long)]
    pub partition: Option<String>,
    /// Slurm: --account, passed through.
    #[arg(long)]
    pub account: Option<String>,
    /// Slurm: resubmit a task that ended without a result at most this often.
    #[arg(long, default_value_t = 3, value_parser = crate::limits::resubmits)]
    pub max_resubmits: u32,
    /// Slurm: seconds between two looks at the queue.
    #[arg(long, default_value_t = 10.0, value_parser = crate::limits::poll_seconds)]
    pub poll: f64,
    /// Slurm: seconds each sbatch/squeue/sacct call may take before it is killed
    /// and the run fails with a message (a controller that is down makes them hang).
    #[arg(long, default_value_t = 60.0, value_parser = crate::limits::poll_seconds)]
    pub slurm_timeout: f64,
    /// Slurm: submit and return without following the array (see `status`).
    #[arg(long)]
    pub no_follow: bool,
    /// The a3 binary the jobs run (default: this one). On a cluster, a path every node sees.
    #[arg(long)]
    pub a3: Option<PathBuf>,
    /// No progress bar; one JSON summary line on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `a3 experiment job`.
#[derive(clap::Args, Debug, Clone)]
pub struct JobArgs {
    /// The sweep folder.
    pub dir: PathBuf,
    /// The job's index in the grid (variants outer, seeds inner; `status` lists them).
    #[arg(long)]
    pub index: usize,
}

/// Arguments of `a3 experiment status`.
#[derive(clap::Args, Debug, Clone)]
pub struct StatusArgs {
    /// The sweep folder.
    pub dir: PathBuf,
    /// Print JSON: {"counts": {...}, "jobs": [{index, id, variant, seed, state, epochs_done, epochs, attempts, error}]}.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `a3 experiment report`.
#[derive(clap::Args, Debug, Clone)]
pub struct ReportArgs {
    /// The sweep folder.
    pub dir: PathBuf,
}

fn this_binary(given: &Option<PathBuf>) -> Result<PathBuf> {
    match given {
        Some(p) => p
            .canonicalize()
            .with_context(|| format!("--a3 {}", p.display())),
        None => std::env::current_exe().context("finding this a3 binary"),
    }
}

/// `a3 experiment …`.
pub fn run(args: &ExperimentArgs) -> Result<()> {
    match &args.command {
        ExperimentCommand::Run(a) => run_sweep(a),
        ExperimentCommand::Job(a) => match run_job(&a.dir, a.index)? {
            Outcome::AlreadyDone(r) => {
                eprintln!("job {} is done already (result.json); nothing ran", r.id);
                Ok(())
            }
            Outcome::Trained(r) => {
                eprintln!(
                    "job {} done: {} epochs, total {:.4e}, body {:.4e}, TD {:.2} px; {:.1} s wall, \
                     {:.1} core-s (attempt {})",
                    r.id,
                    r.epochs,
                    r.loss.total,
                    r.loss.body,
                    r.attn.td_px_dist,
                    r.wall_seconds,
                    r.core_seconds,
                    r.attempts
                );
                Ok(())
            }
        },
        ExperimentCommand::Status(a) => {
            let sweep = Sweep::open(&a.dir)?;
            let st = status(&sweep);
            if a.json {
                println!("{}", serde_json::to_string(&st)?);
                return Ok(());
            }
            for j in &st.jobs {
                let err = j
                    .error
                    .as_deref()
                    .map(|e| format!("  {}", e.lines().next().unwrap_or_default()))
                    .unwrap_or_default();
                println!(
                    "{:>4}  {:<24} {:<8} epochs {}/{}{}",
                    j.index,
                    j.id,
                    j.state.name(),
                    j.epochs_done,
                    j.epochs,
                    err
                );
            }
            let c = cost(&st);
            println!(
                "{} done, {} running, {} failed, {} pending; {:.4} core-hours spent{}",
                st.counts.done,
                st.counts.running,
                st.counts.failed,
                st.counts.pending,
                c.spent_core_hours,
                c.pending_core_hours
                    .map_or(String::new(), |h| format!(", ~{h:.4} pending"))
            );
            Ok(())
        }
        ExperimentCommand::Judge(a) => {
            let sweep = Sweep::open(&a.dir)?;
            let rule = a3rnn_train::judge::JudgeRule::default();
            let v = a3rnn_experiment::judge::judge_sweep(&sweep, &a.data, rule, |k, r| {
                let j = &sweep.jobs[k];
                println!(
                    "{}: epoch {}: {} ({:.1} % of reach ticks within {} px, nearest TD {:.1} px)",
                    j.id,
                    r.epoch,
                    if r.settled { "settled" } else { "not settled" },
                    100.0 * r.share_within,
                    r.radius_px,
                    r.mean_nearest_px
                );
            })?;
            println!(
                "{} of {} finished jobs settled",
                v.iter().filter(|(_, r)| r.settled).count(),
                v.len()
            );
            Ok(())
        }
        ExperimentCommand::Report(a) => {
            let sweep = Sweep::open(&a.dir)?;
            write_report(&sweep)?;
            println!("{}", sweep.dir.join("report.md").display());
            Ok(())
        }
    }
}

fn run_sweep(a: &RunArgs) -> Result<()> {
    let program = this_binary(&a.a3)?;
    let mut slurm = SlurmOptions::new(program.clone());
    slurm.parallel = a.jobs;
    slurm.cpus_per_task = a.cpus_per_task;
    slurm.time = a.time.clone();
    slurm.mem = a.mem.clone();
    slurm.partition = a.partition.clone();
    slurm.account = a.account.clone();
    slurm.max_resubmits = a.max_resubmits;
    slurm.poll = Duration::from_secs_f64(a.poll);
    slurm.cmd_timeout = Duration::from_secs_f64(a.slurm_timeout);
    slurm.follow = !a.no_follow;
    slurm.progress = !a.json;
    if a.executor == Executor::Slurm {
        // Before the folder is made: a bad flag writes nothing.
        slurm.check()?;
    }
    let sweep = Sweep::create(&a.spec, &a.out)?;
    match a.executor {
        Executor::Local => {
            let opts = LocalOptions {
                jobs: a
                    .jobs
                    .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
                program,
                progress: !a.json,
            };
            let s = run_local(&sweep, &opts)?;
            if a.json {
                println!(
                    "{}",
                    serde_json::json!({"jobs": sweep.jobs.len(), "skipped": s.skipped, "finished": s.finished})
                );
            } else {
                println!(
                    "{} jobs done ({} this run, {} done before) in {}",
                    s.skipped + s.finished,
                    s.finished,
                    s.skipped,
                    sweep.dir.display()
                );
            }
        }
        Executor::Slurm => {
            let s = run_slurm(&sweep, &slurm)?;
            if a.json {
                let resub: Vec<usize> = s.resubmitted.iter().map(|r| r.0).collect();
                println!(
                    "{}",
                    serde_json::json!({"jobs": sweep.jobs.len(), "done": s.done, "slurm_jobs": s.job_ids, "resubmitted": resub, "followed": !s.submitted_only})
                );
            } else if s.submitted_only {
                println!(
                    "submitted as Slurm job {} ({}); follow with `a3 experiment status {}`",
                    s.job_ids.join(", "),
                    sweep.dir.join("sweep.sbatch").display(),
                    sweep.dir.display()
                );
            } else {
                println!(
                    "{} jobs done in {} (Slurm jobs {}; {} tasks resubmitted)",
                    s.done,
                    sweep.dir.display(),
                    if s.job_ids.is_empty() {
                        "none: all were done".to_string()
                    } else {
                        s.job_ids.join(", ")
                    },
                    s.resubmitted.len()
                );
            }
        }
    }
    Ok(())
}
