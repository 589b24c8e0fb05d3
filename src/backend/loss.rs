//! Losses: each forward writes a scalar `loss[1]`, each backward the gradient of `scale * loss`.
use super::nn::check_f32_io;
use super::{check_len, View};
use crate::error::ensure;
use crate::Result;

/// Scratch the InfoNCE op keeps between forward and backward.
///
/// `dlogits` and `dlk` are written and then read back by later dispatches of the same op, so each
/// must live in a buffer that no other tensor of the call uses; `kw` and `prob` may share one.
#[derive(Clone, Copy, Debug)]
pub struct InfoNceScratch {
    /// `k w^T`, `[n, f]`.
    pub kw: View,
    /// Row-softmax of the logits, `[n, n]`.
    pub prob: View,
    /// `[n, n]`: the logits during the forward, `d(scale * loss) / dlogits` after the backward
    /// (a temporary, so no call allocates).
    pub dlogits: View,
    /// `dlogits k`, `[n, f]`: the backward's temporary for `dw = q^T (dlogits k)`.
    pub dlk: View,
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

pub(crate) fn check_mse_fwd(p: View, t: View, loss: View) -> Result<()> {
    const OP: &str = "mse_fwd";
    check_len(OP, "t", t, p.len)?;
    check_len(OP, "loss", loss, 1)?;
    check_f32_io(OP, &[("p", p), ("t", t)], &[("loss", loss)])
}

pub(crate) fn check_mse_bwd(p: View, t: View, dp: View) -> Result<()> {
    const OP: &str = "mse_bwd";
    check_len(OP, "t", t, p.len)?;
    check_len(OP, "dp", dp, p.len)?;
    check_f32_io(OP, &[("p", p), ("t", t)], &[("dp", dp)])
}

pub(crate) fn check_cosine(
    op: &'static str,
    p: View,
    t: View,
    out: (&str, View),
    out_len: usize,
    n: usize,
    f: usize,
) -> Result<()> {
    check_len(op, "p", p, n * f)?;
    check_len(op, "t", t, n * f)?;
    check_len(op, out.0, out.1, out_len)?;
    check_f32_io(op, &[("p", p), ("t", t)], &[out])
}

fn check_scratch(op: &'static str, s: &InfoNceScratch, n: usize, f: usize) -> Result<()> {
    check_len(op, "scratch.kw", s.kw, n * f)?;
    check_len(op, "scratch.prob", s.prob, n * n)?;
    check_len(op, "scratch.dlogits", s.dlogits, n * n)?;
    check_len(op, "scratch.dlk", s.dlk, n * f)
}

/// `name` is read back after the op writes it, so no other tensor of the call may share its buffer.
fn check_own_buffer(op: &'static str, name: &str, v: View, others: &[(&str, View)]) -> Result<()> {
    for &(o, ov) in others {
        ensure(op, v.buf != ov.buf, || {
            format!("{name} shares a buffer with {o}; it needs one of its own")
        })?;
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn check_infonce_fwd(
    q: View,
    k: View,
    w: View,
    loss: View,
    s: &InfoNceScratch,
    n: usize,
    f: usize,
) -> Result<()> {
    const OP: &str = "infonce_fwd";
    check_len(OP, "q", q, n * f)?;
    check_len(OP, "k", k, n * f)?;
    check_len(OP, "w", w, f * f)?;
    check_len(OP, "loss", loss, 1)?;
    check_scratch(OP, s, n, f)?;
    check_f32_io(
        OP,
        &[("q", q), ("k", k), ("w", w)],
        &[
            ("loss", loss),
            ("scratch.kw", s.kw),
            ("scratch.prob", s.prob),
            ("scratch.dlogits", s.dlogits),
        ],
    )?;
    check_own_buffer(
        OP,
        "scratch.dlogits",
        s.dlogits,
        &[
            ("loss", loss),
            ("scratch.kw", s.kw),
            ("scratch.prob", s.prob),
        ],
    )
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn check_infonce_bwd(
    q: View,
    k: View,
    w: View,
    s: &InfoNceScratch,
    dq: View,
    dw: View,
    n: usize,
    f: usize,
) -> Result<()> {
    const OP: &str = "infonce_bwd";
    check_len(OP, "q", q, n * f)?;
    check_len(OP, "k", k, n * f)?;
    check_len(OP, "w", w, f * f)?;
    check_len(OP, "dq", dq, n * f)?;
    check_len(OP, "dw", dw, f * f)?;
    check_scratch(OP, s, n, f)?;
    check_f32_io(
        OP,
        &[
            ("q", q),
            ("k", k),
            ("w", w),
            ("scratch.kw", s.kw),
            ("scratch.prob", s.prob),
        ],
        &[
            ("dq", dq),
            ("dw", dw),
            ("scratch.dlogits", s.dlogits),
            ("scratch.dlk", s.dlk),
        ],
    )?;
    check_own_buffer(
        OP,
        "scratch.dlogits",
        s.dlogits,
        &[("dq", dq), ("dw", dw), ("scratch.dlk", s.dlk)],
    )?;
    check_own_buffer(OP, "scratch.dlk", s.dlk, &[("dq", dq), ("dw", dw)])
}
