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
}

/// Run one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Config => {
            let c = a3rnn_runtime::config::ModelConfig::default();
            println!("{}", serde_json::to_string_pretty(&c)?);
            Ok(())
        }
    }
}
