//! `a3`: the host command of a3rnn-edge. A thin binary over the library.
use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = a3::cli::Cli::parse();
    match a3::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
