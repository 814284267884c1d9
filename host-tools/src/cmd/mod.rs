//! One module per `a3` subcommand: its clap arguments and its `run`.
pub mod collect;
pub mod inspect;
pub mod train;
pub mod eval;
