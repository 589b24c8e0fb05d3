//! `pcr-gpu report` and `pcr-gpu sweep` at the command line: bad input is one line and a non-zero
//! exit; synthetic runs give an index.md and PNGs; a sweep's slurm script and local skipping.
use std::path::Path;
use std::process::Output;

#[path = "../test-support/mod.rs"]
mod support;
use support::cli::bin;
use support::dirs::tmp_dir as tmp;

fn run(args: &[&str]) -> Output {
    bin().args(args).output().unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn fails(args: &[&str], needles: &[&str]) -> String {
    let o = run(args);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{args:?}: not one line: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "{args:?}: '{n}' not in: {err}");
    }
    err
}

/// `pcr-gpu report RUNS --out OUT`, which must succeed; its index.md.
fn report_ok(runs: &Path, out: &Path) -> String {
    let o = run(&[
        "report",
        &runs.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    std::fs::read_to_string(out.join("index.md")).unwrap()
}

/// ROOT/TASK/VARIANT-pixels/seedS with a config.toml of those three keys and `extra` lines.
fn run_dir(root: &Path, task: &str, variant: &str, seed: u32, extra: &str) -> std::path::PathBuf {
    let dir = root.join(format!("{task}/{variant}-pixels/seed{seed}"));
    std::fs::create_dir_all(&dir).unwrap();
    let config = format!("task = \"{task}\"\nvariant = \"{variant}\"\nseed = {seed}\n{extra}");
    std::fs::write(dir.join("config.toml"), config).unwrap();
    dir
}

fn write_run(root: &Path, variant: &str, seed: u32, truncated: bool) {
    let dir = run_dir(root, "cheetah-run", variant, seed, "");
    let mut m = String::new();
    for k in 1..=10u64 {
        let r = 100.0 * seed as f64 + k as f64;
        m.push_str(&format!(
            "{{\"kind\":\"eval\",\"env_step\":{},\"mean_return\":{r},\"returns\":[{r}]}}\n",
            k * 10_000
        ));
    }
    if truncated {
        m.push_str("{\"kind\":\"eval\",\"env_step\":11");
    }
    std::fs::write(dir.join("metrics.jsonl"), m).unwrap();
}

#[test]
fn report_bad_input_is_one_line() {
    let d = tmp("bad");
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = d.join("out");
    let e = empty.display().to_string();
    let o = out.display().to_string();
    fails(&["report", &e, "--out", &o], &[&e, "no runs found"]);
    let missing = d.join("missing").display().to_string();
    fails(
        &["report", &missing, "--out", &o],
        &[&missing, "not a directory"],
    );
    assert!(!out.exists());
}

#[test]
fn report_writes_the_tables_and_pngs() {
    let d = tmp("ok");
    let runs = d.join("runs");
    for seed in 1..=3 {
        write_run(&runs, "pcr", seed, seed == 2);
    }
    let out = d.join("out");
    let md = report_ok(&runs, &out);
    // 100k: 110, 210, 310.
    assert!(
        md.contains("| cheetah-run | 210.0 ± 100.0 (n=3) | 507 ± 52 |  |"),
        "{md}"
    );
    assert!(md.contains("truncated"));
    let png = std::fs::read(out.join("cheetah-run-pixels-returns.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn sweep_validates_emits_slurm_and_skips_finished_runs() {
    let d = tmp("sweep");
    let root = d.join("root");
    let r = root.display().to_string();
    fails(
        &[
            "sweep",
            "--tasks",
            "cheetah-rn",
            "--variants",
            "pcr",
            "--seeds",
            "1-2",
            "--out",
            &r,
            "--emit",
            "local",
        ],
        &["unknown task 'cheetah-rn'"],
    );
    fails(
        &[
            "sweep",
            "--tasks",
            "cheetah-run",
            "--variants",
            "pcr",
            "--seeds",
            "3-1",
            "--out",
            &r,
            "--emit",
            "slurm",
        ],
        &["--seeds 3-1"],
    );
    assert!(!root.exists());
    let o = run(&[
        "sweep",
        "--tasks",
        "cheetah-run,walker-walk",
        "--variants",
        "pcr,rad",
        "--seeds",
        "1-5",
        "--out",
        &r,
        "--emit",
        "slurm",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(text(&o.stdout).trim(), format!("sbatch {r}/sweep.sbatch"));
    let script = std::fs::read_to_string(root.join("sweep.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-19\n"));
    // Local: the one run is finished, so nothing is started.
    let ck = root.join("finger-spin/rad-state/seed7/checkpoints");
    std::fs::create_dir_all(&ck).unwrap();
    std::fs::write(ck.join("step-0000100000.safetensors"), b"").unwrap();
    let o = run(&[
        "sweep",
        "--tasks",
        "finger-spin",
        "--variants",
        "rad",
        "--seeds",
        "7",
        "--obs",
        "state",
        "--env-steps",
        "100000",
        "--out",
        &r,
        "--emit",
        "local",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).contains("finger-spin rad seed 7: skipped: finished"),
        "{}",
        text(&o.stdout)
    );
}

/// Synthetic runs for the statistics: two tasks; pcr with 5 seeds, rad with 4, drq with 3; 5
/// evaluation episodes each, scores in 0-1000 from a fixed generator (halves, so ties occur).
fn write_scored_runs(root: &Path) {
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 33) % 2001) as f64 / 2.0
    };
    for task in ["cheetah-run", "walker-walk"] {
        for (variant, seeds) in [("pcr", 5), ("rad", 4), ("drq", 3)] {
            for seed in 1..=seeds {
                let dir = run_dir(root, task, variant, seed, "eval_every = 50000\n");
                let mut m = String::new();
                for step in [50_000u64, 100_000] {
                    let eps: Vec<f64> = (0..5).map(|_| next()).collect();
                    let mean = eps.iter().sum::<f64>() / 5.0;
                    m.push_str(&format!(
                        "{{\"kind\":\"eval\",\"env_step\":{step},\"mean_return\":{mean},\"returns\":{eps:?}}}\n"
                    ));
                }
                std::fs::write(dir.join("metrics.jsonl"), m).unwrap();
            }
        }
    }
}

/// The report's IQMs, probabilities of improvement and their intervals, recomputed by rliable
/// itself (scripts/rliable-venv) from the scores stats.json lists.
#[test]
fn report_statistics_agree_with_rliable() {
    let d = tmp("rliable");
    let runs = d.join("runs");
    write_scored_runs(&runs);
    let out = d.join("out");
    let md = report_ok(&runs, &out);
    assert!(md.contains("## Statistics"), "{md}");
    assert!(
        md.contains("| pcr | rad | cheetah-run, walker-walk | "),
        "{md}"
    );
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stats.json")).unwrap()).unwrap();
    let step = &stats["steps"][0];
    assert_eq!(step["target"], 100_000);
    assert_eq!(step["groups"].as_array().unwrap().len(), 6);
    assert_eq!(step["improvement"].as_array().unwrap().len(), 3);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let venv = std::process::Command::new(root.join("scripts/rliable-venv"))
        .output()
        .unwrap();
    assert!(
        venv.status.success(),
        "scripts/rliable-venv: {}",
        text(&venv.stderr)
    );
    let python = Path::new(text(&venv.stdout).trim()).join("bin/python");
    let o = std::process::Command::new(python)
        .arg(root.join("report-tests/rliable_check.py"))
        .arg(out.join("stats.json"))
        .output()
        .unwrap();
    let (so, se) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "rliable_check.py: {so}{se}");
    assert!(so.contains("rliable_check: 0 disagreement(s)"), "{so}");
}

/// SIGTERM to a local sweep stops its run under way cleanly (train's exit 75, its checkpoint
/// written) and starts no other; the sweep says both and exits 75; run again, it resumes the
/// stopped run and finishes the grid.
#[test]
fn a_stopped_sweep_stops_its_run_and_goes_on_when_rerun() {
    let d = tmp("sweep-stop");
    let root = d.join("root");
    let r = root.display().to_string();
    let mut args = vec![
        "sweep",
        "--tasks",
        "cartpole-swingup",
        "--variants",
        "rad",
        "--seeds",
        "1-2",
        "--obs",
        "state",
        "--backend",
        "cpu",
        "--env-steps",
        "30000",
        "--set",
        "eval_every=5000",
        "--out",
        &r,
        "--emit",
        "local",
    ];
    args.extend_from_slice(support::cli::TINY_SETS);
    let mut child = bin()
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let seed1 = root.join("cartpole-swingup/rad-state/seed1");
    while support::cli::logged_step(&seed1) < 6000 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the sweep ended before the signal"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    support::cli::signal(child.id(), "TERM");
    let o = child.wait_with_output().unwrap();
    let (out, err) = (text(&o.stdout), text(&o.stderr));
    assert_eq!(o.status.code(), Some(75), "{out}{err}");
    assert!(
        out.contains("[1/2] cartpole-swingup rad seed 1: stopped (exit 75), resumable"),
        "{out}"
    );
    assert!(
        out.contains("[2/2] cartpole-swingup rad seed 2: not run: the sweep was stopped"),
        "{out}"
    );
    assert!(
        err.contains("sweep stopped: 2 of 2 runs stopped or not started"),
        "{err}"
    );
    assert!(err.contains("stopped at env step"), "{err}");
    let o = run(&args);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    assert!(
        out.contains("[1/2] cartpole-swingup rad seed 1: resumed, exit 0"),
        "{out}"
    );
    assert!(
        out.contains("[2/2] cartpole-swingup rad seed 2: exit 0"),
        "{out}"
    );
}
