//! Layers composed from the backend ops, written once against [`Ops`]. Each layer registers its
//! tensors in a [`ParamSpec`] (`register`), is built from a [`ParamSet`] (`new`, which allocates its
//! activation buffers for a maximum batch, once), and then runs `forward` and `backward` on any batch
//! up to that maximum without allocating. `forward` saves what `backward` needs (its input view and
//! its own outputs: the input's contents must stay as they were until the backward); `backward` writes the parameter gradients (`acc`: add instead of overwrite) and,
//! when asked, the input gradient into a buffer the layer owns.
use super::params::{Init, Kind, Param, ParamSet, ParamSpec};
use crate::backend::{
    Conv2dBwd, Conv2dFwd, Conv2dShape, Epilogue, LayerNormBwd, LayerNormFwd, LinearBwd, LinearFwd,
    Matmul, Ops, View,
};
use crate::error::ensure;
use crate::Result;

/// The ReLU gain of the conv init.
pub const RELU_GAIN: f32 = std::f32::consts::SQRT_2;

fn alloc<B: Ops + ?Sized>(b: &mut B, len: usize) -> Result<View> {
    Ok(b.alloc_f32(len)?.view())
}

fn check_batch(op: &'static str, n: usize, n_max: usize) -> Result<()> {
    ensure(op, n > 0 && n <= n_max, || {
        format!("batch {n}, the layer was built for 1..={n_max}")
    })
}

fn saved(op: &'static str, v: Option<View>) -> Result<View> {
    v.ok_or_else(|| crate::Error::Shape {
        op,
        msg: "backward before forward".into(),
    })
}

/// `y[n, out] = x[n, inp] w[out, inp]^T + b`.
pub struct Linear {
    pub w: Param,
    pub b: Param,
    pub inp: usize,
    pub out: usize,
    n_max: usize,
    y: View,
    dx: Option<View>,
    pub(crate) x: Option<View>,
    n: usize,
    /// ReLU the output in the same kernel (an Mlp's hidden layers).
    relu: bool,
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
    fn with_buffers(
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
    fn forward_op(&mut self, x: View, n: usize) -> Result<Matmul> {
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
    fn backward_ops(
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
    fn dims(&self) -> Vec<usize> {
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
    n: usize,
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
fn run_all<B: Ops + ?Sized>(b: &mut B, ops: &[Matmul]) -> Result<()> {
    match ops {
        [p, q] => b.matmul_pair([*p, *q]),
        _ => ops.iter().try_for_each(|p| b.matmul(*p)),
    }
}

/// Per-row LayerNorm over `f` features, with gain and bias.
pub struct LayerNorm {
    pub gain: Param,
    pub bias: Param,
    pub f: usize,
    n_max: usize,
    y: View,
    mean: View,
    rstd: View,
    dx: View,
    x: Option<View>,
    n: usize,
}

impl LayerNorm {
    /// `name.gain` (one) and `name.bias` (zero).
    pub fn register(spec: &mut ParamSpec, name: &str, f: usize) -> Result<()> {
        spec.add(&format!("{name}.gain"), &[f], Kind::Gain, Init::Const(1.0))?;
        spec.add(&format!("{name}.bias"), &[f], Kind::Bias, Init::Const(0.0))
    }

    pub fn new<B: Ops + ?Sized>(
        b: &mut B,
        set: &ParamSet,
        name: &str,
        f: usize,
        n_max: usize,
    ) -> Result<Self> {
        // The forward's three outputs in one buffer: one dispatch writes them all on the GPU.
        let out = alloc(b, n_max * (f + 2))?;
        Ok(Self {
            gain: set.get(&format!("{name}.gain"), &[f])?,
            bias: set.get(&format!("{name}.bias"), &[f])?,
            f,
            n_max,
            y: out.slice(0, n_max * f),
            mean: out.slice(n_max * f, n_max),
            rstd: out.slice(n_max * (f + 1), n_max),
            dx: alloc(b, n_max * f)?,
            x: None,
            n: 0,
        })
    }

    pub fn forward<B: Ops + ?Sized>(&mut self, b: &mut B, x: View, n: usize) -> Result<View> {
        check_batch("LayerNorm::forward", n, self.n_max)?;
        let y = self.y.slice(0, n * self.f);
        b.layernorm_fwd(LayerNormFwd {
            x,
            gain: self.gain.value,
            bias: self.bias.value,
            y,
            mean: self.mean.slice(0, n),
            rstd: self.rstd.slice(0, n),
            n,
            f: self.f,
        })?;
        self.x = Some(x);
        self.n = n;
        Ok(y)
    }

    /// The last forward's output buffer, first `n` rows.
    pub fn output(&self, n: usize) -> View {
        self.y.slice(0, n * self.f)
    }

    /// Gain and bias gradients (`acc` adds) and the input gradient (overwritten).
    pub fn backward<B: Ops + ?Sized>(&mut self, b: &mut B, dy: View, acc: bool) -> Result<View> {
        let x = saved("LayerNorm::backward", self.x)?;
        let n = self.n;
        let dx = self.dx.slice(0, n * self.f);
        b.layernorm_bwd(LayerNormBwd {
            x,
            gain: self.gain.value,
            mean: self.mean.slice(0, n),
            rstd: self.rstd.slice(0, n),
            dy,
            dx,
            dgain: self.gain.grad,
            dbias: self.bias.grad,
            n,
            f: self.f,
            acc,
        })?;
        Ok(dx)
    }
}

/// 3x3 convolution, no padding, stride 1 or 2, then ReLU: the encoder's layer. The ReLU runs inside
/// the conv's forward, so `y` is the activation and the pre-activation is never stored; the
/// backward takes the activation's gradient.
pub struct Conv2d {
    pub w: Param,
    pub b: Param,
    /// The shape at the maximum batch.
    pub shape: Conv2dShape,
    y: View,
    /// Whether backward may run.
    grads: bool,
    dx: Option<View>,
    x: Option<View>,
    n: usize,
}

impl Conv2d {
    /// `name.w` (delta-orthogonal, ReLU gain) and `name.b` (zero).
    pub fn register(spec: &mut ParamSpec, name: &str, c_in: usize, c_out: usize) -> Result<()> {
        spec.add(
            &format!("{name}.w"),
            &[c_out, c_in, 3, 3],
            Kind::Weight,
            Init::DeltaOrthogonal { gain: RELU_GAIN },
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

    fn at(&self, n: usize) -> Conv2dShape {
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

/// The encoder's configuration. Pixels: `convs = 4` over `c_in x size x size`. State vectors:
/// `convs = 0`, `c_in` = the state size and `size = 1`, so the encoder is the fc + LayerNorm head
/// alone (the same tensors, losses and tying rules as the pixel path, minus the convs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EncoderConfig {
    /// Input channels (3 stacked RGB frames: 9; or the state size).
    pub c_in: usize,
    /// Input height and width (1 for state vectors).
    pub size: usize,
    pub filters: usize,
    pub feature_dim: usize,
    /// tanh after the LayerNorm (off in RAD/CURL/PCR).
    pub tanh: bool,
    /// Conv layers: 4 (pixels) or 0 (state).
    pub convs: usize,
}

impl EncoderConfig {
    pub const STRIDES: [usize; 4] = [2, 1, 1, 1];

    /// The pixel encoder of RAD/PCR: 4 convs over `c_in x size x size`.
    pub fn pixels(
        c_in: usize,
        size: usize,
        filters: usize,
        feature_dim: usize,
        tanh: bool,
    ) -> Self {
        Self {
            c_in,
            size,
            filters,
            feature_dim,
            tanh,
            convs: 4,
        }
    }

    /// fc + LayerNorm over a state vector.
    pub fn state(dim: usize, feature_dim: usize, tanh: bool) -> Self {
        Self {
            c_in: dim,
            size: 1,
            filters: 0,
            feature_dim,
            tanh,
            convs: 0,
        }
    }

    pub fn conv_shapes(&self, n: usize) -> Vec<Conv2dShape> {
        let (mut c_in, mut h) = (self.c_in, self.size);
        Self::STRIDES[..self.convs]
            .iter()
            .map(|&stride| {
                let s = Conv2dShape {
                    n,
                    c_in,
                    h,
                    w: h,
                    c_out: self.filters,
                    stride,
                };
                c_in = self.filters;
                h = s.ho();
                s
            })
            .collect()
    }

    /// Input elements per sample.
    pub fn input_len(&self) -> usize {
        self.c_in * self.size * self.size
    }

    /// Features after flattening the last conv (the input itself when there are none).
    pub fn flat(&self) -> usize {
        match self.conv_shapes(1).last() {
            Some(s) => s.c_out * s.ho() * s.wo(),
            None => self.input_len(),
        }
    }
}

/// Convs (3x3, strides 2,1,1,1, ReLU), flatten, fc -> F, LayerNorm, optional tanh. Its tensors are
/// `name.conv{0..4}.{w,b}`, `name.fc.{w,b}`, `name.ln.{gain,bias}`; the convs may come from another
/// network's set (the actor's encoder uses the critic's convs).
pub struct PixelEncoder {
    pub cfg: EncoderConfig,
    pub convs: Vec<Conv2d>,
    pub fc: Linear,
    pub ln: LayerNorm,
    /// Whether backward can reach the convs.
    conv_grads: bool,
    tanh: Option<(View, View)>,
    detached: bool,
    n: usize,
}

impl PixelEncoder {
    /// Registers the convs only (a network that owns them).
    pub fn register_convs(spec: &mut ParamSpec, name: &str, cfg: &EncoderConfig) -> Result<()> {
        for (i, s) in cfg.conv_shapes(1).iter().enumerate() {
            Conv2d::register(spec, &format!("{name}.conv{i}"), s.c_in, s.c_out)?;
        }
        Ok(())
    }

    /// Registers the fc and LayerNorm only (the actor's head over tied convs).
    pub fn register_head(spec: &mut ParamSpec, name: &str, cfg: &EncoderConfig) -> Result<()> {
        Linear::register(spec, &format!("{name}.fc"), cfg.flat(), cfg.feature_dim)?;
        LayerNorm::register(spec, &format!("{name}.ln"), cfg.feature_dim)
    }

    /// Registers the whole encoder.
    pub fn register(spec: &mut ParamSpec, name: &str, cfg: &EncoderConfig) -> Result<()> {
        Self::register_convs(spec, name, cfg)?;
        Self::register_head(spec, name, cfg)
    }

    /// An encoder whose convs and head both live in `set`; `conv_grads`: whether backward can
    /// reach the convs (false for a target encoder or an encoder only ever run detached).
    pub fn new<B: Ops + ?Sized>(
        b: &mut B,
        set: &ParamSet,
        name: &str,
        cfg: EncoderConfig,
        n_max: usize,
        conv_grads: bool,
    ) -> Result<Self> {
        Self::with_convs_from(b, (set, name), (set, name), cfg, n_max, conv_grads)
    }

    /// An encoder whose convs are `conv_name`'s in `conv_set` (views into that set's buffers, not a
    /// copy) and whose fc and LayerNorm are `head_name`'s in `head_set`.
    pub fn with_convs_from<B: Ops + ?Sized>(
        b: &mut B,
        (conv_set, conv_name): (&ParamSet, &str),
        (head_set, head_name): (&ParamSet, &str),
        cfg: EncoderConfig,
        n_max: usize,
        conv_grads: bool,
    ) -> Result<Self> {
        let mut convs = Vec::new();
        for (i, s) in cfg.conv_shapes(n_max).into_iter().enumerate() {
            // The first conv's input is the observation: no gradient.
            convs.push(Conv2d::new(
                b,
                conv_set,
                &format!("{conv_name}.conv{i}"),
                s,
                conv_grads,
                i > 0,
            )?);
        }
        let fc = Linear::new(
            b,
            head_set,
            &format!("{head_name}.fc"),
            cfg.flat(),
            cfg.feature_dim,
            n_max,
            conv_grads && cfg.convs > 0,
        )?;
        let ln = LayerNorm::new(
            b,
            head_set,
            &format!("{head_name}.ln"),
            cfg.feature_dim,
            n_max,
        )?;
        let tanh = if cfg.tanh {
            Some((
                alloc(b, n_max * cfg.feature_dim)?,
                alloc(b, n_max * cfg.feature_dim)?,
            ))
        } else {
            None
        };
        Ok(Self {
            cfg,
            convs,
            fc,
            ln,
            conv_grads,
            tanh,
            detached: true,
            n: 0,
        })
    }

    /// `x[n, c_in, size, size]` -> `z[n, F]`. `detach`: the following backward stops at the fc's
    /// input (the convs get no gradient), as the actor's and the critic target's paths need.
    pub fn forward<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        x: View,
        n: usize,
        detach: bool,
    ) -> Result<View> {
        ensure(
            "PixelEncoder::forward",
            detach || self.conv_grads || self.convs.is_empty(),
            || {
                "a gradient through the convs asked of an encoder built without conv gradients"
                    .into()
            },
        )?;
        let mut h = x;
        for c in self.convs.iter_mut() {
            h = c.forward(b, h, n)?;
        }
        self.head(b, h, n, detach)
    }

    /// The flattened conv features of the last forward (the input itself without convs).
    pub fn features(&self) -> Result<View> {
        let x = self.fc.x.ok_or_else(|| crate::Error::Shape {
            op: "PixelEncoder::features",
            msg: "features before forward".into(),
        })?;
        Ok(x)
    }

    /// fc, LayerNorm (and tanh) over conv features computed elsewhere: an encoder whose convs are
    /// tied to another's runs only its head when that other has just run the convs on the same
    /// input ([`PixelEncoder::features`]). Detached: the backward stops at the fc's input.
    pub fn forward_head<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        flat: View,
        n: usize,
    ) -> Result<View> {
        self.head(b, flat, n, true)
    }

    fn head<B: Ops + ?Sized>(
        &mut self,
        b: &mut B,
        h: View,
        n: usize,
        detach: bool,
    ) -> Result<View> {
        let f = self.fc.forward(b, h, n)?;
        let mut z = self.ln.forward(b, f, n)?;
        if let Some((t, _)) = self.tanh {
            let t = t.slice(0, z.len);
            b.tanh_fwd(z, t)?;
            z = t;
        }
        self.detached = detach;
        self.n = n;
        Ok(z)
    }

    /// Lets the next backward reach the convs after a detached forward: for a caller that knows
    /// this encoder's saved activations are still those of its current weights and input, so
    /// the same forward need not run again. Returns the output of that forward.
    pub fn reattach(&mut self) -> Result<View> {
        ensure(
            "PixelEncoder::reattach",
            self.conv_grads || self.convs.is_empty(),
            || "an encoder built without conv gradients".into(),
        )?;
        ensure("PixelEncoder::reattach", self.n > 0, || {
            "reattach before forward".into()
        })?;
        self.detached = false;
        Ok(self.output(self.n))
    }

    /// The last forward's output buffer, first `n` rows.
    pub fn output(&self, n: usize) -> View {
        match self.tanh {
            Some((t, _)) => t.slice(0, n * self.cfg.feature_dim),
            None => self.ln.output(n),
        }
    }

    /// Gradients of the head (and, unless the forward was detached, the convs); `acc` adds to the
    /// parameter gradients. The input is the observation and takes no gradient.
    pub fn backward<B: Ops + ?Sized>(&mut self, b: &mut B, dz: View, acc: bool) -> Result<()> {
        let mut d = dz;
        if let Some((t, dt)) = self.tanh {
            let dt = dt.slice(0, dz.len);
            b.tanh_bwd(t.slice(0, dz.len), dz, dt, false)?;
            d = dt;
        }
        let dfc = self.ln.backward(b, d, acc)?;
        let through = !self.detached && !self.convs.is_empty();
        // Each gradient leaves its kernel already through the ReLU of the conv it flows into.
        let mask = |convs: &[Conv2d], i: usize| (i > 0).then(|| convs[i - 1].output());
        let last_mask = mask(&self.convs, self.convs.len()).filter(|_| through);
        let dflat = self
            .fc
            .backward_with(b, dfc, Some(acc), through, last_mask)?;
        let Some(mut dy) = dflat else {
            return Ok(());
        };
        for i in (0..self.convs.len()).rev() {
            let m = mask(&self.convs, i);
            match self.convs[i].backward(b, dy, acc, i > 0, m)? {
                Some(dx) => dy = dx,
                None => break,
            }
        }
        Ok(())
    }
}
