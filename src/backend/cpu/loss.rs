//! loss ops on the CPU.
use super::linear::matmul;
use super::{store, CpuBackend, Scalar};
use crate::backend::loss::{check_cosine, check_mse_bwd, check_mse_fwd};
use crate::backend::{CosineBwd, InfoNceBwd, InfoNceFwd, LossOps, MatmulShape, View};
use crate::Result;

pub use crate::backend::loss::COSINE_EPS;

pub fn mse_fwd<T: Scalar>(p: &[T], t: &[T]) -> T {
    let s: T = p.iter().zip(t).map(|(&a, &b)| (a - b) * (a - b)).sum();
    s / T::from_usize(p.len()).unwrap()
}

/// `dp (+)= scale * 2 (p - t) / len`.
pub fn mse_bwd<T: Scalar>(p: &[T], t: &[T], scale: T, dp: &mut [T], acc: bool) {
    let c = scale * T::lit(2.0) / T::from_usize(p.len()).unwrap();
    for ((d, &a), &b) in dp.iter_mut().zip(p).zip(t) {
        store(d, c * (a - b), acc);
    }
}

/// `(p.t, |p|, |t|)` of one row.
fn row_stats<T: Scalar>(p: &[T], t: &[T]) -> (T, T, T) {
    let dot = p.iter().zip(t).map(|(&a, &b)| a * b).sum::<T>();
    let pp = p.iter().map(|&a| a * a).sum::<T>();
    let tt = t.iter().map(|&b| b * b).sum::<T>();
    (dot, pp.sqrt(), tt.sqrt())
}

/// `mean_i 2 - 2 cos(p_i, t_i)` with F.normalize's clamped norms `max(|x|, 1e-12)`.
pub fn cosine_fwd<T: Scalar>(p: &[T], t: &[T], n: usize, f: usize) -> T {
    let eps = T::lit(COSINE_EPS);
    let two = T::lit(2.0);
    let s: T = (0..n)
        .map(|i| {
            let r = i * f..(i + 1) * f;
            let (dot, pn, tn) = row_stats(&p[r.clone()], &t[r]);
            two - two * dot / (pn.max(eps) * tn.max(eps))
        })
        .sum();
    s / T::from_usize(n).unwrap()
}

/// `d(scale * loss)/dp = -2 scale / n (t / (|p| |t|) - cos p / |p|^2)` per row; where the norm is
/// clamped at eps the clamp has no gradient and only the first term remains.
pub fn cosine_bwd<T: Scalar>(
    p: &[T],
    t: &[T],
    scale: T,
    dp: &mut [T],
    n: usize,
    f: usize,
    acc: bool,
) {
    let eps = T::lit(COSINE_EPS);
    let k = T::lit(-2.0) * scale / T::from_usize(n).unwrap();
    for i in 0..n {
        let r = i * f..(i + 1) * f;
        let (dot, pn, tn) = row_stats(&p[r.clone()], &t[r]);
        let (np, nt) = (pn.max(eps), tn.max(eps));
        let ct = k / (np * nt);
        let cp = if pn > eps {
            k * dot / (np * nt) / (np * np)
        } else {
            T::zero()
        };
        for j in i * f..(i + 1) * f {
            store(&mut dp[j], ct * t[j] - cp * p[j], acc);
        }
    }
}

/// Row softmax of `logits[n, n]` into `prob`, and the mean cross-entropy against the diagonal,
/// with the row max subtracted first.
pub fn softmax_xent<T: Scalar>(logits: &[T], prob: &mut [T], n: usize) -> T {
    let mut total = T::zero();
    for i in 0..n {
        let row = &logits[i * n..(i + 1) * n];
        let m = row.iter().fold(T::neg_infinity(), |a, &b| a.max(b));
        let z: T = row.iter().map(|&l| (l - m).exp()).sum();
        for (pv, &l) in prob[i * n..(i + 1) * n].iter_mut().zip(row) {
            *pv = (l - m).exp() / z;
        }
        total = total + z.ln() - (row[i] - m);
    }
    total / T::from_usize(n).unwrap()
}

/// The forward's products, kept for the backward.
pub struct InfoNceTmp<'a, T> {
    /// `k w^T`, `[n, f]`.
    pub kw: &'a mut [T],
    pub logits: &'a mut [T],
    /// Row-softmax of the logits, `[n, n]`.
    pub prob: &'a mut [T],
}

/// `k w^T`, the logits `q (k w^T)^T` and their row-softmax into `tmp`; returns the loss.
pub fn infonce_fwd<T: Scalar>(
    q: &[T],
    k: &[T],
    w: &[T],
    tmp: InfoNceTmp<T>,
    n: usize,
    f: usize,
) -> T {
    let s = |m, nn, k| MatmulShape {
        m,
        n: nn,
        k,
        trans_a: false,
        trans_b: true,
    };
    matmul(k, w, None, tmp.kw, s(n, f, f), false);
    matmul(q, tmp.kw, None, tmp.logits, s(n, n, f), false);
    softmax_xent(tmp.logits, tmp.prob, n)
}

/// What the InfoNCE backward reads: the inputs and the forward's `kw` and `prob`.
pub struct InfoNceSaved<'a, T> {
    pub q: &'a [T],
    pub k: &'a [T],
    pub kw: &'a [T],
    pub prob: &'a [T],
    pub n: usize,
    pub f: usize,
}

/// What it writes: the gradients and its temporaries.
pub struct InfoNceGrads<'a, T> {
    pub dq: &'a mut [T],
    pub dw: &'a mut [T],
    pub dlogits: &'a mut [T],
    pub dlk: &'a mut [T],
}

/// `dlogits = (prob - I) scale / n`, `dq (+)= dlogits kw`, `dlk = dlogits k`, `dw (+)= q^T dlk`.
pub fn infonce_bwd<T: Scalar>(x: InfoNceSaved<T>, scale: T, out: InfoNceGrads<T>, acc: bool) {
    let (n, f) = (x.n, x.f);
    let c = scale / T::from_usize(n).unwrap();
    for (e, (d, &pv)) in out.dlogits.iter_mut().zip(x.prob).enumerate() {
        let diag = if e / n == e % n { T::one() } else { T::zero() };
        *d = (pv - diag) * c;
    }
    let s = |m, nn, k, trans_a| MatmulShape {
        m,
        n: nn,
        k,
        trans_a,
        trans_b: false,
    };
    matmul(out.dlogits, x.kw, None, out.dq, s(n, f, n, false), acc);
    matmul(out.dlogits, x.k, None, out.dlk, s(n, f, n, false), false);
    matmul(x.q, out.dlk, None, out.dw, s(f, f, n, true), acc);
}

impl LossOps for CpuBackend {
    fn mse_fwd(&mut self, p: View, t: View, loss: View) -> Result<()> {
        check_mse_fwd(p, t, loss)?;
        self.with_out(loss, |me, o| {
            o[0] = mse_fwd(me.f(p)?, me.f(t)?);
            Ok(())
        })
    }

    fn mse_bwd(&mut self, p: View, t: View, scale: f32, dp: View, acc: bool) -> Result<()> {
        check_mse_bwd(p, t, dp)?;
        self.with_out(dp, |me, o| {
            mse_bwd(me.f(p)?, me.f(t)?, scale, o, acc);
            Ok(())
        })
    }

    fn cosine_fwd(&mut self, p: View, t: View, loss: View, n: usize, f: usize) -> Result<()> {
        check_cosine("cosine_fwd", p, t, ("loss", loss), 1, n, f)?;
        self.with_out(loss, |me, o| {
            o[0] = cosine_fwd(me.f(p)?, me.f(t)?, n, f);
            Ok(())
        })
    }

    fn cosine_bwd(&mut self, p: CosineBwd) -> Result<()> {
        p.check()?;
        self.with_out(p.dp, |me, o| {
            cosine_bwd(me.f(p.p)?, me.f(p.t)?, p.scale, o, p.n, p.f, p.acc);
            Ok(())
        })
    }

    fn infonce_fwd(&mut self, p: InfoNceFwd) -> Result<()> {
        p.check()?;
        let s = p.scratch;
        self.with_outs(
            [p.loss, s.kw, s.dlogits, s.prob],
            |me, [lo, kw, logits, prob]| {
                let tmp = InfoNceTmp { kw, logits, prob };
                lo[0] = infonce_fwd(me.f(p.q)?, me.f(p.k)?, me.f(p.w)?, tmp, p.n, p.f);
                Ok(())
            },
        )
    }

    fn infonce_bwd(&mut self, p: InfoNceBwd) -> Result<()> {
        p.check()?;
        let s = p.scratch;
        self.with_outs(
            [p.dq, p.dw, s.dlogits, s.dlk],
            |me, [dq, dw, dlogits, dlk]| {
                let saved = InfoNceSaved {
                    q: me.f(p.q)?,
                    k: me.f(p.k)?,
                    kw: me.f(s.kw)?,
                    prob: me.f(s.prob)?,
                    n: p.n,
                    f: p.f,
                };
                let grads = InfoNceGrads {
                    dq,
                    dw,
                    dlogits,
                    dlk,
                };
                infonce_bwd(saved, p.scale, grads, p.acc);
                Ok(())
            },
        )
    }
}
