//! `pcr-gpu train` and `pcr-gpu eval` on bad input: a one-line error naming the fix, a non-zero
//! exit, and the run directory left as it was. And `eval` on a good run.
use super::run::{metrics, tmp};
use std::collections::BTreeMap;
use std::path::Path;

use crate::support::cli::bin;

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    if !dir.exists() {
        return out;
    }
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.display().to_string(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// Runs and expects failure with one error line containing every `needles`.
fn fails(args: &[&str], needles: &[&str]) -> String {
    fails_with(&[], args, needles)
}

/// As [`fails`], with environment variables set.
fn fails_with(env: &[(&str, &str)], args: &[&str], needles: &[&str]) -> String {
    let o = bin().envs(env.iter().copied()).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "{args:?} succeeded:\n{err}");
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(errors.len(), 1, "{args:?}: stderr:\n{err}");
    for n in needles {
        assert!(
            errors[0].contains(n),
            "{args:?}: '{n}' not in: {}",
            errors[0]
        );
    }
    errors[0].to_string()
}

/// A command's stdout as one JSON value per line.
fn json_lines(o: &std::process::Output) -> Vec<serde_json::Value> {
    std::str::from_utf8(&o.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

const SMALL: &[&str] = &[
    "--backend",
    "cpu",
    "--obs",
    "state",
    "--set",
    "eval_every=1000",
    "--set",
    "checkpoint_every=1000",
];

/// A finished small run of `env_steps` in a fresh scratch folder `name`: (the folder, as text).
fn small_run_in(name: &str, env_steps: &str) -> (std::path::PathBuf, String) {
    let dir = tmp(name);
    let out = dir.display().to_string();
    small_run(&out, env_steps);
    (dir, out)
}

/// A finished small run of `env_steps` into `out`.
fn small_run(out: &str, env_steps: &str) {
    let ok = bin()
        .args(small_args(out, &["--env-steps", env_steps]))
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
}

fn small_args<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec!["train", "--task", "cartpole-swingup", "--out", out];
    v.extend_from_slice(SMALL);
    v.extend_from_slice(crate::support::cli::TINY_SETS);
    v.extend_from_slice(extra);
    v
}

#[test]
fn bad_train_input_is_one_line_and_touches_nothing() {
    let dir = tmp("cli-bad");
    let out = dir.display().to_string();
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["train", "--task", "dog-run", "--out", &out],
            vec!["dog-run", "did you mean", "cartpole-swingup"],
        ),
        (
            small_args(&out, &["--variant", "spr"]),
            vec!["spr", "pcr-no-cons", "drq, curl"],
        ),
        (
            vec![
                "train",
                "--task",
                "cartpole-swingup",
                "--out",
                &out,
                "--obs",
                "depth",
            ],
            vec!["depth", "pixels"],
        ),
        (
            small_args(&out, &["--set", "batch_size=0"]),
            vec!["batch_size"],
        ),
        (small_args(&out, &["--set", "lr=-1"]), vec!["lr"]),
        (
            small_args(&out, &["--set", "lamda_pred=1"]),
            vec!["lamda_pred", "lambda_pred"],
        ),
        (small_args(&out, &["--set", "discount"]), vec!["discount"]),
        (
            small_args(&out, &["--set", "camera=9"]),
            vec!["camera = 9", "0..=1", "cartpole-swingup"],
        ),
        (
            small_args(&out, &["--variant", "rad", "--set", "lambda_pred=1"]),
            vec!["lambda_pred", "rad"],
        ),
    ];
    for (args, needles) in cases {
        fails(&args, &needles);
        assert!(!dir.exists(), "{args:?} created {out}");
    }
}

/// The GPU backend's environment switches, read when it opens: a bad value stops the start with one
/// line naming the variable and what it takes.
/// `devices` names the build's backends; WGPU_BACKEND=gl finds llvmpipe through EGL, headless;
/// a backend the build lacks is one line; Mesa's XDG_RUNTIME_DIR complaint never reaches stderr.
#[test]
fn devices_names_the_backends_and_gl_finds_llvmpipe() {
    let run = |backend: Option<&str>| {
        let mut c = bin();
        c.arg("devices")
            .env_remove("XDG_RUNTIME_DIR")
            .env_remove("WGPU_BACKEND");
        if let Some(b) = backend {
            c.env("WGPU_BACKEND", b);
        }
        c.output().unwrap()
    };
    let o = run(None);
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{err}");
    assert!(out.contains("wgpu backends in this build: vulkan, gl; searched: vulkan, then gl where none is found"), "{out}");
    assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
    let o = run(Some("gl"));
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{err}");
    assert!(out.contains("searched: gl (WGPU_BACKEND)"), "{out}");
    assert!(
        out.lines()
            .any(|l| l.starts_with("* llvmpipe") && l.contains("[Gl Cpu]")),
        "{out}"
    );
    assert!(err.trim().is_empty(), "{err}");
    fails_with(
        &[("WGPU_BACKEND", "dx12")],
        &["devices"],
        &["no GPU adapter found", "dx12 (not in this build)"],
    );
}

#[test]
fn bad_gpu_switches_are_one_line() {
    let args = [
        "bench",
        "update",
        "--batch",
        "2",
        "--image-size",
        "84",
        "--iters",
        "1",
    ];
    for (var, val, want) in [
        ("PCR_KERNELS", "v3", "direct or gemm"),
        ("PCR_KERNELS", "v1", "use direct (was v1)"),
        ("PCR_MATMUL", "fast", "gemm"),
        ("PCR_SPLIT_MIN_K", "lots", "whole number"),
        ("PCR_CONV_DW_SPLITS", "-1", "whole number"),
        ("PCR_TUNING", "max", "gpu"),
    ] {
        fails_with(&[(var, val)], &args, &[&format!("{var}={val}"), want]);
    }
}

#[test]
fn resume_and_eval_refuse_missing_or_corrupt_checkpoints() {
    let dir = tmp("cli-resume");
    let out = dir.display().to_string();
    // A finished run of 1000 env steps (8 agent steps an env... 125 per episode, one episode).
    small_run(&out, "1000");
    // The same directory again without --resume.
    let snap = snapshot(&dir);
    fails(
        &small_args(&out, &["--env-steps", "1000"]),
        &["--resume", &out],
    );
    assert_eq!(snapshot(&dir), snap, "a refused run changed the directory");

    // eval on the good run: deterministic, a GIF.
    let gif = dir.join("eval.gif");
    let e = bin()
        .args(["eval", "--run", &out, "--episodes", "1", "--gif"])
        .arg(&gif)
        .output()
        .unwrap();
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let v: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    assert!(v["mean_return"].as_f64().unwrap().is_finite());
    let bytes = std::fs::read(&gif).unwrap();
    assert!(bytes.starts_with(b"GIF89a") && bytes.len() > 1000, "GIF");
    std::fs::remove_file(&gif).unwrap();
    // --views needs a pixel run.
    fails(
        &["eval", "--run", &out, "--views", "/tmp/never.png"],
        &["--views needs a pixel run"],
    );
    assert!(!Path::new("/tmp/never.png").exists());
    let snap = snapshot(&dir);

    // A corrupt checkpoint: one flipped byte near the end (in the data).
    let ck = pcr_gpu::checkpoint::latest(&dir).unwrap().unwrap();
    let mut bytes = std::fs::read(&ck).unwrap();
    let k = bytes.len() - 10;
    bytes[k] ^= 0x40;
    std::fs::write(&ck, &bytes).unwrap();
    let snap_bad = snapshot(&dir);
    assert_ne!(snap, snap_bad);
    fails(
        &["train", "--resume", &out, "--env-steps", "2000"],
        &["corrupt"],
    );
    assert_eq!(
        snapshot(&dir),
        snap_bad,
        "a refused resume changed the directory"
    );
    fails(&["eval", "--run", &out], &["corrupt"]);

    // No checkpoint at all (a run stopped before its first): resuming starts it afresh, and it
    // ends with the metrics of the first attempt (the wall-clock field aside).
    let first = metrics(&dir);
    std::fs::remove_file(&ck).unwrap();
    let again = bin().args(["train", "--resume", &out]).output().unwrap();
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success(), "{err}");
    assert!(
        err.contains("no checkpoint yet") && err.contains("afresh"),
        "{err}"
    );
    assert_eq!(metrics(&dir), first, "the run started afresh");
    // Not a run directory.
    let empty = tmp("cli-empty");
    std::fs::create_dir_all(&empty).unwrap();
    fails(
        &["train", "--resume", &empty.display().to_string()],
        &["config.toml"],
    );
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&empty);
}

/// `--resume` of a run whose newest checkpoint is corrupt resumes by itself from the newest good
/// one, with one warning line naming both, the bad one set aside as NAME.corrupt; the run then
/// ends with the uninterrupted run's metrics (a requeued Slurm task cannot be asked to delete it).
#[test]
fn resume_passes_over_a_corrupt_newest_checkpoint() {
    let (dir, out) = small_run_in("cli-fallback", "2000");
    let whole = metrics(&dir);
    let all = pcr_gpu::checkpoint::newest_first(&dir).unwrap();
    assert_eq!(all.len(), 2, "checkpoints at 1000 and 2000: {all:?}");
    let (newest, older) = (&all[0], &all[1]);
    let mut bytes = std::fs::read(newest).unwrap();
    let k = bytes.len() - 10;
    bytes[k] ^= 0x40;
    std::fs::write(newest, &bytes).unwrap();
    let again = bin().args(["train", "--resume", &out]).output().unwrap();
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success(), "{err}");
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    let w = warnings[0];
    assert!(
        w.contains("corrupt checkpoint") && !w.contains("delete it"),
        "{w}"
    );
    assert!(w.contains(&newest.display().to_string()), "{w}");
    assert!(
        w.contains(&format!("resuming from {}", older.display())),
        "{w}"
    );
    let mut aside = newest.as_os_str().to_owned();
    aside.push(".corrupt");
    assert_eq!(
        std::fs::read(&aside).unwrap(),
        bytes,
        "the bad one is kept aside"
    );
    assert_eq!(metrics(&dir), whole, "resumed from 1000, the same run");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A checkpoint write that fails (a full disk, through PCR_FAULT_CHECKPOINT_AT) stops the run
/// with one line naming the file and the OS error; the checkpoint before it and metrics.jsonl
/// stay readable, and `--resume` continues from it to the uninterrupted run's metrics.
#[test]
fn a_failed_checkpoint_write_loses_nothing() {
    let (whole_dir, _) = small_run_in("cli-fault-whole", "3000");
    let dir = tmp("cli-fault");
    let out = dir.display().to_string();
    let err = fails_with(
        &[("PCR_FAULT_CHECKPOINT_AT", "2000")],
        &small_args(&out, &["--env-steps", "3000"]),
        &[
            "step-0000002000.safetensors",
            "cannot write the checkpoint",
            "os error 28",
        ],
    );
    assert!(err.contains("No space left on device"), "{err}");
    let left = pcr_gpu::checkpoint::newest_first(&dir).unwrap();
    assert_eq!(
        left.len(),
        1,
        "only the checkpoint before the failed one: {left:?}"
    );
    assert!(left[0].ends_with("step-0000001000.safetensors"));
    pcr_gpu::checkpoint::Checkpoint::load(&left[0]).expect("the last good checkpoint loads");
    let stray: Vec<_> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(stray.is_empty(), "no temp file left: {stray:?}");
    let before = metrics(&dir);
    assert!(
        before.iter().any(|m| m["env_step"] == 2000),
        "metrics kept to the fault"
    );
    let again = bin().args(["train", "--resume", &out]).output().unwrap();
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert_eq!(
        metrics(&dir),
        metrics(&whole_dir),
        "resumed to the uninterrupted run"
    );
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&whole_dir);
}

/// `eval --views` on a pixel run: a PNG of the batch the next update would draw, a row per sample
/// and a tile per stacked frame of the observation and of the next observation.
#[test]
fn eval_views_writes_the_augmented_batch_as_a_png() {
    let dir = tmp("cli-views");
    let out = dir.display().to_string();
    let mut args = vec!["train", "--task", "cartpole-swingup", "--out", &out];
    args.extend_from_slice(&SMALL[..2]);
    args.extend_from_slice(&SMALL[4..]);
    args.extend_from_slice(crate::support::cli::TINY_SETS);
    args.extend_from_slice(&[
        "--env-steps",
        "1000",
        "--set",
        "num_filters=4",
        "--set",
        "image_size=40",
        "--set",
        "augmentation=crop",
    ]);
    let ok = bin().args(&args).output().unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let png = dir.join("views.png");
    let e = bin()
        .args([
            "eval",
            "--run",
            &out,
            "--episodes",
            "1",
            "--view-samples",
            "3",
            "--views",
        ])
        .arg(&png)
        .output()
        .unwrap();
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
    let dim = |k: usize| u32::from_be_bytes(bytes[k..k + 4].try_into().unwrap());
    // Crop 40 -> 24: 6 tiles of 24 across, 3 samples down.
    assert_eq!((dim(16), dim(20)), (6 * 24, 3 * 24));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `parity-export`: an unknown variant is one line naming the variants and writes nothing; a
/// known one writes the file it prints, with the batch, both states and the update's metadata.
#[test]
fn parity_export_writes_one_file_and_refuses_an_unknown_variant() {
    let dir = tmp("cli-parity");
    let out = dir.display().to_string();
    let args = ["parity-export", "--variant", "drqq", "--out", &out];
    fails(&args, &["drqq", "drq, curl"]);
    assert!(!dir.exists(), "a refused export wrote {out}");
    let o = bin()
        .args(["parity-export", "--variant", "curl", "--out", &out])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let path = String::from_utf8_lossy(&o.stdout).trim().to_string();
    let ck = pcr_gpu::checkpoint::Checkpoint::load(Path::new(&path)).unwrap();
    for name in [
        "batch.obs.0",
        "batch.positive",
        "batch.eps.actor",
        "before.agent.aux.params",
        "after.agent.aux.enc_m",
        "after.agent.critic_target.params",
    ] {
        assert!(ck.has(name), "{name} missing from {path}");
    }
    let meta: serde_json::Value = serde_json::from_str(ck.meta("parity").unwrap()).unwrap();
    assert_eq!(meta["variant"], "curl");
    assert!(meta["stats"]["terms"]["curl_loss"]
        .as_f64()
        .unwrap()
        .is_finite());
    let before = ck.f32("before.agent.critic.params").unwrap();
    let after = ck.f32("after.agent.critic.params").unwrap();
    assert_ne!(before, after, "the update moved the critic");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tasks_lists_every_task_with_its_sizes_and_marks_the_papers_six() {
    use pcr_gpu::env::{PAPER_TASKS, TASKS};
    let o = bin().args(["tasks", "--json"]).output().unwrap();
    assert!(o.status.success());
    let rows = json_lines(&o);
    let names: Vec<&str> = rows.iter().map(|r| r["task"].as_str().unwrap()).collect();
    assert_eq!(names, TASKS);
    for r in &rows {
        let t = r["task"].as_str().unwrap();
        assert_eq!(
            r["paper"].as_bool().unwrap(),
            PAPER_TASKS.contains(&t),
            "{t}"
        );
        let repeat = pcr_gpu::config::task_preset(t).unwrap().action_repeat;
        assert_eq!(r["action_repeat"].as_u64().unwrap(), repeat as u64, "{t}");
        assert!(r["action_dim"].as_u64().unwrap() >= 1, "{t}");
        // Camera 0 but for quadruped's 2, the camera DrQ, DrQ-v2 and Dreamer render.
        let camera = if t.starts_with("quadruped-") { 2 } else { 0 };
        assert_eq!(r["camera"].as_u64(), Some(camera), "{t}");
    }
    // Sizes from the models themselves: spot checks against dm_control's specs.
    let by = |t: &str| rows.iter().find(|r| r["task"] == t).unwrap().clone();
    assert_eq!(
        (
            by("walker-run")["action_dim"].as_u64(),
            by("walker-run")["obs_dim"].as_u64()
        ),
        (Some(6), Some(24))
    );
    assert_eq!(
        (
            by("hopper-hop")["action_dim"].as_u64(),
            by("hopper-hop")["obs_dim"].as_u64()
        ),
        (Some(4), Some(15))
    );
    assert_eq!(by("finger-turn_hard")["obs_dim"].as_u64(), Some(12));
    assert_eq!(
        (
            by("quadruped-run")["action_dim"].as_u64(),
            by("quadruped-run")["obs_dim"].as_u64()
        ),
        (Some(12), Some(78))
    );
    let o = bin().arg("tasks").output().unwrap();
    let text = String::from_utf8(o.stdout).unwrap();
    assert_eq!(text.lines().count(), TASKS.len() + 1, "{text}");
    let marked = text
        .lines()
        .filter(|l| l.starts_with("* ") && !l.contains("paper's"))
        .count();
    assert_eq!(marked, PAPER_TASKS.len(), "{text}");
}

/// `bench env --trials 3`: one line per mode, each with the three trials' rates and their median.
#[test]
fn bench_env_gives_the_median_of_its_trials() {
    let o = bin()
        .args([
            "bench",
            "env",
            "--task",
            "cartpole-swingup",
            "--steps",
            "50",
            "--pixel-steps",
            "2",
            "--trials",
            "3",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = json_lines(&o);
    let modes: Vec<&str> = rows.iter().map(|r| r["mode"].as_str().unwrap()).collect();
    assert_eq!(modes, ["state", "pixels"]);
    for r in &rows {
        assert_eq!(r["trials"].as_u64(), Some(3));
        let mut rates: Vec<f64> = r["trial_rates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        rates.sort_by(f64::total_cmp);
        assert_eq!(rates.len(), 3);
        assert!(rates[0] > 0.0);
        assert_eq!(r["control_steps_per_s"].as_f64(), Some(rates[1]));
    }
    fails(&["bench", "env", "--trials", "0"], &["--trials"]);
}

#[test]
fn fingerprint_repeats_across_processes_and_against_names_what_differs() {
    let dir = tmp("fingerprint");
    std::fs::create_dir_all(&dir).unwrap();
    let run = |args: &[&str]| bin().arg("fingerprint").args(args).output().unwrap();
    let json = |o: &std::process::Output| -> serde_json::Value {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    // The update digests cost seconds (each agent's orthogonal initialisation): asked once.
    let a = json(&run(&[
        "--parts",
        "libm,matmul,physics,update",
        "--batch",
        "2",
        "--json",
    ]));
    let b = json(&run(&["--parts", "libm,matmul,physics", "--json"]));
    assert_eq!(a["host"], b["host"]);
    let (da, db) = (
        a["digests"].as_object().unwrap(),
        b["digests"].as_object().unwrap(),
    );
    assert_eq!(
        da.len(),
        db.len() + 2 * pcr_gpu::config::Variant::all().len()
    );
    for (k, v) in db {
        assert_eq!(da[k], *v, "{k}: two processes, two digests");
    }
    // The command prints what the library computes, for every part asked and no other.
    let d = a["digests"].as_object().unwrap();
    for (k, v) in pcr_gpu::fingerprint::libm_digests()
        .into_iter()
        .chain(pcr_gpu::fingerprint::matmul_digests())
    {
        assert_eq!(d[&k], v, "{k}");
    }
    assert!(d.contains_key("physics.cheetah-run") && d.contains_key("update.drq.b2"));
    assert!(!d.keys().any(|k| k.starts_with("render.")), "{d:?}");
    assert_eq!(
        a["host"],
        serde_json::to_value(pcr_gpu::fingerprint::Host::detect()).unwrap()
    );
    let saved = dir.join("here.json");
    std::fs::write(&saved, serde_json::to_string(&a).unwrap()).unwrap();
    let same = run(&["--parts", "libm", "--against", saved.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&same.stdout).to_string();
    assert!(same.status.success(), "{text}");
    assert!(text.contains("15 of 15 digests agree"), "{text}");
    // One digest changed: that line says so, and the exit is 1.
    let mut other = a.clone();
    other["digests"]["libm.f32.tanh"] = "0000000000000000".into();
    other["host"]["libc"] = "glibc 0.0".into();
    std::fs::write(&saved, serde_json::to_string(&other).unwrap()).unwrap();
    let differs = run(&["--parts", "libm", "--against", saved.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&differs.stdout).to_string();
    assert_eq!(differs.status.code(), Some(1), "{text}");
    let flagged: Vec<&str> = text.lines().filter(|l| l.contains("DIFFERS")).collect();
    assert_eq!(flagged.len(), 1, "{text}");
    assert!(flagged[0].starts_with("libm.f32.tanh"), "{text}");
    assert!(
        text.contains("host libc") && text.contains("14 of 15"),
        "{text}"
    );
    // Bad input: one line naming the fix.
    fails(
        &["fingerprint", "--parts", "libm,gemv"],
        &["unknown part", "matmul"],
    );
    let missing = dir.join("missing.json");
    fails(
        &[
            "fingerprint",
            "--parts",
            "libm",
            "--against",
            missing.to_str().unwrap(),
        ],
        &["reading --against"],
    );
    std::fs::write(&saved, "{\"a\": 1}").unwrap();
    fails(
        &[
            "fingerprint",
            "--parts",
            "libm",
            "--against",
            saved.to_str().unwrap(),
        ],
        &["not a fingerprint", "--json"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}
