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

fn write_run(root: &Path, variant: &str, seed: u32, truncated: bool) {
    let dir = root.join(format!("cheetah-run/{variant}-pixels/seed{seed}"));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("config.toml"),
        format!("task = \"cheetah-run\"\nvariant = \"{variant}\"\nseed = {seed}\n"),
    )
    .unwrap();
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
    let o = run(&[
        "report",
        &runs.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let md = std::fs::read_to_string(out.join("index.md")).unwrap();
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
