//! Host side of a3rnn-edge: everything that needs `std`.
//!
//! - [`blob_writer`]: builds model blobs (format v3) on the runtime's own types.
//! - [`cli`]: the `a3` subcommands.
//! - [`cmd`]: one module per subcommand (`inspect`, …).
//! - [`plant`]: the simulator bridge (robosuite Lift in a Python process, plant protocol v1).
//! - [`demo`]: the scripted demonstrator and its replay.
//! - [`dataset`]: episodes, normalisation bounds, `demos.mcap` read/write.
//! - [`session`]: `session.mcap`, what `a3 verify` records and `a3 replay` reads.
pub mod blob_writer;
pub mod cli;
pub mod cmd;
pub mod control;
pub mod dataset;
pub mod demo;
pub mod fsutil;
pub mod link;
pub mod plant;
pub mod quantize;
pub mod session;
pub mod train;
