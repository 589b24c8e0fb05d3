//! The op set the agent needs, as traits with two implementations: `gpu` (wgpu compute shaders) and
//! `cpu` (plain Rust, generic over f32/f64, the reference for tests).
//!
//! Tensors are `View`s into backend-owned buffers: a buffer id, an element offset and a length, so a
//! network's parameters can live in one flat buffer and each layer takes a range of it. All shapes are
//! row-major, batch first. Ops that write gradients take `acc`: false overwrites, true adds (beta = 1),
//! which is how two consumers of one activation sum their gradients.
pub mod cpu;
pub mod gpu;

mod conv;
mod linear;
mod loss;
mod nn;
mod optim;
mod random;
mod reduce;
mod rl;

pub use conv::{Conv2dBwd, Conv2dFwd, Conv2dOps, Conv2dShape};
pub use linear::{Epilogue, LinearBwd, LinearFwd, LinearOps, Matmul, MatmulShape};
pub use loss::{CosineBwd, InfoNceBwd, InfoNceFwd, InfoNceScratch, LossOps};
pub use nn::{Cols, LayerNormBwd, LayerNormFwd, NnOps, LAYERNORM_EPS};
pub use optim::{AdamParams, AdamViews, OptimOps, Range, MAX_RANGES};
pub use random::{draw, pcg, randn_value, stream};
pub use reduce::{Axes, ReduceOps};
pub use rl::{
    AugmentMode, AugmentShape, FrameChunks, Min2Bwd, PolicyBwd, PolicyFwd, RlOps, SampleBatch,
    SampleShape, Squash, TdTarget, Temperature, CROP_MARGIN, LOG_STD_MAX, LOG_STD_MIN, SHIFT_PAD,
    SQUASH_EPS, TRANSLATE_PAD,
};

use crate::Result;

/// Element type of a buffer. Frames are uint8 packed four to a u32.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    F32,
    U32,
}

/// A backend-owned buffer. Cheap to copy; freed with the backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Buf {
    pub(crate) id: u32,
    pub(crate) len: usize,
    pub(crate) dtype: DType,
}

/// A contiguous range of a buffer, in elements.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct View {
    pub(crate) buf: Buf,
    pub off: usize,
    pub len: usize,
}

impl Buf {
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn dtype(&self) -> DType {
        self.dtype
    }
    /// The whole buffer.
    pub fn view(&self) -> View {
        View {
            buf: *self,
            off: 0,
            len: self.len,
        }
    }
    /// Elements `off..off + len`. Panics if out of range: ranges come from layer tables built at start-up.
    pub fn slice(&self, off: usize, len: usize) -> View {
        assert!(
            off + len <= self.len,
            "slice {off}+{len} out of a buffer of {}",
            self.len
        );
        View {
            buf: *self,
            off,
            len,
        }
    }
}

impl View {
    pub fn buf(&self) -> Buf {
        self.buf
    }
    /// A sub-range of this view.
    pub fn slice(&self, off: usize, len: usize) -> View {
        assert!(
            off + len <= self.len,
            "slice {off}+{len} out of a view of {}",
            self.len
        );
        View {
            buf: self.buf,
            off: self.off + off,
            len,
        }
    }
}

impl From<Buf> for View {
    fn from(b: Buf) -> View {
        b.view()
    }
}

/// Memory and synchronisation: what every backend provides besides the ops.
pub trait Backend {
    /// A short description: "cpu" or "gpu:<adapter name>".
    fn describe(&self) -> String;
    fn alloc(&mut self, len: usize, dtype: DType) -> Result<Buf>;
    fn write(&mut self, dst: View, data: &[f32]) -> Result<()>;
    fn write_u32(&mut self, dst: View, data: &[u32]) -> Result<()>;
    fn read(&mut self, src: View) -> Result<Vec<f32>>;
    fn read_u32(&mut self, src: View) -> Result<Vec<u32>>;
    /// Sets every element of `dst` to `value` (on the GPU, recorded like an op).
    fn fill(&mut self, dst: View, value: f32) -> Result<()>;
    /// Submits recorded work and waits for it (a no-op on the CPU).
    fn sync(&mut self) -> Result<()>;
    /// Bytes moved host to device (writes) and device to host (reads) so far.
    fn traffic(&self) -> (u64, u64);
    /// Bytes of every buffer allocated so far (none is freed before the backend is dropped).
    fn allocated_bytes(&self) -> u64;
    /// Kernel dispatches recorded so far (`None` where ops are not dispatched: the CPU).
    fn dispatches(&self) -> Option<u64> {
        None
    }
    /// The most bytes one buffer may hold and be bound whole (the GPU's buffer and storage-binding
    /// limits; no limit on the CPU).
    fn max_binding_bytes(&self) -> u64 {
        u64::MAX
    }
    /// Starts the work recorded so far without waiting for it (a no-op where ops run at once).
    fn flush(&mut self) -> Result<()> {
        Ok(())
    }

    fn alloc_f32(&mut self, len: usize) -> Result<Buf> {
        self.alloc(len, DType::F32)
    }
    /// An f32 buffer of zeros (gradients, moments, accumulators).
    fn zeros(&mut self, len: usize) -> Result<Buf> {
        let x = self.alloc_f32(len)?;
        self.fill(x.view(), 0.0)?;
        Ok(x)
    }
    /// Allocates and uploads.
    fn upload(&mut self, data: &[f32]) -> Result<Buf> {
        let b = self.alloc(data.len(), DType::F32)?;
        self.write(b.view(), data)?;
        Ok(b)
    }
    fn upload_u32(&mut self, data: &[u32]) -> Result<Buf> {
        let b = self.alloc(data.len(), DType::U32)?;
        self.write_u32(b.view(), data)?;
        Ok(b)
    }
}

/// Every op family together: what `nn/`, `agent/` and `train.rs` are written against.
pub trait Ops:
    Backend + LinearOps + Conv2dOps + NnOps + LossOps + ReduceOps + RlOps + OptimOps
{
}
impl<T: Backend + LinearOps + Conv2dOps + NnOps + LossOps + ReduceOps + RlOps + OptimOps> Ops
    for T
{
}

pub fn check_len(op: &'static str, name: &str, v: View, want: usize) -> Result<()> {
    crate::error::ensure(op, v.len == want, || {
        format!("{name} has {} elements, expected {want}", v.len)
    })
}

pub fn check_dtype(op: &'static str, name: &str, v: View, want: DType) -> Result<()> {
    crate::error::ensure(op, v.buf.dtype == want, || {
        format!("{name} is {:?}, expected {want:?}", v.buf.dtype)
    })
}

pub(crate) fn check_f32(op: &'static str, views: &[(&str, View)]) -> Result<()> {
    views
        .iter()
        .try_for_each(|(name, v)| check_dtype(op, name, *v, DType::F32))
}

/// The buffer rules of every op: no output shares a buffer with an input (wgpu refuses read and
/// read_write of one buffer in a dispatch; the CPU backend takes outputs out while an op runs), and
/// outputs that share a buffer do not overlap (backends may write them through one binding, in any
/// order). Inputs may alias each other.
pub(crate) fn check_io(
    op: &'static str,
    ins: &[(&str, View)],
    outs: &[(&str, View)],
) -> Result<()> {
    for &(o, ov) in outs {
        for &(i, iv) in ins {
            crate::error::ensure(op, ov.buf != iv.buf, || {
                format!("output {o} shares a buffer with input {i}")
            })?;
        }
    }
    for (k, &(a, av)) in outs.iter().enumerate() {
        for &(b, bv) in &outs[k + 1..] {
            let overlap = av.buf == bv.buf
                && av.len > 0
                && bv.len > 0
                && av.off < bv.off + bv.len
                && bv.off < av.off + av.len;
            crate::error::ensure(op, !overlap, || format!("outputs {a} and {b} overlap"))?;
        }
    }
    Ok(())
}
