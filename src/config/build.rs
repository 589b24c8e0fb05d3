//! The one way a new run's configuration is built, for `pcr-gpu train` and `pcr-gpu sweep` alike:
//! the preset, then the layers in a fixed order, then validation.
use super::*;

/// What a new run is asked for; everything left `None` or empty keeps the preset's value.
#[derive(Clone, Debug, Default)]
pub struct Build<'a> {
    pub task: &'a str,
    /// Default `pcr`.
    pub variant: Option<Variant>,
    /// Default pixels.
    pub obs: Option<ObsKind>,
    /// A TOML file's text and its name for errors (`--config`).
    pub toml: Option<(&'a str, &'a str)>,
    /// `--set key=value` layers, applied after the TOML file.
    pub sets: &'a [String],
    pub seed: Option<u32>,
    pub env_steps: Option<u64>,
    pub backend: Option<BackendKind>,
    pub adapter: Option<&'a str>,
}

impl Config {
    /// The preset of `b.task`, `b.variant` and `b.obs`; then the TOML file, the `--set` layers,
    /// and the command's own options (seed, env steps, backend, adapter); then [`Config::validate`].
    pub fn build(b: &Build) -> Result<Config> {
        let variant = b.variant.unwrap_or(Variant::PCR);
        let mut cfg = Config::preset(b.task, variant, b.obs.unwrap_or(ObsKind::Pixels))?;
        if let Some((text, origin)) = b.toml {
            cfg.apply_toml(text, origin)?;
        }
        for kv in b.sets {
            cfg.apply_set(kv)?;
        }
        if let Some(s) = b.seed {
            // Through the key table, so that eval_seed follows the seed as a `--set seed=` does
            // (unless a layer above set eval_seed itself).
            cfg.apply_set(&format!("seed={s}"))?;
        }
        if let Some(n) = b.env_steps {
            cfg.env_steps = n;
        }
        if let Some(k) = b.backend {
            cfg.backend = k;
        }
        if let Some(a) = b.adapter {
            cfg.adapter = Some(a.to_string());
        }
        cfg.validate()?;
        Ok(cfg)
    }
}
