//! The a3rnn controller as firmware. Filled in by the firmware issue.
#![no_std]
