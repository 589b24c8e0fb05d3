//! The training loop: act, update, step, store, evaluate, log, checkpoint
//! (docs/algorithm.md#steps-and-evaluation). Written against [`Ops`]: the same loop drives the GPU
//! and the CPU backends.
//!
//! Per agent step: the action for the current observation (the one read the loop needs), then the
//! update is recorded and submitted, then the environment steps and renders on the host while the
//! device runs the update, then the transition is stored and the update's statistics are read.
//!
//! Every random draw but the environments' is counter-based (seed, counter, stream), so a
//! checkpoint needs only counters, the parameters, the optimiser state, the replay and the two
//! task RNGs. Checkpoints are written at episode ends (the environment then holds no state but
//! its RNG) and, on a clean stop (`TrainOptions::stop`: the CLI's SIGINT, SIGTERM, SIGUSR1) or at
//! the run's last step, mid-episode with the episode's journal (the RNG before its reset and its
//! actions), which replays the environment to that very step on resume ([`resume`]). Either way a
//! resumed run continues bit for bit on the CPU backend.
use crate::agent::{Agent, AgentConfig, FrameKind, ObsSpec, Replay, ReplayShape, Stats};
use crate::backend::{draw, stream, Ops};
use crate::checkpoint::{self, Checkpoint};
use crate::config::{Config, ObsKind, TargetView};
use crate::env::pixels::{FRAME_STACK, IMAGE_SIZE};
use crate::env::{RandomState, RunEnv};
use crate::error::Error;
use crate::metrics::MetricsLog;
use crate::Result;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

mod eval;
mod progress;
mod resume;
mod setup;
mod video;
pub use eval::*;
use progress::*;
use resume::*;
pub use setup::*;
pub use video::*;

/// The exit status of `pcr-gpu train` stopped cleanly (SIGINT, SIGTERM, SIGUSR1): resumable.
/// EX_TEMPFAIL of sysexits.h; README, "Stop and resume", and docs/cli.md.
pub const STOPPED_EXIT: i32 = 75;

/// The signals that ask `train` (and a local sweep) for a clean stop.
pub const STOP_SIGNALS: [i32; 3] = [libc::SIGINT, libc::SIGTERM, libc::SIGUSR1];

/// How `train` runs.
#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    /// Continue the run in `out` from its last checkpoint.
    pub resume: bool,
    /// Show a progress bar (or plain lines when stderr is not a terminal).
    pub progress: bool,
    /// Tests: stop as a crash would after this many env steps (no final evaluation or checkpoint).
    pub interrupt_at: Option<u64>,
    /// Tests: the replay's frame chunks in bytes (else `PCR_REPLAY_CHUNK_MIB`, else the device's
    /// largest binding).
    pub replay_chunk_bytes: Option<u64>,
    /// A clean stop, asked by setting it (the CLI's SIGINT, SIGTERM and SIGUSR1): after the agent
    /// step under way, the run writes a checkpoint (mid-episode if need be), flushes its logs and
    /// returns with [`Summary::stopped`].
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

/// What a finished run reports.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    pub env_steps: u64,
    pub last_eval: Option<f64>,
    pub wall_s: f64,
    pub checkpoint: Option<PathBuf>,
    /// Where this session's wall time went.
    pub time: TimeSplit,
    /// Stopped on request before `env_steps`, its state in `checkpoint`: resume to go on.
    pub stopped: bool,
}

/// A run's wall time by phase (seconds), and the host-device traffic per update: what
/// `pcr-gpu bench run` prints.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct TimeSplit {
    /// Computing the action: upload, actor forward and the one read per step, which waits for the
    /// update still running on the device (so on the GPU this holds the device time the host's
    /// work did not cover).
    pub act_s: f64,
    /// Recording and submitting the update (GPU) or running it (CPU).
    pub update_s: f64,
    /// Physics steps of the training env.
    pub env_step_s: f64,
    /// Rendering of the training env.
    pub render_s: f64,
    /// Storing the transition in the replay.
    pub store_s: f64,
    /// Reading the last update's statistics at an episode end (before evaluating or checkpointing).
    pub wait_s: f64,
    pub eval_s: f64,
    pub checkpoint_s: f64,
    /// The rest: logging, set-up, the progress bar.
    pub other_s: f64,
    pub updates: u64,
    pub bytes_up_per_update: f64,
    pub bytes_down_per_update: f64,
}

/// Loop counters, saved in checkpoints.
#[derive(Clone, Debug, Default)]
struct Counters {
    agent_step: u64,
    env_step: u64,
    episodes: u64,
    next_eval: u64,
    next_ckpt: u64,
    last_eval: Option<f64>,
}

/// A uniform action in [-1, 1) per dimension from (seed, agent step).
fn random_action(seed: u32, step: u64, a: usize) -> Vec<f32> {
    (0..a as u32)
        .map(|j| {
            let h = draw(seed, step as u32, stream::RANDOM_ACTION, j);
            (h >> 8) as f32 * (2.0 / 16_777_216.0) - 1.0
        })
        .collect()
}

fn check_finite(s: &Stats, update: u64, env_step: u64, ckpt: &Option<PathBuf>) -> Result<()> {
    if let Some((name, v)) = s.non_finite() {
        let keep = match ckpt {
            Some(p) => format!("the last good checkpoint is {}", p.display()),
            None => "no checkpoint was written yet".into(),
        };
        return Err(Error::Train(format!(
            "{name} is {v} at update {update} (env step {env_step}); the run stopped and {keep}"
        )));
    }
    Ok(())
}

/// Trains `cfg` into the run directory `out` (or continues it with `opts.resume`).
pub fn train<B: Ops>(b: &mut B, cfg: &Config, out: &Path, opts: &TrainOptions) -> Result<Summary> {
    let t0 = Instant::now();
    let mut t = Trainer::open(b, cfg, out, opts)?;
    if t.c.env_step == 0 {
        // The untrained policy, as RAD evaluates it: curves start at env step 0.
        t.ts.other_s += t.lap();
        t.evaluate()?;
        t.ts.eval_s += t.lap();
    }
    while t.c.env_step < cfg.env_steps {
        if opts.interrupt_at.is_some_and(|stop| t.c.env_step >= stop) {
            t.bar.finish();
            return Ok(Summary {
                env_steps: t.c.env_step,
                last_eval: t.c.last_eval,
                wall_s: t0.elapsed().as_secs_f64(),
                checkpoint: t.last_ckpt,
                time: t.ts,
                stopped: false,
            });
        }
        t.step()?;
        let asked = opts.stop.as_ref();
        if asked.is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst))
            && t.c.env_step < cfg.env_steps
        {
            t.stop()?;
            let mut s = t.finish(t0);
            s.stopped = true;
            return Ok(s);
        }
    }
    Ok(t.finish(t0))
}

/// A run in progress: the environments, the agent and its replay, the counters and the logs that
/// `train` steps, evaluates and checkpoints.
struct Trainer<'a, B: Ops> {
    b: &'a mut B,
    cfg: &'a Config,
    out: &'a Path,
    env: RunEnv,
    eval_env: RunEnv,
    agent: Agent,
    replay: Replay,
    c: Counters,
    metrics: MetricsLog,
    last_ckpt: Option<PathBuf>,
    bar: Progress,
    /// The open episode, if one is: its journal and return so far.
    episode: Option<Journal>,
    /// (when, agent step) of the last `update` line, for its steps per second.
    interval: (Instant, u64),
    ts: TimeSplit,
    update_traffic: (u64, u64),
    /// The start of the current phase (see [`Trainer::lap`]).
    clock: Instant,
}

impl<'a, B: Ops> Trainer<'a, B> {
    /// Builds the run, or restores it from its last checkpoint.
    fn open(b: &'a mut B, cfg: &'a Config, out: &'a Path, opts: &TrainOptions) -> Result<Self> {
        if cfg.obs == ObsKind::Pixels && cfg.frame_stack != FRAME_STACK {
            return Err(Error::Config(format!(
                "config key frame_stack = {}: the pixel environment stacks {FRAME_STACK}",
                cfg.frame_stack
            )));
        }
        let (ck_in, afresh) = resume_point(out, opts.resume)?;
        let mut env = run_env(cfg, cfg.seed)?;
        let eval_env = run_env(cfg, cfg.eval_seed)?;
        let (a_dim, s_dim) = (env.action_dim(), env.state_dim());
        let mut agent = Agent::new(b, agent_config(cfg, a_dim, s_dim)).map_err(|e| match e {
            Error::Limit { .. } => Error::Train(format!(
                "{e}: the agent's buffers at batch_size {} do not fit this adapter; lower batch_size, or use --backend cpu",
                cfg.batch_size
            )),
            e => e,
        })?;
        // Device memory for the frames this run will write (all of them by --env-steps), and at
        // least what a checkpoint holds: a resume to more env steps allocates the rest here.
        let kind = frame_kind(cfg, s_dim);
        let stack = agent.cfg.obs.stack();
        let transitions = cfg.env_steps.div_ceil(cfg.action_repeat as u64) as usize;
        let shape = replay_shape(cfg, kind, stack, a_dim);
        let mut frames = shape.frames_for(transitions);
        if let Some((ck, _)) = &ck_in {
            frames = frames.max(Replay::checkpoint_frames(ck, kind)?);
        }
        let mut replay = Replay::with_frames(b, shape, frames, opts.replay_chunk_bytes)?;
        let mut c = Counters {
            next_eval: cfg.eval_every,
            next_ckpt: cfg.checkpoint_every,
            ..Default::default()
        };
        let mut last_ckpt = None;
        let mut episode = None;
        let metrics = match &ck_in {
            Some((ck, p)) => {
                agent.load(b, ck)?;
                replay.load(b, ck, out)?;
                episode = restore_env(&mut env, ck, p)?;
                c = Counters::load(ck)?;
                last_ckpt = Some(p.clone());
                // What a resume may change (env steps, backend, adapter) is recorded.
                cfg.save_run(out)?;
                MetricsLog::open_at(out, ck.meta_parse("metrics_len")?)?
            }
            None => {
                std::fs::create_dir_all(out).map_err(|e| {
                    Error::Train(format!(
                        "{}: cannot create the run directory: {e}",
                        out.display()
                    ))
                })?;
                cfg.save_run(out)?;
                if afresh {
                    // The lines of the lost attempt go.
                    MetricsLog::open_at(out, 0)?
                } else {
                    MetricsLog::open(out)?
                }
            }
        };
        let metrics = if cfg.tensorboard {
            metrics.with_tensorboard(out)?
        } else {
            metrics
        };
        // Which machine ran each stretch of the run (a resume may move it): docs/reproducibility.md.
        let changed = crate::fingerprint::append_host_line(out, c.env_step)?;
        if !changed.is_empty() {
            eprintln!(
                "warning: {}: this machine computes {} otherwise than the one that ran the run so far; the run goes on, but no one machine will repeat it (docs/reproducibility.md)",
                out.display(),
                changed.join(", ")
            );
        }
        let bar = Progress::new(opts.progress, cfg, &c);
        Ok(Trainer {
            b,
            cfg,
            out,
            env,
            eval_env,
            agent,
            replay,
            interval: (Instant::now(), c.agent_step),
            c,
            metrics,
            last_ckpt,
            bar,
            episode,
            ts: TimeSplit::default(),
            update_traffic: (0, 0),
            clock: Instant::now(),
        })
    }

    /// Seconds since the last lap (the phase just ended), and a new lap begins.
    fn lap(&mut self) -> f64 {
        let dt = self.clock.elapsed().as_secs_f64();
        self.clock = Instant::now();
        dt
    }

    /// One agent step: act, update (on the GPU recorded and submitted, so it runs while the host
    /// steps the environment), step and render, store; at an episode end, evaluate and
    /// checkpoint when due.
    fn step(&mut self) -> Result<()> {
        let cfg = self.cfg;
        if self.episode.is_none() {
            let rng = self.env.rng_words();
            self.env.reset()?;
            self.replay.start_episode(self.b, self.env.newest())?;
            self.episode = Some(Journal::new(rng));
        }
        self.ts.other_s += self.lap();
        let action = if self.c.agent_step < cfg.init_steps {
            random_action(cfg.seed, self.c.agent_step, self.env.action_dim())
        } else {
            self.agent
                .act(self.b, self.env.obs(), false, self.c.agent_step)?
        };
        self.ts.act_s += self.lap();
        // The previous update's statistics came back with this action.
        if let Some((u, s)) = self.agent.take_stats() {
            self.log_update(&s, u)?;
        }
        let updating = self.c.agent_step >= cfg.init_steps && self.replay.size() > 0;
        let traffic0 = self.b.traffic();
        if updating {
            self.agent.update(self.b, &self.replay, self.c.agent_step)?;
            self.b.flush()?;
            self.ts.updates += 1;
        }
        let traffic1 = self.b.traffic();
        self.update_traffic.0 += traffic1.0 - traffic0.0;
        self.update_traffic.1 += traffic1.1 - traffic0.1;
        self.ts.update_s += self.lap();
        let render0 = self.env.render_s();
        let (r, done) = self.env.step(&action)?;
        let render = self.env.render_s() - render0;
        self.ts.render_s += render;
        self.ts.env_step_s += self.lap() - render;
        let episode = self.episode.as_mut().expect("an episode is open");
        episode.ret += r;
        episode.actions.extend_from_slice(&action);
        self.replay
            .push(self.b, &action, r as f32, self.env.newest())?;
        self.ts.store_s += self.lap();
        self.c.agent_step += 1;
        self.c.env_step += cfg.action_repeat as u64;
        self.bar.step(&self.c, updating);
        let last = self.c.env_step >= cfg.env_steps;
        if done || last {
            self.episode_end(done, last)?;
        }
        Ok(())
    }

    /// After the last step of an episode (or of the run): the statistics read, the episode
    /// logged, an evaluation and a checkpoint if due.
    fn episode_end(&mut self, done: bool, last: bool) -> Result<()> {
        // Nothing unread before an evaluation or a checkpoint (a sync of its own).
        if let Some((u, s)) = self.agent.drain_stats(self.b)? {
            self.ts.wait_s += self.lap();
            self.log_update(&s, u)?;
        }
        if done {
            self.c.episodes += 1;
            self.metrics.write(&json!({
                "kind": "train",
                "env_step": self.c.env_step,
                "episode_return": self.episode.take().map_or(0.0, |e| e.ret),
            }))?;
        }
        self.ts.other_s += self.lap();
        if self.c.env_step >= self.c.next_eval || last {
            self.evaluate()?;
        }
        self.ts.eval_s += self.lap();
        if self.c.env_step >= self.c.next_ckpt || last {
            self.checkpoint()?;
            self.ts.checkpoint_s += self.lap();
        }
        Ok(())
    }

    /// `eval_episodes` deterministic episodes on the evaluation env: one `eval` line.
    fn evaluate(&mut self) -> Result<()> {
        let (cfg, t0) = (self.cfg, Instant::now());
        let mut video = match cfg.eval_video {
            true => Some(EpisodeGif::new(cfg, &self.eval_env)?),
            false => None,
        };
        let eps = evaluate(
            self.b,
            &mut self.agent,
            &mut self.eval_env,
            cfg.eval_seed,
            cfg.eval_episodes,
            |e| video.as_mut().map_or(Ok(()), |v| v.push(e)),
        )?;
        if let Some(v) = video {
            let name = format!("eval-{}.gif", self.c.env_step);
            v.write(&self.out.join(VIDEOS_DIR).join(name))?;
        }
        let (mean, fields) = eval_fields(&eps);
        let mut line = json!({"kind": "eval", "env_step": self.c.env_step});
        line.as_object_mut().expect("an object").extend(fields);
        self.metrics.write(&line)?;
        self.c.last_eval = Some(mean);
        while self.c.next_eval <= self.c.env_step {
            self.c.next_eval += cfg.eval_every;
        }
        self.bar.eval(&self.c, mean, t0.elapsed().as_secs_f64());
        Ok(())
    }

    /// Everything a resume needs, written atomically; the log on disk first holds at least what
    /// the checkpoint says it does.
    fn checkpoint(&mut self) -> Result<()> {
        let t0 = Instant::now();
        let (cfg, c) = (self.cfg, &mut self.c);
        while c.next_ckpt <= c.env_step {
            c.next_ckpt += cfg.checkpoint_every;
        }
        self.metrics.sync()?;
        let mut ck = Checkpoint::new();
        self.agent.save(self.b, &mut ck)?;
        // The frames since the last checkpoint go to a segment file of their own first.
        self.replay.save_segments(self.b, &mut ck, self.out)?;
        ck.put_u32("env.rng", self.env.rng_words());
        ck.set_meta("task", &cfg.task);
        ck.set_meta("variant", cfg.variant);
        let c = &self.c;
        ck.set_meta("agent_step", c.agent_step);
        ck.set_meta("env_step", c.env_step);
        ck.set_meta("episodes", c.episodes);
        ck.set_meta("next_eval", c.next_eval);
        ck.set_meta("next_ckpt", c.next_ckpt);
        if let Some(e) = c.last_eval {
            ck.set_meta("last_eval", e);
        }
        ck.set_meta("open_episode", self.episode.is_some());
        if let Some(e) = &self.episode {
            // Mid-episode (a stop, or the run's last step): the journal that replays the episode
            // to this step on resume. Checkpoints without it resume with a fresh episode.
            e.save(&mut ck);
        }
        ck.set_meta("metrics_len", self.metrics.len());
        self.last_ckpt = Some(ck.save(self.out, c.env_step, cfg.checkpoint_keep)?);
        self.bar.checkpoint(&self.c, t0.elapsed().as_secs_f64());
        Ok(())
    }

    fn log_update(&mut self, s: &Stats, update: u64) -> Result<()> {
        log_update(
            &mut self.metrics,
            s,
            update,
            &self.c,
            &mut self.interval,
            self.cfg,
            &self.last_ckpt,
        )
    }

    /// The summary of a finished run; set-up (before the loop) counts as other.
    fn finish(mut self, t0: Instant) -> Summary {
        self.bar.finish();
        self.ts.other_s += self.lap();
        let wall_s = t0.elapsed().as_secs_f64();
        let ts = &mut self.ts;
        let phases = ts.act_s
            + ts.update_s
            + ts.env_step_s
            + ts.render_s
            + ts.store_s
            + ts.wait_s
            + ts.eval_s
            + ts.checkpoint_s
            + ts.other_s;
        ts.other_s += (wall_s - phases).max(0.0);
        let per = ts.updates.max(1) as f64;
        ts.bytes_up_per_update = self.update_traffic.0 as f64 / per;
        ts.bytes_down_per_update = self.update_traffic.1 as f64 / per;
        Summary {
            env_steps: self.c.env_step,
            last_eval: self.c.last_eval,
            wall_s,
            checkpoint: self.last_ckpt,
            time: self.ts,
            stopped: false,
        }
    }

    /// A clean stop between two agent steps: the last update's statistics read and logged (as
    /// the next step would have), then a checkpoint at this step unless one was just written.
    fn stop(&mut self) -> Result<()> {
        if let Some((u, s)) = self.agent.drain_stats(self.b)? {
            self.log_update(&s, u)?;
        }
        let here = checkpoint::file_name(self.c.env_step);
        if self.last_ckpt.as_ref().and_then(|p| p.file_name()) != Some(here.as_ref()) {
            self.checkpoint()?;
        }
        self.metrics.sync()
    }
}

/// Checks one update's statistics and writes its `update` line every `log_every` updates.
fn log_update(
    metrics: &mut MetricsLog,
    s: &Stats,
    update: u64,
    c: &Counters,
    interval: &mut (Instant, u64),
    cfg: &Config,
    last_ckpt: &Option<PathBuf>,
) -> Result<()> {
    check_finite(s, update + 1, c.env_step, last_ckpt)?;
    if !(update + 1).is_multiple_of(cfg.log_every) {
        return Ok(());
    }
    let dt = interval.0.elapsed().as_secs_f64();
    let sps = (c.agent_step - interval.1) as f64 / dt.max(1e-9);
    *interval = (Instant::now(), c.agent_step);
    let mut m = json!({
        "kind": "update",
        "env_step": c.env_step,
        "critic_loss": s.critic_loss,
        "actor_loss": s.actor_loss,
        "alpha": s.alpha,
        "entropy": s.entropy,
    });
    for (name, v) in s.terms() {
        m[name] = json!(v);
    }
    m["steps_per_s"] = json!(sps);
    metrics.write(&m)
}
