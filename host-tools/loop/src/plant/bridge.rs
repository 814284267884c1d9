//! The running plant process: spawn, talk, time out, and report how it died.
//!
//! The process is a [`Supervised`] child (`crate::child`): a reader thread turns its
//! stdout into frames, every read has a deadline, and every error carries the tail of
//! its stderr and its exit status.
use super::protocol::{
    self, H5Array, Hello, HelloFrame, ModelInfo, Observation, Reply, Request, ARM_JOINTS,
};
use crate::child::{Death, Received, Supervised};
use std::path::Path;
use std::process::Command;
use std::time::Duration;
use thiserror::Error;

/// numpy's runtime-dispatched AVX-512 kernels, switched off in the simulator's process
/// (`NPY_DISABLE_CPU_FEATURES`). numpy 1.26 picks AVX-512 kernels (its SVML
/// transcendentals among them) where the CPU has them, and their last bits differ from the
/// AVX2 ones; one ulp in the controller's math changes a chaotic rigid-body simulation, so
/// demonstrations recorded on an AVX-512 machine (2026-12-20) and on an AVX2 one
/// (2026-12-22) differed byte for byte with the same code and the same pinned venv. With
/// these off every AVX2 x86-64 machine takes the same kernels. Naming a feature the CPU
/// lacks is allowed (numpy refuses only features outside its dispatch list).
pub const NUMPY_NO_AVX512: &str =
    "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL";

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

/// A live plant process speaking protocol v2.
pub struct Plant {
    proc: Supervised<Vec<u8>>,
    hello: Hello,
    timeout: Duration,
}

impl Plant {
    /// Start `cmd` as a plant: wait up to `start_timeout` for its hello, then use
    /// `timeout` for every reply.
    pub fn spawn(
        cmd: Command,
        start_timeout: Duration,
        timeout: Duration,
    ) -> Result<Plant, PlantError> {
        let program = format!("{:?}", cmd.get_program());
        let proc = Supervised::spawn(cmd, 4, |mut stdout, tx| loop {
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
        })
        .map_err(|source| PlantError::Spawn { program, source })?;
        let mut plant = Plant {
            proc,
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
                let _ = plant.proc.close();
                return Err(PlantError::StartFailed {
                    reason,
                    stderr: plant.proc.stderr_tail(),
                });
            }
        }
        Ok(plant)
    }

    /// Start `plant.py` with the venv's Python and the given `MUJOCO_GL`, numpy's
    /// AVX-512 kernels switched off ([`NUMPY_NO_AVX512`]).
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
            .env("PYOPENGL_PLATFORM", mujoco_gl)
            .env("NPY_DISABLE_CPU_FEATURES", NUMPY_NO_AVX512);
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

    /// The node tree of an HDF5 file, as the plant's JSON (see [`Request::H5Tree`]).
    pub fn h5_tree(&mut self, path: &str) -> Result<String, PlantError> {
        let body = self.request(
            &Request::H5Tree { path: path.into() },
            "reading an HDF5 file",
        )?;
        Ok(String::from_utf8_lossy(&body).into_owned())
    }

    /// One attribute of an HDF5 node, as JSON text.
    pub fn h5_attr(&mut self, path: &str, node: &str, name: &str) -> Result<String, PlantError> {
        let req = Request::H5Attr {
            path: path.into(),
            node: node.into(),
            name: name.into(),
        };
        let body = self.request(&req, &format!("attribute {name} of /{node}"))?;
        Ok(String::from_utf8_lossy(&body).into_owned())
    }

    /// Rows `start .. start + count` of an HDF5 dataset.
    pub fn h5_read(
        &mut self,
        path: &str,
        node: &str,
        start: u32,
        count: u32,
    ) -> Result<H5Array, PlantError> {
        let req = Request::H5Read {
            path: path.into(),
            node: node.into(),
            start,
            count,
        };
        let body = self.request(&req, &format!("dataset /{node}"))?;
        Ok(H5Array::decode(&body)?)
    }

    /// Rebuild the simulator from a model XML (a demonstration's `model_file`).
    pub fn load_model(&mut self, xml: &str) -> Result<ModelInfo, PlantError> {
        let body = self.request(&Request::LoadModel { xml: xml.into() }, "loading the model")?;
        Ok(ModelInfo::decode(&body)?)
    }

    /// Put the simulator in a flattened MuJoCo state and observe it.
    pub fn set_state(&mut self, state: &[f64], render: bool) -> Result<Observation, PlantError> {
        let req = Request::SetState {
            state: state.to_vec(),
            render,
        };
        self.observation(&req, "set_state")
    }

    /// Ask the plant to quit and wait for it.
    pub fn close(mut self) -> Result<(), PlantError> {
        self.request(&Request::Quit, "quit")?;
        let _ = self.proc.close();
        Ok(())
    }

    fn observation(&mut self, req: &Request, what: &str) -> Result<Observation, PlantError> {
        let body = self.request(req, what)?;
        Ok(Observation::decode(&body)?)
    }

    fn request(&mut self, req: &Request, what: &str) -> Result<Vec<u8>, PlantError> {
        let bytes = protocol::frame(&req.encode());
        if let Err(d) = self.proc.write(&bytes) {
            return Err(died(&format!("sending {what}"), d));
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
        match self.proc.recv(deadline) {
            Received::Msg(f) => Ok(f),
            Received::Died(d) => Err(died(&format!("waiting for {what}"), d)),
            Received::Timeout => Err(PlantError::Timeout {
                what: what.to_string(),
                secs: deadline.as_secs_f64(),
                stderr: self.proc.stderr_tail(),
            }),
        }
    }
}

fn died(what: &str, d: Death) -> PlantError {
    PlantError::Died {
        what: what.to_string(),
        status: d.status,
        stderr: d.stderr,
    }
}
