//! The `a3` command line: one subcommand per job, each in its own module.
use clap::{Parser, Subcommand};

/// a3rnn-edge host tools: demonstrations, training, quantization, verification.
#[derive(Parser, Debug)]
#[command(name = "a3", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Print the default model configuration as JSON.
    Config,
    /// Validate a model blob and print its header, config, bounds and tensor table.
    Inspect(crate::cmd::inspect::InspectArgs),
    /// Record scripted demonstrations in the simulator into an MCAP file.
    Collect(crate::cmd::collect::CollectArgs),
    /// Import demonstrations from robosuite's demo.hdf5 or a robomimic dataset (replayed in the simulator).
    Import(crate::cmd::import::ImportArgs),
    /// Train a variant on the demonstrations (checkpoint, losses.csv, plots, snapshots).
    Train(crate::cmd::train::TrainArgs),
    /// Quantize a checkpoint into a fixed-point model blob, with a per-layer fidelity report.
    Quantize(crate::cmd::quantize::QuantizeArgs),
    /// Run a checkpoint in closed loop in the simulator at trained and held-out cube places.
    Eval(crate::cmd::eval::EvalArgs),
    /// Write a model blob into a flash image (boot header + blob), read back and verify.
    Flash(crate::cmd::flash::FlashArgs),
    /// Drive the simulated Panda with the firmware process in closed loop, the f32 model beside it.
    Verify(crate::cmd::verify::VerifyArgs),
    /// Sweeps of trainings (variants × seeds) as resumable jobs, here or on Slurm: run, job, status, report.
    Experiment(crate::cmd::experiment::ExperimentArgs),
    /// Feed a recorded session to a fresh firmware and check every command is bit-identical.
    Replay(crate::cmd::replay::ReplayArgs),
    /// Judge whether a checkpoint's top-down attention settles on the cube (Table I's rule).
    Judge(crate::cmd::judge::JudgeArgs),
}

/// Run one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Config => {
            let c = a3rnn_runtime::config::ModelConfig::default();
            println!("{}", serde_json::to_string_pretty(&c)?);
            Ok(())
        }
        Command::Inspect(args) => crate::cmd::inspect::run(&args),
        Command::Collect(args) => crate::cmd::collect::run(&args),
        Command::Import(args) => crate::cmd::import::run(&args),
        Command::Train(args) => crate::cmd::train::run(&args),
        Command::Eval(args) => crate::cmd::eval::run(&args),
        Command::Quantize(args) => crate::cmd::quantize::run(&args),
        Command::Flash(args) => crate::cmd::flash::run(&args),
        Command::Verify(args) => crate::cmd::verify::run(&args),
        Command::Replay(args) => crate::cmd::replay::run(&args),
        Command::Judge(args) => crate::cmd::judge::run(&args),
        Command::Experiment(args) => crate::cmd::experiment::run(&args),
    }
}
