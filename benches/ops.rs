//! Every op at the agent's shapes, GPU against CPU, with GFLOP/s (criterion's throughput, in
//! elements = flops) and each kernel's fraction of its adapter's attainable peak (the FMA probe on
//! the GPU, the best sgemm of a few shapes on the CPU). `PCR_BENCH_BATCH` sets the batch (default
//! 128; the paper trains at 512), `PCR_BENCH_FILTER` keeps the ops whose name contains it.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::backend::Backend;
use pcr_gpu::bench::{cases, cpu_peak_gflops, Case};
use std::time::{Duration, Instant};

fn run_backend<B: Backend>(
    c: &mut Criterion,
    b: &mut B,
    label: &str,
    peak: f64,
    all: Vec<Case<B>>,
    filter: Option<&str>,
) {
    let mut group = c.benchmark_group(label);
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(2));
    for mut case in all {
        if filter.is_some_and(|f| !case.op.contains(f) && !case.shape.contains(f)) {
            continue;
        }
        group.throughput(Throughput::Elements(case.flops as u64));
        let mut best = f64::INFINITY;
        group.bench_function(format!("{}/{}", case.op, case.shape), |bn| {
            bn.iter_custom(|iters| {
                let t = Instant::now();
                for _ in 0..iters {
                    (case.run)(b).unwrap();
                }
                b.sync().unwrap();
                let dt = t.elapsed();
                best = best.min(dt.as_secs_f64() / iters as f64);
                dt
            })
        });
        let gflops = case.flops / best / 1e9;
        let bw = case
            .bytes
            .map(|by| format!(", {:.2} GB/s", by / best / 1e9))
            .unwrap_or_default();
        println!(
            "  {label} {}: {gflops:.2} GFLOP/s{bw} = {:.1}% of the {peak:.1} GFLOP/s peak",
            case.op,
            100.0 * gflops / peak
        );
    }
    group.finish();
}

fn ops(c: &mut Criterion) {
    let batch: usize = std::env::var("PCR_BENCH_BATCH")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(128);
    let filter = std::env::var("PCR_BENCH_FILTER").ok();
    match GpuBackend::new(None) {
        Ok(mut g) => {
            let peak = g.peak_gflops(5).unwrap();
            let label = format!("gpu:{}", g.adapter_name());
            println!("{label}: FMA peak probe {peak:.1} GFLOP/s, batch {batch}");
            let all = cases(&mut g, batch).unwrap();
            run_backend(c, &mut g, &label, peak, all, filter.as_deref());
        }
        Err(e) => eprintln!("skipping the GPU path: {e}"),
    }
    let mut cpu = CpuBackend::new();
    let peak = cpu_peak_gflops();
    println!("cpu: sgemm peak probe {peak:.1} GFLOP/s, batch {batch}");
    let all = cases(&mut cpu, batch).unwrap();
    run_backend(c, &mut cpu, "cpu", peak, all, filter.as_deref());
}

criterion_group!(benches, ops);
criterion_main!(benches);
