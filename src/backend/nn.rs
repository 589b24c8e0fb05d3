//! Activations, LayerNorm, and feature concatenation.
use super::{check_dtype, check_f32, check_io, check_len, DType, View};
use crate::Result;

/// PyTorch's LayerNorm default.
pub const LAYERNORM_EPS: f32 = 1e-5;

pub trait NnOps {
    /// `out[i, :] = src[idx[i], :]`, rows of `d` values; an index past `src` is an error.
    fn gather_rows(&mut self, src: View, idx: View, out: View, d: usize) -> Result<()>;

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

    /// `dst = src` (the same length, f32).
    fn copy(&mut self, src: View, dst: View) -> Result<()> {
        super::check_len("copy", "dst", dst, src.len)?;
        self.split(src, Some(dst), None, 1, src.len, 0, false)
    }

    /// `dst += src` (the same length, f32).
    fn add(&mut self, src: View, dst: View) -> Result<()> {
        super::check_len("add", "dst", dst, src.len)?;
        self.split(src, Some(dst), None, 1, src.len, 0, true)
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

#[allow(clippy::too_many_arguments)]
pub(crate) fn check_layernorm_fwd(
    x: View,
    gain: View,
    bias: View,
    y: View,
    mean: View,
    rstd: View,
    n: usize,
    f: usize,
) -> Result<()> {
    const OP: &str = "layernorm_fwd";
    check_len(OP, "x", x, n * f)?;
    check_len(OP, "gain", gain, f)?;
    check_len(OP, "bias", bias, f)?;
    check_len(OP, "y", y, n * f)?;
    check_len(OP, "mean", mean, n)?;
    check_len(OP, "rstd", rstd, n)?;
    check_f32_io(
        OP,
        &[("x", x), ("gain", gain), ("bias", bias)],
        &[("y", y), ("mean", mean), ("rstd", rstd)],
    )
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn check_layernorm_bwd(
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
) -> Result<()> {
    const OP: &str = "layernorm_bwd";
    check_len(OP, "x", x, n * f)?;
    check_len(OP, "gain", gain, f)?;
    check_len(OP, "mean", mean, n)?;
    check_len(OP, "rstd", rstd, n)?;
    check_len(OP, "dy", dy, n * f)?;
    check_len(OP, "dx", dx, n * f)?;
    check_len(OP, "dgain", dgain, f)?;
    check_len(OP, "dbias", dbias, f)?;
    check_f32_io(
        OP,
        &[
            ("x", x),
            ("gain", gain),
            ("mean", mean),
            ("rstd", rstd),
            ("dy", dy),
        ],
        &[("dx", dx), ("dgain", dgain), ("dbias", dbias)],
    )
}

pub(crate) fn check_concat(
    a: View,
    b: View,
    out: View,
    n: usize,
    fa: usize,
    fb: usize,
) -> Result<()> {
    const OP: &str = "concat";
    check_len(OP, "a", a, n * fa)?;
    check_len(OP, "b", b, n * fb)?;
    check_len(OP, "out", out, n * (fa + fb))?;
    check_f32_io(OP, &[("a", a), ("b", b)], &[("out", out)])
}

pub(crate) fn check_split(
    src: View,
    a: Option<View>,
    b: Option<View>,
    n: usize,
    fa: usize,
    fb: usize,
) -> Result<()> {
    const OP: &str = "split";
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
