//! The f32 trainer of A³RNN (model.md), on faer.
//!
//! The only crate of the workspace that pulls faer, rayon and plotters. It reads
//! datasets through `a3rnn-data` and implements `a3rnn-loop`'s `Policy`
//! ([`policy::TrainablePolicy`]); nothing below it depends on it.
//!
//! - [`api`]: the seam between model and harness.
#![deny(unsafe_code, missing_docs)]
pub mod adam;
pub mod api;
pub mod arith;
pub mod checkpoint;
#[cfg(test)]
mod gradcheck;
pub mod init;
pub mod judge;
pub mod metrics_log;
pub mod model;
pub mod ops;
pub mod plot;
pub mod policy;
pub mod snapshot;
pub mod trainer;
