//! pcr-gpu: Predictive Consistent Representations on RAD-SAC, with every training op as a WGSL compute
//! shader (backend::gpu) and a CPU twin (backend::cpu).
pub mod agent;
pub mod atomic;
pub mod backend;
pub mod bench;
pub mod bench_update;
pub mod checkpoint;
pub mod config;
pub mod env;
pub mod error;
pub mod fingerprint;
pub mod media;
pub mod metrics;
pub mod nn;
pub mod optim;
pub mod parity;
pub mod report;
pub mod sweep;
pub mod tensorboard;
pub mod train;

pub use error::{Error, Result};

#[cfg(test)]
#[path = "../test-support/dirs.rs"]
mod test_dirs;
