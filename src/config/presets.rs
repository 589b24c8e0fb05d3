//! The presets: Table B.1 per task (docs/algorithm.md#presets) and the shared values.
use super::*;

/// The values of Table B.1 that differ between tasks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskPreset {
    pub action_repeat: usize,
    pub lr: f32,
    pub augmentation: Augmentation,
    /// 50 (Table B.1) but for humanoid, whose DrQ-v2 configuration sets 100.
    pub feature_dim: usize,
    /// The task's camera (`env::TaskSpec::camera`).
    pub camera: usize,
}

/// Table B.1 for the paper's six; for the other tasks DrQ-v2's action repeat of 2 with the
/// learning rate of Table B.1's other tasks, and the augmentation of the domain's paper task
/// (translate for a new domain); humanoid takes DrQ-v2's own overrides (lr 8e-5, feature_dim
/// 100). docs/algorithm.md#presets. Unknown task: an error naming the valid tasks.
pub fn task_preset(task: &str) -> Result<TaskPreset> {
    use Augmentation::{Crop, Translate};
    let (action_repeat, lr, augmentation) = match task {
        "cartpole-swingup" => (8, 1e-3, Translate),
        "reacher-easy" => (4, 1e-3, Translate),
        "cheetah-run" => (4, 2e-4, Translate),
        "walker-walk" => (2, 1e-3, Crop),
        "ball_in_cup-catch" => (4, 1e-3, Translate),
        "finger-spin" => (2, 1e-3, Translate),
        "walker-stand" | "walker-run" => (2, 1e-3, Crop),
        t if t.starts_with("humanoid-") => (2, 8e-5, Translate),
        t if crate::env::spec(t).is_some() => (2, 1e-3, Translate),
        _ => return Err(Error::Config(unknown_task(task))),
    };
    let feature_dim = if task.starts_with("humanoid-") {
        100
    } else {
        50
    };
    let camera = crate::env::spec(task).map_or(0, |s| s.camera);
    Ok(TaskPreset {
        action_repeat,
        lr,
        augmentation,
        feature_dim,
        camera,
    })
}

pub(super) fn unknown_task(task: &str) -> String {
    format!("config key task: {}", crate::env::unknown_task(task))
}

impl Config {
    pub fn preset(task: &str, variant: Variant, obs: ObsKind) -> Result<Config> {
        let t = task_preset(task)?;
        let [lambda_pred, lambda_cons] = variant.default_weights();
        let views = variant.algo().views;
        let hidden_dim = 1024;
        let seed = 1; // `train --seed`'s default (docs/cli.md#command-line)
        let mut c = Config {
            task: task.to_owned(),
            variant,
            seed,
            obs,
            backend: BackendKind::Gpu,
            env_steps: 100_000,
            adapter: None,
            batch_size: 512,
            hidden_dim,
            feature_dim: t.feature_dim,
            num_filters: 32,
            init_steps: 1000,
            replay_capacity: 100_000,
            action_repeat: t.action_repeat,
            frame_stack: 3,
            augmentation: t.augmentation,
            lr: t.lr,
            encoder_lr: t.lr,
            alpha_lr: 1e-4,
            init_temperature: 0.1,
            discount: 0.99,
            critic_tau: 0.01,
            encoder_tau: 0.05,
            actor_update_freq: 2,
            target_update_freq: 2,
            lambda_pred,
            lambda_cons,
            eval_every: 10_000,
            eval_episodes: 10,
            log_every: 100,
            // A checkpoint at every evaluation: only the frames since the last one are written.
            checkpoint_every: 10_000,
            critic_views: views.obs,
            target_views: views.next,
            image_size: 100,
            camera: t.camera,
            encoder_tanh: false,
            conv_init: ConvInit::DeltaOrthogonal,
            squash: Squash::Rad,
            target_view: TargetView::Center,
            aux_hidden_dim: hidden_dim,
            beta1: 0.9,
            alpha_beta1: 0.5,
            adam_eps: 1e-8,
            eval_seed: seed.wrapping_add(EVAL_SEED_OFFSET),
            checkpoint_keep: 2,
            tensorboard: true,
            eval_video: false,
            progress_every_s: 60,
            explicit: Explicit::default(),
        };
        c.apply_variant_preset().map_err(Error::Config)?;
        Ok(c)
    }

    /// The variant's own preset values for the task ([`crate::agent::algos::Preset`]).
    fn apply_variant_preset(&mut self) -> std::result::Result<(), String> {
        let variant = self.variant;
        for &(key, text) in (variant.algo().preset)(&self.task) {
            let v = toml_value(text).map_err(|e| format!("variant {variant}'s preset: {e}"))?;
            self.set_key(key, &v)
                .map_err(|e| format!("variant {variant}'s preset: {e}"))?;
        }
        Ok(())
    }

    /// After the task or the variant changed in a layer: every key the variant's preset set
    /// before or sets now gets the value a fresh preset of (task, variant) gives it.
    pub(super) fn rederive_variant_preset(
        &mut self,
        before: &Config,
    ) -> std::result::Result<(), String> {
        let old = (before.variant.algo().preset)(&before.task);
        let new = (self.variant.algo().preset)(&self.task);
        if old.is_empty() && new.is_empty() {
            return Ok(());
        }
        let fresh =
            Config::preset(&self.task, self.variant, self.obs).map_err(|e| e.to_string())?;
        let table = toml::Table::try_from(&fresh).map_err(|e| e.to_string())?;
        // Through the setter, so keys derived from these follow them as in the fresh preset.
        for (key, _) in old.iter().chain(new) {
            if let Some(v) = table.get(*key) {
                self.set_key(key, v)?;
            }
        }
        Ok(())
    }
}

/// One TOML value written as text (`1e-3`, `"crop"`, `true`).
fn toml_value(text: &str) -> std::result::Result<toml::Value, String> {
    let t: toml::Table = format!("v = {text}")
        .parse()
        .map_err(|e| format!("{text:?} is not a TOML value: {e}"))?;
    Ok(t["v"].clone())
}
