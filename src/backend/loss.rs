//! Losses: each forward writes a scalar `loss[1]`, each backward the gradient of `scale * loss`.
use super::nn::check_f32_io;
use super::{check_len, View};
use crate::error::ensure;
use crate::Result;

/// F.normalize's eps: norms are clamped to at least this before dividing (both backends; the
/// shader gets it as `COSINE_EPS`).
pub const COSINE_EPS: f64 = 1e-12;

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
    /// Its gradient (see [`CosineBwd`]).
    fn cosine_bwd(&mut self, p: CosineBwd) -> Result<()>;

    /// CURL's bilinear InfoNCE (see [`InfoNceFwd`]).
    fn infonce_fwd(&mut self, p: InfoNceFwd) -> Result<()>;
    /// Its gradients, from the scratch the forward filled (see [`InfoNceBwd`]).
    fn infonce_bwd(&mut self, p: InfoNceBwd) -> Result<()>;
}

/// `cosine_bwd`: `dp (+)= d(scale * loss) / dp` of `cosine_fwd`'s loss, `p, t: [n, f]`.
#[derive(Clone, Copy, Debug)]
pub struct CosineBwd {
    pub p: View,
    pub t: View,
    pub scale: f32,
    pub dp: View,
    pub n: usize,
    pub f: usize,
    pub acc: bool,
}

/// `infonce_fwd`: `logits_ij = q_i^T w k_j`, minus the row max, cross-entropy with the diagonal
/// as labels, averaged over rows, into `loss[1]`. `q, k: [n, f]`, `w: [f, f]`; `k` carries no
/// gradient.
#[derive(Clone, Copy, Debug)]
pub struct InfoNceFwd {
    pub q: View,
    pub k: View,
    pub w: View,
    pub loss: View,
    pub scratch: InfoNceScratch,
    pub n: usize,
    pub f: usize,
}

/// `infonce_bwd`: `dq (+)=` and `dw (+)=` the gradients of `scale * loss`, from the scratch the
/// forward filled.
#[derive(Clone, Copy, Debug)]
pub struct InfoNceBwd {
    pub q: View,
    pub k: View,
    pub w: View,
    pub scratch: InfoNceScratch,
    pub scale: f32,
    pub dq: View,
    pub dw: View,
    pub n: usize,
    pub f: usize,
    pub acc: bool,
}

impl CosineBwd {
    pub fn check(&self) -> Result<()> {
        let (n, f) = (self.n, self.f);
        check_cosine("cosine_bwd", self.p, self.t, ("dp", self.dp), n * f, n, f)
    }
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

impl InfoNceFwd {
    pub fn check(&self) -> Result<()> {
        const OP: &str = "infonce_fwd";
        let (q, k, w, loss, s, n, f) = (
            self.q,
            self.k,
            self.w,
            self.loss,
            &self.scratch,
            self.n,
            self.f,
        );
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
}

impl InfoNceBwd {
    pub fn check(&self) -> Result<()> {
        const OP: &str = "infonce_bwd";
        let (q, k, w, s, dq, dw, n, f) = (
            self.q,
            self.k,
            self.w,
            &self.scratch,
            self.dq,
            self.dw,
            self.n,
            self.f,
        );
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
}
