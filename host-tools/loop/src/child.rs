//! One supervisor for the child processes `a3` talks to (the simulator's `plant.py`, the
//! firmware process or QEMU): a reader thread turns the child's stdout into messages, every
//! read has a deadline, the last [`STDERR_KEEP`] bytes of its stderr are kept for the error
//! that reports it, and an exit is described by code or signal. A child that stops answering
//! is killed, never waited for; one that closes its stdout but keeps running is killed too.
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Bytes of the child's stderr kept for error messages.
pub const STDERR_KEEP: usize = 6000;

/// What a read got.
#[derive(Debug)]
pub enum Received<M> {
    /// A message.
    Msg(M),
    /// The child closed its stdout or its reader failed: how it ended.
    Died(Death),
    /// Nothing within the deadline (the child was killed if the read was a typed one).
    Timeout,
}

/// How a child ended, for the error that reports it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Death {
    /// Exit code or signal, in words.
    pub status: String,
    /// The tail of its stderr, `(nothing)` when empty.
    pub stderr: String,
}

/// A running child with piped stdin, stdout (parsed into `M` by a reader thread) and stderr.
pub struct Supervised<M> {
    child: Child,
    stdin: Option<ChildStdin>,
    rx: Receiver<std::io::Result<M>>,
    stderr: Arc<Mutex<VecDeque<u8>>>,
}

impl<M: Send + 'static> Supervised<M> {
    /// Spawn `cmd` with all three streams piped. `reader` runs on its own thread with the
    /// child's stdout and sends each message (or the read error that ended it) into a
    /// queue of `queue` messages.
    pub fn spawn(
        mut cmd: Command,
        queue: usize,
        reader: impl FnOnce(ChildStdout, SyncSender<std::io::Result<M>>) + Send + 'static,
    ) -> std::io::Result<Supervised<M>> {
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        let stdin = child.stdin.take();
        let stdout = child.stdout.take().expect("stdout was piped");
        let mut err_pipe = child.stderr.take().expect("stderr was piped");
        let (tx, rx) = mpsc::sync_channel(queue);
        std::thread::spawn(move || reader(stdout, tx));
        let stderr = Arc::new(Mutex::new(VecDeque::with_capacity(STDERR_KEEP)));
        let keep = Arc::clone(&stderr);
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = err_pipe.read(&mut buf) {
                if n == 0 {
                    break;
                }
                let mut q = keep.lock().unwrap_or_else(|p| p.into_inner());
                q.extend(&buf[..n]);
                let over = q.len().saturating_sub(STDERR_KEEP);
                q.drain(..over);
            }
        });
        Ok(Supervised {
            child,
            stdin,
            rx,
            stderr,
        })
    }

    /// Write `bytes` to the child's stdin and flush; on a broken pipe, how it died.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), Death> {
        let wrote = match self.stdin.as_mut() {
            Some(s) => s.write_all(bytes).and_then(|_| s.flush()),
            None => Err(std::io::ErrorKind::BrokenPipe.into()),
        };
        wrote.map_err(|_| self.death())
    }

    /// The next message within `deadline`. On a timeout the child is killed: a child that
    /// misses a deadline is not trusted with the next request.
    pub fn recv(&mut self, deadline: Duration) -> Received<M> {
        match self.try_recv(deadline) {
            Received::Timeout => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                Received::Timeout
            }
            r => r,
        }
    }

    /// The next message within `wait`; on a timeout the child is left running.
    pub fn try_recv(&mut self, wait: Duration) -> Received<M> {
        match self.rx.recv_timeout(wait) {
            Ok(Ok(m)) => Received::Msg(m),
            Ok(Err(_)) | Err(RecvTimeoutError::Disconnected) => Received::Died(self.death()),
            Err(RecvTimeoutError::Timeout) => Received::Timeout,
        }
    }

    /// How the child ended: waits up to a second for its exit status (killing it if it
    /// closed its stdout but keeps running), then lets the stderr thread drain.
    pub fn death(&mut self) -> Death {
        let mut status = None;
        for _ in 0..50 {
            if let Ok(Some(s)) = self.child.try_wait() {
                status = Some(s);
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let status = match status {
            Some(s) => describe_status(s),
            None => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                "closed its stdout but kept running; killed it".to_string()
            }
        };
        std::thread::sleep(Duration::from_millis(50));
        Death {
            status,
            stderr: self.stderr_tail(),
        }
    }

    /// The last [`STDERR_KEEP`] bytes the child wrote to stderr, `(nothing)` when none.
    pub fn stderr_tail(&self) -> String {
        let q = self.stderr.lock().unwrap_or_else(|p| p.into_inner());
        let (a, b) = q.as_slices();
        let s = String::from_utf8_lossy(&[a, b].concat()).into_owned();
        if s.trim().is_empty() {
            "(nothing)".to_string()
        } else {
            s
        }
    }

    /// Close stdin (the child's loop ends) and wait for its exit.
    pub fn close(&mut self) -> std::io::Result<ExitStatus> {
        self.stdin.take();
        self.child.wait()
    }
}

impl<M> Drop for Supervised<M> {
    fn drop(&mut self) {
        // Closing stdin ends the child's loop; kill it if it lingers.
        self.stdin.take();
        if let Ok(None) = self.child.try_wait() {
            std::thread::sleep(Duration::from_millis(20));
            if let Ok(None) = self.child.try_wait() {
                let _ = self.child.kill();
            }
        }
        let _ = self.child.wait();
    }
}

/// An exit status in words: `exit code N` or `killed by signal N`.
pub fn describe_status(s: ExitStatus) -> String {
    if let Some(c) = s.code() {
        return format!("exit code {c}");
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if let Some(sig) = s.signal() {
            return format!("killed by signal {sig}");
        }
    }
    s.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines(cmd: &str) -> Supervised<String> {
        let mut c = Command::new("sh");
        c.arg("-c").arg(cmd);
        Supervised::spawn(c, 4, |mut out, tx| {
            let mut s = String::new();
            let r = out.read_to_string(&mut s).map(|_| s);
            let _ = tx.send(r);
            let _ = tx.send(Err(std::io::ErrorKind::UnexpectedEof.into()));
        })
        .unwrap()
    }

    #[test]
    fn a_child_that_dies_is_reported_with_its_status_and_stderr() {
        let mut c = lines("echo hi; echo 'bad thing' >&2; exit 3");
        assert!(matches!(c.recv(Duration::from_secs(10)), Received::Msg(s) if s == "hi\n"));
        match c.recv(Duration::from_secs(10)) {
            Received::Died(d) => {
                assert_eq!(d.status, "exit code 3");
                assert!(d.stderr.contains("bad thing"), "{d:?}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_silent_child_times_out_and_is_killed() {
        let mut c = lines("sleep 30");
        let t0 = std::time::Instant::now();
        assert!(matches!(
            c.recv(Duration::from_millis(200)),
            Received::Timeout
        ));
        assert!(t0.elapsed() < Duration::from_secs(10), "never a hang");
        assert!(
            c.child.try_wait().unwrap().is_some(),
            "killed after the deadline"
        );
    }
}
