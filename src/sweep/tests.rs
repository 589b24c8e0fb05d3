//! Seeds, grids, skipping and resuming, the Slurm script.
use super::*;

use crate::test_dirs::tmp_dir as tmp;

fn spec(root: &Path, seeds: &str, env_steps: Option<u64>) -> Spec {
    Spec::parse(SpecArgs {
        tasks: "cheetah-run,walker-walk",
        variants: "pcr,rad",
        seeds,
        obs: "pixels",
        env_steps,
        root: Some(root),
        sets: &["batch_size=128".to_string()],
        backend: None,
    })
    .unwrap()
}

#[test]
fn seeds_parse_as_ranges_and_lists() {
    assert_eq!(parse_seeds("1-5").unwrap(), vec![1, 2, 3, 4, 5]);
    assert_eq!(parse_seeds("1,3,7").unwrap(), vec![1, 3, 7]);
    assert_eq!(parse_seeds("1-3, 7").unwrap(), vec![1, 2, 3, 7]);
    assert_eq!(parse_seeds("4").unwrap(), vec![4]);
    for bad in ["", "5-1", "a", "1,,2", "1,1", "1-3,2", "-1", "1-"] {
        let e = parse_seeds(bad).unwrap_err().to_string();
        assert!(e.contains("--seeds"), "{bad}: {e}");
    }
}

#[test]
fn the_grid_and_up_front_validation() {
    let root = PathBuf::from("runs/t");
    let s = spec(&root, "1-2", Some(20_000));
    let g = s.grid();
    assert_eq!(g.len(), 8);
    assert_eq!(
        g[0],
        Job {
            task: "cheetah-run".into(),
            variant: Variant::PCR,
            seed: 1,
            dir: root.join("cheetah-run/pcr-pixels/seed1"),
        }
    );
    assert_eq!(g[3].dir, root.join("cheetah-run/rad-pixels/seed2"));
    assert_eq!(g[7].dir, root.join("walker-walk/rad-pixels/seed2"));
    assert_eq!(s.config(&g[5]).unwrap().batch_size, 128);
    assert_eq!(s.config(&g[5]).unwrap().env_steps, 20_000);
    let args = s.new_args(&g[1]).join(" ");
    assert_eq!(
        args,
        "train --task cheetah-run --variant pcr --seed 2 --obs pixels --out runs/t/cheetah-run/pcr-pixels/seed2 --set batch_size=128 --env-steps 20000"
    );
    assert_eq!(
        s.resume_args(&g[1]).join(" "),
        "train --resume runs/t/cheetah-run/pcr-pixels/seed2 --env-steps 20000"
    );
    let p = |t: &str, v: &str, sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Spec::parse(SpecArgs {
            tasks: t,
            variants: v,
            seeds: "1",
            obs: "pixels",
            sets: &sets,
            ..Default::default()
        })
        .unwrap_err()
        .to_string()
    };
    assert!(p("cheetah-rn", "pcr", &[]).contains("unknown task 'cheetah-rn'"));
    assert!(p("cheetah-run", "pcrr", &[]).contains("unknown variant 'pcrr'"));
    assert!(p("cheetah-run", "pcr", &["bach_size=1"]).contains("bach_size"));
    assert!(p("", "pcr", &[]).contains("no task"));
    assert!(p("cheetah-run", "pcr", &["seed=3"]).contains("use --seeds instead"));
    assert!(p("cheetah-run", "pcr", &["env_steps=3"]).contains("use --env-steps instead"));
    let default = Spec::parse(SpecArgs {
        tasks: "cheetah-run",
        variants: "pcr",
        seeds: "1",
        obs: "state",
        ..Default::default()
    })
    .unwrap();
    assert_eq!(
        default.grid()[0].dir,
        Path::new("runs/sweep/cheetah-run/pcr-state/seed1")
    );
}

#[test]
fn a_variant_qualified_set_reaches_only_that_variants_runs() {
    let root = tmp("qualified-sets");
    let sets: Vec<String> = [
        "image_size=80",
        "drq:image_size=64",
        "augmentation=crop",
        "drq: augmentation=shift",
    ]
    .map(str::to_string)
    .to_vec();
    let s = Spec::parse(SpecArgs {
        tasks: "cartpole-swingup",
        variants: "pcr,drq",
        seeds: "1",
        obs: "pixels",
        root: Some(&root),
        sets: &sets,
        ..Default::default()
    })
    .unwrap();
    let g = s.grid();
    let (pcr, drq) = (s.config(&g[0]).unwrap(), s.config(&g[1]).unwrap());
    assert_eq!(
        (pcr.image_size, pcr.augmentation.to_string()),
        (80, "crop".into())
    );
    assert_eq!(
        (drq.image_size, drq.augmentation.to_string()),
        (64, "shift".into())
    );
    // The variant's own layers come after the shared ones, whatever the order typed.
    assert!(s.new_args(&g[1]).join(" ").ends_with(
        "--set image_size=80 --set augmentation=crop --set image_size=64 --set augmentation=shift"
    ));
    assert!(s
        .new_args(&g[0])
        .join(" ")
        .ends_with("--set image_size=80 --set augmentation=crop"));
    // The Slurm script gives each array task its variant's layers.
    let path = write_slurm(&s, Path::new("pcr-gpu"), &root, &SlurmOptions::default()).unwrap();
    for (id, j, tail) in [
        ("0", &g[0], "--set image_size=80 --set augmentation=crop\n"),
        (
            "1",
            &g[1],
            "--set image_size=80 --set augmentation=crop --set image_size=64 --set augmentation=shift\n",
        ),
    ] {
        let (code, out) = run_task(&path, id, None);
        assert_eq!(code, Some(0), "{out}");
        let log = slurm_log(j);
        assert!(log.ends_with(tail), "{log}");
    }
    let err = |kv: &str| {
        Spec::parse(SpecArgs {
            tasks: "cartpole-swingup",
            variants: "pcr,drq",
            seeds: "1",
            obs: "pixels",
            sets: &[kv.to_string()],
            ..Default::default()
        })
        .unwrap_err()
        .to_string()
    };
    assert!(err("rad:batch_size=64").contains("rad is not among --variants"));
    assert!(err("pcrr:batch_size=64").contains("unknown variant 'pcrr'"));
    assert!(err("drq:seed=3").contains("use --seeds instead"));
    assert!(err("drq:bach_size=3").contains("bach_size"));
}

/// Runs array task `id` of the script at `path` as Slurm would, with `echo` for pcr-gpu and,
/// where `bin` is given, that folder first on PATH (a stand-in `scontrol`); returns the exit
/// code and the script's own stdout (what goes to Slurm's --output file).
fn run_task(path: &Path, id: &str, bin: Option<&Path>) -> (Option<i32>, String) {
    let mut c = Command::new("bash");
    c.arg(path)
        .env("SLURM_ARRAY_TASK_ID", id)
        .env("PCR_GPU", "echo")
        .env_remove("SLURM_RESTART_COUNT");
    match bin {
        Some(b) => {
            let path = std::env::var("PATH").unwrap_or_default();
            c.env("PATH", format!("{}:{path}", b.display()))
                .env("SLURM_ARRAY_JOB_ID", "777")
                .env("SLURM_JOB_ID", "780")
        }
        None => c
            .env_remove("SLURM_ARRAY_JOB_ID")
            .env_remove("SLURM_JOB_ID"),
    };
    let o = c.output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).to_string(),
    )
}

fn slurm_log(j: &Job) -> String {
    std::fs::read_to_string(j.dir.join("slurm.log")).unwrap_or_default()
}

#[test]
fn the_slurm_script_maps_array_ids_to_runs() {
    let root = tmp("slurm");
    let s = spec(&root, "1,3", None);
    let opts = SlurmOptions::default();
    let path = write_slurm(&s, Path::new("/opt/pcr gpu/pcr-gpu"), &root, &opts).unwrap();
    assert_eq!(path, root.join("sweep.sbatch"));
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("#SBATCH --array=0-7\n"), "{text}");
    assert!(text.contains("#SBATCH --gres=gpu:1\n"));
    assert!(text.contains("#SBATCH --cpus-per-task=8\n#SBATCH --time=48:00:00\n"));
    assert!(text.contains("#SBATCH --requeue\n#SBATCH --signal=B:USR1@180\n"));
    assert!(text.contains("#SBATCH --open-mode=append\n"));
    assert!(text.contains(&format!(
        "#SBATCH --output={}/slurm-%A_%a.out\n",
        root.display()
    )));
    assert!(text.contains("PCR_GPU=${PCR_GPU:-'/opt/pcr gpu/pcr-gpu'}"));
    let array = |name: &str| -> Vec<String> {
        let line = text
            .lines()
            .find(|l| l.starts_with(&format!("{name}=(")))
            .unwrap();
        line[name.len() + 2..line.len() - 1]
            .split_whitespace()
            .map(str::to_string)
            .collect()
    };
    let grid = s.grid();
    let (tasks, variants, seeds, dirs, names) = (
        array("TASKS"),
        array("VARIANTS"),
        array("SEEDS"),
        array("DIRS"),
        array("NAMES"),
    );
    assert_eq!(tasks.len(), 8);
    for (i, j) in grid.iter().enumerate() {
        assert_eq!(tasks[i], j.task);
        assert_eq!(variants[i], j.variant.name());
        assert_eq!(seeds[i], j.seed.to_string());
        assert_eq!(dirs[i], j.dir.display().to_string());
        assert_eq!(names[i], slurm_job_name(j));
    }
    assert_eq!(names[5], "pcr-walker-walk-pcr-s3");

    // Array task 5 with `echo` for pcr-gpu: a new run, then a resume once it has a
    // checkpoint; the command goes to DIR/slurm.log, and the --output file says where.
    let j5 = &grid[5];
    let d5 = j5.dir.display().to_string();
    let (code, out) = run_task(&path, "5", None);
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains(&format!("log: {d5}/slurm.log")), "{out}");
    assert!(!out.contains("train"), "{out}");
    let log = slurm_log(j5);
    assert!(
        log.contains(&format!(
            "train --task walker-walk --variant pcr --seed 3 --obs pixels --out {d5} --set batch_size=128\n"
        )),
        "{log}"
    );
    std::fs::create_dir_all(j5.dir.join("checkpoints")).unwrap();
    std::fs::write(j5.dir.join("checkpoints/step-0000050000.safetensors"), b"").unwrap();
    run_task(&path, "5", None);
    let log = slurm_log(j5);
    assert!(log.ends_with(&format!("train --resume {d5}\n")), "{log}");
    // Finished (the preset's 100k env steps): nothing runs.
    std::fs::write(j5.dir.join("checkpoints/step-0000100000.safetensors"), b"").unwrap();
    let (code, _) = run_task(&path, "5", None);
    assert_eq!(code, Some(0));
    let log = slurm_log(j5);
    let last = log.lines().last().unwrap();
    assert!(
        last.ends_with("finished (checkpoint at env step 100000): nothing to do"),
        "{log}"
    );
    assert_eq!(array("TARGET_STEPS")[5], "100000");
    assert_eq!(run_task(&path, "8", None).0, Some(2));
    // Three attempts, three header lines, in one file.
    assert_eq!(log.lines().filter(|l| l.starts_with("=== job ")).count(), 3);
}

#[test]
fn a_slurm_task_renames_itself_logs_each_attempt_and_restarts_a_run_without_checkpoint() {
    let root = tmp("slurm-stale");
    let s = Spec::parse(SpecArgs {
        tasks: "cartpole-swingup",
        variants: "pcr,rad",
        seeds: "1",
        obs: "state",
        env_steps: Some(2000),
        root: Some(&root),
        backend: Some(BackendKind::Cpu),
        ..Default::default()
    })
    .unwrap();
    let opts = SlurmOptions::parse(Some("2"), Some("0:30:00")).unwrap();
    let path = write_slurm(&s, Path::new("pcr-gpu"), &root, &opts).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("#SBATCH --cpus-per-task=2\n#SBATCH --time=0:30:00\n"));
    assert!(!text.contains("--gres"), "{text}");
    // A stand-in scontrol that records its arguments.
    let bin = root.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let calls = root.join("scontrol-calls");
    let fake = stand_in(
        &bin,
        "scontrol",
        &format!("echo \"$*\" >> {}", calls.display()),
    );
    let j = &s.grid()[1];
    let d = j.dir.display().to_string();
    // The task died before its first checkpoint: its folder holds only config.toml.
    std::fs::create_dir_all(&j.dir).unwrap();
    std::fs::write(j.dir.join(RUN_CONFIG_FILE), "task = \"cartpole-swingup\"\n").unwrap();
    let (code, _) = run_task(&path, "1", Some(&bin));
    assert_eq!(code, Some(0));
    assert_eq!(
        std::fs::read_to_string(&calls).unwrap(),
        "update JobId=777_1 JobName=pcr-cartpole-swingup-rad-s1\n"
    );
    let log = slurm_log(j);
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines.len(), 2, "{log}");
    assert!(
        lines[0].starts_with("=== job 780 (array 777_1, restart 0) on "),
        "{log}"
    );
    assert!(
        lines[0].ends_with(": pcr-cartpole-swingup-rad-s1 (renamed: yes)"),
        "{log}"
    );
    assert_eq!(
        lines[1],
        format!("train --resume {d} --env-steps 2000 --backend cpu")
    );
    // A second attempt (a requeue) appends to the same file; without scontrol working the
    // task still runs.
    std::fs::write(&fake, "#!/bin/bash\nexit 1\n").unwrap();
    let (code, _) = run_task(&path, "1", Some(&bin));
    assert_eq!(code, Some(0));
    let log = slurm_log(j);
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines.len(), 4, "{log}");
    assert!(lines[2].ends_with("(renamed: no)"), "{log}");
    assert_eq!(lines[3], lines[1]);
    // The other task, never started, is a new run whose folder the script creates.
    assert!(!s.grid()[0].dir.exists());
    run_task(&path, "0", None);
    assert!(slurm_log(&s.grid()[0]).contains("train --task cartpole-swingup --variant pcr"));
}

#[test]
fn slurm_cpus_and_time_are_checked() {
    assert_eq!(
        SlurmOptions::parse(None, None).unwrap(),
        SlurmOptions::default()
    );
    let o = SlurmOptions::parse(Some("16"), Some("2-12:00:00")).unwrap();
    assert_eq!((o.cpus_per_task, o.time.as_str()), (16, "2-12:00:00"));
    for t in ["48:00:00", "0:00:01", "100:59:59", "1-00:00:00"] {
        assert_eq!(parse_time(t).unwrap(), t);
    }
    for c in ["0", "-1", "x", "", "1.5", "5000"] {
        let e = SlurmOptions::parse(Some(c), None).unwrap_err().to_string();
        assert!(e.starts_with(&format!("--cpus-per-task {c}: ")), "{c}: {e}");
        assert!(!e.contains('\n'));
    }
    for t in [
        "",
        "48",
        "48:00",
        "48:0:00",
        "1:60:00",
        "1:00:60",
        "00:00:00",
        "a:00:00",
        "1-24:00:00",
        "-1:00:00",
        "1:00:00:00",
        "1h",
    ] {
        let e = SlurmOptions::parse(None, Some(t)).unwrap_err().to_string();
        assert!(e.starts_with(&format!("--time {t}: ")), "{t}: {e}");
        assert!(!e.contains('\n'));
    }
}

#[test]
fn local_mode_skips_finished_runs_and_resumes_partial_ones() {
    let root = tmp("local");
    let s = Spec::parse(SpecArgs {
        tasks: "cheetah-run",
        variants: "pcr",
        seeds: "1-4",
        obs: "pixels",
        env_steps: Some(100_000),
        root: Some(&root),
        backend: Some(BackendKind::Cpu),
        ..Default::default()
    })
    .unwrap();
    let g = s.grid();
    let ck = |j: &Job, step: u64| {
        let d = j.dir.join("checkpoints");
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join(checkpoint::file_name(step)), b"").unwrap();
    };
    ck(&g[0], 100_000); // finished
    ck(&g[1], 50_000); // partial
    std::fs::create_dir_all(&g[3].dir).unwrap();
    std::fs::write(g[3].dir.join("config.toml"), "task = \"cheetah-run\"\n").unwrap(); // stale
    assert_eq!(state(&g[0].dir, 100_000).unwrap(), State::Finished(100_000));
    assert_eq!(state(&g[1].dir, 100_000).unwrap(), State::Partial(50_000));
    assert_eq!(state(&g[2].dir, 100_000).unwrap(), State::New);
    assert_eq!(state(&g[3].dir, 100_000).unwrap(), State::Stale);
    // `echo` stands in for pcr-gpu; with 2 jobs each run's output goes to DIR/train.log.
    let r = run_local(&s, Path::new("echo"), 2, None).unwrap();
    let outcomes: Vec<&Outcome> = r.iter().map(|x| &x.1).collect();
    assert_eq!(outcomes[0], &Outcome::Skipped(100_000));
    assert_eq!(
        outcomes[1],
        &Outcome::Ran {
            resumed: true,
            code: Some(0)
        }
    );
    assert_eq!(
        outcomes[2],
        &Outcome::Ran {
            resumed: false,
            code: Some(0)
        }
    );
    // The stale run starts afresh through --resume.
    assert_eq!(
        outcomes[3],
        &Outcome::Ran {
            resumed: false,
            code: Some(0)
        }
    );
    assert!(outcomes[3].ok() && outcomes[0].ok());
    assert!(!g[0].dir.join("train.log").exists());
    let log = |j: &Job| std::fs::read_to_string(j.dir.join("train.log")).unwrap();
    assert_eq!(
        log(&g[1]),
        format!(
            "train --resume {} --env-steps 100000 --backend cpu\n",
            g[1].dir.display()
        )
    );
    assert!(log(&g[2]).starts_with("train --task cheetah-run --variant pcr --seed 3"));
    assert!(log(&g[3]).starts_with(&format!("train --resume {}", g[3].dir.display())));
    // A failing command is reported as such.
    let r = run_local(&s, Path::new("false"), 1, None).unwrap();
    assert_eq!(
        r[1].1,
        Outcome::Ran {
            resumed: true,
            code: Some(1)
        }
    );
}

/// An array task whose train stops cleanly (exit 75: Slurm's USR1 before the time limit, or a
/// preemption) is requeued to resume; a signal to the batch shell reaches train as SIGTERM.
#[test]
fn a_stopped_array_task_requeues_itself() {
    let root = tmp("slurm-stop");
    let s = spec(&root, "1", None);
    let path = write_slurm(&s, Path::new("pcr-gpu"), &root, &SlurmOptions::default()).unwrap();
    let bin = root.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let calls = root.join("scontrol-calls");
    stand_in(
        &bin,
        "scontrol",
        &format!("echo \"$*\" >> {}", calls.display()),
    );
    // A stand-in train that stops cleanly on SIGTERM, as train does, after its step.
    let train = stand_in(
        &bin,
        "train",
        "trap 'echo got TERM; exit 75' TERM\nwhile true; do sleep 0.05; done",
    );
    let path_env = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut task = Command::new("bash")
        .arg(&path)
        .env("SLURM_ARRAY_TASK_ID", "0")
        .env("SLURM_ARRAY_JOB_ID", "777")
        .env("SLURM_JOB_ID", "778")
        .env("PCR_GPU", &train)
        .env("PATH", path_env)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let j = &s.grid()[0];
    // The batch shell is up once its log names the job.
    while !slurm_log(j).contains("=== job 778") {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    let pid = task.id().to_string();
    assert!(Command::new("kill")
        .args(["-USR1", &pid])
        .status()
        .unwrap()
        .success());
    let status = task.wait().unwrap();
    let log = slurm_log(j);
    assert_eq!(status.code(), Some(75), "{log}");
    assert!(log.contains("got TERM"), "{log}");
    assert!(log.contains("stopped (exit 75) at "), "{log}");
    assert!(log.contains("requeueing 777_0 to resume"), "{log}");
    let calls = std::fs::read_to_string(&calls).unwrap();
    assert!(calls.lines().any(|l| l == "requeue 777_0"), "{calls}");
}

/// An executable bash script `bin/NAME` running `body`: a stand-in for a command.
fn stand_in(bin: &Path, name: &str, body: &str) -> std::path::PathBuf {
    let p = bin.join(name);
    std::fs::write(&p, format!("#!/bin/bash\n{body}\n")).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    p
}
