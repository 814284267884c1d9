//! The closed loop: a policy drives the simulated Panda, tick by tick, and what it did is
//! recorded.
//!
//! - [`plant`]: the simulator bridge (robosuite Lift in a Python process, plant protocol v2).
//! - [`demo`]: the scripted demonstrator and its replay (feature `demo`: its IK uses faer).
//! - [`import`]: demonstrations from robosuite's `demo.hdf5` and robomimic datasets, replayed
//!   in the plant (feature `demo`).
//! - [`child`]: the one supervisor of child processes (deadline reads, stderr tail, exit).
//! - [`link`]: the firmware process (host or QEMU Cortex-M7) over its byte link.
//! - [`control`]: the `Policy` trait, the fixed-point and firmware policies, one episode.
//! - [`session`]: `session.mcap`, what `a3 verify` records and `a3 replay` reads.
//! - [`eval`]: which episodes run (trained and held-out places), running them, success counts.
//! - [`places`]: cube places as text (a list or a grid), parsed and checked against the table.
//! - [`map`]: the success map, episodes by cube place (its PNG with feature `map`: plotters).
//! - [`judge`]: Table I's judge over attention traces (does TD attention settle on the cube?).
//! - [`measure`]: fixed-vs-f32 divergence and the firmware's tick cost.
//! - [`replay`]: a session against a fresh firmware, bit for bit.
//!
//! Must not depend on the trainer: the trainer implements [`control::Policy`] for its f32
//! model (`a3rnn_train::policy`), so the firmware link and the sessions build without faer.
#![deny(unsafe_code, missing_docs)]
pub mod child;
pub mod control;
#[cfg(feature = "demo")]
pub mod demo;
pub mod eval;
#[cfg(feature = "demo")]
pub mod import;
pub mod judge;
pub mod link;
pub mod map;
pub mod measure;
pub mod places;
pub mod plant;
pub mod replay;
pub mod session;
