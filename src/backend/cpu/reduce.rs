//! Reductions on the CPU.
use super::{store, CpuBackend, Scalar};
use crate::backend::{check_len, Axes, ReduceOps, View};
use crate::Result;

/// `out[b] (+)= scale * sum_{i, j} x[i, b, j]` over `x: [outer, mid, inner]`.
pub fn sum_axes<T: Scalar>(x: &[T], out: &mut [T], axes: Axes, scale: T, acc: bool) {
    let Axes { outer, mid, inner } = axes;
    if inner == 1 {
        // Column sums (bias gradients over a batch): row by row so the adds vectorize; each column
        // is still summed in row order from zero, as below.
        let mut s = vec![T::zero(); mid];
        for row in x.chunks(mid.max(1)).take(outer) {
            for (a, &v) in s.iter_mut().zip(row) {
                *a = *a + v;
            }
        }
        for (o, a) in out.iter_mut().zip(s) {
            store(o, scale * a, acc);
        }
        return;
    }
    for (b, o) in out.iter_mut().enumerate().take(mid) {
        let mut s = T::zero();
        for i in 0..outer {
            let base = (i * mid + b) * inner;
            s = s + x[base..base + inner].iter().copied().sum::<T>();
        }
        store(o, scale * s, acc);
    }
}

impl ReduceOps for CpuBackend {
    fn sum_axes(&mut self, x: View, out: View, axes: Axes, scale: f32, acc: bool) -> Result<()> {
        let Axes { outer, mid, inner } = axes;
        check_len("sum_axes", "x", x, outer * mid * inner)?;
        check_len("sum_axes", "out", out, mid)?;
        self.with_out(out, |me, o| {
            sum_axes(me.f(x)?, o, axes, scale, acc);
            Ok(())
        })
    }
}
