//! matmul on the CPU: matrixmultiply's threaded GEMM with strides for the transposes.
use super::{CpuBackend, Scalar};
use crate::backend::linear::check_matmul;
use crate::backend::{LinearOps, MatmulShape, View};
use crate::Result;

/// `c[m, n] (+)= op(a) op(b) + bias`; see `MatmulShape`.
pub fn matmul<T: Scalar>(
    a: &[T],
    b: &[T],
    bias: Option<&[T]>,
    c: &mut [T],
    s: MatmulShape,
    acc: bool,
) {
    let MatmulShape { m, n, k, .. } = s;
    let (rsa, csa) = if s.trans_a { (1, m) } else { (k, 1) };
    let (rsb, csb) = if s.trans_b { (1, k) } else { (n, 1) };
    let beta = if acc { T::one() } else { T::zero() };
    if k == 0 {
        if !acc {
            c.fill(T::zero());
        }
    } else {
        // SAFETY: the lengths were checked against the shape; c is a separate slice.
        unsafe {
            T::gemm(
                m,
                k,
                n,
                T::one(),
                a.as_ptr(),
                rsa as isize,
                csa as isize,
                b.as_ptr(),
                rsb as isize,
                csb as isize,
                beta,
                c.as_mut_ptr(),
                n as isize,
                1,
            )
        }
    }
    if let Some(bias) = bias {
        for row in c.chunks_mut(n) {
            for (y, &b) in row.iter_mut().zip(bias) {
                *y = *y + b;
            }
        }
    }
}

impl LinearOps for CpuBackend {
    fn matmul(
        &mut self,
        a: View,
        b: View,
        bias: Option<View>,
        c: View,
        s: MatmulShape,
        acc: bool,
    ) -> Result<()> {
        check_matmul(a, b, bias, c, s)?;
        self.with_out(c, |me, out| {
            let bias = bias.map(|v| me.f(v)).transpose()?;
            matmul(me.f(a)?, me.f(b)?, bias, out, s, acc);
            Ok(())
        })
    }
}
