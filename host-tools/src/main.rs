//! `a3`: the host command of a3rnn-edge. A thin binary over the library.
use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = a3rnn_host_tools::cli::Cli::parse();
    match a3rnn_host_tools::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
