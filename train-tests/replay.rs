//! The device replay: transitions refer to the right frames (stacks across resets, the ring
//! wrapping without clobbering live frames), and a drawn batch's observations are those stacks.
use pcr_gpu::agent::{Frame, FrameKind, Replay, ReplayShape};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::{
    AugmentMode, AugmentShape, Backend, Buf, DType, RlOps, SampleBatch, SampleShape,
};

const SIDE: usize = 4;
const BYTES: usize = 3 * SIDE * SIDE;

/// A frame whose every byte encodes its serial number and position.
fn frame(serial: usize) -> Vec<u8> {
    (0..BYTES).map(|i| ((serial * 7 + i) % 251) as u8).collect()
}

/// Every allocated frame's bytes, chunk after chunk (frame ids in order).
fn frame_bytes<B: Backend>(b: &mut B, r: &Replay) -> Vec<u8> {
    let mut bytes = Vec::new();
    for &v in &r.chunks {
        let words = b.read_u32(v).unwrap();
        let all: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
        // A chunk's frames, without the padding of its last word.
        bytes.extend_from_slice(&all[..(all.len() / BYTES) * BYTES]);
    }
    bytes
}

#[test]
fn transitions_refer_to_the_stacked_frames_across_resets_and_wraps() {
    let mut b = CpuBackend::new();
    let (cap, stack, a, ep) = (7, 3, 2, 3);
    let shape = ReplayShape {
        kind: FrameKind::Pixels { bytes: BYTES },
        capacity: cap,
        stack,
        action_dim: a,
        episode_len: ep,
    };
    let mut r = Replay::new(&mut b, shape).unwrap();
    // What each stored transition should be: the serials of its 4 frames, its action, reward.
    let mut expected: Vec<(Vec<usize>, Vec<f32>, f32)> = Vec::new();
    let mut serial = 0;
    let mut cur: Vec<usize> = Vec::new();
    for t in 0..40 {
        if t % ep == 0 {
            r.start_episode(&mut b, Frame::Pixels(&frame(serial)))
                .unwrap();
            cur = vec![serial; stack];
            serial += 1;
        }
        let act = vec![t as f32, -(t as f32)];
        r.push(&mut b, &act, t as f32 * 0.5, Frame::Pixels(&frame(serial)))
            .unwrap();
        let mut row = cur.clone();
        row.push(serial);
        expected.push((row, act, t as f32 * 0.5));
        cur.remove(0);
        cur.push(serial);
        serial += 1;
    }
    assert_eq!(r.size(), cap);
    let table = b.read_u32(r.table.view()).unwrap();
    let bytes = frame_bytes(&mut b, &r);
    let acts = b.read(r.actions.view()).unwrap();
    let rews = b.read(r.rewards.view()).unwrap();
    // The ring holds the last `cap` transitions, at slot t % cap.
    for (t, (want, act, rew)) in expected.iter().enumerate().skip(expected.len() - cap) {
        let slot = t % cap;
        let ids = &table[slot * (stack + 1)..(slot + 1) * (stack + 1)];
        for (k, (&id, &s)) in ids.iter().zip(want).enumerate() {
            let got = &bytes[id as usize * BYTES..(id as usize + 1) * BYTES];
            assert_eq!(
                got,
                &frame(s)[..],
                "transition {t} frame {k}: id {id} holds another frame"
            );
        }
        assert_eq!(
            &acts[slot * a..(slot + 1) * a],
            &act[..],
            "transition {t} action"
        );
        assert_eq!(rews[slot], *rew, "transition {t} reward");
    }
}

#[test]
fn a_drawn_batch_is_the_stacks_of_the_drawn_transitions() {
    let mut b = CpuBackend::new();
    let (cap, stack, a, n) = (6, 3, 1, 16);
    let shape = ReplayShape {
        kind: FrameKind::Pixels { bytes: BYTES },
        capacity: cap,
        stack,
        action_dim: a,
        episode_len: 4,
    };
    let mut r = Replay::new(&mut b, shape).unwrap();
    let mut serial = 0;
    for t in 0..cap {
        if t % 4 == 0 {
            r.start_episode(&mut b, Frame::Pixels(&frame(serial)))
                .unwrap();
            serial += 1;
        }
        r.push(&mut b, &[t as f32], t as f32, Frame::Pixels(&frame(serial)))
            .unwrap();
        serial += 1;
    }
    let s = SampleShape {
        n,
        stack,
        a,
        max_off: 0,
        same_offsets: true,
    };
    let [io, inx, oo, on, ao, ro] = sample(&mut b, &r, [5, 3], s);
    let shape = AugmentShape {
        n,
        stack,
        channels: 3,
        src: SIDE,
        out: SIDE,
        mode: AugmentMode::Crop,
    };
    let obs = b.alloc_f32(n * stack * BYTES).unwrap();
    let next = b.alloc_f32(n * stack * BYTES).unwrap();
    b.augment(r.frames(), io.view(), oo.view(), obs.view(), shape)
        .unwrap();
    b.augment(r.frames(), inx.view(), on.view(), next.view(), shape)
        .unwrap();
    let (obs, next) = (b.read(obs.view()).unwrap(), b.read(next.view()).unwrap());
    let table = b.read_u32(r.table.view()).unwrap();
    let bytes = frame_bytes(&mut b, &r);
    let rewards = b.read(ro.view()).unwrap();
    let actions = b.read(ao.view()).unwrap();
    for i in 0..n {
        // Rewards and actions were t; they name the transition drawn.
        let t = rewards[i] as usize;
        assert_eq!(
            actions[i], t as f32,
            "sample {i}: action and reward from one transition"
        );
        let row = &table[t * (stack + 1)..(t + 1) * (stack + 1)];
        for k in 0..stack {
            for (which, img, id) in [("obs", &obs, row[k]), ("next", &next, row[k + 1])] {
                let want: Vec<f32> = bytes[id as usize * BYTES..(id as usize + 1) * BYTES]
                    .iter()
                    .map(|&v| v as f32 / 255.0)
                    .collect();
                let got = &img[(i * stack + k) * BYTES..(i * stack + k + 1) * BYTES];
                assert_eq!(
                    got,
                    &want[..],
                    "sample {i} (transition {t}) {which} frame {k}"
                );
            }
        }
    }
}

/// A 3 x 100 x 100 frame (the real size) whose bytes encode its serial.
fn big_frame(serial: usize) -> Vec<u8> {
    (0..30_000)
        .map(|i| ((serial * 131 + i * 7) % 253) as u8)
        .collect()
}

/// Fills `r` with `len` transitions in episodes of `ep` steps (frames `big_frame(serial)`).
fn fill_big<B: Backend>(b: &mut B, r: &mut Replay, len: usize, ep: usize) {
    let mut serial = 0;
    for t in 0..len {
        if t % ep == 0 {
            r.start_episode(b, Frame::Pixels(&big_frame(serial)))
                .unwrap();
            serial += 1;
        }
        let act = [t as f32 * 0.01, -(t as f32) * 0.02];
        r.push(b, &act, t as f32, Frame::Pixels(&big_frame(serial)))
            .unwrap();
        serial += 1;
    }
}

/// `sample_batch` from `r` with key `[seed, counter, r.size()]` into fresh buffers:
/// `[idx_obs, idx_next, offs_obs, offs_next, actions, rewards]`.
fn sample<B: Backend + RlOps>(b: &mut B, r: &Replay, key: [u32; 2], s: SampleShape) -> [Buf; 6] {
    let u = |b: &mut B, len| b.alloc(len, DType::U32).unwrap();
    let (n, stack) = (s.n, s.stack);
    let (io, inx, oo, on) = (u(b, n * stack), u(b, n * stack), u(b, 2 * n), u(b, 2 * n));
    let (ao, ro) = (b.alloc_f32(n * s.a).unwrap(), b.alloc_f32(n).unwrap());
    let key = b.upload_u32(&[key[0], key[1], r.size() as u32]).unwrap();
    b.sample_batch(SampleBatch {
        key: key.view(),
        table: r.table.view(),
        actions: r.actions.view(),
        rewards: r.rewards.view(),
        idx_obs: io.view(),
        idx_next: inx.view(),
        offs_obs: oo.view(),
        offs_next: on.view(),
        act_out: ao.view(),
        rew_out: ro.view(),
        shape: s,
    })
    .unwrap();
    [io, inx, oo, on, ao, ro]
}

/// A drawn batch (frame ids, offsets, actions, rewards) and its augmented obs and next obs.
fn draw<B: Backend + RlOps>(
    b: &mut B,
    r: &Replay,
    n: usize,
    s: AugmentShape,
    same: bool,
) -> (Vec<u32>, Vec<f32>) {
    let stack = r.stack;
    let shape = SampleShape {
        n,
        stack,
        a: r.action_dim,
        max_off: s.max_offset() as u32,
        same_offsets: same,
    };
    let [io, inx, oo, on, ao, ro] = sample(b, r, [11, 7], shape);
    let obs = b.alloc_f32(s.out_len()).unwrap();
    let next = b.alloc_f32(s.out_len()).unwrap();
    b.augment(r.frames(), io.view(), oo.view(), obs.view(), s)
        .unwrap();
    b.augment(r.frames(), inx.view(), on.view(), next.view(), s)
        .unwrap();
    let mut ids = Vec::new();
    for v in [io, inx, oo, on] {
        ids.extend(b.read_u32(v.view()).unwrap());
    }
    let mut vals = Vec::new();
    for v in [ao, ro, obs, next] {
        vals.extend(b.read(v.view()).unwrap());
    }
    (ids, vals)
}

/// Frames of the real size in 1 MiB chunks (34 frames each), so that stacks straddle chunks and
/// (capacity 60) the ring wraps across them: the GPU's batches equal the CPU's bit for bit, and
/// the CPU's equal the frames by direct indexing.
#[test]
fn chunked_replay_batches_on_the_gpu_equal_the_cpu_bit_for_bit() {
    let mut g = crate::support::gpu::gpu();
    let mut c = CpuBackend::new();
    let kind = FrameKind::Pixels { bytes: 30_000 };
    for (cap, len) in [(200, 120), (60, 150)] {
        let shape = ReplayShape {
            kind,
            capacity: cap,
            stack: 3,
            action_dim: 2,
            episode_len: 25,
        };
        let frames = shape.frames_for(len);
        let mut rc = Replay::with_frames(&mut c, shape, frames, Some(1 << 20)).unwrap();
        let mut rg = Replay::with_frames(&mut *g, shape, frames, Some(1 << 20)).unwrap();
        assert_eq!(rc.per_chunk, 34);
        assert!(rc.chunks.len() >= 2, "{} chunks", rc.chunks.len());
        fill_big(&mut c, &mut rc, len, 25);
        fill_big(&mut *g, &mut rg, len, 25);
        for (s, same) in [
            (
                AugmentShape {
                    n: 128,
                    stack: 3,
                    channels: 3,
                    src: 100,
                    out: 84,
                    mode: AugmentMode::Crop,
                },
                false,
            ),
            (
                AugmentShape {
                    n: 64,
                    stack: 3,
                    channels: 3,
                    src: 100,
                    out: 108,
                    mode: AugmentMode::Translate,
                },
                true,
            ),
        ] {
            let (ic, vc) = draw(&mut c, &rc, s.n, s, same);
            let (ig, vg) = draw(&mut *g, &rg, s.n, s, same);
            assert_eq!(ic, ig, "cap {cap}: batch frame ids and offsets");
            let straddle = ic[..2 * s.n * 3]
                .chunks(3)
                .filter(|st| st.iter().any(|&f| f as usize / 34 != st[0] as usize / 34))
                .count();
            assert!(
                straddle > 0,
                "cap {cap} {:?}: no stack straddles chunks",
                s.mode
            );
            let differ = vc
                .iter()
                .zip(&vg)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(
                differ, 0,
                "cap {cap} {:?}: {differ} values differ GPU vs CPU",
                s.mode
            );
            // The CPU's observations are the frames themselves (crop: offsets index the window).
            if s.mode == AugmentMode::Crop {
                let n = s.n;
                let obs = &vc[3 * n..3 * n + s.out_len()];
                let plane = 84 * 84;
                let bytes = frame_bytes_big(&mut c, &rc);
                for i in 0..n {
                    let (row, col) = (ic[6 * n + 2 * i] as usize, ic[6 * n + 2 * i + 1] as usize);
                    let f = ic[i * 3] as usize;
                    let want = bytes[f * 30_000 + row * 100 + col] as f32 / 255.0;
                    assert_eq!(
                        obs[i * 9 * plane],
                        want,
                        "sample {i}: frame {f} at ({row}, {col})"
                    );
                }
            }
        }
    }
}

/// Every allocated frame's bytes in id order (30000-byte frames).
fn frame_bytes_big<B: Backend>(b: &mut B, r: &Replay) -> Vec<u8> {
    let mut bytes = Vec::new();
    for &v in &r.chunks {
        bytes.extend(b.read_u32(v).unwrap().iter().flat_map(|w| w.to_le_bytes()));
    }
    bytes
}

/// A run's replay takes device memory for the frames it will write, not the whole capacity, and
/// a frame past that is an error (never a write out of the allocation).
#[test]
fn a_replay_sized_to_the_run_allocates_only_its_frames() {
    let mut c = CpuBackend::new();
    let kind = FrameKind::Pixels { bytes: 30_000 };
    let shape = ReplayShape {
        kind,
        capacity: 100_000,
        stack: 3,
        action_dim: 1,
        episode_len: 125,
    };
    let frames = shape.frames_for(150);
    assert_eq!(frames, 150 + 2 + 3 + 2);
    let before = c.allocated_bytes();
    let mut r = Replay::with_frames(&mut c, shape, frames, None).unwrap();
    let bytes = c.allocated_bytes() - before;
    // Frames, plus the table (4 ids), action and reward of 100,000 transitions.
    assert_eq!(bytes, frames as u64 * 30_000 + 100_000 * 4 * 6);
    assert_eq!(r.frame_cap, Replay::ring_frames(100_000, 3, 125));
    let f = big_frame(0);
    r.start_episode(&mut c, Frame::Pixels(&f)).unwrap();
    for _ in 0..frames - 1 {
        r.push(&mut c, &[0.0], 0.0, Frame::Pixels(&f)).unwrap();
    }
    let e = r
        .push(&mut c, &[0.0], 0.0, Frame::Pixels(&f))
        .unwrap_err()
        .to_string();
    assert!(e.contains("past the") && e.contains("allocated"), "{e}");
}
