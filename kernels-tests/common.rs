//! Shared helpers: one GPU device for the whole test binary, seeded inputs, error measures, and
//! central finite differences.
#![allow(dead_code)]
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::backend::{Backend, Buf, View};
use rand::{RngExt, SeedableRng};

/// Relative error allowed between the GPU (f32) and the CPU (f32) result.
pub const GPU_TOL: f64 = 1e-4;
/// Relative error allowed between the CPU backward (f64) and central finite differences.
pub const FD_TOL: f64 = 1e-6;

pub use crate::support::gpu::gpu;

pub fn rng(seed: u64) -> rand::rngs::StdRng {
    rand::rngs::StdRng::seed_from_u64(seed)
}

/// Uniform in [-scale, scale).
pub fn randv(seed: u64, n: usize, scale: f64) -> Vec<f64> {
    let mut r = rng(seed);
    (0..n).map(|_| r.random_range(-scale..scale)).collect()
}

pub fn to32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

pub fn to64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Max-norm relative error `max |got - want| / max |want|`; infinite if `got` has a NaN or Inf
/// (so an element the kernel never wrote, left as the NaN poison, fails).
pub fn rel_err(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "length mismatch");
    if got.iter().any(|g| !g.is_finite()) {
        return f64::INFINITY;
    }
    let scale = want.iter().fold(0.0f64, |m, w| m.max(w.abs())).max(1e-30);
    got.iter()
        .zip(want)
        .fold(0.0f64, |m, (g, w)| m.max((g - w).abs()))
        / scale
}

#[track_caller]
pub fn assert_close(what: &str, got: &[f64], want: &[f64], tol: f64) {
    let e = rel_err(got, want);
    assert!(e <= tol, "{what}: relative error {e:e} > {tol:e}");
}

#[track_caller]
pub fn assert_close32(what: &str, got: &[f32], want: &[f32], tol: f64) {
    assert_close(what, &to64(got), &to64(want), tol)
}

/// Central differences of a scalar function at `x`, step `h`.
pub fn fd_grad(x: &[f64], h: f64, mut f: impl FnMut(&[f64]) -> f64) -> Vec<f64> {
    let mut x = x.to_vec();
    (0..x.len())
        .map(|i| {
            let x0 = x[i];
            x[i] = x0 + h;
            let fp = f(&x);
            x[i] = x0 - h;
            let fm = f(&x);
            x[i] = x0;
            (fp - fm) / (2.0 * h)
        })
        .collect()
}

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Uploads to both backends.
pub fn up2(cpu: &mut CpuBackend, gpu: &mut GpuBackend, data: &[f32]) -> (Buf, Buf) {
    (cpu.upload(data).unwrap(), gpu.upload(data).unwrap())
}

/// An output buffer on both backends, poisoned with NaN.
pub fn out2(cpu: &mut CpuBackend, gpu: &mut GpuBackend, n: usize) -> (Buf, Buf) {
    let c = cpu.alloc_f32(n).unwrap();
    cpu.fill(c.view(), f32::NAN).unwrap();
    let g = gpu.alloc_f32(n).unwrap();
    gpu.fill(g.view(), f32::NAN).unwrap();
    (c, g)
}

/// An output buffer on both backends holding the same start values (for `acc` tests).
pub fn init2(cpu: &mut CpuBackend, gpu: &mut GpuBackend, data: &[f32]) -> (Buf, Buf) {
    up2(cpu, gpu, data)
}

pub fn read<B: Backend>(b: &mut B, v: impl Into<View>) -> Vec<f32> {
    b.read(v.into()).unwrap()
}
