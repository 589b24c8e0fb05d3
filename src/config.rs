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
//!   (`lambda_pred`, `lambda_cons`). Later keys of the same layer, and later layers, override them.
//! - Derived defaults follow their source while they still equal the value derived from it:
//!   `encoder_lr` follows `lr`, `aux_hidden_dim` follows `hidden_dim`, `eval_seed` follows `seed`
//!   (`seed + EVAL_SEED_OFFSET`). Set the derived key explicitly to decouple it.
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
use crate::agent::{LossVariant, LOSSES};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// `eval_seed` defaults to `seed + EVAL_SEED_OFFSET` (wrapping): the evaluation env gets its own
/// episode sequence, disjoint from training's for any seed a person would pick, and a run with a
/// different `seed` also gets a different evaluation sequence.
pub const EVAL_SEED_OFFSET: u32 = 1_000_000;

/// The smallest input side the pixel encoder accepts: Conv 3x3 stride 2 then three Conv 3x3 stride 1,
/// no padding, must leave at least 1 x 1 (15 -> 7 -> 5 -> 3 -> 1).
pub const MIN_ENCODER_INPUT: usize = 15;

pub use crate::backend::{CROP_MARGIN, TRANSLATE_PAD};

/// The file of a run directory holding its resolved configuration.
pub const RUN_CONFIG_FILE: &str = "config.toml";

/// A string-valued enum of the configuration: names, parsing and the error listing the names.
trait Named: Sized + Copy + PartialEq + 'static {
    /// What the enum is, for error messages ("variant").
    const WHAT: &'static str;
    fn all() -> &'static [Self];
    fn name(self) -> &'static str;

    fn names() -> String {
        Self::all()
            .iter()
            .map(|v| v.name())
            .collect::<Vec<_>>()
            .join(", ")
    }

    fn parse_name(s: &str) -> Result<Self> {
        Self::all()
            .iter()
            .copied()
            .find(|v| v.name() == s)
            .ok_or_else(|| {
                Error::Config(format!(
                    "unknown {} '{s}': must be one of {}",
                    Self::WHAT,
                    Self::names()
                ))
            })
    }
}

macro_rules! named_enum {
    ($(#[$meta:meta])* $ty:ident, $what:literal, $($(#[$vmeta:meta])* $var:ident = $name:literal),+ $(,)?) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
        pub enum $ty {
            $($(#[$vmeta])* #[serde(rename = $name)] $var),+
        }

        impl Named for $ty {
            const WHAT: &'static str = $what;
            fn all() -> &'static [Self] {
                $ty::ALL
            }
            fn name(self) -> &'static str {
                match self {
                    $($ty::$var => $name),+
                }
            }
        }

        impl $ty {
            /// Every value, in declaration order.
            pub const ALL: &'static [$ty] = &[$($ty::$var),+];
            /// The name used in TOML, `--set` and the CLI.
            pub fn name(self) -> &'static str {
                Named::name(self)
            }
        }

        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(Named::name(*self))
            }
        }

        impl FromStr for $ty {
            type Err = Error;
            fn from_str(s: &str) -> Result<Self> {
                <$ty as Named>::parse_name(s)
            }
        }
    };
}

named_enum!(
    /// What the agent observes.
    ObsKind, "observation kind",
    /// Stacked rendered RGB frames.
    Pixels = "pixels",
    /// The flat proprioceptive state vector.
    State = "state",
);

named_enum!(
    /// Where the networks run.
    BackendKind, "backend",
    Gpu = "gpu",
    Cpu = "cpu",
);

named_enum!(
    /// The image augmentation (docs/algorithm.md#augmentation).
    Augmentation, "augmentation",
    /// A random (image_size - 16)-square window of the rendered frame.
    Crop = "crop",
    /// The rendered frame pasted into a zero (image_size + 8)-square canvas.
    Translate = "translate",
);

named_enum!(
    /// Which view of o_t, o_{t+1} the target encoder sees in the auxiliary losses.
    TargetView, "target view",
    /// The original view: centre crop / centre translate.
    Center = "center",
    /// The same random augmentation as the online view.
    Random = "random",
);

/// The algorithm (docs/algorithm.md#variants): `rad` (no auxiliary loss) or one of the
/// auxiliary losses of `agent::LOSSES` (a new loss registered there is a variant here).
#[derive(Clone, Copy)]
pub struct Variant(Option<&'static LossVariant>);

impl Variant {
    pub const RAD: Variant = Variant(None);
    pub const PCR: Variant = Variant(Some(&crate::agent::losses::pcr::PCR));

    /// Every variant: the auxiliary losses in their registry's order, then `rad`.
    pub fn all() -> &'static [Variant] {
        static ALL: std::sync::LazyLock<Vec<Variant>> = std::sync::LazyLock::new(|| {
            let mut v: Vec<Variant> = LOSSES.iter().map(|&l| Variant(Some(l))).collect();
            v.push(Variant::RAD);
            v
        });
        &ALL
    }

    /// The name used in TOML, `--set` and the CLI.
    pub fn name(self) -> &'static str {
        self.0.map_or("rad", |l| l.name)
    }

    /// Its auxiliary loss; `None` for `rad`.
    pub fn aux(self) -> Option<&'static LossVariant> {
        self.0
    }

    /// (lambda_pred, lambda_cons) of the variant's preset.
    pub fn default_lambdas(self) -> (f32, f32) {
        self.0.map_or((0.0, 0.0), |l| {
            (l.lambda_pred.unwrap_or(0.0), l.lambda_cons.unwrap_or(0.0))
        })
    }

    /// Whether the variant has the prediction term L_pred.
    pub fn has_pred(self) -> bool {
        self.0.is_some_and(|l| l.lambda_pred.is_some())
    }

    /// Whether the variant has a consistency term (cosine L_cons or InfoNCE).
    pub fn has_cons(self) -> bool {
        self.0.is_some_and(|l| l.lambda_cons.is_some())
    }
}

impl Named for Variant {
    const WHAT: &'static str = "variant";
    fn all() -> &'static [Self] {
        Variant::all()
    }
    fn name(self) -> &'static str {
        Variant::name(self)
    }
}

impl PartialEq for Variant {
    fn eq(&self, other: &Self) -> bool {
        self.name() == other.name()
    }
}

impl Eq for Variant {}

impl std::hash::Hash for Variant {
    fn hash<H: std::hash::Hasher>(&self, h: &mut H) {
        self.name().hash(h)
    }
}

impl fmt::Debug for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Variant {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        <Variant as Named>::parse_name(s)
    }
}

impl Serialize for Variant {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Variant {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// The values of Table B.1 that differ between tasks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskPreset {
    pub action_repeat: usize,
    pub lr: f32,
    pub augmentation: Augmentation,
}

/// Table B.1 for one task; unknown task: an error naming the valid tasks.
pub fn task_preset(task: &str) -> Result<TaskPreset> {
    use Augmentation::{Crop, Translate};
    let (action_repeat, lr, augmentation) = match task {
        "cartpole-swingup" => (8, 1e-3, Translate),
        "reacher-easy" => (4, 1e-3, Translate),
        "cheetah-run" => (4, 2e-4, Translate),
        "walker-walk" => (2, 1e-3, Crop),
        "ball_in_cup-catch" => (4, 1e-3, Translate),
        "finger-spin" => (2, 1e-3, Translate),
        _ => return Err(Error::Config(unknown_task(task))),
    };
    Ok(TaskPreset {
        action_repeat,
        lr,
        augmentation,
    })
}

fn unknown_task(task: &str) -> String {
    format!(
        "config key task = \"{task}\" is not a task: must be one of {}",
        crate::env::TASKS.join(", ")
    )
}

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

    // --- options (docs/algorithm.md#open-choices) ---
    /// Side of the rendered square frame.
    pub image_size: usize,
    /// tanh after the encoder's LayerNorm.
    pub encoder_tanh: bool,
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
}

/// What kind of TOML value a key takes; `--set` reads string-like values verbatim.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Text,
    Other,
}

/// Conversion of one TOML value to a field's type; the error is the expected type, in words.
trait FromValue: Sized {
    const KIND: Kind;
    const TYPE: &'static str;
    fn from_value(v: &toml::Value) -> std::result::Result<Self, String>;
}

fn type_error<T: FromValue>() -> String {
    format!("expected {}", T::TYPE)
}

macro_rules! unsigned_from_value {
    ($($t:ty => $name:literal),*) => {$(
        impl FromValue for $t {
            const KIND: Kind = Kind::Other;
            const TYPE: &'static str = $name;
            fn from_value(v: &toml::Value) -> std::result::Result<Self, String> {
                match v {
                    toml::Value::Integer(i) => <$t>::try_from(*i).map_err(|_| type_error::<Self>()),
                    _ => Err(type_error::<Self>()),
                }
            }
        }
    )*};
}
unsigned_from_value!(
    u32 => "a non-negative integer (at most 4294967295)",
    u64 => "a non-negative integer",
    usize => "a non-negative integer"
);

impl FromValue for f32 {
    const KIND: Kind = Kind::Other;
    const TYPE: &'static str = "a number";
    fn from_value(v: &toml::Value) -> std::result::Result<Self, String> {
        match v {
            toml::Value::Float(x) => Ok(*x as f32),
            toml::Value::Integer(i) => Ok(*i as f32),
            _ => Err(type_error::<Self>()),
        }
    }
}

impl FromValue for bool {
    const KIND: Kind = Kind::Other;
    const TYPE: &'static str = "true or false";
    fn from_value(v: &toml::Value) -> std::result::Result<Self, String> {
        v.as_bool().ok_or_else(type_error::<Self>)
    }
}

impl FromValue for String {
    const KIND: Kind = Kind::Text;
    const TYPE: &'static str = "a string";
    fn from_value(v: &toml::Value) -> std::result::Result<Self, String> {
        v.as_str().map(str::to_owned).ok_or_else(type_error::<Self>)
    }
}

impl FromValue for Option<String> {
    const KIND: Kind = Kind::Text;
    const TYPE: &'static str = "a string (\"\" for none)";
    fn from_value(v: &toml::Value) -> std::result::Result<Self, String> {
        match v.as_str() {
            Some("") => Ok(None),
            Some(s) => Ok(Some(s.to_owned())),
            None => Err(type_error::<Self>()),
        }
    }
}

macro_rules! enum_from_value {
    ($($t:ty => $name:literal),*) => {$(
        impl FromValue for $t {
            const KIND: Kind = Kind::Text;
            const TYPE: &'static str = $name;
            fn from_value(v: &toml::Value) -> std::result::Result<Self, String> {
                let s = v.as_str().ok_or_else(|| {
                    format!("expected a string, one of {}", <$t as Named>::names())
                })?;
                <$t as Named>::parse_name(s)
                    .map_err(|_| format!("must be one of {}", <$t as Named>::names()))
            }
        }
    )*};
}
enum_from_value!(
    Variant => "a variant name",
    ObsKind => "an observation kind",
    BackendKind => "a backend name",
    Augmentation => "an augmentation name",
    TargetView => "a target view name"
);

fn kind_of<T: FromValue>(_: &T) -> Kind {
    T::KIND
}

/// `key = value` as the user would write it in TOML, for messages.
fn show(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("\"{s}\""),
        other => other.to_string(),
    }
}

/// The one table of keys: generates [`KEYS`], the setter and the kind lookup, all from the field
/// list, so a new field is one line here (the tests check this list against the struct).
macro_rules! config_keys {
    ($($name:ident),+ $(,)?) => {
        /// Every configuration key, in the order a layer applies them.
        pub const KEYS: &[&str] = &[$(stringify!($name)),+];

        impl Config {
            /// Sets one field from a TOML value; the error is "what was expected".
            fn set_raw(&mut self, key: &str, v: &toml::Value) -> std::result::Result<(), String> {
                match key {
                    $(stringify!($name) => self.$name = FromValue::from_value(v)?,)+
                    _ => return Err("unknown key".into()),
                }
                Ok(())
            }

            fn key_kind(&self, key: &str) -> Option<Kind> {
                match key {
                    $(stringify!($name) => Some(kind_of(&self.$name)),)+
                    _ => None,
                }
            }
        }
    };
}

config_keys!(
    task,
    variant,
    seed,
    obs,
    backend,
    env_steps,
    adapter,
    batch_size,
    hidden_dim,
    feature_dim,
    num_filters,
    init_steps,
    replay_capacity,
    action_repeat,
    frame_stack,
    augmentation,
    lr,
    encoder_lr,
    alpha_lr,
    init_temperature,
    discount,
    critic_tau,
    encoder_tau,
    actor_update_freq,
    target_update_freq,
    lambda_pred,
    lambda_cons,
    eval_every,
    eval_episodes,
    log_every,
    checkpoint_every,
    image_size,
    encoder_tanh,
    target_view,
    aux_hidden_dim,
    beta1,
    alpha_beta1,
    adam_eps,
    eval_seed,
    checkpoint_keep,
    tensorboard,
    eval_video,
);

/// Keys a run's config.toml may leave out: `adapter`, and the outputs added after runs were
/// written without them (their defaults apply).
const OPTIONAL_KEYS: &[&str] = &["adapter", "tensorboard", "eval_video"];

/// Levenshtein distance, for "did you mean".
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, &cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

fn unknown_key(key: &str) -> String {
    let best = KEYS
        .iter()
        .map(|k| (edit_distance(key, k), *k))
        .min()
        .filter(|(d, k)| *d <= (k.len() / 3).max(2));
    match best {
        Some((_, k)) => format!("unknown config key '{key}' (did you mean '{k}'?)"),
        None => format!(
            "unknown config key '{key}': valid keys are {}",
            KEYS.join(", ")
        ),
    }
}

fn range_error(key: &str, value: impl fmt::Display, rule: &str) -> String {
    format!("config key {key} = {value} is out of range: must be {rule}")
}

fn at_least<T: PartialOrd + fmt::Display>(
    key: &str,
    v: T,
    min: T,
) -> std::result::Result<(), String> {
    if v >= min {
        Ok(())
    } else {
        Err(range_error(key, v, &format!(">= {min}")))
    }
}

fn positive(key: &str, v: f32) -> std::result::Result<(), String> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(range_error(key, v, "> 0 and finite"))
    }
}

fn in_range(
    key: &str,
    v: f32,
    lo: f32,
    hi: f32,
    lo_open: bool,
    hi_open: bool,
) -> std::result::Result<(), String> {
    let ok = (if lo_open { v > lo } else { v >= lo }) && (if hi_open { v < hi } else { v <= hi });
    if ok {
        Ok(())
    } else {
        let rule = format!(
            "in {}{lo}, {hi}{}",
            if lo_open { "(" } else { "[" },
            if hi_open { ")" } else { "]" }
        );
        Err(range_error(key, v, &rule))
    }
}

impl Config {
    /// Table B.1 for `task`, the shared values of docs/algorithm.md#presets and the variant's
    /// lambdas.
    pub fn preset(task: &str, variant: Variant, obs: ObsKind) -> Result<Config> {
        let t = task_preset(task)?;
        let (lambda_pred, lambda_cons) = variant.default_lambdas();
        let hidden_dim = 1024;
        let seed = 1; // the issue's `--seed 1` default
        Ok(Config {
            task: task.to_owned(),
            variant,
            seed,
            obs,
            backend: BackendKind::Gpu,
            env_steps: 100_000,
            adapter: None,
            batch_size: 512,
            hidden_dim,
            feature_dim: 50,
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
            checkpoint_every: 50_000,
            image_size: 100,
            encoder_tanh: false,
            target_view: TargetView::Center,
            aux_hidden_dim: hidden_dim,
            beta1: 0.9,
            alpha_beta1: 0.5,
            adam_eps: 1e-8,
            eval_seed: seed.wrapping_add(EVAL_SEED_OFFSET),
            checkpoint_keep: 2,
            tensorboard: true,
            eval_video: false,
        })
    }

    /// Applies a TOML table of overrides (any subset of [`KEYS`], flat); `origin` names it in errors.
    pub fn apply_toml(&mut self, text: &str, origin: &str) -> Result<()> {
        let table: toml::Table = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| {
                    format!(
                        " line {}",
                        text[..s.start.min(text.len())].lines().count().max(1)
                    )
                })
                .unwrap_or_default();
            Error::Config(format!(
                "{origin}:{line}: not valid TOML: {}",
                e.message().trim().replace('\n', " ")
            ))
        })?;
        self.apply_table(&table, origin)
    }

    /// Applies one `--set key=value`: the value is read as the key's type (numbers, true/false,
    /// names of enums and strings verbatim, quotes optional).
    pub fn apply_set(&mut self, kv: &str) -> Result<()> {
        let origin = "--set";
        let (key, raw) = kv.split_once('=').ok_or_else(|| {
            Error::Config(format!(
                "{origin} {kv}: expected key=value (e.g. --set batch_size=256)"
            ))
        })?;
        let (key, raw) = (key.trim(), raw.trim());
        let kind = self
            .key_kind(key)
            .ok_or_else(|| Error::Config(format!("{origin}: {}", unknown_key(key))))?;
        let value = match kind {
            Kind::Text => {
                let unquoted = raw
                    .strip_prefix('"')
                    .and_then(|r| r.strip_suffix('"'))
                    .unwrap_or(raw);
                toml::Value::String(unquoted.to_owned())
            }
            Kind::Other => {
                let doc = format!("v = {raw}");
                match toml::from_str::<toml::Table>(&doc) {
                    Ok(mut t) => t.remove("v").expect("parsed key"),
                    Err(_) => toml::Value::String(raw.to_owned()),
                }
            }
        };
        let mut table = toml::Table::new();
        table.insert(key.to_owned(), value);
        self.apply_table(&table, origin)
    }

    /// The shared path of both kinds of layer: unknown keys first, then each key in [`KEYS`] order.
    /// A layer applies whole or not at all: on an error `self` is unchanged.
    fn apply_table(&mut self, table: &toml::Table, origin: &str) -> Result<()> {
        if let Some(k) = table.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(Error::Config(format!("{origin}: {}", unknown_key(k))));
        }
        let mut next = self.clone();
        for key in KEYS {
            if let Some(v) = table.get(*key) {
                next.set_key(key, v)
                    .map_err(|e| Error::Config(format!("{origin}: {e}")))?;
            }
        }
        *self = next;
        Ok(())
    }

    /// One key: type conversion, the derived-key rules of the module docs, the single-key check.
    fn set_key(&mut self, key: &str, v: &toml::Value) -> std::result::Result<(), String> {
        let before = self.clone();
        self.set_raw(key, v).map_err(|e| {
            if e.starts_with("must be") {
                format!("config key {key} = {} is not allowed: {e}", show(v))
            } else {
                format!("config key {key}: {e}, got {}", show(v))
            }
        })?;
        match key {
            "task" if self.task != before.task => {
                let t = task_preset(&self.task).map_err(|_| unknown_task(&self.task))?;
                self.action_repeat = t.action_repeat;
                self.lr = t.lr;
                self.encoder_lr = t.lr;
                self.augmentation = t.augmentation;
            }
            "variant" if self.variant != before.variant => {
                (self.lambda_pred, self.lambda_cons) = self.variant.default_lambdas();
            }
            "seed" if before.eval_seed == before.seed.wrapping_add(EVAL_SEED_OFFSET) => {
                self.eval_seed = self.seed.wrapping_add(EVAL_SEED_OFFSET);
            }
            "lr" if before.encoder_lr == before.lr => self.encoder_lr = self.lr,
            "hidden_dim" if before.aux_hidden_dim == before.hidden_dim => {
                self.aux_hidden_dim = self.hidden_dim
            }
            _ => {}
        }
        self.check_key(key)
    }

    /// The range check of one key on its own (no other key involved).
    fn check_key(&self, key: &str) -> std::result::Result<(), String> {
        match key {
            "task" if !crate::env::TASKS.contains(&self.task.as_str()) => {
                Err(unknown_task(&self.task))
            }
            "env_steps" => at_least(key, self.env_steps, 1),
            "batch_size" => at_least(key, self.batch_size, 1),
            "hidden_dim" => at_least(key, self.hidden_dim, 1),
            "feature_dim" => at_least(key, self.feature_dim, 1),
            "num_filters" => at_least(key, self.num_filters, 1),
            "aux_hidden_dim" => at_least(key, self.aux_hidden_dim, 1),
            "init_steps" => at_least(key, self.init_steps, 1),
            "replay_capacity" => at_least(key, self.replay_capacity, 1),
            "action_repeat" => at_least(key, self.action_repeat, 1),
            "frame_stack" => at_least(key, self.frame_stack, 1),
            "lr" => positive(key, self.lr),
            "encoder_lr" => positive(key, self.encoder_lr),
            "alpha_lr" => positive(key, self.alpha_lr),
            "init_temperature" => positive(key, self.init_temperature),
            "adam_eps" => positive(key, self.adam_eps),
            "discount" => in_range(key, self.discount, 0.0, 1.0, false, false),
            "critic_tau" => in_range(key, self.critic_tau, 0.0, 1.0, true, false),
            "encoder_tau" => in_range(key, self.encoder_tau, 0.0, 1.0, true, false),
            "beta1" => in_range(key, self.beta1, 0.0, 1.0, false, true),
            "alpha_beta1" => in_range(key, self.alpha_beta1, 0.0, 1.0, false, true),
            "lambda_pred" | "lambda_cons" => {
                let v = if key == "lambda_pred" {
                    self.lambda_pred
                } else {
                    self.lambda_cons
                };
                if v >= 0.0 && v.is_finite() {
                    Ok(())
                } else {
                    Err(range_error(key, v, ">= 0 and finite"))
                }
            }
            "actor_update_freq" => at_least(key, self.actor_update_freq, 1),
            "target_update_freq" => at_least(key, self.target_update_freq, 1),
            "eval_every" => at_least(key, self.eval_every, 1),
            "eval_episodes" => at_least(key, self.eval_episodes, 1),
            "log_every" => at_least(key, self.log_every, 1),
            "checkpoint_every" => at_least(key, self.checkpoint_every, 1),
            "checkpoint_keep" => at_least(key, self.checkpoint_keep, 1),
            "image_size" => at_least(key, self.image_size, 1),
            _ => Ok(()),
        }
    }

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
            };
            return Err(Error::Config(format!(
                "config key image_size = {} is too small for augmentation {}: the encoder needs an input of >= {MIN_ENCODER_INPUT} pixels and {how}, so image_size must be >= {min_image}",
                self.image_size, self.augmentation
            )));
        }
        for (key, value, has) in [
            ("lambda_pred", self.lambda_pred, self.variant.has_pred()),
            ("lambda_cons", self.lambda_cons, self.variant.has_cons()),
        ] {
            if !has && value != 0.0 {
                let term = if key == "lambda_pred" {
                    "prediction"
                } else {
                    "consistency"
                };
                return Err(Error::Config(format!(
                    "config key {key} = {value} is not allowed with variant {}: must be 0 ({} has no {term} term; choose variant pcr for it)",
                    self.variant, self.variant
                )));
            }
        }
        Ok(())
    }

    /// The smallest `image_size` the augmentation and the conv stack allow.
    pub fn min_image_size(&self) -> usize {
        match self.augmentation {
            Augmentation::Crop => MIN_ENCODER_INPUT + CROP_MARGIN,
            Augmentation::Translate => MIN_ENCODER_INPUT.saturating_sub(TRANSLATE_PAD).max(1),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::TASKS;

    fn pcr(task: &str) -> Config {
        Config::preset(task, Variant::PCR, ObsKind::Pixels).unwrap()
    }

    fn err(r: Result<impl fmt::Debug>) -> String {
        match r {
            Err(Error::Config(m)) => m,
            other => panic!("expected a Config error, got {other:?}"),
        }
    }

    #[test]
    fn presets_match_table_b1() {
        use Augmentation::{Crop, Translate};
        let table = [
            ("cartpole-swingup", 8, 1e-3, Translate),
            ("reacher-easy", 4, 1e-3, Translate),
            ("cheetah-run", 4, 2e-4, Translate),
            ("walker-walk", 2, 1e-3, Crop),
            ("ball_in_cup-catch", 4, 1e-3, Translate),
            ("finger-spin", 2, 1e-3, Translate),
        ];
        assert_eq!(table.len(), TASKS.len());
        for (task, repeat, lr, aug) in table {
            assert!(TASKS.contains(&task));
            let c = pcr(task);
            c.validate().unwrap();
            assert_eq!(c.task, task);
            assert_eq!(c.action_repeat, repeat, "{task}");
            assert_eq!(c.lr, lr, "{task}");
            assert_eq!(c.encoder_lr, lr, "{task}");
            assert_eq!(c.augmentation, aug, "{task}");
            // Shared values.
            assert_eq!(c.batch_size, 512);
            assert_eq!(c.init_steps, 1000);
            assert_eq!(c.replay_capacity, 100_000);
            assert_eq!(c.frame_stack, 3);
            assert_eq!(c.hidden_dim, 1024);
            assert_eq!(c.aux_hidden_dim, 1024);
            assert_eq!(c.feature_dim, 50);
            assert_eq!(c.num_filters, 32);
            assert_eq!(c.discount, 0.99);
            assert_eq!(c.init_temperature, 0.1);
            assert_eq!(c.actor_update_freq, 2);
            assert_eq!(c.target_update_freq, 2);
            assert_eq!(c.critic_tau, 0.01);
            assert_eq!(c.encoder_tau, 0.05);
            assert_eq!(c.alpha_lr, 1e-4);
            assert_eq!((c.lambda_pred, c.lambda_cons), (1.0, 1.0));
            assert_eq!(c.eval_every, 10_000);
            assert_eq!(c.eval_episodes, 10);
            assert_eq!(c.env_steps, 100_000);
            assert_eq!(c.image_size, 100);
            assert!(!c.encoder_tanh);
            assert_eq!(c.target_view, TargetView::Center);
            assert_eq!((c.beta1, c.alpha_beta1, c.adam_eps), (0.9, 0.5, 1e-8));
            assert_eq!(c.eval_seed, c.seed + EVAL_SEED_OFFSET);
            let s = if aug == Crop { 84 } else { 108 };
            assert_eq!(c.crop_size(), s);
            assert_eq!(c.agent_steps(), 100_000u64.div_ceil(repeat as u64));
        }
        assert_eq!(pcr("cheetah-run").agent_steps(), 25_000);
    }

    #[test]
    fn unknown_task_names_the_valid_tasks() {
        let m = err(Config::preset("hopper-hop", Variant::PCR, ObsKind::Pixels));
        assert!(m.contains("hopper-hop") && m.contains("task"), "{m}");
        for t in TASKS {
            assert!(m.contains(t), "{m}");
        }
    }

    #[test]
    fn enum_names_roundtrip_and_errors_list_names() {
        for v in Variant::all() {
            assert_eq!(v.to_string().parse::<Variant>().unwrap(), *v);
        }
        for v in ObsKind::ALL {
            assert_eq!(v.to_string().parse::<ObsKind>().unwrap(), *v);
        }
        for v in BackendKind::ALL {
            assert_eq!(v.to_string().parse::<BackendKind>().unwrap(), *v);
        }
        for v in Augmentation::ALL {
            assert_eq!(v.to_string().parse::<Augmentation>().unwrap(), *v);
        }
        for v in TargetView::ALL {
            assert_eq!(v.to_string().parse::<TargetView>().unwrap(), *v);
        }
        assert_eq!(
            "pcr-no-cons".parse::<Variant>().unwrap().aux(),
            Some(&crate::agent::losses::pcr::PCR_NO_CONS)
        );
        let m = err("sac".parse::<Variant>());
        assert!(m.contains("pcr, pcr-no-cons, pcr-contrastive, rad"), "{m}");
        let m = err("tpu".parse::<BackendKind>());
        assert!(m.contains("gpu, cpu"), "{m}");
    }

    /// KEYS is the struct's field list, in order (the serialized table has exactly these keys).
    #[test]
    fn keys_are_the_fields() {
        let mut c = pcr("walker-walk");
        c.adapter = Some("llvmpipe".into());
        let t: toml::Table = toml::from_str(&c.to_toml()).unwrap();
        let mut keys: Vec<&str> = t.keys().map(String::as_str).collect();
        let mut want = KEYS.to_vec();
        keys.sort();
        want.sort();
        assert_eq!(keys, want);
        let text = toml::to_string(&c).unwrap();
        let order: Vec<&str> = text
            .lines()
            .filter_map(|l| l.split_once(" = ").map(|(k, _)| k))
            .collect();
        assert_eq!(order, KEYS);
        for top in ["task", "variant", "seed", "obs", "backend"] {
            assert!(
                text.contains(&format!("\n{top} = ")) || text.starts_with(top),
                "{top}"
            );
        }
    }

    #[test]
    fn toml_roundtrip() {
        for task in TASKS {
            for v in Variant::all() {
                let mut c = Config::preset(task, *v, ObsKind::Pixels).unwrap();
                let back: Config = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
                assert_eq!(back, c);
                assert_eq!(Config::from_full_toml(&c.to_toml(), "t").unwrap(), c);
                c.adapter = Some("NVIDIA H100".into());
                c.seed = 7;
                c.lr = 3.3e-4;
                c.adam_eps = 1e-7;
                c.obs = ObsKind::State;
                c.backend = BackendKind::Cpu;
                let back: Config = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
                assert_eq!(back, c);
                assert_eq!(Config::from_full_toml(&c.to_toml(), "t").unwrap(), c);
            }
        }
        let text = pcr("cheetah-run").to_toml();
        assert!(text.contains("lr = 0.0002\n"), "{text}");
        assert!(text.contains("variant = \"pcr\"\n"), "{text}");
    }

    #[test]
    fn apply_set_each_type() {
        let mut c = pcr("cheetah-run");
        c.apply_set("batch_size=256").unwrap();
        assert_eq!(c.batch_size, 256);
        c.apply_set("env_steps = 500000").unwrap();
        assert_eq!(c.env_steps, 500_000);
        c.apply_set("seed=3").unwrap();
        assert_eq!((c.seed, c.eval_seed), (3, 3 + EVAL_SEED_OFFSET));
        c.apply_set("lr=1e-3").unwrap();
        assert_eq!((c.lr, c.encoder_lr), (1e-3, 1e-3));
        c.apply_set("discount=1").unwrap();
        assert_eq!(c.discount, 1.0);
        c.apply_set("encoder_tanh=true").unwrap();
        assert!(c.encoder_tanh);
        c.apply_set("augmentation=crop").unwrap();
        assert_eq!(c.augmentation, Augmentation::Crop);
        c.apply_set("target_view=\"random\"").unwrap();
        assert_eq!(c.target_view, TargetView::Random);
        c.apply_set("backend=cpu").unwrap();
        assert_eq!(c.backend, BackendKind::Cpu);
        c.apply_set("obs=state").unwrap();
        assert_eq!(c.obs, ObsKind::State);
        c.apply_set("adapter=NVIDIA H100").unwrap();
        assert_eq!(c.adapter.as_deref(), Some("NVIDIA H100"));
        c.apply_set("adapter=").unwrap();
        assert_eq!(c.adapter, None);
        c.apply_set("variant=rad").unwrap();
        assert_eq!(
            (c.variant, c.lambda_pred, c.lambda_cons),
            (Variant::RAD, 0.0, 0.0)
        );
        c.validate().unwrap();
        // An explicit eval_seed, encoder_lr or aux_hidden_dim no longer follows its source.
        c.apply_set("eval_seed=42").unwrap();
        c.apply_set("seed=5").unwrap();
        assert_eq!(c.eval_seed, 42);
        c.apply_set("encoder_lr=5e-4").unwrap();
        c.apply_set("lr=2e-4").unwrap();
        assert_eq!((c.lr, c.encoder_lr), (2e-4, 5e-4));
        c.apply_set("hidden_dim=256").unwrap();
        assert_eq!(c.aux_hidden_dim, 256);
        c.apply_set("aux_hidden_dim=128").unwrap();
        c.apply_set("hidden_dim=512").unwrap();
        assert_eq!(c.aux_hidden_dim, 128);
        // Changing the task re-applies its Table B.1 keys.
        c.apply_set("task=cartpole-swingup").unwrap();
        assert_eq!((c.action_repeat, c.lr, c.encoder_lr), (8, 1e-3, 1e-3));
        assert_eq!(c.augmentation, Augmentation::Translate);
        assert!(err(c.apply_set("batch_size")).contains("key=value"));
    }

    #[test]
    fn apply_toml_layers() {
        let mut c = pcr("walker-walk");
        c.apply_toml(
            "lambda_cons = 0.5\nvariant = \"pcr-contrastive\"\nbatch_size = 128\nlr = 5e-4\n",
            "my.toml",
        )
        .unwrap();
        // variant applies before lambda_cons (KEYS order), so the file's lambda_cons wins.
        assert_eq!(c.variant.name(), "pcr-contrastive");
        assert_eq!((c.lambda_pred, c.lambda_cons), (1.0, 0.5));
        assert_eq!((c.batch_size, c.lr, c.encoder_lr), (128, 5e-4, 5e-4));
        c.validate().unwrap();
        let m = err(c.apply_toml("batch_size = \"big\"", "my.toml"));
        assert!(m.starts_with("my.toml: config key batch_size"), "{m}");
        assert!(m.contains("integer"), "{m}");
        let m = err(c.apply_toml("lr = true", "my.toml"));
        assert!(m.contains("lr") && m.contains("a number"), "{m}");
        let m = err(c.apply_toml("batch_size = ", "my.toml"));
        assert!(m.starts_with("my.toml: line 1: not valid TOML"), "{m}");
        let m = err(c.apply_toml("seed = -1", "my.toml"));
        assert!(m.contains("seed") && m.contains("non-negative"), "{m}");
    }

    #[test]
    fn unknown_key_is_named() {
        let mut c = pcr("walker-walk");
        let m = err(c.apply_set("batchsize=3"));
        assert_eq!(
            m,
            "--set: unknown config key 'batchsize' (did you mean 'batch_size'?)"
        );
        let m = err(c.apply_toml("learning_rate = 1e-3", "f.toml"));
        assert!(
            m.starts_with("f.toml: unknown config key 'learning_rate'"),
            "{m}"
        );
        let m = err(c.apply_toml("[agent]\nlr = 1e-3", "f.toml"));
        assert!(m.contains("'agent'"), "{m}");
    }

    #[test]
    fn bad_values_name_the_key() {
        let c = pcr("walker-walk");
        let mut d = c.clone();
        let m = err(d.apply_set("batch_size=0"));
        assert_eq!(
            m,
            "--set: config key batch_size = 0 is out of range: must be >= 1"
        );
        let m = err(d.clone().apply_set("lr=-1"));
        assert_eq!(
            m,
            "--set: config key lr = -1 is out of range: must be > 0 and finite"
        );
        let m = err(d.clone().apply_set("discount=2"));
        assert_eq!(
            m,
            "--set: config key discount = 2 is out of range: must be in [0, 1]"
        );
        let m = err(d.clone().apply_set("augmentation=flip"));
        assert_eq!(
            m,
            "--set: config key augmentation = \"flip\" is not allowed: must be one of crop, translate"
        );
        assert_eq!(d, c, "a failed layer leaves the config unchanged");
        let mut e = c.clone();
        let m = err(e.apply_toml("batch_size = 64\ndiscount = 2", "f.toml"));
        assert!(m.contains("discount = 2"), "{m}");
        assert_eq!(e, c, "a failed layer leaves the config unchanged");
        let m = err(d.clone().apply_set("critic_tau=0"));
        assert!(m.contains("critic_tau = 0") && m.contains("(0, 1]"), "{m}");
        let m = err(d.clone().apply_set("lr=nan"));
        assert!(m.contains("lr = NaN"), "{m}");
        let m = err(d.clone().apply_set("seed=abc"));
        assert!(m.contains("config key seed") && m.contains("abc"), "{m}");
        let m = err(d.clone().apply_set("encoder_tanh=yes"));
        assert!(
            m.contains("encoder_tanh") && m.contains("true or false"),
            "{m}"
        );
        let m = err(d.clone().apply_set("task=hopper-hop"));
        assert!(m.contains("task") && m.contains("walker-walk"), "{m}");
        // validate(): the same ranges on a struct edited directly, and the rules relating keys.
        d.batch_size = 0;
        assert!(err(d.validate()).contains("batch_size = 0"));
        let mut d = c.clone();
        d.replay_capacity = 100;
        let m = err(d.validate());
        assert_eq!(
            m,
            "config key replay_capacity = 100 is out of range: must be >= batch_size (512)"
        );
        let mut d = c.clone();
        d.image_size = 30;
        let m = err(d.validate());
        assert!(m.contains("image_size = 30") && m.contains(">= 31"), "{m}");
        d.image_size = 31;
        assert_eq!(d.crop_size(), 15);
        d.validate().unwrap();
        d.augmentation = Augmentation::Translate;
        d.image_size = 7;
        d.validate().unwrap();
        d.image_size = 6;
        assert!(err(d.validate()).contains(">= 7"));
    }

    /// The conv stack's output side for an input side, as docs/algorithm.md#encoder states it.
    #[test]
    fn min_encoder_input_is_the_smallest_that_fits() {
        let out = |s: usize| {
            (s >= 3)
                .then(|| (s - 3) / 2 + 1)
                .and_then(|d| d.checked_sub(6))
        };
        assert_eq!(out(84), Some(35));
        assert_eq!(out(108), Some(47));
        assert!(out(MIN_ENCODER_INPUT).unwrap() >= 1);
        assert!(out(MIN_ENCODER_INPUT - 1).is_none_or(|d| d == 0));
    }

    #[test]
    fn variant_lambda_rule() {
        let c = Config::preset(
            "walker-walk",
            "pcr-no-cons".parse().unwrap(),
            ObsKind::Pixels,
        )
        .unwrap();
        assert_eq!((c.lambda_pred, c.lambda_cons), (1.0, 0.0));
        c.validate().unwrap();
        let mut d = c.clone();
        d.apply_set("lambda_cons=1").unwrap();
        let m = err(d.validate());
        assert!(
            m.starts_with("config key lambda_cons = 1 is not allowed with variant pcr-no-cons"),
            "{m}"
        );
        let r = Config::preset("walker-walk", Variant::RAD, ObsKind::Pixels).unwrap();
        assert_eq!((r.lambda_pred, r.lambda_cons), (0.0, 0.0));
        r.validate().unwrap();
        let mut d = r.clone();
        d.apply_set("lambda_pred=0.5").unwrap();
        let m = err(d.validate());
        assert!(
            m.contains("lambda_pred = 0.5") && m.contains("variant rad"),
            "{m}"
        );
        // Switching variant re-applies its lambdas; a later layer may set allowed ones.
        let mut d = r.clone();
        d.apply_set("variant=pcr").unwrap();
        assert_eq!((d.lambda_pred, d.lambda_cons), (1.0, 1.0));
        d.apply_set("lambda_cons=2").unwrap();
        d.validate().unwrap();
        let mut d = c.clone();
        d.apply_set("lambda_pred=0").unwrap();
        d.validate().unwrap();
    }

    fn temp_dir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("pcr-config-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn run_dir_save_and_load() {
        let dir = temp_dir("roundtrip");
        let mut c = pcr("finger-spin");
        c.apply_set("seed=11").unwrap();
        c.save_run(&dir).unwrap();
        assert!(!dir.join("config.toml.tmp").exists());
        assert_eq!(Config::load_run(&dir).unwrap(), c);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn load_run_missing_key_is_named() {
        let dir = temp_dir("missing");
        let c = pcr("reacher-easy");
        c.save_run(&dir).unwrap();
        let path = dir.join("config.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let cut: String = text
            .lines()
            .filter(|l| !l.starts_with("encoder_tau = "))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(&path, cut).unwrap();
        let m = err(Config::load_run(&dir));
        assert!(
            m.contains("config.toml") && m.contains("missing config key 'encoder_tau'"),
            "{m}"
        );
        std::fs::write(&path, format!("{text}extra = 1\n")).unwrap();
        let m = err(Config::load_run(&dir));
        assert!(m.contains("unknown config key 'extra'"), "{m}");
        std::fs::write(&path, text.replace("batch_size = 512", "batch_size = 0")).unwrap();
        let m = err(Config::load_run(&dir));
        assert!(
            m.contains("config.toml") && m.contains("batch_size = 0"),
            "{m}"
        );
        let _ = std::fs::remove_dir_all(&dir);
        let gone = Config::load_run(&dir).unwrap_err().to_string();
        assert!(
            gone.contains("config.toml") && gone.contains("cannot read"),
            "{gone}"
        );
    }
}
