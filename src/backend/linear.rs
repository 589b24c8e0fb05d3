//! Matrix multiply and the linear layer built on it.
use super::{Axes, ReduceOps, View};

use crate::Result;

/// `c[m, n] (+)= op(a) op(b) (+ bias[n])`, op(a) is `[m, k]`: `a` is stored `[m, k]`, or `[k, m]` when
/// `trans_a`; `b` is stored `[k, n]`, or `[n, k]` when `trans_b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MatmulShape {
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub trans_a: bool,
    pub trans_b: bool,
}

impl MatmulShape {
    pub fn flops(&self) -> f64 {
        2.0 * self.m as f64 * self.n as f64 * self.k as f64
    }
}

/// `matmul`: `c (+)= op(a) op(b) + bias`, bias broadcast over rows (see [`MatmulShape`]), then
/// the `epilogue`. `acc` adds to `c` instead of overwriting.
#[derive(Clone, Copy, Debug)]
pub struct Matmul {
    pub a: View,
    pub b: View,
    pub bias: Option<View>,
    pub c: View,
    pub shape: MatmulShape,
    pub acc: bool,
    pub epilogue: Epilogue,
}

/// What a matmul does to each result before storing it (or beside it), so that a ReLU after a
/// layer (or its gradient, or a bias gradient) costs no dispatch of its own. Each gives the bits of the separate op: `relu_fwd` of
/// the result, or `relu_bwd(mask, result)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Epilogue {
    #[default]
    None,
    /// `max(result, 0)`: a hidden layer's forward.
    Relu,
    /// The result where `mask > 0`, else 0 (`mask` is `[m, n]`, the ReLU output the gradient
    /// flows back through); no bias.
    ReluMask(View),
    /// The result as it is, and `sums[i] (+)= sum over kk of op(a)[i, kk]` (`acc` as for c): a
    /// bias gradient beside its weight gradient, from the same pass over `a`. The CPU gives the
    /// bits of `sum_axes`.
    RowSums(View),
}

impl Matmul {
    /// `op(a)` as `sum_axes` sees it when its rows are summed ([`Epilogue::RowSums`]).
    pub fn row_sum_axes(&self) -> Axes {
        let s = self.shape;
        if s.trans_a {
            Axes {
                outer: s.k,
                mid: s.m,
                inner: 1,
            }
        } else {
            Axes {
                outer: 1,
                mid: s.m,
                inner: s.k,
            }
        }
    }

    /// The lengths every backend checks.
    pub fn check(&self) -> Result<()> {
        check_matmul(self.a, self.b, self.bias, self.c, self.shape)?;
        let op = "matmul";
        match self.epilogue {
            Epilogue::None => Ok(()),
            Epilogue::RowSums(sums) => {
                super::check_len(op, "sums", sums, self.shape.m)?;
                let c = self.c;
                let apart =
                    sums.buf != c.buf || sums.off >= c.off + c.len || c.off >= sums.off + sums.len;
                crate::error::ensure(
                    op,
                    apart && sums.buf != self.a.buf && sums.buf != self.b.buf,
                    || "the row sums overlap the output or share an input's buffer".into(),
                )
            }
            _ if self.acc => Err(crate::Error::Shape {
                op,
                msg: "an epilogue with acc: accumulate separately".into(),
            }),
            Epilogue::Relu => Ok(()),
            Epilogue::ReluMask(mask) => {
                super::check_len(op, "mask", mask, self.shape.m * self.shape.n)?;
                crate::error::ensure(op, self.bias.is_none() && mask.buf != self.c.buf, || {
                    "a ReLU mask takes no bias and is not the output".into()
                })
            }
        }
    }
}

/// `linear_fwd`: `y[n, out] = x[n, inp] w[out, inp]^T + b[out]` (PyTorch's nn.Linear layout),
/// ReLU'd when `relu`. Two matmuls' checks cover it.
#[derive(Clone, Copy, Debug)]
pub struct LinearFwd {
    pub x: View,
    pub w: View,
    pub b: View,
    pub y: View,
    pub n: usize,
    pub inp: usize,
    pub out: usize,
    pub relu: bool,
}

/// `linear_bwd`: `dx[n, inp] (+)= dy w`, `dw[out, inp] (+)= dy^T x`, `db[out] (+)= sum over rows
/// of dy`. `dx` is optional: the first layer of a network needs no input gradient.
#[derive(Clone, Copy, Debug)]
pub struct LinearBwd {
    pub x: View,
    pub w: View,
    pub dy: View,
    pub dx: Option<View>,
    pub dw: View,
    pub db: View,
    pub n: usize,
    pub inp: usize,
    pub out: usize,
    pub acc: bool,
}

impl LinearFwd {
    /// The matmul that computes it.
    pub fn matmul(&self) -> Matmul {
        let LinearFwd {
            x,
            w,
            b,
            y,
            n,
            inp,
            out,
            relu,
        } = *self;
        Matmul {
            a: x,
            b: w,
            bias: Some(b),
            c: y,
            shape: MatmulShape {
                m: n,
                n: out,
                k: inp,
                trans_a: false,
                trans_b: true,
            },
            acc: false,
            epilogue: if relu { Epilogue::Relu } else { Epilogue::None },
        }
    }
}

impl LinearBwd {
    /// The matmuls that compute it, in order: the input gradient's (if asked for) and the weight
    /// gradient's, with the bias gradient as its row sums.
    pub fn matmuls(&self) -> (Option<Matmul>, Matmul) {
        let LinearBwd {
            x,
            w,
            dy,
            dx,
            dw,
            db,
            n,
            inp,
            out,
            acc,
        } = *self;
        let dx = dx.map(|dx| Matmul {
            a: dy,
            b: w,
            bias: None,
            c: dx,
            shape: MatmulShape {
                m: n,
                n: inp,
                k: out,
                trans_a: false,
                trans_b: false,
            },
            acc,
            epilogue: Epilogue::None,
        });
        let dw = Matmul {
            a: dy,
            b: x,
            bias: None,
            c: dw,
            shape: MatmulShape {
                m: out,
                n: inp,
                k: n,
                trans_a: true,
                trans_b: false,
            },
            acc,
            epilogue: Epilogue::RowSums(db),
        };
        (dx, dw)
    }
}

pub trait LinearOps: ReduceOps {
    /// A matrix product (see [`Matmul`]).
    fn matmul(&mut self, p: Matmul) -> Result<()>;

    /// Two independent matrix products, as if `p[0]` ran and then `p[1]`: the twin Q heads'
    /// layers. A backend may run them as one dispatch where they differ only by offsets (the GPU
    /// does); the CPU runs them in turn, with the bits of two `matmul` calls.
    fn matmul_pair(&mut self, p: [Matmul; 2]) -> Result<()> {
        self.matmul(p[0])?;
        self.matmul(p[1])
    }

    /// The linear layer (see [`LinearFwd`]).
    fn linear_fwd(&mut self, p: LinearFwd) -> Result<()> {
        self.matmul(p.matmul())
    }

    /// Its gradients (see [`LinearBwd`]).
    fn linear_bwd(&mut self, p: LinearBwd) -> Result<()> {
        let (dx, dw) = p.matmuls();
        if let Some(dx) = dx {
            self.matmul(dx)?;
        }
        self.matmul(dw)
    }
}

fn check_matmul(a: View, b: View, bias: Option<View>, c: View, s: MatmulShape) -> Result<()> {
    use super::check_len;
    check_len("matmul", "a", a, s.m * s.k)?;
    check_len("matmul", "b", b, s.k * s.n)?;
    check_len("matmul", "c", c, s.m * s.n)?;
    if let Some(bias) = bias {
        check_len("matmul", "bias", bias, s.n)?;
    }
    crate::error::ensure("matmul", c.buf != a.buf && c.buf != b.buf, || {
        "the output shares a buffer with an input".into()
    })
}
