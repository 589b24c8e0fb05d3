//! The complete update (critic, actor, temperature, aux, EMA), GPU and CPU, at a small size and at
//! the paper's (batch 512, 108 x 108 translate), with GFLOP/s from the analytic count and the
//! fraction of each adapter's peak. `cargo bench --bench update` runs both sizes; under `cargo test`
//! (no `--bench` argument) only the small one runs, once, as a smoke test.
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::bench::cpu_peak_gflops;
use pcr_gpu::bench_update::{bench_config, time_updates, UpdateResult};
use pcr_gpu::config::Variant;

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let sizes: &[(usize, usize)] = if full {
        &[(8, 84), (512, 108)]
    } else {
        &[(2, 84)]
    };
    let iters = if full { 5 } else { 1 };
    let variants = [Variant::PCR, Variant::RAD];
    let mut gpu = GpuBackend::new(None).ok();
    let gpu_peak = gpu.as_mut().map(|g| g.peak_gflops(3).unwrap_or(f64::NAN));
    let cpu_peak = cpu_peak_gflops();
    for &(batch, size) in sizes {
        for v in variants {
            let name = v.name();
            let cfg = bench_config(v, batch, size, 6).unwrap();
            if let (Some(g), Some(peak)) = (gpu.as_mut(), gpu_peak) {
                let adapter = g.adapter_name().to_string();
                // The paper's size does not fit lavapipe's 128 MiB bindings: skip what cannot run.
                match time_updates(g, cfg.clone(), iters, 1) {
                    Ok(t) => {
                        let r = UpdateResult::new(name, "gpu", &adapter, &cfg, size, t, peak);
                        println!("{}", serde_json::to_string(&r).unwrap());
                    }
                    Err(e) => println!("gpu {name} {batch}/{size}: skipped ({e})"),
                }
            }
            let mut c = CpuBackend::new();
            let t = time_updates(&mut c, cfg.clone(), iters, 1).unwrap();
            let r = UpdateResult::new(name, "cpu", "cpu", &cfg, size, t, cpu_peak);
            println!("{}", serde_json::to_string(&r).unwrap());
        }
    }
}
