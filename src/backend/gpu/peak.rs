//! The FMA-peak probe (shaders/peak.wgsl): the attainable fp32 rate each kernel is measured against.
use super::registry::Kernel;
use super::GpuBackend;
use crate::backend::Backend;
use crate::Result;
use std::time::Instant;

uniform! {
    struct Params for "peak" {
        iters: u32,
        _pad: [u32; 3],
    }
}

/// Flops one invocation spends per loop iteration: 8 vec4 FMAs.
const FLOPS_PER_ITER: f64 = 64.0;

impl GpuBackend {
    /// Measured fp32 GFLOP/s of an FMA-bound kernel: the median of `reps` timed runs, each sized to
    /// take tens of milliseconds on the adapter at hand.
    pub fn peak_gflops(&mut self, reps: usize) -> Result<f64> {
        // Enough invocations to fill a large GPU; lavapipe gets fewer so the probe stays short.
        let threads: usize = if self.is_cpu_adapter() {
            1 << 14
        } else {
            1 << 21
        };
        let out = self.alloc_f32(threads)?;
        let mut iters = 256u32;
        let mut times = Vec::new();
        loop {
            let p = Params {
                iters,
                _pad: [0; 3],
            };
            let g = self.groups_1d(threads);
            self.dispatch(Kernel::Peak, bytemuck::bytes_of(&p), &[out], g)?;
            let t = Instant::now();
            self.sync()?;
            let dt = t.elapsed().as_secs_f64();
            if dt < 0.02 && iters < (1 << 24) {
                iters *= 4;
                continue;
            }
            times.push(dt);
            if times.len() >= reps.max(1) {
                break;
            }
        }
        times.sort_by(f64::total_cmp);
        let median = times[times.len() / 2];
        Ok(threads as f64 * iters as f64 * FLOPS_PER_ITER / median / 1e9)
    }
}
