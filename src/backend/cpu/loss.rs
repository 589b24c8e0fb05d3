//! loss ops on the CPU.
use super::linear::matmul;
use super::{store, CpuBackend, Scalar};
use crate::backend::loss::{
    check_cosine, check_infonce_bwd, check_infonce_fwd, check_mse_bwd, check_mse_fwd,
};
use crate::backend::{InfoNceScratch, LossOps, MatmulShape, View};
use crate::Result;

/// F.normalize's eps: norms are clamped to at least this before dividing.
pub const COSINE_EPS: f64 = 1e-12;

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
#[allow(clippy::too_many_arguments)]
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

/// `kw = k w^T`, `logits = q kw^T`, then `softmax_xent`; returns the loss.
#[allow(clippy::too_many_arguments)]
pub fn infonce_fwd<T: Scalar>(
    q: &[T],
    k: &[T],
    w: &[T],
    kw: &mut [T],
    logits: &mut [T],
    prob: &mut [T],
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
    matmul(k, w, None, kw, s(n, f, f), false);
    matmul(q, kw, None, logits, s(n, n, f), false);
    softmax_xent(logits, prob, n)
}

/// `dlogits = (prob - I) scale / n`, `dq (+)= dlogits kw`, `dlk = dlogits k`, `dw (+)= q^T dlk`.
#[allow(clippy::too_many_arguments)]
pub fn infonce_bwd<T: Scalar>(
    q: &[T],
    k: &[T],
    kw: &[T],
    prob: &[T],
    scale: T,
    dq: &mut [T],
    dw: &mut [T],
    dlogits: &mut [T],
    dlk: &mut [T],
    n: usize,
    f: usize,
    acc: bool,
) {
    let c = scale / T::from_usize(n).unwrap();
    for (e, (d, &pv)) in dlogits.iter_mut().zip(prob).enumerate() {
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
    matmul(dlogits, kw, None, dq, s(n, f, n, false), acc);
    matmul(dlogits, k, None, dlk, s(n, f, n, false), false);
    matmul(q, dlk, None, dw, s(f, f, n, true), acc);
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

    fn cosine_bwd(
        &mut self,
        p: View,
        t: View,
        scale: f32,
        dp: View,
        n: usize,
        f: usize,
        acc: bool,
    ) -> Result<()> {
        check_cosine("cosine_bwd", p, t, ("dp", dp), n * f, n, f)?;
        self.with_out(dp, |me, o| {
            cosine_bwd(me.f(p)?, me.f(t)?, scale, o, n, f, acc);
            Ok(())
        })
    }

    fn infonce_fwd(
        &mut self,
        q: View,
        k: View,
        w: View,
        loss: View,
        s: InfoNceScratch,
        n: usize,
        f: usize,
    ) -> Result<()> {
        check_infonce_fwd(q, k, w, loss, &s, n, f)?;
        self.with_outs([loss, s.kw, s.dlogits, s.prob], |me, [lo, kw, lg, pr]| {
            lo[0] = infonce_fwd(me.f(q)?, me.f(k)?, me.f(w)?, kw, lg, pr, n, f);
            Ok(())
        })
    }

    fn infonce_bwd(
        &mut self,
        q: View,
        k: View,
        w: View,
        s: InfoNceScratch,
        scale: f32,
        dq: View,
        dw: View,
        n: usize,
        f: usize,
        acc: bool,
    ) -> Result<()> {
        check_infonce_bwd(q, k, w, &s, dq, dw, n, f)?;
        self.with_outs([dq, dw, s.dlogits, s.dlk], |me, [dqo, dwo, dl, dlk]| {
            infonce_bwd(
                me.f(q)?,
                me.f(k)?,
                me.f(s.kw)?,
                me.f(s.prob)?,
                scale,
                dqo,
                dwo,
                dl,
                dlk,
                n,
                f,
                acc,
            );
            Ok(())
        })
    }
}
