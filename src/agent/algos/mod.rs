//! The algorithms: each one file that declares, as an [`Algorithm`] constant, what its batch
//! draws ([`Views`]), its auxiliary loss with its logged terms and their weights ([`Term`]), and
//! how reports show it ([`Style`]). Its `mod` line and its entry in [`ALGORITHMS`] below make it a
//! `variant` of the config, the CLI, sweeps and reports (docs/design.md#adding-an-algorithm).
//!
//! The SAC core is the agent's (`agent/sac/`): the critic's soft TD target and loss over the views
//! the batch declares, the actor and temperature losses, the target EMA. An algorithm adds to it;
//! it does not copy it.
use super::AgentConfig;
use crate::backend::{Ops, View};
use crate::nn::ParamSet;
use crate::Result;
use std::fmt;

pub mod curl;
pub mod drq;
pub mod pcr;
pub mod rad;

/// Every variant, in the order `--help`, errors, sweeps and reports list them.
pub const ALGORITHMS: &[&Algorithm] = &[
    &pcr::PCR,
    &pcr::PCR_NO_CONS,
    &pcr::PCR_CONTRASTIVE,
    &rad::RAD,
    &drq::DRQ,
    &curl::CURL,
];

/// Builds an algorithm's auxiliary loss for an agent of `AgentConfig`, its parameters drawn from
/// the seed.
pub type BuildLoss = fn(&mut dyn Ops, &AgentConfig, u64) -> Result<Box<dyn AuxiliaryLoss>>;

/// The keys a variant's preset sets on top of the task's, for `task`, each as a TOML value
/// (`("lr", "1e-3")`). The config applies them through the setter its layers use (so derived keys
/// follow, and the range checks run), after the task's preset and before any layer.
pub type Preset = fn(task: &str) -> &'static [(&'static str, &'static str)];

/// (mean, standard deviation) as a paper prints them.
pub type MeanStd = (f64, f64);

/// A paper's column for a variant: (task, value at 100k, value at 500k).
pub type PaperRows = &'static [(&'static str, MeanStd, MeanStd)];

/// One `variant`.
pub struct Algorithm {
    /// The name in configs, on the command line and in reports.
    pub name: &'static str,
    /// What each update's batch holds.
    pub views: Views,
    /// Its own preset values (beyond its terms' weights), per task.
    pub preset: Preset,
    /// The auxiliary loss's terms, in the order its statistics slots, logs and reports list them.
    pub terms: &'static [Term],
    /// The auxiliary step (docs/algorithm.md#update-order); `None`: none.
    pub aux: Option<Aux>,
    /// 2 x the multiply-adds of the auxiliary loss's own matrix products in one update, forward
    /// and backward (the encoder passes of its step are the agent's and counted there); for
    /// `bench update`.
    pub flops: fn(&AgentConfig) -> f64,
    /// How reports draw it and the published numbers they set beside it.
    pub style: Style,
}

/// An algorithm's auxiliary step: its loss and where and on what it runs.
#[derive(Clone, Copy)]
pub struct Aux {
    pub build: BuildLoss,
    /// Whether the loss reads `zbar_t` and `zbar_{t+1}` (the target encoder on the observations
    /// and next observations); without them those encoder passes are skipped.
    pub targets: bool,
    /// Whether the step runs after the target EMA (CURL's order), not before it (PCR's); either
    /// way after the critic and the actor.
    pub after_target: bool,
    /// Optimisers over the critic encoder the step has, each with moments of its own and the
    /// same rate (1; CURL's code has 2). Seeing the same gradients, their moments are equal and so
    /// are their steps: they run as one at this many times the rate.
    pub encoder_optimisers: u32,
}

impl Aux {
    /// PCR's: the targets, before the EMA, one encoder optimiser.
    pub const fn before_target(build: BuildLoss) -> Aux {
        Aux {
            build,
            targets: true,
            after_target: false,
            encoder_optimisers: 1,
        }
    }
}

/// The observations an update's batch draws, each view augmented on the device with offsets of
/// its own from the counter-based streams.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Views {
    /// Augmented views of each observation the critic loss averages over (M).
    pub obs: usize,
    /// Augmented views of each next observation the TD target averages over (K).
    pub next: usize,
    /// An independent augmented view of each observation, for a contrastive key.
    pub positive: bool,
}

impl Views {
    /// One augmented view of each observation and next observation (RAD's batch).
    pub const ONE: Views = Views {
        obs: 1,
        next: 1,
        positive: false,
    };
}

/// One logged term of an auxiliary loss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Term {
    /// The key of its value in `update` lines of metrics.jsonl and in reports.
    pub name: &'static str,
    /// The config key that weighs it, if one does (`None`: weight 1). The config refuses a
    /// non-zero value for a weight key the variant's terms do not name.
    pub weight_key: Option<&'static str>,
    /// The weight in the variant's preset.
    pub weight: f32,
}

/// How reports show a variant.
pub struct Style {
    /// Its curves' colour (RGB).
    pub colour: [u8; 3],
    /// Whether it has a column in the report's Table 1 (100k and 500k).
    pub table1: bool,
    /// The paper's Table 1 column for it and that column's name: (task, 100k, 500k).
    pub paper_table1: Option<(&'static str, PaperRows)>,
    /// The paper's Table 2 value for it (100k means): (task, mean).
    pub paper_table2: &'static [(&'static str, f64)],
}

impl Algorithm {
    /// The variant called `name`, if any.
    pub fn find(name: &str) -> Option<&'static Algorithm> {
        ALGORITHMS.iter().copied().find(|v| v.name == name)
    }

    /// Whether it has an auxiliary step that reads `zbar_t` and `zbar_{t+1}` ([`Aux::targets`]).
    pub fn aux_targets(&self) -> bool {
        self.aux.is_some_and(|a| a.targets)
    }

    /// The preset weight of `key`, if one of its terms is weighed by it.
    pub fn weight_of(&self, key: &str) -> Option<f32> {
        self.terms
            .iter()
            .find(|t| t.weight_key == Some(key))
            .map(|t| t.weight)
    }
}

impl PartialEq for Algorithm {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
    }
}

impl fmt::Debug for Algorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name)
    }
}

/// What the agent hands an auxiliary loss at each update (batch `n`, features `F`).
#[derive(Clone, Copy, Debug)]
pub struct AuxBatch {
    /// `z_t`: the critic encoder's features of the batch's observations, with gradient (the
    /// loss's dL/dz goes back through the encoder).
    pub z: View,
    /// `zbar_t`, `zbar_{t+1}`: the target encoder's features of the observations and next
    /// observations (centre views or augmented, as the config says), no gradient; `Some` when the
    /// variant's [`Aux::targets`] says so.
    pub zbar_t: Option<View>,
    pub zbar_next: Option<View>,
    /// The target encoder's features of the positive view (an augmentation of each observation
    /// independent of the one `z` sees), no gradient; `Some` when the variant declares
    /// `views.positive`.
    pub zbar_pos: Option<View>,
    /// The batch's actions `a_t`.
    pub act: View,
    /// One slot per term of the variant, in [`Algorithm::terms`]' order: where the loss writes
    /// their values.
    pub stats: View,
    /// Tests: keep the previous call's no-gradient targets instead of recomputing them, so that
    /// finite differences see the loss the gradients are of.
    pub frozen_targets: bool,
}

/// One auxiliary loss. It owns its networks (one parameter set, stepped by the aux optimiser)
/// and every buffer it needs, allocated when built: `grads` must not allocate.
pub trait AuxiliaryLoss {
    /// Its networks' parameters.
    fn params(&self) -> &ParamSet;
    /// The loss's forward and backward on `x`: writes its terms' values into `x.stats`, its
    /// networks' gradients into `params()`'s, and returns dL/dz (`n x F`) of the weighted sum.
    fn grads(&mut self, b: &mut dyn Ops, x: &AuxBatch) -> Result<View>;
}
