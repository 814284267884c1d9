//! External commands with a deadline: `sbatch`, `squeue`, `sacct` never hang the
//! executor (a Slurm client waits minutes on a controller that is down).
use anyhow::{bail, Context, Result};
use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What a finished command printed.
#[derive(Debug)]
pub struct Output {
    /// Exit code (None: killed by a signal).
    pub code: Option<i32>,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

impl Output {
    /// Exited 0.
    pub fn ok(&self) -> bool {
        self.code == Some(0)
    }
}

/// The first `program` on `$PATH` (a name with a `/` is taken as it is).
pub fn which(program: &str) -> Option<PathBuf> {
    if program.contains('/') {
        let p = PathBuf::from(program);
        return p.is_file().then_some(p);
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(program))
        .find(|p| p.is_file())
}

/// Run `program args` with no stdin, collecting its output; kill it and fail after
/// `timeout`. The error names the command and the deadline.
pub fn run(program: &str, args: &[String], timeout: Duration) -> Result<Output> {
    let line = format!("{program} {}", args.join(" "));
    let mut child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting `{line}`"))?;
    // Readers on threads: a child filling a pipe would otherwise block before exiting.
    let mut out = child.stdout.take().expect("piped");
    let mut err = child.stderr.take().expect("piped");
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break s;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            bail!(
                "`{line}` did not finish within {:.1} s (killed)",
                timeout.as_secs_f64()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Ok(Output {
        code: status.code(),
        stdout: t_out.join().unwrap_or_default(),
        stderr: t_err.join().unwrap_or_default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_past_its_deadline_is_killed_with_a_message() {
        let t0 = Instant::now();
        let err = run("sleep", &["30".into()], Duration::from_millis(300))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`sleep 30` did not finish within 0.3 s"),
            "{err}"
        );
        assert!(t0.elapsed() < Duration::from_secs(5));
        let ok = run(
            "sh",
            &["-c".into(), "echo hi; echo no >&2; exit 3".into()],
            Duration::from_secs(10),
        )
        .unwrap();
        assert_eq!(
            (ok.code, ok.stdout.as_str(), ok.stderr.as_str()),
            (Some(3), "hi\n", "no\n")
        );
    }
}
