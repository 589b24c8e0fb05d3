//! What a run is built from: the agent's and the replay's configuration, the environments, where a
//! resume starts.
use super::*;
use crate::agent::Views;
use crate::config::ConvInit;
use crate::nn::{EncoderConfig, Init, RELU_GAIN};

/// The agent's configuration for a run's config and action/state sizes.
pub fn agent_config(cfg: &Config, action_dim: usize, state_dim: usize) -> AgentConfig {
    let obs = match cfg.obs {
        ObsKind::Pixels => ObsSpec::Pixels {
            stack: cfg.frame_stack,
            image: cfg.image_size,
            mode: cfg.augment_mode(),
        },
        ObsKind::State => ObsSpec::State { dim: state_dim },
    };
    AgentConfig {
        obs,
        action_dim,
        batch: cfg.batch_size,
        hidden: cfg.hidden_dim,
        aux_hidden: cfg.aux_hidden_dim,
        feature_dim: cfg.feature_dim,
        filters: cfg.num_filters,
        encoder_tanh: cfg.encoder_tanh,
        conv_init: match cfg.conv_init {
            ConvInit::DeltaOrthogonal => EncoderConfig::RAD_CONV_INIT,
            ConvInit::Orthogonal => Init::Orthogonal { gain: RELU_GAIN },
        },
        squash: cfg.squash,
        algo: cfg.variant.algo(),
        views: Views {
            obs: cfg.critic_views,
            next: cfg.target_views,
            positive: cfg.variant.algo().views.positive,
        },
        target_center: cfg.target_view == TargetView::Center,
        lr: cfg.lr,
        encoder_lr: cfg.encoder_lr,
        alpha_lr: cfg.alpha_lr,
        beta1: cfg.beta1,
        alpha_beta1: cfg.alpha_beta1,
        adam_eps: cfg.adam_eps,
        init_temperature: cfg.init_temperature,
        discount: cfg.discount,
        critic_tau: cfg.critic_tau,
        encoder_tau: cfg.encoder_tau,
        actor_update_freq: cfg.actor_update_freq,
        target_update_freq: cfg.target_update_freq,
        weights: cfg.term_weights(),
        seed: cfg.seed,
    }
}

/// The replay of a run of `cfg`.
pub(super) fn replay_shape(
    cfg: &Config,
    kind: FrameKind,
    stack: usize,
    action_dim: usize,
) -> ReplayShape {
    ReplayShape {
        kind,
        capacity: cfg.replay_capacity,
        stack,
        action_dim,
        episode_len: episode_len(cfg),
    }
}

/// The training or evaluation environment of a run: `cfg`'s task, observations and repeat.
pub fn run_env(cfg: &Config, seed: u32) -> Result<RunEnv> {
    let render = (cfg.obs == ObsKind::Pixels).then_some((cfg.image_size, cfg.camera));
    RunEnv::new(&cfg.task, seed, cfg.action_repeat, render)
}

pub(super) fn frame_kind(cfg: &Config, state_dim: usize) -> FrameKind {
    match cfg.obs {
        ObsKind::Pixels => FrameKind::Pixels {
            bytes: 3 * cfg.image_size * cfg.image_size,
        },
        ObsKind::State => FrameKind::State { dim: state_dim },
    }
}

/// Episode length in agent steps.
pub(super) fn episode_len(cfg: &Config) -> usize {
    1000usize.div_ceil(cfg.action_repeat)
}

/// Where a run starts: the checkpoint to resume from, and whether a run directory without one
/// starts afresh (a run stopped before its first checkpoint has nothing to lose).
pub(super) fn resume_point(
    out: &Path,
    resume: bool,
) -> Result<(Option<(Checkpoint, PathBuf)>, bool)> {
    if !resume {
        if out.join("config.toml").exists() || checkpoint::latest(out)?.is_some() {
            return Err(Error::Train(format!(
                "{} already holds a run; pass --resume {} to continue it, or choose another --out",
                out.display(),
                out.display()
            )));
        }
        return Ok((None, false));
    }
    let all = checkpoint::newest_first(out)?;
    if !all.is_empty() {
        return newest_good(&all).map(|found| (Some(found), false));
    }
    if out.join(crate::config::RUN_CONFIG_FILE).exists() {
        eprintln!(
            "{}: no checkpoint yet (the run stopped before its first): starting it afresh",
            out.display()
        );
        return Ok((None, true));
    }
    Err(Error::Checkpoint(format!(
        "{}: no run to resume (no config.toml, no checkpoint); start a new run without --resume",
        out.display()
    )))
}

/// The newest of `all` (newest first) that loads. Corrupt ones before it are renamed
/// `NAME.corrupt` (kept for a look, no longer listed) with one warning line each, since a
/// requeued Slurm task cannot be asked; when none loads, the newest one's error and nothing moved.
fn newest_good(all: &[PathBuf]) -> Result<(Checkpoint, PathBuf)> {
    let mut corrupt: Vec<(&PathBuf, String)> = Vec::new();
    for p in all {
        match Checkpoint::load(p) {
            Ok(ck) => {
                for (bad, why) in corrupt {
                    set_aside(bad, &why, p)?;
                }
                return Ok((ck, p.clone()));
            }
            Err(Error::CorruptCheckpoint(why)) => corrupt.push((p, why)),
            Err(e) => return Err(e),
        }
    }
    let (_, why) = corrupt.swap_remove(0);
    Err(Error::CorruptCheckpoint(why))
}

fn set_aside(bad: &Path, why: &str, good: &Path) -> Result<()> {
    let mut aside = bad.as_os_str().to_owned();
    aside.push(".corrupt");
    std::fs::rename(bad, &aside).map_err(|e| {
        Error::Checkpoint(format!(
            "{}: cannot set the corrupt checkpoint aside: {e}; delete it and resume again",
            bad.display()
        ))
    })?;
    // The error's own fix ("delete it ...") is done here.
    let why = why.split("; delete it").next().unwrap_or(why);
    eprintln!(
        "warning: {why}: set aside as {}; resuming from {}",
        Path::new(&aside).display(),
        good.display()
    );
    Ok(())
}
