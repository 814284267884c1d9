//! The demonstration dataset as the trainer sees it: sequences of
//! (image, joints) with per-dimension normalisation bounds.
//!
//! Loaded from the MCAP recordings written by `a3 collect` (see
//! `ARCHITECTURE.md`, "demos.mcap"); [`mcap_io`] reads and writes them.
use a3rnn_runtime::config::{cap, JointBounds};

pub mod mcap_io;
use anyhow::ensure;
pub use mcap_io::{read_recording, write_mcap, DemosInfo, Recording};

/// Bytes of one camera frame: 64×64 RGB, row 0 = top, u8.
pub use a3rnn_runtime::step::FRAME_BYTES;

/// One demonstration, `len` ticks long.
///
/// Every per-tick vector has `len` entries. Build one with
/// `Episode { images, joints, ..Episode::default() }` when only some fields matter.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Episode {
    /// `len` frames, each [`FRAME_BYTES`] bytes, concatenated (HWC, RGB).
    pub images: Vec<u8>,
    /// Joint state per tick, raw (radians; gripper value 0 open … 1 closed, smoothed).
    pub joints: Vec<[f32; cap::JOINTS]>,
    /// Ground-truth cube centre in image pixels (x = column, y = row) per tick.
    /// For attention metrics only; never a model input.
    pub cube_px: Vec<[f32; 2]>,
    /// Cube (x, y) on the table at reset, metres (identifies the place).
    pub cube_xy: [f32; 2],
    /// Command issued at each tick (held until the next): 7 absolute joint targets,
    /// radians, and the raw gripper command (0 open, 1 closed; not smoothed).
    pub targets: Vec<[f32; cap::JOINTS]>,
    /// Cube pose per tick: position (x, y, z, metres, world) then quaternion (x, y, z, w).
    pub cube_pose: Vec<[f32; 7]>,
    /// Panda finger joint positions per tick, metres.
    pub fingers: Vec<[f32; 2]>,
    /// Index of the cube place (0-based) this demonstration belongs to.
    pub place: u32,
    /// Seed of the plant reset and of the demonstration's variation.
    pub seed: u64,
}

impl Episode {
    /// Number of ticks.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// True for an episode with no ticks.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Frame of tick `t`.
    pub fn frame(&self, t: usize) -> &[u8] {
        &self.images[t * FRAME_BYTES..(t + 1) * FRAME_BYTES]
    }
}

/// The Panda's arm joint ranges, radians (`panda_joint1..7`): the runtime's one table
/// (`units::PANDA_JOINT_LIMITS_URAD`, which the firmware's safety clamp reads too).
pub use a3rnn_runtime::units::PANDA_JOINT_LIMITS_RAD as PANDA_JOINT_LIMITS;
/// How far past [`PANDA_JOINT_LIMITS`] a measured joint may be (rad): the
/// simulator's joint limits are soft, so a pushed joint overshoots slightly.
pub const JOINT_LIMIT_SLACK: f32 = 0.05;
/// Largest magnitude of an arm joint target (rad): targets are not clamped to
/// the joint ranges (the controller is), but a real one is within a turn.
pub const MAX_TARGET_RAD: f32 = std::f32::consts::TAU;
/// Panda finger joint range, metres (each finger, either sign), with slack.
pub const MAX_FINGER_M: f32 = 0.05;

/// Check the values of tick `t` of `e` (fields already `len` long): every
/// number finite; measured arm joints within [`PANDA_JOINT_LIMITS`] (±
/// [`JOINT_LIMIT_SLACK`]); the recorded gripper value and the gripper command in
/// `[0, 1]`; targets within ±[`MAX_TARGET_RAD`]; fingers within ±[`MAX_FINGER_M`].
/// The reader and the writer both apply it; the error names the field and value.
pub fn validate_tick(e: &Episode, t: usize) -> anyhow::Result<()> {
    let j = &e.joints[t];
    for (i, (&v, [lo, hi])) in j.iter().zip(PANDA_JOINT_LIMITS).enumerate() {
        ensure!(
            v.is_finite() && v >= lo - JOINT_LIMIT_SLACK && v <= hi + JOINT_LIMIT_SLACK,
            "joint panda_joint{} = {v:?} rad is outside the Panda's range [{lo}, {hi}]",
            i + 1
        );
    }
    let g = j[cap::JOINTS - 1];
    ensure!(
        (0.0..=1.0).contains(&g),
        "gripper value = {g:?}, expected 0 (open) … 1 (closed)"
    );
    let tg = &e.targets[t];
    for (i, &v) in tg[..cap::JOINTS - 1].iter().enumerate() {
        ensure!(
            v.is_finite() && v.abs() <= MAX_TARGET_RAD,
            "target panda_joint{} = {v:?} rad is not a joint angle",
            i + 1
        );
    }
    let g = tg[cap::JOINTS - 1];
    ensure!(
        (0.0..=1.0).contains(&g),
        "gripper command = {g:?}, expected 0 (open) … 1 (closed)"
    );
    for (i, &v) in e.fingers[t].iter().enumerate() {
        ensure!(
            v.is_finite() && v.abs() <= MAX_FINGER_M,
            "finger_{} = {v:?} m is outside ±{MAX_FINGER_M} m",
            i + 1
        );
    }
    ensure!(
        e.cube_pose[t].iter().all(|v| v.is_finite()),
        "cube pose {:?} is not finite",
        e.cube_pose[t]
    );
    ensure!(
        e.cube_px[t].iter().all(|v| v.is_finite()),
        "cube pixel {:?} is not finite",
        e.cube_px[t]
    );
    Ok(())
}

/// Training sequences and the bounds computed from them.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// The episodes, in recording order.
    pub episodes: Vec<Episode>,
    /// Per-dimension min/max over every tick of `episodes`.
    pub bounds: JointBounds,
}

/// Per-dimension min/max over every tick of every episode.
pub fn compute_bounds(episodes: &[Episode]) -> JointBounds {
    let mut min = [f32::INFINITY; cap::JOINTS];
    let mut max = [f32::NEG_INFINITY; cap::JOINTS];
    for j in episodes.iter().flat_map(|e| e.joints.iter()) {
        for i in 0..cap::JOINTS {
            min[i] = min[i].min(j[i]);
            max[i] = max[i].max(j[i]);
        }
    }
    if episodes.iter().all(|e| e.is_empty()) {
        min = [0.0; cap::JOINTS];
        max = [0.0; cap::JOINTS];
    }
    JointBounds { min, max }
}
