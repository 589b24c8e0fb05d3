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

/// The frames of a GIF, decoded: (width, height, frame count).
fn gif_frames(path: &Path) -> (u16, u16, usize) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut d = gif::DecodeOptions::new().read_info(&bytes[..]).unwrap();
    let (w, h) = (d.width(), d.height());
    let mut n = 0;
    while d.read_next_frame().unwrap().is_some() {
        n += 1;
    }
    (w, h, n)
}

/// `tensorboard=false` writes no events and `eval_video=true` a GIF of each evaluation's first
/// episode (its reset and 125 agent steps, camera 0), and the numbers are those of a run with
/// neither: on a state run (a renderer reads the physics) and on a pixel run (the frames the agent
/// saw).
#[test]
fn outputs_change_no_number() {
    for (obs, steps, side) in [(ObsKind::State, 2000, 100), (ObsKind::Pixels, 1000, 64)] {
        let mut plain = small(Variant::RAD, obs, steps);
        if obs == ObsKind::Pixels {
            for kv in ["image_size=64", "augmentation=crop"] {
                plain.apply_set(kv).unwrap();
            }
        }
        let mut other = plain.clone();
        other.apply_set("tensorboard=false").unwrap();
        other.apply_set("eval_video=true").unwrap();
        let (d_plain, d_other) = (tmp(&format!("plain-{obs}")), tmp(&format!("other-{obs}")));
        let opts = TrainOptions::default();
        train(&mut CpuBackend::new(), &plain, &d_plain, &opts).unwrap();
        train(&mut CpuBackend::new(), &other, &d_other, &opts).unwrap();
        assert!(d_plain.join("tb").is_dir() && !d_plain.join("videos").exists());
        assert!(
            !d_other.join("tb").exists(),
            "tensorboard=false wrote events"
        );
        assert_eq!(metrics(&d_plain), metrics(&d_other), "{obs}");
        let evals = metrics(&d_other)
            .iter()
            .filter(|m| m["kind"] == "eval")
            .count();
        let mut videos: Vec<_> = std::fs::read_dir(d_other.join("videos"))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        videos.sort();
        assert_eq!(videos.len(), evals, "{obs}: {videos:?}");
        assert_eq!(videos[0], "eval-0.gif");
        assert_eq!(videos[1], "eval-1000.gif");
        for v in &videos {
            let (w, h, n) = gif_frames(&d_other.join("videos").join(v));
            assert_eq!((w as usize, h as usize, n), (side, side, 126), "{obs} {v}");
        }
        let _ = std::fs::remove_dir_all(&d_plain);
        let _ = std::fs::remove_dir_all(&d_other);
    }
}
