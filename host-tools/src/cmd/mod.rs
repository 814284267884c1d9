//! One module per `a3` subcommand: its clap arguments and its `run`.
pub mod inspect;
pub mod collect;
pub mod train;
pub mod eval;
