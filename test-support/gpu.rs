//! One GPU device for the whole test binary (compiling every pipeline takes seconds on lavapipe),
//! behind a lock so tests that change its tuning or kernels do not meet.
#![allow(dead_code)]
use pcr_gpu::backend::gpu::GpuBackend;
use std::sync::{Mutex, MutexGuard, OnceLock};

pub fn gpu() -> MutexGuard<'static, GpuBackend> {
    static GPU: OnceLock<Mutex<GpuBackend>> = OnceLock::new();
    GPU.get_or_init(|| {
        Mutex::new(GpuBackend::new(None).expect("a GPU adapter (scripts/setup installs lavapipe)"))
    })
    .lock()
    .unwrap_or_else(|e| e.into_inner())
}
