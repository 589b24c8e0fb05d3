//! What a run writes besides metrics.jsonl: TensorBoard event files (read back by TensorBoard's own
//! reader) and evaluation videos, neither of which changes the run's numbers.
use super::run::{assert_tensorboard_matches, metrics, small, tmp};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::config::{ObsKind, Variant};
use pcr_gpu::train::{train, TrainOptions};
use std::path::Path;
use std::process::Command;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A run cut after 2000 env steps (checkpoint at 1000) and resumed: TensorBoard's
/// EventAccumulator reads every scalar of metrics.jsonl, at its env step, once.
#[test]
fn tensorboard_reads_what_metrics_jsonl_holds_across_a_resume() {
    let cfg = small(Variant::PCR, ObsKind::State, 3000);
    let dir = tmp("tb-resume");
    let crash = TrainOptions {
        interrupt_at: Some(2000),
        ..TrainOptions::default()
    };
    train(&mut CpuBackend::new(), &cfg, &dir, &crash).unwrap();
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    train(&mut CpuBackend::new(), &cfg, &dir, &resume).unwrap();
    assert!(assert_tensorboard_matches(&dir) > 100);
    let venv = Command::new(root().join("scripts/tb-venv"))
        .output()
        .unwrap();
    assert!(venv.status.success(), "scripts/tb-venv failed");
    let venv = String::from_utf8(venv.stdout).unwrap();
    let py = Path::new(venv.trim()).join("bin/python");
    let o = Command::new(py)
        .arg(root().join("train-tests/tb_check.py"))
        .arg(&dir)
        .output()
        .unwrap();
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "tb_check.py: {out}{err}");
    assert!(out.contains("equal metrics.jsonl"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `tensorboard=false` writes no events, and the numbers are those of a run with them.
#[test]
fn outputs_off_and_on_give_the_same_metrics() {
    let on = small(Variant::RAD, ObsKind::State, 2000);
    let mut off = on.clone();
    off.apply_set("tensorboard=false").unwrap();
    let (d_on, d_off) = (tmp("outputs-on"), tmp("outputs-off"));
    let opts = TrainOptions::default();
    train(&mut CpuBackend::new(), &on, &d_on, &opts).unwrap();
    train(&mut CpuBackend::new(), &off, &d_off, &opts).unwrap();
    assert!(d_on.join("tb").is_dir());
    assert!(!d_off.join("tb").exists(), "tensorboard=false wrote events");
    assert_eq!(metrics(&d_on), metrics(&d_off));
    let _ = std::fs::remove_dir_all(&d_on);
    let _ = std::fs::remove_dir_all(&d_off);
}
