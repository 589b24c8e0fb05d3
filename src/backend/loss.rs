//! Losses: each forward writes a scalar `loss[1]`, each backward the gradient of `scale * loss`.
use super::View;
use crate::Result;

/// Scratch the InfoNCE op keeps between forward and backward.
#[derive(Clone, Copy, Debug)]
pub struct InfoNceScratch {
    /// `k w^T`, `[n, f]`.
    pub kw: View,
    /// Row-softmax of the logits, `[n, n]`.
    pub prob: View,
}

pub trait LossOps {
    /// `loss = mean_i (p_i - t_i)^2` over all elements.
    fn mse_fwd(&mut self, p: View, t: View, loss: View) -> Result<()>;
    /// `dp (+)= scale * 2 (p - t) / len`.
    fn mse_bwd(&mut self, p: View, t: View, scale: f32, dp: View, acc: bool) -> Result<()>;

    /// `loss = mean over rows of 2 - 2 cos(p_i, t_i)`, `p, t: [n, f]`; `t` is a stop-gradient target.
    fn cosine_fwd(&mut self, p: View, t: View, loss: View, n: usize, f: usize) -> Result<()>;
    #[allow(clippy::too_many_arguments)]
    fn cosine_bwd(
        &mut self,
        p: View,
        t: View,
        scale: f32,
        dp: View,
        n: usize,
        f: usize,
        acc: bool,
    ) -> Result<()>;

    /// CURL's bilinear InfoNCE: `logits_ij = q_i^T w k_j`, minus the row max, cross-entropy with the
    /// diagonal as labels, averaged over rows. `q, k: [n, f]`, `w: [f, f]`; `k` carries no gradient.
    #[allow(clippy::too_many_arguments)]
    fn infonce_fwd(
        &mut self,
        q: View,
        k: View,
        w: View,
        loss: View,
        scratch: InfoNceScratch,
        n: usize,
        f: usize,
    ) -> Result<()>;
    /// `dq (+)= ...`, `dw (+)= ...`, from the scratch the forward filled.
    #[allow(clippy::too_many_arguments)]
    fn infonce_bwd(
        &mut self,
        q: View,
        k: View,
        w: View,
        scratch: InfoNceScratch,
        scale: f32,
        dq: View,
        dw: View,
        n: usize,
        f: usize,
        acc: bool,
    ) -> Result<()>;
}
