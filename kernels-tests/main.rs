//! Kernel tests: every op on the GPU against the CPU (f32, fresh random inputs, NaN-poisoned
//! outputs), and every CPU backward against central finite differences in f64.
mod common;
#[path = "../test-support/mod.rs"]
mod support;

mod conv2d;
mod encoder;
mod loss;
mod matmul;
mod nn;
mod nn_layers;
mod optim;
mod reduce;
mod rl;
mod runtime;
mod sample;
mod temperature;
