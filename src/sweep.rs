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
use std::sync::Mutex;

/// The default sweep root.
pub const DEFAULT_ROOT: &str = "runs/sweep";

/// Parses `--seeds`: `1-5` (inclusive), `1,3,7`, or a mix (`1-3,7`); no duplicates.
pub fn parse_seeds(s: &str) -> Result<Vec<u32>> {
    let bad = |why: &str| Error::Config(format!("--seeds {s}: {why} (expected e.g. 1-5 or 1,3,7)"));
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim) {
        if part.is_empty() {
            return Err(bad("an empty item"));
        }
        let num = |t: &str| {
            t.trim()
                .parse::<u32>()
                .map_err(|_| bad(&format!("'{t}' is not a non-negative integer")))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    return Err(bad(&format!("the range {a}-{b} is empty")));
                }
                if b - a >= 10_000 {
                    return Err(bad("a range of more than 10000 seeds"));
                }
                out.extend(a..=b);
            }
            None => out.push(num(part)?),
        }
    }
    let mut sorted = out.clone();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(bad(&format!("seed {} appears twice", w[0])));
    }
    Ok(out)
}

/// Splits a comma-separated list, dropping empty items and duplicates (order kept).
pub fn parse_list(s: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for t in s.split(',').map(str::trim).filter(|t| !t.is_empty()) {
        if !out.iter().any(|o| o == t) {
            out.push(t.to_string());
        }
    }
    out
}

/// What to sweep.
#[derive(Clone, Debug)]
pub struct Spec {
    pub tasks: Vec<String>,
    pub variants: Vec<Variant>,
    pub seeds: Vec<u32>,
    pub obs: ObsKind,
    /// None: the preset's (or a `--set env_steps=`).
    pub env_steps: Option<u64>,
    pub root: PathBuf,
    /// `--set key=value`, passed to every new run.
    pub sets: Vec<String>,
    /// None: the preset's.
    pub backend: Option<BackendKind>,
}

/// A sweep's command line as typed (`pcr-gpu sweep`'s flags), for [`Spec::parse`].
#[derive(Clone, Copy, Debug, Default)]
pub struct SpecArgs<'a> {
    /// Comma-separated tasks.
    pub tasks: &'a str,
    /// Comma-separated variants.
    pub variants: &'a str,
    /// `1-5` or `1,3,7`.
    pub seeds: &'a str,
    pub obs: &'a str,
    pub env_steps: Option<u64>,
    pub root: Option<&'a Path>,
    /// `--set key=value` layers for every run.
    pub sets: &'a [String],
    pub backend: Option<BackendKind>,
}

impl Spec {
    /// Parses and validates the CLI's strings: unknown tasks, variants, seeds or `--set` keys
    /// fail here, before anything runs.
    pub fn parse(args: SpecArgs) -> Result<Spec> {
        let SpecArgs {
            tasks,
            variants,
            seeds,
            obs,
            env_steps,
            root,
            sets,
            backend,
        } = args;
        let tasks = parse_list(tasks);
        if tasks.is_empty() {
            return Err(Error::Config("--tasks: no task given".into()));
        }
        for t in &tasks {
            if !crate::env::TASKS.contains(&t.as_str()) {
                return Err(Error::Config(format!(
                    "--tasks: unknown task '{t}': must be one of {}",
                    crate::env::TASKS.join(", ")
                )));
            }
        }
        let variants = parse_list(variants)
            .iter()
            .map(|v| {
                v.parse::<Variant>()
                    .map_err(|e| Error::Config(format!("--variants: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        if variants.is_empty() {
            return Err(Error::Config("--variants: no variant given".into()));
        }
        let obs: ObsKind = obs
            .parse()
            .map_err(|e| Error::Config(format!("--obs: {e}")))?;
        for kv in sets {
            let key = kv.split_once('=').map_or(kv.as_str(), |(k, _)| k).trim();
            if ["task", "variant", "seed", "obs", "env_steps", "backend"].contains(&key) {
                return Err(Error::Config(format!(
                    "--set {kv}: the sweep sets {key} itself; use --{} instead",
                    match key {
                        "task" => "tasks",
                        "variant" => "variants",
                        "seed" => "seeds",
                        "env_steps" => "env-steps",
                        k => k,
                    }
                )));
            }
        }
        if env_steps == Some(0) {
            return Err(Error::Config("--env-steps must be positive".into()));
        }
        let spec = Spec {
            tasks,
            variants,
            seeds: parse_seeds(seeds)?,
            obs,
            env_steps,
            root: root.map_or_else(|| PathBuf::from(DEFAULT_ROOT), Path::to_path_buf),
            sets: sets.to_vec(),
            backend,
        };
        for job in spec.grid() {
            spec.config(&job)?;
        }
        Ok(spec)
    }

    /// Every (task, variant, seed), tasks outermost, seeds innermost.
    pub fn grid(&self) -> Vec<Job> {
        let mut out = Vec::new();
        for t in &self.tasks {
            for &v in &self.variants {
                for &s in &self.seeds {
                    out.push(Job {
                        dir: self
                            .root
                            .join(t)
                            .join(format!("{v}-{}", self.obs))
                            .join(format!("seed{s}")),
                        task: t.clone(),
                        variant: v,
                        seed: s,
                    });
                }
            }
        }
        out
    }

    /// The configuration `pcr-gpu train` will build for a new run of `job` (validated).
    pub fn config(&self, job: &Job) -> Result<Config> {
        let mut cfg = Config::preset(&job.task, job.variant, self.obs)?;
        for kv in &self.sets {
            cfg.apply_set(kv)?;
        }
        cfg.seed = job.seed;
        if let Some(n) = self.env_steps {
            cfg.env_steps = n;
        }
        if let Some(b) = self.backend {
            cfg.backend = b;
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// The options passed both to new runs and to resumed ones.
    fn common_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        if let Some(n) = self.env_steps {
            a.extend(["--env-steps".to_string(), n.to_string()]);
        }
        if let Some(b) = self.backend {
            a.extend(["--backend".to_string(), b.to_string()]);
        }
        a
    }

    /// `train` arguments for a new run of `job`.
    pub fn new_args(&self, job: &Job) -> Vec<String> {
        let mut a: Vec<String> = [
            "train",
            "--task",
            &job.task,
            "--variant",
            job.variant.name(),
            "--seed",
            &job.seed.to_string(),
            "--obs",
            self.obs.name(),
            "--out",
            &job.dir.display().to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        for kv in &self.sets {
            a.extend(["--set".to_string(), kv.clone()]);
        }
        a.extend(self.common_args());
        a
    }

    /// `train` arguments to continue `job`'s run from its last checkpoint.
    pub fn resume_args(&self, job: &Job) -> Vec<String> {
        let mut a = vec![
            "train".to_string(),
            "--resume".to_string(),
            job.dir.display().to_string(),
        ];
        a.extend(self.common_args());
        a
    }
}

/// One run of the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    pub task: String,
    pub variant: Variant,
    pub seed: u32,
    pub dir: PathBuf,
}

impl Job {
    pub fn name(&self) -> String {
        format!("{} {} seed {}", self.task, self.variant, self.seed)
    }
}

/// Where a run directory stands.
#[derive(Clone, Debug, PartialEq)]
pub enum State {
    /// Nothing there yet.
    New,
    /// A checkpoint at this env step, short of the target.
    Partial(u64),
    /// A checkpoint at or past the target env step.
    Finished(u64),
    /// A config.toml but no checkpoint (the run died before its first checkpoint).
    Stale,
}

/// The state of `dir` for a target of `env_steps`, from the newest checkpoint's file name.
pub fn state(dir: &Path, env_steps: u64) -> Result<State> {
    match checkpoint::latest(dir)? {
        Some(p) => {
            let step = p
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_prefix("step-"))
                .and_then(|n| n.strip_suffix(".safetensors"))
                .and_then(|n| n.parse::<u64>().ok())
                .unwrap_or(0);
            Ok(if step >= env_steps {
                State::Finished(step)
            } else {
                State::Partial(step)
            })
        }
        None if dir.join(RUN_CONFIG_FILE).exists() => Ok(State::Stale),
        None => Ok(State::New),
    }
}

/// How one run of a local sweep ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Skipped(u64),
    Ran {
        resumed: bool,
        code: Option<i32>,
    },
    /// Not started: the reason.
    Refused(String),
}

impl Outcome {
    pub fn ok(&self) -> bool {
        matches!(
            self,
            Outcome::Skipped(_) | Outcome::Ran { code: Some(0), .. }
        )
    }
}

/// Runs the grid with `exe` (the `pcr-gpu` binary), at most `jobs` at once. Prints one line per
/// run as it ends; returns each job's outcome in grid order. With `jobs > 1` each run's output
/// goes to `DIR/train.log` (appended); with one, to this process's terminal.
pub fn run_local(spec: &Spec, exe: &Path, jobs: usize) -> Result<Vec<(Job, Outcome)>> {
    let grid = spec.grid();
    let total = grid.len();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Outcome>>> = Mutex::new(vec![None; total]);
    let jobs = jobs.clamp(1, total.max(1));
    let work = || loop {
        let i = next.fetch_add(1, Ordering::SeqCst);
        let Some(job) = grid.get(i) else { break };
        let outcome = run_one(spec, job, exe, jobs > 1);
        let line = match &outcome {
            Outcome::Skipped(s) => format!("skipped: finished (checkpoint at env step {s})"),
            Outcome::Ran { resumed, code } => format!(
                "{}exit {}",
                if *resumed { "resumed, " } else { "" },
                code.map_or("by signal".to_string(), |c| c.to_string())
            ),
            Outcome::Refused(why) => format!("not run: {why}"),
        };
        println!(
            "[{}/{total}] {}: {line} ({})",
            i + 1,
            job.name(),
            job.dir.display()
        );
        results.lock().expect("results lock")[i] = Some(outcome);
    };
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(work);
        }
    });
    let results = results.into_inner().expect("results lock");
    Ok(grid
        .into_iter()
        .zip(results)
        .map(|(j, o)| {
            let o = o.unwrap_or_else(|| Outcome::Refused("no worker ran it".into()));
            (j, o)
        })
        .collect())
}

fn run_one(spec: &Spec, job: &Job, exe: &Path, log: bool) -> Outcome {
    let target = match spec.config(job) {
        Ok(c) => c.env_steps,
        Err(e) => return Outcome::Refused(e.to_string()),
    };
    let (args, resumed) = match state(&job.dir, target) {
        Err(e) => return Outcome::Refused(e.to_string()),
        Ok(State::Finished(s)) => return Outcome::Skipped(s),
        // A run that died before its first checkpoint has nothing to lose: `train --resume`
        // starts it afresh.
        Ok(State::Stale) => (spec.resume_args(job), false),
        Ok(State::Partial(_)) => (spec.resume_args(job), true),
        Ok(State::New) => (spec.new_args(job), false),
    };
    let mut cmd = Command::new(exe);
    cmd.args(&args).stdin(Stdio::null());
    if log {
        let path = job.dir.join("train.log");
        let file = std::fs::create_dir_all(&job.dir).and_then(|()| {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
        });
        let file = match file {
            Ok(f) => f,
            Err(e) => return Outcome::Refused(format!("{}: {e}", path.display())),
        };
        let err = match file.try_clone() {
            Ok(f) => f,
            Err(e) => return Outcome::Refused(format!("{}: {e}", path.display())),
        };
        cmd.stdout(file).stderr(err);
    }
    match cmd.status() {
        Ok(st) => Outcome::Ran {
            resumed,
            code: st.code(),
        },
        Err(e) => Outcome::Refused(format!("cannot start {}: {e}", exe.display())),
    }
}

/// Single-quotes `s` for bash.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_./=:,+@".contains(&b))
    {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', "'\\''"))
}

fn bash_array(name: &str, items: impl Iterator<Item = String>) -> String {
    let items: Vec<String> = items.map(|s| shell_quote(&s)).collect();
    format!("{name}=({})\n", items.join(" "))
}

/// What `--emit slurm` asks of Slurm for each array task: `--cpus-per-task` and `--time`.
#[derive(Clone, Debug, PartialEq)]
pub struct SlurmOptions {
    pub cpus_per_task: u32,
    /// `HH:MM:SS` or `D-HH:MM:SS`, as Slurm's `--time` reads it.
    pub time: String,
}

/// `sweep --cpus-per-task`'s default.
pub const DEFAULT_CPUS_PER_TASK: u32 = 8;
/// `sweep --time`'s default.
pub const DEFAULT_TIME: &str = "48:00:00";

impl Default for SlurmOptions {
    fn default() -> Self {
        SlurmOptions {
            cpus_per_task: DEFAULT_CPUS_PER_TASK,
            time: DEFAULT_TIME.to_string(),
        }
    }
}

impl SlurmOptions {
    /// Validates `--cpus-per-task N` and `--time HH:MM:SS` as typed (None: the default).
    pub fn parse(cpus_per_task: Option<&str>, time: Option<&str>) -> Result<SlurmOptions> {
        let mut o = SlurmOptions::default();
        if let Some(c) = cpus_per_task {
            o.cpus_per_task = parse_cpus(c)?;
        }
        if let Some(t) = time {
            o.time = parse_time(t)?;
        }
        Ok(o)
    }
}

/// Parses `--cpus-per-task`: an integer in 1..=4096.
pub fn parse_cpus(s: &str) -> Result<u32> {
    match s.trim().parse::<u32>() {
        Ok(n @ 1..=4096) => Ok(n),
        _ => Err(Error::Config(format!(
            "--cpus-per-task {s}: expected a whole number of CPUs from 1 to 4096"
        ))),
    }
}

/// Parses `--time`: `HH:MM:SS` (hours may exceed 24, e.g. 48:00:00) or `D-HH:MM:SS`, minutes and
/// seconds below 60, not zero. Returns it as given (trimmed), which is what Slurm reads.
pub fn parse_time(s: &str) -> Result<String> {
    let t = s.trim();
    let bad = |why: &str| {
        Error::Config(format!(
            "--time {s}: {why} (expected HH:MM:SS, e.g. 48:00:00, or D-HH:MM:SS)"
        ))
    };
    let digits = |x: &str| !x.is_empty() && x.len() <= 6 && x.bytes().all(|b| b.is_ascii_digit());
    let (days, hms) = match t.split_once('-') {
        Some((d, rest)) => (Some(d), rest),
        None => (None, t),
    };
    let parts: Vec<&str> = hms.split(':').collect();
    let [h, m, sec] = parts[..] else {
        return Err(bad("not three fields H:M:S"));
    };
    if !days.is_none_or(digits) || ![h, m, sec].into_iter().all(digits) {
        return Err(bad("fields must be digits"));
    }
    let n = |x: &str| x.parse::<u64>().unwrap_or(u64::MAX);
    if m.len() != 2 || sec.len() != 2 || n(m) >= 60 || n(sec) >= 60 {
        return Err(bad("minutes and seconds must be two digits below 60"));
    }
    if days.is_some() && n(h) >= 24 {
        return Err(bad("hours must be below 24 after a day count"));
    }
    let total = days.map_or(0, n) * 86_400 + n(h) * 3600 + n(m) * 60 + n(sec);
    if total == 0 {
        return Err(bad("a zero time limit"));
    }
    Ok(t.to_string())
}

/// The name an array task gives itself in `squeue`: `pcr-<task>-<variant>-s<seed>`.
pub fn slurm_job_name(job: &Job) -> String {
    format!("pcr-{}-{}-s{}", job.task, job.variant.name(), job.seed)
}

/// The Slurm job-array script: array task i runs `grid()[i]`. It renames itself to
/// [`slurm_job_name`] (array tasks share the `#SBATCH` name), appends its output to
/// `DIR/slurm.log` under a header line per attempt, skips a finished run, resumes one with a
/// checkpoint or a config.toml (`train --resume` starts the latter afresh) and starts the rest.
/// `exe` is the `pcr-gpu` binary, `workdir` the folder relative paths start from.
pub fn slurm_script(spec: &Spec, exe: &Path, workdir: &Path, opts: &SlurmOptions) -> String {
    let grid = spec.grid();
    let n = grid.len();
    let gpu = spec.backend != Some(BackendKind::Cpu);
    let mut s = String::new();
    s.push_str("#!/bin/bash\n");
    s.push_str(
        "# Written by `pcr-gpu sweep --emit slurm`: one array task per (task, variant, seed).\n",
    );
    s.push_str(
        "# Submit with: sbatch <this file>. Add your cluster's --partition/--account below.\n",
    );
    s.push_str(
        "# Each task logs to DIR/slurm.log; the --output file below holds what comes before.\n",
    );
    s.push_str("#SBATCH --job-name=pcr-sweep\n");
    s.push_str(&format!("#SBATCH --array=0-{}\n", n.saturating_sub(1)));
    s.push_str(&format!("#SBATCH --chdir={}\n", workdir.display()));
    s.push_str(&format!(
        "#SBATCH --output={}/slurm-%A_%a.out\n",
        spec.root.display()
    ));
    // A requeued task (preemption, node failure, `scontrol requeue`) resumes from its
    // checkpoint; append keeps the output of its earlier attempts.
    s.push_str("#SBATCH --open-mode=append\n#SBATCH --requeue\n");
    s.push_str(&format!(
        "#SBATCH --ntasks=1\n#SBATCH --cpus-per-task={}\n#SBATCH --time={}\n",
        opts.cpus_per_task, opts.time
    ));
    if gpu {
        s.push_str("#SBATCH --gres=gpu:1\n");
    }
    s.push_str("set -euo pipefail\n\n");
    s.push_str(&format!(
        "PCR_GPU=${{PCR_GPU:-{}}}\n",
        shell_quote(&exe.display().to_string())
    ));
    s.push_str(&format!("N={n}\n"));
    s.push_str(&bash_array("TASKS", grid.iter().map(|j| j.task.clone())));
    s.push_str(&bash_array(
        "VARIANTS",
        grid.iter().map(|j| j.variant.name().to_string()),
    ));
    s.push_str(&bash_array(
        "SEEDS",
        grid.iter().map(|j| j.seed.to_string()),
    ));
    s.push_str(&bash_array(
        "DIRS",
        grid.iter().map(|j| j.dir.display().to_string()),
    ));
    s.push_str(&bash_array("NAMES", grid.iter().map(slurm_job_name)));
    s.push_str(&bash_array("COMMON", spec.common_args().into_iter()));
    let mut sets = Vec::new();
    for kv in &spec.sets {
        sets.extend(["--set".to_string(), kv.clone()]);
    }
    s.push_str(&bash_array("SETS", sets.into_iter()));
    let targets = grid.iter().map(|j| {
        spec.config(j)
            .map_or_else(|_| "0".to_string(), |c| c.env_steps.to_string())
    });
    s.push_str(&bash_array("TARGET_STEPS", targets));
    s.push_str(&format!("OBS={}\n\n", spec.obs));
    s.push_str(
        r#"i=${SLURM_ARRAY_TASK_ID:?run this script with sbatch (it reads SLURM_ARRAY_TASK_ID)}
if (( i < 0 || i >= N )); then
  echo "array task $i is outside 0..$((N - 1))" >&2
  exit 2
fi
TASK=${TASKS[$i]}
VARIANT=${VARIANTS[$i]}
SEED=${SEEDS[$i]}
DIR=${DIRS[$i]}
NAME=${NAMES[$i]}
# Array tasks share the #SBATCH job name: give this one its own in squeue (best effort).
RENAMED=no
if [[ -n ${SLURM_ARRAY_JOB_ID:-} ]] &&
  scontrol update "JobId=${SLURM_ARRAY_JOB_ID}_${i}" "JobName=$NAME" > /dev/null 2>&1; then
  RENAMED=yes
fi
mkdir -p "$DIR"
echo "array task $i: $TASK $VARIANT seed $SEED -> $DIR (log: $DIR/slurm.log)"
exec >> "$DIR/slurm.log" 2>&1
echo "=== job ${SLURM_JOB_ID:-none} (array ${SLURM_ARRAY_JOB_ID:-none}_$i, restart ${SLURM_RESTART_COUNT:-0}) on $(hostname) at $(date '+%Y-%m-%d %H:%M:%S %z'): $NAME (renamed: $RENAMED)"
LAST=$(ls "$DIR/checkpoints" 2>/dev/null | sed -n 's/^step-\([0-9]*\)\.safetensors$/\1/p' | sort | tail -n 1 || true)
if [[ -n "$LAST" ]] && (( 10#$LAST >= ${TARGET_STEPS[$i]} )); then
  echo "$DIR: finished (checkpoint at env step $((10#$LAST))): nothing to do"
  exit 0
fi
if [[ -n "$LAST" || -e "$DIR/config.toml" ]]; then
  # With a config.toml but no checkpoint (the task died before its first), this starts afresh.
  exec "$PCR_GPU" train --resume "$DIR" "${COMMON[@]}"
else
  exec "$PCR_GPU" train --task "$TASK" --variant "$VARIANT" --seed "$SEED" --obs "$OBS" --out "$DIR" "${SETS[@]}" "${COMMON[@]}"
fi
"#,
    );
    s
}

/// Writes `ROOT/sweep.sbatch`; returns its path.
pub fn write_slurm(
    spec: &Spec,
    exe: &Path,
    workdir: &Path,
    opts: &SlurmOptions,
) -> Result<PathBuf> {
    let path = spec.root.join("sweep.sbatch");
    let io = |e: std::io::Error| Error::Report(format!("{}: {e}", path.display()));
    std::fs::create_dir_all(&spec.root).map_err(io)?;
    checkpoint::write_atomic(&path, slurm_script(spec, exe, workdir, opts).as_bytes())
        .map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).map_err(io)?;
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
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
        assert!(text.contains("#SBATCH --requeue\n"));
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
        assert_eq!(array("SETS"), vec!["--set", "batch_size=128"]);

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
            sets: &[],
            backend: Some(BackendKind::Cpu),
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
        let fake = bin.join("scontrol");
        std::fs::write(
            &fake,
            format!("#!/bin/bash\necho \"$*\" >> {}\n", calls.display()),
        )
        .unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
        }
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
            sets: &[],
            backend: Some(BackendKind::Cpu),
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
        let r = run_local(&s, Path::new("echo"), 2).unwrap();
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
        let r = run_local(&s, Path::new("false"), 1).unwrap();
        assert_eq!(
            r[1].1,
            Outcome::Ran {
                resumed: true,
                code: Some(1)
            }
        );
    }
}
