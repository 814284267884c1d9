//! The demonstration dataset as the trainer sees it: sequences of
//! (image, joints) with per-dimension normalisation bounds.
//!
//! Loaded from the MCAP recordings written by `a3 collect` (see
//! `ARCHITECTURE.md`, "demos.mcap"); [`mcap_io`] reads and writes them.
use a3rnn_runtime::config::{cap, JointBounds};

pub mod mcap_io;
pub use mcap_io::{write_mcap, DemosInfo};

/// Bytes of one camera frame: 64×64 RGB, row 0 = top, u8.
pub const FRAME_BYTES: usize = cap::IMG * cap::IMG * cap::IMG_C;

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
