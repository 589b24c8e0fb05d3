//! Layers from ops, written once against the backend traits (docs/design.md#written-once), over
//! flat parameter buffers (docs/design.md#flat-parameters), with explicit backward and activations
//! allocated at construction (docs/design.md#explicit-backward-no-allocation-in-the-loop).
//!
//! Each layer registers its
//! tensors in a [`ParamSpec`] (`register`), is built from a [`ParamSet`] (`new`, which allocates its
//! activation buffers for a maximum batch, once), and then runs `forward` and `backward` on any batch
//! up to that maximum without allocating. `forward` saves what `backward` needs (its input view and
//! its own outputs: the input's contents must stay as they were until the backward); `backward`
//! writes the parameter gradients (`acc`: add instead of overwrite) and, when asked, the input
//! gradient into a buffer the layer owns.
mod conv2d;
mod encoder;
mod layernorm;
mod linear;
mod mlp;
pub mod params;

pub use conv2d::Conv2d;
pub use encoder::{EncoderConfig, PixelEncoder};
pub use layernorm::LayerNorm;
pub use linear::Linear;
pub use mlp::{Mlp, MlpShape};
pub use params::{orthogonal, Entry, Init, Kind, Param, ParamSet, ParamSpec};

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
