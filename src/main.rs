//! The `pcr-gpu` command line: parses, builds a configuration, calls the library.
use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::gpu::{self, GpuBackend};
use pcr_gpu::bench;

/// What the commands need of a backend besides its ops: a name and a peak probe for benchmark
/// lines, the start-up line of a run, and per-dispatch profiling where there is one.
trait CliBackend: pcr_gpu::backend::Ops {
    fn name(&self) -> String;
    /// The FMA (GPU) or sgemm (CPU) peak probe in GFLOP/s, also printed on stderr.
    fn peak(&mut self) -> Result<f64>;
    /// What a run prints first about the backend.
    fn announce(&self) {}
    /// Per-dispatch timestamps on or off; false where the backend has none.
    fn set_profiling(&mut self, _on: bool) -> bool {
        false
    }
    fn take_profile(&mut self) -> std::collections::BTreeMap<String, gpu::OpTime> {
        Default::default()
    }
}

impl CliBackend for GpuBackend {
    fn name(&self) -> String {
        self.adapter_name().to_string()
    }
    fn peak(&mut self) -> Result<f64> {
        let peak = self.peak_gflops(5)?;
        eprintln!("{}: FMA peak probe {peak:.1} GFLOP/s", self.name());
        Ok(peak)
    }
    fn announce(&self) {
        let limits = match self.limits_mode {
            gpu::LimitsMode::WebGpu => " (WebGPU's default limits)",
            gpu::LimitsMode::Adapter => "",
        };
        eprintln!("adapter: {}{limits}", self.adapter_name());
    }
    fn set_profiling(&mut self, on: bool) -> bool {
        GpuBackend::set_profiling(self, on)
    }
    fn take_profile(&mut self) -> std::collections::BTreeMap<String, gpu::OpTime> {
        GpuBackend::take_profile(self)
    }
}

impl CliBackend for CpuBackend {
    fn name(&self) -> String {
        // The pool the kernels run on (RAYON_NUM_THREADS may shrink it).
        format!("cpu ({} threads)", rayon::current_num_threads())
    }
    fn peak(&mut self) -> Result<f64> {
        let peak = bench::cpu_peak_gflops();
        eprintln!("{}: sgemm peak probe {peak:.1} GFLOP/s", self.name());
        Ok(peak)
    }
}

/// `$f(&mut backend, $args..)` on the backend `$kind` names (the GPU opened on `$adapter`): the
/// one place a command opens a backend.
macro_rules! on_backend {
    ($kind:expr, $adapter:expr, $f:ident($($arg:expr),* $(,)?)) => {
        match $kind {
            pcr_gpu::config::BackendKind::Gpu => {
                let mut g = GpuBackend::new($adapter).context("opening the GPU")?;
                $f(&mut g, $($arg),*)
            }
            pcr_gpu::config::BackendKind::Cpu => $f(&mut CpuBackend::new(), $($arg),*),
        }
    };
}

/// `--profile` times GPU dispatches only.
fn check_profile(kind: pcr_gpu::config::BackendKind, profile: bool) -> Result<()> {
    if profile && kind == pcr_gpu::config::BackendKind::Cpu {
        anyhow::bail!("--profile times GPU dispatches: use it with --backend gpu");
    }
    Ok(())
}

#[derive(Parser)]
#[command(
    name = "pcr-gpu",
    version,
    about = "PCR on RAD-SAC from pixels, on any GPU (wgpu) or the CPU"
)]
struct Cli {
    /// Use the first adapter whose name contains this (case-insensitive); see `pcr-gpu devices`.
    #[arg(long, global = true, env = "PCR_ADAPTER")]
    adapter: Option<String>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args)]
struct EvalArgs {
    #[arg(long)]
    run: std::path::PathBuf,
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=10000))]
    episodes: u64,
    /// Also write the first episode as an animated GIF (camera 0).
    #[arg(long)]
    gif: Option<std::path::PathBuf>,
    /// Also write FILE.png: the augmented views (observation, then next observation, each frame
    /// of the stack) of the first samples of the batch the next update would draw from the
    /// checkpoint's replay (pixel runs).
    #[arg(long)]
    views: Option<std::path::PathBuf>,
    /// Samples (rows) in the --views image (at most batch_size).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=512))]
    view_samples: u64,
    /// Default: the run's backend.
    #[arg(long, value_enum)]
    backend: Option<BackendKind>,
}

/// The variant names (`rad` and every registered auxiliary loss), for help texts.
fn variant_help(lead: &str) -> String {
    let names: Vec<&str> = pcr_gpu::config::Variant::all()
        .iter()
        .map(|v| v.name())
        .collect();
    format!("{lead}{} (docs/algorithm.md#variants).", names.join(" | "))
}

#[derive(clap::Args)]
struct TrainArgs {
    /// The task, e.g. cartpole-swingup (see docs/algorithm.md#presets).
    #[arg(long, required_unless_present = "resume")]
    task: Option<String>,
    #[arg(long, help = variant_help(""))]
    variant: Option<String>,
    #[arg(long)]
    seed: Option<u32>,
    /// Env steps (control steps: agent steps x action repeat).
    #[arg(long)]
    env_steps: Option<u64>,
    /// The run directory (default runs/TASK-VARIANT-OBS-seedSEED); must not hold a run.
    #[arg(long)]
    out: Option<std::path::PathBuf>,
    #[arg(long, value_enum)]
    backend: Option<BackendKind>,
    /// pixels | state.
    #[arg(long)]
    obs: Option<String>,
    /// A TOML file of overrides (same keys as --set).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// key=value overrides, applied after --config (e.g. --set batch_size=128).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Continue the run in DIR from its last checkpoint (its config.toml decides; only
    /// --env-steps, --backend and --adapter may change).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["task", "variant", "seed", "obs", "config", "sets", "out"])]
    resume: Option<std::path::PathBuf>,
}

#[derive(clap::Args)]
struct SweepArgs {
    /// Comma-separated tasks, e.g. cheetah-run,walker-walk.
    #[arg(long)]
    tasks: String,
    #[arg(long, help = variant_help("Comma-separated variants: "))]
    variants: String,
    /// 1-5 or 1,3,7.
    #[arg(long)]
    seeds: String,
    /// Env steps per run (default: the preset's).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    env_steps: Option<u64>,
    /// The sweep root (default runs/sweep).
    #[arg(long)]
    out: Option<std::path::PathBuf>,
    /// pixels | state.
    #[arg(long, default_value = "pixels")]
    obs: String,
    /// key=value overrides for every new run (see `train --set`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    #[arg(long, value_enum)]
    backend: Option<BackendKind>,
    /// local: run the grid here; slurm: write ROOT/sweep.sbatch (a job array).
    #[arg(long, value_enum)]
    emit: SweepEmit,
    /// local: runs at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    jobs: u64,
    /// slurm: CPUs per array task (#SBATCH --cpus-per-task; default 8).
    #[arg(long, value_name = "N")]
    cpus_per_task: Option<String>,
    /// slurm: time limit per array task, HH:MM:SS or D-HH:MM:SS (#SBATCH --time; default 48:00:00).
    #[arg(long, value_name = "HH:MM:SS")]
    time: Option<String>,
}

#[derive(clap::Args)]
struct UpdateArgs {
    #[arg(long, value_enum, default_value = "gpu")]
    backend: BackendKind,
    #[arg(long, default_value = "pcr", help = variant_help(""))]
    variant: String,
    #[arg(long, default_value_t = 512, value_parser = clap::value_parser!(u32).range(1..=4096))]
    batch: u32,
    /// The encoder's input side: 84 (crop of 100) or 108 (translate of 100).
    #[arg(long, default_value_t = 108, value_parser = clap::value_parser!(u32).range(15..=512))]
    image_size: u32,
    /// Timed updates (after the warm-up updates).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=10000))]
    iters: u32,
    /// Untimed updates first (pipelines built, memory touched).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(0..=1000))]
    warmup: u32,
    /// Action dimension (6: cheetah-run and walker-walk).
    #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u32).range(1..=64))]
    action_dim: u32,
    /// GPU: after the timing, two more updates with a timestamp per dispatch; one JSON line
    /// per pipeline (its share of the update) on stderr, largest first.
    #[arg(long)]
    profile: bool,
}

#[derive(clap::Args)]
struct RunArgs {
    #[arg(long, default_value = "cartpole-swingup")]
    task: String,
    #[arg(long, default_value = "pcr")]
    variant: String,
    #[arg(long, default_value = "pixels")]
    obs: String,
    #[arg(long, value_enum, default_value = "gpu")]
    backend: BackendKind,
    #[arg(long, default_value_t = 10000, value_parser = clap::value_parser!(u64).range(1..))]
    env_steps: u64,
    /// key=value overrides (as train's --set).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

#[derive(Subcommand)]
enum Cmd {
    /// List every GPU adapter: backend, type, driver, the limits pcr-gpu requests, features used.
    Devices {
        /// One JSON object per adapter instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Replay an episode file through a DeepMind Control task: rewards, discounts, observations.
    EnvReplay {
        /// EPISODE.json: {"task", "seed", "init"?, "actions", "frames_at"?}.
        episode: std::path::PathBuf,
        /// RESULT.json, written atomically (no partial file on error).
        #[arg(long)]
        out: std::path::PathBuf,
        /// Write the camera-0 frames of `frames_at` here as frame-K.png.
        #[arg(long)]
        frames_dir: Option<std::path::PathBuf>,
    },
    /// Render an episode of a DeepMind Control task under random actions as an animated GIF.
    EnvRender {
        /// The task, e.g. cheetah-run.
        #[arg(long)]
        task: String,
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// Control steps (at most one episode of 1000).
        #[arg(long, default_value_t = 200)]
        steps: usize,
        /// FILE.gif, written atomically.
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Train an agent (PCR, its variants, or plain RAD) on a DeepMind Control task.
    Train(TrainArgs),
    /// Evaluate the last checkpoint of a run (deterministic policy, the run's evaluation seed).
    Eval(EvalArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCmd,
    },
    /// Paper-style tables, learning curves and loss plots (PNG) of run directories: DIR/index.md.
    Report {
        /// Run directories, or folders searched recursively for them (a folder with config.toml).
        #[arg(required = true)]
        runs: Vec<std::path::PathBuf>,
        /// Output folder (index.md, PNGs, GIFs).
        #[arg(long)]
        out: std::path::PathBuf,
        /// Also write a GIF of the best seed of each task and variant (CPU backend, one episode).
        #[arg(long)]
        gifs: bool,
    },
    /// A grid of runs: ROOT/<task>/<variant>-<obs>/seed<S>, run here or as a Slurm job array.
    Sweep(SweepArgs),
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SweepEmit {
    Local,
    Slurm,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BackendKind {
    Gpu,
    Cpu,
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Every op at the agent's shapes: one JSON line per op and shape.
    Ops {
        #[arg(long, value_enum, default_value = "gpu")]
        backend: BackendKind,
        /// Batch size of the shapes (the paper trains at 512).
        #[arg(long, default_value_t = 128, value_parser = clap::value_parser!(u32).range(1..=4096))]
        batch: u32,
        /// Only ops whose name contains this.
        #[arg(long)]
        filter: Option<String>,
        /// Timed samples per op (the median is reported).
        #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=1000))]
        samples: u32,
        /// Also time every dispatch with timestamp queries and print GPU time per pipeline
        /// (stderr, one JSON line each). Dispatches then run one per pass, so the op timings slow.
        #[arg(long)]
        profile: bool,
    },
    /// The complete update (critic, actor, temperature, aux, EMA) at the paper's network sizes on
    /// random data: per-update time after warm-up; one JSON line last.
    Update(UpdateArgs),
    /// A short training run (into a temporary run directory, removed after) with its wall time
    /// split into act, update, env step, render, store, wait, evaluation and checkpoint: one JSON
    /// line, and a table on stderr.
    Run(RunArgs),
    /// Control steps per second of each DeepMind Control task, physics only and with pixels: one
    /// JSON line per task and mode (compare with benches/dmc_reference.py on the same machine).
    Env {
        /// Only this task (default: all six).
        #[arg(long)]
        task: Option<String>,
        /// Control steps timed per task, physics only.
        #[arg(long, default_value_t = 5000, value_parser = clap::value_parser!(u64).range(1..))]
        steps: u64,
        /// Control steps timed per task with pixels (rendering dominates: about 20 to 70 per
        /// second on Mesa llvmpipe).
        #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..))]
        pixel_steps: u64,
        /// Control steps per render in pixel mode (1: render after every control step).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1000))]
        repeat: u64,
    },
}

fn devices(json: bool, wanted: Option<&str>) -> Result<()> {
    let all = gpu::adapters();
    if all.is_empty() {
        anyhow::bail!(
            "no GPU adapter found: install a Vulkan driver (scripts/setup installs lavapipe), or use --backend cpu"
        );
    }
    let chosen = gpu::choose_adapter(wanted).ok().map(|a| a.get_info().name);
    for a in &all {
        let r = gpu::report(a)?;
        let mark = chosen.as_deref() == Some(r.summary.name.as_str());
        if json {
            let mut v = serde_json::to_value(&r)?;
            v["selected"] = serde_json::Value::Bool(mark);
            println!("{v}");
            continue;
        }
        let s = &r.summary;
        println!(
            "{} {} [{} {}] driver: {} {}",
            if mark { "*" } else { " " },
            s.name,
            s.backend,
            s.device_type,
            s.driver,
            s.driver_info
        );
        for l in &r.limits {
            println!(
                "      {:<40} adapter {:>12}  requested {:>12}",
                l.name, l.adapter, l.requested
            );
        }
        for (f, has) in &r.features {
            println!("      feature {f:<32} {}", if *has { "yes" } else { "no" });
        }
        println!(
            "      limits in force: {}",
            match r.limits_mode {
                gpu::LimitsMode::Adapter =>
                    "the adapter's (PCR_LIMITS=webgpu requests WebGPU's defaults)",
                gpu::LimitsMode::WebGpu => "WebGPU's defaults (PCR_LIMITS=webgpu)",
            }
        );
        if let Some(u) = &r.unusable {
            println!("      unusable: {u}");
        }
    }
    if !json {
        println!("(* = the adapter pcr-gpu uses; override with --adapter NAME or PCR_ADAPTER)");
    }
    Ok(())
}

fn bench_ops(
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

fn bench_ops_on<B: CliBackend + 'static>(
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

fn env_replay(
    episode: &std::path::Path,
    out: &std::path::Path,
    frames_dir: Option<&std::path::Path>,
) -> Result<()> {
    use pcr_gpu::env::replay;
    let ep = replay::read_episode(episode)?;
    let (outcome, frames) = replay::replay_frames(&ep, frames_dir.is_some())?;
    // Frames first: RESULT.json exists only when everything succeeded.
    if let Some(dir) = frames_dir {
        replay::write_frames(dir, &frames)?;
    }
    replay::write_atomic(out, serde_json::to_string(&outcome)?.as_bytes())?;
    Ok(())
}

/// Per-pipeline GPU time, one JSON line each on stderr, largest total first.
fn print_profile(p: std::collections::BTreeMap<String, pcr_gpu::backend::gpu::OpTime>) {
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

fn bench_update(adapter: Option<&str>, a: &UpdateArgs) -> Result<()> {
    use pcr_gpu::bench_update::{bench_config, UpdateResult};
    let backend = a.backend;
    let variant = &a.variant;
    let batch = a.batch as usize;
    let image_size = a.image_size as usize;
    let iters = a.iters as usize;
    let action_dim = a.action_dim as usize;
    let profile = a.profile;
    let v: pcr_gpu::config::Variant = variant.parse()?;
    let cfg = bench_config(v.aux(), batch, image_size, action_dim);
    let kind = backend_kind(backend);
    check_profile(kind, profile)?;
    let warmup = a.warmup as usize;
    let (name, ms, peak) = on_backend!(kind, adapter, time_on(&cfg, iters, warmup, profile))?;
    let r = UpdateResult::new(variant, kind.name(), &name, &cfg, image_size, ms, peak);
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}

/// `bench update`'s timing on one backend: (its name, the update times, its peak probe).
fn time_on<B: CliBackend>(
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

fn bench_run(adapter: Option<&str>, a: &RunArgs) -> Result<()> {
    use pcr_gpu::config::Config;
    let task = &a.task;
    let variant = &a.variant;
    let obs = &a.obs;
    let backend = a.backend;
    let env_steps = a.env_steps;
    let sets = &a.sets;
    let mut cfg = Config::preset(task, variant.parse()?, obs.parse()?)?;
    for kv in sets {
        cfg.apply_set(kv)?;
    }
    cfg.env_steps = env_steps;
    cfg.backend = backend_kind(backend);
    cfg.adapter = adapter.map(str::to_string);
    cfg.validate()?;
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

fn bench_env(task: Option<&str>, steps: usize, pixel_steps: usize, repeat: usize) -> Result<()> {
    use pcr_gpu::env::{bench, TASKS};
    let tasks: Vec<&str> = match task {
        Some(t) => vec![t],
        None => TASKS.to_vec(),
    };
    for t in tasks {
        for r in [
            bench::state_rate(t, steps)?,
            bench::pixel_rate(t, pixel_steps, repeat)?,
        ] {
            println!("{}", serde_json::to_string(&r)?);
        }
    }
    Ok(())
}

fn env_render(task: &str, seed: u32, steps: usize, out: &std::path::Path) -> Result<()> {
    let n = pcr_gpu::env::pixels::render_gif(task, seed, steps, out)?;
    eprintln!("{}: {n} frames of {task} (seed {seed})", out.display());
    Ok(())
}

fn backend_kind(b: BackendKind) -> pcr_gpu::config::BackendKind {
    match b {
        BackendKind::Gpu => pcr_gpu::config::BackendKind::Gpu,
        BackendKind::Cpu => pcr_gpu::config::BackendKind::Cpu,
    }
}

fn train_cmd(adapter: Option<&str>, a: &TrainArgs) -> Result<()> {
    use pcr_gpu::config::{Config, ObsKind, Variant};
    let task = a.task.as_deref();
    let variant = a.variant.as_deref();
    let seed = a.seed;
    let env_steps = a.env_steps;
    let out = a.out.as_deref();
    let backend = a.backend;
    let obs = a.obs.as_deref();
    let config = a.config.as_deref();
    let sets = &a.sets;
    let resume = a.resume.as_deref();
    let (mut cfg, dir) = match resume {
        Some(dir) => (Config::load_run(dir)?, dir.to_path_buf()),
        None => {
            let task = task.expect("clap requires --task without --resume");
            let variant: Variant = variant.unwrap_or("pcr").parse()?;
            let obs_kind: ObsKind = obs.unwrap_or("pixels").parse()?;
            let mut cfg = Config::preset(task, variant, obs_kind)?;
            if let Some(path) = config {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading --config {}", path.display()))?;
                cfg.apply_toml(&text, &path.display().to_string())?;
            }
            for kv in sets {
                cfg.apply_set(kv)?;
            }
            if let Some(s) = seed {
                cfg.seed = s;
            }
            let dir = out.map(|p| p.to_path_buf()).unwrap_or_else(|| {
                std::path::PathBuf::from(format!(
                    "runs/{}-{}-{}-seed{}",
                    cfg.task, cfg.variant, cfg.obs, cfg.seed
                ))
            });
            (cfg, dir)
        }
    };
    if let Some(n) = env_steps {
        cfg.env_steps = n;
    }
    if let Some(b) = backend {
        cfg.backend = backend_kind(b);
    }
    if adapter.is_some() {
        cfg.adapter = adapter.map(str::to_string);
    }
    cfg.validate()?;
    let opts = pcr_gpu::train::TrainOptions {
        resume: resume.is_some(),
        progress: true,
        interrupt_at: None,
        replay_chunk_bytes: None,
    };
    eprintln!(
        "{} {} ({} obs) seed {} for {} env steps on {} -> {}",
        cfg.variant,
        cfg.task,
        cfg.obs,
        cfg.seed,
        cfg.env_steps,
        cfg.backend,
        dir.display()
    );
    let adapter = cfg.adapter.clone();
    let (summary, _) = on_backend!(cfg.backend, adapter.as_deref(), train_on(&cfg, &dir, &opts));
    let summary = summary?;
    println!(
        "{}",
        serde_json::json!({
            "run": dir.display().to_string(),
            "env_steps": summary.env_steps,
            "last_eval": summary.last_eval,
            "wall_s": summary.wall_s,
            "checkpoint": summary.checkpoint.map(|p| p.display().to_string()),
            "time": summary.time,
        })
    );
    Ok(())
}

/// A training run on one backend (announced on stderr): its summary, and the backend's name.
fn train_on<B: CliBackend>(
    b: &mut B,
    cfg: &pcr_gpu::config::Config,
    dir: &std::path::Path,
    opts: &pcr_gpu::train::TrainOptions,
) -> (pcr_gpu::Result<pcr_gpu::train::Summary>, String) {
    b.announce();
    (pcr_gpu::train::train(b, cfg, dir, opts), b.name())
}

fn eval_cmd(adapter: Option<&str>, a: &EvalArgs) -> Result<()> {
    use pcr_gpu::train::{eval_fields, eval_run};
    let run = a.run.as_path();
    let cfg = pcr_gpu::config::Config::load_run(run)?;
    let kind = a.backend.map(backend_kind).unwrap_or(cfg.backend);
    let adapter = adapter.or(cfg.adapter.as_deref());
    let (episodes, gif) = (a.episodes as usize, a.gif.as_deref());
    let views = a.views.as_deref().map(|p| (p, a.view_samples as usize));
    let returns = on_backend!(kind, adapter, eval_run(run, episodes, gif, views))?;
    let mut line = serde_json::json!({"run": run.display().to_string()});
    line.as_object_mut()
        .expect("an object")
        .extend(eval_fields(&returns).1);
    println!("{line}");
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    let r = match &cli.cmd {
        Cmd::Devices { json } => devices(*json, cli.adapter.as_deref()),
        Cmd::EnvReplay {
            episode,
            out,
            frames_dir,
        } => env_replay(episode, out, frames_dir.as_deref()),
        Cmd::EnvRender {
            task,
            seed,
            steps,
            out,
        } => env_render(task, *seed, *steps, out),
        Cmd::Train(a) => train_cmd(cli.adapter.as_deref(), a),
        Cmd::Eval(a) => eval_cmd(cli.adapter.as_deref(), a),
        Cmd::Bench { what } => match what {
            BenchCmd::Ops {
                backend,
                batch,
                filter,
                samples,
                profile,
            } => bench_ops(
                *backend,
                cli.adapter.as_deref(),
                *batch as usize,
                filter.as_deref(),
                *samples as usize,
                *profile,
            ),
            BenchCmd::Update(a) => bench_update(cli.adapter.as_deref(), a),
            BenchCmd::Run(a) => bench_run(cli.adapter.as_deref(), a),
            BenchCmd::Env {
                task,
                steps,
                pixel_steps,
                repeat,
            } => bench_env(
                task.as_deref(),
                *steps as usize,
                *pixel_steps as usize,
                *repeat as usize,
            ),
        },
        Cmd::Report { runs, out, gifs } => report_cmd(runs, out, *gifs),
        Cmd::Sweep(a) => sweep_cmd(a),
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn report_cmd(runs: &[std::path::PathBuf], out: &std::path::Path, gifs: bool) -> Result<()> {
    let opts = pcr_gpu::report::ReportOptions { gifs };
    let s = pcr_gpu::report::report(runs, out, &opts)?;
    eprintln!(
        "{}: {} run(s) in {} group(s), {} skipped; {} PNG(s), {} GIF(s)",
        s.index.display(),
        s.runs,
        s.groups,
        s.skipped,
        s.pngs.len(),
        s.gifs.len()
    );
    Ok(())
}

fn sweep_cmd(a: &SweepArgs) -> Result<()> {
    use pcr_gpu::sweep;
    let tasks = &a.tasks;
    let variants = &a.variants;
    let seeds = &a.seeds;
    let env_steps = a.env_steps;
    let out = a.out.as_deref();
    let obs = &a.obs;
    let sets = &a.sets;
    let backend = a.backend;
    let emit = a.emit;
    let jobs = a.jobs as usize;
    let slurm = sweep::SlurmOptions::parse(a.cpus_per_task.as_deref(), a.time.as_deref())?;
    let spec = sweep::Spec::parse(sweep::SpecArgs {
        tasks,
        variants,
        seeds,
        obs,
        env_steps,
        root: out,
        sets,
        backend: backend.map(backend_kind),
    })?;
    let exe = std::env::current_exe().context("locating the pcr-gpu executable")?;
    match emit {
        SweepEmit::Slurm => {
            let cwd = std::env::current_dir().context("reading the current directory")?;
            let path = sweep::write_slurm(&spec, &exe, &cwd, &slurm)?;
            eprintln!("{} runs -> {}", spec.grid().len(), path.display());
            println!("sbatch {}", path.display());
            Ok(())
        }
        SweepEmit::Local => {
            if a.cpus_per_task.is_some() || a.time.is_some() {
                eprintln!("note: --cpus-per-task and --time only matter for --emit slurm");
            }
            let results = sweep::run_local(&spec, &exe, jobs)?;
            let failed = results.iter().filter(|(_, o)| !o.ok()).count();
            if failed > 0 {
                anyhow::bail!("{failed} of {} runs failed", results.len());
            }
            Ok(())
        }
    }
}
