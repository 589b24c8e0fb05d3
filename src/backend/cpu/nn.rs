//! nn ops on the CPU.
use super::{store, CpuBackend, Scalar};
use crate::backend::nn::{check_concat, check_eltwise, check_gather_rows, check_split};
use crate::backend::{Cols, LayerNormBwd, LayerNormFwd, NnOps, View, LAYERNORM_EPS};
use crate::{Error, Result};

/// `y = max(x, 0)`, letting NaN through (like PyTorch) so a bad input stays visible.
/// `max(x, 0)`, NaN passed through.
pub fn relu<T: Scalar>(x: T) -> T {
    if x < T::zero() {
        T::zero()
    } else {
        x
    }
}

/// The gradient `dy` through a ReLU whose output was `y`.
pub fn relu_grad<T: Scalar>(y: T, dy: T) -> T {
    if y > T::zero() {
        dy
    } else {
        T::zero()
    }
}

pub fn relu_fwd<T: Scalar>(x: &[T], y: &mut [T]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = relu(x);
    }
}

/// `dx (+)= dy * (y > 0)`.
pub fn relu_bwd<T: Scalar>(y: &[T], dy: &[T], dx: &mut [T], acc: bool) {
    for ((dx, &y), &dy) in dx.iter_mut().zip(y).zip(dy) {
        store(dx, relu_grad(y, dy), acc);
    }
}

pub fn tanh_fwd<T: Scalar>(x: &[T], y: &mut [T]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = x.tanh();
    }
}

/// `dx (+)= dy * (1 - y^2)`.
pub fn tanh_bwd<T: Scalar>(y: &[T], dy: &[T], dx: &mut [T], acc: bool) {
    for ((dx, &y), &dy) in dx.iter_mut().zip(y).zip(dy) {
        store(dx, dy * (T::one() - y * y), acc);
    }
}

/// LayerNorm over rows of `x[n, f]`, two-pass biased variance (PyTorch's), eps `LAYERNORM_EPS`.
pub fn layernorm_fwd<T: Scalar>(p: LayerNormFwd<&[T], &mut [T]>) {
    let LayerNormFwd {
        x,
        gain,
        bias,
        y,
        mean,
        rstd,
        n,
        f,
    } = p;
    let ft = T::from_usize(f).unwrap();
    let eps = T::lit(LAYERNORM_EPS as f64);
    for i in 0..n {
        let xr = &x[i * f..(i + 1) * f];
        let m = xr.iter().copied().sum::<T>() / ft;
        let var = xr.iter().map(|&a| (a - m) * (a - m)).sum::<T>() / ft;
        let r = T::one() / (var + eps).sqrt();
        for (j, yv) in y[i * f..(i + 1) * f].iter_mut().enumerate() {
            *yv = (xr[j] - m) * r * gain[j] + bias[j];
        }
        mean[i] = m;
        rstd[i] = r;
    }
}

/// With `xhat = (x - mean) rstd` and `g = dy gain`: `dx = rstd (g - mean_row(g) - xhat
/// mean_row(g xhat))`; `dgain = sum_rows(dy xhat)`, `dbias = sum_rows(dy)`.
pub fn layernorm_bwd<T: Scalar>(p: LayerNormBwd<&[T], &mut [T]>) {
    let LayerNormBwd {
        x,
        gain,
        mean,
        rstd,
        dy,
        dx,
        dgain,
        dbias,
        n,
        f,
        acc,
    } = p;
    let ft = T::from_usize(f).unwrap();
    let xhat = |i: usize, j: usize| (x[i * f + j] - mean[i]) * rstd[i];
    for i in 0..n {
        let (mut s1, mut s2) = (T::zero(), T::zero());
        for j in 0..f {
            let g = dy[i * f + j] * gain[j];
            s1 = s1 + g;
            s2 = s2 + g * xhat(i, j);
        }
        let (s1, s2) = (s1 / ft, s2 / ft);
        for j in 0..f {
            let g = dy[i * f + j] * gain[j];
            dx[i * f + j] = rstd[i] * (g - s1 - xhat(i, j) * s2);
        }
    }
    for j in 0..f {
        let (mut sg, mut sb) = (T::zero(), T::zero());
        for i in 0..n {
            sg = sg + dy[i * f + j] * xhat(i, j);
            sb = sb + dy[i * f + j];
        }
        store(&mut dgain[j], sg, acc);
        store(&mut dbias[j], sb, acc);
    }
}

pub fn concat<T: Scalar>(a: &[T], b: &[T], out: &mut [T], c: Cols) {
    let Cols { n, fa, fb } = c;
    let w = fa + fb;
    for i in 0..n {
        out[i * w..i * w + fa].copy_from_slice(&a[i * fa..(i + 1) * fa]);
        out[i * w + fa..(i + 1) * w].copy_from_slice(&b[i * fb..(i + 1) * fb]);
    }
}

/// `a (+)= src[:, ..fa]`, `b (+)= src[:, fa..]`.
pub fn split<T: Scalar>(src: &[T], a: Option<&mut [T]>, b: Option<&mut [T]>, c: Cols, acc: bool) {
    let Cols { n, fa, fb } = c;
    let w = fa + fb;
    for (dst, col, width) in [(a, 0, fa), (b, fa, fb)] {
        let Some(dst) = dst else { continue };
        for i in 0..n {
            for j in 0..width {
                store(&mut dst[i * width + j], src[i * w + col + j], acc);
            }
        }
    }
}

impl NnOps for CpuBackend {
    fn gather_rows(&mut self, src: View, idx: View, out: View, d: usize) -> Result<()> {
        let rows = check_gather_rows(src, idx, out, d)?;
        self.with_out(out, |me, o| {
            let (s, ix) = (me.f(src)?, me.u(idx)?);
            if let Some((k, &r)) = ix.iter().enumerate().find(|(_, &r)| r as usize >= rows) {
                return Err(Error::Shape {
                    op: "gather_rows",
                    msg: format!("index {r} (idx[{k}]) is past the {rows} rows"),
                });
            }
            for (dst, &r) in o.chunks_exact_mut(d).zip(ix) {
                dst.copy_from_slice(&s[r as usize * d..][..d]);
            }
            Ok(())
        })
    }

    fn relu_fwd(&mut self, x: View, y: View) -> Result<()> {
        check_eltwise("relu_fwd", &[("x", x)], ("y", y))?;
        self.with_out(y, |me, o| {
            relu_fwd(me.f(x)?, o);
            Ok(())
        })
    }

    fn relu_bwd(&mut self, y: View, dy: View, dx: View, acc: bool) -> Result<()> {
        check_eltwise("relu_bwd", &[("y", y), ("dy", dy)], ("dx", dx))?;
        self.with_out(dx, |me, o| {
            relu_bwd(me.f(y)?, me.f(dy)?, o, acc);
            Ok(())
        })
    }

    fn tanh_fwd(&mut self, x: View, y: View) -> Result<()> {
        check_eltwise("tanh_fwd", &[("x", x)], ("y", y))?;
        self.with_out(y, |me, o| {
            tanh_fwd(me.f(x)?, o);
            Ok(())
        })
    }

    fn tanh_bwd(&mut self, y: View, dy: View, dx: View, acc: bool) -> Result<()> {
        check_eltwise("tanh_bwd", &[("y", y), ("dy", dy)], ("dx", dx))?;
        self.with_out(dx, |me, o| {
            tanh_bwd(me.f(y)?, me.f(dy)?, o, acc);
            Ok(())
        })
    }

    fn layernorm_fwd(&mut self, p: LayerNormFwd) -> Result<()> {
        p.check()?;
        self.with_outs([p.y, p.mean, p.rstd], |me, [y, mean, rstd]| {
            layernorm_fwd(LayerNormFwd {
                x: me.f(p.x)?,
                gain: me.f(p.gain)?,
                bias: me.f(p.bias)?,
                y,
                mean,
                rstd,
                n: p.n,
                f: p.f,
            });
            Ok(())
        })
    }

    fn layernorm_bwd(&mut self, p: LayerNormBwd) -> Result<()> {
        p.check()?;
        self.with_outs([p.dx, p.dgain, p.dbias], |me, [dx, dgain, dbias]| {
            layernorm_bwd(LayerNormBwd {
                x: me.f(p.x)?,
                gain: me.f(p.gain)?,
                mean: me.f(p.mean)?,
                rstd: me.f(p.rstd)?,
                dy: me.f(p.dy)?,
                dx,
                dgain,
                dbias,
                n: p.n,
                f: p.f,
                acc: p.acc,
            });
            Ok(())
        })
    }

    fn concat(&mut self, a: View, b: View, out: View, c: Cols) -> Result<()> {
        check_concat(a, b, out, c)?;
        self.with_out(out, |me, o| {
            concat(me.f(a)?, me.f(b)?, o, c);
            Ok(())
        })
    }

    fn split(
        &mut self,
        src: View,
        a: Option<View>,
        b: Option<View>,
        c: Cols,
        acc: bool,
    ) -> Result<()> {
        check_split(src, a, b, c)?;
        match (a, b) {
            (Some(a), Some(b)) => self.with_outs([a, b], |me, [ao, bo]| {
                split(me.f(src)?, Some(ao), Some(bo), c, acc);
                Ok(())
            }),
            (Some(a), None) => self.with_out(a, |me, ao| {
                split(me.f(src)?, Some(ao), None, c, acc);
                Ok(())
            }),
            (None, Some(b)) => self.with_out(b, |me, bo| {
                split(me.f(src)?, None, Some(bo), c, acc);
                Ok(())
            }),
            (None, None) => Ok(()),
        }
    }
}
