//! conv2d on the CPU: im2col + matrixmultiply's threaded GEMM, one GEMM per sample, with operand
//! layouts matrixmultiply packs by contiguous copies (its general-stride pack goes element by
//! element, serially). The batch is walked in chunks of a few samples whose column buffers stay in
//! cache; im2col and col2im of a chunk are split over the cores (the GEMMs thread themselves).
use super::reduce::sum_axes;
use super::{CpuBackend, Scalar};
use crate::backend::conv::{check_conv2d_bwd, check_conv2d_fwd};
use crate::backend::{Conv2dOps, Conv2dShape, View};
use crate::Result;
use std::sync::OnceLock;

/// Column-buffer elements per chunk: a few MB, so im2col's output is still in cache for the GEMM.
const CHUNK_ELEMS: usize = 1 << 20;

fn threads() -> usize {
    static N: OnceLock<usize> = OnceLock::new();
    *N.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// `f(i, chunk)` for every `len`-element chunk of `data`, in contiguous runs, one per core.
fn par_chunks<T: Send>(data: &mut [T], len: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    let count = data.len().div_ceil(len);
    let nt = threads().min(count);
    if nt <= 1 {
        data.chunks_mut(len).enumerate().for_each(|(i, c)| f(i, c));
        return;
    }
    let per = count.div_ceil(nt);
    let f = &f;
    std::thread::scope(|sc| {
        let mut runs = data.chunks_mut(per * len).enumerate();
        let (_, mine) = runs.next().unwrap();
        for (r, run) in runs {
            sc.spawn(move || {
                for (i, c) in run.chunks_mut(len).enumerate() {
                    f(r * per + i, c);
                }
            });
        }
        for (i, c) in mine.chunks_mut(len).enumerate() {
            f(i, c);
        }
    });
}

/// Samples per chunk.
fn chunk_samples(s: Conv2dShape) -> usize {
    let col = s.c_in * 9 * s.ho() * s.wo();
    (CHUNK_ELEMS / col).clamp(1, s.n.max(1))
}

/// One input plane `[h, w]` to its 9 rows of the column matrix, `col[tap][ho * wo]`.
fn im2col_plane<T: Scalar>(x: &[T], col: &mut [T], s: Conv2dShape) {
    let (ho, wo, w, st) = (s.ho(), s.wo(), s.w, s.stride);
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

/// `c = a b + beta c` on strided views; the lengths are asserted to cover every element.
#[allow(clippy::too_many_arguments)]
fn gemm<T: Scalar>(
    (m, k, n): (usize, usize, usize),
    a: &[T],
    (rsa, csa): (usize, usize),
    b: &[T],
    (rsb, csb): (usize, usize),
    beta: T,
    c: &mut [T],
    (rsc, csc): (usize, usize),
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
            rsc as isize,
            csc as isize,
        )
    }
}

/// `y[n, c_out, ho, wo] = conv(x, w) + b`.
pub fn conv2d_fwd<T: Scalar>(x: &[T], w: &[T], b: &[T], y: &mut [T], s: Conv2dShape) {
    let (hw, hwo, kk) = (s.h * s.w, s.ho() * s.wo(), s.c_in * 9);
    // w^T[kk, c_out], so each GEMM packs it by contiguous copies.
    let mut wt = vec![T::zero(); kk * s.c_out];
    for (co, row) in w.chunks(kk).enumerate() {
        for (k, &v) in row.iter().enumerate() {
            wt[k * s.c_out + co] = v;
        }
    }
    let cb = chunk_samples(s);
    let mut col = vec![T::zero(); cb * kk * hwo];
    for start in (0..s.n).step_by(cb) {
        let nb = cb.min(s.n - start);
        let xs = &x[start * s.c_in * hw..];
        par_chunks(&mut col[..nb * kk * hwo], 9 * hwo, |u, c| {
            im2col_plane(&xs[u * hw..(u + 1) * hw], c, s)
        });
        for i in 0..nb {
            let yb = &mut y[(start + i) * s.c_out * hwo..][..s.c_out * hwo];
            for (plane, &bias) in yb.chunks_mut(hwo).zip(b) {
                plane.fill(bias);
            }
            // y_b^T[hwo, c_out] += col_i^T[hwo, kk] w^T[kk, c_out]: the long pixel axis is the
            // GEMM's m, which matrixmultiply splits over threads.
            gemm(
                (hwo, kk, s.c_out),
                &col[i * kk * hwo..],
                (1, hwo),
                &wt,
                (s.c_out, 1),
                T::one(),
                yb,
                (1, hwo),
            );
        }
    }
}

/// `dx (+)= conv2d_x_grad`: per sample `dcol = w^T dy` by GEMM, then col2im.
pub fn conv2d_bwd_x<T: Scalar>(w: &[T], dy: &[T], dx: &mut [T], s: Conv2dShape, acc: bool) {
    let (hw, hwo, kk) = (s.h * s.w, s.ho() * s.wo(), s.c_in * 9);
    if !acc {
        dx.fill(T::zero());
    }
    let cb = chunk_samples(s);
    let mut col = vec![T::zero(); cb * kk * hwo];
    for start in (0..s.n).step_by(cb) {
        let nb = cb.min(s.n - start);
        for i in 0..nb {
            // dcol_i^T[hwo, kk] = dy_b^T[hwo, c_out] w[c_out, kk]
            gemm(
                (hwo, s.c_out, kk),
                &dy[(start + i) * s.c_out * hwo..],
                (1, hwo),
                w,
                (kk, 1),
                T::zero(),
                &mut col[i * kk * hwo..(i + 1) * kk * hwo],
                (1, hwo),
            );
        }
        let col = &col;
        let dxs = &mut dx[start * s.c_in * hw..(start + nb) * s.c_in * hw];
        par_chunks(dxs, hw, |u, plane| {
            col2im_plane(&col[u * 9 * hwo..(u + 1) * 9 * hwo], plane, s)
        });
    }
}

/// `dst[cols][rows] = src[rows][cols]`, in 8 x 8 tiles so both sides stay within a few cache lines.
fn transpose<T: Scalar>(src: &[T], rows: usize, cols: usize, dst: &mut [T]) {
    const B: usize = 8;
    for r0 in (0..rows).step_by(B) {
        let r1 = (r0 + B).min(rows);
        for c0 in (0..cols).step_by(B) {
            let c1 = (c0 + B).min(cols);
            for r in r0..r1 {
                let row = &src[r * cols..(r + 1) * cols];
                for c in c0..c1 {
                    dst[c * rows + r] = row[c];
                }
            }
        }
    }
}

/// One sample `[c_in, h, w]` to the pixel-major column matrix `colt[ho * wo][9 * c_in]`, taps
/// outer and channels inner, via the transposed sample `xt[h * w][c_in]`: each (pixel, tap) is then
/// one contiguous copy of `c_in` values.
fn im2col_t<T: Scalar>(x: &[T], xt: &mut [T], colt: &mut [T], s: Conv2dShape) {
    let (c, hw, wo, st) = (s.c_in, s.h * s.w, s.wo(), s.stride);
    transpose(x, c, hw, xt);
    for (q, row) in colt.chunks_mut(9 * c).enumerate() {
        let (oy, ox) = (q / wo, q % wo);
        for (tap, dst) in row.chunks_mut(c).enumerate() {
            let t = (oy * st + tap / 3) * s.w + ox * st + tap % 3;
            // An inline loop: a memcpy call per 32 values costs more than the copy.
            for (d, &v) in dst.iter_mut().zip(&xt[t * c..(t + 1) * c]) {
                *d = v;
            }
        }
    }
}

/// `dw (+)= conv2d_w_grad`: per sample `dw += dy_b col_b` with the column matrix and dy_b both
/// pixel-major, so both GEMM operands pack by contiguous copies (plane-major ones would leave
/// matrixmultiply a serial element-by-element pack of each).
pub fn conv2d_bwd_w<T: Scalar>(x: &[T], dy: &[T], dw: &mut [T], s: Conv2dShape, acc: bool) {
    let (hw, hwo, kk) = (s.h * s.w, s.ho() * s.wo(), s.c_in * 9);
    // dw with taps outer, channels inner: [c_out][9][c_in].
    let mut dwt = vec![T::zero(); s.c_out * kk];
    let cb = chunk_samples(s);
    // Per sample: colt[hwo][kk], then dy_b^T[hwo][c_out] (contiguous for the GEMM's packing too).
    let per = hwo * (kk + s.c_out);
    let mut cols = vec![T::zero(); cb * per];
    let (chw, ohw) = (s.c_in * hw, s.c_out * hwo);
    for start in (0..s.n).step_by(cb) {
        let nb = cb.min(s.n - start);
        par_chunks(&mut cols[..nb * per], per, |i, c| {
            let (colt, dyt) = c.split_at_mut(hwo * kk);
            let b = start + i;
            let mut xt = vec![T::zero(); chw];
            im2col_t(&x[b * chw..(b + 1) * chw], &mut xt, colt, s);
            transpose(&dy[b * ohw..(b + 1) * ohw], s.c_out, hwo, dyt);
        });
        for i in 0..nb {
            let beta = if start + i > 0 { T::one() } else { T::zero() };
            let c = &cols[i * per..(i + 1) * per];
            // dwt[c_out, kk] += dy_b[c_out, hwo] colt_i[hwo, kk]
            gemm(
                (s.c_out, hwo, kk),
                &c[hwo * kk..],
                (1, s.c_out),
                c,
                (kk, 1),
                beta,
                &mut dwt,
                (kk, 1),
            );
        }
    }
    for (out, src) in dw.chunks_mut(kk).zip(dwt.chunks(kk)) {
        for ci in 0..s.c_in {
            for tap in 0..9 {
                super::store(&mut out[ci * 9 + tap], src[tap * s.c_in + ci], acc);
            }
        }
    }
}

/// `db (+)= sum over n, ho, wo of dy`.
pub fn conv2d_bwd_b<T: Scalar>(dy: &[T], db: &mut [T], s: Conv2dShape, acc: bool) {
    sum_axes(dy, db, s.n, s.c_out, s.ho() * s.wo(), T::one(), acc);
}

impl Conv2dOps for CpuBackend {
    fn conv2d_fwd(&mut self, x: View, w: View, b: View, y: View, s: Conv2dShape) -> Result<()> {
        check_conv2d_fwd(x, w, b, y, s)?;
        self.with_out(y, |me, out| {
            conv2d_fwd(me.f(x)?, me.f(w)?, me.f(b)?, out, s);
            Ok(())
        })
    }

    fn conv2d_bwd(
        &mut self,
        x: View,
        w: View,
        dy: View,
        dx: Option<View>,
        dw: View,
        db: View,
        s: Conv2dShape,
        acc: bool,
    ) -> Result<()> {
        check_conv2d_bwd(x, w, dy, dx, dw, db, s)?;
        // One output at a time, so outputs that are ranges of one buffer each get taken alone.
        if let Some(dx) = dx {
            self.with_out(dx, |me, out| {
                conv2d_bwd_x(me.f(w)?, me.f(dy)?, out, s, acc);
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
