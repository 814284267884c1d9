//! The f32 trainer of A³RNN (model.md), on faer.
//!
//! - [`api`]: the seam between model and harness.
pub mod adam;
pub mod api;
pub mod checkpoint;
#[cfg(test)]
mod gradcheck;
pub mod init;
pub mod metrics_log;
pub mod model;
pub mod ops;
pub mod plot;
pub mod snapshot;
pub mod trainer;
