//! A pixel run killed with SIGKILL at moments spread over its whole life (start-up, updates,
//! renders, evaluations, checkpoint writes), resumed after each kill, ends with the metrics of an
//! uninterrupted run; a kill mid checkpoint leaves only a temp file, never a checkpoint that loads
//! half-written.
use super::run::{assert_tensorboard_matches, metrics, tmp};
use crate::support::cli::{logged_step, signal};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ARGS: &[&str] = &[
    "--task",
    "cartpole-swingup",
    "--backend",
    "cpu",
    "--env-steps",
    "3000",
    "--set",
    "batch_size=8",
    "--set",
    "hidden_dim=32",
    "--set",
    "aux_hidden_dim=32",
    "--set",
    "feature_dim=8",
    "--set",
    "num_filters=4",
    "--set",
    "init_steps=60",
    "--set",
    "eval_every=1000",
    "--set",
    "eval_episodes=1",
    "--set",
    "checkpoint_every=1000",
    "--set",
    "log_every=10",
];

fn train(dir: &Path, variant: &str, resume: bool) -> Command {
    let mut c = crate::support::cli::bin();
    c.arg("train");
    if resume {
        c.args(["--resume", &dir.display().to_string()]);
    } else {
        c.args(ARGS).args(["--variant", variant]);
        c.args(["--out", &dir.display().to_string()]);
    }
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

#[test]
fn a_run_killed_at_random_moments_and_resumed_ends_as_an_uninterrupted_one() {
    kill_case("pcr", 10, 4);
}

/// The baselines' own state (DrQ's views, CURL's W and encoder moments) through fewer kills.
#[test]
fn drq_and_curl_runs_killed_and_resumed_end_as_uninterrupted_ones() {
    kill_case("drq", 4, 2);
    kill_case("curl", 4, 2);
}

/// `attempts` attempts killed at spread moments (at least `min_kills` of them before the run
/// ends), then one left to finish.
fn kill_case(variant: &str, attempts: usize, min_kills: usize) {
    let whole = tmp(&format!("kill-whole-{variant}"));
    let t0 = Instant::now();
    let o = train(&whole, variant, false).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let span = t0.elapsed();
    let want = metrics(&whole);

    // Kill times: one in start-up, then fractions of the whole run's wall time from a fixed
    // sequence, each into a fresh attempt that resumes where the last checkpoint left off (a
    // checkpoint falls every third of the run, so an attempt killed before 0.35 of it may or may
    // not have written one: both cases come up).
    let cut = tmp(&format!("kill-cut-{variant}"));
    let mut fracs = vec![0.01];
    let mut x = 0.37f64;
    for _ in 1..attempts {
        x = (x * 7.31 + 0.113).fract();
        fracs.push(0.02 + 0.33 * x);
    }
    let mut kills = 0;
    for (k, f) in fracs.iter().enumerate() {
        // Resume once a run directory exists (config.toml is written atomically at start).
        let resume = cut.join("config.toml").exists();
        let mut child = train(&cut, variant, resume).spawn().unwrap();
        let at = span.mul_f64(*f);
        let t = Instant::now();
        let mut done = false;
        while t.elapsed() < at {
            if child.try_wait().unwrap().is_some() {
                done = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        if done {
            let o = child.wait_with_output().unwrap();
            assert!(
                o.status.success(),
                "attempt {k}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            break;
        }
        child.kill().unwrap(); // SIGKILL
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !err.contains("corrupt"),
            "attempt {k} loaded a bad checkpoint: {err}"
        );
        kills += 1;
    }
    assert!(
        kills >= min_kills,
        "{variant}: only {kills} attempts were killed"
    );
    // The last attempt, left to finish.
    let resume = cut.join("config.toml").exists();
    let o = train(&cut, variant, resume).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "the final attempt: {err}");
    assert!(!err.contains("corrupt"), "{err}");
    assert_eq!(
        metrics(&cut),
        want,
        "{variant}: metrics after {kills} kills"
    );
    assert_tensorboard_matches(&cut);
    let _ = std::fs::remove_dir_all(&whole);
    let _ = std::fs::remove_dir_all(&cut);
}

/// SIGINT twice ends a run at once (128 + 2), as before; SIGTERM and SIGINT once each stop it
/// after the agent step under way, mid-episode: a checkpoint at that step, one line saying how
/// to go on, exit 75 (stopped, resumable). Resumed, it ends with the uninterrupted run's metrics,
/// so nothing past the step under way was lost.
#[test]
fn a_run_stopped_by_sigterm_or_sigint_resumes_as_an_uninterrupted_one() {
    let whole = tmp("stop-whole");
    let o = train(&whole, "pcr", false).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let want = metrics(&whole);
    let cut = tmp("stop-cut");
    let mut mid_episode = 0;
    // Each signal once the log has passed a step that no episode ends at (episodes are 1000 env
    // steps), so the stop falls inside one whatever the machine's speed.
    let attempts = [
        ("INT", true, 600),
        ("TERM", false, 1300),
        ("INT", false, 2200),
    ];
    for (k, (sig, twice, past)) in attempts.into_iter().enumerate() {
        let resume = cut.join("config.toml").exists();
        let mut child = train(&cut, "pcr", resume).spawn().unwrap();
        while logged_step(&cut) < past {
            let ended = child.try_wait().unwrap().is_some();
            assert!(!ended, "attempt {k} ended before env step {past}");
            std::thread::sleep(Duration::from_millis(5));
        }
        let before = logged_step(&cut);
        signal(child.id(), sig);
        if twice {
            // Apart, so the two are not merged into one pending signal.
            std::thread::sleep(Duration::from_millis(10));
            signal(child.id(), sig);
        }
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        if twice {
            assert_eq!(o.status.code(), Some(130), "attempt {k}: {err}");
            continue;
        }
        assert_eq!(o.status.code(), Some(75), "attempt {k}: {err}");
        let line = err
            .lines()
            .find(|l| l.starts_with("stopped at env step "))
            .unwrap_or_else(|| panic!("attempt {k}: no stop line: {err}"));
        let n: u64 = line["stopped at env step ".len()..]
            .split(':')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            n >= before,
            "attempt {k}: stopped at {n}, the log had reached {before}"
        );
        let ck = cut.join(format!("checkpoints/step-{n:010}.safetensors"));
        assert!(
            line.contains(&format!("checkpoint {}", ck.display())),
            "{line}"
        );
        let go_on = format!("continue with: pcr-gpu train --resume {}", cut.display());
        assert!(line.ends_with(&go_on), "{line}");
        assert!(ck.exists(), "attempt {k}: {line}");
        mid_episode += !n.is_multiple_of(1000) as usize;
    }
    assert_eq!(mid_episode, 2, "both stops fell inside an episode");
    let o = train(&cut, "pcr", true).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(metrics(&cut), want, "metrics after the stops");
    assert_tensorboard_matches(&cut);
    let _ = std::fs::remove_dir_all(&whole);
    let _ = std::fs::remove_dir_all(&cut);
}
