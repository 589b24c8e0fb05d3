//! Auxiliary losses: a self-supervised loss on the critic encoder's features, stepped after the
//! critic and actor (docs/algorithm.md#update-order). Each loss is one file implementing
//! [`AuxiliaryLoss`]; [`build`] picks one for a variant. (Not `aux/`: that name is reserved on
//! Windows.)
mod pcr;

use super::{AgentConfig, AuxLoss};
use crate::backend::{Ops, View};
use crate::nn::ParamSet;
use crate::Result;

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
    /// Where the loss writes the two values it reports (`pred_loss`, `cons_loss`).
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
    /// Which of the two statistics slots it writes: (`pred_loss`, `cons_loss`).
    fn reports(&self) -> (bool, bool);
}

/// The variant's auxiliary loss, built for `cfg` with its parameters drawn from `seed`; `None`
/// for `rad`.
pub fn build<B: Ops>(
    b: &mut B,
    cfg: &AgentConfig,
    seed: u64,
) -> Result<Option<Box<dyn AuxiliaryLoss>>> {
    Ok(match cfg.aux {
        AuxLoss::None => None,
        AuxLoss::Pred | AuxLoss::PredCons | AuxLoss::PredContrastive => {
            Some(Box::new(pcr::Pcr::new(b, cfg, seed)?))
        }
    })
}
