//! `pcr-gpu devices`, `env-replay` and `env-render`.
use super::*;

pub(super) fn devices(json: bool, wanted: Option<&str>) -> Result<()> {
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

pub(super) fn env_replay(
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

pub(super) fn env_render(task: &str, seed: u32, steps: usize, out: &std::path::Path) -> Result<()> {
    let n = pcr_gpu::env::pixels::render_gif(task, seed, steps, out)?;
    eprintln!("{}: {n} frames of {task} (seed {seed})", out.display());
    Ok(())
}
