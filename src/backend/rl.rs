//! SAC's own ops: the squashed-Gaussian policy head, the clipped double-Q target, and augmentation.
use super::View;
use crate::Result;

/// log_std is squashed into `[LOG_STD_MIN, LOG_STD_MAX]` as RAD does.
pub const LOG_STD_MIN: f32 = -10.0;
pub const LOG_STD_MAX: f32 = 2.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AugmentMode {
    /// An `out x out` window of the `src x src` frame at the offset.
    Crop,
    /// The `src x src` frame pasted into a zero `out x out` canvas at the offset.
    Translate,
}

/// Frames are `[channels, src, src]` uint8, packed four to a u32, stored one after another; sample `i`
/// stacks frames `idx[i * stack ..][..stack]` (oldest first) into `out[i, stack * channels, out, out]`,
/// offset `(offsets[2i], offsets[2i + 1])` = (row, column).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AugmentShape {
    pub n: usize,
    pub stack: usize,
    pub channels: usize,
    pub src: usize,
    pub out: usize,
    pub mode: AugmentMode,
}

pub trait RlOps {
    /// `x[n, 2a]` holds `(mu, log_std_raw)` per row. `log_std = MIN + (MAX - MIN)(tanh(raw) + 1) / 2`,
    /// `u = mu + exp(log_std) eps`, `action = tanh(u)`, `mean_action = tanh(mu)`,
    /// `logp = sum(-eps^2 / 2 - log_std) - a log(2 pi) / 2 - sum log(relu(1 - action^2) + 1e-6)`.
    #[allow(clippy::too_many_arguments)]
    fn policy_fwd(
        &mut self,
        x: View,
        eps: View,
        action: View,
        logp: View,
        mean_action: View,
        n: usize,
        a: usize,
    ) -> Result<()>;
    /// `dx (+)=` the gradient of `sum(daction * action) + sum(dlogp * logp)` with respect to `x`
    /// (eps held fixed, as in the reparameterisation trick).
    #[allow(clippy::too_many_arguments)]
    fn policy_bwd(
        &mut self,
        x: View,
        eps: View,
        action: View,
        daction: View,
        dlogp: View,
        dx: View,
        n: usize,
        a: usize,
        acc: bool,
    ) -> Result<()>;

    /// `out = min(q1, q2)` elementwise.
    fn min2_fwd(&mut self, q1: View, q2: View, out: View) -> Result<()>;
    /// The gradient goes to the smaller of the two (to `q1` on a tie, as `torch.min` does).
    fn min2_bwd(
        &mut self,
        q1: View,
        q2: View,
        dout: View,
        dq1: View,
        dq2: View,
        acc: bool,
    ) -> Result<()>;
    /// Soft TD target: `y = r + discount * not_done * (min(q1, q2) - exp(log_alpha) * logp)`.
    #[allow(clippy::too_many_arguments)]
    fn td_target(
        &mut self,
        r: View,
        not_done: View,
        q1: View,
        q2: View,
        logp: View,
        log_alpha: View,
        y: View,
        discount: f32,
    ) -> Result<()>;

    /// uint8 frames to f32 / 255 with per-sample crop or translate offsets (see `AugmentShape`).
    fn augment(
        &mut self,
        frames: View,
        idx: View,
        offsets: View,
        out: View,
        s: AugmentShape,
    ) -> Result<()>;
}
