//! Hyperparameters and per-task presets (docs/algorithm.md#presets: the paper's Table B.1), TOML
//! overrides, `--set`, validation and the resolved `config.toml` of a run directory.
//!
//! How a configuration is built: [`Config::preset`] (task, variant, observation kind), then any
//! number of override layers ([`Config::apply_toml`] for a file, [`Config::apply_set`] for one
//! `--set key=value`), then [`Config::validate`]. Every key is a field of [`Config`], same name, one
//! flat table. Both kinds of layer go through one table of keys ([`KEYS`]) and one setter.
//!
//! Rules a layer follows:
//! - Within one layer, keys are applied in the order of [`KEYS`] (the struct's order), not the file's:
//!   identity keys come first, and a key comes before the keys derived from it.
//! - Setting `task` to a different task re-applies that task's preset keys (`action_repeat`, `lr`,
//!   `encoder_lr`, `augmentation`); setting `variant` to a different variant re-applies its lambdas
//!   (`lambda_pred`, `lambda_cons`) and view counts (`critic_views`, `target_views`). Either change also re-derives every key the variant's own
//!   preset (`Algorithm::preset`) names, for the old pair or the new. Later keys of the same
//!   layer, and later layers, override them.
//! - Derived defaults follow their source while no layer set them and they still equal the value
//!   derived from it: `encoder_lr` follows `lr`, `aux_hidden_dim` follows `hidden_dim`,
//!   `checkpoint_every` follows `eval_every` (a checkpoint at every evaluation), `eval_seed` follows
//!   `seed` (`seed + EVAL_SEED_OFFSET`). A layer that sets the derived key decouples it, whatever
//!   the value (so `--seed 11 --set eval_seed=1000001` keeps 1000001).
//! - Variant rule: `pcr-no-cons` has no consistency term and `rad` no auxiliary loss, so their presets
//!   set `lambda_cons = 0` (and `lambda_pred = 0` for `rad`); a non-zero value for a term the variant
//!   does not have is an error naming the key and the variant (not silently ignored). For
//!   `pcr-contrastive`, `lambda_cons` weights the InfoNCE term.
//! - Single-key range checks run as soon as a key is set (the error names the layer); checks that
//!   relate keys (`replay_capacity >= batch_size`, `image_size` against `augmentation`, the variant
//!   rule) run in [`Config::validate`].
//!
//! Units: `env_steps`, `eval_every` and `checkpoint_every` count environment (simulator control)
//! steps, `init_steps` counts agent steps (RAD's convention), `log_every` counts updates.
use crate::agent::{Algorithm, ALGORITHMS};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

mod build;
#[cfg(test)]
mod derived_tests;
mod keys;
mod names;
mod presets;
#[cfg(test)]
mod tests;
mod variant;

pub use build::Build;
pub use keys::*;
pub use names::*;
pub use presets::*;
pub use variant::*;

/// `eval_seed` defaults to `seed + EVAL_SEED_OFFSET` (wrapping): the evaluation env gets its own
/// episode sequence, disjoint from training's for any seed a person would pick, and a run with a
/// different `seed` also gets a different evaluation sequence.
pub const EVAL_SEED_OFFSET: u32 = 1_000_000;

/// The smallest input side the pixel encoder accepts: Conv 3x3 stride 2 then three Conv 3x3 stride 1,
/// no padding, must leave at least 1 x 1 (15 -> 7 -> 5 -> 3 -> 1).
pub const MIN_ENCODER_INPUT: usize = 15;

pub use crate::backend::{Squash, CROP_MARGIN, TRANSLATE_PAD};

/// The keys an algorithm's terms may be weighed by (`agent::Term::weight_key`), in [`Config`]'s
/// order: each variant's preset sets them, and a non-zero value for one its terms do not name is
/// refused.
pub const WEIGHT_KEYS: [&str; 2] = ["lambda_pred", "lambda_cons"];

/// The file of a run directory holding its resolved configuration.
pub const RUN_CONFIG_FILE: &str = "config.toml";

/// One run's configuration: identity, hyperparameters and options. Serialized flat to TOML.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    // --- run identity ---
    /// `domain-task`, one of `pcr_gpu::env::TASKS`.
    pub task: String,
    pub variant: Variant,
    /// Seeds the training env, the networks' init and the update RNG.
    pub seed: u32,
    pub obs: ObsKind,
    pub backend: BackendKind,
    /// Environment steps to train for (agent steps x action_repeat).
    pub env_steps: u64,
    /// GPU adapter name filter (case-insensitive substring); none = the default adapter.
    /// The only key that may be absent (TOML has no null); `""` in a layer clears it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adapter: Option<String>,

    // --- hyperparameters ---
    pub batch_size: usize,
    /// H: the critic's Q heads and the actor trunk.
    pub hidden_dim: usize,
    /// F: the encoder output.
    pub feature_dim: usize,
    /// Conv channels.
    pub num_filters: usize,
    /// Agent steps of uniform random actions before the first update.
    pub init_steps: u64,
    /// Transitions.
    pub replay_capacity: usize,
    pub action_repeat: usize,
    pub frame_stack: usize,
    pub augmentation: Augmentation,
    /// Adam learning rate of the actor and the critic.
    pub lr: f32,
    /// Adam learning rate of the aux optimiser (online encoder, dynamics, predictors, W).
    pub encoder_lr: f32,
    /// Adam learning rate of log alpha.
    pub alpha_lr: f32,
    /// Initial alpha.
    pub init_temperature: f32,
    pub discount: f32,
    /// EMA rate of the critic target's Q heads.
    pub critic_tau: f32,
    /// EMA rate of the critic target's encoder (the target encoder f_xi).
    pub encoder_tau: f32,
    /// Updates between actor (and temperature) steps.
    pub actor_update_freq: u64,
    /// Updates between EMA updates of the critic target.
    pub target_update_freq: u64,
    pub lambda_pred: f32,
    /// Weight of the consistency term (cosine L_cons, or InfoNCE for pcr-contrastive).
    pub lambda_cons: f32,
    /// Environment steps between evaluations (and one at the end).
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Updates between metric readbacks / log lines.
    pub log_every: u64,
    /// Environment steps between checkpoints (and one at the end).
    pub checkpoint_every: u64,
    /// M: augmented views of each observation the critic loss sums over (DrQ's M; 1 elsewhere).
    pub critic_views: usize,
    /// K: augmented views of each next observation the TD target averages over (DrQ's K).
    pub target_views: usize,

    // --- options (docs/algorithm.md#open-choices) ---
    /// Side of the rendered square frame.
    pub image_size: usize,
    /// The camera rendered (pixels and videos): the task's own by default (`pcr-gpu tasks`).
    pub camera: usize,
    /// tanh after the encoder's LayerNorm.
    pub encoder_tanh: bool,
    /// The conv weights' initialisation.
    pub conv_init: ConvInit,
    /// The tanh squash's log-determinant in log pi.
    pub squash: Squash,
    pub target_view: TargetView,
    /// Hidden width of the dynamics model and the predictors.
    pub aux_hidden_dim: usize,
    /// Adam beta1 of actor, critic and aux (beta2 is 0.999 everywhere).
    pub beta1: f32,
    /// Adam beta1 of log alpha.
    pub alpha_beta1: f32,
    pub adam_eps: f32,
    /// Seed of the separate evaluation env.
    pub eval_seed: u32,
    /// Checkpoints kept in the run directory (oldest removed first).
    pub checkpoint_keep: usize,

    // --- outputs (no effect on the run's numbers) ---
    /// TensorBoard event files in DIR/tb, written with metrics.jsonl.
    pub tensorboard: bool,
    /// A GIF of the first episode of each evaluation, DIR/videos/eval-ENVSTEP.gif.
    pub eval_video: bool,
    /// Seconds between progress lines when stderr is not a terminal (a log, Slurm, nohup).
    pub progress_every_s: u64,

    /// Which derived keys a layer set (never written, never compared).
    #[serde(skip)]
    pub explicit: Explicit,
}

/// The derived keys (`eval_seed`, `encoder_lr`, `aux_hidden_dim`, `checkpoint_every`) a layer set
/// itself: such a key keeps its value when its source changes, even a value equal to the derived
/// one. How the configuration was built, not part of its value: equal for any two configurations.
#[derive(Clone, Debug, Default)]
pub struct Explicit(std::collections::BTreeSet<&'static str>);

impl Explicit {
    pub(crate) fn has(&self, key: &str) -> bool {
        self.0.contains(key)
    }

    pub(crate) fn insert(&mut self, key: &'static str) {
        self.0.insert(key);
    }
}

impl PartialEq for Explicit {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl Config {
    /// Every single-key range, then the rules relating keys. The first violation is the error.
    pub fn validate(&self) -> Result<()> {
        for key in KEYS {
            self.check_key(key).map_err(Error::Config)?;
        }
        if self.replay_capacity < self.batch_size {
            return Err(Error::Config(range_error(
                "replay_capacity",
                self.replay_capacity,
                &format!(">= batch_size ({})", self.batch_size),
            )));
        }
        let min_image = self.min_image_size();
        if self.image_size < min_image {
            let how = match self.augmentation {
                Augmentation::Crop => format!("crop takes image_size - {CROP_MARGIN}"),
                Augmentation::Translate => {
                    format!("translate pads to image_size + {TRANSLATE_PAD}")
                }
                Augmentation::Shift => "shift keeps image_size".to_string(),
            };
            return Err(Error::Config(format!(
                "config key image_size = {} is too small for augmentation {}: the encoder needs an input of >= {MIN_ENCODER_INPUT} pixels and {how}, so image_size must be >= {min_image}",
                self.image_size, self.augmentation
            )));
        }
        for (key, value) in WEIGHT_KEYS.into_iter().zip(self.weights()) {
            if !self.variant.has_weight(key) && value != 0.0 {
                let with: Vec<&str> = Variant::all()
                    .iter()
                    .filter(|v| v.has_weight(key))
                    .map(|v| v.name())
                    .collect();
                return Err(Error::Config(format!(
                    "config key {key} = {value} is not allowed with variant {}: must be 0 ({} has no term it weighs; variants that have one: {})",
                    self.variant,
                    self.variant,
                    with.join(", ")
                )));
            }
        }
        Ok(())
    }

    /// The values of [`WEIGHT_KEYS`].
    pub fn weights(&self) -> [f32; WEIGHT_KEYS.len()] {
        [self.lambda_pred, self.lambda_cons]
    }

    /// Sets every key of [`WEIGHT_KEYS`], and the view counts, to the variant's preset.
    pub(super) fn reset_variant_keys(&mut self) {
        [self.lambda_pred, self.lambda_cons] = self.variant.default_weights();
        let v = self.variant.algo().views;
        (self.critic_views, self.target_views) = (v.obs, v.next);
    }

    /// The weight of each of the variant's terms, in their order: its weight key's value, or
    /// the term's fixed weight.
    pub fn term_weights(&self) -> Vec<f32> {
        let w = self.weights();
        self.variant
            .algo()
            .terms
            .iter()
            .map(|t| match t.weight_key {
                Some(k) => WEIGHT_KEYS
                    .iter()
                    .position(|&x| x == k)
                    .map_or(0.0, |i| w[i]),
                None => t.weight,
            })
            .collect()
    }

    /// The smallest `image_size` the augmentation and the conv stack allow.
    pub fn min_image_size(&self) -> usize {
        match self.augmentation {
            Augmentation::Crop => MIN_ENCODER_INPUT + CROP_MARGIN,
            Augmentation::Translate => MIN_ENCODER_INPUT.saturating_sub(TRANSLATE_PAD).max(1),
            Augmentation::Shift => MIN_ENCODER_INPUT,
        }
    }

    /// Agent steps of the run: ceil(env_steps / action_repeat).
    pub fn agent_steps(&self) -> u64 {
        self.env_steps.div_ceil(self.action_repeat.max(1) as u64)
    }

    /// The augmentation as the kernels know it.
    pub fn augment_mode(&self) -> crate::backend::AugmentMode {
        match self.augmentation {
            Augmentation::Crop => crate::backend::AugmentMode::Crop,
            Augmentation::Translate => crate::backend::AugmentMode::Translate,
            Augmentation::Shift => crate::backend::AugmentMode::Shift,
        }
    }

    /// Side of the augmented image the encoder sees (`AugmentMode::out_size`).
    pub fn crop_size(&self) -> usize {
        self.augment_mode().out_size(self.image_size)
    }

    /// The resolved configuration as the text of a run's config.toml.
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(self).expect("a Config always serializes");
        format!(
            "# pcr-gpu resolved configuration: every key is required (adapter may be absent).\n{body}"
        )
    }

    /// Reads `run_dir/config.toml`: a full configuration, every key present, then validated.
    pub fn load_run(run_dir: &Path) -> Result<Config> {
        let path = run_dir.join(RUN_CONFIG_FILE);
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(&path).map_err(|e| {
            Error::Checkpoint(format!(
                "{origin}: cannot read the run's configuration: {e}"
            ))
        })?;
        Config::from_full_toml(&text, &origin)
    }

    /// A full configuration from TOML text (every key except `adapter` required).
    pub fn from_full_toml(text: &str, origin: &str) -> Result<Config> {
        let table: toml::Table = toml::from_str(text).map_err(|e| {
            Error::Config(format!(
                "{origin}: not valid TOML: {}",
                e.message().trim().replace('\n', " ")
            ))
        })?;
        if let Some(k) = table.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(Error::Config(format!("{origin}: {}", unknown_key(k))));
        }
        if let Some(k) = KEYS
            .iter()
            .find(|k| !OPTIONAL_KEYS.contains(k) && !table.contains_key(**k))
        {
            return Err(Error::Config(format!(
                "{origin}: missing config key '{k}' (a run's config.toml lists every key)"
            )));
        }
        let get_str = |k: &str| table.get(k).and_then(|v| v.as_str()).unwrap_or_default();
        let variant: Variant = get_str("variant")
            .parse()
            .map_err(|e: Error| Error::Config(format!("{origin}: {e}")))?;
        let obs: ObsKind = get_str("obs")
            .parse()
            .map_err(|e: Error| Error::Config(format!("{origin}: {e}")))?;
        let mut cfg = Config::preset(get_str("task"), variant, obs)
            .map_err(|e| Error::Config(format!("{origin}: {e}")))?;
        cfg.apply_table(&table, origin)?;
        cfg.validate()
            .map_err(|e| Error::Config(format!("{origin}: {e}")))?;
        Ok(cfg)
    }

    /// Writes `run_dir/config.toml` atomically (a temporary file, then a rename).
    pub fn save_run(&self, run_dir: &Path) -> Result<()> {
        let io = |what: &str, p: &Path, e: std::io::Error| {
            Error::Train(format!("{}: cannot {what}: {e}", p.display()))
        };
        std::fs::create_dir_all(run_dir).map_err(|e| io("create the run directory", run_dir, e))?;
        let path = run_dir.join(RUN_CONFIG_FILE);
        let tmp = run_dir.join(format!("{RUN_CONFIG_FILE}.tmp"));
        std::fs::write(&tmp, self.to_toml()).map_err(|e| io("write", &tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| io("rename into place", &path, e))?;
        Ok(())
    }
}
