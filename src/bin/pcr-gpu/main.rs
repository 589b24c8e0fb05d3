//! The `pcr-gpu` command line: parses, builds a configuration, calls the library.
use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::gpu::{self, GpuBackend};
use pcr_gpu::bench;

mod args;
#[macro_use]
mod backend;
mod bench_cmds;
mod env_cmds;
mod report_cmds;
mod train_cmds;
use args::*;
use backend::*;
use bench_cmds::*;
use env_cmds::*;
use report_cmds::*;
use train_cmds::*;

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

#[derive(Subcommand)]
enum Cmd {
    /// List every GPU adapter: backend, type, driver, the limits pcr-gpu requests, features used.
    Devices {
        /// One JSON object per adapter instead of text.
        #[arg(long)]
        json: bool,
    },
    /// List the DeepMind Control tasks: action and state sizes, preset action repeat, camera.
    Tasks {
        /// One JSON object per task instead of text.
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
        /// Write the frames of `frames_at` (the task's camera) here as frame-K.png.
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
    /// Write the final WGSL of every shader module the kernels are built from (its constants
    /// prepended, as compiled), one OUT/NAME.wgsl each, and OUT/shaders.json listing each file's
    /// compute entry points: for another WGSL compiler to check (docs/portability.md).
    Shaders {
        /// Output folder.
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// What this machine is (CPU, caches, C library, MuJoCo) and a digest of each part of the
    /// computation on fixed inputs (float functions, matrix products, physics, rendering, each
    /// variant's update): where two machines' digests differ, their runs part (docs/reproducibility.md).
    Fingerprint {
        /// Only these parts (default: all): libm, matmul, physics, render, update.
        #[arg(long, value_delimiter = ',')]
        parts: Vec<String>,
        /// The backend of the update digests.
        #[arg(long, value_enum, default_value = "cpu")]
        backend: BackendKind,
        /// Batch of the update digests (the runs' 128 by default).
        #[arg(long, default_value_t = 128, value_parser = clap::value_parser!(u32).range(2..=4096))]
        batch: u32,
        /// The fingerprint as one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Compare with a fingerprint saved with --json (e.g. docs/results/fingerprint-zen5.json):
        /// each shared digest same or different, and the host facts that differ; exits 1 when a
        /// digest differs.
        #[arg(long)]
        against: Option<std::path::PathBuf>,
    },
    /// One update of a small agent of a variant, with its batch, noise and state before and after,
    /// for an independent implementation to repeat (scripts/torch-parity):
    /// OUT/checkpoints/parity.safetensors.
    ParityExport {
        #[arg(long, help = variant_help(""))]
        variant: String,
        #[arg(long, value_enum, default_value = "cpu")]
        backend: BackendKind,
        #[arg(long)]
        out: std::path::PathBuf,
    },
}

fn main() {
    pcr_gpu::backend::gpu::private_runtime_dir();
    let cli = Cli::parse();
    let r = match &cli.cmd {
        Cmd::Devices { json } => devices(*json, cli.adapter.as_deref()),
        Cmd::Shaders { out } => shaders(out),
        Cmd::Tasks { json } => tasks(*json),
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
                trials,
            } => bench_env(
                task.as_deref(),
                *steps as usize,
                *pixel_steps as usize,
                *repeat as usize,
                *trials as usize,
            ),
        },
        Cmd::Report { runs, out, gifs } => report_cmd(runs, out, *gifs),
        Cmd::Sweep(a) => sweep_cmd(a),
        Cmd::Fingerprint {
            parts,
            backend,
            batch,
            json,
            against,
        } => fingerprint_cmd(
            cli.adapter.as_deref(),
            parts,
            *backend,
            *batch as usize,
            *json,
            against.as_deref(),
        ),
        Cmd::ParityExport {
            variant,
            backend,
            out,
        } => parity_export(cli.adapter.as_deref(), variant, *backend, out),
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// `parity-export`: the file's path on stdout.
fn parity_export(
    adapter: Option<&str>,
    variant: &str,
    backend: BackendKind,
    out: &std::path::Path,
) -> Result<()> {
    fn on<B: pcr_gpu::backend::Ops>(
        b: &mut B,
        v: pcr_gpu::config::Variant,
        out: &std::path::Path,
    ) -> Result<std::path::PathBuf> {
        Ok(pcr_gpu::parity::export(b, v, out)?)
    }
    let v: pcr_gpu::config::Variant = variant.parse()?;
    let path = on_backend!(backend_kind(backend), adapter, on(v, out))?;
    println!("{}", path.display());
    Ok(())
}

/// `fingerprint`: text or JSON on stdout; with `against`, the comparison (exit 1 on a difference).
fn fingerprint_cmd(
    adapter: Option<&str>,
    parts: &[String],
    backend: BackendKind,
    batch: usize,
    json: bool,
    against: Option<&std::path::Path>,
) -> Result<()> {
    use pcr_gpu::fingerprint::{compare, fingerprint, Fingerprint, PARTS};
    let theirs: Option<Fingerprint> = match against {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading --against {}", p.display()))?;
            Some(serde_json::from_str(&text).with_context(|| {
                format!(
                    "{}: not a fingerprint (write one with pcr-gpu fingerprint --json)",
                    p.display()
                )
            })?)
        }
        None => None,
    };
    let parts: Vec<String> = if parts.is_empty() {
        PARTS.iter().map(|p| p.to_string()).collect()
    } else {
        parts.to_vec()
    };
    // The update digests need a backend; the others run on the CPU whatever it is.
    let needs_backend = parts.iter().any(|p| p == "update");
    let fp = if needs_backend {
        fn on<B: pcr_gpu::backend::Ops>(
            b: &mut B,
            parts: &[String],
            batch: usize,
        ) -> pcr_gpu::Result<Fingerprint> {
            fingerprint(b, parts, batch)
        }
        on_backend!(backend_kind(backend), adapter, on(&parts, batch))?
    } else {
        fingerprint(&mut CpuBackend::new(), &parts, batch)?
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&fp)?);
    } else if theirs.is_none() {
        let h = serde_json::to_value(&fp.host)?;
        for (k, v) in h.as_object().expect("an object") {
            println!("{k:<14} {v}");
        }
        for (k, v) in &fp.digests {
            println!("{k:<40} {}", v.as_str().unwrap_or_default());
        }
    }
    let Some(theirs) = theirs else {
        return Ok(());
    };
    let (host, same) = compare(&fp, &theirs);
    let out = |line: String| {
        if json {
            eprintln!("{line}")
        } else {
            println!("{line}")
        }
    };
    for (k, ours, other) in &host {
        out(format!("host {k:<14} here {ours}, there {other}"));
    }
    for (k, eq) in &same {
        out(format!("{k:<40} {}", if *eq { "same" } else { "DIFFERS" }));
    }
    let differ = same.iter().filter(|(_, eq)| !eq).count();
    out(format!(
        "{} of {} digests agree with {}",
        same.len() - differ,
        same.len(),
        against.expect("compared").display()
    ));
    if differ > 0 {
        std::process::exit(1);
    }
    Ok(())
}
