//! matmul on the CPU: serial GEMMs (strides for the transposes) on a fixed number of blocks.
use super::nn::{relu, relu_grad};
use super::{CpuBackend, Scalar, Strided};
use crate::backend::{Epilogue, LinearOps, Matmul, MatmulShape, ReduceOps};
use crate::Result;
use rayon::prelude::*;

/// Below this many flops a product stays on one core: a thread costs tens of microseconds and each
/// block repacks an operand (state SAC's 256^3 products ran 20% faster unsplit on one core).
const PAR_FLOPS: f64 = 4e7;
/// Larger products are cut into at most this many blocks (the pool's threads take them as they
/// come), by shape and never by core count, so a result has the same bits on any number of cores.
const PARTS: usize = 8;
/// Each block along c's longer side packs the whole other operand again: blocks keep at least
/// this many rows (or columns) so that the packing stays small beside the block's products.
const MIN_SIDE: usize = 64;

/// `c`'s base pointer, shared with the pool's threads that each write a disjoint block of it.
#[derive(Clone, Copy)]
struct Out<T>(*mut T);
// SAFETY: only ever used for disjoint blocks while the owning `&mut` is borrowed.
unsafe impl<T> Send for Out<T> {}
unsafe impl<T> Sync for Out<T> {}

impl<T> Out<T> {
    /// # Safety
    /// `off` must lie inside the buffer.
    unsafe fn at(self, off: usize) -> Self {
        Out(self.0.add(off))
    }
}

/// `[0, len)` cut into `parts` ranges, multiples of 16 long (the kernels' tile) but the last.
fn cuts(len: usize, parts: usize) -> Vec<(usize, usize)> {
    let per = len.div_ceil(parts).next_multiple_of(16);
    (0..len)
        .step_by(per)
        .map(|s| (s, (s + per).min(len)))
        .collect()
}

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
    if s.trans_b && !s.trans_a && k >= 256 && 4 * m <= n {
        return matmul_nt_small_a(a, b, bias, c, s, acc);
    }
    let (rsa, csa) = if s.trans_a { (1, m) } else { (k, 1) };
    let (rsb, csb) = if s.trans_b { (1, k) } else { (n, 1) };
    let beta = if acc { T::one() } else { T::zero() };
    // c's block rows i, columns j, from the products over depth range kr, with row stride rsc.
    let block =
        |(i0, i1): (usize, usize), (j0, j1): (usize, usize), (k0, k1), c: Out<T>, rsc, beta| {
            // SAFETY: the lengths were checked against the shape, the ranges lie inside it, and
            // every caller gives each block its own part of c (or a buffer of its own).
            unsafe {
                let a = Strided {
                    ptr: a.as_ptr().add(i0 * rsa + k0 * csa),
                    rs: rsa as isize,
                    cs: csa as isize,
                };
                let b = Strided {
                    ptr: b.as_ptr().add(k0 * rsb + j0 * csb),
                    rs: rsb as isize,
                    cs: csb as isize,
                };
                let c = Strided {
                    ptr: c.0,
                    rs: rsc as isize,
                    cs: 1,
                };
                T::gemm((i1 - i0, k1 - k0, j1 - j0), T::one(), a, b, beta, c)
            }
        };
    if k == 0 {
        if !acc {
            c.fill(T::zero());
        }
    } else if s.flops() < PAR_FLOPS {
        block((0, m), (0, n), (0, k), Out(c.as_mut_ptr()), n, beta);
    } else if k >= 4 * m.max(n) {
        // Deep and small (the encoder's fc): each block is a range of depth into a buffer of its
        // own, summed into c in range order.
        let ks = cuts(k, PARTS);
        let mut parts = vec![T::zero(); (ks.len() - 1) * m * n];
        let outs: Vec<_> = std::iter::once(Out(c.as_mut_ptr()))
            .chain(parts.chunks_mut(m * n).map(|p| Out(p.as_mut_ptr())))
            .collect();
        ks.par_iter()
            .zip(&outs)
            .enumerate()
            .for_each(|(i, (&kr, &o))| {
                block(
                    (0, m),
                    (0, n),
                    kr,
                    o,
                    n,
                    if i == 0 { beta } else { T::zero() },
                )
            });
        for p in parts.chunks(m * n) {
            for (y, &v) in c.iter_mut().zip(p) {
                *y = *y + v;
            }
        }
    } else {
        // Each block is a range of c's longer side, so the other operand is read only once.
        let out = Out(c.as_mut_ptr());
        let parts = (m.max(n) / MIN_SIDE).clamp(1, PARTS);
        let blocks: Vec<_> = if m >= n {
            cuts(m, parts).into_iter().map(|r| (r, (0, n))).collect()
        } else {
            cuts(n, parts).into_iter().map(|r| ((0, m), r)).collect()
        };
        blocks.par_iter().for_each(|&(ir, jr)| {
            // SAFETY: the block's corner lies inside c.
            let c = unsafe { out.at(ir.0 * n + jr.0) };
            block(ir, jr, (0, k), c, n, beta)
        });
    }
    if let Some(bias) = bias {
        for row in c.chunks_mut(n) {
            for (y, &b) in row.iter_mut().zip(bias) {
                *y = *y + b;
            }
        }
    }
}

/// `c = a b^T` with `a` much smaller than `b` and deep (a hidden layer's forward). The GEMM packs a
/// row-major left operand several times slower than a column-major one, and both a and b are
/// row-major here; so a is transposed (cheap) and `c^T = b at` computed into a scratch.
fn matmul_nt_small_a<T: Scalar>(
    a: &[T],
    b: &[T],
    bias: Option<&[T]>,
    c: &mut [T],
    s: MatmulShape,
    acc: bool,
) {
    let MatmulShape { m, n, k, .. } = s;
    let mut at = vec![T::zero(); k * m];
    for (i, row) in a.chunks(k).enumerate() {
        for (j, &v) in row.iter().enumerate() {
            at[j * m + i] = v;
        }
    }
    let mut ct = vec![T::zero(); n * m];
    let st = MatmulShape {
        m: n,
        n: m,
        k,
        trans_a: false,
        trans_b: false,
    };
    matmul(b, &at, None, &mut ct, st, false);
    for (i, row) in c.chunks_mut(n).enumerate() {
        for (j, y) in row.iter_mut().enumerate() {
            let v = ct[j * m + i] + bias.map_or(T::zero(), |b| b[j]);
            super::store(y, v, acc);
        }
    }
}

impl LinearOps for CpuBackend {
    fn matmul(&mut self, p: Matmul) -> Result<()> {
        p.check()?;
        self.with_out(p.c, |me, out| {
            let bias = p.bias.map(|v| me.f(v)).transpose()?;
            matmul(me.f(p.a)?, me.f(p.b)?, bias, out, p.shape, p.acc);
            // In place, as the separate ops would compute it from the stored product.
            match p.epilogue {
                Epilogue::None | Epilogue::RowSums(_) => {}
                Epilogue::Relu => out.iter_mut().for_each(|y| *y = relu(*y)),
                Epilogue::ReluMask(mask) => {
                    for (y, &m) in out.iter_mut().zip(me.f(mask)?) {
                        *y = relu_grad(m, *y);
                    }
                }
            }
            Ok(())
        })?;
        match p.epilogue {
            Epilogue::RowSums(sums) => self.sum_axes(p.a, sums, p.row_sum_axes(), 1.0, p.acc),
            _ => Ok(()),
        }
    }
}
