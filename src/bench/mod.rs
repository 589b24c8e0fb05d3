//! Op benchmarks at the agent's real shapes, shared by `pcr-gpu bench ops` and `cargo bench`.
//!
//! Each case is timed as the median of several samples; a sample runs the op enough times back to
//! back (then one sync) to last at least ~10 ms, so submit overhead is amortised the way a training
//! update amortises it.
use crate::backend::{
    AdamParams, AdamViews, AugmentMode, AugmentShape, Axes, Backend, Conv2dBwd, Conv2dFwd,
    Conv2dShape, CosineBwd, DType, Epilogue, FrameChunks, InfoNceBwd, InfoNceFwd, InfoNceScratch,
    LayerNormBwd, LayerNormFwd, LinearOps, Matmul, MatmulShape, PolicyBwd, PolicyFwd, Range,
    TdTarget, View,
};
use crate::Result;
use std::time::Instant;

mod layers;
mod rl;
use layers::*;
use rl::*;

/// One measurement, as `pcr-gpu bench ops` prints it (one JSON line each).
#[derive(Clone, Debug, serde::Serialize)]
pub struct OpResult {
    pub op: String,
    pub shape: String,
    pub backend: String,
    pub adapter: String,
    pub median_ms: f64,
    pub gflops: f64,
    pub peak_fraction: f64,
    /// Memory-bound ops: bytes moved per second (reads + writes, each element once).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gbps: Option<f64>,
}

/// Median milliseconds of one call of `f`.
pub fn time_ms<B: Backend>(
    b: &mut B,
    samples: usize,
    mut f: impl FnMut(&mut B) -> Result<()>,
) -> Result<f64> {
    f(b)?;
    b.sync()?;
    let t = Instant::now();
    f(b)?;
    b.sync()?;
    let one = t.elapsed().as_secs_f64();
    let reps = ((0.01 / one.max(1e-7)).ceil() as usize).clamp(1, 1000);
    let mut times = Vec::with_capacity(samples);
    for _ in 0..samples.max(1) {
        let t = Instant::now();
        for _ in 0..reps {
            f(b)?;
        }
        b.sync()?;
        times.push(t.elapsed().as_secs_f64() * 1e3 / reps as f64);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// A benchmark case: an op at one shape, with its work.
pub struct Case<B> {
    pub op: &'static str,
    pub shape: String,
    pub flops: f64,
    /// Bytes moved, for memory-bound ops (None for compute-bound ones).
    pub bytes: Option<f64>,
    #[allow(clippy::type_complexity)]
    pub run: Box<dyn FnMut(&mut B) -> Result<()>>,
}

fn filled<B: Backend>(b: &mut B, len: usize, seed: u32) -> Result<View> {
    // A cheap deterministic fill: benchmark inputs need realistic magnitudes, not randomness.
    let data: Vec<f32> = (0..len)
        .map(|i| {
            let h = (i as u32)
                .wrapping_mul(2654435761)
                .wrapping_add(seed.wrapping_mul(97));
            (h >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        })
        .collect();
    Ok(b.upload(&data)?.view())
}

/// A memory-bound case: `flops` counted loosely (one per element touched), `bytes` what moves.
fn mem_case<B>(
    op: &'static str,
    shape: String,
    flops: f64,
    bytes: f64,
    run: impl FnMut(&mut B) -> Result<()> + 'static,
) -> Case<B> {
    Case {
        op,
        shape,
        flops,
        bytes: Some(bytes),
        run: Box::new(run),
    }
}

/// The op families every backend implements, as the benchmark cases need them.
pub trait BenchOps: crate::backend::Ops {}
impl<T: crate::backend::Ops> BenchOps for T {}

/// Every op at the agent's shapes for a batch of `n` (the paper trains at 512): F = 50 features,
/// H = 1024 hidden, |A| = 6 (cheetah, walker, finger... the widest action), 84 x 84 crops.
pub fn cases<B: BenchOps + 'static>(b: &mut B, n: usize) -> Result<Vec<Case<B>>> {
    let mut cases = Vec::new();
    conv_cases(b, &mut cases, n)?;
    dense_cases(b, &mut cases, n)?;
    activation_cases(b, &mut cases, n)?;
    feature_cases(b, &mut cases, n)?;
    critic_cases(b, &mut cases, n)?;
    policy_cases(b, &mut cases, n)?;
    optim_cases(b, &mut cases)?;
    augment_cases(b, &mut cases, n)?;
    Ok(cases)
}

/// The paper's feature, hidden and (cheetah's, walker's) action sizes.
const F: usize = 50;
const H: usize = 1024;
const A: usize = 6;

/// Runs the cases whose op name or shape contains `filter` and returns one result each.
pub fn run_cases<B: Backend>(
    b: &mut B,
    cases: Vec<Case<B>>,
    filter: Option<&str>,
    samples: usize,
    adapter: &str,
    peak_gflops: f64,
) -> Result<Vec<OpResult>> {
    let backend = if b.describe().starts_with("gpu") {
        "gpu"
    } else {
        "cpu"
    };
    let mut out = Vec::new();
    for mut c in cases {
        if filter.is_some_and(|f| !c.op.contains(f) && !c.shape.contains(f)) {
            continue;
        }
        let ms = time_ms(b, samples, &mut c.run)?;
        let gflops = c.flops / ms / 1e6;
        out.push(OpResult {
            op: c.op.to_string(),
            shape: c.shape,
            backend: backend.to_string(),
            adapter: adapter.to_string(),
            median_ms: ms,
            gflops,
            peak_fraction: gflops / peak_gflops,
            gbps: c.bytes.map(|by| by / ms / 1e6),
        });
    }
    Ok(out)
}

/// The CPU's attainable fp32 rate: the best of 3 runs each of a few GEMM shapes (1024^3, and the
/// wide and deep kinds the networks have) on all threads, as the CPU backend runs them.
pub fn cpu_peak_gflops() -> f64 {
    [(1024, 1024, 1024), (128, 1024, 1024), (512, 512, 2048)]
        .into_iter()
        .map(|(m, n, k)| {
            let a = vec![0.5f32; m * k];
            let bm = vec![0.25f32; k * n];
            let mut c = vec![0.0f32; m * n];
            let s = MatmulShape {
                m,
                n,
                k,
                trans_a: false,
                trans_b: false,
            };
            (0..3)
                .map(|_| {
                    let t = Instant::now();
                    crate::backend::cpu::linear::matmul(&a, &bm, None, &mut c, s, false);
                    s.flops() / t.elapsed().as_secs_f64() / 1e9
                })
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}
