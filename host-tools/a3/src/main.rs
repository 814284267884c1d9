//! `a3`: the host command of a3rnn-edge. A thin binary over the library.
use clap::Parser;

fn main() -> std::process::ExitCode {
    // A closed stdout (`a3 experiment status DIR | head`) ends the process as it ends any
    // Unix filter, instead of a panic on the next print.
    #[cfg(unix)]
    // SAFETY: called before any thread starts; SIG_DFL is a valid disposition.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = a3::cli::Cli::parse();
    match a3::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
