//! The device replay: transitions refer to the right frames (stacks across resets, the ring
//! wrapping without clobbering live frames), and a drawn batch's observations are those stacks.
use pcr_gpu::agent::{Frame, FrameKind, Replay};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::{AugmentMode, AugmentShape, Backend, DType, RlOps, SampleShape};

const SIDE: usize = 4;
const BYTES: usize = 3 * SIDE * SIDE;

/// A frame whose every byte encodes its serial number and position.
fn frame(serial: usize) -> Vec<u8> {
    (0..BYTES).map(|i| ((serial * 7 + i) % 251) as u8).collect()
}

#[test]
fn transitions_refer_to_the_stacked_frames_across_resets_and_wraps() {
    let mut b = CpuBackend::new();
    let (cap, stack, a, ep) = (7, 3, 2, 3);
    let mut r = Replay::new(
        &mut b,
        FrameKind::Pixels { bytes: BYTES },
        cap,
        stack,
        a,
        ep,
    )
    .unwrap();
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
    let frames = b.read_u32(r.frames.view()).unwrap();
    let bytes: Vec<u8> = frames.iter().flat_map(|w| w.to_le_bytes()).collect();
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
    let mut r = Replay::new(&mut b, FrameKind::Pixels { bytes: BYTES }, cap, stack, a, 4).unwrap();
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
    let u = |b: &mut CpuBackend, len| b.alloc(len, DType::U32).unwrap();
    let (io, inx, oo, on) = (
        u(&mut b, n * stack),
        u(&mut b, n * stack),
        u(&mut b, 2 * n),
        u(&mut b, 2 * n),
    );
    let (ao, ro) = (b.alloc_f32(n * a).unwrap(), b.alloc_f32(n).unwrap());
    let s = SampleShape {
        n,
        stack,
        a,
        max_off: 0,
        same_offsets: true,
    };
    let key = b.upload_u32(&[5, 3, r.size() as u32]).unwrap();
    b.sample_batch(
        key.view(),
        r.table.view(),
        r.actions.view(),
        r.rewards.view(),
        io.view(),
        inx.view(),
        oo.view(),
        on.view(),
        ao.view(),
        ro.view(),
        s,
    )
    .unwrap();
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
    b.augment(r.frames.view(), io.view(), oo.view(), obs.view(), shape)
        .unwrap();
    b.augment(r.frames.view(), inx.view(), on.view(), next.view(), shape)
        .unwrap();
    let (obs, next) = (b.read(obs.view()).unwrap(), b.read(next.view()).unwrap());
    let table = b.read_u32(r.table.view()).unwrap();
    let frames = b.read_u32(r.frames.view()).unwrap();
    let bytes: Vec<u8> = frames.iter().flat_map(|w| w.to_le_bytes()).collect();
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
