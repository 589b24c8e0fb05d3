//! The string-valued enums of the configuration: names, parsing, and the error listing them.
use super::*;

/// A string-valued enum of the configuration: names, parsing and the error listing the names.
pub(super) trait Named: Sized + Copy + PartialEq + 'static {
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
        named_impls!($ty, $what, $($var = $name),+);
    };
}

/// The configuration's names for an enum defined elsewhere (one enum a choice: the op's own),
/// serialized as its name.
macro_rules! named_foreign {
    ($ty:ident, $what:literal, $($var:ident = $name:literal),+ $(,)?) => {
        named_impls!($ty, $what, $($var = $name),+);

        impl Serialize for $ty {
            fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
                s.serialize_str(Named::name(*self))
            }
        }

        impl<'de> Deserialize<'de> for $ty {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                <$ty as Named>::parse_name(&s).map_err(serde::de::Error::custom)
            }
        }
    };
}

macro_rules! named_impls {
    ($ty:ident, $what:literal, $($var:ident = $name:literal),+) => {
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
    /// DrQ's random shift: the frame padded by 4 repeated edge pixels, a random image_size window.
    Shift = "shift",
);

// The tanh squash's log-determinant in log pi (docs/algorithm.md#critic-actor-temperature): the
// policy op's own enum, `squash = "rad" | "exact"`.
named_foreign!(Squash, "squash correction", Rad = "rad", Exact = "exact");

named_enum!(
    /// How the conv weights start (docs/algorithm.md#initialisation).
    ConvInit, "conv init",
    /// RAD's: zero but the centre tap, an orthogonal [c_out, c_in] matrix times sqrt(2).
    DeltaOrthogonal = "delta_orthogonal",
    /// DrQ's: the whole [c_out, c_in x 3 x 3] matrix orthogonal, times sqrt(2).
    Orthogonal = "orthogonal",
);

named_enum!(
    /// Which view of o_t, o_{t+1} the target encoder sees in the auxiliary losses.
    TargetView, "target view",
    /// The original view: centre crop / centre translate.
    Center = "center",
    /// The same random augmentation as the online view.
    Random = "random",
);
