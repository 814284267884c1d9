//! The running plant process: spawn, talk, time out, and report how it died.
//!
//! A reader thread turns the child's stdout into frames on a channel, so every read
//! has a deadline (`recv_timeout`). Another thread keeps the last few KB of its
//! stderr, which every error carries along with the exit status.
use super::protocol::{self, Hello, HelloFrame, Observation, Reply, Request, ARM_JOINTS};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use thiserror::Error;

/// How much of the plant's stderr an error carries.
const STDERR_KEEP: usize = 6000;

/// What can go wrong talking to the plant.
#[derive(Debug, Error)]
pub enum PlantError {
    /// The process could not be started.
    #[error("could not start the plant ({program}): {source}")]
    Spawn {
        /// Program that was run.
        program: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// No reply within the deadline; the process was killed.
    #[error("the plant did not answer {what} within {secs:.1} s (killed it). Its stderr ends with:\n{stderr}")]
    Timeout {
        /// What we were waiting for.
        what: String,
        /// The deadline.
        secs: f64,
        /// Tail of its stderr.
        stderr: String,
    },
    /// The process ended (or closed stdout) while we needed it.
    #[error("the plant died while {what} ({status}). Its stderr ends with:\n{stderr}")]
    Died {
        /// What we were doing.
        what: String,
        /// Exit status as text (`exit code 3`, `signal 9`).
        status: String,
        /// Tail of its stderr.
        stderr: String,
    },
    /// The plant answered with bytes that do not follow the protocol.
    #[error(transparent)]
    Protocol(#[from] protocol::ProtocolError),
    /// The plant could not create its environment.
    #[error("the plant failed to start: {reason}. Its stderr ends with:\n{stderr}")]
    StartFailed {
        /// The plant's own reason.
        reason: String,
        /// Tail of its stderr.
        stderr: String,
    },
    /// The plant refused a request.
    #[error("the plant refused {what}: {reason}")]
    Refused {
        /// The request.
        what: String,
        /// The plant's reason.
        reason: String,
    },
}

/// A live plant process speaking protocol v1.
pub struct Plant {
    child: Child,
    stdin: Option<ChildStdin>,
    frames: Receiver<std::io::Result<Vec<u8>>>,
    stderr: Arc<Mutex<VecDeque<u8>>>,
    hello: Hello,
    timeout: Duration,
}

impl Plant {
    /// Start `cmd` as a plant: wait up to `start_timeout` for its hello, then use
    /// `timeout` for every reply.
    pub fn spawn(
        mut cmd: Command,
        start_timeout: Duration,
        timeout: Duration,
    ) -> Result<Plant, PlantError> {
        let program = format!("{:?}", cmd.get_program());
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|source| PlantError::Spawn { program, source })?;
        let stdin = child.stdin.take();
        let mut stdout = child.stdout.take().expect("stdout was piped");
        let mut err_pipe = child.stderr.take().expect("stderr was piped");
        let (tx, frames) = mpsc::sync_channel(4);
        std::thread::spawn(move || loop {
            let r = protocol::read_frame(&mut stdout);
            let stop = !matches!(r, Ok(Some(_)));
            let msg = match r {
                Ok(Some(f)) => Ok(f),
                Ok(None) => Err(std::io::ErrorKind::UnexpectedEof.into()),
                Err(e) => Err(e),
            };
            if tx.send(msg).is_err() || stop {
                break;
            }
        });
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
        let mut plant = Plant {
            child,
            stdin,
            frames,
            stderr,
            hello: Hello {
                img_w: 0,
                img_h: 0,
                control_freq: 0.0,
                kp: 0.0,
                table_z: 0.0,
                cube_half: [0.0; 3],
                n_joints: 0,
                software: String::new(),
            },
            timeout,
        };
        let payload = plant.recv("its hello (environment start-up)", start_timeout)?;
        match HelloFrame::decode(&payload)? {
            HelloFrame::Ready(h) => plant.hello = h,
            HelloFrame::Failed(reason) => {
                let _ = plant.child.wait();
                return Err(PlantError::StartFailed {
                    reason,
                    stderr: plant.stderr_tail(),
                });
            }
        }
        Ok(plant)
    }

    /// Start `plant.py` with the venv's Python and the given `MUJOCO_GL`.
    pub fn spawn_python(
        python: &Path,
        script: &Path,
        mujoco_gl: &str,
        start_timeout: Duration,
        timeout: Duration,
    ) -> Result<Plant, PlantError> {
        let mut cmd = Command::new(python);
        cmd.arg("-u")
            .arg(script)
            .env("MUJOCO_GL", mujoco_gl)
            .env("PYOPENGL_PLATFORM", mujoco_gl);
        Plant::spawn(cmd, start_timeout, timeout)
    }

    /// What the plant announced at start-up.
    pub fn hello(&self) -> &Hello {
        &self.hello
    }

    /// Reset the episode and place the cube at `cube_xy` (metres) rotated by `yaw`.
    pub fn reset(
        &mut self,
        cube_xy: [f32; 2],
        yaw: f32,
        seed: u64,
        render: bool,
    ) -> Result<Observation, PlantError> {
        self.observation(
            &Request::Reset {
                cube_xy,
                yaw,
                seed,
                render,
            },
            "reset",
        )
    }

    /// Hold absolute joint `targets` and `gripper` (0 open … 1 closed) for `repeat` control steps.
    pub fn step(
        &mut self,
        targets: [f32; ARM_JOINTS],
        gripper: f32,
        repeat: u16,
        render: bool,
    ) -> Result<Observation, PlantError> {
        self.observation(
            &Request::Step {
                targets,
                gripper,
                repeat,
                render,
            },
            "step",
        )
    }

    /// Observe without stepping.
    pub fn observe(&mut self, render: bool) -> Result<Observation, PlantError> {
        self.observation(&Request::Observe { render }, "observe")
    }

    /// Ask the plant to quit and wait for it.
    pub fn close(mut self) -> Result<(), PlantError> {
        self.request(&Request::Quit, "quit")?;
        self.stdin.take();
        let _ = self.child.wait();
        Ok(())
    }

    fn observation(&mut self, req: &Request, what: &str) -> Result<Observation, PlantError> {
        let body = self.request(req, what)?;
        Ok(Observation::decode(&body)?)
    }

    fn request(&mut self, req: &Request, what: &str) -> Result<Vec<u8>, PlantError> {
        let bytes = protocol::frame(&req.encode());
        let wrote = match self.stdin.as_mut() {
            Some(s) => s.write_all(&bytes).and_then(|_| s.flush()),
            None => Err(std::io::ErrorKind::BrokenPipe.into()),
        };
        if wrote.is_err() {
            return Err(self.died(&format!("sending {what}")));
        }
        let payload = self.recv(what, self.timeout)?;
        match Reply::decode(&payload)? {
            Reply::Ok(body) => Ok(body.to_vec()),
            Reply::Err(reason) => Err(PlantError::Refused {
                what: what.to_string(),
                reason,
            }),
        }
    }

    fn recv(&mut self, what: &str, deadline: Duration) -> Result<Vec<u8>, PlantError> {
        match self.frames.recv_timeout(deadline) {
            Ok(Ok(f)) => Ok(f),
            Ok(Err(_)) | Err(RecvTimeoutError::Disconnected) => {
                Err(self.died(&format!("waiting for {what}")))
            }
            Err(RecvTimeoutError::Timeout) => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                Err(PlantError::Timeout {
                    what: what.to_string(),
                    secs: deadline.as_secs_f64(),
                    stderr: self.stderr_tail(),
                })
            }
        }
    }

    fn died(&mut self, what: &str) -> PlantError {
        // Give the process a moment to finish exiting so we can report its status.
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
        // Let the stderr thread drain what the process wrote last.
        std::thread::sleep(Duration::from_millis(50));
        PlantError::Died {
            what: what.to_string(),
            status,
            stderr: self.stderr_tail(),
        }
    }

    fn stderr_tail(&self) -> String {
        let q = self.stderr.lock().unwrap_or_else(|p| p.into_inner());
        let (a, b) = q.as_slices();
        let s = String::from_utf8_lossy(&[a, b].concat()).into_owned();
        if s.trim().is_empty() {
            "(nothing)".to_string()
        } else {
            s
        }
    }
}

fn describe_status(s: std::process::ExitStatus) -> String {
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

impl Drop for Plant {
    fn drop(&mut self) {
        // Closing stdin ends plant.py's loop; kill it if it lingers.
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
