//! The simulator bridge: robosuite Lift (Panda) in a Python process, driven from Rust.
//!
//! - [`protocol`]: plant protocol v1, encoded and decoded on both sides' terms.
//! - [`bridge`]: the process, with a deadline on every read and errors that carry
//!   the plant's stderr and exit status.
//! - [`venv`]: the pinned Python venv (created on first use) and the GL library check.
//!
//! `plant.py` is thin by design: everything that can live in Rust (the
//! demonstrator, IK, timing, metrics) does.
pub mod bridge;
pub mod protocol;
pub mod venv;

pub use bridge::{Plant, PlantError};
pub use protocol::{Hello, Image, Observation};

use anyhow::Context;
use std::time::Duration;

/// Deadline for the plant's start-up (imports + environment creation, ~4 s here).
pub const START_TIMEOUT: Duration = Duration::from_secs(120);
/// Deadline for one reply (a step with a render takes ~25 ms here).
pub const STEP_TIMEOUT: Duration = Duration::from_secs(30);

/// Start the plant the normal way: venv (created if missing), GL check, `MUJOCO_GL`
/// from the environment (default `egl`, falling back to `osmesa` if EGL fails).
pub fn start() -> anyhow::Result<Plant> {
    let venv = venv::venv_dir();
    venv::ensure_venv(&venv)?;
    venv::check_gl()?;
    let python = venv::venv_python(&venv);
    let script = venv::plant_dir().join("plant.py");
    let chosen = std::env::var("MUJOCO_GL").ok().filter(|s| !s.is_empty());
    let first = chosen.clone().unwrap_or_else(|| "egl".to_string());
    match Plant::spawn_python(&python, &script, &first, START_TIMEOUT, STEP_TIMEOUT) {
        Ok(p) => Ok(p),
        Err(e) if chosen.is_none() => {
            eprintln!("a3: plant start with MUJOCO_GL=egl failed, retrying with osmesa ({e})");
            Plant::spawn_python(&python, &script, "osmesa", START_TIMEOUT, STEP_TIMEOUT)
                .context("starting the plant (MUJOCO_GL=osmesa, after egl failed)")
        }
        Err(e) => Err(e).with_context(|| format!("starting the plant (MUJOCO_GL={first})")),
    }
}
