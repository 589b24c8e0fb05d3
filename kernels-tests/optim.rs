//! Adam and EMA: hand-computed steps on both backends, GPU against CPU on a large flat buffer with
//! gaps between ranges, elements outside every range untouched, and bad ranges.
use crate::common::*;
use pcr_gpu::backend::cpu::{optim as cpu_optim, CpuBackend};
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::backend::{AdamParams, AdamViews, Backend, OptimOps, Range, View, MAX_RANGES};

const B1: f32 = 0.9;
const B2: f32 = 0.999;
const EPS: f32 = 1e-8;

fn adam_params() -> AdamParams {
    AdamParams {
        beta1: B1,
        beta2: B2,
        eps: EPS,
    }
}

/// Step `t`'s bias corrections in device memory.
fn bias<B: Backend>(b: &mut B, t: u32) -> View {
    b.upload(&adam_params().bias(t)).unwrap().view()
}

/// The same in f64, for the CPU kernel's f64 instance.
fn bias64(t: i32) -> [f64; 2] {
    let (b1, b2) = (B1 as f64, B2 as f64);
    [1.0 / (1.0 - b1.powi(t)), (1.0 - b2.powi(t)).sqrt()]
}

/// PyTorch's Adam written out for one element, in f64 (betas as the f32 the backends get).
fn adam_by_hand(p0: f64, lr: f64, grads: &[f64]) -> (f64, f64, f64) {
    let (b1, b2, eps) = (B1 as f64, B2 as f64, EPS as f64);
    let (mut p, mut m, mut v) = (p0, 0.0, 0.0);
    for (t, &g) in grads.iter().enumerate() {
        let t = t as i32 + 1;
        m = b1 * m + (1.0 - b1) * g;
        v = b2 * v + (1.0 - b2) * g * g;
        let step_size = lr / (1.0 - b1.powi(t));
        let denom = v.sqrt() / (1.0 - b2.powi(t)).sqrt() + eps;
        p -= step_size * m / denom;
    }
    (p, m, v)
}

// Six elements; ranges cover 1..3 (lr 0.1) and 4 (lr 0.05); 0, 3 and 5 lie outside (their
// gradients are large so touching them would show).
const P0: [f32; 6] = [0.5, -0.3, 0.8, 1.0, 0.2, -0.7];
const G1: [f32; 6] = [9.0, 0.4, -2.0, 9.0, 0.01, 9.0];
const G2: [f32; 6] = [9.0, -0.1, -1.0, 9.0, 0.03, 9.0];
const RANGES: [Range; 2] = [
    Range {
        off: 4,
        len: 1,
        value: 0.05,
    },
    Range {
        off: 1,
        len: 2,
        value: 0.1,
    },
];

fn lr_of(e: usize) -> Option<f64> {
    RANGES
        .iter()
        .find(|r| (r.off..r.off + r.len).contains(&e))
        .map(|r| r.value as f64)
}

/// Expected (params, m, v) after the two steps, from the formula.
fn expected_two_steps() -> [Vec<f64>; 3] {
    let mut out = [vec![], vec![], vec![]];
    for e in 0..6 {
        let (p, m, v) = match lr_of(e) {
            Some(lr) => adam_by_hand(P0[e] as f64, lr, &[G1[e] as f64, G2[e] as f64]),
            None => (P0[e] as f64, 0.0, 0.0),
        };
        out[0].push(p);
        out[1].push(m);
        out[2].push(v);
    }
    out
}

#[test]
fn adam_formula_matches_known_numbers() {
    // The hand formula itself, against values worked out separately (Python, f64).
    let (p, m, v) = adam_by_hand(-0.3, 0.1f32 as f64, &[0.4, -0.1]);
    assert!((p - -0.44694681393343466).abs() < 1e-12, "{p}");
    assert!((m - 0.026000005245208516).abs() < 1e-12, "{m}");
    assert!((v - 0.00016983781543729038).abs() < 1e-15, "{v}");
    let (p, _, _) = adam_by_hand(0.8, 0.1f32 as f64, &[-2.0, -1.0]);
    assert!((p - 0.9932179650726451).abs() < 1e-12, "{p}");
    let (p, _, _) = adam_by_hand(0.2, 0.05f32 as f64, &[0.01, 0.03]);
    assert!((p - 0.10411101272664265).abs() < 1e-12, "{p}");
}

/// The CPU kernel in f64 against the formula, element by element.
#[test]
fn adam_cpu_f64_matches_hand_computed_steps() {
    let mut p: Vec<f64> = to64(&P0);
    let (mut m, mut v) = (vec![0.0; 6], vec![0.0; 6]);
    let g1 = to64(&G1);
    cpu_optim::adam(
        &mut p,
        &g1,
        &mut m,
        &mut v,
        &RANGES,
        adam_params(),
        bias64(1),
    );
    let g2 = to64(&G2);
    cpu_optim::adam(
        &mut p,
        &g2,
        &mut m,
        &mut v,
        &RANGES,
        adam_params(),
        bias64(2),
    );
    let [wp, wm, wv] = expected_two_steps();
    for e in 0..6 {
        assert!(
            (p[e] - wp[e]).abs() <= 1e-12,
            "p[{e}] {} vs {}",
            p[e],
            wp[e]
        );
        assert!((m[e] - wm[e]).abs() <= 1e-12, "m[{e}]");
        assert!((v[e] - wv[e]).abs() <= 1e-14, "v[{e}]");
    }
}

/// Both backends (f32) against the formula: the parameter change, m and v per element, and the
/// elements outside the ranges bit for bit unchanged.
fn adam_hand_on<B: Backend + OptimOps>(b: &mut B, name: &str) {
    let p = b.upload(&P0).unwrap();
    let m = b.upload(&[0.0; 6]).unwrap();
    let v = b.upload(&[0.0; 6]).unwrap();
    let g1 = b.upload(&G1).unwrap();
    let g2 = b.upload(&G2).unwrap();
    let (bias1, bias2) = (bias(b, 1), bias(b, 2));
    let (pv, mv, vv) = (p.view(), m.view(), v.view());
    b.adam(
        AdamViews {
            params: pv,
            grads: g1.view(),
            m: mv,
            v: vv,
        },
        &RANGES,
        adam_params(),
        bias1,
    )
    .unwrap();
    b.adam(
        AdamViews {
            params: pv,
            grads: g2.view(),
            m: mv,
            v: vv,
        },
        &RANGES,
        adam_params(),
        bias2,
    )
    .unwrap();
    let (gp, gm, gv) = (read(b, p), read(b, m), read(b, v));
    let [wp, wm, wv] = expected_two_steps();
    for e in 0..6 {
        if lr_of(e).is_none() {
            assert_eq!(gp[e].to_bits(), P0[e].to_bits(), "{name}: p[{e}] touched");
            assert_eq!((gm[e], gv[e]), (0.0, 0.0), "{name}: m, v[{e}] touched");
            continue;
        }
        let what = format!("{name} adam element {e}");
        let dp = gp[e] as f64 - P0[e] as f64;
        assert_close(
            &format!("{what} dp"),
            &[dp],
            &[wp[e] - P0[e] as f64],
            GPU_TOL,
        );
        assert_close(&format!("{what} m"), &[gm[e] as f64], &[wm[e]], GPU_TOL);
        assert_close(&format!("{what} v"), &[gv[e] as f64], &[wv[e]], GPU_TOL);
    }
}

#[test]
fn adam_hand_computed_steps_both_backends() {
    adam_hand_on(&mut CpuBackend::new(), "cpu");
    let mut g = gpu();
    adam_hand_on::<GpuBackend>(&mut *g, "gpu");
}

fn ema_hand_on<B: Backend + OptimOps>(b: &mut B, name: &str) {
    let online = [1.0f32, 2.0, 3.0, 4.0, 5.0];
    let t0 = [0.5f32, -1.0, 0.25, 8.0, 9.0];
    let ranges = [
        Range {
            off: 1,
            len: 2,
            value: 0.05,
        },
        Range {
            off: 4,
            len: 1,
            value: 0.01,
        },
    ];
    let on = b.upload(&online).unwrap();
    let tg = b.upload(&t0).unwrap();
    b.ema(on.view(), tg.view(), &ranges).unwrap();
    b.ema(on.view(), tg.view(), &ranges).unwrap();
    let got = read(b, tg);
    let step = |t: f64, o: f64, tau: f64| tau * o + (1.0 - tau) * t;
    for e in 0..5 {
        let tau = ranges
            .iter()
            .find(|r| (r.off..r.off + r.len).contains(&e))
            .map(|r| r.value as f64);
        match tau {
            None => assert_eq!(got[e].to_bits(), t0[e].to_bits(), "{name}: [{e}] touched"),
            Some(tau) => {
                let o = online[e] as f64;
                let want = step(step(t0[e] as f64, o, tau), o, tau);
                let d = got[e] as f64 - t0[e] as f64;
                assert_close(
                    &format!("{name} ema element {e}"),
                    &[d],
                    &[want - t0[e] as f64],
                    GPU_TOL,
                );
            }
        }
    }
}

#[test]
fn ema_hand_computed_steps_both_backends() {
    ema_hand_on(&mut CpuBackend::new(), "cpu");
    let mut g = gpu();
    ema_hand_on::<GpuBackend>(&mut *g, "gpu");
}

/// Ranges with gaps between them, not in offset order.
fn gapped_ranges(len: usize, count: usize, seed: u64) -> Vec<Range> {
    let chunk = len / count;
    let vals = randv(seed, count, 1.0);
    let mut v: Vec<Range> = (0..count)
        .map(|k| Range {
            off: k * chunk + 5 + k,
            len: chunk - 17 - 2 * k,
            value: (0.02 + 0.01 * vals[k].abs()) as f32,
        })
        .collect();
    v.reverse();
    v
}

fn covered(ranges: &[Range], e: usize) -> bool {
    ranges.iter().any(|r| (r.off..r.off + r.len).contains(&e))
}

fn adam_large(len: usize, ranges: &[Range], seed: u64) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    // Views at an offset inside bigger buffers, and positive v.
    let pad = 7;
    let padded = |v: Vec<f64>| to32(&[vec![0.0; pad], v, vec![0.0; 3]].concat());
    let p0 = padded(randv(seed, len, 1.0));
    let m0 = padded(randv(seed + 1, len, 0.1));
    let v0 = padded(randv(seed + 2, len, 0.01).iter().map(|x| x.abs()).collect());
    let (pc, pg) = up2(&mut c, &mut g, &p0);
    let (mc, mg) = up2(&mut c, &mut g, &m0);
    let (vc, vg) = up2(&mut c, &mut g, &v0);
    for step in 1..=2 {
        let gr = padded(randv(seed + 10 + step as u64, len, 1.0));
        let (gc, gg) = up2(&mut c, &mut g, &gr);
        let p = adam_params();
        let (bc, bg) = (bias(&mut c, step), bias(&mut *g, step));
        let (sp, sm, sv, sg) = (
            pc.slice(pad, len),
            mc.slice(pad, len),
            vc.slice(pad, len),
            gc.slice(pad, len),
        );
        c.adam(
            AdamViews {
                params: sp,
                grads: sg,
                m: sm,
                v: sv,
            },
            ranges,
            p,
            bc,
        )
        .unwrap();
        let (sp, sm, sv, sg) = (
            pg.slice(pad, len),
            mg.slice(pad, len),
            vg.slice(pad, len),
            gg.slice(pad, len),
        );
        g.adam(
            AdamViews {
                params: sp,
                grads: sg,
                m: sm,
                v: sv,
            },
            ranges,
            p,
            bg,
        )
        .unwrap();
    }
    for (name, cb, gb, start) in [
        ("params", pc, pg, &p0),
        ("m", mc, mg, &m0),
        ("v", vc, vg, &v0),
    ] {
        let (want, got) = (read(&mut c, cb), read(&mut *g, gb));
        // Changes, so the error is relative to the update and not to the parameters.
        let d = |x: &[f32]| -> Vec<f32> { x.iter().zip(start).map(|(a, b)| a - b).collect() };
        assert_close32(
            &format!("adam {name} ({} ranges)", ranges.len()),
            &d(&got),
            &d(&want),
            GPU_TOL,
        );
        for e in 0..want.len() {
            if e < pad || e >= pad + len || !covered(ranges, e - pad) {
                assert_eq!(
                    got[e].to_bits(),
                    start[e].to_bits(),
                    "gpu {name}[{e}] touched"
                );
                assert_eq!(
                    want[e].to_bits(),
                    start[e].to_bits(),
                    "cpu {name}[{e}] touched"
                );
            }
        }
    }
}

#[test]
fn adam_large_gpu_matches_cpu() {
    let len = 100_003;
    adam_large(len, &gapped_ranges(len, 3, 1), 100);
    // The whole table: MAX_RANGES ranges.
    adam_large(5_000, &gapped_ranges(5_000, MAX_RANGES, 2), 200);
}

fn ema_large(len: usize, ranges: &[Range], seed: u64) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let on = to32(&randv(seed, len + 2, 1.0));
    let t0 = to32(&randv(seed + 1, len, 1.0));
    let (oc, og) = up2(&mut c, &mut g, &on);
    let (tc, tg) = up2(&mut c, &mut g, &t0);
    for _ in 0..2 {
        c.ema(oc.slice(2, len), tc.view(), ranges).unwrap();
        g.ema(og.slice(2, len), tg.view(), ranges).unwrap();
    }
    let (want, got) = (read(&mut c, tc), read(&mut *g, tg));
    let d = |x: &[f32]| -> Vec<f32> { x.iter().zip(&t0).map(|(a, b)| a - b).collect() };
    assert_close32(
        &format!("ema ({} ranges)", ranges.len()),
        &d(&got),
        &d(&want),
        GPU_TOL,
    );
    for e in 0..len {
        if !covered(ranges, e) {
            assert_eq!(got[e].to_bits(), t0[e].to_bits(), "gpu target[{e}] touched");
            assert_eq!(
                want[e].to_bits(),
                t0[e].to_bits(),
                "cpu target[{e}] touched"
            );
        }
    }
}

#[test]
fn ema_large_gpu_matches_cpu() {
    let len = 100_003;
    ema_large(len, &gapped_ranges(len, 3, 3), 300);
    ema_large(5_000, &gapped_ranges(5_000, MAX_RANGES, 4), 400);
}

fn bad_ranges<B: Backend + OptimOps>(b: &mut B) {
    let bufs: Vec<_> = (0..4).map(|_| b.alloc_f32(100).unwrap()).collect();
    let [p, g, m, v] = [bufs[0], bufs[1], bufs[2], bufs[3]];
    let r = |off, len| Range {
        off,
        len,
        value: 0.1,
    };
    let bias3 = b.alloc_f32(3).unwrap();
    let adam = |b: &mut B, ranges: &[Range], bias: View| {
        b.adam(
            AdamViews {
                params: p.view(),
                grads: g.view(),
                m: m.view(),
                v: v.slice(0, 90),
            },
            ranges,
            adam_params(),
            bias,
        )
        .map_err(|e| e.to_string())
    };
    let bias1 = bias3.slice(0, 2);
    assert!(adam(b, &[r(0, 10), r(50, 40)], bias1).is_ok());
    let too_many: Vec<Range> = (0..MAX_RANGES + 1).map(|k| r(5 * k, 2)).collect();
    let e = adam(b, &too_many, bias1).unwrap_err();
    assert!(e.contains("adam") && e.contains("ranges"), "{e}");
    // Inside params (100) but past the end of the shorter v view (90).
    let e = adam(b, &[r(80, 15)], bias1).unwrap_err();
    assert!(e.contains("passes the end of v"), "{e}");
    let e = adam(b, &[r(0, 10), r(9, 5)], bias1).unwrap_err();
    assert!(e.contains("overlap"), "{e}");
    let e = adam(b, &[r(0, 10)], bias3.view()).unwrap_err();
    assert!(e.contains("bias"), "{e}");
    let e = adam(b, &[r(0, 10)], p.slice(0, 2)).unwrap_err();
    assert!(e.contains("share a buffer"), "{e}");
    let e = b
        .adam(
            AdamViews {
                params: p.view(),
                grads: g.view(),
                m: m.view(),
                v: m.view(),
            },
            &[r(0, 1)],
            adam_params(),
            bias1,
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("share a buffer"), "{e}");
    let e = b
        .ema(p.view(), g.slice(0, 50), &[r(45, 10)])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("ema") && e.contains("passes the end of target"),
        "{e}"
    );
    assert!(b.ema(p.view(), p.view(), &[r(0, 1)]).is_err());
    assert!(b.ema(p.view(), g.view(), &too_many).is_err());
    assert!(b.ema(p.view(), g.view(), &[]).is_ok());
}

#[test]
fn optim_rejects_bad_ranges() {
    bad_ranges(&mut CpuBackend::new());
    let mut g = gpu();
    bad_ranges::<GpuBackend>(&mut *g);
}
