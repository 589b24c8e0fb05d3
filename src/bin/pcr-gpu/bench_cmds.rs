//! `pcr-gpu bench ops | update | run | env`.
use super::*;

pub(super) fn bench_ops(
    backend: BackendKind,
    adapter: Option<&str>,
    batch: usize,
    filter: Option<&str>,
    samples: usize,
    profile: bool,
) -> Result<()> {
    let kind = backend_kind(backend);
    check_profile(kind, profile)?;
    let results = on_backend!(kind, adapter, bench_ops_on(batch, filter, samples, profile))?;
    for r in results {
        println!("{}", serde_json::to_string(&r)?);
    }
    Ok(())
}

pub(super) fn bench_ops_on<B: CliBackend + 'static>(
    b: &mut B,
    batch: usize,
    filter: Option<&str>,
    samples: usize,
    profile: bool,
) -> Result<Vec<bench::OpResult>> {
    let (name, peak) = (b.name(), b.peak()?);
    let cases = bench::cases(b, batch)?;
    if profile && !b.set_profiling(true) {
        anyhow::bail!("{name} has no timestamp queries: run without --profile");
    }
    let r = bench::run_cases(b, cases, filter, samples, &name, peak)?;
    if profile {
        print_profile(b.take_profile());
    }
    Ok(r)
}

/// Per-pipeline GPU time, one JSON line each on stderr, largest total first.
pub(super) fn print_profile(p: std::collections::BTreeMap<String, pcr_gpu::backend::gpu::OpTime>) {
    let all: f64 = p.values().map(|t| t.total_ms).sum();
    let mut rows: Vec<_> = p.into_iter().collect();
    rows.sort_by(|a, b| b.1.total_ms.total_cmp(&a.1.total_ms));
    for (pipeline, t) in rows {
        let line = serde_json::json!({"pipeline": pipeline, "calls": t.calls,
            "total_ms": t.total_ms, "mean_ms": t.total_ms / t.calls as f64,
            "share": t.total_ms / all.max(1e-12)});
        eprintln!("{line}");
    }
}

pub(super) fn bench_update(adapter: Option<&str>, a: &UpdateArgs) -> Result<()> {
    use pcr_gpu::bench_update::{bench_config, UpdateResult};
    let backend = a.backend;
    let variant = &a.variant;
    let batch = a.batch as usize;
    let image_size = a.image_size as usize;
    let iters = a.iters as usize;
    let action_dim = a.action_dim as usize;
    let profile = a.profile;
    let v: pcr_gpu::config::Variant = variant.parse()?;
    let cfg = bench_config(v, batch, image_size, action_dim)?;
    let kind = backend_kind(backend);
    check_profile(kind, profile)?;
    let warmup = a.warmup as usize;
    let (name, ms, peak) = on_backend!(kind, adapter, time_on(&cfg, iters, warmup, profile))?;
    let r = UpdateResult::new(variant, kind.name(), &name, &cfg, image_size, ms, peak);
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}

/// `bench update`'s timing on one backend: (its name, the update times, its peak probe).
pub(super) fn time_on<B: CliBackend>(
    b: &mut B,
    cfg: &pcr_gpu::agent::AgentConfig,
    iters: usize,
    warmup: usize,
    profile: bool,
) -> Result<(String, pcr_gpu::bench_update::Timing, f64)> {
    use pcr_gpu::bench_update::time_updates;
    let (name, peak) = (b.name(), b.peak()?);
    let ms = time_updates(b, cfg.clone(), iters, warmup)?;
    if profile {
        if !b.set_profiling(true) {
            anyhow::bail!("{name} has no timestamp queries: run without --profile");
        }
        time_updates(b, cfg.clone(), 2, 1)?;
        b.set_profiling(false);
        print_profile(b.take_profile());
    }
    Ok((name, ms, peak))
}

pub(super) fn bench_run(adapter: Option<&str>, a: &RunArgs) -> Result<()> {
    use pcr_gpu::config::{Build, Config};
    let (task, variant, obs, env_steps) = (&a.task, &a.variant, &a.obs, a.env_steps);
    let cfg = Config::build(&Build {
        task,
        variant: Some(variant.parse()?),
        obs: Some(obs.parse()?),
        sets: &a.sets,
        env_steps: Some(env_steps),
        backend: Some(backend_kind(a.backend)),
        adapter,
        ..Default::default()
    })?;
    let dir = std::env::temp_dir().join(format!("pcr-bench-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opts = pcr_gpu::train::TrainOptions::default();
    let (summary, name) = on_backend!(cfg.backend, adapter, train_on(&cfg, &dir, &opts));
    let _ = std::fs::remove_dir_all(&dir);
    let s = summary?;
    let t = &s.time;
    let rows = [
        ("act", t.act_s),
        ("update", t.update_s),
        ("env step", t.env_step_s),
        ("render", t.render_s),
        ("store", t.store_s),
        ("stats read", t.wait_s),
        ("evaluation", t.eval_s),
        ("checkpoint", t.checkpoint_s),
        ("other", t.other_s),
    ];
    eprintln!(
        "{task} {variant} ({obs}) on {name}: {env_steps} env steps, {} updates, {:.1} s",
        t.updates, s.wall_s
    );
    for (k, v) in rows {
        eprintln!(
            "  {k:<14} {v:>9.2} s  {:>5.1}%",
            100.0 * v / s.wall_s.max(1e-9)
        );
    }
    eprintln!(
        "  per update: {:.0} bytes host to device, {:.0} back (the action and statistics reads are outside the update)",
        t.bytes_up_per_update, t.bytes_down_per_update
    );
    println!(
        "{}",
        serde_json::json!({"task": task, "variant": variant, "obs": obs, "backend": format!("{}", cfg.backend),
            "adapter": name, "env_steps": env_steps, "wall_s": s.wall_s, "last_eval": s.last_eval, "time": t})
    );
    Ok(())
}

pub(super) fn bench_env(
    task: Option<&str>,
    steps: usize,
    pixel_steps: usize,
    repeat: usize,
    trials: usize,
) -> Result<()> {
    use pcr_gpu::env::{bench, TASKS};
    let tasks: Vec<&str> = match task {
        Some(t) => vec![t],
        None => TASKS.to_vec(),
    };
    for t in tasks {
        // State and pixels in turn, so that a slow drift of the machine's speed falls on both.
        let (mut state, mut pixels) = (Vec::new(), Vec::new());
        for _ in 0..trials {
            state.push(bench::state_rate(t, steps)?);
            pixels.push(bench::pixel_rate(t, pixel_steps, repeat)?);
        }
        for r in [
            bench::EnvRate::median(&state),
            bench::EnvRate::median(&pixels),
        ] {
            println!("{}", serde_json::to_string(&r)?);
        }
    }
    Ok(())
}
