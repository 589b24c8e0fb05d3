//! Evaluation: deterministic episodes on the evaluation seed, their fields in metrics.jsonl, and
//! `pcr-gpu eval` on a run's last checkpoint.
use super::*;

/// One evaluation episode: its return, the critic's min(Q1, Q2) at the first state and action,
/// and the discounted return obtained from there (discount per agent step), to compare the two.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Episode {
    pub ret: f64,
    pub q_start: f64,
    pub disc_return: f64,
}

/// The mean return and the `mean_return`, `returns`, `q_start` and `disc_return` fields of an
/// evaluation, as metrics.jsonl's `eval` lines and `pcr-gpu eval` print them.
pub fn eval_fields(eps: &[Episode]) -> (f64, serde_json::Map<String, serde_json::Value>) {
    let field = |f: fn(&Episode) -> f64| eps.iter().map(f).collect::<Vec<_>>();
    let mean = eps.iter().map(|e| e.ret).sum::<f64>() / eps.len() as f64;
    let v = json!({
        "mean_return": mean,
        "returns": field(|e| e.ret),
        "q_start": field(|e| e.q_start),
        "disc_return": field(|e| e.disc_return),
    });
    match v {
        serde_json::Value::Object(m) => (mean, m),
        _ => unreachable!("json! of an object"),
    }
}

/// Deterministic episodes on `env`, re-seeded with `seed` (so each evaluation sees the same
/// initial states).
pub fn evaluate<B: Ops>(
    b: &mut B,
    agent: &mut Agent,
    env: &mut RunEnv,
    seed: u32,
    episodes: usize,
    mut on_frame: impl FnMut(&mut RunEnv) -> Result<()>,
) -> Result<Vec<Episode>> {
    env.set_rng(RandomState::new(seed));
    let discount = agent.cfg.discount as f64;
    let mut out = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        env.reset()?;
        on_frame(env)?;
        let (mut ret, mut disc_return, mut weight) = (0.0, 0.0, 1.0);
        let mut q_start = None;
        loop {
            let a = agent.act(b, env.obs(), true, 0)?;
            if q_start.is_none() {
                q_start = Some(agent.q_value(b, &a)? as f64);
            }
            let (r, done) = env.step(&a)?;
            on_frame(env)?;
            ret += r;
            disc_return += weight * r;
            weight *= discount;
            if done {
                break;
            }
        }
        out.push(Episode {
            ret,
            q_start: q_start.unwrap_or(f64::NAN),
            disc_return,
        });
    }
    Ok(out)
}

/// A run's configuration and its last checkpoint.
pub(super) fn last_checkpoint(run: &Path) -> Result<(Config, Checkpoint)> {
    let cfg = Config::load_run(run)?;
    let p = checkpoint::latest(run)?.ok_or_else(|| {
        Error::Checkpoint(format!(
            "{}: no checkpoint (checkpoints/ is empty or missing); train first",
            run.display()
        ))
    })?;
    Ok((cfg, Checkpoint::load(&p)?))
}

/// `pcr-gpu eval --views`: the first `n` samples of the batch the next update of `agent` (loaded
/// from `ck`, a pixel run's checkpoint) would draw from the checkpoint's replay, written as one
/// PNG: a row per sample, the stacked frames of the augmented observation and then of the next
/// observation, oldest first.
pub(super) fn write_views<B: Ops>(
    b: &mut B,
    (cfg, ck, run): (&Config, &Checkpoint, &Path),
    agent: &mut Agent,
    n: usize,
    png: &Path,
) -> Result<()> {
    // A pixel run (eval_run checks): the state size does not enter.
    let kind = frame_kind(cfg, 0);
    let stack = agent.cfg.obs.stack();
    let frames = Replay::checkpoint_frames(ck, kind)?;
    let shape = replay_shape(cfg, kind, stack, agent.cfg.action_dim);
    let mut replay = Replay::with_frames(b, shape, frames, None)?;
    replay.load(b, ck, run)?;
    let (obs, next) = agent.draw_views(b, &replay)?;
    let n = n.clamp(1, cfg.batch_size);
    let side = agent.encoder_config().size;
    let tiles = 2 * stack;
    let (w, h) = (tiles * side, n * side);
    let mut hwc = vec![0u8; 3 * w * h];
    let per_sample = 3 * stack * side * side;
    for i in 0..n {
        for (half, src) in [&obs, &next].into_iter().enumerate() {
            let sample = &src[i * per_sample..(i + 1) * per_sample];
            for f in 0..stack {
                let tile = half * stack + f;
                for c in 0..3 {
                    let plane = &sample[(3 * f + c) * side * side..][..side * side];
                    for (k, &v) in plane.iter().enumerate() {
                        let (y, x) = (i * side + k / side, tile * side + k % side);
                        hwc[3 * (y * w + x) + c] = (v * 255.0).round().clamp(0.0, 255.0) as u8;
                    }
                }
            }
        }
    }
    crate::media::write_png(png, &hwc, w, h)
}

/// `pcr-gpu eval`: the last checkpoint of a run, `episodes` deterministic episodes on the
/// evaluation seed; optionally a GIF of the first (the run's camera) and, before the episodes,
/// the augmented views of the checkpoint's replay (`views`: the PNG and its samples; pixel runs).
pub fn eval_run<B: Ops>(
    b: &mut B,
    run: &Path,
    episodes: usize,
    gif: Option<&Path>,
    views: Option<(&Path, usize)>,
) -> Result<Vec<Episode>> {
    let (cfg, ck) = last_checkpoint(run)?;
    if views.is_some() && cfg.obs != ObsKind::Pixels {
        return Err(Error::Train(format!(
            "{}: --views needs a pixel run (this one learns from {} observations)",
            run.display(),
            cfg.obs
        )));
    }
    let mut env = run_env(&cfg, cfg.eval_seed)?;
    let mut agent = Agent::new(b, agent_config(&cfg, env.action_dim(), env.state_dim()))?;
    agent.load(b, &ck)?;
    if let Some((png, n)) = views {
        // The draw leaves what the episodes read (weights, the acting buffers) as it was.
        write_views(b, (&cfg, &ck, run), &mut agent, n, png)?;
    }
    let Some(gif_path) = gif else {
        return evaluate(b, &mut agent, &mut env, cfg.eval_seed, episodes, |_| Ok(()));
    };
    let mut video = EpisodeGif::new(&cfg, &env)?;
    let returns = evaluate(b, &mut agent, &mut env, cfg.eval_seed, episodes, |e| {
        video.push(e)
    })?;
    video.write(gif_path)?;
    Ok(returns)
}
