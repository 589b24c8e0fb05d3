//! `pcr-gpu devices`, `tasks`, `env-replay` and `env-render`.
use super::*;

pub(super) fn devices(json: bool, wanted: Option<&str>) -> Result<()> {
    let all = gpu::adapters();
    if all.is_empty() {
        anyhow::bail!(
            "no GPU adapter found (searched: {}; this build has {}): install a Vulkan driver (scripts/setup installs lavapipe), or use --backend cpu",
            gpu::searched_backends_text(),
            gpu::compiled_backends().join(", ")
        );
    }
    if !json {
        println!(
            "wgpu backends in this build: {}; searched: {} (choose with WGPU_BACKEND=vulkan|gl|...)",
            gpu::compiled_backends().join(", "),
            gpu::searched_backends_text()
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

/// `pcr-gpu tasks`: every task with its sizes, preset action repeat and camera; `*` marks the
/// paper's six. Written at once, so that a closed pipe (`| head`) ends it quietly.
pub(super) fn tasks(json: bool) -> Result<()> {
    let mut text = String::new();
    for spec in &pcr_gpu::env::SPECS {
        let env = pcr_gpu::env::Env::new(spec.name, 0)?;
        let repeat = pcr_gpu::config::task_preset(spec.name)?.action_repeat;
        let line = if json {
            serde_json::json!({
                "task": spec.name,
                "domain": spec.domain,
                "action_dim": env.action_dim(),
                "obs_dim": env.obs_dim(),
                "action_repeat": repeat,
                "camera": env.camera(),
                "paper": spec.paper,
            })
            .to_string()
        } else {
            format!(
                "{} {:<26} action {:>2}  state {:>3}  action repeat {}  camera {}",
                if spec.paper { "*" } else { " " },
                spec.name,
                env.action_dim(),
                env.obs_dim(),
                repeat,
                env.camera()
            )
        };
        text.push_str(&line);
        text.push('\n');
    }
    if !json {
        text.push_str("* the paper's six (docs/environments.md#tasks)\n");
    }
    use std::io::Write;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}

/// `pcr-gpu shaders --out DIR`: every module's final source and its entry points. The sources do
/// not depend on the adapter, the tuning or the kernel set (those choose among the entry points),
/// so one file per module covers every pipeline the registry builds.
pub(super) fn shaders(out: &std::path::Path) -> Result<()> {
    let all = gpu::registry::reflect_all()?;
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    let mut index = Vec::new();
    for r in &all {
        let file = format!("{}.wgsl", r.name);
        let path = out.join(&file);
        pcr_gpu::atomic::write_atomic(&path, r.source.as_bytes())
            .with_context(|| format!("{}", path.display()))?;
        index.push(serde_json::json!({"file": file, "entries": r.entries}));
    }
    let path = out.join("shaders.json");
    let text = serde_json::to_string_pretty(&index)? + "\n";
    pcr_gpu::atomic::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("{}", path.display()))?;
    let entries: usize = all.iter().map(|r| r.entries.len()).sum();
    println!(
        "{} shader modules, {entries} compute entry points -> {}",
        all.len(),
        out.display()
    );
    Ok(())
}
