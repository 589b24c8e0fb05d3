//! Adam and EMA over flat parameter buffers, one dispatch each, per-range hyperparameter.
use super::{check_dtype, DType, View};
use crate::error::ensure;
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
}

/// The tensors an Adam step reads and writes: `params`, `m` and `v` are updated, `grads` read.
#[derive(Clone, Copy, Debug)]
pub struct AdamViews {
    pub params: View,
    pub grads: View,
    pub m: View,
    pub v: View,
}

/// Both ops take at most `MAX_RANGES` ranges, each inside every view and none overlapping another
/// (an error otherwise); elements outside every range are left as they are.
pub trait OptimOps {
    /// PyTorch's Adam (no weight decay) on the given ranges of `params`:
    /// `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
    /// `p -= (lr bias[0]) * m / (sqrt(v) / bias[1] + eps)`, where `bias` is f32
    /// `[1 / (1 - b1^t), sqrt(1 - b2^t)]` for step `t` (`AdamParams::bias`) in device memory, so
    /// the dispatch's parameters stay the same from step to step and only those 8 bytes go up.
    fn adam(&mut self, t: AdamViews, ranges: &[Range], p: AdamParams, bias: View) -> Result<()>;
    /// `target = tau * online + (1 - tau) * target` on each range (offsets into both views).
    fn ema(&mut self, online: View, target: View, ranges: &[Range]) -> Result<()>;
}

/// At most `MAX_RANGES` ranges, each inside every view, none overlapping another (the GPU updates
/// them in parallel). Returns the total element count.
pub(crate) fn check_ranges(
    op: &'static str,
    ranges: &[Range],
    views: &[(&str, View)],
) -> Result<usize> {
    ensure(op, ranges.len() <= MAX_RANGES, || {
        format!("{} ranges, at most {MAX_RANGES}", ranges.len())
    })?;
    for (k, r) in ranges.iter().enumerate() {
        let end = r.off.checked_add(r.len);
        for (name, v) in views {
            ensure(op, end.is_some_and(|e| e <= v.len), || {
                format!(
                    "range {k} ({}..{}+{}) passes the end of {name} ({} elements)",
                    r.off, r.off, r.len, v.len
                )
            })?;
        }
    }
    let mut sorted: Vec<&Range> = ranges.iter().filter(|r| r.len > 0).collect();
    sorted.sort_by_key(|r| r.off);
    for w in sorted.windows(2) {
        ensure(op, w[0].off + w[0].len <= w[1].off, || {
            format!(
                "ranges at {} (+{}) and {} overlap",
                w[0].off, w[0].len, w[1].off
            )
        })?;
    }
    Ok(ranges.iter().map(|r| r.len).sum())
}

fn check_distinct(op: &'static str, views: &[(&str, View)]) -> Result<()> {
    for (k, (an, a)) in views.iter().enumerate() {
        check_dtype(op, an, *a, DType::F32)?;
        for (bn, b) in &views[k + 1..] {
            ensure(op, a.buf != b.buf, || {
                format!("{an} and {bn} share a buffer")
            })?;
        }
    }
    Ok(())
}

pub(crate) fn check_adam(
    params: View,
    grads: View,
    m: View,
    v: View,
    ranges: &[Range],
    bias: View,
) -> Result<usize> {
    let op = "adam";
    let views = [("params", params), ("grads", grads), ("m", m), ("v", v)];
    check_distinct(
        op,
        &[
            ("params", params),
            ("grads", grads),
            ("m", m),
            ("v", v),
            ("bias", bias),
        ],
    )?;
    super::check_len(op, "bias", bias, 2)?;
    check_ranges(op, ranges, &views)
}

pub(crate) fn check_ema(online: View, target: View, ranges: &[Range]) -> Result<usize> {
    let op = "ema";
    let views = [("online", online), ("target", target)];
    check_distinct(op, &views)?;
    check_ranges(op, ranges, &views)
}

impl AdamParams {
    /// `adam`'s `bias` for 1-based step `t`: `[1 / (1 - b1^t), sqrt(1 - b2^t)]`, in f64 as Python
    /// computes PyTorch's scalars, then rounded.
    pub fn bias(&self, t: u32) -> [f32; 2] {
        assert!(t >= 1, "Adam steps are 1-based");
        let t = t as f64;
        [
            (1.0 / (1.0 - (self.beta1 as f64).powf(t))) as f32,
            (1.0 - (self.beta2 as f64).powf(t)).sqrt() as f32,
        ]
    }
}
