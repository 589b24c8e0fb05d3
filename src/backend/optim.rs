//! Adam and EMA over flat parameter buffers, one dispatch each, per-range hyperparameter.
use super::View;
use crate::Result;

/// Most ranges one Adam or EMA dispatch takes (they travel in the op's uniform block).
pub const MAX_RANGES: usize = 16;

/// Elements `off..off + len` of a flat buffer, with its learning rate (Adam) or tau (EMA).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    pub off: usize,
    pub len: usize,
    pub value: f32,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// 1-based step count, for the bias correction.
    pub step: u32,
}

pub trait OptimOps {
    /// PyTorch's Adam (no weight decay) on the given ranges of `params`:
    /// `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
    /// `p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
    fn adam(
        &mut self,
        params: View,
        grads: View,
        m: View,
        v: View,
        ranges: &[Range],
        p: AdamParams,
    ) -> Result<()>;
    /// `target = tau * online + (1 - tau) * target` on each range (offsets into both views).
    fn ema(&mut self, online: View, target: View, ranges: &[Range]) -> Result<()>;
}
