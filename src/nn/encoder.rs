//! `PixelEncoder`: the convolutional encoder of RAD / PCR (convs, fc, LayerNorm, optional tanh).
use super::*;

/// The encoder's configuration. Pixels: `convs = 4` over `c_in x size x size`. State vectors:
/// `convs = 0`, `c_in` = the state size and `size = 1`, so the encoder is the fc + LayerNorm head
/// alone (the same tensors, losses and tying rules as the pixel path, minus the convs).
#[derive(Clone, Copy, Debug, PartialEq)]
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
    /// The conv weights' initialisation: [`EncoderConfig::RAD_CONV_INIT`] unless set.
    pub conv_init: Init,
}

impl EncoderConfig {
    pub const STRIDES: [usize; 4] = [2, 1, 1, 1];
    /// RAD's conv init: delta-orthogonal at the ReLU gain.
    pub const RAD_CONV_INIT: Init = Init::DeltaOrthogonal { gain: RELU_GAIN };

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
            conv_init: Self::RAD_CONV_INIT,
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
            conv_init: Self::RAD_CONV_INIT,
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
    pub(super) conv_grads: bool,
    pub(super) tanh: Option<(View, View)>,
    pub(super) detached: bool,
    pub(super) n: usize,
}

impl PixelEncoder {
    /// Registers the convs only (a network that owns them).
    pub fn register_convs(spec: &mut ParamSpec, name: &str, cfg: &EncoderConfig) -> Result<()> {
        for (i, s) in cfg.conv_shapes(1).iter().enumerate() {
            let name = format!("{name}.conv{i}");
            Conv2d::register(spec, &name, s.c_in, s.c_out, cfg.conv_init)?;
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

    pub(super) fn head<B: Ops + ?Sized>(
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
