//! Activations, LayerNorm, and feature concatenation.
use super::View;
use crate::Result;

/// PyTorch's LayerNorm default.
pub const LAYERNORM_EPS: f32 = 1e-5;

pub trait NnOps {
    fn relu_fwd(&mut self, x: View, y: View) -> Result<()>;
    /// `dx (+)= dy * (y > 0)`, from the forward output `y`.
    fn relu_bwd(&mut self, y: View, dy: View, dx: View, acc: bool) -> Result<()>;
    fn tanh_fwd(&mut self, x: View, y: View) -> Result<()>;
    /// `dx (+)= dy * (1 - y^2)`, from the forward output `y`.
    fn tanh_bwd(&mut self, y: View, dy: View, dx: View, acc: bool) -> Result<()>;

    /// Per row of `x[n, f]`: `y = (x - mean) * rstd * gain + bias`; saves `mean[n]` and `rstd[n]`.
    #[allow(clippy::too_many_arguments)]
    fn layernorm_fwd(
        &mut self,
        x: View,
        gain: View,
        bias: View,
        y: View,
        mean: View,
        rstd: View,
        n: usize,
        f: usize,
    ) -> Result<()>;
    /// `dx (+)= ...`, `dgain (+)= sum_rows(dy * xhat)`, `dbias (+)= sum_rows(dy)`.
    #[allow(clippy::too_many_arguments)]
    fn layernorm_bwd(
        &mut self,
        x: View,
        gain: View,
        mean: View,
        rstd: View,
        dy: View,
        dx: View,
        dgain: View,
        dbias: View,
        n: usize,
        f: usize,
        acc: bool,
    ) -> Result<()>;

    /// `out[n, fa + fb] = [a[n, fa], b[n, fb]]`.
    #[allow(clippy::too_many_arguments)]
    fn concat(&mut self, a: View, b: View, out: View, n: usize, fa: usize, fb: usize)
        -> Result<()>;
    /// The backward of `concat`: `da (+)= src[:, ..fa]`, `db (+)= src[:, fa..]`; either may be skipped.
    #[allow(clippy::too_many_arguments)]
    fn split(
        &mut self,
        src: View,
        a: Option<View>,
        b: Option<View>,
        n: usize,
        fa: usize,
        fb: usize,
        acc: bool,
    ) -> Result<()>;
}
