//! Adam and EMA over flat parameter buffers (docs/design.md#flat-parameters): one `adam` dispatch
//! per network (or per range of one), one `ema` dispatch per target network with a tau per range.
use crate::backend::{AdamParams, AdamViews, Buf, Ops, Range, View};
use crate::nn::ParamSet;
use crate::Result;

/// One torch-style Adam optimiser: its hyperparameters and its step count (bias correction).
/// The moments live with the parameters ([`ParamSet`]'s `adam_m`/`adam_v`) or, for a second
/// optimiser over tensors another one already steps, in buffers of its own. The next step's bias
/// corrections sit in `bias` (2 f32s of device memory): [`Adam::stage`] gives them to the caller,
/// who writes them there (one write for all of an agent's optimisers) before the step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Adam {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// Steps taken (the next step is `step + 1`).
    pub step: u32,
    bias: View,
    /// The step whose bias corrections were last staged (0: none).
    staged: u32,
}

impl Adam {
    pub fn new(lr: f32, beta1: f32, eps: f32, bias: View) -> Self {
        Self {
            lr,
            beta1,
            beta2: 0.999,
            eps,
            step: 0,
            bias,
            staged: 0,
        }
    }

    fn params(&self) -> AdamParams {
        AdamParams {
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
        }
    }

    /// The next step's `bias` values, to be written into `bias` before it runs.
    pub fn stage(&mut self) -> [f32; 2] {
        self.staged = self.step + 1;
        self.params().bias(self.staged)
    }

    /// Where the bias corrections go.
    pub fn bias_view(&self) -> View {
        self.bias
    }

    /// One step over `params[0..len]` with moments `m`, `v` (all of `params`' length).
    pub fn step_views<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        params: View,
        grads: View,
        m: View,
        v: View,
    ) -> Result<()> {
        if self.staged != self.step + 1 {
            return Err(crate::Error::Train(format!(
                "Adam step {}: its bias corrections were not staged",
                self.step + 1
            )));
        }
        self.step += 1;
        b.adam(
            AdamViews {
                params,
                grads,
                m,
                v,
            },
            &[Range {
                off: 0,
                len: params.len,
                value: self.lr,
            }],
            self.params(),
            self.bias,
        )
    }

    /// One step over a whole parameter set, with the set's own moments.
    pub fn step<B: Ops + ?Sized>(&mut self, b: &mut B, set: &ParamSet) -> Result<()> {
        self.step_views(
            b,
            set.params.view(),
            set.grads.view(),
            set.adam_m.view(),
            set.adam_v.view(),
        )
    }

    /// One step over `range` of `set` with moments of its own (`m`, `v`: `range.len` each).
    pub fn step_range<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        set: &ParamSet,
        range: Range,
        m: Buf,
        v: Buf,
    ) -> Result<()> {
        self.step_views(
            b,
            set.params.slice(range.off, range.len),
            set.grads.slice(range.off, range.len),
            m.view(),
            v.view(),
        )
    }
}

/// `target = (1 - tau) target + tau online` over each range (`Range::value` is its tau); the two
/// sets share one table.
pub fn ema<B: Ops + ?Sized>(
    b: &mut B,
    online: &ParamSet,
    target: &ParamSet,
    taus: &[Range],
) -> Result<()> {
    b.ema(online.params.view(), target.params.view(), taus)
}
