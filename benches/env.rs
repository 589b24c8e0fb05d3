//! Control steps per second of each DeepMind Control task, physics only and with a 100 x 100
//! render from the task's camera after every control step (criterion's throughput in elements =
//! control steps).
//! benches/dmc_reference.py measures dm_control's own rates on the same machine.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use pcr_gpu::env::pixels::IMAGE_SIZE;
use pcr_gpu::env::{Env, PixelEnv, TASKS};
use std::time::Duration;

/// Control steps per iteration, physics only and with pixels (a render costs ~20 ms on llvmpipe).
const STEPS: usize = 100;
const PIXEL_STEPS: usize = 10;

fn env(c: &mut Criterion) {
    let mut group = c.benchmark_group("env");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(2));
    for task in TASKS {
        let mut e = Env::new(task, 0).unwrap();
        e.reset().unwrap();
        let nu = e.action_dim();
        let a: Vec<f64> = (0..nu).map(|i| (i as f64 * 0.37).sin()).collect();
        group.throughput(Throughput::Elements(STEPS as u64));
        group.bench_function(format!("state/{task}"), |b| {
            b.iter(|| {
                for _ in 0..STEPS {
                    if e.step(&a).unwrap().last {
                        e.reset().unwrap();
                    }
                }
            })
        });
        let mut p = PixelEnv::new(task, 0, 1, IMAGE_SIZE).unwrap();
        p.reset().unwrap();
        let a32: Vec<f32> = a.iter().map(|&x| x as f32).collect();
        group.throughput(Throughput::Elements(PIXEL_STEPS as u64));
        group.bench_function(format!("pixels/{task}"), |b| {
            b.iter(|| {
                for _ in 0..PIXEL_STEPS {
                    if p.step(&a32).unwrap().done {
                        p.reset().unwrap();
                    }
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, env);
criterion_main!(benches);
