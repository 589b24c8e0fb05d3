//! The variant: one of the registered algorithms (`agent::ALGORITHMS`).
use super::*;

/// The algorithm (docs/algorithm.md#variants): one of `agent::ALGORITHMS` (an algorithm
/// registered there is a variant here).
#[derive(Clone, Copy)]
pub struct Variant(&'static Algorithm);

impl Variant {
    pub const RAD: Variant = Variant(&crate::agent::algos::rad::RAD);
    pub const PCR: Variant = Variant(&crate::agent::algos::pcr::PCR);

    /// Every variant, in the registry's order.
    pub fn all() -> &'static [Variant] {
        static ALL: std::sync::LazyLock<Vec<Variant>> =
            std::sync::LazyLock::new(|| ALGORITHMS.iter().map(|&a| Variant(a)).collect());
        &ALL
    }

    /// The name used in TOML, `--set` and the CLI.
    pub fn name(self) -> &'static str {
        self.0.name
    }

    /// The variant of an algorithm outside the registry (a test's, or one being written): it
    /// builds and trains, but a config file cannot name it.
    pub const fn of(algo: &'static Algorithm) -> Variant {
        Variant(algo)
    }

    /// Its algorithm: views, terms, auxiliary loss, report style.
    pub fn algo(self) -> &'static Algorithm {
        self.0
    }

    /// The preset value of each of the config's weight keys ([`WEIGHT_KEYS`]): the variant's own,
    /// 0 for a key none of its terms is weighed by.
    pub fn default_weights(self) -> [f32; WEIGHT_KEYS.len()] {
        WEIGHT_KEYS.map(|k| self.0.weight_of(k).unwrap_or(0.0))
    }

    /// Whether one of the variant's terms is weighed by config key `key`.
    pub fn has_weight(self, key: &str) -> bool {
        self.0.weight_of(key).is_some()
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
