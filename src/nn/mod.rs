//! Layers from ops (principle 1: written once against the backend traits) over flat parameter
//! buffers (principle 2), with explicit backward and activations allocated at construction
//! (principle 5).
pub mod layers;
pub mod params;

pub use layers::{
    Conv2d, EncoderConfig, LayerNorm, Linear, Mlp, MlpShape, PixelEncoder, RELU_GAIN,
};
pub use params::{orthogonal, Entry, Init, Kind, Param, ParamSet, ParamSpec};
