//! `Mlp`: Linear layers with ReLU between, the hidden activations fused into the matmuls.
use super::*;

/// An MLP's sizes: the one description both [`Mlp::register`] and [`Mlp::new`] take.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MlpShape {
    pub inp: usize,
    pub hidden: Vec<usize>,
    pub out: usize,
}

impl MlpShape {
    pub fn new(inp: usize, hidden: &[usize], out: usize) -> Self {
        Self {
            inp,
            hidden: hidden.to_vec(),
            out,
        }
    }

    /// Input, hidden and output sizes in order.
    pub(super) fn dims(&self) -> Vec<usize> {
        let mut d = vec![self.inp];
        d.extend_from_slice(&self.hidden);
        d.push(self.out);
        d
    }
}

/// Linear - ReLU - ... - Linear, hidden sizes given; no activation after the last layer. Each
/// ReLU runs in its layer's matmul, and its gradient in the next layer's input-gradient matmul.
pub struct Mlp {
    pub layers: Vec<Linear>,
    pub(super) n: usize,
}

impl Mlp {
    /// `name.0`, `name.1`, ... one Linear each.
    pub fn register(spec: &mut ParamSpec, name: &str, shape: &MlpShape) -> Result<()> {
        for (i, d) in shape.dims().windows(2).enumerate() {
            Linear::register(spec, &format!("{name}.{i}"), d[0], d[1])?;
        }
        Ok(())
    }

    /// The layers of `name` in `set` (registered with the same `shape`), for batches up to
    /// `n_max`; `need_dx`: whether backward can give the input gradient.
    pub fn new<B: Ops + ?Sized>(
        b: &mut B,
        set: &ParamSet,
        name: &str,
        shape: &MlpShape,
        n_max: usize,
        need_dx: bool,
    ) -> Result<Self> {
        let [net] = Self::new_many(b, set, [name], shape, n_max, need_dx)?;
        Ok(net)
    }

    /// Networks of one shape (the twin Q heads) whose layers keep their outputs and input
    /// gradients side by side in one buffer each, so that a backend can run a layer of all of
    /// them as one dispatch ([`Mlp::forward_all`]).
    pub fn new_many<B: Ops + ?Sized, const K: usize>(
        b: &mut B,
        set: &ParamSet,
        names: [&str; K],
        shape: &MlpShape,
        n_max: usize,
        need_dx: bool,
    ) -> Result<[Self; K]> {
        let dims = shape.dims();
        let last = dims.len() - 2;
        let mut nets: [Self; K] = std::array::from_fn(|_| Self {
            layers: Vec::new(),
            n: 0,
        });
        for (i, d) in dims.windows(2).enumerate() {
            let (inp, out) = (d[0], d[1]);
            let y = alloc(b, K * n_max * out)?;
            let dx = if i > 0 || need_dx {
                Some(alloc(b, K * n_max * inp)?)
            } else {
                None
            };
            for (j, (net, name)) in nets.iter_mut().zip(names).enumerate() {
                let mut l = Linear::with_buffers(
                    set,
                    &format!("{name}.{i}"),
                    (inp, out, n_max),
                    y.slice(j * n_max * out, n_max * out),
                    dx.map(|v| v.slice(j * n_max * inp, n_max * inp)),
                )?;
                l.relu = i < last;
                net.layers.push(l);
            }
        }
        Ok(nets)
    }

    pub fn forward<B: Ops + ?Sized>(&mut self, b: &mut B, x: View, n: usize) -> Result<View> {
        Ok(Self::forward_all(b, &mut [self], &[x], n)?[0])
    }

    /// The forward of each of `nets` (one shape) on its input, layer by layer: one
    /// [`LinearOps::matmul_pair`] a layer for two networks. Returns the outputs.
    pub fn forward_all<B: Ops + ?Sized>(
        b: &mut B,
        nets: &mut [&mut Mlp],
        x: &[View],
        n: usize,
    ) -> Result<Vec<View>> {
        let mut h = x.to_vec();
        for i in 0..nets[0].layers.len() {
            let ops = nets
                .iter_mut()
                .zip(&h)
                .map(|(net, &x)| net.layers[i].forward_op(x, n))
                .collect::<Result<Vec<_>>>()?;
            run_all(b, &ops)?;
            h = ops.iter().map(|p| p.c).collect();
        }
        for net in nets.iter_mut() {
            net.n = n;
        }
        Ok(h)
    }

    /// The parameter gradients of the last forward from `dy` (`acc` adds to them).
    pub fn backward<B: Ops + ?Sized>(&mut self, b: &mut B, dy: View, acc: bool) -> Result<()> {
        Self::backward_all(b, &mut [self], &[dy], Some(acc), false).map(|_| ())
    }

    /// As [`Mlp::backward`], and the input gradient it computed (built with `need_dx`).
    pub fn backward_dx<B: Ops + ?Sized>(&mut self, b: &mut B, dy: View, acc: bool) -> Result<View> {
        Ok(Self::backward_all(b, &mut [self], &[dy], Some(acc), true)?[0])
    }

    /// The input gradient alone, parameter gradients untouched (built with `need_dx`).
    pub fn backward_input<B: Ops + ?Sized>(&mut self, b: &mut B, dy: View) -> Result<View> {
        Ok(Self::backward_all(b, &mut [self], &[dy], None, true)?[0])
    }

    /// The backward of each of `nets` from its output gradient, layer by layer as
    /// [`Mlp::forward_all`]. `grads`: as [`Linear::backward_with`]; `want_dx`: return each
    /// network's input gradient (built with `need_dx`), else an empty list.
    pub fn backward_all<B: Ops + ?Sized>(
        b: &mut B,
        nets: &mut [&mut Mlp],
        dy: &[View],
        grads: Option<bool>,
        want_dx: bool,
    ) -> Result<Vec<View>> {
        let mut d = dy.to_vec();
        for i in (0..nets[0].layers.len()).rev() {
            let want = i > 0 || want_dx;
            let (mut dxs, mut dws) = (Vec::new(), Vec::new());
            for (net, &d) in nets.iter().zip(&d) {
                // The ReLU before layer i is layer i - 1's output.
                let mask = (i > 0).then(|| {
                    let prev = &net.layers[i - 1];
                    prev.y.slice(0, net.n * prev.out)
                });
                let (dx, dw) = net.layers[i].backward_ops(d, grads, want, mask)?;
                dxs.extend(dx);
                dws.extend(dw);
            }
            run_all(b, &dxs)?;
            run_all(b, &dws)?;
            if !want {
                return Ok(Vec::new());
            }
            d = dxs.iter().map(|p| p.c).collect();
        }
        Ok(d)
    }
}

/// `ops` in order: a pair as one [`LinearOps::matmul_pair`], anything else one by one.
pub(super) fn run_all<B: Ops + ?Sized>(b: &mut B, ops: &[Matmul]) -> Result<()> {
    match ops {
        [p, q] => b.matmul_pair([*p, *q]),
        _ => ops.iter().try_for_each(|p| b.matmul(*p)),
    }
}
