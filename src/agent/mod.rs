//! The agent: RAD-SAC (critic with two Q heads, actor with tied convs, temperature, critic
//! target) and the auxiliary loss of its algorithm (`algos/`: PCR's dynamics model and
//! predictors), as one fixed sequence of backend ops per update (docs/algorithm.md#update-order).
//! Written once against [`Ops`]: the same code runs on the GPU and on the CPU. Everything a batch
//! needs is drawn on the device from (seed, update counter).
mod actor;
pub mod algos;
mod critic;
pub mod replay;
mod sac;

pub use actor::{Actor, ActorShape};
pub use algos::{Algorithm, Aux, AuxBatch, AuxiliaryLoss, Term, Views, ALGORITHMS};
pub use critic::{Critic, CriticShape};
pub use replay::{Frame, FrameKind, Replay, ReplayShape};
pub use sac::{Agent, Optimisers, Part, Stats, Testing};

use crate::backend::AugmentMode;

/// What the agent sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObsSpec {
    /// `stack` RGB frames of `image x image`, augmented to the encoder's input.
    Pixels {
        stack: usize,
        image: usize,
        mode: AugmentMode,
    },
    /// A state vector of `dim` values (no stacking, no augmentation).
    State { dim: usize },
}

impl ObsSpec {
    /// The encoder's input side ([`AugmentMode::out_size`]).
    pub fn input_size(&self) -> usize {
        match *self {
            ObsSpec::Pixels { image, mode, .. } => mode.out_size(image),
            ObsSpec::State { .. } => 1,
        }
    }
    pub fn stack(&self) -> usize {
        match *self {
            ObsSpec::Pixels { stack, .. } => stack,
            ObsSpec::State { .. } => 1,
        }
    }
    /// The centre offset of the augmentation (acting and evaluation view).
    pub fn center_offset(&self) -> u32 {
        match *self {
            ObsSpec::Pixels { image, mode, .. } => mode.center_offset(image),
            ObsSpec::State { .. } => 0,
        }
    }
    pub fn max_offset(&self) -> u32 {
        2 * self.center_offset()
    }
}

/// Everything the agent needs to know, resolved from the run's config.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentConfig {
    pub obs: ObsSpec,
    pub action_dim: usize,
    pub batch: usize,
    pub hidden: usize,
    pub aux_hidden: usize,
    pub feature_dim: usize,
    pub filters: usize,
    pub encoder_tanh: bool,
    /// The conv weights' initialisation.
    pub conv_init: crate::nn::Init,
    /// The tanh squash's log-determinant in log pi.
    pub squash: crate::backend::Squash,
    /// The variant (docs/algorithm.md#variants).
    pub algo: &'static Algorithm,
    /// The views each batch draws: the config's counts (the variant's unless set) and the
    /// variant's positive view.
    pub views: Views,
    /// Target encoder on the centre views (true) or on the augmented ones.
    pub target_center: bool,
    pub lr: f32,
    pub encoder_lr: f32,
    pub alpha_lr: f32,
    pub beta1: f32,
    pub alpha_beta1: f32,
    pub adam_eps: f32,
    pub init_temperature: f32,
    pub discount: f32,
    pub critic_tau: f32,
    pub encoder_tau: f32,
    pub actor_update_freq: u64,
    pub target_update_freq: u64,
    /// The weights of the variant's terms, in [`Algorithm::terms`]' order.
    pub weights: Vec<f32>,
    pub seed: u32,
}

impl AgentConfig {
    pub fn target_entropy(&self) -> f32 {
        -(self.action_dim as f32)
    }

    /// The weight of the term named `name` (a key of `update` lines), if the variant has it.
    pub fn weight(&self, name: &str) -> Option<f32> {
        let i = self.algo.terms.iter().position(|t| t.name == name)?;
        self.weights.get(i).copied()
    }
}
