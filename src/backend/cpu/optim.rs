//! Adam and EMA on the CPU.
use super::{CpuBackend, Scalar};
use crate::backend::optim::{check_adam, check_ema};
use crate::backend::{AdamParams, AdamViews, OptimOps, Range, View};
use crate::Result;

/// One Adam step on each range (PyTorch's formula, see `OptimOps::adam`); elements outside every
/// range are not touched.
pub fn adam<T: Scalar>(
    params: &mut [T],
    grads: &[T],
    m: &mut [T],
    v: &mut [T],
    ranges: &[Range],
    p: AdamParams,
    bias: [T; 2],
) {
    let (b1, b2, eps) = (
        T::lit(p.beta1 as f64),
        T::lit(p.beta2 as f64),
        T::lit(p.eps as f64),
    );
    let [bc1_inv, bc2_sqrt] = bias;
    for r in ranges {
        let step_size = T::lit(r.value as f64) * bc1_inv;
        for e in r.off..r.off + r.len {
            let g = grads[e];
            let mi = b1 * m[e] + (T::one() - b1) * g;
            let vi = b2 * v[e] + (T::one() - b2) * g * g;
            m[e] = mi;
            v[e] = vi;
            params[e] = params[e] - step_size * mi / (vi.sqrt() / bc2_sqrt + eps);
        }
    }
}

/// `target = tau * online + (1 - tau) * target` on each range, tau being the range's value.
pub fn ema<T: Scalar>(online: &[T], target: &mut [T], ranges: &[Range]) {
    for r in ranges {
        let tau = T::lit(r.value as f64);
        for e in r.off..r.off + r.len {
            target[e] = tau * online[e] + (T::one() - tau) * target[e];
        }
    }
}

impl OptimOps for CpuBackend {
    fn adam(&mut self, t: AdamViews, ranges: &[Range], p: AdamParams, bias: View) -> Result<()> {
        let AdamViews {
            params,
            grads,
            m,
            v,
        } = t;
        check_adam(params, grads, m, v, ranges, bias)?;
        let bias = [self.f(bias)?[0], self.f(bias)?[1]];
        self.with_outs([params, m, v], |me, [pd, md, vd]| {
            adam(pd, me.f(grads)?, md, vd, ranges, p, bias);
            Ok(())
        })
    }

    fn ema(&mut self, online: View, target: View, ranges: &[Range]) -> Result<()> {
        check_ema(online, target, ranges)?;
        self.with_out(target, |me, t| {
            ema(me.f(online)?, t, ranges);
            Ok(())
        })
    }
}
