//! `pcr-gpu bench update`: the complete update (critic, actor, temperature, aux, EMA) timed after
//! warm-up on random data of the real shapes, with an analytic count of its floating-point work.
use crate::agent::{Agent, AgentConfig, Frame, FrameKind, ObsSpec, Replay, ReplayShape};
use crate::backend::Ops;
use crate::error::Error;
use crate::Result;
use rand::{RngExt, SeedableRng};
use std::time::Instant;

/// The analytic FLOP count of one complete update (every part, as if the actor and target ran
/// every update): 2 x the multiply-adds of the convolutions and matrix products; elementwise ops,
/// LayerNorms, losses and Adam are not counted. Per-sample multiply-adds, with
/// conv_i = Ho_i Wo_i C_out C_in,i 9 and flat the flattened conv output:
///   enc_fwd = sum_i conv_i + flat F;   enc_bwd_full = 2 flat F + conv_0 + 2 (conv_1 + conv_2 + conv_3)
///   (fc dw and dx, conv0 dw only, the others dw and dx);   enc_bwd_head = flat F (the detached actor head)
///   q_fwd = (F+A) H + H H + H;  q_bwd = 2 q_fwd;  q_bwd_input = q_fwd
///   t_fwd = F H + H H + 2 A H;  t_bwd = 2 t_fwd
/// critic = B (K (enc_fwd + t_fwd + enc_fwd + 2 q_fwd) + M (enc_fwd + 2 q_fwd + 2 q_bwd + enc_bwd_full))
///   (K next-observation and M observation views; 1 and 1 for RAD's batch)
/// actor = B (enc_fwd + t_fwd + enc_fwd + 2 q_fwd + 2 q_bwd_input + t_bwd + enc_bwd_head)
/// aux = B ([2 enc_fwd of the targets] + enc_fwd [+ enc_fwd of a positive view] + enc_bwd_full) + the loss's own products ([`Algorithm::flops`](crate::agent::Algorithm);
///       PCR's: B (2 d_fwd + p_fwd + p_bwd + d_bwd) + [cons head] B (p_fwd + p_bwd) + [InfoNCE]
///       3 (B F F + B B F), with d_fwd = (F+A) G + G F, d_bwd = 2 d_fwd, p_fwd = 2 F G, p_bwd = 2 p_fwd)
/// (benches/torch_reference.py counts the same way.) The count is of the update as specified;
/// pcr-gpu runs less than that (the actor's head and the aux step reuse the critic encoder's
/// activations of the same obs and weights), so its GFLOP/s is an effective rate.
pub fn update_flops(cfg: &AgentConfig) -> f64 {
    let (b, a, f, h) = (
        cfg.batch as f64,
        cfg.action_dim as f64,
        cfg.feature_dim as f64,
        cfg.hidden as f64,
    );
    let enc = match cfg.obs {
        ObsSpec::Pixels { stack, .. } => crate::nn::EncoderConfig::pixels(
            3 * stack,
            cfg.obs.input_size(),
            cfg.filters,
            cfg.feature_dim,
            false,
        ),
        ObsSpec::State { dim } => crate::nn::EncoderConfig::state(dim, cfg.feature_dim, false),
    };
    let convs: Vec<f64> = enc
        .conv_shapes(1)
        .iter()
        .map(|s| (s.ho() * s.wo() * s.c_out * s.c_in * 9) as f64)
        .collect();
    let flat = enc.flat() as f64;
    let enc_fwd = convs.iter().sum::<f64>() + flat * f;
    let enc_bwd_full = 2.0 * flat * f
        + convs.first().copied().unwrap_or(0.0)
        + 2.0 * convs.iter().skip(1).sum::<f64>();
    let enc_bwd_head = flat * f;
    let q_fwd = (f + a) * h + h * h + h;
    let (q_bwd, q_bwd_input) = (2.0 * q_fwd, q_fwd);
    let t_fwd = f * h + h * h + 2.0 * a * h;
    let t_bwd = 2.0 * t_fwd;
    // Per next-observation view the target's policy and target critic; per observation view the
    // critic's forward and backward.
    let views = cfg.views;
    let target = enc_fwd + t_fwd + enc_fwd + 2.0 * q_fwd;
    let online = enc_fwd + 2.0 * q_fwd + 2.0 * q_bwd + enc_bwd_full;
    let critic = b * (views.next as f64 * target + views.obs as f64 * online);
    let actor =
        b * (enc_fwd + t_fwd + enc_fwd + 2.0 * q_fwd + 2.0 * q_bwd_input + t_bwd + enc_bwd_head);
    // The aux step's encoder passes (targets of obs and next obs, the online features, their
    // backward); the loss's own products come from its variant.
    let aux_enc = match cfg.algo.aux {
        None => 0.0,
        Some(aux) => {
            let passes = 1 + 2 * u8::from(aux.targets) + u8::from(views.positive);
            b * (f64::from(passes) * enc_fwd + enc_bwd_full)
        }
    };
    let aux_loss = (cfg.algo.flops)(cfg);
    2.0 * (critic + actor + aux_enc) + aux_loss
}

/// The task whose preset the update benchmark takes (lr 1e-3, as five of the six tasks).
pub const BENCH_TASK: &str = "cartpole-swingup";

/// The agent a run of `variant` builds ([`crate::train::agent_config`] of [`BENCH_TASK`]'s preset),
/// at `batch`, with encoder input `image_size`: a random crop of `image_size + CROP_MARGIN`
/// renders up to 100 (RAD's 100 -> 84), a translate of `image_size - TRANSLATE_PAD` above (the
/// paper's 100 -> 108), and `a` action dimensions.
pub fn bench_config(
    variant: crate::config::Variant,
    batch: usize,
    image_size: usize,
    a: usize,
) -> Result<AgentConfig> {
    use crate::config::{Augmentation, Config, ObsKind};
    let mut cfg = Config::preset(BENCH_TASK, variant, ObsKind::Pixels)?;
    cfg.batch_size = batch;
    (cfg.augmentation, cfg.image_size) = if cfg.augmentation == Augmentation::Shift {
        (Augmentation::Shift, image_size)
    } else if image_size <= 100 {
        (Augmentation::Crop, image_size + crate::backend::CROP_MARGIN)
    } else {
        (
            Augmentation::Translate,
            image_size - crate::backend::TRANSLATE_PAD,
        )
    };
    Ok(crate::train::agent_config(&cfg, a, 0))
}

/// What [`time_updates`] measured.
pub struct Timing {
    /// Milliseconds of each timed update (the update and a sync).
    pub ms: Vec<f64>,
    /// Milliseconds of each timed update's recording and submission (before the sync).
    pub host_ms: Vec<f64>,
    /// Device memory of the agent (networks, optimiser moments, activations, scratch), the
    /// benchmark's small replay not included.
    pub agent_bytes: u64,
    /// Bytes host to device and device to host per timed update.
    pub up_per_update: f64,
    pub down_per_update: f64,
    /// Kernel dispatches per timed update (GPU only).
    pub dispatches_per_update: Option<f64>,
}

/// A pixel replay of `cap` transitions of random frames, actions and rewards for an agent of
/// `cfg`, in episodes of 125 steps, drawn from `seed`.
pub fn random_replay<B: Ops>(
    b: &mut B,
    cfg: &AgentConfig,
    cap: usize,
    seed: u64,
) -> Result<Replay> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let (image, stack) = match cfg.obs {
        ObsSpec::Pixels { image, stack, .. } => (image, stack),
        ObsSpec::State { .. } => {
            return Err(Error::Config("a pixel replay of a state agent".into()))
        }
    };
    let bytes = 3 * image * image;
    let shape = ReplayShape {
        kind: FrameKind::Pixels { bytes },
        capacity: cap,
        stack,
        action_dim: cfg.action_dim,
        episode_len: 125,
    };
    let mut replay = Replay::new(b, shape)?;
    let mut frame = vec![0u8; bytes];
    for t in 0..cap {
        if t % 125 == 0 {
            frame.iter_mut().for_each(|x| *x = rng.random());
            replay.start_episode(b, Frame::Pixels(&frame))?;
        }
        frame.iter_mut().for_each(|x| *x = rng.random());
        let act: Vec<f32> = (0..cfg.action_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        replay.push(b, &act, rng.random_range(0.0..1.0), Frame::Pixels(&frame))?;
    }
    Ok(replay)
}

/// `iters` complete updates after `warmup`, each followed by a sync, on a replay of `2 * batch`
/// random transitions.
pub fn time_updates<B: Ops>(
    b: &mut B,
    cfg: AgentConfig,
    iters: usize,
    warmup: usize,
) -> Result<Timing> {
    let replay = random_replay(b, &cfg, 2 * cfg.batch, 7)?;
    let batch = cfg.batch;
    let before_agent = b.allocated_bytes();
    let mut agent = Agent::new(b, cfg).map_err(|e| match e {
        Error::Limit { .. } => Error::Config(format!(
            "{e}: the update's buffers at batch {batch} do not fit this adapter; lower --batch, or use --backend cpu"
        )),
        e => e,
    })?;
    b.sync()?;
    let mut out = Vec::with_capacity(iters);
    let mut host = Vec::with_capacity(iters);
    let mut traffic = b.traffic();
    let mut dispatches = b.dispatches();
    for i in 0..warmup + iters {
        if i == warmup {
            traffic = b.traffic();
            dispatches = b.dispatches();
        }
        let t = Instant::now();
        // Step 0 every time: every part of the update runs (actor, temperature and EMA too).
        agent.update(b, &replay, 0)?;
        b.flush()?;
        let recorded = t.elapsed().as_secs_f64() * 1e3;
        b.sync()?;
        if i >= warmup {
            out.push(t.elapsed().as_secs_f64() * 1e3);
            host.push(recorded);
        }
    }
    let (up, down) = b.traffic();
    Ok(Timing {
        ms: out,
        host_ms: host,
        agent_bytes: b.allocated_bytes() - before_agent,
        up_per_update: (up - traffic.0) as f64 / iters as f64,
        down_per_update: (down - traffic.1) as f64 / iters as f64,
        dispatches_per_update: b
            .dispatches()
            .zip(dispatches)
            .map(|(end, start)| (end - start) as f64 / iters as f64),
    })
}

/// One `bench update` result line.
#[derive(Clone, Debug, serde::Serialize)]
pub struct UpdateResult {
    pub variant: String,
    pub backend: String,
    pub adapter: String,
    pub batch: usize,
    pub image_size: usize,
    pub median_ms: f64,
    pub min_ms: f64,
    pub gflop: f64,
    pub gflops: f64,
    pub peak_fraction: f64,
    pub bytes_up_per_update: f64,
    pub bytes_down_per_update: f64,
    /// Median host time to record and submit one update (GPU: the part the device waits on before
    /// it can start; CPU: the whole update).
    pub host_ms: f64,
    /// The agent's device memory in MiB (see [`Timing::agent_bytes`]); a training run adds the replay.
    pub agent_mib: f64,
    /// Kernel dispatches per update (GPU; null on the CPU).
    pub dispatches: Option<f64>,
}

impl UpdateResult {
    pub fn new(
        variant: &str,
        backend: &str,
        adapter: &str,
        cfg: &AgentConfig,
        image_size: usize,
        t: Timing,
        peak_gflops: f64,
    ) -> Self {
        let mut ms = t.ms;
        ms.sort_by(f64::total_cmp);
        let median = ms[ms.len() / 2];
        let mut host = t.host_ms;
        host.sort_by(f64::total_cmp);
        let gflop = update_flops(cfg) / 1e9;
        let gflops = gflop / (median / 1e3);
        Self {
            variant: variant.to_string(),
            backend: backend.to_string(),
            adapter: adapter.to_string(),
            batch: cfg.batch,
            image_size,
            median_ms: median,
            min_ms: ms[0],
            gflop,
            gflops,
            peak_fraction: gflops / peak_gflops,
            bytes_up_per_update: t.up_per_update,
            bytes_down_per_update: t.down_per_update,
            host_ms: host[host.len() / 2],
            agent_mib: t.agent_bytes as f64 / (1u64 << 20) as f64,
            dispatches: t.dispatches_per_update,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Variant;

    /// The same count as benches/torch_reference.py's `update_gflop` (its values for A = 6).
    #[test]
    fn flop_count_matches_the_torch_reference() {
        for (v, batch, size, want) in [
            (Variant::PCR, 64, 108, 119.682),
            (Variant::RAD, 64, 108, 71.0257),
            (Variant::PCR, 512, 108, 957.4559),
            (Variant::PCR, 128, 84, 138.9869),
            (Variant::RAD, 512, 108, 568.2057),
            (Variant::RAD, 128, 84, 83.2055),
        ] {
            let got = update_flops(&bench_config(v, batch, size, 6).unwrap()) / 1e9;
            assert!(
                (got - want).abs() < 1e-3,
                "{v} {batch}/{size}: {got} GFLOP, the torch reference counts {want}"
            );
        }
    }

    /// Each further view adds its pass: a second observation view the critic's forward and
    /// backward, a second next view the target's forward.
    #[test]
    fn flop_count_follows_the_views() {
        use crate::agent::{algos::rad::RAD, Algorithm, Views};
        const OBS2: Algorithm = Algorithm {
            name: "obs2",
            views: Views {
                obs: 2,
                ..Views::ONE
            },
            ..RAD
        };
        const NEXT2: Algorithm = Algorithm {
            name: "next2",
            views: Views {
                next: 2,
                ..Views::ONE
            },
            ..RAD
        };
        let count = |a: &'static Algorithm| {
            update_flops(&bench_config(Variant::of(a), 64, 108, 6).unwrap())
        };
        let (rad, obs2, next2) = (count(&RAD), count(&OBS2), count(&NEXT2));
        // The online pass (with its backward) costs more than the target's forward.
        assert!(obs2 > next2 && next2 > rad, "{rad} {obs2} {next2}");
    }
}
