//! The host side's files: what `a3` reads and writes, and the rule every output follows.
//!
//! - [`fsutil`]: the one rule for outputs (atomic replace, never half a file).
//! - [`dataset`]: episodes, normalisation bounds, `demos.mcap` read/write.
//! - [`mcap_out`]: the one setup of an MCAP recording (channels from a table, messages by
//!   topic, the metadata record last), shared by `demos.mcap` and the loop's `session.mcap`.
//! - [`blob_writer`]: builds model blobs (format v3) on the runtime's own types, and loads
//!   a blob file aligned for the runtime's in-place reads. It lives here rather than with the
//!   quantizer because the firmware link, the tests and `a3 flash` load and write blobs
//!   without the trainer the quantizer depends on.
//!
//! Depends on the runtime (the formats' one home) and the MCAP/foxglove crates; must not
//! depend on the simulator, the trainer or the firmware.
#![deny(unsafe_code, missing_docs)]
pub mod blob_writer;
pub mod dataset;
pub mod fsutil;
pub mod mcap_out;
