//! Whole runs on the CPU backend: an interrupted and resumed run writes the same metrics as an
//! uninterrupted one (bit for bit), and a non-finite loss stops the run naming the loss.
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::Backend;
use pcr_gpu::checkpoint;
use pcr_gpu::config::{Config, ObsKind, Variant};
use pcr_gpu::train::{train, TrainOptions};
use std::path::Path;

pub use crate::support::dirs::tmp_path as tmp;

/// A small run: cartpole (8 agent steps per env step... 125 agent steps an episode).
pub fn small(variant: Variant, obs: ObsKind, env_steps: u64) -> Config {
    let mut c = Config::preset("cartpole-swingup", variant, obs).unwrap();
    for kv in [
        "backend=cpu",
        "batch_size=8",
        "hidden_dim=32",
        "feature_dim=8",
        "num_filters=4",
        "init_steps=60",
        "replay_capacity=1000",
        "eval_every=1000",
        "eval_episodes=1",
        "checkpoint_every=1000",
        "log_every=10",
    ] {
        c.apply_set(kv).unwrap();
    }
    c.env_steps = env_steps;
    c.validate().unwrap();
    c
}

/// The metrics lines without the wall-clock field.
pub fn metrics(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            if let Some(o) = v.as_object_mut() {
                o.remove("steps_per_s");
            }
            v
        })
        .collect()
}

/// The run's TensorBoard events are one file holding the scalars of every metrics line, in order,
/// once each (a resume or a kill leaves none twice and loses none); returns how many.
pub fn assert_tensorboard_matches(dir: &Path) -> usize {
    use pcr_gpu::tensorboard::{event_files, read_events, scalar_events, scalars, What};
    let files = event_files(&dir.join("tb")).unwrap();
    assert_eq!(files.len(), 1, "{}: event files {files:?}", dir.display());
    let events = read_events(&files[0]).unwrap();
    assert!(
        matches!(&events[0].what, Some(What::FileVersion(v)) if v == "brain.Event:2"),
        "the first event names the file version"
    );
    let got = scalar_events(&events);
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let want: Vec<_> = text
        .lines()
        .flat_map(|l| scalars(&serde_json::from_str(l).unwrap()))
        .collect();
    assert_eq!(got.len(), want.len(), "{}: scalar events", dir.display());
    for (i, ((g, _), w)) in got.iter().zip(&want).enumerate() {
        assert!(g.same(w), "{}: scalar {i}: {g:?} != {w:?}", dir.display());
    }
    let mut seen = std::collections::HashSet::new();
    for (g, _) in &got {
        assert!(
            seen.insert((g.tag.clone(), g.step)),
            "{} at step {} twice",
            g.tag,
            g.step
        );
    }
    got.len()
}

fn resume_case(variant: Variant, obs: ObsKind, total: u64, stop: u64) {
    resume_case_on(variant, obs, total, stop, &mut || CpuBackend::new());
}

/// The same on the GPU adapter: one device, so (reductions being trees, not atomics) also bit for
/// bit, which is stricter than the float tolerance the GPU path promises.
fn resume_case_on<B: pcr_gpu::backend::Ops>(
    variant: Variant,
    obs: ObsKind,
    total: u64,
    stop: u64,
    make: &mut dyn FnMut() -> B,
) {
    let cfg = small(variant, obs, total);
    let whole = tmp(&format!("whole-{variant}-{obs}-{total}"));
    let cut = tmp(&format!("cut-{variant}-{obs}-{total}"));
    let opts = TrainOptions::default();
    train(&mut make(), &cfg, &whole, &opts).unwrap();
    // A crash after `stop` env steps: metrics past the last checkpoint are on disk.
    let crash = TrainOptions {
        interrupt_at: Some(stop),
        ..TrainOptions::default()
    };
    train(&mut make(), &cfg, &cut, &crash).unwrap();
    let before = metrics(&cut);
    assert!(
        before.len() < metrics(&whole).len(),
        "the interrupted run stopped early"
    );
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    train(&mut make(), &cfg, &cut, &resume).unwrap();
    let (a, b) = (metrics(&whole), metrics(&cut));
    assert!(a.iter().any(|m| m["kind"] == "update"), "no updates logged");
    assert!(
        a.iter().any(|m| m["kind"] == "eval"),
        "no evaluation logged"
    );
    assert_eq!(a.len(), b.len(), "{variant} {obs}: metrics line counts");
    assert!(assert_tensorboard_matches(&whole) > 0);
    assert_tensorboard_matches(&cut);
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(x, y, "{variant} {obs}: metrics line {i}");
    }
    // hosts.jsonl: one line per process, at the env step it began from, naming this machine.
    let hosts = |d: &std::path::Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(d.join(pcr_gpu::fingerprint::RUN_HOSTS_FILE))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let (hw, hc) = (hosts(&whole), hosts(&cut));
    assert_eq!(hw.len(), 1, "{hw:?}");
    assert_eq!(hc.len(), 2, "{hc:?}");
    let resumed_at = hc[1]["env_step"].as_u64().unwrap();
    assert!(hw[0]["env_step"] == 0 && hc[0]["env_step"] == 0);
    assert!(
        resumed_at > 0 && resumed_at <= stop,
        "resumed at {resumed_at}"
    );
    let here = serde_json::to_value(pcr_gpu::fingerprint::Host::detect()).unwrap();
    for h in hw.iter().chain(&hc) {
        assert_eq!(h["host"], here);
        assert_eq!(h["digests"], hw[0]["digests"]);
    }
    // The final checkpoints hold the same parameters, bit for bit.
    let ca = checkpoint::Checkpoint::load(&checkpoint::latest(&whole).unwrap().unwrap()).unwrap();
    let cb = checkpoint::Checkpoint::load(&checkpoint::latest(&cut).unwrap().unwrap()).unwrap();
    for name in [
        "agent.critic.params",
        "agent.actor.params",
        "agent.critic_target.params",
    ] {
        assert_eq!(ca.f32(name).unwrap(), cb.f32(name).unwrap(), "{name}");
    }
    let _ = std::fs::remove_dir_all(&whole);
    let _ = std::fs::remove_dir_all(&cut);
}

#[test]
fn resumed_state_run_equals_uninterrupted() {
    resume_case(Variant::PCR, ObsKind::State, 3000, 2500);
}

#[test]
fn resumed_state_run_on_the_gpu_equals_uninterrupted() {
    resume_case_on(Variant::PCR, ObsKind::State, 2000, 1500, &mut || {
        pcr_gpu::backend::gpu::GpuBackend::new(None).expect("a GPU adapter")
    });
}

#[test]
fn resumed_pixel_run_equals_uninterrupted() {
    resume_case(
        "pcr-contrastive".parse::<Variant>().unwrap(),
        ObsKind::Pixels,
        2000,
        1500,
    );
}

/// The baselines' own state (DrQ's extra views, CURL's W, its positive view and its encoder
/// moments) survives a resume bit for bit.
#[test]
fn resumed_drq_and_curl_runs_equal_uninterrupted() {
    for v in ["drq", "curl"] {
        resume_case(v.parse::<Variant>().unwrap(), ObsKind::Pixels, 2000, 1500);
    }
}

#[test]
fn a_non_finite_loss_stops_the_run_and_keeps_the_checkpoint() {
    let mut cfg = small(Variant::RAD, ObsKind::State, 6000);
    // Updates start after the first episode (and its checkpoint); a huge step size then blows up.
    cfg.apply_set("init_steps=130").unwrap();
    cfg.apply_set("lr=1e30").unwrap();
    cfg.validate().unwrap();
    let dir = tmp("nan");
    let err = train(&mut CpuBackend::new(), &cfg, &dir, &TrainOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(" at update ")
            && (err.contains("_loss is") || err.contains("alpha is") || err.contains("entropy is")),
        "{err}"
    );
    let last = checkpoint::latest(&dir)
        .unwrap()
        .expect("a checkpoint before the failure");
    assert!(err.contains(&last.display().to_string()), "{err}");
    let ck = checkpoint::Checkpoint::load(&last).unwrap();
    assert!(ck
        .f32("agent.critic.params")
        .unwrap()
        .iter()
        .all(|x| x.is_finite()));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Pixels on the GPU adapter (lavapipe in CI) with the default replay_capacity (100,000): the
/// frame store is sized to the run (a few MiB, not 3 GB), and the run trains and evaluates.
#[test]
fn pixel_run_on_the_gpu_with_the_default_capacity() {
    let mut cfg = small(Variant::PCR, ObsKind::Pixels, 1000);
    cfg.apply_set("replay_capacity=100000").unwrap();
    cfg.validate().unwrap();
    let dir = tmp("gpu-pixels-default-capacity");
    // A device of its own: the test measures what this run allocates.
    let mut g = pcr_gpu::backend::gpu::GpuBackend::new(None).expect("a GPU adapter");
    let s = train(&mut g, &cfg, &dir, &TrainOptions::default()).unwrap();
    assert_eq!(s.env_steps, 1000);
    assert!(s.last_eval.unwrap().is_finite());
    assert!(s.time.updates > 0);
    // 125 transitions and 2 resets of 30,000-byte frames, and the transition table of 100,000.
    let mib = g.allocated_bytes() as f64 / (1 << 20) as f64;
    assert!(mib < 64.0, "{mib:.1} MiB allocated");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The same under WebGPU's default limits (128 MiB bindings, 256 MiB buffers), with the frame
/// store forced into 1 MiB chunks so that batches read across chunks.
#[test]
fn pixel_run_under_webgpu_default_limits() {
    use pcr_gpu::backend::gpu::{GpuBackend, LimitsMode};
    let mut cfg = small(Variant::PCR, ObsKind::Pixels, 1000);
    cfg.apply_set("replay_capacity=100000").unwrap();
    cfg.validate().unwrap();
    let dir = tmp("gpu-pixels-webgpu");
    let mut g = GpuBackend::with_limits(None, LimitsMode::WebGpu).expect("a GPU adapter");
    assert_eq!(g.limits.max_storage_buffer_binding_size, 128 << 20);
    assert_eq!(g.limits.max_buffer_size, 256 << 20);
    let opts = TrainOptions {
        replay_chunk_bytes: Some(1 << 20),
        ..TrainOptions::default()
    };
    let s = train(&mut g, &cfg, &dir, &opts).unwrap();
    assert!(s.last_eval.unwrap().is_finite() && s.time.updates > 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run to 1000 env steps, resumed to 2000 (the replay allocates the rest at the resume, in
/// chunks of another size), ends as a run to 2000 from the start: the same metrics, bit for bit.
#[test]
fn resume_across_a_chunk_allocation_and_a_chunk_size_change() {
    let cfg = small(Variant::PCR, ObsKind::Pixels, 2000);
    let whole = tmp("chunks-whole");
    let cut = tmp("chunks-cut");
    let with = |c: u64| TrainOptions {
        replay_chunk_bytes: Some(c << 20),
        ..TrainOptions::default()
    };
    train(&mut CpuBackend::new(), &cfg, &whole, &with(1)).unwrap();
    let short = Config {
        env_steps: 1000,
        ..cfg.clone()
    };
    train(&mut CpuBackend::new(), &short, &cut, &with(1)).unwrap();
    let resume = TrainOptions {
        resume: true,
        ..with(2)
    };
    train(&mut CpuBackend::new(), &cfg, &cut, &resume).unwrap();
    let (a, b) = (metrics(&whole), metrics(&cut));
    assert!(a.iter().filter(|m| m["kind"] == "eval").count() >= 2);
    assert_eq!(a, b, "metrics of the resumed run");
    let ca = checkpoint::Checkpoint::load(&checkpoint::latest(&whole).unwrap().unwrap()).unwrap();
    let cb = checkpoint::Checkpoint::load(&checkpoint::latest(&cut).unwrap().unwrap()).unwrap();
    assert_eq!(
        ca.f32("agent.critic.params").unwrap(),
        cb.f32("agent.critic.params").unwrap()
    );
    assert_eq!(
        ca.u32("replay.table").unwrap(),
        cb.u32("replay.table").unwrap()
    );
    // Both runs' frames are in two segments (a checkpoint every 1000 env steps; for the cut run
    // one before the resume, one after): the same frames.
    let (fa, sa) = segment_frames(&whole, &ca);
    let (fb, sb) = segment_frames(&cut, &cb);
    assert_eq!((sa, sb), (2, 2), "segments");
    assert_eq!(fa, fb, "the replay's frames");
    let _ = std::fs::remove_dir_all(&whole);
    let _ = std::fs::remove_dir_all(&cut);
}

/// Under WebGPU's default limits a batch whose activations pass a 128 MiB binding fails at start,
/// naming batch_size and the limit, and writes nothing.
#[test]
fn a_batch_too_large_for_webgpu_limits_fails_at_start() {
    use pcr_gpu::backend::gpu::{GpuBackend, LimitsMode};
    let mut cfg = Config::preset("cartpole-swingup", Variant::PCR, ObsKind::Pixels).unwrap();
    cfg.apply_set("batch_size=256").unwrap();
    cfg.validate().unwrap();
    let dir = tmp("webgpu-too-large");
    let mut g = GpuBackend::with_limits(None, LimitsMode::WebGpu).expect("a GPU adapter");
    let e = train(&mut g, &cfg, &dir, &TrainOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("batch_size 256") && e.contains("134217728"),
        "{e}"
    );
    assert!(!dir.exists(), "a refused run created {}", dir.display());
}

/// An evaluation episode's discounted return is sum_t discount^t r_t of the rewards obtained,
/// recomputed here by replaying the same deterministic episode step by step.
#[test]
fn evaluation_reports_the_discounted_return_obtained() {
    use pcr_gpu::agent::Agent;
    use pcr_gpu::env::RandomState;
    use pcr_gpu::train::{agent_config, evaluate, run_env};
    let cfg = small(Variant::RAD, ObsKind::State, 1000);
    let mut b = CpuBackend::new();
    let mut env = run_env(&cfg, cfg.eval_seed).unwrap();
    let mut agent = Agent::new(
        &mut b,
        agent_config(&cfg, env.action_dim(), env.state_dim()),
    )
    .unwrap();
    let eps = evaluate(&mut b, &mut agent, &mut env, cfg.eval_seed, 1, |_| Ok(())).unwrap();
    let mut env = run_env(&cfg, cfg.eval_seed).unwrap();
    env.set_rng(RandomState::new(cfg.eval_seed));
    env.reset().unwrap();
    let (mut rewards, mut q0) = (Vec::new(), None);
    loop {
        let a = agent.act(&mut b, env.obs(), true, 0).unwrap();
        q0.get_or_insert(agent.q_value(&mut b, &a).unwrap() as f64);
        let (r, done) = env.step(&a).unwrap();
        rewards.push(r);
        if done {
            break;
        }
    }
    assert_eq!(rewards.len(), 125);
    let ret: f64 = rewards.iter().sum();
    let disc: f64 = rewards
        .iter()
        .enumerate()
        .map(|(t, r)| (cfg.discount as f64).powi(t as i32) * r)
        .sum();
    let e = eps[0];
    assert_eq!(e.ret, ret);
    assert!(
        (e.disc_return - disc).abs() <= 1e-9 * disc.abs().max(1.0),
        "{e:?} vs {disc}"
    );
    assert!(e.disc_return < e.ret && e.disc_return > 0.0, "{e:?}");
    assert_eq!(Some(e.q_start), q0);
}

/// `image_size` sets the render side: a pixel run at 52 x 52 (crop to 36) stores 52 x 52 frames.
#[test]
fn a_pixel_run_renders_at_the_configured_image_size() {
    let dir = tmp("image-size");
    let mut cfg = small(Variant::PCR, ObsKind::Pixels, 600);
    cfg.apply_set("image_size=52").unwrap();
    cfg.apply_set("augmentation=crop").unwrap();
    cfg.validate().unwrap();
    let mut b = CpuBackend::new();
    let s = train(&mut b, &cfg, &dir, &TrainOptions::default()).unwrap();
    assert_eq!(s.env_steps, 600);
    assert!(s.last_eval.is_some_and(f64::is_finite), "{s:?}");
    let ck = checkpoint::Checkpoint::load(&s.checkpoint.unwrap()).unwrap();
    let frames = pcr_gpu::agent::Replay::checkpoint_frames(
        &ck,
        pcr_gpu::agent::FrameKind::Pixels { bytes: 3 * 52 * 52 },
    )
    .unwrap();
    // 75 transitions, one episode begun: 76 frames of 3 x 52 x 52.
    assert_eq!(frames, 76);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The frames of the segments checkpoint `ck` of run `dir` lists, in order, and their number.
fn segment_frames(dir: &std::path::Path, ck: &checkpoint::Checkpoint) -> (Vec<u32>, usize) {
    let list = checkpoint::parse_segments(ck.meta(checkpoint::SEGMENTS_META).unwrap()).unwrap();
    let mut out = Vec::new();
    for &(a, z) in &list {
        let p = dir
            .join(checkpoint::CHECKPOINTS_DIR)
            .join(checkpoint::segment_name(a, z));
        out.extend(
            checkpoint::Checkpoint::load(&p)
                .unwrap()
                .u32("frames")
                .unwrap(),
        );
    }
    (out, list.len())
}
