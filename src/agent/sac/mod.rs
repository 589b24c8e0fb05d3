//! One agent: its networks (flat parameter sets), the layers over them, the buffers a batch needs,
//! and the update of docs/algorithm.md#update-order in its order: critic, (actor, temperature),
//! aux, (target EMA).
use super::actor::{Actor, ActorShape};
use super::algos::{AuxBatch, AuxiliaryLoss, Views};
use super::critic::{Critic, CriticShape};
use super::replay::pack_frame;
use super::{AgentConfig, FrameKind, ObsSpec, Replay};
use crate::backend::{
    stream, AugmentShape, Axes, Buf, DType, FrameChunks, Min2Bwd, Ops, PolicyFwd, Range,
    SampleBatch, SampleShape, TdTarget, Temperature, View,
};
use crate::checkpoint::Checkpoint;
use crate::error::Error;
use crate::nn::{EncoderConfig, Init, Kind, ParamSet, ParamSpec};
use crate::optim::Adam;
use crate::Result;

mod act;
mod batch;
mod critic_step;
mod state;
mod stats;

use act::*;
use batch::*;
pub use stats::Stats;
use stats::*;

/// Which loss [`Agent::loss_grads`] differentiates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    Critic,
    Actor,
    Aux,
}

/// The agent's Adam optimisers. Their order in [`Optimisers::all_mut`] is that of the bias
/// corrections in the clock buffer and of `agent.steps` in checkpoints.
pub struct Optimisers {
    pub critic: Adam,
    /// The actor's own parameters (fc, LayerNorm, trunk; not the tied convs).
    pub actor: Adam,
    /// log alpha.
    pub alpha: Adam,
    /// The auxiliary networks (h, q_alpha, q_beta, W).
    pub aux: Adam,
    /// The auxiliary loss's step over the critic encoder, with moments of its own.
    pub aux_encoder: Adam,
}

impl Optimisers {
    pub const COUNT: usize = 5;
    /// Each optimiser's step count, in [`Optimisers::all_mut`]'s order.
    pub fn steps(&self) -> [u32; Self::COUNT] {
        [
            self.critic.step,
            self.actor.step,
            self.alpha.step,
            self.aux.step,
            self.aux_encoder.step,
        ]
    }
    pub fn all_mut(&mut self) -> [&mut Adam; Self::COUNT] {
        [
            &mut self.critic,
            &mut self.actor,
            &mut self.alpha,
            &mut self.aux,
            &mut self.aux_encoder,
        ]
    }
}

/// Tests only: switches that change what an update computes, so that a test can isolate one
/// path. Reached through [`Agent::testing`]; both off in every run.
#[derive(Clone, Copy, Debug, Default)]
pub struct Testing {
    /// Recompute the critic encoder in the aux step even where the actor step's would do.
    pub no_reuse: bool,
    /// Keep the no-gradient targets (y, zbar, zhat) of the previous call instead of recomputing
    /// them, so finite differences see the loss the gradients are of.
    pub freeze_targets: bool,
}

/// The auxiliary step: the loss, and the aux optimiser's own Adam moments for the critic encoder
/// (as a second torch optimiser over the same tensors would keep).
struct AuxStep {
    loss: Box<dyn AuxiliaryLoss>,
    enc_m: Buf,
    enc_v: Buf,
    /// The target encoder's features of the positive view, when the variant draws one.
    zbar_pos: Option<View>,
}

pub struct Agent {
    pub cfg: AgentConfig,
    enc_cfg: EncoderConfig,
    pub critic: Critic,
    pub critic_target: Critic,
    pub actor: Actor,
    pub log_alpha: ParamSet,
    aux: Option<AuxStep>,
    /// The critic's encoder tensors (`enc.*`): one range.
    enc_range: Range,
    batch: Batch,
    acting: Acting,
    /// TD targets.
    y: View,
    qmin: View,
    dqmin: View,
    dlogp: View,
    da: View,
    stats: Buf,
    pub opt: Optimisers,
    /// The per-update scalars, in device memory so that every dispatch's parameters stay the same
    /// from update to update: u32 `[seed, updates, replay size | seed, act counter]` (the batch
    /// draw's key, whose first two words are the update's randn key | act's randn key) and f32
    /// `[bias corrections of opt[k]: 2k, 2k + 1]`. Written once per update (52 bytes).
    clock: Buf,
    clock_f32: Buf,
    /// Updates done (the batch draw counter).
    pub updates: u64,
    /// `[action | statistics]`: what one read per agent step brings back.
    out: Buf,
    /// The update whose statistics sit in `out` but have not been read; what `act` read.
    pending: Option<u64>,
    fetched: Option<(u64, Stats)>,
    /// Set by `update` for its aux step (see there).
    reuse_critic_features: bool,
    testing: Testing,
}

fn alloc<B: Ops>(b: &mut B, len: usize) -> Result<View> {
    Ok(b.alloc_f32(len)?.view())
}

fn alloc_u32<B: Ops>(b: &mut B, len: usize) -> Result<Buf> {
    b.alloc(len, DType::U32)
}

/// What this agent can build: one augmented view of each observation and next observation, and
/// a weight for each of the variant's terms.
fn check_config(cfg: &AgentConfig) -> Result<()> {
    let algo = cfg.algo;
    let v = cfg.views;
    let most = stream::MAX_VIEWS;
    if !(1..=most).contains(&v.obs) || !(1..=most).contains(&v.next) {
        return Err(Error::Config(format!(
            "variant {}: {} observation and {} next-observation views; each must be in 1..={most}",
            algo.name, v.obs, v.next
        )));
    }
    let pixels = matches!(cfg.obs, ObsSpec::Pixels { .. });
    if v.obs > 1 && algo.aux_targets() && !cfg.target_center && pixels {
        return Err(Error::Config(format!(
            "variant {}: an auxiliary loss on augmented targets with {} observation views; use \
             target_view = center",
            algo.name, v.obs
        )));
    }
    if algo.terms.len() > MAX_TERMS || cfg.weights.len() != algo.terms.len() {
        return Err(Error::Config(format!(
            "variant {}: {} weights for {} terms (at most {MAX_TERMS})",
            algo.name,
            cfg.weights.len(),
            algo.terms.len()
        )));
    }
    Ok(())
}

impl Optimisers {
    /// The five optimisers of `cfg`, their bias corrections in `clock_f32`'s slots.
    fn new(cfg: &AgentConfig, clock_f32: Buf) -> Self {
        let adam =
            |lr, beta1, k: usize| Adam::new(lr, beta1, cfg.adam_eps, clock_f32.slice(2 * k, 2));
        let encoder_optimisers = cfg.algo.aux.map_or(1, |a| a.encoder_optimisers);
        Optimisers {
            critic: adam(cfg.lr, cfg.beta1, 0),
            actor: adam(cfg.lr, cfg.beta1, 1),
            alpha: adam(cfg.alpha_lr, cfg.alpha_beta1, 2),
            aux: adam(cfg.encoder_lr, cfg.beta1, 3),
            aux_encoder: adam(cfg.encoder_lr * encoder_optimisers as f32, cfg.beta1, 4),
        }
    }
}

impl Agent {
    pub fn new<B: Ops>(b: &mut B, cfg: AgentConfig) -> Result<Self> {
        check_config(&cfg)?;
        let (n, a) = (cfg.batch, cfg.action_dim);
        let n_stats = S_TERMS + cfg.algo.terms.len();
        let enc_cfg = match cfg.obs {
            ObsSpec::Pixels { stack, .. } => EncoderConfig {
                conv_init: cfg.conv_init,
                ..EncoderConfig::pixels(
                    3 * stack,
                    cfg.obs.input_size(),
                    cfg.filters,
                    cfg.feature_dim,
                    cfg.encoder_tanh,
                )
            },
            ObsSpec::State { dim } => EncoderConfig::state(dim, cfg.feature_dim, cfg.encoder_tanh),
        };
        // Each set draws its init from its own seed (critic, actor, log alpha, aux).
        let seed = cfg.seed as u64 * 16;

        let critic_shape = CriticShape::new(enc_cfg, a, cfg.hidden);
        let mut cs = ParamSpec::new();
        Critic::register(&mut cs, &critic_shape)?;
        let critic_set = ParamSet::new(b, cs, seed)?;
        let target_set = ParamSet::copy_of(b, &critic_set)?;
        let critic = Critic::new(b, critic_set, &critic_shape, (n, n), true)?;
        // The target encoder also gives the aux loss's targets of obs and next obs: batch 2n.
        let critic_target = Critic::new(b, target_set, &critic_shape, (2 * n, n), false)?;

        let actor_shape = ActorShape {
            squash: cfg.squash,
            ..ActorShape::new(enc_cfg, a, cfg.hidden)
        };
        let mut acs = ParamSpec::new();
        Actor::register(&mut acs, &actor_shape)?;
        let actor_set = ParamSet::new(b, acs, seed + 1)?;
        let actor = Actor::new(b, actor_set, &critic, &actor_shape, n)?;

        let mut als = ParamSpec::new();
        let init = Init::Const(cfg.init_temperature.ln());
        als.add("log_alpha", &[1], Kind::Bias, init)?;
        let log_alpha = ParamSet::new(b, als, seed + 2)?;

        let enc_ranges = critic.set.ranges("enc.", 0.0);
        if enc_ranges.len() != 1 {
            return Err(Error::Train("the critic encoder is not one range".into()));
        }
        let enc_range = enc_ranges[0];
        let aux = match cfg.algo.aux {
            Some(spec) => Some(AuxStep {
                loss: (spec.build)(b, &cfg, seed + 3)?,
                enc_m: b.zeros(enc_range.len)?,
                enc_v: b.zeros(enc_range.len)?,
                zbar_pos: match cfg.views.positive {
                    true => Some(alloc(b, n * cfg.feature_dim)?),
                    false => None,
                },
            }),
            None => None,
        };
        let clock_f32 = b.alloc_f32(10)?;
        Ok(Self {
            batch: Batch::new(b, &cfg, enc_cfg.input_len())?,
            acting: Acting::new(b, &cfg, enc_cfg.input_len())?,
            y: alloc(b, n)?,
            qmin: alloc(b, n)?,
            dqmin: alloc(b, n)?,
            dlogp: alloc(b, n)?,
            da: alloc(b, n * a)?,
            stats: b.zeros(n_stats)?,
            enc_cfg,
            critic,
            critic_target,
            actor,
            log_alpha,
            aux,
            enc_range,
            opt: Optimisers::new(&cfg, clock_f32),
            clock: b.upload_u32(&[cfg.seed, 0, 0, cfg.seed, 0])?,
            clock_f32,
            updates: 0,
            reuse_critic_features: false,
            testing: Testing::default(),
            out: b.alloc_f32(a + n_stats)?,
            pending: None,
            fetched: None,
            cfg,
        })
    }

    /// Tests only: the switches of [`Testing`].
    #[doc(hidden)]
    pub fn testing(&mut self) -> &mut Testing {
        &mut self.testing
    }

    pub fn encoder_config(&self) -> &EncoderConfig {
        &self.enc_cfg
    }

    /// One update on a batch drawn from `replay` at agent step `step` (which decides the actor
    /// and target frequencies, as RAD's `step % freq`).
    pub fn update<B: Ops>(&mut self, b: &mut B, replay: &Replay, step: u64) -> Result<()> {
        if replay.size() == 0 {
            return Err(Error::Train("update on an empty replay".into()));
        }
        self.draw_batch(b, replay)?;
        self.critic_step(b)?;
        let actor = step.is_multiple_of(self.cfg.actor_update_freq);
        if actor {
            self.actor_step(b)?;
        }
        let after_target = self.cfg.algo.aux.is_some_and(|a| a.after_target);
        if !after_target {
            self.aux_step_reusing(b, actor)?;
        }
        if step.is_multiple_of(self.cfg.target_update_freq) {
            self.target_step(b)?;
        }
        if after_target {
            self.aux_step_reusing(b, actor)?;
        }
        self.updates += 1;
        // The statistics ride back with the next action read (see `act`).
        let a = self.cfg.action_dim;
        b.copy(self.stats.view(), self.out.slice(a, self.n_stats()))?;
        self.pending = Some(self.updates - 1);
        Ok(())
    }

    /// Actor loss gradients into the actor's grads (fc, LayerNorm, trunk) and the temperature
    /// loss gradient into log alpha's: `mean(alpha log pi(a|s) - min Q(s, a))`, `a ~ pi(s)`.
    fn actor_grads<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let n = self.cfg.batch;
        let obs = self.obs_view();
        // Q(s, pi(s)) through the updated critic, encoder detached; the actor's encoder shares
        // its convs (tied, just updated by the critic step), so it runs its head on the same
        // conv features.
        let z = self.critic.encode(b, obs, n, true)?;
        let flat = (!self.testing.no_reuse)
            .then(|| self.critic.enc.features())
            .transpose()?;
        let key = (self.clock.slice(0, 2), stream::ACTOR);
        self.actor.sample(b, obs, key, flat)?;
        let (q1, q2) = self.critic.q(b, z, self.actor.a, n)?;
        b.min2_fwd(q1, q2, self.qmin)?;
        let st = self.stats;
        let mean = 1.0 / n as f32;
        b.sum_axes(
            self.qmin,
            st.slice(S_QMIN, 1),
            Axes {
                outer: n,
                mid: 1,
                inner: 1,
            },
            mean,
            false,
        )?;
        // d/dlogp = alpha / n, d/dminQ = -1 / n.
        let la = self.log_alpha.get("log_alpha", &[1])?;
        let entropy = self.cfg.target_entropy();
        let st_entropy = st.slice(S_ENTROPY, 1);
        b.temperature(Temperature {
            logp: self.actor.logp,
            log_alpha: la.value,
            target_entropy: entropy,
            dlogp: self.dlogp,
            dlog_alpha: la.grad,
            entropy: st_entropy,
        })?;
        b.copy(la.value, st.slice(S_LOG_ALPHA, 1))?;
        b.fill(self.dqmin, -mean)?;
        let (dq1, dq2) = self.critic.dq();
        b.min2_bwd(Min2Bwd {
            q1,
            q2,
            dout: self.dqmin,
            dq1,
            dq2,
            acc: false,
        })?;
        self.critic.backward_action(b, self.da)?;
        self.actor.backward(b, self.da, self.dlogp)
    }

    fn actor_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        self.actor_grads(b)?;
        self.opt.actor.step(b, &self.actor.set)?;
        self.opt.alpha.step(b, &self.log_alpha)
    }

    /// The aux step, if the variant has one. When the actor step ran (`actor`), it ran the critic
    /// encoder on this batch's obs with the weights the aux step sees (neither it nor the EMA
    /// changes a critic tensor): its activations serve the aux step too.
    fn aux_step_reusing<B: Ops>(&mut self, b: &mut B, actor: bool) -> Result<()> {
        if self.aux.is_none() {
            return Ok(());
        }
        self.reuse_critic_features = actor && !self.testing.no_reuse;
        let r = self.aux_step(b);
        self.reuse_critic_features = false;
        r
    }

    /// Aux loss gradients into the aux networks' grads and the critic encoder's.
    fn aux_grads<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let (n, f) = (self.cfg.batch, self.cfg.feature_dim);
        let obs = self.obs_view();
        let in_len = self.enc_cfg.input_len();
        let both = match self.batch.center_both {
            Some(c) => c.view(),
            // Observation and next-observation view 0, adjacent when M = 1 (`check_config`).
            None => self.batch.aug.slice(0, 2 * n * in_len),
        };
        let frozen = self.testing.freeze_targets;
        let aux = self.aux.as_ref().expect("aux step without an aux loss");
        let zbar_pos = match (self.batch.positive, aux.zbar_pos) {
            (Some(p), Some(out)) => {
                if !frozen {
                    // Encoded first and copied out: the targets' forward below reuses the
                    // encoder's output buffer.
                    let zp = self.critic_target.encode(b, p.view(), n, true)?;
                    b.copy(zp, out)?;
                }
                Some(out)
            }
            _ => None,
        };
        // Targets: zbar_t, zbar_{t+1} from the target encoder, no gradient; they stay in the
        // target encoder's output until its next forward.
        let zbar = match self.cfg.algo.aux_targets() {
            false => None,
            true if frozen => Some(self.critic_target.enc.output(2 * n)),
            true => Some(self.critic_target.encode(b, both, 2 * n, true)?),
        };
        // Online: z_t with gradients into the convs.
        let z = if self.reuse_critic_features {
            self.critic.enc.reattach()?
        } else {
            self.critic.encode(b, obs, n, false)?
        };
        let x = AuxBatch {
            z,
            zbar_t: zbar.map(|z| z.slice(0, n * f)),
            zbar_next: zbar.map(|z| z.slice(n * f, n * f)),
            zbar_pos,
            act: self.batch.act,
            stats: self.stats.slice(S_TERMS, self.cfg.algo.terms.len()),
            frozen_targets: frozen,
        };
        let aux = self.aux.as_mut().expect("aux step without an aux loss");
        let dz = aux.loss.grads(b, &x)?;
        self.critic.encoder_backward(b, dz)
    }

    fn aux_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        self.aux_grads(b)?;
        let aux = self.aux.as_ref().expect("aux step without an aux loss");
        self.opt.aux.step(b, aux.loss.params())?;
        // The aux optimiser also holds the critic encoder, with moments of its own (a second
        // torch optimiser over the same tensors) and its own step count.
        let (m, v) = (aux.enc_m, aux.enc_v);
        let set = &self.critic.set;
        self.opt
            .aux_encoder
            .step_range(b, set, self.enc_range, m, v)
    }

    /// Tests: draws the batch of update `self.updates` and writes one loss's gradients at the
    /// current parameters without stepping any optimiser; returns that loss (read back).
    pub fn loss_grads<B: Ops>(&mut self, b: &mut B, replay: &Replay, part: Part) -> Result<f32> {
        self.draw_batch(b, replay)?;
        match part {
            Part::Critic => self.critic_grads(b)?,
            Part::Actor => self.actor_grads(b)?,
            Part::Aux => self.aux_grads(b)?,
        }
        let st = self.stats(b)?;
        Ok(match part {
            Part::Critic => st.critic_loss,
            Part::Actor => st.actor_loss,
            Part::Aux => st
                .terms()
                .zip(&self.cfg.weights)
                .map(|((_, v), w)| w * v)
                .sum(),
        })
    }

    /// The aux networks' parameter set, if the variant has one.
    pub fn aux_set(&self) -> Option<&ParamSet> {
        self.aux.as_ref().map(|a| a.loss.params())
    }

    /// Critic target EMA: tau per range (encoder, then the Q heads).
    fn target_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let r = self.enc_range;
        let total = self.critic.set.spec().total();
        let ranges = [
            Range {
                value: self.cfg.encoder_tau,
                ..r
            },
            Range {
                off: r.off + r.len,
                len: total - r.off - r.len,
                value: self.cfg.critic_tau,
            },
        ];
        crate::optim::ema(b, &self.critic.set, &self.critic_target.set, &ranges)
    }
}
