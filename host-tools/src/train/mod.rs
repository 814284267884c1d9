//! The f32 trainer of A³RNN (model.md), on faer.
//!
//! - [`api`]: the seam between model and harness.
pub mod api;
