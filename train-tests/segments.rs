//! Checkpoints write the replay's frames as segments (only those since the checkpoint before):
//! a replay saved so and loaded is the same replay, across ring wraps and after a checkpoint of
//! the format before segments; a corrupt segment is an error naming it; pruning keeps exactly
//! the segments the kept checkpoints list.
use crate::support::dirs::tmp_dir;
use pcr_gpu::agent::{Frame, FrameKind, Replay, ReplayShape};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::checkpoint::{self, Checkpoint, CHECKPOINTS_DIR};
use std::path::Path;

const BYTES: usize = 3 * 4 * 4;

fn frame(serial: usize) -> Vec<u8> {
    (0..BYTES)
        .map(|i| ((serial * 13 + i) % 253) as u8)
        .collect()
}

fn shape() -> ReplayShape {
    ReplayShape {
        kind: FrameKind::Pixels { bytes: BYTES },
        capacity: 9,
        stack: 3,
        action_dim: 1,
        episode_len: 4,
    }
}

/// Pushes `n` transitions, episodes of 4, frames numbered from `*serial`.
fn push(b: &mut CpuBackend, r: &mut Replay, n: usize, serial: &mut usize, t0: usize) {
    for t in t0..t0 + n {
        if t % 4 == 0 {
            r.start_episode(b, Frame::Pixels(&frame(*serial))).unwrap();
            *serial += 1;
        }
        r.push(b, &[t as f32], t as f32, Frame::Pixels(&frame(*serial)))
            .unwrap();
        *serial += 1;
    }
}

/// The replay's whole content as the format before segments saves it.
fn content(b: &mut CpuBackend, r: &Replay) -> Checkpoint {
    let mut ck = Checkpoint::new();
    r.save(b, &mut ck).unwrap();
    ck
}

/// Saves `r` with segments into `dir` as the checkpoint of `step` (keep 2); returns it.
fn save(b: &mut CpuBackend, r: &mut Replay, dir: &Path, step: u64) -> Checkpoint {
    let mut ck = Checkpoint::new();
    r.save_segments(b, &mut ck, dir).unwrap();
    let p = ck.save(dir, step, 2).unwrap();
    Checkpoint::load(&p).unwrap()
}

fn loaded(b: &mut CpuBackend, ck: &Checkpoint, dir: &Path) -> Replay {
    let frames = Replay::checkpoint_frames(ck, shape().kind).unwrap();
    assert!(frames <= shape().ring_frames());
    // The whole ring: the tests go on storing frames into it.
    let mut r = Replay::new(b, shape()).unwrap();
    r.load(b, ck, dir).unwrap();
    r
}

/// A scratch run directory, a CPU backend and an empty replay of [`shape`].
fn start(name: &str) -> (std::path::PathBuf, CpuBackend, Replay) {
    let mut b = CpuBackend::new();
    let r = Replay::new(&mut b, shape()).unwrap();
    (tmp_dir(name), b, r)
}

fn segments(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir.join(CHECKPOINTS_DIR))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("frames-"))
        .collect();
    v.sort();
    v
}

#[test]
fn a_replay_saved_in_segments_loads_the_same_across_wraps() {
    let (dir, mut b, mut r) = start("segments");
    let ring = shape().ring_frames();
    let (mut serial, mut t) = (0, 0);
    // Two checkpoints within the ring, then more frames than the ring between two.
    for (n, step) in [(5, 1), (3, 2), (2 * ring, 3), (4, 4)] {
        push(&mut b, &mut r, n, &mut serial, t);
        t += n;
        let ck = save(&mut b, &mut r, &dir, step);
        let back = loaded(&mut b, &ck, &dir);
        assert_eq!(
            content(&mut b, &back),
            content(&mut b, &r),
            "after checkpoint {step}"
        );
        // What the loaded replay goes on to store is the same too.
        let (mut s1, mut s2) = (serial, serial);
        let (mut r1, mut r2) = (back, loaded(&mut b, &ck, &dir));
        push(&mut b, &mut r1, 3, &mut s1, t);
        push(&mut b, &mut r2, 3, &mut s2, t);
        assert_eq!(content(&mut b, &r1), content(&mut b, &r2));
    }
    // Each checkpoint wrote only its new frames, but the one after the wrap a whole ring.
    let segs = segments(&dir);
    assert!(
        segs.len() <= 3,
        "pruned to what the 2 kept checkpoints list: {segs:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_checkpoint_of_the_format_before_segments_loads_and_continues() {
    let (dir, mut b, mut r) = start("segments-old");
    let mut serial = 0;
    push(&mut b, &mut r, 30, &mut serial, 0);
    let old = content(&mut b, &r);
    let p = old.save(&dir, 1, 2).unwrap();
    let mut back = loaded(&mut b, &Checkpoint::load(&p).unwrap(), &dir);
    assert_eq!(content(&mut b, &back), old);
    // Its next checkpoint writes the whole ring as one segment, which loads the same.
    let ck = save(&mut b, &mut back, &dir, 2);
    assert_eq!(segments(&dir).len(), 1);
    let again = loaded(&mut b, &ck, &dir);
    assert_eq!(content(&mut b, &again), old);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_corrupt_or_missing_segment_is_an_error_naming_it_and_pruning_keeps_the_listed() {
    let (dir, mut b, mut r) = start("segments-bad");
    let (mut serial, mut cks) = (0, Vec::new());
    for step in 1..=4 {
        push(&mut b, &mut r, 2, &mut serial, 2 * (step - 1));
        cks.push(save(&mut b, &mut r, &dir, step as u64));
    }
    // Checkpoints 3 and 4 are kept, and the segments they list: those of 1 to 4 (the ring has
    // not wrapped), nothing else.
    let listed = |ck: &Checkpoint| {
        checkpoint::parse_segments(ck.meta(checkpoint::SEGMENTS_META).unwrap()).unwrap()
    };
    let want: Vec<String> = listed(&cks[3])
        .into_iter()
        .map(|(a, z)| checkpoint::segment_name(a, z))
        .collect();
    assert_eq!(segments(&dir), want);
    std::fs::write(
        dir.join(CHECKPOINTS_DIR)
            .join("frames-000000000099-000000000100.safetensors"),
        b"x",
    )
    .unwrap();
    save(&mut b, &mut r, &dir, 5);
    assert!(
        !segments(&dir).iter().any(|s| s.contains("99")),
        "an unlisted segment is pruned"
    );
    let seg = dir.join(CHECKPOINTS_DIR).join(&want[1]);
    let mut bytes = std::fs::read(&seg).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&seg, &bytes).unwrap();
    let mut fresh = Replay::new(&mut b, shape()).unwrap();
    let e = fresh.load(&mut b, &cks[3], &dir).unwrap_err().to_string();
    assert!(e.contains(&want[1]) && e.contains("segment"), "{e}");
    std::fs::remove_file(&seg).unwrap();
    let e = fresh.load(&mut b, &cks[3], &dir).unwrap_err().to_string();
    assert!(e.contains(&want[1]), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// What a checkpoint of `scripts/run`'s CPU run (pcr, batch 128, renders of 80, crop 64,
/// cartpole-swingup at repeat 8) costs at 10k, 50k and 100k env steps: with the frames inside
/// (the format before segments) and with segments written every 10k env steps. Prints a table;
/// `cargo test --release --test train -- --ignored --nocapture checkpoint_cost`.
#[test]
#[ignore]
fn checkpoint_cost() {
    use pcr_gpu::agent::Agent;
    use pcr_gpu::config::{Config, ObsKind, Variant};
    use std::time::Instant;
    let mut cfg = Config::preset("cartpole-swingup", Variant::PCR, ObsKind::Pixels).unwrap();
    for kv in ["batch_size=128", "image_size=80", "augmentation=crop"] {
        cfg.apply_set(kv).unwrap();
    }
    let mut b = CpuBackend::new();
    let acfg = pcr_gpu::train::agent_config(&cfg, 1, 5);
    let agent = Agent::new(&mut b, acfg).unwrap();
    let bytes = 3 * 80 * 80;
    let shape = ReplayShape {
        kind: FrameKind::Pixels { bytes },
        capacity: cfg.replay_capacity,
        stack: 3,
        action_dim: 1,
        episode_len: 125,
    };
    let mut r = Replay::with_frames(&mut b, shape, shape.frames_for(12_500), None).unwrap();
    let px: Vec<u8> = (0..bytes).map(|i| (i * 7 % 251) as u8).collect();
    let (old, new) = (tmp_dir("cost-old"), tmp_dir("cost-new"));
    let size = |p: &Path| std::fs::metadata(p).unwrap().len() as f64 / 1e6;
    let dir_size = |d: &Path| -> f64 {
        std::fs::read_dir(d.join(CHECKPOINTS_DIR))
            .unwrap()
            .map(|e| e.unwrap().metadata().unwrap().len() as f64 / 1e6)
            .sum()
    };
    println!("| env steps | frames | inside: s | inside: MB | segments: s | segments: MB (new segment) | disk, inside / segments (MB, keep 2) |");
    let mut t = 0;
    for env in (10_000..=100_000).step_by(10_000) {
        while t < env / 8 {
            if t % 125 == 0 {
                r.start_episode(&mut b, Frame::Pixels(&px)).unwrap();
            }
            r.push(&mut b, &[0.0], 0.0, Frame::Pixels(&px)).unwrap();
            t += 1;
        }
        let t0 = Instant::now();
        let mut ck = Checkpoint::new();
        agent.save(&mut b, &mut ck).unwrap();
        r.save(&mut b, &mut ck).unwrap();
        let p_old = ck.save(&old, env as u64, 2).unwrap();
        let s_old = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let mut ck = Checkpoint::new();
        agent.save(&mut b, &mut ck).unwrap();
        r.save_segments(&mut b, &mut ck, &new).unwrap();
        let p_new = ck.save(&new, env as u64, 2).unwrap();
        let s_new = t0.elapsed().as_secs_f64();
        let seg = segments(&new).pop().unwrap();
        let seg_mb = size(&new.join(CHECKPOINTS_DIR).join(seg));
        println!(
            "| {env} | {} | {s_old:.2} | {:.0} | {s_new:.2} | {:.0} ({seg_mb:.0}) | {:.0} / {:.0} |",
            Replay::checkpoint_frames(&Checkpoint::load(&p_new).unwrap(), shape.kind).unwrap(),
            size(&p_old),
            size(&p_new) + seg_mb,
            dir_size(&old),
            dir_size(&new),
        );
    }
    let _ = std::fs::remove_dir_all(&old);
    let _ = std::fs::remove_dir_all(&new);
}
