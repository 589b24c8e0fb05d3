//! Activations, LayerNorm, and feature concatenation.
use super::{check_dtype, check_f32, check_io, check_len, DType, View};
use crate::Result;

/// PyTorch's LayerNorm default.
pub const LAYERNORM_EPS: f32 = 1e-5;

/// `layernorm_fwd`: per row of `x[n, f]`, `y = (x - mean) * rstd * gain + bias`, saving `mean[n]`
/// and `rstd[n]` (two-pass biased variance, as PyTorch; eps [`LAYERNORM_EPS`]). `I` / `O` are the
/// input and output tensors: views for the trait, slices for the CPU kernel.
#[derive(Clone, Copy, Debug)]
pub struct LayerNormFwd<I = View, O = View> {
    pub x: I,
    pub gain: I,
    pub bias: I,
    pub y: O,
    pub mean: O,
    pub rstd: O,
    pub n: usize,
    pub f: usize,
}

/// `layernorm_bwd`: `dx = ...` (overwritten), `dgain (+)= sum_rows(dy * xhat)`,
/// `dbias (+)= sum_rows(dy)` (`acc` adds to those two), from the forward's `mean` and `rstd`.
#[derive(Clone, Copy, Debug)]
pub struct LayerNormBwd<I = View, O = View> {
    pub x: I,
    pub gain: I,
    pub mean: I,
    pub rstd: I,
    pub dy: I,
    pub dx: O,
    pub dgain: O,
    pub dbias: O,
    pub n: usize,
    pub f: usize,
    pub acc: bool,
}

/// The shape of `concat` / `split`: `n` rows of `fa` then `fb` columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cols {
    pub n: usize,
    pub fa: usize,
    pub fb: usize,
}

impl Cols {
    /// One row of `len` columns, all in the first block (`copy` and `add`).
    pub fn whole(len: usize) -> Self {
        Self {
            n: 1,
            fa: len,
            fb: 0,
        }
    }
}

pub trait NnOps {
    /// `out[i, :] = src[idx[i], :]`, rows of `d` values; an index past `src` is an error.
    fn gather_rows(&mut self, src: View, idx: View, out: View, d: usize) -> Result<()>;

    fn relu_fwd(&mut self, x: View, y: View) -> Result<()>;
    /// `dx (+)= dy * (y > 0)`, from the forward output `y`.
    fn relu_bwd(&mut self, y: View, dy: View, dx: View, acc: bool) -> Result<()>;
    fn tanh_fwd(&mut self, x: View, y: View) -> Result<()>;
    /// `dx (+)= dy * (1 - y^2)`, from the forward output `y`.
    fn tanh_bwd(&mut self, y: View, dy: View, dx: View, acc: bool) -> Result<()>;

    /// LayerNorm over rows (see [`LayerNormFwd`]).
    fn layernorm_fwd(&mut self, p: LayerNormFwd) -> Result<()>;
    /// Its gradients (see [`LayerNormBwd`]).
    fn layernorm_bwd(&mut self, p: LayerNormBwd) -> Result<()>;

    /// `out[n, fa + fb] = [a[n, fa], b[n, fb]]`.
    fn concat(&mut self, a: View, b: View, out: View, c: Cols) -> Result<()>;
    /// The backward of `concat`: `da (+)= src[:, ..fa]`, `db (+)= src[:, fa..]`; either may be skipped.
    fn split(
        &mut self,
        src: View,
        a: Option<View>,
        b: Option<View>,
        c: Cols,
        acc: bool,
    ) -> Result<()>;

    /// `dst = src` (the same length, f32).
    fn copy(&mut self, src: View, dst: View) -> Result<()> {
        super::check_len("copy", "dst", dst, src.len)?;
        self.split(src, Some(dst), None, Cols::whole(src.len), false)
    }

    /// `dst += src` (the same length, f32).
    fn add(&mut self, src: View, dst: View) -> Result<()> {
        super::check_len("add", "dst", dst, src.len)?;
        self.split(src, Some(dst), None, Cols::whole(src.len), true)
    }
}

/// The buffer rules of every op in this family and `loss`: all tensors are f32, plus `check_io`.
pub(crate) fn check_f32_io(
    op: &'static str,
    ins: &[(&str, View)],
    outs: &[(&str, View)],
) -> Result<()> {
    check_f32(op, ins)?;
    check_f32(op, outs)?;
    check_io(op, ins, outs)
}

/// relu/tanh forward (`x -> y`) or backward (`y, dy -> dx`).
pub(crate) fn check_eltwise(
    op: &'static str,
    ins: &[(&str, View)],
    out: (&str, View),
) -> Result<()> {
    for &(name, v) in ins {
        check_len(op, name, v, out.1.len)?;
    }
    check_f32_io(op, ins, &[out])
}

impl LayerNormFwd {
    pub fn check(&self) -> Result<()> {
        const OP: &str = "layernorm_fwd";
        let (n, f) = (self.n, self.f);
        check_len(OP, "x", self.x, n * f)?;
        check_len(OP, "gain", self.gain, f)?;
        check_len(OP, "bias", self.bias, f)?;
        check_len(OP, "y", self.y, n * f)?;
        check_len(OP, "mean", self.mean, n)?;
        check_len(OP, "rstd", self.rstd, n)?;
        check_f32_io(
            OP,
            &[("x", self.x), ("gain", self.gain), ("bias", self.bias)],
            &[("y", self.y), ("mean", self.mean), ("rstd", self.rstd)],
        )
    }
}

impl LayerNormBwd {
    pub fn check(&self) -> Result<()> {
        const OP: &str = "layernorm_bwd";
        let (n, f) = (self.n, self.f);
        check_len(OP, "x", self.x, n * f)?;
        check_len(OP, "gain", self.gain, f)?;
        check_len(OP, "mean", self.mean, n)?;
        check_len(OP, "rstd", self.rstd, n)?;
        check_len(OP, "dy", self.dy, n * f)?;
        check_len(OP, "dx", self.dx, n * f)?;
        check_len(OP, "dgain", self.dgain, f)?;
        check_len(OP, "dbias", self.dbias, f)?;
        check_f32_io(
            OP,
            &[
                ("x", self.x),
                ("gain", self.gain),
                ("mean", self.mean),
                ("rstd", self.rstd),
                ("dy", self.dy),
            ],
            &[
                ("dx", self.dx),
                ("dgain", self.dgain),
                ("dbias", self.dbias),
            ],
        )
    }
}

pub(crate) fn check_concat(a: View, b: View, out: View, c: Cols) -> Result<()> {
    const OP: &str = "concat";
    let Cols { n, fa, fb } = c;
    check_len(OP, "a", a, n * fa)?;
    check_len(OP, "b", b, n * fb)?;
    check_len(OP, "out", out, n * (fa + fb))?;
    check_f32_io(OP, &[("a", a), ("b", b)], &[("out", out)])
}

pub(crate) fn check_split(src: View, a: Option<View>, b: Option<View>, c: Cols) -> Result<()> {
    const OP: &str = "split";
    let Cols { n, fa, fb } = c;
    check_len(OP, "src", src, n * (fa + fb))?;
    let mut outs = Vec::new();
    if let Some(a) = a {
        check_len(OP, "a", a, n * fa)?;
        outs.push(("a", a));
    }
    if let Some(b) = b {
        check_len(OP, "b", b, n * fb)?;
        outs.push(("b", b));
    }
    check_f32_io(OP, &[("src", src)], &outs)
}

pub(crate) fn check_gather_rows(src: View, idx: View, out: View, d: usize) -> Result<usize> {
    const OP: &str = "gather_rows";
    check_dtype(OP, "idx", idx, DType::U32)?;
    crate::error::ensure(OP, d > 0 && src.len.is_multiple_of(d), || {
        format!("src has {} values, not rows of {d}", src.len)
    })?;
    check_len(OP, "out", out, idx.len * d)?;
    check_f32_io(OP, &[("src", src)], &[("out", out)])?;
    Ok(src.len / d)
}
