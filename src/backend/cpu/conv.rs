//! conv2d on the CPU: im2col + GEMM. The batch is split into one contiguous run of samples per
//! core, and each core runs one serial GEMM per sample: the products are skinny (32 output
//! channels), so threading inside one would fork and join per block for little work. Operand
//! layouts are chosen so the GEMM's left operand (after it makes its output column-major) is
//! column-major, which it packs by contiguous copies.
use super::nn::relu_grad;
use super::{par_runs, CpuBackend, Scalar, Strided};
use crate::backend::{Conv2dBwd, Conv2dFwd, Conv2dOps, Conv2dShape};
use crate::Result;

/// One input plane `[h, w]` to its 9 rows of the column matrix, `col[tap][ho * wo]`.
fn im2col_plane<T: Scalar>(x: &[T], col: &mut [T], s: Conv2dShape) {
    let (ho, wo, w, st) = (s.ho(), s.wo(), s.w, s.stride);
    if st == 2 {
        return im2col_plane_s2(x, col, s);
    }
    for (t, row) in col.chunks_mut(ho * wo).enumerate() {
        let (ky, kx) = (t / 3, t % 3);
        for (oy, out) in row.chunks_mut(wo).enumerate() {
            let src = &x[(oy * st + ky) * w + kx..];
            if st == 1 {
                out.copy_from_slice(&src[..wo]);
            } else {
                // Stride 2, indexed rather than step_by so the loop vectorizes.
                let src = &src[..2 * wo - 1];
                for (o, v) in out.iter_mut().enumerate() {
                    *v = src[2 * o];
                }
            }
        }
    }
}

/// `im2col_plane` at stride 2 (the first conv), where a gather of every other value would not
/// vectorize: the taps kx = 0 and 1 of a row are read as one interleaved pair, and kx = 2 is kx = 0
/// one column on.
fn im2col_plane_s2<T: Scalar>(x: &[T], col: &mut [T], s: Conv2dShape) {
    let (ho, wo, w) = (s.ho(), s.wo(), s.w);
    let hwo = ho * wo;
    for (ky, taps) in col.chunks_mut(3 * hwo).enumerate() {
        let (c0, rest) = taps.split_at_mut(hwo);
        let (c1, c2) = rest.split_at_mut(hwo);
        for (oy, ((r0, r1), r2)) in c0
            .chunks_mut(wo)
            .zip(c1.chunks_mut(wo))
            .zip(c2.chunks_mut(wo))
            .enumerate()
        {
            let src = &x[(2 * oy + ky) * w..][..2 * wo + 1];
            for ((a, b), p) in r0.iter_mut().zip(r1.iter_mut()).zip(src.chunks_exact(2)) {
                *a = p[0];
                *b = p[1];
            }
            r2[..wo - 1].copy_from_slice(&r0[1..]);
            r2[wo - 1] = src[2 * wo];
        }
    }
}

/// The adjoint of `im2col_plane`: `dx[h, w] += ` the 9 column rows scattered back.
fn col2im_plane<T: Scalar>(col: &[T], dx: &mut [T], s: Conv2dShape) {
    let (ho, wo, w, st) = (s.ho(), s.wo(), s.w, s.stride);
    for (t, row) in col.chunks(ho * wo).enumerate() {
        let (ky, kx) = (t / 3, t % 3);
        for (oy, src) in row.chunks(wo).enumerate() {
            let dst = &mut dx[(oy * st + ky) * w + kx..];
            if st == 1 {
                // A plain zip, which vectorizes (step_by does not).
                for (d, &v) in dst[..wo].iter_mut().zip(src) {
                    *d = *d + v;
                }
            } else {
                for (d, &v) in dst.iter_mut().step_by(st).zip(src) {
                    *d = *d + v;
                }
            }
        }
    }
}

/// `c = a b + beta c` on strided views, each matrix given with its (row, column) strides; the
/// lengths are asserted to cover every element.
fn gemm<T: Scalar>(
    (m, k, n): (usize, usize, usize),
    (a, (rsa, csa)): (&[T], (usize, usize)),
    (b, (rsb, csb)): (&[T], (usize, usize)),
    beta: T,
    (c, (rsc, csc)): (&mut [T], (usize, usize)),
) {
    // Every conv GEMM has k > 0 (channels or pixels), so beta never has to be applied alone.
    assert!(k > 0);
    if m == 0 || n == 0 {
        return;
    }
    let last = |r: usize, cs: usize, rs: usize, cst: usize| (r - 1) * rs + (cs - 1) * cst;
    assert!(last(m, k, rsa, csa) < a.len());
    assert!(last(k, n, rsb, csb) < b.len());
    assert!(last(m, n, rsc, csc) < c.len());
    // SAFETY: the asserts above keep every access inside the slices; c is a distinct &mut.
    unsafe {
        let strided = |rs: usize, cs: usize| (rs as isize, cs as isize);
        let (rs, cs) = strided(rsa, csa);
        let a = Strided {
            ptr: a.as_ptr(),
            rs,
            cs,
        };
        let (rs, cs) = strided(rsb, csb);
        let b = Strided {
            ptr: b.as_ptr(),
            rs,
            cs,
        };
        let (rs, cs) = strided(rsc, csc);
        let c = Strided {
            ptr: c.as_mut_ptr(),
            rs,
            cs,
        };
        T::gemm((m, k, n), T::one(), a, b, beta, c)
    }
}

/// `y[n, c_out, ho, wo] = conv(x, w) + b`, then ReLU'd in place per sample when `relu` (while
/// the sample is in cache; the same `x < 0 -> 0` as `relu_fwd`).
pub fn conv2d_fwd<T: Scalar>(x: &[T], w: &[T], b: &[T], y: &mut [T], s: Conv2dShape, relu: bool) {
    let (hw, hwo, kk) = (s.h * s.w, s.ho() * s.wo(), s.c_in * 9);
    let (chw, ohw) = (s.c_in * hw, s.c_out * hwo);
    par_runs(y, ohw, |first, ys| {
        let mut col = vec![T::zero(); kk * hwo];
        for (i, yb) in ys.chunks_mut(ohw).enumerate() {
            let xb = &x[(first + i) * chw..(first + i + 1) * chw];
            for (plane, c) in xb.chunks(hw).zip(col.chunks_mut(9 * hwo)) {
                im2col_plane(plane, c, s);
            }
            for (plane, &bias) in yb.chunks_mut(hwo).zip(b) {
                plane.fill(bias);
            }
            // y_b[c_out, p] += w[c_out, kk] col[kk, p]
            gemm(
                (s.c_out, kk, hwo),
                (w, (kk, 1)),
                (&col, (hwo, 1)),
                T::one(),
                (yb, (hwo, 1)),
            );
            if relu {
                // A select and a store for every element (a store only where negative would
                // not vectorize).
                for v in yb.iter_mut() {
                    *v = if *v < T::zero() { T::zero() } else { *v };
                }
            }
        }
    });
}

/// `dx (+)= conv2d_x_grad`: per sample `dcol = w^T dy` by GEMM, then col2im.
pub fn conv2d_bwd_x<T: Scalar>(w: &[T], dy: &[T], dx: &mut [T], s: Conv2dShape, acc: bool) {
    let (hw, hwo, kk) = (s.h * s.w, s.ho() * s.wo(), s.c_in * 9);
    let (chw, ohw) = (s.c_in * hw, s.c_out * hwo);
    par_runs(dx, chw, |first, dxs| {
        let mut col = vec![T::zero(); kk * hwo];
        for (i, dxb) in dxs.chunks_mut(chw).enumerate() {
            let dyb = &dy[(first + i) * ohw..(first + i + 1) * ohw];
            // dcol[kk, p] = w^T[kk, c_out] dy_b[c_out, p]
            gemm(
                (kk, s.c_out, hwo),
                (w, (1, kk)),
                (dyb, (hwo, 1)),
                T::zero(),
                (&mut col, (hwo, 1)),
            );
            if !acc {
                dxb.fill(T::zero());
            }
            for (plane, c) in dxb.chunks_mut(hw).zip(col.chunks(9 * hwo)) {
                col2im_plane(c, plane, s);
            }
        }
    });
}

/// `dw (+)= conv2d_w_grad`: each sample's gradient on the core that owns its run, then summed in
/// sample order, so the result depends neither on timing nor on the number of cores.
pub fn conv2d_bwd_w<T: Scalar>(x: &[T], dy: &[T], dw: &mut [T], s: Conv2dShape, acc: bool) {
    let (hw, hwo, kk) = (s.h * s.w, s.ho() * s.wo(), s.c_in * 9);
    let (chw, ohw, wl) = (s.c_in * hw, s.c_out * hwo, s.c_out * kk);
    let mut per_sample = vec![T::zero(); s.n * wl];
    par_runs(&mut per_sample, wl, |first, run| {
        let mut col = vec![T::zero(); kk * hwo];
        for (i, g) in run.chunks_mut(wl).enumerate() {
            let b = first + i;
            for (plane, c) in x[b * chw..(b + 1) * chw]
                .chunks(hw)
                .zip(col.chunks_mut(9 * hwo))
            {
                im2col_plane(plane, c, s);
            }
            // g[c_out, kk] = dy_b[c_out, p] col[kk, p]^T, stored column-major (as [kk][c_out]): the
            // GEMM then reads col^T by contiguous columns (a row-major g runs at half the rate).
            gemm(
                (s.c_out, hwo, kk),
                (&dy[b * ohw..(b + 1) * ohw], (hwo, 1)),
                (&col, (1, hwo)),
                T::zero(),
                (g, (1, s.c_out)),
            );
        }
    });
    let mut total = vec![T::zero(); wl];
    for g in per_sample.chunks(wl) {
        for (t, &v) in total.iter_mut().zip(g) {
            *t = *t + v;
        }
    }
    for (co, out) in dw.chunks_mut(kk).enumerate() {
        for (j, o) in out.iter_mut().enumerate() {
            super::store(o, total[j * s.c_out + co], acc);
        }
    }
}

/// `db (+)= sum over n, ho, wo of dy`, 16 running sums a plane (a single one is bound by the add's
/// latency).
pub fn conv2d_bwd_b<T: Scalar>(dy: &[T], db: &mut [T], s: Conv2dShape, acc: bool) {
    let hwo = s.ho() * s.wo();
    for (co, o) in db.iter_mut().enumerate().take(s.c_out) {
        let mut lanes = [T::zero(); 16];
        let mut tail = T::zero();
        for b in 0..s.n {
            let plane = &dy[(b * s.c_out + co) * hwo..(b * s.c_out + co + 1) * hwo];
            let mut chunks = plane.chunks_exact(16);
            for ch in &mut chunks {
                for (l, &v) in lanes.iter_mut().zip(ch) {
                    *l = *l + v;
                }
            }
            tail = tail + chunks.remainder().iter().copied().sum::<T>();
        }
        super::store(o, lanes.iter().copied().sum::<T>() + tail, acc);
    }
}

impl Conv2dOps for CpuBackend {
    fn conv2d_fwd(&mut self, p: Conv2dFwd) -> Result<()> {
        p.check()?;
        let Conv2dFwd {
            x,
            w,
            b,
            y,
            shape: s,
            relu,
        } = p;
        self.with_out(y, |me, out| {
            conv2d_fwd(me.f(x)?, me.f(w)?, me.f(b)?, out, s, relu);
            Ok(())
        })
    }

    fn conv2d_bwd(&mut self, p: Conv2dBwd) -> Result<()> {
        p.check()?;
        let Conv2dBwd {
            x,
            w,
            dy,
            dx,
            dw,
            db,
            shape: s,
            acc,
            mask,
        } = p;
        // One output at a time, so outputs that are ranges of one buffer each get taken alone.
        if let Some(dx) = dx {
            self.with_out(dx, |me, out| {
                conv2d_bwd_x(me.f(w)?, me.f(dy)?, out, s, false);
                if let Some(m) = mask {
                    for (d, &m) in out.iter_mut().zip(me.f(m)?) {
                        *d = relu_grad(m, *d);
                    }
                }
                Ok(())
            })?;
        }
        self.with_out(dw, |me, out| {
            conv2d_bwd_w(me.f(x)?, me.f(dy)?, out, s, acc);
            Ok(())
        })?;
        self.with_out(db, |me, out| {
            conv2d_bwd_b(me.f(dy)?, out, s, acc);
            Ok(())
        })
    }
}
