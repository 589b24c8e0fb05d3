//! Op benchmarks at the agent's real shapes, shared by `pcr-gpu bench ops` and `cargo bench`.
//!
//! Each case is timed as the median of several samples; a sample runs the op enough times back to
//! back (then one sync) to last at least ~10 ms, so submit overhead is amortised the way a training
//! update amortises it.
use crate::backend::{Backend, LinearOps, MatmulShape, ReduceOps, View};
use crate::Result;
use std::time::Instant;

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

fn linear_cases<B: Backend + LinearOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
    inp: usize,
    out: usize,
    label: &str,
) -> Result<()> {
    let x = filled(b, n * inp, 1)?;
    let w = filled(b, out * inp, 2)?;
    let bias = filled(b, out, 3)?;
    let y = filled(b, n * out, 4)?;
    let dy = filled(b, n * out, 5)?;
    let dx = filled(b, n * inp, 6)?;
    let dw = filled(b, out * inp, 7)?;
    let fwd = MatmulShape {
        m: n,
        n: out,
        k: inp,
        trans_a: false,
        trans_b: true,
    };
    let sdx = MatmulShape {
        m: n,
        n: inp,
        k: out,
        trans_a: false,
        trans_b: false,
    };
    let sdw = MatmulShape {
        m: out,
        n: inp,
        k: n,
        trans_a: true,
        trans_b: false,
    };
    cases.push(Case {
        op: "linear_fwd",
        shape: format!("{label} x[{n},{inp}] w[{out},{inp}]"),
        flops: fwd.flops(),
        bytes: None,
        run: Box::new(move |b| b.matmul(x, w, Some(bias), y, fwd, false)),
    });
    cases.push(Case {
        op: "linear_bwd_dx",
        shape: format!("{label} dy[{n},{out}] w[{out},{inp}]"),
        flops: sdx.flops(),
        bytes: None,
        run: Box::new(move |b| b.matmul(dy, w, None, dx, sdx, false)),
    });
    cases.push(Case {
        op: "linear_bwd_dw",
        shape: format!("{label} dy[{n},{out}]^T x[{n},{inp}]"),
        flops: sdw.flops(),
        bytes: None,
        run: Box::new(move |b| b.matmul(dy, x, None, dw, sdw, false)),
    });
    Ok(())
}

/// Every op at the agent's shapes for a batch of `n` (the paper trains at 512).
pub fn cases<B: Backend + LinearOps + ReduceOps + 'static>(
    b: &mut B,
    n: usize,
) -> Result<Vec<Case<B>>> {
    let mut cases = Vec::new();
    // Encoder fc at 84 x 84 (35 x 35 x 32 features) and the critic's hidden layer.
    linear_cases(b, &mut cases, n, 32 * 35 * 35, 50, "encoder_fc")?;
    linear_cases(b, &mut cases, n, 1024, 1024, "hidden")?;
    {
        let x = filled(b, n * 1024, 8)?;
        let o = filled(b, 1024, 9)?;
        cases.push(Case {
            op: "sum_axes",
            shape: format!("columns of [{n},1024]"),
            flops: (n * 1024) as f64,
            bytes: Some(4.0 * (n * 1024 + 1024) as f64),
            run: Box::new(move |b| b.sum_axes(x, o, n, 1024, 1, 1.0, false)),
        });
    }
    Ok(cases)
}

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

/// The CPU's attainable fp32 rate: a 1024^3 sgemm on all threads (matrixmultiply), the best of 3.
pub fn cpu_peak_gflops() -> f64 {
    let n = 1024;
    let a = vec![0.5f32; n * n];
    let bm = vec![0.25f32; n * n];
    let mut c = vec![0.0f32; n * n];
    let s = MatmulShape {
        m: n,
        n,
        k: n,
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
}
