//! One GPU device for the whole test binary (compiling every pipeline takes seconds on lavapipe),
//! behind a lock so tests that change its tuning or kernels do not meet.
#![allow(dead_code)]
use pcr_gpu::backend::gpu::GpuBackend;
use std::sync::{Mutex, MutexGuard, OnceLock};

pub fn gpu() -> MutexGuard<'static, GpuBackend> {
    static GPU: OnceLock<Mutex<GpuBackend>> = OnceLock::new();
    GPU.get_or_init(|| {
        super::validation::install_if_asked();
        let g = GpuBackend::new(None).expect("a GPU adapter (scripts/setup installs lavapipe)");
        // scripts/test's runs through another backend (WGPU_BACKEND=gl) say which they expect,
        // so a run that fell back to another one fails instead of passing for the wrong reason.
        if let Ok(want) = std::env::var("PCR_EXPECT_BACKEND") {
            let got = format!("{:?}", g.info.backend).to_lowercase();
            assert_eq!(
                got, want,
                "PCR_EXPECT_BACKEND: the tests' adapter {}",
                g.info.name
            );
        }
        Mutex::new(g)
    })
    .lock()
    .unwrap_or_else(|e| e.into_inner())
}
