//! `LayerNorm` over the last dimension, with its affine parameters.
use super::*;

/// Per-row LayerNorm over `f` features, with gain and bias.
pub struct LayerNorm {
    pub gain: Param,
    pub bias: Param,
    pub f: usize,
    pub(super) n_max: usize,
    pub(super) y: View,
    pub(super) mean: View,
    pub(super) rstd: View,
    pub(super) dx: View,
    pub(super) x: Option<View>,
    pub(super) n: usize,
}

impl LayerNorm {
    /// `name.gain` (one) and `name.bias` (zero).
    pub fn register(spec: &mut ParamSpec, name: &str, f: usize) -> Result<()> {
        spec.add(&format!("{name}.gain"), &[f], Kind::Gain, Init::Const(1.0))?;
        spec.add(&format!("{name}.bias"), &[f], Kind::Bias, Init::Const(0.0))
    }

    pub fn new<B: Ops + ?Sized>(
        b: &mut B,
        set: &ParamSet,
        name: &str,
        f: usize,
        n_max: usize,
    ) -> Result<Self> {
        // The forward's three outputs in one buffer: one dispatch writes them all on the GPU.
        let out = alloc(b, n_max * (f + 2))?;
        Ok(Self {
            gain: set.get(&format!("{name}.gain"), &[f])?,
            bias: set.get(&format!("{name}.bias"), &[f])?,
            f,
            n_max,
            y: out.slice(0, n_max * f),
            mean: out.slice(n_max * f, n_max),
            rstd: out.slice(n_max * (f + 1), n_max),
            dx: alloc(b, n_max * f)?,
            x: None,
            n: 0,
        })
    }

    pub fn forward<B: Ops + ?Sized>(&mut self, b: &mut B, x: View, n: usize) -> Result<View> {
        check_batch("LayerNorm::forward", n, self.n_max)?;
        let y = self.y.slice(0, n * self.f);
        b.layernorm_fwd(LayerNormFwd {
            x,
            gain: self.gain.value,
            bias: self.bias.value,
            y,
            mean: self.mean.slice(0, n),
            rstd: self.rstd.slice(0, n),
            n,
            f: self.f,
        })?;
        self.x = Some(x);
        self.n = n;
        Ok(y)
    }

    /// The last forward's output buffer, first `n` rows.
    pub fn output(&self, n: usize) -> View {
        self.y.slice(0, n * self.f)
    }

    /// Gain and bias gradients (`acc` adds) and the input gradient (overwritten).
    pub fn backward<B: Ops + ?Sized>(&mut self, b: &mut B, dy: View, acc: bool) -> Result<View> {
        let x = saved("LayerNorm::backward", self.x)?;
        let n = self.n;
        let dx = self.dx.slice(0, n * self.f);
        b.layernorm_bwd(LayerNormBwd {
            x,
            gain: self.gain.value,
            mean: self.mean.slice(0, n),
            rstd: self.rstd.slice(0, n),
            dy,
            dx,
            dgain: self.gain.grad,
            dbias: self.bias.grad,
            n,
            f: self.f,
            acc,
        })?;
        Ok(dx)
    }
}
