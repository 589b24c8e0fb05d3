//! `--emit slurm`: the grid as a Slurm job-array script.
use super::*;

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

pub(super) fn bash_array(name: &str, items: impl Iterator<Item = String>) -> String {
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

/// Seconds before an array task's time limit that Slurm sends the batch shell SIGUSR1 (passed
/// to train as SIGTERM: a clean stop, then a requeue).
pub const STOP_WARNING_S: u32 = 180;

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
    // Time to stop cleanly before the limit: the agent step under way and a checkpoint.
    s.push_str(&format!("#SBATCH --signal=B:USR1@{STOP_WARNING_S}\n"));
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
    s.push_str(&set_layers(spec));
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
SETS=()
set_layers "$VARIANT"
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
"#,
    );
    s.push_str(RUN_TRAIN);
    s
}

/// The end of the array task's script: train, new or resumed; a signal passed on; a requeue
/// after a clean stop.
const RUN_TRAIN: &str = r#"if [[ -n "$LAST" || -e "$DIR/config.toml" ]]; then
  # With a config.toml but no checkpoint (the task died before its first), this starts afresh.
  ARGS=(train --resume "$DIR" "${COMMON[@]}")
else
  ARGS=(train --task "$TASK" --variant "$VARIANT" --seed "$SEED" --obs "$OBS" --out "$DIR" "${SETS[@]}" "${COMMON[@]}")
fi
# Slurm's warning before the time limit (--signal=B:USR1) reaches this shell alone, which passes it
# to train as SIGTERM and requeues the task after train's clean stop (a checkpoint at its agent
# step, exit 75), so it resumes from there. scancel's and a preemption's SIGTERM reach train
# itself (the whole job gets it): train stops the same way, and Slurm requeues a preempted task
# by itself (--requeue); the shell only waits.
"$PCR_GPU" "${ARGS[@]}" &
PID=$!
REQUEUE=0
trap 'REQUEUE=1; kill -TERM "$PID" 2> /dev/null || true' USR1
trap ':' TERM
RC=0
wait "$PID" || RC=$?
# A trapped signal ends `wait` early: wait again for train's own status.
while kill -0 "$PID" 2> /dev/null; do
  RC=0
  wait "$PID" || RC=$?
done
if (( RC == 75 && REQUEUE )); then
  echo "stopped (exit 75) at $(date '+%Y-%m-%d %H:%M:%S %z'): requeueing ${SLURM_ARRAY_JOB_ID:-none}_$i to resume"
  scontrol requeue "${SLURM_ARRAY_JOB_ID:-}_$i" ||
    echo "scontrol requeue failed: submit the sweep's script again to resume"
fi
exit "$RC"
"#;

/// A bash function `set_layers VARIANT` that sets SETS to that variant's `--set` layers (the
/// shared ones, then its own).
fn set_layers(spec: &Spec) -> String {
    let mut s = String::from("set_layers() {\n  case $1 in\n");
    for &v in &spec.variants {
        let sets = spec
            .sets_for(v)
            .into_iter()
            .flat_map(|kv| ["--set".to_string(), kv]);
        s.push_str(&format!("    {v}) {}      ;;\n", bash_array("SETS", sets)));
    }
    s.push_str("  esac\n}\n");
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
    crate::atomic::write_atomic(&path, slurm_script(spec, exe, workdir, opts).as_bytes())
        .map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).map_err(io)?;
    }
    Ok(path)
}
