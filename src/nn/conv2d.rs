//! `Conv2d`: a 3 x 3 valid convolution, NCHW, with its ReLU fused in the forward.
use super::*;

/// 3x3 convolution, no padding, stride 1 or 2, then ReLU: the encoder's layer. The ReLU runs inside
/// the conv's forward, so `y` is the activation and the pre-activation is never stored; the
/// backward takes the activation's gradient.
pub struct Conv2d {
    pub w: Param,
    pub b: Param,
    /// The shape at the maximum batch.
    pub shape: Conv2dShape,
    pub(super) y: View,
    /// Whether backward may run.
    pub(super) grads: bool,
    pub(super) dx: Option<View>,
    pub(super) x: Option<View>,
    pub(super) n: usize,
}

impl Conv2d {
    /// `name.w` (drawn by `init`) and `name.b` (zero).
    pub fn register(
        spec: &mut ParamSpec,
        name: &str,
        c_in: usize,
        c_out: usize,
        init: Init,
    ) -> Result<()> {
        spec.add(
            &format!("{name}.w"),
            &[c_out, c_in, 3, 3],
            Kind::Weight,
            init,
        )?;
        spec.add(&format!("{name}.b"), &[c_out], Kind::Bias, Init::Const(0.0))
    }

    /// `shape.n` is the maximum batch; `grads`: whether backward may run, `need_dx`: whether it
    /// may be asked for the input's gradient.
    pub fn new<B: Ops + ?Sized>(
        b: &mut B,
        set: &ParamSet,
        name: &str,
        shape: Conv2dShape,
        grads: bool,
        need_dx: bool,
    ) -> Result<Self> {
        let w = set.get(&format!("{name}.w"), &[shape.c_out, shape.c_in, 3, 3])?;
        let bias = set.get(&format!("{name}.b"), &[shape.c_out])?;
        let y = alloc(b, shape.y_len())?;
        let dx = if grads && need_dx {
            Some(alloc(b, shape.x_len())?)
        } else {
            None
        };
        Ok(Self {
            w,
            b: bias,
            shape,
            y,
            grads,
            dx,
            x: None,
            n: 0,
        })
    }

    pub(super) fn at(&self, n: usize) -> Conv2dShape {
        Conv2dShape { n, ..self.shape }
    }

    /// `relu(conv(x) + b)`.
    pub fn forward<B: Ops + ?Sized>(&mut self, b: &mut B, x: View, n: usize) -> Result<View> {
        check_batch("Conv2d::forward", n, self.shape.n)?;
        let s = self.at(n);
        let y = self.y.slice(0, s.y_len());
        b.conv2d_fwd(Conv2dFwd {
            x,
            w: self.w.value,
            b: self.b.value,
            y,
            shape: s,
            relu: true,
        })?;
        self.x = Some(x);
        self.n = n;
        Ok(y)
    }

    /// The last forward's output, `relu(conv(x) + b)`: what the gradient flowing back into this
    /// layer is masked by (see [`Conv2d::backward`]).
    pub fn output(&self) -> View {
        self.y.slice(0, self.at(self.n).y_len())
    }

    /// From `dy`, the gradient of the last forward's conv + bias, i.e. already through the ReLU
    /// (whoever computes the gradient of [`Conv2d::output`] applies its mask, in the same kernel):
    /// the parameter gradients (`acc` adds) and, if `want_dx`, the input gradient, overwritten and
    /// masked by `mask` (the input, when it is the previous conv's output).
    pub fn backward<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        dy: View,
        acc: bool,
        want_dx: bool,
        mask: Option<View>,
    ) -> Result<Option<View>> {
        let x = saved("Conv2d::backward", self.x)?;
        let s = self.at(self.n);
        ensure("Conv2d::backward", self.grads, || {
            "a gradient asked of a layer built without gradients".into()
        })?;
        let dx = if want_dx {
            let dx = self.dx.ok_or_else(|| crate::Error::Shape {
                op: "Conv2d::backward",
                msg: "input gradient asked of a layer built without one".into(),
            })?;
            Some(dx.slice(0, s.x_len()))
        } else {
            None
        };
        b.conv2d_bwd(Conv2dBwd {
            x,
            w: self.w.value,
            dy,
            dx,
            dw: self.w.grad,
            db: self.b.grad,
            shape: s,
            acc,
            mask: mask.filter(|_| want_dx),
        })?;
        Ok(dx)
    }
}
