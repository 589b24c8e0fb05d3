//! The commands' arguments (clap).
use super::*;

#[derive(clap::Args)]
pub(super) struct EvalArgs {
    #[arg(long)]
    pub(super) run: std::path::PathBuf,
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=10000))]
    pub(super) episodes: u64,
    /// Also write the first episode as an animated GIF (the run's camera).
    #[arg(long)]
    pub(super) gif: Option<std::path::PathBuf>,
    /// Also write FILE.png: the augmented views (observation, then next observation, each frame
    /// of the stack) of the first samples of the batch the next update would draw from the
    /// checkpoint's replay (pixel runs).
    #[arg(long)]
    pub(super) views: Option<std::path::PathBuf>,
    /// Samples (rows) in the --views image (at most batch_size).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=512))]
    pub(super) view_samples: u64,
    /// Default: the run's backend.
    #[arg(long, value_enum)]
    pub(super) backend: Option<BackendKind>,
}

/// The variant names (`rad` and every registered auxiliary loss), for help texts.
pub(super) fn variant_help(lead: &str) -> String {
    let names: Vec<&str> = pcr_gpu::config::Variant::all()
        .iter()
        .map(|v| v.name())
        .collect();
    format!("{lead}{} (docs/algorithm.md#variants).", names.join(" | "))
}

#[derive(clap::Args)]
pub(super) struct TrainArgs {
    /// The task, e.g. cartpole-swingup (see docs/algorithm.md#presets).
    #[arg(long, required_unless_present = "resume")]
    pub(super) task: Option<String>,
    #[arg(long, help = variant_help(""))]
    pub(super) variant: Option<String>,
    #[arg(long)]
    pub(super) seed: Option<u32>,
    /// Env steps (control steps: agent steps x action repeat).
    #[arg(long)]
    pub(super) env_steps: Option<u64>,
    /// The run directory (default runs/TASK-VARIANT-OBS-seedSEED); must not hold a run.
    #[arg(long)]
    pub(super) out: Option<std::path::PathBuf>,
    #[arg(long, value_enum)]
    pub(super) backend: Option<BackendKind>,
    /// pixels | state.
    #[arg(long)]
    pub(super) obs: Option<String>,
    /// A TOML file of overrides (same keys as --set).
    #[arg(long)]
    pub(super) config: Option<std::path::PathBuf>,
    /// key=value overrides, applied after --config (e.g. --set batch_size=128).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(super) sets: Vec<String>,
    /// Continue the run in DIR from its last checkpoint (its config.toml decides; only
    /// --env-steps, --backend and --adapter may change).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["task", "variant", "seed", "obs", "config", "sets", "out"])]
    pub(super) resume: Option<std::path::PathBuf>,
}

#[derive(clap::Args)]
pub(super) struct SweepArgs {
    /// Comma-separated tasks, e.g. cheetah-run,walker-walk.
    #[arg(long)]
    pub(super) tasks: String,
    #[arg(long, help = variant_help("Comma-separated variants: "))]
    pub(super) variants: String,
    /// 1-5 or 1,3,7.
    #[arg(long)]
    pub(super) seeds: String,
    /// Env steps per run (default: the preset's).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub(super) env_steps: Option<u64>,
    /// The sweep root (default runs/sweep).
    #[arg(long)]
    pub(super) out: Option<std::path::PathBuf>,
    /// pixels | state.
    #[arg(long, default_value = "pixels")]
    pub(super) obs: String,
    /// key=value overrides for every new run (see `train --set`); VARIANT:key=value for that
    /// variant's runs only, applied after the shared ones (e.g. --set drq:image_size=64).
    #[arg(long = "set", value_name = "[VARIANT:]KEY=VALUE")]
    pub(super) sets: Vec<String>,
    #[arg(long, value_enum)]
    pub(super) backend: Option<BackendKind>,
    /// local: run the grid here; slurm: write ROOT/sweep.sbatch (a job array).
    #[arg(long, value_enum)]
    pub(super) emit: SweepEmit,
    /// local: runs at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub(super) jobs: u64,
    /// slurm: CPUs per array task (#SBATCH --cpus-per-task; default 8).
    #[arg(long, value_name = "N")]
    pub(super) cpus_per_task: Option<String>,
    /// slurm: time limit per array task, HH:MM:SS or D-HH:MM:SS (#SBATCH --time; default 48:00:00).
    #[arg(long, value_name = "HH:MM:SS")]
    pub(super) time: Option<String>,
}

#[derive(clap::Args)]
pub(super) struct UpdateArgs {
    #[arg(long, value_enum, default_value = "gpu")]
    pub(super) backend: BackendKind,
    #[arg(long, default_value = "pcr", help = variant_help(""))]
    pub(super) variant: String,
    #[arg(long, default_value_t = 512, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub(super) batch: u32,
    /// The encoder's input side: 84 (crop of 100) or 108 (translate of 100).
    #[arg(long, default_value_t = 108, value_parser = clap::value_parser!(u32).range(15..=512))]
    pub(super) image_size: u32,
    /// Timed updates (after the warm-up updates).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=10000))]
    pub(super) iters: u32,
    /// Untimed updates first (pipelines built, memory touched).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(0..=1000))]
    pub(super) warmup: u32,
    /// Action dimension (6: cheetah-run and walker-walk).
    #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub(super) action_dim: u32,
    /// GPU: after the timing, two more updates with a timestamp per dispatch; one JSON line
    /// per pipeline (its share of the update) on stderr, largest first.
    #[arg(long)]
    pub(super) profile: bool,
}

#[derive(clap::Args)]
pub(super) struct RunArgs {
    #[arg(long, default_value = "cartpole-swingup")]
    pub(super) task: String,
    #[arg(long, default_value = "pcr")]
    pub(super) variant: String,
    #[arg(long, default_value = "pixels")]
    pub(super) obs: String,
    #[arg(long, value_enum, default_value = "gpu")]
    pub(super) backend: BackendKind,
    #[arg(long, default_value_t = 10000, value_parser = clap::value_parser!(u64).range(1..))]
    pub(super) env_steps: u64,
    /// key=value overrides (as train's --set).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(super) sets: Vec<String>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(super) enum SweepEmit {
    Local,
    Slurm,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(super) enum BackendKind {
    Gpu,
    Cpu,
}

#[derive(Subcommand)]
pub(super) enum BenchCmd {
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
        /// Only this task (default: every task of `pcr-gpu tasks`).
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
        /// Times each measurement is taken; a line gives the median rate and every trial's.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100))]
        trials: u64,
    },
}
