//! `--emit local`: the grid run here, K `pcr-gpu train` processes at a time.
use super::*;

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
    /// Not started because the sweep had been stopped.
    NotStarted,
}

impl Outcome {
    pub fn ok(&self) -> bool {
        matches!(
            self,
            Outcome::Skipped(_) | Outcome::Ran { code: Some(0), .. }
        )
    }

    /// Stopped on a signal with its checkpoint written (`train`'s exit 75), or not started
    /// because the sweep was stopped: rerunning the sweep goes on, so neither is a failure.
    pub fn stopped(&self) -> bool {
        match self {
            Outcome::Ran { code, .. } => *code == Some(crate::train::STOPPED_EXIT),
            Outcome::NotStarted => true,
            Outcome::Refused(_) | Outcome::Skipped(_) => false,
        }
    }
}

/// A local sweep's stop: SIGINT, SIGTERM or SIGUSR1 reach the sweep alone (each run is in a
/// process group of its own, so a terminal's Ctrl-C does not reach the runs twice); the sweep
/// passes one SIGTERM to every run under way (each stops cleanly after its agent step) and starts
/// no more. A second signal passes a second SIGTERM: the runs then end at once, as train does.
#[derive(Default)]
pub struct StopSweep {
    signals: AtomicUsize,
    running: Mutex<Vec<u32>>,
}

impl StopSweep {
    /// Listens for the signals on a thread of its own.
    pub fn on_signals() -> Result<Arc<StopSweep>> {
        let stop = Arc::new(StopSweep::default());
        let mut signals = signal_hook::iterator::Signals::new(crate::train::STOP_SIGNALS)
            .map_err(|e| Error::Report(format!("cannot listen for signals: {e}")))?;
        let s = Arc::clone(&stop);
        std::thread::spawn(move || {
            for _ in signals.forever() {
                s.signals.fetch_add(1, Ordering::SeqCst);
                for &pid in s.running.lock().expect("running runs").iter() {
                    // SAFETY: kill(2) on a child's pid; a run that just ended makes it fail, harmlessly.
                    unsafe { libc::kill(pid as libc::pid_t, libc::SIGTERM) };
                }
            }
        });
        Ok(stop)
    }

    fn stopped(&self) -> bool {
        self.signals.load(Ordering::SeqCst) > 0
    }
}

/// Runs the grid with `exe` (the `pcr-gpu` binary), at most `jobs` at once. Prints one line per
/// run as it ends; returns each job's outcome in grid order. With `jobs > 1` each run's output
/// goes to `DIR/train.log` (appended); with one, to this process's terminal.
pub fn run_local(
    spec: &Spec,
    exe: &Path,
    jobs: usize,
    stop: Option<&StopSweep>,
) -> Result<Vec<(Job, Outcome)>> {
    let grid = spec.grid();
    let total = grid.len();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Outcome>>> = Mutex::new(vec![None; total]);
    let jobs = jobs.clamp(1, total.max(1));
    let work = || loop {
        let i = next.fetch_add(1, Ordering::SeqCst);
        let Some(job) = grid.get(i) else { break };
        let outcome = match stop {
            Some(s) if s.stopped() => Outcome::NotStarted,
            _ => run_one(spec, job, exe, jobs > 1, stop),
        };
        let line = match &outcome {
            Outcome::Skipped(s) => format!("skipped: finished (checkpoint at env step {s})"),
            Outcome::Ran { resumed, code } if outcome.stopped() => format!(
                "{}stopped (exit {}), resumable: rerun the sweep to go on",
                if *resumed { "resumed, " } else { "" },
                code.unwrap_or_default()
            ),
            Outcome::Ran { resumed, code } => format!(
                "{}exit {}",
                if *resumed { "resumed, " } else { "" },
                code.map_or("by signal".to_string(), |c| c.to_string())
            ),
            Outcome::Refused(why) => format!("not run: {why}"),
            Outcome::NotStarted => "not run: the sweep was stopped before it started".into(),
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

pub(super) fn run_one(
    spec: &Spec,
    job: &Job,
    exe: &Path,
    log: bool,
    stop: Option<&StopSweep>,
) -> Outcome {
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
    #[cfg(unix)]
    if stop.is_some() {
        use std::os::unix::process::CommandExt;
        // Its own process group: the terminal's Ctrl-C reaches the sweep only, which passes it on.
        cmd.process_group(0);
    }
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
    let mut child = match cmd.spawn() {
        Ok(c) => c,
        Err(e) => return Outcome::Refused(format!("cannot start {}: {e}", exe.display())),
    };
    let pid = child.id();
    if let Some(s) = stop {
        s.running.lock().expect("running runs").push(pid);
    }
    let st = child.wait();
    if let Some(s) = stop {
        s.running
            .lock()
            .expect("running runs")
            .retain(|&p| p != pid);
    }
    match st {
        Ok(st) => Outcome::Ran {
            resumed,
            code: st.code(),
        },
        Err(e) => Outcome::Refused(format!("{}: {e}", exe.display())),
    }
}
