//! One agent: its networks (flat parameter sets), the layers over them, the buffers a batch needs,
//! and the update of docs/algorithm.md#update-order in its order: critic, (actor, temperature),
//! aux, (target EMA).
use super::{AgentConfig, AuxLoss, ObsSpec, Replay};
use crate::backend::{
    AugmentShape, Buf, DType, FrameChunks, InfoNceScratch, Ops, Range, SampleShape, View,
};
use crate::checkpoint::Checkpoint;
use crate::error::Error;
use crate::nn::{EncoderConfig, Init, Kind, LayerNorm, Mlp, ParamSet, ParamSpec, PixelEncoder};
use crate::optim::Adam;
use crate::Result;

/// randn streams (the batch draws use 0..=2 inside `sample_batch`).
const STREAM_NEXT_POLICY: u32 = 16;
const STREAM_ACTOR: u32 = 17;
const STREAM_ACT: u32 = 18;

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

/// PCR's networks: dynamics model h (MLP + LayerNorm), predictors q_alpha, q_beta, bilinear W.
struct Aux {
    set: ParamSet,
    /// h on the online features (with gradient) and on the target features (without).
    dyn_on: Mlp,
    ln_on: LayerNorm,
    dyn_tg: Mlp,
    ln_tg: LayerNorm,
    pred: Mlp,
    cons: Option<Mlp>,
    w: Option<View>,
    w_grad: Option<View>,
    nce: Option<InfoNceScratch>,
    /// The aux optimiser's own Adam moments for the critic encoder (as a second torch optimiser
    /// over the same tensors would keep).
    enc_m: Buf,
    enc_v: Buf,
    in_on: View,
    in_tg: View,
    dp: View,
    dc: View,
    dh: View,
    dz: View,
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

pub struct Agent {
    pub cfg: AgentConfig,
    enc_cfg: EncoderConfig,
    pub critic: ParamSet,
    pub critic_target: ParamSet,
    pub actor: ParamSet,
    pub log_alpha: ParamSet,
    critic_enc: PixelEncoder,
    q1: Mlp,
    q2: Mlp,
    target_enc: PixelEncoder,
    tq1: Mlp,
    tq2: Mlp,
    actor_enc: PixelEncoder,
    trunk: Mlp,
    aux: Option<Aux>,
    /// The critic's encoder tensors (`enc.*`): one range.
    enc_range: Range,
    // Batch buffers.
    idx_both: Buf,
    offs_obs: Buf,
    offs_next: Buf,
    offs_center: Buf,
    act: View,
    rew: View,
    not_done: View,
    aug_both: Buf,
    center_both: Option<Buf>,
    eps: View,
    /// The last policy forward's trunk output (mu | log_std), the policy backward's input.
    pol_x: View,
    pol_a: View,
    pol_logp: View,
    pol_mean: View,
    qin: View,
    tin: View,
    y: View,
    dq1: View,
    dq2: View,
    dz: View,
    qmin: View,
    dqmin: View,
    dlogp: View,
    da: View,
    dpol: View,
    stats: Buf,
    // Acting (batch 1).
    act_frames: Buf,
    act_idx: Buf,
    act_offs: Buf,
    act_obs: View,
    act_eps: View,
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
    /// Tests: recompute the critic encoder in the aux step even where the actor step's would do.
    pub no_reuse: bool,
    /// Tests: keep the no-gradient targets (y, zbar, zhat) of the previous call instead of
    /// recomputing them, so finite differences see the loss the gradients are of.
    pub freeze_targets: bool,
}

fn alloc<B: Ops>(b: &mut B, len: usize) -> Result<View> {
    Ok(b.alloc_f32(len)?.view())
}

fn alloc_u32<B: Ops>(b: &mut B, len: usize) -> Result<Buf> {
    b.alloc(len, DType::U32)
}

impl Agent {
    pub fn new<B: Ops>(b: &mut B, cfg: AgentConfig) -> Result<Self> {
        let n = cfg.batch;
        let (a, f, h) = (cfg.action_dim, cfg.feature_dim, cfg.hidden);
        let enc_cfg = match cfg.obs {
            ObsSpec::Pixels { stack, .. } => EncoderConfig::pixels(
                3 * stack,
                cfg.obs.input_size(),
                cfg.filters,
                f,
                cfg.encoder_tanh,
            ),
            ObsSpec::State { dim } => EncoderConfig::state(dim, f, cfg.encoder_tanh),
        };
        let seed = cfg.seed as u64 * 16;

        let mut cs = ParamSpec::new();
        PixelEncoder::register(&mut cs, "enc", &enc_cfg)?;
        Mlp::register(&mut cs, "q1", f + a, &[h, h], 1)?;
        Mlp::register(&mut cs, "q2", f + a, &[h, h], 1)?;
        let critic = ParamSet::new(b, cs, seed)?;
        let critic_target = ParamSet::copy_of(b, &critic)?;

        let mut acs = ParamSpec::new();
        PixelEncoder::register_head(&mut acs, "enc", &enc_cfg)?;
        Mlp::register(&mut acs, "trunk", f, &[h, h], 2 * a)?;
        let actor = ParamSet::new(b, acs, seed + 1)?;

        let mut als = ParamSpec::new();
        als.add(
            "log_alpha",
            &[1],
            Kind::Bias,
            Init::Const(cfg.init_temperature.ln()),
        )?;
        let log_alpha = ParamSet::new(b, als, seed + 2)?;

        let critic_enc = PixelEncoder::new(b, &critic, "enc", enc_cfg, n, true)?;
        let q1 = Mlp::new(b, &critic, "q1", f + a, &[h, h], 1, n, true)?;
        let q2 = Mlp::new(b, &critic, "q2", f + a, &[h, h], 1, n, true)?;
        let target_enc = PixelEncoder::new(b, &critic_target, "enc", enc_cfg, 2 * n, false)?;
        let tq1 = Mlp::new(b, &critic_target, "q1", f + a, &[h, h], 1, n, false)?;
        let tq2 = Mlp::new(b, &critic_target, "q2", f + a, &[h, h], 1, n, false)?;
        let actor_enc =
            PixelEncoder::with_convs_from(b, &critic, "enc", &actor, "enc", enc_cfg, n, false)?;
        let trunk = Mlp::new(b, &actor, "trunk", f, &[h, h], 2 * a, n, true)?;
        // Set by each policy forward (a view of the trunk's output).
        let trunk_placeholder = alloc(b, 2 * a)?;

        let enc_ranges = critic.ranges("enc.", 0.0);
        if enc_ranges.len() != 1 {
            return Err(Error::Train("the critic encoder is not one range".into()));
        }
        let enc_range = enc_ranges[0];

        let aux = match cfg.aux {
            AuxLoss::None => None,
            kind => Some(Self::build_aux(b, &cfg, kind, enc_range.len, seed + 3)?),
        };

        let in_len = enc_cfg.input_len();
        let stack = cfg.obs.stack();
        let idx_both = alloc_u32(b, 2 * n * stack)?;
        let offs_obs = alloc_u32(b, 2 * n)?;
        let offs_next = alloc_u32(b, 2 * n)?;
        let c = cfg.obs.center_offset();
        let offs_center = b.upload_u32(&vec![c; 4 * n])?;
        let clock = b.upload_u32(&[cfg.seed, 0, 0, cfg.seed, 0])?;
        let clock_f32 = b.alloc_f32(10)?;
        let not_done = alloc(b, n)?;
        b.fill(not_done, 1.0)?;
        let needs_center = cfg.aux != AuxLoss::None
            && cfg.target_center
            && matches!(cfg.obs, ObsSpec::Pixels { .. });
        let center_both = if needs_center {
            Some(b.alloc_f32(2 * n * in_len)?)
        } else {
            None
        };
        let act_frames = match cfg.obs {
            ObsSpec::Pixels { image, .. } => alloc_u32(b, stack * (3 * image * image).div_ceil(4))?,
            ObsSpec::State { dim } => b.alloc_f32(dim)?,
        };
        let act_idx = b.upload_u32(&(0..stack as u32).collect::<Vec<_>>())?;
        let act_offs = b.upload_u32(&[c, c])?;
        Ok(Self {
            act: alloc(b, n * a)?,
            rew: alloc(b, n)?,
            not_done,
            aug_both: b.alloc_f32(2 * n * in_len)?,
            center_both,
            eps: alloc(b, n * a)?,
            pol_x: trunk_placeholder,
            pol_a: alloc(b, n * a)?,
            pol_logp: alloc(b, n)?,
            pol_mean: alloc(b, n * a)?,
            qin: alloc(b, n * (f + a))?,
            tin: alloc(b, n * (f + a))?,
            y: alloc(b, n)?,
            dq1: alloc(b, n)?,
            dq2: alloc(b, n)?,
            dz: alloc(b, n * f)?,
            qmin: alloc(b, n)?,
            dqmin: alloc(b, n)?,
            dlogp: alloc(b, n)?,
            da: alloc(b, n * a)?,
            dpol: alloc(b, n * 2 * a)?,
            stats: {
                let s = b.alloc_f32(N_STATS)?;
                b.fill(s.view(), 0.0)?;
                s
            },
            act_obs: alloc(b, in_len)?,
            act_eps: alloc(b, a)?,
            act_frames,
            act_idx,
            act_offs,
            idx_both,
            offs_obs,
            offs_next,
            offs_center,
            enc_cfg,
            critic,
            critic_target,
            actor,
            log_alpha,
            critic_enc,
            q1,
            q2,
            target_enc,
            tq1,
            tq2,
            actor_enc,
            trunk,
            aux,
            enc_range,
            opt: Optimisers {
                critic: Adam::new(cfg.lr, cfg.beta1, cfg.adam_eps, clock_f32.slice(0, 2)),
                actor: Adam::new(cfg.lr, cfg.beta1, cfg.adam_eps, clock_f32.slice(2, 2)),
                alpha: Adam::new(
                    cfg.alpha_lr,
                    cfg.alpha_beta1,
                    cfg.adam_eps,
                    clock_f32.slice(4, 2),
                ),
                aux: Adam::new(
                    cfg.encoder_lr,
                    cfg.beta1,
                    cfg.adam_eps,
                    clock_f32.slice(6, 2),
                ),
                aux_encoder: Adam::new(
                    cfg.encoder_lr,
                    cfg.beta1,
                    cfg.adam_eps,
                    clock_f32.slice(8, 2),
                ),
            },
            clock,
            clock_f32,
            updates: 0,
            freeze_targets: false,
            reuse_critic_features: false,
            no_reuse: false,
            out: b.alloc_f32(a + N_STATS)?,
            pending: None,
            fetched: None,
            cfg,
        })
    }

    fn build_aux<B: Ops>(
        b: &mut B,
        cfg: &AgentConfig,
        kind: AuxLoss,
        enc_len: usize,
        seed: u64,
    ) -> Result<Aux> {
        let (n, a, f, h) = (cfg.batch, cfg.action_dim, cfg.feature_dim, cfg.aux_hidden);
        let mut s = ParamSpec::new();
        Mlp::register(&mut s, "dyn", f + a, &[h], f)?;
        LayerNorm::register(&mut s, "dyn_ln", f)?;
        Mlp::register(&mut s, "pred", f, &[h], f)?;
        if kind != AuxLoss::Pred {
            Mlp::register(&mut s, "cons", f, &[h], f)?;
        }
        if kind == AuxLoss::PredContrastive {
            s.add("w", &[f, f], Kind::Weight, Init::Orthogonal { gain: 1.0 })?;
        }
        let set = ParamSet::new(b, s, seed)?;
        let dyn_on = Mlp::new(b, &set, "dyn", f + a, &[h], f, n, true)?;
        let ln_on = LayerNorm::new(b, &set, "dyn_ln", f, n)?;
        let dyn_tg = Mlp::new(b, &set, "dyn", f + a, &[h], f, n, false)?;
        let ln_tg = LayerNorm::new(b, &set, "dyn_ln", f, n)?;
        let pred = Mlp::new(b, &set, "pred", f, &[h], f, n, true)?;
        let cons = if kind != AuxLoss::Pred {
            Some(Mlp::new(b, &set, "cons", f, &[h], f, n, true)?)
        } else {
            None
        };
        let (w, w_grad, nce) = if kind == AuxLoss::PredContrastive {
            let p = set.get("w", &[f, f])?;
            let scratch = InfoNceScratch {
                kw: alloc(b, n * f)?,
                prob: alloc(b, n * n)?,
                dlogits: alloc(b, n * n)?,
                dlk: alloc(b, n * f)?,
            };
            (Some(p.value), Some(p.grad), Some(scratch))
        } else {
            (None, None, None)
        };
        let zeroed = |b: &mut B| -> Result<Buf> {
            let x = b.alloc_f32(enc_len)?;
            b.fill(x.view(), 0.0)?;
            Ok(x)
        };
        let (enc_m, enc_v) = (zeroed(b)?, zeroed(b)?);
        Ok(Aux {
            dyn_on,
            ln_on,
            dyn_tg,
            ln_tg,
            pred,
            cons,
            w,
            w_grad,
            nce,
            enc_m,
            enc_v,
            in_on: alloc(b, n * (f + a))?,
            in_tg: alloc(b, n * (f + a))?,
            dp: alloc(b, n * f)?,
            dc: alloc(b, n * f)?,
            dh: alloc(b, n * f)?,
            dz: alloc(b, n * f)?,
            set,
        })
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
        let idx_obs = self.idx_both.slice(0, n * stack);
        let idx_next = self.idx_both.slice(n * stack, n * stack);
        self.write_clock(b, replay)?;
        b.sample_batch(
            self.clock.slice(0, 3),
            replay.table.view(),
            replay.actions.view(),
            replay.rewards.view(),
            idx_obs,
            idx_next,
            self.offs_obs.view(),
            self.offs_next.view(),
            self.act,
            self.rew,
            shape,
        )?;
        let in_len = self.enc_cfg.input_len();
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
                b.augment(
                    fr,
                    idx_obs,
                    self.offs_obs.view(),
                    self.aug_both.slice(0, n * in_len),
                    s,
                )?;
                b.augment(
                    fr,
                    idx_next,
                    self.offs_next.view(),
                    self.aug_both.slice(n * in_len, n * in_len),
                    s,
                )?;
                if let Some(c) = self.center_both {
                    let s2 = AugmentShape { n: 2 * n, ..s };
                    b.augment(
                        fr,
                        self.idx_both.view(),
                        self.offs_center.view(),
                        c.view(),
                        s2,
                    )?;
                }
            }
            ObsSpec::State { dim } => {
                b.gather_rows(
                    replay.chunks[0],
                    self.idx_both.view(),
                    self.aug_both.view(),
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
            self.reuse_critic_features = actor && !self.no_reuse;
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
            AuxLoss::None => (None, None),
            AuxLoss::Pred => (Some(s[S_PRED]), None),
            _ => (Some(s[S_PRED]), Some(s[S_CONS])),
        };
        Stats {
            critic_loss: s[S_Q1] + s[S_Q2],
            actor_loss: -alpha * s[S_ENTROPY] - s[S_QMIN],
            alpha,
            entropy: s[S_ENTROPY],
            pred_loss: pred,
            cons_loss: cons,
        }
    }

    fn obs_view(&self) -> View {
        let n = self.cfg.batch * self.enc_cfg.input_len();
        self.aug_both.slice(0, n)
    }

    fn next_view(&self) -> View {
        let n = self.cfg.batch * self.enc_cfg.input_len();
        self.aug_both.slice(n, n)
    }

    /// `a ~ pi(. | obs)` into pol_a / pol_logp (pol_x, eps saved for the backward).
    /// `a ~ pi(. | obs)`; `conv_features`: the critic encoder's conv output on `obs` with the
    /// current (tied) conv weights, if it has just been computed (the actor then runs its head only).
    fn policy<B: Ops>(
        &mut self,
        b: &mut B,
        obs: View,
        stream: u32,
        conv_features: Option<View>,
    ) -> Result<()> {
        let (n, a) = (self.cfg.batch, self.cfg.action_dim);
        let z = match conv_features {
            Some(flat) => self.actor_enc.forward_head(b, flat, n)?,
            None => self.actor_enc.forward(b, obs, n, true)?,
        };
        // The trunk's output stays in its buffer until the next trunk forward: the backward's x.
        self.pol_x = self.trunk.forward(b, z, n)?;
        b.randn(self.clock.slice(0, 2), stream, self.eps)?;
        b.policy_fwd(
            self.pol_x,
            self.eps,
            self.pol_a,
            self.pol_logp,
            self.pol_mean,
            n,
            a,
        )
    }

    /// Critic loss gradients into the critic's grads (convs included).
    fn critic_grads<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let (n, a, f) = (self.cfg.batch, self.cfg.action_dim, self.cfg.feature_dim);
        let (obs, next) = (self.obs_view(), self.next_view());
        // Target: y = r + gamma (min Q'(s', a') - alpha log pi(a'|s')), a' ~ pi(s').
        if !self.freeze_targets {
            self.policy(b, next, STREAM_NEXT_POLICY, None)?;
            let zt = self.target_enc.forward(b, next, n, true)?;
            b.concat(zt, self.pol_a, self.tin, n, f, a)?;
            let t1 = self.tq1.forward(b, self.tin, n)?;
            let t2 = self.tq2.forward(b, self.tin, n)?;
            b.td_target(
                self.rew,
                self.not_done,
                t1,
                t2,
                self.pol_logp,
                self.log_alpha.params.view(),
                self.y,
                self.cfg.discount,
            )?;
        }
        // Q(s, a) with gradients into the whole critic, convs included.
        let z = self.critic_enc.forward(b, obs, n, false)?;
        b.concat(z, self.act, self.qin, n, f, a)?;
        let q1 = self.q1.forward(b, self.qin, n)?;
        let q2 = self.q2.forward(b, self.qin, n)?;
        let st = self.stats;
        b.mse_fwd(q1, self.y, st.slice(S_Q1, 1))?;
        b.mse_fwd(q2, self.y, st.slice(S_Q2, 1))?;
        b.mse_bwd(q1, self.y, 1.0, self.dq1, false)?;
        b.mse_bwd(q2, self.y, 1.0, self.dq2, false)?;
        let d1 = self.q1.backward_dx(b, self.dq1, false)?;
        b.split(d1, Some(self.dz), None, n, f, a, false)?;
        let d2 = self.q2.backward_dx(b, self.dq2, false)?;
        b.split(d2, Some(self.dz), None, n, f, a, true)?;
        self.critic_enc.backward(b, self.dz, false)
    }

    fn critic_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        self.critic_grads(b)?;
        self.opt.critic.step(b, &self.critic)
    }

    /// Actor loss gradients into the actor's grads (fc, LayerNorm, trunk) and the temperature
    /// loss gradient into log alpha's.
    fn actor_grads<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let (n, a, f) = (self.cfg.batch, self.cfg.action_dim, self.cfg.feature_dim);
        let obs = self.obs_view();
        // Q(s, pi(s)) through the updated critic, encoder detached; the actor's encoder shares
        // its convs (tied, just updated by the critic step), so it runs its head on the same
        // conv features.
        let z = self.critic_enc.forward(b, obs, n, true)?;
        let flat = (!self.no_reuse)
            .then(|| self.critic_enc.features())
            .transpose()?;
        self.policy(b, obs, STREAM_ACTOR, flat)?;
        b.concat(z, self.pol_a, self.qin, n, f, a)?;
        let q1 = self.q1.forward(b, self.qin, n)?;
        let q2 = self.q2.forward(b, self.qin, n)?;
        b.min2_fwd(q1, q2, self.qmin)?;
        let st = self.stats;
        b.sum_axes(
            self.qmin,
            st.slice(S_QMIN, 1),
            n,
            1,
            1,
            1.0 / n as f32,
            false,
        )?;
        // Loss mean(alpha log pi - min Q): d/dlogp = alpha / n, d/dminQ = -1 / n.
        let la = self.log_alpha.get("log_alpha", &[1])?;
        b.temperature(
            self.pol_logp,
            la.value,
            self.cfg.target_entropy(),
            self.dlogp,
            la.grad,
            st.slice(S_ENTROPY, 1),
        )?;
        b.copy(la.value, st.slice(S_LOG_ALPHA, 1))?;
        b.fill(self.dqmin, -1.0 / n as f32)?;
        b.min2_bwd(q1, q2, self.dqmin, self.dq1, self.dq2, false)?;
        let d1 = self.q1.backward_input(b, self.dq1)?;
        b.split(d1, None, Some(self.da), n, f, a, false)?;
        let d2 = self.q2.backward_input(b, self.dq2)?;
        b.split(d2, None, Some(self.da), n, f, a, true)?;
        b.policy_bwd(
            self.pol_x, self.eps, self.pol_a, self.da, self.dlogp, self.dpol, n, a, false,
        )?;
        let dzx = self.trunk.backward_dx(b, self.dpol, false)?;
        self.actor_enc.backward(b, dzx, false)
    }

    fn actor_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        self.actor_grads(b)?;
        self.opt.actor.step(b, &self.actor)?;
        self.opt.alpha.step(b, &self.log_alpha)
    }

    /// Aux loss gradients into the aux networks' grads and the critic encoder's.
    fn aux_grads<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let (n, a, f) = (self.cfg.batch, self.cfg.action_dim, self.cfg.feature_dim);
        let obs = self.obs_view();
        let both = match self.center_both {
            Some(c) => c.view(),
            None => self.aug_both.view(),
        };
        let cfg = self.cfg.clone();
        let st = self.stats;
        let aux = self.aux.as_mut().expect("aux step without aux networks");
        // Targets: zbar_t, zbar_{t+1} from the target encoder, no gradient; they stay in the
        // target encoder's output until its next forward.
        let zbar = if self.freeze_targets {
            self.target_enc.output(2 * n)
        } else {
            self.target_enc.forward(b, both, 2 * n, true)?
        };
        let (zbar_t, zbar_next) = (zbar.slice(0, n * f), zbar.slice(n * f, n * f));
        // zhat_{t+1} = h(zbar_t, a_t) with the current h, no gradient.
        let zhat = if self.freeze_targets {
            aux.ln_tg.output(n)
        } else {
            b.concat(zbar_t, self.act, aux.in_tg, n, f, a)?;
            let ht = aux.dyn_tg.forward(b, aux.in_tg, n)?;
            aux.ln_tg.forward(b, ht, n)?
        };
        // Online: z'_t with gradients into the convs.
        let z = if self.reuse_critic_features {
            self.critic_enc.reattach()?
        } else {
            self.critic_enc.forward(b, obs, n, false)?
        };
        b.concat(z, self.act, aux.in_on, n, f, a)?;
        let ho = aux.dyn_on.forward(b, aux.in_on, n)?;
        let hz = aux.ln_on.forward(b, ho, n)?;
        let p = aux.pred.forward(b, hz, n)?;
        b.cosine_fwd(p, zbar_next, st.slice(S_PRED, 1), n, f)?;
        b.cosine_bwd(p, zbar_next, cfg.lambda_pred, aux.dp, n, f, false)?;
        let dh_pred = aux.pred.backward_dx(b, aux.dp, false)?;
        b.copy(dh_pred, aux.dh)?;
        if let Some(cons) = aux.cons.as_mut() {
            let c = cons.forward(b, hz, n)?;
            match (aux.w, aux.nce) {
                (Some(w), Some(scratch)) => {
                    b.infonce_fwd(c, zhat, w, st.slice(S_CONS, 1), scratch, n, f)?;
                    b.infonce_bwd(
                        c,
                        zhat,
                        w,
                        scratch,
                        cfg.lambda_cons,
                        aux.dc,
                        aux.w_grad.expect("w grad"),
                        n,
                        f,
                        false,
                    )?;
                }
                _ => {
                    b.cosine_fwd(c, zhat, st.slice(S_CONS, 1), n, f)?;
                    b.cosine_bwd(c, zhat, cfg.lambda_cons, aux.dc, n, f, false)?;
                }
            }
            let dh_cons = cons.backward_dx(b, aux.dc, false)?;
            // dh += dh_cons (split with an empty second block is a strided add).
            b.add(dh_cons, aux.dh)?;
        }
        let dho = aux.ln_on.backward(b, aux.dh, false)?;
        let dcat = aux.dyn_on.backward_dx(b, dho, false)?;
        b.split(dcat, Some(aux.dz), None, n, f, a, false)?;
        // dyn_tg and ln_tg ran without gradients: their tensors' gradients are dyn_on's alone.
        self.critic_enc.backward(b, aux.dz, false)
    }

    fn aux_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        self.aux_grads(b)?;
        let aux = self.aux.as_ref().expect("aux step without aux networks");
        self.opt.aux.step(b, &aux.set)?;
        // The aux optimiser also holds the critic encoder, with moments of its own (a second
        // torch optimiser over the same tensors) and its own step count.
        self.opt
            .aux_encoder
            .step_range(b, &self.critic, self.enc_range, aux.enc_m, aux.enc_v)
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
        self.aux.as_ref().map(|a| &a.set)
    }

    fn target_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let r = self.enc_range;
        let total = self.critic.spec().total();
        let ranges = [
            Range {
                off: r.off,
                len: r.len,
                value: self.cfg.encoder_tau,
            },
            Range {
                off: r.off + r.len,
                len: total - r.off - r.len,
                value: self.cfg.critic_tau,
            },
        ];
        crate::optim::ema(b, &self.critic, &self.critic_target, &ranges)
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
        match (obs, self.cfg.obs) {
            (super::Frame::Pixels(px), ObsSpec::Pixels { image, mode, stack }) => {
                if px.len() != stack * 3 * image * image {
                    return Err(Error::Train(format!(
                        "act: observation of {} bytes, expected {}",
                        px.len(),
                        stack * 3 * image * image
                    )));
                }
                // Each frame from a whole word on, as augment reads them.
                let words: Vec<u32> = px
                    .chunks(3 * image * image)
                    .flat_map(|f| {
                        f.chunks(4).map(|c| {
                            let mut q = [0u8; 4];
                            q[..c.len()].copy_from_slice(c);
                            u32::from_le_bytes(q)
                        })
                    })
                    .collect();
                b.write_u32(self.act_frames.view(), &words)?;
                let s = AugmentShape {
                    n: 1,
                    stack,
                    channels: 3,
                    src: image,
                    out: self.enc_cfg.size,
                    mode,
                };
                b.augment(
                    FrameChunks::one(&self.act_frames.view()),
                    self.act_idx.view(),
                    self.act_offs.view(),
                    self.act_obs,
                    s,
                )?;
            }
            (super::Frame::State(x), ObsSpec::State { dim }) if x.len() == dim => {
                b.write(self.act_obs, x)?;
            }
            _ => {
                return Err(Error::Train(
                    "act: the observation does not match the agent's".into(),
                ))
            }
        }
        let z = self.actor_enc.forward(b, self.act_obs, 1, true)?;
        let px = self.trunk.forward(b, z, 1)?;
        if deterministic {
            b.fill(self.act_eps, 0.0)?;
        } else {
            b.write_u32(self.clock.slice(4, 1), &[counter as u32])?;
            b.randn(self.clock.slice(3, 2), STREAM_ACT, self.act_eps)?;
        }
        // The action goes into `out` beside the last update's statistics: one read for both.
        let (sampled, mean) = (self.pol_a.slice(0, a), self.pol_mean.slice(0, a));
        let (sampled, mean) = if deterministic {
            (sampled, self.out.slice(0, a))
        } else {
            (self.out.slice(0, a), mean)
        };
        b.policy_fwd(
            px,
            self.act_eps,
            sampled,
            self.pol_logp.slice(0, 1),
            mean,
            1,
            a,
        )?;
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
        let (a, f) = (self.cfg.action_dim, self.cfg.feature_dim);
        if action.len() != a {
            return Err(Error::Train(format!(
                "q_value: action of {} values, expected {a}",
                action.len()
            )));
        }
        let act = self.act.slice(0, a);
        b.write(act, action)?;
        let z = self.critic_enc.forward(b, self.act_obs, 1, true)?;
        let qin = self.qin.slice(0, f + a);
        b.concat(z, act, qin, 1, f, a)?;
        let q1 = self.q1.forward(b, qin, 1)?;
        let q1 = b.read(q1)?[0];
        let q2 = self.q2.forward(b, qin, 1)?;
        let q2 = b.read(q2)?[0];
        Ok(q1.min(q2))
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
            ("critic", &self.critic),
            ("critic_target", &self.critic_target),
            ("actor", &self.actor),
            ("log_alpha", &self.log_alpha),
        ];
        if let Some(aux) = &self.aux {
            v.push(("aux", &aux.set));
        }
        v
    }
}
