//! `Linear`: a fully connected layer.
use super::*;

/// `y[n, out] = x[n, inp] w[out, inp]^T + b`.
pub struct Linear {
    pub w: Param,
    pub b: Param,
    pub inp: usize,
    pub out: usize,
    pub(super) n_max: usize,
    pub(super) y: View,
    pub(super) dx: Option<View>,
    pub(crate) x: Option<View>,
    pub(super) n: usize,
    /// ReLU the output in the same kernel (an Mlp's hidden layers).
    pub(super) relu: bool,
}

impl Linear {
    /// `name.w` (orthogonal, gain 1) and `name.b` (zero).
    pub fn register(spec: &mut ParamSpec, name: &str, inp: usize, out: usize) -> Result<()> {
        spec.add(
            &format!("{name}.w"),
            &[out, inp],
            Kind::Weight,
            Init::Orthogonal { gain: 1.0 },
        )?;
        spec.add(&format!("{name}.b"), &[out], Kind::Bias, Init::Const(0.0))
    }

    /// `need_dx`: allocate an input-gradient buffer (false for a network's first layer).
    pub fn new<B: Ops + ?Sized>(
        b: &mut B,
        set: &ParamSet,
        name: &str,
        inp: usize,
        out: usize,
        n_max: usize,
        need_dx: bool,
    ) -> Result<Self> {
        let y = alloc(b, n_max * out)?;
        let dx = if need_dx {
            Some(alloc(b, n_max * inp)?)
        } else {
            None
        };
        Self::with_buffers(set, name, (inp, out, n_max), y, dx)
    }

    /// As [`Linear::new`], with the output (`n_max x out`) and input-gradient buffers given.
    pub(super) fn with_buffers(
        set: &ParamSet,
        name: &str,
        (inp, out, n_max): (usize, usize, usize),
        y: View,
        dx: Option<View>,
    ) -> Result<Self> {
        let w = set.get(&format!("{name}.w"), &[out, inp])?;
        let bias = set.get(&format!("{name}.b"), &[out])?;
        Ok(Self {
            w,
            b: bias,
            inp,
            out,
            n_max,
            y,
            dx,
            x: None,
            n: 0,
            relu: false,
        })
    }

    pub fn forward<B: Ops + ?Sized>(&mut self, b: &mut B, x: View, n: usize) -> Result<View> {
        let p = self.forward_op(x, n)?;
        b.matmul(p)?;
        Ok(p.c)
    }

    /// The forward's matmul (its output is the layer's), the input saved for backward.
    pub(super) fn forward_op(&mut self, x: View, n: usize) -> Result<Matmul> {
        check_batch("Linear::forward", n, self.n_max)?;
        let p = LinearFwd {
            x,
            w: self.w.value,
            b: self.b.value,
            y: self.y.slice(0, n * self.out),
            n,
            inp: self.inp,
            out: self.out,
            relu: self.relu,
        }
        .matmul();
        self.x = Some(x);
        self.n = n;
        Ok(p)
    }

    /// Parameter gradients (`acc` adds) and, if `want_dx` (and built with `need_dx`), the input
    /// gradient, overwritten.
    pub fn backward<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        dy: View,
        acc: bool,
        want_dx: bool,
    ) -> Result<Option<View>> {
        self.backward_with(b, dy, Some(acc), want_dx, None)
    }

    /// `grads`: None leaves the parameter gradients alone (a path that only carries the gradient
    /// through the layer, such as the actor's through the critic's Q heads); Some(acc) as backward.
    /// `mask`: the output of a ReLU before this layer, whose gradient dx becomes (in the same
    /// kernel).
    pub fn backward_with<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        dy: View,
        grads: Option<bool>,
        want_dx: bool,
        mask: Option<View>,
    ) -> Result<Option<View>> {
        let (dx, dw) = self.backward_ops(dy, grads, want_dx, mask)?;
        for p in [dx, dw].into_iter().flatten() {
            b.matmul(p)?;
        }
        Ok(dx.map(|p| p.c))
    }

    /// backward_with's matmuls, in order: the input gradient's (its output is dx) and the
    /// parameter gradients'.
    pub(super) fn backward_ops(
        &self,
        dy: View,
        grads: Option<bool>,
        want_dx: bool,
        mask: Option<View>,
    ) -> Result<(Option<Matmul>, Option<Matmul>)> {
        let x = saved("Linear::backward", self.x)?;
        let n = self.n;
        let dx = if want_dx {
            let dx = self.dx.ok_or_else(|| crate::Error::Shape {
                op: "Linear::backward",
                msg: "input gradient asked of a layer built without one".into(),
            })?;
            Some(dx.slice(0, n * self.inp))
        } else {
            None
        };
        let p = LinearBwd {
            x,
            w: self.w.value,
            dy,
            dx,
            dw: self.w.grad,
            db: self.b.grad,
            n,
            inp: self.inp,
            out: self.out,
            acc: grads.unwrap_or(false),
        };
        let (dx_op, dw_op) = p.matmuls();
        // dx is overwritten whatever acc is, and leaves through the mask.
        let dx_op = dx_op.map(|m| Matmul {
            acc: false,
            epilogue: mask.map_or(Epilogue::None, Epilogue::ReluMask),
            ..m
        });
        Ok((dx_op, grads.map(|_| dw_op)))
    }
}
