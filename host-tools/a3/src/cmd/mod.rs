//! One module per `a3` subcommand: its clap arguments and its `run`.
pub mod collect;
pub mod eval;
pub mod experiment;
pub mod flash;
pub mod import;
pub mod inspect;
pub mod judge;
pub mod quantize;
pub mod replay;
pub mod train;
pub mod verify;
