//! Replay sampling and noise from the counter-based RNG: sample_batch GPU against CPU bit for bit
//! and against the formula through the host `draw`, coverage of the transitions, the offset modes,
//! bad sizes; randn GPU against CPU, its moments, and independence across counters, streams, seeds;
//! randint GPU against CPU and the formula.
use crate::common::*;
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::backend::{draw, randn_value, Backend, DType, RlOps, SampleBatch, SampleShape, View};
use rand::RngExt;

/// A replay store of `cap` transitions: table row `t` holds frame ids `1000 t + j` (so a sampled
/// id names its transition), actions and rewards random.
struct Replay {
    table: Vec<u32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
}

fn replay(seed: u64, cap: usize, s: SampleShape) -> Replay {
    let table = (0..cap)
        .flat_map(|t| (0..=s.stack).map(move |j| (1000 * t + j) as u32))
        .collect();
    Replay {
        table,
        actions: to32(&randv(seed, cap * s.a, 1.0)),
        rewards: to32(&randv(seed + 1, cap, 3.0)),
    }
}

/// The six outputs of one sample_batch, read back.
#[derive(Debug, PartialEq)]
struct Batch {
    idx_obs: Vec<u32>,
    idx_next: Vec<u32>,
    offs_obs: Vec<u32>,
    offs_next: Vec<u32>,
    act: Vec<f32>,
    rew: Vec<f32>,
}

impl Batch {
    /// f32 compared by bits: the gather is exact.
    fn bits(&self) -> (Vec<u32>, Vec<u32>) {
        (
            self.act.iter().map(|v| v.to_bits()).collect(),
            self.rew.iter().map(|v| v.to_bits()).collect(),
        )
    }
}

/// Where the outputs live: each in its own buffer (at offsets), or the u32 ones in one buffer and
/// the f32 ones in another (one GPU dispatch each), around unwritten gaps.
#[derive(Clone, Copy)]
enum Layout {
    Apart,
    Shared,
}

/// Uploads the replay (at offsets inside larger buffers) and runs one sample_batch.
fn run_sample<B: Backend + RlOps>(
    b: &mut B,
    r: &Replay,
    seed: u32,
    counter: u32,
    size: u32,
    s: SampleShape,
    layout: Layout,
) -> Batch {
    let pad_u = |b: &mut B, d: &[u32], pad: usize| {
        let mut v = vec![u32::MAX; pad];
        v.extend_from_slice(d);
        v.push(u32::MAX);
        b.upload_u32(&v).unwrap().slice(pad, d.len())
    };
    let pad_f = |b: &mut B, d: &[f32], pad: usize| {
        let mut v = vec![f32::NAN; pad];
        v.extend_from_slice(d);
        v.push(f32::NAN);
        b.upload(&v).unwrap().slice(pad, d.len())
    };
    let table = pad_u(b, &r.table, 3);
    let actions = pad_f(b, &r.actions, 1);
    let rewards = pad_f(b, &r.rewards, 2);
    let (ns, n2, na) = (s.n * s.stack, 2 * s.n, s.n * s.a);
    let views: [View; 6] = match layout {
        Layout::Apart => {
            let u = |b: &mut B, len: usize| pad_u(b, &vec![u32::MAX; len], 1);
            let f = |b: &mut B, len: usize| pad_f(b, &vec![f32::NAN; len], 2);
            [u(b, ns), u(b, ns), u(b, n2), u(b, n2), f(b, na), f(b, s.n)]
        }
        Layout::Shared => {
            // u32: [gap][offs_next][idx_obs][gap][offs_obs][idx_next][gap]; f32: [rew][gap][act].
            let ub = b.upload_u32(&vec![u32::MAX; 3 + 2 * ns + 2 * n2]).unwrap();
            let fb = b.upload(&vec![f32::NAN; na + s.n + 1]).unwrap();
            [
                ub.slice(1 + n2, ns),
                ub.slice(2 + 2 * n2 + ns, ns),
                ub.slice(2 + n2 + ns, n2),
                ub.slice(1, n2),
                fb.slice(s.n + 1, na),
                fb.slice(0, s.n),
            ]
        }
    };
    let [io, inx, oo, on, ao, ro] = views;
    let key = pad_u(b, &[seed, counter, size], 2);
    b.sample_batch(SampleBatch {
        key,
        table,
        actions,
        rewards,
        idx_obs: io,
        idx_next: inx,
        offs_obs: oo,
        offs_next: on,
        act_out: ao,
        rew_out: ro,
        shape: s,
    })
    .unwrap();
    if let Layout::Shared = layout {
        let all = b.read_u32(io.buf().view()).unwrap();
        for k in [0, 1 + n2 + ns, 2 + 2 * ns + 2 * n2] {
            assert_eq!(all[k], u32::MAX, "a u32 gap was written");
        }
        assert!(b.read(ao.buf().slice(s.n, 1)).unwrap()[0].is_nan());
    }
    Batch {
        idx_obs: b.read_u32(io).unwrap(),
        idx_next: b.read_u32(inx).unwrap(),
        offs_obs: b.read_u32(oo).unwrap(),
        offs_next: b.read_u32(on).unwrap(),
        act: b.read(ao).unwrap(),
        rew: b.read(ro).unwrap(),
    }
}

/// The batch straight from the definition, through the host's `draw`.
fn sample_reference(r: &Replay, seed: u32, counter: u32, size: u32, s: SampleShape) -> Batch {
    let st = s.stack;
    let range = s.max_off + 1;
    let mut b = Batch {
        idx_obs: vec![],
        idx_next: vec![],
        offs_obs: vec![],
        offs_next: vec![],
        act: vec![],
        rew: vec![],
    };
    for i in 0..s.n {
        let t = (draw(seed, counter, 0, i as u32) % size) as usize;
        for j in 0..st {
            b.idx_obs.push(r.table[t * (st + 1) + j]);
            b.idx_next.push(r.table[t * (st + 1) + 1 + j]);
        }
        b.act.extend_from_slice(&r.actions[t * s.a..(t + 1) * s.a]);
        b.rew.push(r.rewards[t]);
        for k in 2 * i..2 * i + 2 {
            let o = draw(seed, counter, 1, k as u32) % range;
            b.offs_obs.push(o);
            b.offs_next.push(if s.same_offsets {
                o
            } else {
                draw(seed, counter, 2, k as u32) % range
            });
        }
    }
    b
}

fn sshape(n: usize, a: usize, max_off: u32, same_offsets: bool) -> SampleShape {
    SampleShape {
        n,
        stack: 3,
        a,
        max_off,
        same_offsets,
    }
}

/// The host's draw is the documented composition of the PCG hash (pinned values guard against a
/// silent change of the stream every run depends on).
#[test]
fn draw_is_the_documented_hash() {
    let pcg = pcr_gpu::backend::pcg;
    let manual = |x: u32| {
        let s = (x as u64 * 747796405 + 2891336453) as u32;
        let w = (((s >> ((s >> 28) + 4)) ^ s) as u64 * 277803737) as u32;
        (w >> 22) ^ w
    };
    for x in [0u32, 1, 2, 12345, u32::MAX, 0x8000_0000] {
        assert_eq!(pcg(x), manual(x), "pcg({x})");
    }
    assert_eq!(
        draw(7, 11, 2, 5),
        manual(manual(manual(manual(5) ^ 2) ^ 11) ^ 7)
    );
}

#[test]
fn sample_batch_gpu_matches_cpu_bitwise() {
    let cases = [
        (sshape(8, 6, 16, false), 37, 37, Layout::Apart),
        (sshape(300, 1, 24, true), 50, 29, Layout::Apart),
        (sshape(9, 2, 4, false), 20, 13, Layout::Shared),
        (sshape(5, 3, 0, true), 6, 1, Layout::Shared),
    ];
    for (ci, &(s, cap, size, layout)) in cases.iter().enumerate() {
        let r = replay(100 + ci as u64, cap, s);
        let (seed, counter) = (0xC0FFEE + ci as u32, 17 * ci as u32);
        let want = sample_reference(&r, seed, counter, size, s);
        let c = run_sample(&mut CpuBackend::new(), &r, seed, counter, size, s, layout);
        let mut g = gpu();
        let gg = run_sample(&mut *g, &r, seed, counter, size, s, layout);
        assert_eq!(c, want, "cpu sample_batch {s:?} vs the definition");
        assert_eq!(gg.idx_obs, c.idx_obs, "{s:?} idx_obs");
        assert_eq!(gg.idx_next, c.idx_next, "{s:?} idx_next");
        assert_eq!(gg.offs_obs, c.offs_obs, "{s:?} offs_obs");
        assert_eq!(gg.offs_next, c.offs_next, "{s:?} offs_next");
        assert_eq!(gg.bits(), c.bits(), "{s:?} act/rew bits");
        // Every index names a filled transition, and next obs is obs shifted by one frame.
        for i in 0..s.n {
            let t = c.idx_obs[i * 3] / 1000;
            assert!(t < size, "transition {t} past size {size}");
            for j in 0..3 {
                assert_eq!(c.idx_obs[i * 3 + j], 1000 * t + j as u32);
                assert_eq!(c.idx_next[i * 3 + j], 1000 * t + j as u32 + 1);
            }
            assert_eq!(c.rew[i], r.rewards[t as usize]);
        }
    }
}

/// Over many counters every one of `size` transitions is drawn, about equally often (chi-square
/// against uniform, 49 degrees of freedom: mean 49, sd 10; the bound is 6 sd out), and every
/// offset value in 0..=max_off appears.
#[test]
fn sample_batch_covers_all_transitions() {
    let (cap, size) = (64usize, 50u32);
    let s = sshape(64, 1, 8, false);
    let r = replay(200, cap, s);
    let mut c = CpuBackend::new();
    let mut counts = vec![0u64; size as usize];
    let mut ofs_seen = [0u64; 9];
    let counters = 200;
    for counter in 0..counters {
        let b = run_sample(&mut c, &r, 99, counter, size, s, Layout::Apart);
        for i in 0..s.n {
            let t = (b.idx_obs[i * 3] / 1000) as usize;
            assert!(t < size as usize);
            counts[t] += 1;
        }
        for &o in b.offs_obs.iter().chain(&b.offs_next) {
            assert!(o <= s.max_off, "offset {o} past {}", s.max_off);
            ofs_seen[o as usize] += 1;
        }
    }
    let total = (counters as usize * s.n) as f64;
    let e = total / size as f64;
    let chi2: f64 = counts.iter().map(|&k| (k as f64 - e).powi(2) / e).sum();
    assert!(counts.iter().all(|&k| k > 0), "a transition never drawn");
    assert!(chi2 < 49.0 + 6.0 * 98f64.sqrt(), "chi-square {chi2}");
    assert!(ofs_seen.iter().all(|&k| k > 0), "an offset never drawn");
    // Different counters give different batches.
    let b0 = run_sample(&mut c, &r, 99, 0, size, s, Layout::Apart);
    let b1 = run_sample(&mut c, &r, 99, 1, size, s, Layout::Apart);
    assert_ne!(b0.idx_obs, b1.idx_obs);
}

/// same_offsets: next obs takes the obs offsets; otherwise independent draws (mostly different),
/// all within 0..=max_off; max_off 0 gives zeros.
#[test]
fn sample_batch_offset_modes() {
    let cap = 10;
    for &max_off in &[0u32, 3, 16] {
        let same = sshape(200, 2, max_off, true);
        let indep = SampleShape {
            same_offsets: false,
            ..same
        };
        let r = replay(300, cap, same);
        let mut g = gpu();
        let bs = run_sample(&mut *g, &r, 5, 6, cap as u32, same, Layout::Apart);
        let bi = run_sample(&mut *g, &r, 5, 6, cap as u32, indep, Layout::Apart);
        assert_eq!(bs.offs_next, bs.offs_obs, "same_offsets max_off={max_off}");
        // The obs offsets and indices do not depend on the mode.
        assert_eq!(bi.offs_obs, bs.offs_obs);
        assert_eq!(bi.idx_obs, bs.idx_obs);
        for b in [&bs, &bi] {
            assert!(b.offs_obs.iter().chain(&b.offs_next).all(|&o| o <= max_off));
        }
        let differ = bi
            .offs_next
            .iter()
            .zip(&bi.offs_obs)
            .filter(|(a, b)| a != b)
            .count();
        if max_off == 0 {
            assert!(bi.offs_obs.iter().chain(&bi.offs_next).all(|&o| o == 0));
        } else {
            // P(equal) = 1 / (max_off + 1) per value: at most 1/4 of 400 on average.
            assert!(
                differ > 200,
                "only {differ} of 400 independent offsets differ"
            );
            let top = bi.offs_next.iter().filter(|&&o| o == max_off).count();
            assert!(top > 0, "max_off {max_off} never drawn");
        }
    }
}

/// `checks_size`: the CPU rejects a size outside 1..=capacity; the GPU (which cannot see it without
/// a read-back) clamps it into that range.
fn bad_sample<B: Backend + RlOps>(b: &mut B, checks_size: bool) {
    let (cap, s) = (6usize, sshape(4, 2, 3, false));
    let table = b
        .upload_u32(&(0..cap as u32 * 4).collect::<Vec<_>>())
        .unwrap();
    let actions = b.alloc_f32(cap * 2).unwrap();
    let rewards = b
        .upload(&(0..cap).map(|t| t as f32).collect::<Vec<_>>())
        .unwrap();
    let u = |b: &mut B, len| b.alloc(len, DType::U32).unwrap().view();
    let (io, inx, oo, on) = (u(b, 12), u(b, 12), u(b, 8), u(b, 8));
    let ao = b.alloc_f32(8).unwrap().view();
    let ro = b.alloc_f32(4).unwrap().view();
    let key = u(b, 3);
    let run_key = |b: &mut B, key: View, size, table, io, ro, s| {
        b.write_u32(key, &[1, 2, size][..key.len]).unwrap();
        b.sample_batch(SampleBatch {
            key,
            table,
            actions: actions.view(),
            rewards: rewards.view(),
            idx_obs: io,
            idx_next: inx,
            offs_obs: oo,
            offs_next: on,
            act_out: ao,
            rew_out: ro,
            shape: s,
        })
        .map_err(|e| e.to_string())
    };
    let run = |b: &mut B, size, table, io, ro, s| run_key(b, key, size, table, io, ro, s);
    let t = table.view();
    assert!(run(b, cap as u32, t, io, ro, s).is_ok());
    let full = (b.read_u32(io).unwrap(), b.read(ro).unwrap());
    assert!(run(b, 1, t, io, ro, s).is_ok());
    assert_eq!(
        b.read(ro).unwrap(),
        vec![0.0; 4],
        "size 1 draws transition 0"
    );
    for size in [0, cap as u32 + 1, u32::MAX] {
        let r = run(b, size, t, io, ro, s);
        if checks_size {
            let e = r.unwrap_err();
            assert!(e.contains("sample_batch") && e.contains("size"), "{e}");
        } else {
            r.unwrap();
            let got = (b.read_u32(io).unwrap(), b.read(ro).unwrap());
            if size == 0 {
                assert_eq!(got.1, vec![0.0; 4], "size 0 not clamped to 1");
            } else {
                assert_eq!(got, full, "size {size} not clamped to the capacity");
            }
        }
    }
    let e = run(b, 3, table.slice(0, 20), io, ro, s).unwrap_err();
    assert!(e.contains("table"), "{e}");
    let e = run(b, 3, t, io.slice(0, 11), ro, s).unwrap_err();
    assert!(e.contains("idx_obs"), "{e}");
    let e = run(b, 3, t, ao.slice(0, 8), ro, SampleShape { stack: 2, ..s }).unwrap_err();
    assert!(e.contains("table"), "{e}");
    let wrong = b.alloc_f32(12).unwrap().view();
    let e = run(b, 3, t, wrong, ro, s).unwrap_err();
    assert!(e.contains("idx_obs") && e.contains("U32"), "{e}");
    let e = run(b, 3, t, io, rewards.view().slice(0, 4), s).unwrap_err();
    assert!(e.contains("rew_out") && e.contains("rewards"), "{e}");
    let e = run(
        b,
        3,
        t,
        io,
        ro,
        SampleShape {
            max_off: u32::MAX,
            ..s
        },
    )
    .unwrap_err();
    assert!(e.contains("max_off"), "{e}");
    let e = run_key(b, key.slice(0, 2), 3, t, io, ro, s).unwrap_err();
    assert!(e.contains("key"), "{e}");
    let e = b.randn(key.slice(0, 2), 0, io).unwrap_err().to_string();
    assert!(e.contains("randn") && e.contains("F32"), "{e}");
    let e = b.randn(key, 0, ro).unwrap_err().to_string();
    assert!(e.contains("randn") && e.contains("key"), "{e}");
    let e = b.randn(ro.slice(0, 2), 0, ro).unwrap_err().to_string();
    assert!(e.contains("randn") && e.contains("key"), "{e}");
}

#[test]
fn sample_batch_rejects_bad_sizes_and_shapes() {
    bad_sample(&mut CpuBackend::new(), true);
    let mut g = gpu();
    bad_sample::<GpuBackend>(&mut *g, false);
}

fn randn_both(seed: u32, counter: u32, stream: u32, n: usize) -> (Vec<f32>, Vec<f32>) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (oc, og) = out2(&mut c, &mut g, n + 3);
    // The key at an offset inside its buffer.
    let kc = c.upload_u32(&[9, seed, counter]).unwrap().slice(1, 2);
    let kg = g.upload_u32(&[9, seed, counter]).unwrap().slice(1, 2);
    c.randn(kc, stream, oc.slice(2, n)).unwrap();
    g.randn(kg, stream, og.slice(2, n)).unwrap();
    let gap = read(&mut *g, og);
    assert!(gap[..2].iter().chain(&gap[n + 2..]).all(|v| v.is_nan()));
    (read(&mut c, oc.slice(2, n)), read(&mut *g, og.slice(2, n)))
}

/// GPU against CPU within 1e-4 absolute per element, and the CPU against the host's randn_value.
#[test]
fn randn_gpu_matches_cpu() {
    for &(seed, counter, stream, n) in &[
        (1u32, 0u32, 3u32, 1000usize),
        (77, 123_456, 0, 257),
        (0, 0, 9, 1),
    ] {
        let (c, g) = randn_both(seed, counter, stream, n);
        for j in 0..n {
            assert_eq!(c[j], randn_value(seed, counter, stream, j as u32));
            assert!(
                (g[j] - c[j]).abs() <= 1e-4,
                "randn[{j}] gpu {} cpu {}",
                g[j],
                c[j]
            );
        }
    }
}

fn moments(v: &[f32]) -> (f64, f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
    let tail = v.iter().filter(|x| x.abs() > 2.0).count() as f64 / n;
    (mean, var, tail)
}

/// 100k values from both backends: mean 0 (sd 0.003), variance 1 (sd 0.0045), and P(|z| > 2) =
/// 0.0455 (sd 0.0007).
#[test]
fn randn_moments() {
    let (c, g) = randn_both(2024, 7, 4, 100_000);
    for (name, v) in [("cpu", &c), ("gpu", &g)] {
        let (mean, var, tail) = moments(v);
        assert!(mean.abs() < 0.02, "{name} mean {mean}");
        assert!((var - 1.0).abs() < 0.03, "{name} variance {var}");
        assert!((tail - 0.0455).abs() < 0.005, "{name} P(|z| > 2) = {tail}");
        assert!(v.iter().all(|x| x.is_finite()));
    }
}

/// Another counter, stream or seed gives other values (all but by chance).
#[test]
fn randn_differs_across_counters_streams_seeds() {
    let mut c = CpuBackend::new();
    let n = 1000;
    let o = c.alloc_f32(n).unwrap();
    let key = c.alloc(2, DType::U32).unwrap().view();
    let mut get = |seed, counter, stream| {
        c.write_u32(key, &[seed, counter]).unwrap();
        c.randn(key, stream, o.view()).unwrap();
        read(&mut c, o)
    };
    let base = get(5, 10, 1);
    assert_eq!(base, get(5, 10, 1), "not reproducible");
    for other in [get(5, 11, 1), get(5, 10, 2), get(6, 10, 1)] {
        let same = base.iter().zip(&other).filter(|(a, b)| a == b).count();
        assert!(same < 3, "{same} of {n} values repeat");
    }
    // Elements of one draw differ from each other too.
    let mut r = rng(1);
    let i: usize = r.random_range(0..n / 2);
    assert_ne!(base[i], base[i + n / 2]);
}

/// A key rewritten between two recorded draws (nothing read in between): each draw sees the key
/// written before it, as the agent's per-update clock relies on.
#[test]
fn randn_sees_the_key_written_before_it() {
    let mut g = gpu();
    let n = 64;
    let key = g.alloc(2, DType::U32).unwrap().view();
    let (a, b) = (g.alloc_f32(n).unwrap(), g.alloc_f32(n).unwrap());
    g.write_u32(key, &[3, 5]).unwrap();
    g.randn(key, 16, a.view()).unwrap();
    g.write_u32(key, &[3, 6]).unwrap();
    g.randn(key, 16, b.view()).unwrap();
    for (out, counter) in [(a, 5), (b, 6)] {
        let got = read(&mut *g, out);
        for (j, v) in got.iter().enumerate() {
            let want = randn_value(3, counter, 16, j as u32);
            assert!(
                (v - want).abs() <= 1e-4,
                "counter {counter} [{j}]: {v} vs {want}"
            );
        }
    }
}

/// randint on one backend: `n` values at an offset inside a u32 buffer poisoned with u32::MAX,
/// the key at an offset inside its own; returns (the values, whether the gap kept its poison).
fn randint_on<B: Backend + RlOps>(
    b: &mut B,
    (seed, counter, stream): (u32, u32, u32),
    n: usize,
    range: u32,
) -> (Vec<u32>, bool) {
    let key = b.upload_u32(&[9, seed, counter]).unwrap().slice(1, 2);
    let out = b.upload_u32(&vec![u32::MAX; n + 3]).unwrap();
    b.randint(key, stream, out.slice(2, n), range).unwrap();
    let all = b.read_u32(out.view()).unwrap();
    let kept = all[..2].iter().chain(&all[n + 2..]).all(|&v| v == u32::MAX);
    (all[2..n + 2].to_vec(), kept)
}

/// randint: the host formula on the CPU, the GPU equal to it bit for bit, every value of a small
/// range drawn, and bad outputs and ranges refused.
#[test]
fn randint_gpu_matches_cpu_and_the_formula() {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    for &(key, n, range) in &[
        ((1u32, 0u32, 32u32), 1000usize, 9u32),
        ((77, 123_456, 41), 257, 1),
        ((0, 0, 56), 3, u32::MAX),
    ] {
        let (vc, kc) = randint_on(&mut c, key, n, range);
        let (vg, kg) = randint_on(&mut *g, key, n, range);
        assert!(kc && kg, "randint wrote outside its output");
        for (j, &v) in vc.iter().enumerate() {
            assert_eq!(v, draw(key.0, key.1, key.2, j as u32) % range, "cpu [{j}]");
        }
        assert_eq!(vg, vc, "gpu against cpu, {key:?} range {range}");
        if range == 9 {
            assert!(
                (0..9).all(|x| vc.contains(&x)),
                "a value of 0..9 never drawn"
            );
        }
    }
    let key = c.upload_u32(&[1, 2]).unwrap().view();
    let f = c.alloc_f32(4).unwrap().view();
    let e = c.randint(key, 0, f, 3).unwrap_err().to_string();
    assert!(e.contains("randint") && e.contains("U32"), "{e}");
    let u = c.alloc(4, DType::U32).unwrap().view();
    let e = c.randint(key, 0, u, 0).unwrap_err().to_string();
    assert!(e.contains("range"), "{e}");
    let e = c.randint(key.slice(0, 1), 0, u, 3).unwrap_err().to_string();
    assert!(e.contains("key"), "{e}");
}
