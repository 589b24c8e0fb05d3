//! The table of keys: TOML and `--set` layers, one setter, single-key range checks.
use super::*;

/// What kind of TOML value a key takes; `--set` reads string-like values verbatim.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Kind {
    Text,
    Other,
}

/// Conversion of one TOML value to a field's type; the error is the expected type, in words.
pub(super) trait FromValue: Sized {
    const KIND: Kind;
    const TYPE: &'static str;
    fn from_value(v: &toml::Value) -> std::result::Result<Self, String>;
}

pub(super) fn type_error<T: FromValue>() -> String {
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
    TargetView => "a target view name",
    ConvInit => "a conv init name",
    Squash => "a squash correction name"
);

pub(super) fn kind_of<T: FromValue>(_: &T) -> Kind {
    T::KIND
}

/// `key = value` as the user would write it in TOML, for messages.
pub(super) fn show(v: &toml::Value) -> String {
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
    /// Applies a TOML table of overrides (any subset of [`KEYS`], flat); `origin` names it in errors.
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
    critic_views,
    target_views,
    image_size,
    camera,
    encoder_tanh,
    conv_init,
    squash,
    target_view,
    aux_hidden_dim,
    beta1,
    alpha_beta1,
    adam_eps,
    eval_seed,
    checkpoint_keep,
    tensorboard,
    eval_video,
    progress_every_s,
);

/// The keys derived from another while no layer sets them (the module docs' rule).
const DERIVED_KEYS: &[&str] = &[
    "eval_seed",
    "encoder_lr",
    "aux_hidden_dim",
    "checkpoint_every",
];

/// Keys a run's config.toml may leave out: `adapter`, and the outputs added after runs were
/// written without them (their defaults apply).
pub(super) const OPTIONAL_KEYS: &[&str] = &[
    "adapter",
    "tensorboard",
    "eval_video",
    "progress_every_s",
    "critic_views",
    "target_views",
    "conv_init",
    "squash",
    "camera",
];

pub(super) fn unknown_key(key: &str) -> String {
    let best = KEYS
        .iter()
        .map(|k| (strsim::levenshtein(key, k), *k))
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

pub(super) fn range_error(key: &str, value: impl fmt::Display, rule: &str) -> String {
    format!("config key {key} = {value} is out of range: must be {rule}")
}

pub(super) fn at_least<T: PartialOrd + fmt::Display>(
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

pub(super) fn positive(key: &str, v: f32) -> std::result::Result<(), String> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(range_error(key, v, "> 0 and finite"))
    }
}

pub(super) fn in_range(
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
    pub(super) fn apply_table(&mut self, table: &toml::Table, origin: &str) -> Result<()> {
        if let Some(k) = table.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(Error::Config(format!("{origin}: {}", unknown_key(k))));
        }
        let mut next = self.clone();
        for key in KEYS {
            if let Some(v) = table.get(*key) {
                next.set_key(key, v)
                    .map_err(|e| Error::Config(format!("{origin}: {e}")))?;
                if DERIVED_KEYS.contains(key) {
                    next.explicit.insert(key);
                }
            }
        }
        *self = next;
        Ok(())
    }

    /// One key: type conversion, the derived-key rules of the module docs, the single-key check.
    pub(super) fn set_key(
        &mut self,
        key: &str,
        v: &toml::Value,
    ) -> std::result::Result<(), String> {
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
                self.feature_dim = t.feature_dim;
                self.camera = t.camera;
                self.rederive_variant_preset(&before)?;
            }
            "variant" if self.variant != before.variant => {
                self.reset_variant_keys();
                self.rederive_variant_preset(&before)?;
            }
            "seed"
                if !before.explicit.has("eval_seed")
                    && before.eval_seed == before.seed.wrapping_add(EVAL_SEED_OFFSET) =>
            {
                self.eval_seed = self.seed.wrapping_add(EVAL_SEED_OFFSET);
            }
            "lr" if !before.explicit.has("encoder_lr") && before.encoder_lr == before.lr => {
                self.encoder_lr = self.lr
            }
            "eval_every"
                if !before.explicit.has("checkpoint_every")
                    && before.checkpoint_every == before.eval_every =>
            {
                self.checkpoint_every = self.eval_every
            }
            "hidden_dim"
                if !before.explicit.has("aux_hidden_dim")
                    && before.aux_hidden_dim == before.hidden_dim =>
            {
                self.aux_hidden_dim = self.hidden_dim
            }
            _ => {}
        }
        self.check_key(key)
    }

    /// The range check of one key on its own (no other key involved).
    pub(super) fn check_key(&self, key: &str) -> std::result::Result<(), String> {
        match key {
            "task" if !crate::env::TASKS.contains(&self.task.as_str()) => {
                Err(unknown_task(&self.task))
            }
            "env_steps" => at_least(key, self.env_steps, 1),
            "batch_size" => at_least(key, self.batch_size, 1),
            // An unknown task is the task key's error; a model that does not load, the run's.
            "camera" => match crate::env::camera_count(&self.task) {
                Ok(n) if self.camera >= n => Err(range_error(
                    key,
                    self.camera,
                    &format!(
                        "in 0..={} (the cameras of {})",
                        n.saturating_sub(1),
                        self.task
                    ),
                )),
                _ => Ok(()),
            },
            "hidden_dim" => at_least(key, self.hidden_dim, 1),
            "feature_dim" => at_least(key, self.feature_dim, 1),
            "num_filters" => at_least(key, self.num_filters, 1),
            "aux_hidden_dim" => at_least(key, self.aux_hidden_dim, 1),
            "init_steps" => at_least(key, self.init_steps, 1),
            "replay_capacity" => at_least(key, self.replay_capacity, 1),
            "action_repeat" => at_least(key, self.action_repeat, 1),
            "frame_stack" => at_least(key, self.frame_stack, 1),
            "critic_views" | "target_views" => {
                let v = match key {
                    "critic_views" => self.critic_views,
                    _ => self.target_views,
                };
                let most = crate::backend::stream::MAX_VIEWS;
                match (1..=most).contains(&v) {
                    true => Ok(()),
                    false => Err(range_error(key, v, &format!("in 1..={most}"))),
                }
            }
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
            "progress_every_s" => at_least(key, self.progress_every_s, 1),
            "checkpoint_keep" => at_least(key, self.checkpoint_keep, 1),
            "image_size" => at_least(key, self.image_size, 1),
            _ => Ok(()),
        }
    }
}
