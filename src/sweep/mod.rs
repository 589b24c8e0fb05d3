//! `pcr-gpu sweep`: a grid of (task, variant, seed) runs under one root, either run on this
//! machine with a bounded number of concurrent `pcr-gpu train` processes (`local`) or written as a
//! Slurm job-array script (`slurm`). Both skip what is finished and resume what has a checkpoint.
//!
//! Run directories: `ROOT/<task>/<variant>-<obs>/seed<S>`.
use crate::checkpoint;
use crate::config::{BackendKind, Config, ObsKind, Variant, RUN_CONFIG_FILE};
use crate::error::Error;
use crate::Result;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

mod local;
mod slurm;
mod spec;
#[cfg(test)]
mod tests;

pub use local::*;
pub use slurm::*;
pub use spec::*;

/// The default sweep root.
pub const DEFAULT_ROOT: &str = "runs/sweep";
