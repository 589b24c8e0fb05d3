//! The `pcr-gpu` binary cargo built for this package's integration tests.
#![allow(dead_code)]
use std::path::Path;
use std::process::Command;

pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pcr-gpu"))
}

/// The `--set` layers of a tiny state-vector run (seconds on the CPU backend).
pub const TINY_SETS: &[&str] = &[
    "--set",
    "batch_size=8",
    "--set",
    "hidden_dim=16",
    "--set",
    "init_steps=100",
    "--set",
    "eval_episodes=1",
];

/// Sends signal `sig` (TERM, INT, USR1) to `pid`.
pub fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{sig}"), &pid.to_string()])
        .status()
        .unwrap();
    assert!(ok.success(), "kill -{sig} {pid}");
}

/// The furthest env step the run in `dir` has logged to its metrics.jsonl (0 before any).
pub fn logged_step(dir: &Path) -> u64 {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["env_step"].as_u64())
        .max()
        .unwrap_or(0)
}
