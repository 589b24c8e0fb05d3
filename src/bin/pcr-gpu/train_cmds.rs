//! `pcr-gpu train` and `pcr-gpu eval`.
use super::*;

pub(super) fn train_cmd(adapter: Option<&str>, a: &TrainArgs) -> Result<()> {
    use pcr_gpu::config::{Build, Config};
    let resume = a.resume.as_deref();
    let (cfg, dir) = match resume {
        Some(dir) => {
            // A resume keeps the run's config.toml; only these three may change.
            let mut cfg = Config::load_run(dir)?;
            if let Some(n) = a.env_steps {
                cfg.env_steps = n;
            }
            if let Some(b) = a.backend {
                cfg.backend = backend_kind(b);
            }
            if adapter.is_some() {
                cfg.adapter = adapter.map(str::to_string);
            }
            cfg.validate()?;
            (cfg, dir.to_path_buf())
        }
        None => {
            let toml = match a.config.as_deref() {
                Some(path) => Some((
                    std::fs::read_to_string(path)
                        .with_context(|| format!("reading --config {}", path.display()))?,
                    path.display().to_string(),
                )),
                None => None,
            };
            let cfg = Config::build(&Build {
                task: a
                    .task
                    .as_deref()
                    .expect("clap requires --task without --resume"),
                variant: a.variant.as_deref().map(str::parse).transpose()?,
                obs: a.obs.as_deref().map(str::parse).transpose()?,
                toml: toml.as_ref().map(|(t, o)| (t.as_str(), o.as_str())),
                sets: &a.sets,
                seed: a.seed,
                env_steps: a.env_steps,
                backend: a.backend.map(backend_kind),
                adapter,
            })?;
            let dir = a.out.clone().unwrap_or_else(|| {
                std::path::PathBuf::from(format!(
                    "runs/{}-{}-{}-seed{}",
                    cfg.task, cfg.variant, cfg.obs, cfg.seed
                ))
            });
            (cfg, dir)
        }
    };
    let opts = pcr_gpu::train::TrainOptions {
        resume: resume.is_some(),
        progress: true,
        interrupt_at: None,
        replay_chunk_bytes: None,
        stop: Some(stop_on_signals()?),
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
            "checkpoint": summary.checkpoint.as_ref().map(|p| p.display().to_string()),
            "time": summary.time,
            "stopped": summary.stopped,
        })
    );
    if summary.stopped {
        let ck = summary
            .checkpoint
            .as_ref()
            .map_or(String::new(), |p| p.display().to_string());
        eprintln!(
            "stopped at env step {}: checkpoint {ck}; continue with: pcr-gpu train --resume {}",
            summary.env_steps,
            dir.display()
        );
        use std::io::Write as _;
        let _ = std::io::stdout().flush();
        std::process::exit(pcr_gpu::train::STOPPED_EXIT);
    }
    Ok(())
}

/// SIGINT, SIGTERM and SIGUSR1 ask for a clean stop (the flag); the same signal a second time
/// ends the process at once, with 128 + the signal's number, as an unhandled one would.
fn stop_on_signals() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in pcr_gpu::train::STOP_SIGNALS {
        // Registered first, so it sees the flag as the earlier signal left it.
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, stop.clone())?;
        signal_hook::flag::register(sig, stop.clone())?;
    }
    Ok(stop)
}

/// A training run on one backend (announced on stderr): its summary, and the backend's name.
pub(super) fn train_on<B: CliBackend>(
    b: &mut B,
    cfg: &pcr_gpu::config::Config,
    dir: &std::path::Path,
    opts: &pcr_gpu::train::TrainOptions,
) -> (pcr_gpu::Result<pcr_gpu::train::Summary>, String) {
    b.announce();
    (pcr_gpu::train::train(b, cfg, dir, opts), b.name())
}

pub(super) fn eval_cmd(adapter: Option<&str>, a: &EvalArgs) -> Result<()> {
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
