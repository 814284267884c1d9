//! Sweeps of trainings (`a3 experiment`): a grid of variants × seeds from a TOML
//! spec, one resumable job per grid point in its own folder, run here (the local
//! executor: child processes) or on Slurm (a job array), gathered into a report.
//!
//! What it is for: the paper's tables are over seeds, and a 300-epoch training
//! takes ~20 core-minutes; a sweep must survive a killed job, a preempted node and
//! a second invocation, and say what it cost. What makes that hold is the job
//! runner ([`job::run_job`]): `result.json` written last means done (never re-run),
//! and otherwise the job resumes from its checkpoint, bit-identically (the
//! trainer's resume, one thread per job).
//!
//! It builds on `a3rnn-train` (the trainer, checkpoints, plots), `a3rnn-data`
//! (datasets, atomic writes), `a3rnn-quantize` and `a3rnn-loop` (the steps after
//! training: the blob, and the closed loop in the simulator, which only the `eval`
//! step starts); it must not depend on the `a3` binary, whose path executors are given.
//!
//! - [`spec`]: the sweep spec (TOML) and its checks.
//! - [`sweep`]: the sweep folder, stable job ids.
//! - [`job`]: one job: train, resume, `result.json`.
//! - [`after`]: the steps after training: quantize, closed-loop eval.
//! - [`status`]: done/running/failed/pending from the folder's files.
//! - [`local`], [`slurm`]: the executors; [`proc`]: external commands with a deadline.
//! - [`report`]: `report.md`, cost.
//! - [`judge`]: Table I over the sweep (each finished job's attention judged).
//! - [`figures`]: Fig. 3 and Fig. 4 analogues from the judged histories.
#![deny(unsafe_code, missing_docs)]
pub mod after;
pub mod figures;
pub mod job;
pub mod judge;
pub mod local;
pub mod proc;
pub mod report;
pub mod slurm;
pub mod spec;
pub mod status;
pub mod sweep;
