//! One agent: its networks (flat parameter sets), the layers over them, the buffers a batch needs,
//! and the update of docs/algorithm.md#update-order in its order: critic, (actor, temperature),
//! aux, (target EMA).
use super::actor::{Actor, ActorShape};
use super::critic::{Critic, CriticShape};
use super::losses::{AuxBatch, AuxiliaryLoss};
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

/// Slots of the on-device statistics buffer.
const S_Q1: usize = 0;
const S_Q2: usize = 1;
const S_QMIN: usize = 2;
const S_ENTROPY: usize = 3;
const S_PRED: usize = 4;
const S_CONS: usize = 5;
/// log alpha as the actor step used it (before the temperature step).
const S_LOG_ALPHA: usize = 6;
const N_STATS: usize = 8;

/// Which loss [`Agent::loss_grads`] differentiates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    Critic,
    Actor,
    Aux,
}

/// What one update measured (read back on request).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    pub critic_loss: f32,
    /// The last actor step's values (the actor steps every `actor_update_freq` updates).
    pub actor_loss: f32,
    pub alpha: f32,
    pub entropy: f32,
    pub pred_loss: Option<f32>,
    pub cons_loss: Option<f32>,
}

impl Stats {
    /// The first non-finite loss, by name.
    pub fn non_finite(&self) -> Option<(&'static str, f32)> {
        [
            ("critic_loss", Some(self.critic_loss)),
            ("actor_loss", Some(self.actor_loss)),
            ("alpha", Some(self.alpha)),
            ("entropy", Some(self.entropy)),
            ("pred_loss", self.pred_loss),
            ("cons_loss", self.cons_loss),
        ]
        .into_iter()
        .find_map(|(k, v)| v.filter(|v| !v.is_finite()).map(|v| (k, v)))
    }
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
}

/// Batch buffers: the draw and its augmented observations.
struct Batch {
    idx_both: Buf,
    offs_obs: Buf,
    offs_next: Buf,
    offs_center: Buf,
    act: View,
    rew: View,
    not_done: View,
    /// `[augmented obs; augmented next obs]`.
    aug_both: Buf,
    /// The same as centre views, when the aux loss's targets see those.
    center_both: Option<Buf>,
}

/// Acting buffers (batch 1).
struct Acting {
    frames: Buf,
    idx: Buf,
    offs: Buf,
    obs: View,
    eps: View,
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

fn zeroed<B: Ops>(b: &mut B, len: usize) -> Result<Buf> {
    let x = b.alloc_f32(len)?;
    b.fill(x.view(), 0.0)?;
    Ok(x)
}

impl Batch {
    fn new<B: Ops>(b: &mut B, cfg: &AgentConfig, in_len: usize) -> Result<Self> {
        let (n, stack) = (cfg.batch, cfg.obs.stack());
        let c = cfg.obs.center_offset();
        let not_done = alloc(b, n)?;
        b.fill(not_done, 1.0)?;
        let needs_center =
            cfg.aux.is_some() && cfg.target_center && matches!(cfg.obs, ObsSpec::Pixels { .. });
        Ok(Self {
            idx_both: alloc_u32(b, 2 * n * stack)?,
            offs_obs: alloc_u32(b, 2 * n)?,
            offs_next: alloc_u32(b, 2 * n)?,
            offs_center: b.upload_u32(&vec![c; 4 * n])?,
            act: alloc(b, n * cfg.action_dim)?,
            rew: alloc(b, n)?,
            not_done,
            aug_both: b.alloc_f32(2 * n * in_len)?,
            center_both: match needs_center {
                true => Some(b.alloc_f32(2 * n * in_len)?),
                false => None,
            },
        })
    }

    /// Rows `0..n` (observations) or `n..2n` (next observations) of `aug_both`.
    fn obs(&self, n: usize, in_len: usize, next: bool) -> View {
        self.aug_both
            .slice(if next { n * in_len } else { 0 }, n * in_len)
    }
}

impl Acting {
    fn new<B: Ops>(b: &mut B, cfg: &AgentConfig, in_len: usize) -> Result<Self> {
        let stack = cfg.obs.stack();
        let c = cfg.obs.center_offset();
        Ok(Self {
            frames: match cfg.obs {
                ObsSpec::Pixels { image, .. } => {
                    let words = FrameKind::Pixels {
                        bytes: 3 * image * image,
                    }
                    .words();
                    alloc_u32(b, stack * words)?
                }
                ObsSpec::State { dim } => b.alloc_f32(dim)?,
            },
            idx: b.upload_u32(&(0..stack as u32).collect::<Vec<_>>())?,
            offs: b.upload_u32(&[c, c])?,
            obs: alloc(b, in_len)?,
            eps: alloc(b, cfg.action_dim)?,
        })
    }
}

impl Optimisers {
    /// The five optimisers of `cfg`, their bias corrections in `clock_f32`'s slots.
    fn new(cfg: &AgentConfig, clock_f32: Buf) -> Self {
        let adam =
            |lr, beta1, k: usize| Adam::new(lr, beta1, cfg.adam_eps, clock_f32.slice(2 * k, 2));
        Optimisers {
            critic: adam(cfg.lr, cfg.beta1, 0),
            actor: adam(cfg.lr, cfg.beta1, 1),
            alpha: adam(cfg.alpha_lr, cfg.alpha_beta1, 2),
            aux: adam(cfg.encoder_lr, cfg.beta1, 3),
            aux_encoder: adam(cfg.encoder_lr, cfg.beta1, 4),
        }
    }
}

impl Agent {
    pub fn new<B: Ops>(b: &mut B, cfg: AgentConfig) -> Result<Self> {
        let (n, a) = (cfg.batch, cfg.action_dim);
        let enc_cfg = match cfg.obs {
            ObsSpec::Pixels { stack, .. } => EncoderConfig::pixels(
                3 * stack,
                cfg.obs.input_size(),
                cfg.filters,
                cfg.feature_dim,
                cfg.encoder_tanh,
            ),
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

        let actor_shape = ActorShape::new(enc_cfg, a, cfg.hidden);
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
        let aux = match cfg.aux {
            Some(v) => Some(AuxStep {
                loss: (v.build)(b, &cfg, seed + 3)?,
                enc_m: zeroed(b, enc_range.len)?,
                enc_v: zeroed(b, enc_range.len)?,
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
            stats: zeroed(b, N_STATS)?,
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
            out: b.alloc_f32(a + N_STATS)?,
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

    /// The update's scalars into `clock` and `clock_f32` (see there).
    fn write_clock<B: Ops>(&mut self, b: &mut B, replay: &Replay) -> Result<()> {
        b.write_u32(
            self.clock.slice(0, 3),
            &[self.cfg.seed, self.updates as u32, replay.size() as u32],
        )?;
        let bias: Vec<f32> = self
            .opt
            .all_mut()
            .into_iter()
            .flat_map(|o| o.stage())
            .collect();
        b.write(self.clock_f32.view(), &bias)
    }

    /// Draws the batch (indices, offsets, actions, rewards) and builds its observations:
    /// `aug_both` = [augmented obs; augmented next obs], and the centre views when needed.
    fn draw_batch<B: Ops>(&mut self, b: &mut B, replay: &Replay) -> Result<()> {
        let n = self.cfg.batch;
        let stack = self.cfg.obs.stack();
        let same = !matches!(
            self.cfg.obs,
            ObsSpec::Pixels {
                mode: crate::backend::AugmentMode::Crop,
                ..
            }
        );
        let shape = SampleShape {
            n,
            stack,
            a: self.cfg.action_dim,
            max_off: self.cfg.obs.max_offset(),
            same_offsets: same,
        };
        self.write_clock(b, replay)?;
        let bt = &self.batch;
        let idx_obs = bt.idx_both.slice(0, n * stack);
        let idx_next = bt.idx_both.slice(n * stack, n * stack);
        b.sample_batch(SampleBatch {
            key: self.clock.slice(0, 3),
            table: replay.table.view(),
            actions: replay.actions.view(),
            rewards: replay.rewards.view(),
            idx_obs,
            idx_next,
            offs_obs: bt.offs_obs.view(),
            offs_next: bt.offs_next.view(),
            act_out: bt.act,
            rew_out: bt.rew,
            shape,
        })?;
        match self.cfg.obs {
            ObsSpec::Pixels { image, mode, .. } => {
                let s = AugmentShape {
                    n,
                    stack,
                    channels: 3,
                    src: image,
                    out: self.enc_cfg.size,
                    mode,
                };
                let fr = replay.frames();
                let in_len = self.enc_cfg.input_len();
                b.augment(fr, idx_obs, bt.offs_obs.view(), bt.obs(n, in_len, false), s)?;
                b.augment(
                    fr,
                    idx_next,
                    bt.offs_next.view(),
                    bt.obs(n, in_len, true),
                    s,
                )?;
                if let Some(c) = bt.center_both {
                    let s2 = AugmentShape { n: 2 * n, ..s };
                    b.augment(fr, bt.idx_both.view(), bt.offs_center.view(), c.view(), s2)?;
                }
            }
            ObsSpec::State { dim } => {
                b.gather_rows(
                    replay.chunks[0],
                    bt.idx_both.view(),
                    bt.aug_both.view(),
                    dim,
                )?;
            }
        }
        Ok(())
    }

    /// The augmented observations and next observations of the batch the next update would draw
    /// (the same draw: counter-based on the update count), f32 in [0, 1], for looking at them.
    pub fn draw_views<B: Ops>(
        &mut self,
        b: &mut B,
        replay: &Replay,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        if replay.size() == 0 {
            return Err(Error::Train("views of an empty replay".into()));
        }
        self.draw_batch(b, replay)?;
        Ok((b.read(self.obs_view())?, b.read(self.next_view())?))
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
        if self.aux.is_some() {
            // The actor step ran the critic encoder on this batch's obs with the weights the aux
            // step sees (it changes no critic tensor): its activations serve the aux step too.
            self.reuse_critic_features = actor && !self.testing.no_reuse;
            self.aux_step(b)?;
            self.reuse_critic_features = false;
        }
        if step.is_multiple_of(self.cfg.target_update_freq) {
            self.target_step(b)?;
        }
        self.updates += 1;
        // The statistics ride back with the next action read (see `act`).
        let a = self.cfg.action_dim;
        b.copy(self.stats.view(), self.out.slice(a, N_STATS))?;
        self.pending = Some(self.updates - 1);
        Ok(())
    }

    /// The statistics of the last update, if an `act` read them back since (and nobody took
    /// them yet): (update index, stats).
    pub fn take_stats(&mut self) -> Option<(u64, Stats)> {
        self.fetched.take()
    }

    /// Whether the last update's statistics are still on the device only.
    pub fn stats_pending(&self) -> bool {
        self.pending.is_some()
    }

    fn parse_stats(&self, s: &[f32]) -> Stats {
        let alpha = s[S_LOG_ALPHA].exp();
        let (pred, cons) = match self.cfg.aux {
            None => (false, false),
            Some(v) => (v.lambda_pred.is_some(), v.lambda_cons.is_some()),
        };
        Stats {
            critic_loss: s[S_Q1] + s[S_Q2],
            actor_loss: -alpha * s[S_ENTROPY] - s[S_QMIN],
            alpha,
            entropy: s[S_ENTROPY],
            pred_loss: pred.then_some(s[S_PRED]),
            cons_loss: cons.then_some(s[S_CONS]),
        }
    }

    fn obs_view(&self) -> View {
        self.batch
            .obs(self.cfg.batch, self.enc_cfg.input_len(), false)
    }

    fn next_view(&self) -> View {
        self.batch
            .obs(self.cfg.batch, self.enc_cfg.input_len(), true)
    }

    /// Critic loss gradients into the critic's grads (convs included):
    /// `(Q1(s, a) - y)^2 + (Q2(s, a) - y)^2`, `y = r + gamma (min Q'(s', a') - alpha log pi(a'|s'))`
    /// with `a' ~ pi(s')`.
    fn critic_grads<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let n = self.cfg.batch;
        let (obs, next) = (self.obs_view(), self.next_view());
        let bt = &self.batch;
        if !self.testing.freeze_targets {
            let key = (self.clock.slice(0, 2), stream::NEXT_POLICY);
            self.actor.sample(b, next, key, None)?;
            let (t1, t2) = self.critic_target.forward(b, next, self.actor.a, n, true)?;
            b.td_target(TdTarget {
                r: bt.rew,
                not_done: bt.not_done,
                q1: t1,
                q2: t2,
                logp: self.actor.logp,
                log_alpha: self.log_alpha.params.view(),
                y: self.y,
                discount: self.cfg.discount,
            })?;
        }
        let (q1, q2) = self.critic.forward(b, obs, bt.act, n, false)?;
        let (dq1, dq2) = self.critic.dq();
        let st = self.stats;
        b.mse_fwd(q1, self.y, st.slice(S_Q1, 1))?;
        b.mse_fwd(q2, self.y, st.slice(S_Q2, 1))?;
        b.mse_bwd(q1, self.y, 1.0, dq1, false)?;
        b.mse_bwd(q2, self.y, 1.0, dq2, false)?;
        self.critic.backward(b)
    }

    fn critic_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        self.critic_grads(b)?;
        self.opt.critic.step(b, &self.critic.set)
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

    /// Aux loss gradients into the aux networks' grads and the critic encoder's.
    fn aux_grads<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let (n, f) = (self.cfg.batch, self.cfg.feature_dim);
        let obs = self.obs_view();
        let both = match self.batch.center_both {
            Some(c) => c.view(),
            None => self.batch.aug_both.view(),
        };
        let frozen = self.testing.freeze_targets;
        // Targets: zbar_t, zbar_{t+1} from the target encoder, no gradient; they stay in the
        // target encoder's output until its next forward.
        let zbar = if frozen {
            self.critic_target.enc.output(2 * n)
        } else {
            self.critic_target.encode(b, both, 2 * n, true)?
        };
        // Online: z_t with gradients into the convs.
        let z = if self.reuse_critic_features {
            self.critic.enc.reattach()?
        } else {
            self.critic.encode(b, obs, n, false)?
        };
        let x = AuxBatch {
            z,
            zbar_t: zbar.slice(0, n * f),
            zbar_next: zbar.slice(n * f, n * f),
            act: self.batch.act,
            stats: [self.stats.slice(S_PRED, 1), self.stats.slice(S_CONS, 1)],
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
            Part::Aux => {
                self.cfg.lambda_pred * st.pred_loss.unwrap_or(0.0)
                    + self.cfg.lambda_cons * st.cons_loss.unwrap_or(0.0)
            }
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

    /// The action for one observation: `deterministic` gives tanh(mu) (evaluation), else a draw
    /// from the policy with noise from (seed, `counter`). Reads the action back.
    pub fn act<B: Ops>(
        &mut self,
        b: &mut B,
        obs: super::Frame,
        deterministic: bool,
        counter: u64,
    ) -> Result<Vec<f32>> {
        let a = self.cfg.action_dim;
        let ac = &self.acting;
        match (obs, self.cfg.obs) {
            (super::Frame::Pixels(px), ObsSpec::Pixels { image, mode, stack }) => {
                let frame = 3 * image * image;
                if px.len() != stack * frame {
                    return Err(Error::Train(format!(
                        "act: observation of {} bytes, expected {}",
                        px.len(),
                        stack * frame
                    )));
                }
                let words: Vec<u32> = px.chunks(frame).flat_map(pack_frame).collect();
                b.write_u32(ac.frames.view(), &words)?;
                let s = AugmentShape {
                    n: 1,
                    stack,
                    channels: 3,
                    src: image,
                    out: self.enc_cfg.size,
                    mode,
                };
                let frames = ac.frames.view();
                let frames = FrameChunks::one(&frames);
                b.augment(frames, ac.idx.view(), ac.offs.view(), ac.obs, s)?;
            }
            (super::Frame::State(x), ObsSpec::State { dim }) if x.len() == dim => {
                b.write(ac.obs, x)?;
            }
            _ => {
                return Err(Error::Train(
                    "act: the observation does not match the agent's".into(),
                ))
            }
        }
        let px = self.actor.forward(b, ac.obs, 1, None)?;
        if deterministic {
            b.fill(ac.eps, 0.0)?;
        } else {
            b.write_u32(self.clock.slice(4, 1), &[counter as u32])?;
            b.randn(self.clock.slice(3, 2), stream::ACT, ac.eps)?;
        }
        // The action goes into `out` beside the last update's statistics: one read for both.
        let (sampled, mean) = (self.actor.a.slice(0, a), self.actor.mean.slice(0, a));
        let (sampled, mean) = if deterministic {
            (sampled, self.out.slice(0, a))
        } else {
            (self.out.slice(0, a), mean)
        };
        let logp = self.actor.logp.slice(0, 1);
        b.policy_fwd(PolicyFwd {
            x: px,
            eps: ac.eps,
            action: sampled,
            logp,
            mean_action: mean,
            n: 1,
            a,
        })?;
        let v = b.read(self.out.view())?;
        if let Some(u) = self.pending.take() {
            self.fetched = Some((u, self.parse_stats(&v[a..])));
        }
        Ok(v[..a].to_vec())
    }

    /// min(Q1, Q2) of the observation `act` was last given and `action`, from the critic (not its
    /// target): what it predicts of the discounted return from there, to set beside the return
    /// obtained. Reads back. Uses the first row of the batch buffers, which the next update
    /// overwrites before it reads them, so training is unchanged.
    pub fn q_value<B: Ops>(&mut self, b: &mut B, action: &[f32]) -> Result<f32> {
        let a = self.cfg.action_dim;
        if action.len() != a {
            return Err(Error::Train(format!(
                "q_value: action of {} values, expected {a}",
                action.len()
            )));
        }
        let act = self.batch.act.slice(0, a);
        b.write(act, action)?;
        let (q1, q2) = self.critic.forward(b, self.acting.obs, act, 1, true)?;
        Ok(b.read(q1)?[0].min(b.read(q2)?[0]))
    }

    /// Reads the last update's statistics back (a sync of its own; `act` brings them along).
    pub fn stats<B: Ops>(&mut self, b: &mut B) -> Result<Stats> {
        let s = b.read(self.stats.view())?;
        self.pending = None;
        Ok(self.parse_stats(&s))
    }

    /// The last update's statistics if they have not been read yet: from the device when still
    /// pending, else what `act` fetched.
    pub fn drain_stats<B: Ops>(&mut self, b: &mut B) -> Result<Option<(u64, Stats)>> {
        if let Some(u) = self.pending {
            let s = self.stats(b)?;
            return Ok(Some((u, s)));
        }
        Ok(self.fetched.take())
    }

    /// Every parameter set with its optimiser state, and the counters, into `ck` under `agent.*`.
    pub fn save<B: Ops>(&self, b: &mut B, ck: &mut Checkpoint) -> Result<()> {
        for (name, set) in self.sets() {
            ck.put_f32(&format!("agent.{name}.params"), b.read(set.params.view())?);
            if name != "critic_target" {
                ck.put_f32(&format!("agent.{name}.adam_m"), b.read(set.adam_m.view())?);
                ck.put_f32(&format!("agent.{name}.adam_v"), b.read(set.adam_v.view())?);
            }
        }
        if let Some(aux) = &self.aux {
            ck.put_f32("agent.aux.enc_m", b.read(aux.enc_m.view())?);
            ck.put_f32("agent.aux.enc_v", b.read(aux.enc_v.view())?);
        }
        ck.put_u32("agent.steps", self.opt.steps().to_vec());
        ck.put_u64("agent.updates", vec![self.updates]);
        Ok(())
    }

    /// The inverse of [`Agent::save`] into an agent built with the same config.
    pub fn load<B: Ops>(&mut self, b: &mut B, ck: &Checkpoint) -> Result<()> {
        let put = |b: &mut B, name: &str, buf: Buf| -> Result<()> {
            let v = ck.f32(name)?;
            if v.len() != buf.len() {
                return Err(Error::Checkpoint(format!(
                    "checkpoint: {name} has {} values, this run's network has {}; was it written by another configuration?",
                    v.len(),
                    buf.len()
                )));
            }
            b.write(buf.view(), v)
        };
        let sets: Vec<(&str, Buf, Buf, Buf)> = self
            .sets()
            .into_iter()
            .map(|(n, s)| (n, s.params, s.adam_m, s.adam_v))
            .collect();
        for (name, p, m, v) in sets {
            put(b, &format!("agent.{name}.params"), p)?;
            if name != "critic_target" {
                put(b, &format!("agent.{name}.adam_m"), m)?;
                put(b, &format!("agent.{name}.adam_v"), v)?;
            }
        }
        if let Some(aux) = &self.aux {
            let (m, v) = (aux.enc_m, aux.enc_v);
            put(b, "agent.aux.enc_m", m)?;
            put(b, "agent.aux.enc_v", v)?;
        }
        let steps = ck.u32("agent.steps")?;
        let updates = ck.u64("agent.updates")?;
        if steps.len() != Optimisers::COUNT || updates.len() != 1 {
            return Err(Error::Checkpoint("checkpoint: bad agent counters".into()));
        }
        for (o, &s) in self.opt.all_mut().into_iter().zip(steps) {
            o.step = s;
        }
        self.updates = updates[0];
        Ok(())
    }

    fn sets(&self) -> Vec<(&'static str, &ParamSet)> {
        let mut v = vec![
            ("critic", &self.critic.set),
            ("critic_target", &self.critic_target.set),
            ("actor", &self.actor.set),
            ("log_alpha", &self.log_alpha),
        ];
        if let Some(aux) = &self.aux {
            v.push(("aux", aux.loss.params()));
        }
        v
    }
}
