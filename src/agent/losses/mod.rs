//! Auxiliary losses: a self-supervised loss on the critic encoder's features, stepped after the
//! critic and actor (docs/algorithm.md#update-order). Each loss is one file that implements
//! [`AuxiliaryLoss`] and declares its variants as [`LossVariant`] constants; its `mod` line and
//! its entries in [`LOSSES`] below make them `variant` values of the config, the CLI, sweeps and
//! reports.
//! (Not `aux/`: that name is reserved on Windows.)
use super::AgentConfig;
use crate::backend::{Ops, View};
use crate::nn::ParamSet;
use crate::Result;
use std::fmt;

pub mod pcr;

/// Every variant with an auxiliary loss, in the order `--help`, errors and reports list them
/// (`rad`, which has none, comes last).
pub const LOSSES: &[&LossVariant] = &[&pcr::PCR, &pcr::PCR_NO_CONS, &pcr::PCR_CONTRASTIVE];

/// Builds a variant's loss for an agent of `AgentConfig`, its parameters drawn from the seed.
pub type BuildLoss = fn(&mut dyn Ops, &AgentConfig, u64) -> Result<Box<dyn AuxiliaryLoss>>;

/// One `variant` with an auxiliary loss: its name, the weights of its terms, how to build it.
pub struct LossVariant {
    /// The name in configs, on the command line and in reports.
    pub name: &'static str,
    /// The preset weights of its two terms (`lambda_pred`, `lambda_cons`); `None`: it has no
    /// such term, and the config refuses a non-zero weight for it.
    pub lambda_pred: Option<f32>,
    pub lambda_cons: Option<f32>,
    /// The loss for an agent of `AgentConfig` (batch, sizes, weights), its parameters from `seed`.
    pub build: BuildLoss,
    /// 2 x the multiply-adds of its own matrix products in one update, forward and backward (the
    /// encoder passes of the aux step are the agent's and counted there); for `bench update`.
    pub flops: fn(&AgentConfig) -> f64,
}

impl LossVariant {
    /// The variant called `name`, if any.
    pub fn find(name: &str) -> Option<&'static LossVariant> {
        LOSSES.iter().copied().find(|v| v.name == name)
    }
}

impl PartialEq for LossVariant {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
    }
}

impl fmt::Debug for LossVariant {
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
    /// observations (centre views or augmented, as the config says), no gradient.
    pub zbar_t: View,
    pub zbar_next: View,
    /// The batch's actions `a_t`.
    pub act: View,
    /// Where the loss writes the values of its terms (`pred_loss`, `cons_loss`; a term its
    /// variant does not have is not written).
    pub stats: [View; 2],
    /// Tests: keep the previous call's no-gradient targets instead of recomputing them, so that
    /// finite differences see the loss the gradients are of.
    pub frozen_targets: bool,
}

/// One auxiliary loss. It owns its networks (one parameter set, stepped by the aux optimiser)
/// and every buffer it needs, allocated when built: `grads` must not allocate.
pub trait AuxiliaryLoss {
    /// Its networks' parameters.
    fn params(&self) -> &ParamSet;
    /// The loss's forward and backward on `x`: writes its value(s) into `x.stats`, its networks'
    /// gradients into `params()`'s, and returns dL/dz (`n x F`).
    fn grads(&mut self, b: &mut dyn Ops, x: &AuxBatch) -> Result<View>;
}
