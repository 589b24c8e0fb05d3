//! Flat parameter storage: one buffer each of parameters, gradients and Adam moments per network,
//! with a table of named ranges (as llm.c keeps them). Layers register their tensors in a
//! [`ParamSpec`] at start-up; [`ParamSet::new`] allocates the four buffers and writes the initial
//! values; layers are then built from the set, holding [`Param`] views into it. A tied tensor (the
//! actor's convs are the critic's) is a layer built from another network's set: the same views, no copy.
use crate::backend::{Backend, Buf, Range, View};
use crate::error::ensure;
use crate::Result;
use rand::{RngExt, SeedableRng};

/// What a tensor is: decides its Adam / EMA treatment and its initialisation family.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Weight,
    Bias,
    Gain,
}

/// How a tensor's initial values are drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Every element the same value (bias 0, LayerNorm gain 1).
    Const(f32),
    /// A `[rows, cols]` matrix (shape's first axis is rows, the rest flattened) with orthonormal rows
    /// (rows <= cols) or columns (rows > cols), times `gain`.
    Orthogonal { gain: f32 },
    /// A `[c_out, c_in, k, k]` conv weight: zero except the centre tap, which is an orthogonal
    /// `[c_out, c_in]` matrix times `gain`.
    DeltaOrthogonal { gain: f32 },
    /// Each element uniform in `[lo, hi)` (CURL's W: `torch.rand`, [0, 1)).
    Uniform { lo: f32, hi: f32 },
}

/// One named range of a network's flat buffers.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub name: String,
    pub off: usize,
    pub len: usize,
    pub shape: Vec<usize>,
    pub kind: Kind,
    pub init: Init,
}

/// The table of a network's tensors, filled by the layers' `register` functions.
#[derive(Clone, Debug, Default)]
pub struct ParamSpec {
    entries: Vec<Entry>,
    total: usize,
}

impl ParamSpec {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a tensor; names are unique within a network.
    pub fn add(&mut self, name: &str, shape: &[usize], kind: Kind, init: Init) -> Result<()> {
        ensure("ParamSpec::add", self.find(name).is_none(), || {
            format!("tensor {name} is registered twice")
        })?;
        let len: usize = shape.iter().product();
        ensure("ParamSpec::add", len > 0, || {
            format!("tensor {name} has shape {shape:?} with no elements")
        })?;
        self.entries.push(Entry {
            name: name.to_string(),
            off: self.total,
            len,
            shape: shape.to_vec(),
            kind,
            init,
        });
        self.total += len;
        Ok(())
    }

    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// Elements in all tensors together.
    pub fn total(&self) -> usize {
        self.total
    }

    pub fn find(&self, name: &str) -> Option<&Entry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// The initial values of every tensor, in one flat vector; deterministic per seed. Each tensor
    /// draws from its own stream, seeded by `seed` and its name, so registering another tensor
    /// changes no other tensor's values.
    pub fn init_values(&self, seed: u64) -> Vec<f32> {
        let mut out = vec![0.0f32; self.total];
        for e in &self.entries {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ fnv1a(&e.name));
            let dst = &mut out[e.off..e.off + e.len];
            match e.init {
                Init::Const(c) => dst.fill(c),
                Init::Uniform { lo, hi } => {
                    for d in dst.iter_mut() {
                        *d = rng.random_range(lo..hi);
                    }
                }
                Init::Orthogonal { gain } => {
                    let rows = e.shape[0];
                    let cols = e.len / rows;
                    let q = orthogonal(&mut rng, rows, cols);
                    for (d, v) in dst.iter_mut().zip(&q) {
                        *d = (gain as f64 * v) as f32;
                    }
                }
                Init::DeltaOrthogonal { gain } => {
                    let (c_out, c_in, kh, kw) = (e.shape[0], e.shape[1], e.shape[2], e.shape[3]);
                    let q = orthogonal(&mut rng, c_out, c_in);
                    dst.fill(0.0);
                    let taps = kh * kw;
                    let centre = (kh / 2) * kw + kw / 2;
                    for o in 0..c_out {
                        for i in 0..c_in {
                            dst[(o * c_in + i) * taps + centre] =
                                (gain as f64 * q[o * c_in + i]) as f32;
                        }
                    }
                }
            }
        }
        out
    }
}

/// A `[rows, cols]` matrix, row-major, with orthonormal rows (rows <= cols) or orthonormal columns
/// (rows > cols): a Gaussian matrix's Q factor with the signs of R's diagonal taken out, as PyTorch's
/// `orthogonal_` does. Gram-Schmidt twice over (CGS2) in f64 on the tall orientation.
pub fn orthogonal(rng: &mut impl rand::Rng, rows: usize, cols: usize) -> Vec<f64> {
    // Work on a tall [long, short] matrix stored column by column: `short` vectors of length `long`.
    let (long, short) = (rows.max(cols), rows.min(cols));
    let mut vecs: Vec<Vec<f64>> = (0..short)
        .map(|_| (0..long).map(|_| normal(rng)).collect())
        .collect();
    for j in 0..short {
        let (done, rest) = vecs.split_at_mut(j);
        let v = &mut rest[0];
        for _pass in 0..2 {
            for q in done.iter() {
                let d = dot(q, v);
                for (x, a) in v.iter_mut().zip(q) {
                    *x -= d * a;
                }
            }
        }
        // Dividing by the (positive) norm makes R's diagonal positive: the sign fix is built in.
        let norm = dot(v, v).sqrt();
        for x in v.iter_mut() {
            *x /= norm;
        }
    }
    let mut out = vec![0.0; rows * cols];
    for (j, v) in vecs.iter().enumerate() {
        for (i, &x) in v.iter().enumerate() {
            if rows >= cols {
                out[i * cols + j] = x; // column j of a tall matrix
            } else {
                out[j * cols + i] = x; // row j of a wide matrix
            }
        }
    }
    out
}

/// A dot product with 8 independent partial sums, so it vectorises (a plain fold is a serial
/// chain of f64 adds); deterministic for a given length.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// FNV-1a of a tensor name: a stable, platform-independent stream id.
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A standard normal draw (Box-Muller).
fn normal(rng: &mut impl rand::Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A tensor's value and gradient views.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Param {
    pub value: View,
    pub grad: View,
}

/// A network's four flat buffers and its table.
pub struct ParamSet {
    spec: ParamSpec,
    pub params: Buf,
    pub grads: Buf,
    pub adam_m: Buf,
    pub adam_v: Buf,
}

impl ParamSet {
    /// Allocates the buffers, writes the initial parameters (drawn from `seed`) and zeroes the
    /// gradients and moments.
    pub fn new<B: Backend + ?Sized>(b: &mut B, spec: ParamSpec, seed: u64) -> Result<Self> {
        ensure("ParamSet::new", spec.total() > 0, || {
            "no tensors registered".into()
        })?;
        let values = spec.init_values(seed);
        Self::with_values(b, spec, &values)
    }

    /// A set of `spec` holding `values`, with zero gradients and Adam moments.
    fn with_values<B: Backend + ?Sized>(
        b: &mut B,
        spec: ParamSpec,
        values: &[f32],
    ) -> Result<Self> {
        let n = spec.total();
        let params = b.alloc_f32(n)?;
        b.write(params.view(), values)?;
        let (grads, adam_m, adam_v) = (b.zeros(n)?, b.zeros(n)?, b.zeros(n)?);
        Ok(Self {
            spec,
            params,
            grads,
            adam_m,
            adam_v,
        })
    }

    /// A set with `other`'s table and current parameter values (a target network's start), zero
    /// gradients and moments; copies instead of re-running the init.
    pub fn copy_of<B: Backend + ?Sized>(b: &mut B, other: &ParamSet) -> Result<Self> {
        let values = b.read(other.params.view())?;
        Self::with_values(b, other.spec.clone(), &values)
    }

    pub fn spec(&self) -> &ParamSpec {
        &self.spec
    }

    pub fn entry(&self, name: &str) -> Result<&Entry> {
        self.spec.find(name).ok_or_else(|| crate::Error::Shape {
            op: "ParamSet",
            msg: format!("no tensor named {name}"),
        })
    }

    /// The value and gradient views of a tensor, checked against the shape the layer expects.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Param> {
        let e = self.entry(name)?;
        ensure("ParamSet::get", e.shape == shape, || {
            format!("tensor {name} has shape {:?}, expected {shape:?}", e.shape)
        })?;
        Ok(Param {
            value: self.params.slice(e.off, e.len),
            grad: self.grads.slice(e.off, e.len),
        })
    }

    /// Every tensor whose name starts with `prefix` as an optimiser range with `value` (a learning
    /// rate or tau). Consecutive tensors merge into one range.
    pub fn ranges(&self, prefix: &str, value: f32) -> Vec<Range> {
        let mut out: Vec<Range> = Vec::new();
        for e in self
            .spec
            .entries
            .iter()
            .filter(|e| e.name.starts_with(prefix))
        {
            match out.last_mut() {
                Some(r) if r.off + r.len == e.off && r.value == value => r.len += e.len,
                _ => out.push(Range {
                    off: e.off,
                    len: e.len,
                    value,
                }),
            }
        }
        out
    }
}
