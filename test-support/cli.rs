//! The `pcr-gpu` binary cargo built for this package's integration tests.
#![allow(dead_code)]
use std::process::Command;

pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pcr-gpu"))
}
