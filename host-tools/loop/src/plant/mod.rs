//! The simulator bridge: robosuite Lift (Panda) in a Python process, driven from Rust.
//!
//! - [`protocol`]: plant protocol v2, encoded and decoded on both sides' terms.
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

/// Largest |x| and |y| of a cube place, metres: the Lift table is 0.8 m square, centred
/// at the origin; places stay 10 cm inside its edges (and within the Panda's reach).
pub const MAX_PLACE_M: f32 = 0.3;

/// Refuse a cube place the plant cannot honour, with the reason (`what` names it).
pub fn check_place(what: &str, xy: [f32; 2]) -> anyhow::Result<()> {
    anyhow::ensure!(
        xy.iter().all(|v| v.is_finite() && v.abs() <= MAX_PLACE_M),
        "{what} ({}, {}): a cube place must be within ±{MAX_PLACE_M} m of the table's centre in x \
         and y (the Lift table is 0.8 m square; places stay 10 cm inside its edges)",
        xy[0],
        xy[1]
    );
    Ok(())
}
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
