//! 3x3 convolution, no padding, stride 1 or 2 (the pixel encoder's only conv).
use super::View;
use crate::Result;

/// Input `[n, c_in, h, w]`, weight `[c_out, c_in, 3, 3]`, bias `[c_out]`, output `[n, c_out, ho, wo]`
/// with `ho = (h - 3) / stride + 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub stride: usize,
}

impl Conv2dShape {
    pub fn ho(&self) -> usize {
        (self.h - 3) / self.stride + 1
    }
    pub fn wo(&self) -> usize {
        (self.w - 3) / self.stride + 1
    }
    pub fn x_len(&self) -> usize {
        self.n * self.c_in * self.h * self.w
    }
    pub fn w_len(&self) -> usize {
        self.c_out * self.c_in * 9
    }
    pub fn y_len(&self) -> usize {
        self.n * self.c_out * self.ho() * self.wo()
    }
    /// Multiply-adds of the forward pass, times two.
    pub fn flops(&self) -> f64 {
        2.0 * self.y_len() as f64 * (self.c_in * 9) as f64
    }
}

pub trait Conv2dOps {
    /// A 3x3 convolution (see [`Conv2dFwd`]).
    fn conv2d_fwd(&mut self, p: Conv2dFwd) -> Result<()>;
    /// Its gradients (see [`Conv2dBwd`]).
    fn conv2d_bwd(&mut self, p: Conv2dBwd) -> Result<()>;
}

/// `conv2d_fwd`: `y = conv(x, w) + b`, then `y = max(y, 0)` when `relu` (the encoder's conv and
/// ReLU in one pass, so the pre-activation is never stored).
#[derive(Clone, Copy, Debug)]
pub struct Conv2dFwd {
    pub x: View,
    pub w: View,
    pub b: View,
    pub y: View,
    pub shape: Conv2dShape,
    pub relu: bool,
}

/// `conv2d_bwd`: `dx = conv2d_x_grad`, zeroed where `mask` (the input, when it is a ReLU's
/// output: `x`'s shape) is not > 0, so the gradient leaves already through that ReLU;
/// `dw (+)= conv2d_w_grad`, `db (+)= sum over n, h, w of dy` (`acc` adds to those two). `dx` is
/// optional (the first conv's input is the observation). The outputs may share one buffer (a flat
/// gradient buffer) as long as their ranges do not overlap.
#[derive(Clone, Copy, Debug)]
pub struct Conv2dBwd {
    pub x: View,
    pub w: View,
    pub dy: View,
    pub dx: Option<View>,
    pub dw: View,
    pub db: View,
    pub shape: Conv2dShape,
    pub acc: bool,
    pub mask: Option<View>,
}

fn check_shape(op: &'static str, s: Conv2dShape) -> Result<()> {
    crate::error::ensure(op, s.stride == 1 || s.stride == 2, || {
        format!("stride {} (only 1 and 2)", s.stride)
    })?;
    crate::error::ensure(op, s.h >= 3 && s.w >= 3, || {
        format!("input {}x{} is smaller than the 3x3 kernel", s.h, s.w)
    })?;
    crate::error::ensure(op, s.c_in > 0 && s.c_out > 0, || {
        format!("{} input and {} output channels", s.c_in, s.c_out)
    })?;
    // The GPU kernels index in u32.
    let biggest = s.x_len().max(s.y_len()).max(s.w_len());
    crate::error::ensure(op, biggest <= u32::MAX as usize, || {
        format!("{biggest} elements in one tensor (more than u32 indexing allows)")
    })
}

fn distinct(op: &'static str, out: (&str, View), inputs: &[(&str, View)]) -> Result<()> {
    for (name, v) in inputs {
        crate::error::ensure(op, out.1.buf != v.buf, || {
            format!("output {} shares a buffer with input {name}", out.0)
        })?;
    }
    Ok(())
}

impl Conv2dFwd {
    /// Lengths, the shape, and that `y` shares no input's buffer.
    pub fn check(&self) -> Result<()> {
        use super::check_len;
        const OP: &str = "conv2d_fwd";
        let Conv2dFwd {
            x,
            w,
            b,
            y,
            shape: s,
            ..
        } = *self;
        check_shape(OP, s)?;
        check_len(OP, "x", x, s.x_len())?;
        check_len(OP, "w", w, s.w_len())?;
        check_len(OP, "b", b, s.c_out)?;
        check_len(OP, "y", y, s.y_len())?;
        distinct(OP, ("y", y), &[("x", x), ("w", w), ("b", b)])
    }
}

impl Conv2dBwd {
    /// Lengths, the shape, and the buffer rules (see the struct).
    pub fn check(&self) -> Result<()> {
        let Conv2dBwd {
            x,
            w,
            dy,
            dx,
            dw,
            db,
            shape: s,
            mask,
            ..
        } = *self;
        use super::check_len;
        const OP: &str = "conv2d_bwd";
        if let Some(m) = mask {
            check_len(OP, "mask", m, s.x_len())?;
            crate::error::ensure(OP, dx.is_some_and(|dx| dx.buf != m.buf), || {
                "a mask without dx, or in dx's buffer".into()
            })?;
        }
        check_shape(OP, s)?;
        check_len(OP, "x", x, s.x_len())?;
        check_len(OP, "w", w, s.w_len())?;
        check_len(OP, "dy", dy, s.y_len())?;
        check_len(OP, "dw", dw, s.w_len())?;
        check_len(OP, "db", db, s.c_out)?;
        if let Some(dx) = dx {
            check_len(OP, "dx", dx, s.x_len())?;
        }
        let inputs = [("x", x), ("w", w), ("dy", dy)];
        let outs: Vec<(&str, View)> = [("dx", dx), ("dw", Some(dw)), ("db", Some(db))]
            .into_iter()
            .filter_map(|(n, v)| v.map(|v| (n, v)))
            .collect();
        for (i, &o) in outs.iter().enumerate() {
            distinct(OP, o, &inputs)?;
            for &(name, v) in &outs[i + 1..] {
                let overlap =
                    o.1.buf == v.buf && o.1.off < v.off + v.len && v.off < o.1.off + o.1.len;
                crate::error::ensure(OP, !overlap, || {
                    format!("outputs {} and {name} overlap", o.0)
                })?;
            }
        }
        Ok(())
    }
}
