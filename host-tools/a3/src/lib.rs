//! `a3`: arguments and printing over the a3rnn-edge libraries (`a3rnn-data`, `-loop`,
//! `-train`, `-quantize`). The library half exists so the end-to-end tests call the same
//! functions the binary runs.
//!
//! - [`cli`]: the `a3` subcommands.
//! - [`cmd`]: one module per subcommand: its clap arguments, its `run` and its printing.
//! - [`limits`]: the bound of every count, size and duration flag.
#![deny(unsafe_code, missing_docs)]
pub mod cli;
pub mod cmd;
pub mod limits;
