//! The critic: an encoder and two Q heads over `[z | a]` (RAD's `Critic`), in one parameter set.
//! The critic target is a second `Critic` over a copy of the set, built without gradients.
use crate::backend::{Cols, Ops, View};
use crate::nn::{EncoderConfig, Mlp, MlpShape, ParamSet, ParamSpec, PixelEncoder};
use crate::Result;

/// The critic's sizes: what [`Critic::register`] and [`Critic::new`] both take.
#[derive(Clone, Debug, PartialEq)]
pub struct CriticShape {
    pub enc: EncoderConfig,
    /// Each Q head: `[z | a]` -> hidden -> 1.
    pub q: MlpShape,
    pub action_dim: usize,
}

impl CriticShape {
    pub fn new(enc: EncoderConfig, action_dim: usize, hidden: usize) -> Self {
        let q = MlpShape::new(enc.feature_dim + action_dim, &[hidden, hidden], 1);
        Self { enc, q, action_dim }
    }
}

/// Gradient buffers, for a critic built with gradients.
struct Grads {
    dq1: View,
    dq2: View,
    /// The feature gradient of both heads.
    dz: View,
}

pub struct Critic {
    /// `enc.*`, `q1.*`, `q2.*`.
    pub set: ParamSet,
    pub(crate) enc: PixelEncoder,
    q1: Mlp,
    q2: Mlp,
    /// `[z | a]`, the heads' input.
    za: View,
    grads: Option<Grads>,
    f: usize,
    a: usize,
    /// The heads' largest batch: the one backward runs at.
    n: usize,
}

impl Critic {
    pub fn register(spec: &mut ParamSpec, shape: &CriticShape) -> Result<()> {
        PixelEncoder::register(spec, "enc", &shape.enc)?;
        Mlp::register(spec, "q1", &shape.q)?;
        Mlp::register(spec, "q2", &shape.q)
    }

    /// The layers over `set` (registered with `shape`) for batches up to `n` (the encoder up to
    /// `enc_n`); `grads`: whether backward can run (false for the target).
    pub fn new<B: Ops + ?Sized>(
        b: &mut B,
        set: ParamSet,
        shape: &CriticShape,
        (enc_n, n): (usize, usize),
        grads: bool,
    ) -> Result<Self> {
        let (f, a) = (shape.enc.feature_dim, shape.action_dim);
        let enc = PixelEncoder::new(b, &set, "enc", shape.enc, enc_n, grads)?;
        // Side by side, so that each layer of both heads can run as one dispatch.
        let [q1, q2] = Mlp::new_many(b, &set, ["q1", "q2"], &shape.q, n, grads)?;
        let za = b.alloc_f32(n * (f + a))?.view();
        let grads = if grads {
            Some(Grads {
                dq1: b.alloc_f32(n)?.view(),
                dq2: b.alloc_f32(n)?.view(),
                dz: b.alloc_f32(n * f)?.view(),
            })
        } else {
            None
        };
        Ok(Self {
            set,
            enc,
            q1,
            q2,
            za,
            grads,
            f,
            a,
            n,
        })
    }

    /// The features of `obs`; `detach`: the next backward stops at the convs' output.
    pub fn encode<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        obs: View,
        n: usize,
        detach: bool,
    ) -> Result<View> {
        self.enc.forward(b, obs, n, detach)
    }

    /// `(Q1, Q2)` of features `z` and actions `act`.
    pub fn q<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        z: View,
        act: View,
        n: usize,
    ) -> Result<(View, View)> {
        let (f, a) = (self.f, self.a);
        let za = self.za.slice(0, n * (f + a));
        b.concat(z, act, za, Cols { n, fa: f, fb: a })?;
        let q = Mlp::forward_all(b, &mut [&mut self.q1, &mut self.q2], &[za, za], n)?;
        Ok((q[0], q[1]))
    }

    /// `(Q1, Q2)` of `obs` and `act` (RAD's `Critic.forward(obs, action, detach_encoder)`).
    pub fn forward<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        obs: View,
        act: View,
        n: usize,
        detach: bool,
    ) -> Result<(View, View)> {
        let z = self.encode(b, obs, n, detach)?;
        self.q(b, z, act, n)
    }

    /// Where the loss writes dL/dQ1 and dL/dQ2 for [`Critic::backward`] and
    /// [`Critic::backward_action`].
    pub fn dq(&self) -> (View, View) {
        let g = self.grads();
        (g.dq1, g.dq2)
    }

    fn grads(&self) -> &Grads {
        self.grads
            .as_ref()
            .expect("backward of a critic built without gradients")
    }

    /// The parameter gradients of the last forward (at the full batch) from `dq()`, through both
    /// heads and the encoder (down to the convs unless it ran detached); `acc` adds them to the
    /// gradients already there.
    pub fn backward<B: Ops + ?Sized>(&mut self, b: &mut B, acc: bool) -> Result<()> {
        let (f, a, n) = (self.f, self.a, self.n);
        let Grads { dq1, dq2, dz } = *self.grads();
        let heads = &mut [&mut self.q1, &mut self.q2];
        let d = Mlp::backward_all(b, heads, &[dq1, dq2], Some(acc), true)?;
        b.split(d[0], Some(dz), None, Cols { n, fa: f, fb: a }, false)?;
        b.split(d[1], Some(dz), None, Cols { n, fa: f, fb: a }, true)?;
        self.enc.backward(b, dz, acc)
    }

    /// dL/da into `da` from `dq()`, parameter gradients untouched (the actor loss's path).
    pub fn backward_action<B: Ops + ?Sized>(&mut self, b: &mut B, da: View) -> Result<()> {
        let (f, a, n) = (self.f, self.a, self.n);
        let (dq1, dq2) = self.dq();
        let heads = &mut [&mut self.q1, &mut self.q2];
        let d = Mlp::backward_all(b, heads, &[dq1, dq2], None, true)?;
        b.split(d[0], None, Some(da), Cols { n, fa: f, fb: a }, false)?;
        b.split(d[1], None, Some(da), Cols { n, fa: f, fb: a }, true)
    }

    /// The encoder's parameter gradients from a feature gradient of another loss.
    pub fn encoder_backward<B: Ops + ?Sized>(&mut self, b: &mut B, dz: View) -> Result<()> {
        self.enc.backward(b, dz, false)
    }
}
