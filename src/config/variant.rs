//! The variant: `rad` or one of the registered auxiliary losses.
use super::*;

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
