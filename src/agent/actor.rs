//! The actor (RAD's `Actor`): an encoder head (fc, LayerNorm) over the critic's convs (tied: views
//! into the critic's set), a trunk giving `mu | log_std`, and the tanh-Gaussian policy.
use super::critic::Critic;
use crate::backend::{Ops, PolicyBwd, PolicyFwd, Squash, View};
use crate::nn::{EncoderConfig, Mlp, MlpShape, ParamSet, ParamSpec, PixelEncoder};
use crate::Result;

/// The actor's sizes: what [`Actor::register`] and [`Actor::new`] both take.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorShape {
    pub enc: EncoderConfig,
    /// z -> hidden -> `mu | log_std`.
    pub trunk: MlpShape,
    pub action_dim: usize,
    /// The tanh squash's log-determinant in log pi.
    pub squash: Squash,
}

impl ActorShape {
    pub fn new(enc: EncoderConfig, action_dim: usize, hidden: usize) -> Self {
        let trunk = MlpShape::new(enc.feature_dim, &[hidden, hidden], 2 * action_dim);
        Self {
            enc,
            trunk,
            action_dim,
            squash: Squash::Rad,
        }
    }
}

pub struct Actor {
    /// `enc.fc`, `enc.ln`, `trunk.*` (the convs are the critic's).
    pub set: ParamSet,
    enc: PixelEncoder,
    trunk: Mlp,
    /// The last forward's trunk output (`mu | log_std`): the backward's input.
    x: View,
    pub(crate) eps: View,
    /// The last sample: `a`, `log pi(a | obs)`, `tanh(mu)`.
    pub(crate) a: View,
    pub(crate) logp: View,
    pub(crate) mean: View,
    dx: View,
    n: usize,
    action_dim: usize,
    pub(crate) squash: Squash,
}

impl Actor {
    pub fn register(spec: &mut ParamSpec, shape: &ActorShape) -> Result<()> {
        PixelEncoder::register_head(spec, "enc", &shape.enc)?;
        Mlp::register(spec, "trunk", &shape.trunk)
    }

    /// The layers over `set` (registered with `shape`) and `critic`'s convs, for batches up to `n`.
    pub fn new<B: Ops + ?Sized>(
        b: &mut B,
        set: ParamSet,
        critic: &Critic,
        shape: &ActorShape,
        n: usize,
    ) -> Result<Self> {
        let a = shape.action_dim;
        let (convs, head) = ((&critic.set, "enc"), (&set, "enc"));
        let enc = PixelEncoder::with_convs_from(b, convs, head, shape.enc, n, false)?;
        let trunk = Mlp::new(b, &set, "trunk", &shape.trunk, n, true)?;
        let mut alloc = |len: usize| -> Result<View> { Ok(b.alloc_f32(len)?.view()) };
        Ok(Self {
            // Set by each forward (a view of the trunk's output).
            x: alloc(2 * a)?,
            eps: alloc(n * a)?,
            a: alloc(n * a)?,
            logp: alloc(n)?,
            mean: alloc(n * a)?,
            dx: alloc(n * 2 * a)?,
            set,
            enc,
            trunk,
            n,
            action_dim: a,
            squash: shape.squash,
        })
    }

    /// `mu | log_std` of `obs`; `conv_features`: the critic's conv output on `obs` with the
    /// current (tied) weights, if it has just been computed (the actor then runs its head only).
    pub fn forward<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        obs: View,
        n: usize,
        conv_features: Option<View>,
    ) -> Result<View> {
        let z = match conv_features {
            Some(flat) => self.enc.forward_head(b, flat, n)?,
            None => self.enc.forward(b, obs, n, true)?,
        };
        // The trunk's output stays in its buffer until the next trunk forward: the backward's x.
        self.x = self.trunk.forward(b, z, n)?;
        Ok(self.x)
    }

    /// `a ~ pi(. | obs)` at the full batch into `a` / `logp` (with noise from `key` and `stream`).
    pub fn sample<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        obs: View,
        (key, stream): (View, u32),
        conv_features: Option<View>,
    ) -> Result<()> {
        let (n, a) = (self.n, self.action_dim);
        let x = self.forward(b, obs, n, conv_features)?;
        b.randn(key, stream, self.eps)?;
        b.policy_fwd(PolicyFwd {
            x,
            eps: self.eps,
            action: self.a,
            logp: self.logp,
            mean_action: self.mean,
            n,
            a,
            squash: self.squash,
        })
    }

    /// The parameter gradients (head and trunk) of the last sample from dL/da and dL/dlogp.
    pub fn backward<B: Ops + ?Sized>(&mut self, b: &mut B, da: View, dlogp: View) -> Result<()> {
        let (n, a) = (self.n, self.action_dim);
        b.policy_bwd(PolicyBwd {
            x: self.x,
            eps: self.eps,
            action: self.a,
            daction: da,
            dlogp,
            dx: self.dx,
            n,
            a,
            acc: false,
            squash: self.squash,
        })?;
        let dz = self.trunk.backward_dx(b, self.dx, false)?;
        self.enc.backward(b, dz, false)
    }
}
