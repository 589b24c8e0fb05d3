//! SAC's ops: the policy head, min2, the TD target and augmentation, GPU against CPU, the CPU
//! backward against finite differences, augmentation against direct indexing, and bad shapes.
use crate::common::*;
use pcr_gpu::backend::cpu::{rl as cpu_rl, CpuBackend};
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::backend::{
    AugmentMode, AugmentShape, Backend, Buf, DType, FrameChunks, Min2Bwd, PolicyBwd, PolicyFwd,
    RlOps, Squash, TdTarget, View,
};
use rand::RngExt;

/// Policy inputs: mu and raw log-std in [-scale, scale], eps in [-1.5, 1.5].
fn policy_inputs(seed: u64, n: usize, a: usize, scale: f64) -> (Vec<f64>, Vec<f64>) {
    (randv(seed, n * 2 * a, scale), randv(seed + 1, n * a, 1.5))
}

/// Both backends' forward, each into its own three buffers (poisoned), returned as
/// (cpu, gpu) x (action, logp, mean_action).
fn policy_fwd_both(seed: u64, n: usize, a: usize, squash: Squash) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (x, eps) = policy_inputs(seed, n, a, 1.0);
    let (xc, xg) = up2(&mut c, &mut g, &to32(&x));
    let (ec, eg) = up2(&mut c, &mut g, &to32(&eps));
    let (ac, ag) = out2(&mut c, &mut g, n * a);
    let (lc, lg) = out2(&mut c, &mut g, n);
    let (mc, mg) = out2(&mut c, &mut g, n * a);
    c.policy_fwd(PolicyFwd {
        squash,
        x: xc.view(),
        eps: ec.view(),
        action: ac.view(),
        logp: lc.view(),
        mean_action: mc.view(),
        n,
        a,
    })
    .unwrap();
    g.policy_fwd(PolicyFwd {
        squash,
        x: xg.view(),
        eps: eg.view(),
        action: ag.view(),
        logp: lg.view(),
        mean_action: mg.view(),
        n,
        a,
    })
    .unwrap();
    let what = format!("policy_fwd n={n} a={a} {squash:?}");
    assert_close32(
        &format!("{what} action"),
        &read(&mut *g, ag),
        &read(&mut c, ac),
        GPU_TOL,
    );
    assert_close32(
        &format!("{what} logp"),
        &read(&mut *g, lg),
        &read(&mut c, lc),
        GPU_TOL,
    );
    assert_close32(
        &format!("{what} mean"),
        &read(&mut *g, mg),
        &read(&mut c, mc),
        GPU_TOL,
    );
}

/// Cheetah (a = 6) and cartpole (a = 1) at batch 8, and odd row counts past one workgroup.
#[test]
fn policy_fwd_gpu_matches_cpu() {
    for (i, &(n, a)) in [(8, 6), (8, 1), (300, 3), (257, 1), (1, 2)]
        .iter()
        .enumerate()
    {
        policy_fwd_both(10 * i as u64, n, a, Squash::Rad);
        policy_fwd_both(10 * i as u64 + 5, n, a, Squash::Exact);
    }
}

/// The three outputs as ranges of one buffer (one dispatch on the GPU), and two of them in one
/// buffer with the third apart, around untouched (NaN) gaps.
#[test]
fn policy_fwd_outputs_sharing_a_buffer() {
    let (n, a) = (9, 4);
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (x, eps) = policy_inputs(3, n, a, 1.0);
    let (xc, xg) = up2(&mut c, &mut g, &to32(&x));
    let (ec, eg) = up2(&mut c, &mut g, &to32(&eps));
    // Reference: separate buffers on the CPU.
    let ac = c.alloc_f32(n * a).unwrap();
    let lc = c.alloc_f32(n).unwrap();
    let mc = c.alloc_f32(n * a).unwrap();
    c.policy_fwd(PolicyFwd {
        squash: Squash::Rad,
        x: xc.view(),
        eps: ec.view(),
        action: ac.view(),
        logp: lc.view(),
        mean_action: mc.view(),
        n,
        a,
    })
    .unwrap();
    let want = [read(&mut c, ac), read(&mut c, lc), read(&mut c, mc)];
    // Layout in one flat buffer: [gap 3][mean][gap 2][logp][action][gap 1].
    let (mo, lo, ao) = (3, 3 + n * a + 2, 3 + n * a + 2 + n);
    let len = ao + n * a + 1;
    let (fc, fg) = out2(&mut c, &mut g, len);
    c.policy_fwd(PolicyFwd {
        squash: Squash::Rad,
        x: xc.view(),
        eps: ec.view(),
        action: fc.slice(ao, n * a),
        logp: fc.slice(lo, n),
        mean_action: fc.slice(mo, n * a),
        n,
        a,
    })
    .unwrap();
    g.policy_fwd(PolicyFwd {
        squash: Squash::Rad,
        x: xg.view(),
        eps: eg.view(),
        action: fg.slice(ao, n * a),
        logp: fg.slice(lo, n),
        mean_action: fg.slice(mo, n * a),
        n,
        a,
    })
    .unwrap();
    for (name, flat) in [("cpu", read(&mut c, fc)), ("gpu", read(&mut *g, fg))] {
        assert_close32(
            &format!("{name} shared action"),
            &flat[ao..ao + n * a],
            &want[0],
            GPU_TOL,
        );
        assert_close32(
            &format!("{name} shared logp"),
            &flat[lo..lo + n],
            &want[1],
            GPU_TOL,
        );
        assert_close32(
            &format!("{name} shared mean"),
            &flat[mo..mo + n * a],
            &want[2],
            GPU_TOL,
        );
        for gap in [0..3, mo + n * a..lo, ao + n * a..len] {
            assert!(
                flat[gap].iter().all(|v| v.is_nan()),
                "{name}: a gap was written"
            );
        }
    }
    // action and mean in one buffer, logp in another.
    let (pc, pg) = out2(&mut c, &mut g, 2 * n * a);
    let (lc2, lg2) = out2(&mut c, &mut g, n);
    g.policy_fwd(PolicyFwd {
        squash: Squash::Rad,
        x: xg.view(),
        eps: eg.view(),
        action: pg.slice(n * a, n * a),
        logp: lg2.view(),
        mean_action: pg.slice(0, n * a),
        n,
        a,
    })
    .unwrap();
    c.policy_fwd(PolicyFwd {
        squash: Squash::Rad,
        x: xc.view(),
        eps: ec.view(),
        action: pc.slice(n * a, n * a),
        logp: lc2.view(),
        mean_action: pc.slice(0, n * a),
        n,
        a,
    })
    .unwrap();
    let pair = read(&mut *g, pg);
    assert_close32("gpu pair action", &pair[n * a..], &want[0], GPU_TOL);
    assert_close32("gpu pair mean", &pair[..n * a], &want[2], GPU_TOL);
    assert_close32("gpu pair logp", &read(&mut *g, lg2), &want[1], GPU_TOL);
    assert_close32("cpu pair", &read(&mut c, pc), &pair, GPU_TOL);
    assert_close32("cpu pair logp", &read(&mut c, lc2), &want[1], GPU_TOL);
}

/// The shader's own tanh, element by element, over magnitudes from 1e-6 to saturation.
#[test]
fn policy_tanh_is_accurate_per_element() {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let mut mu = Vec::new();
    for k in 0..60 {
        let m = 1e-6 * 10f64.powf(k as f64 / 8.0);
        mu.push(if k % 2 == 0 { m } else { -m });
    }
    let n = mu.len();
    // a = 1: x rows are (mu, raw); mean_action = tanh(mu).
    let x: Vec<f64> = mu.iter().flat_map(|&m| [m, 0.0]).collect();
    let eps = vec![0.0; n];
    let (xc, xg) = up2(&mut c, &mut g, &to32(&x));
    let (ec, eg) = up2(&mut c, &mut g, &to32(&eps));
    let (ac, ag) = out2(&mut c, &mut g, n);
    let (lc, lg) = out2(&mut c, &mut g, n);
    let (mc, mg) = out2(&mut c, &mut g, n);
    c.policy_fwd(PolicyFwd {
        squash: Squash::Rad,
        x: xc.view(),
        eps: ec.view(),
        action: ac.view(),
        logp: lc.view(),
        mean_action: mc.view(),
        n,
        a: 1,
    })
    .unwrap();
    g.policy_fwd(PolicyFwd {
        squash: Squash::Rad,
        x: xg.view(),
        eps: eg.view(),
        action: ag.view(),
        logp: lg.view(),
        mean_action: mg.view(),
        n,
        a: 1,
    })
    .unwrap();
    let got = read(&mut *g, mg);
    let want = read(&mut c, mc);
    for i in 0..n {
        assert_close32(
            &format!("tanh({})", mu[i]),
            &got[i..=i],
            &want[i..=i],
            GPU_TOL,
        );
    }
}

fn policy_bwd_case(seed: u64, n: usize, a: usize, acc: bool, squash: Squash) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (x, eps) = policy_inputs(seed, n, a, 1.0);
    let (x, eps) = (to32(&x), to32(&eps));
    // Forward on the CPU once, so both backward passes see the same action.
    let (mut act, mut lp, mut mean) = (vec![0.0; n * a], vec![0.0; n], vec![0.0; n * a]);
    cpu_rl::policy_fwd(PolicyFwd {
        squash,
        x: &x,
        eps: &eps,
        action: &mut act,
        logp: &mut lp,
        mean_action: &mut mean,
        n,
        a,
    });
    let da = to32(&randv(seed + 2, n * a, 1.0));
    let dl = to32(&randv(seed + 3, n, 1.0));
    let (xc, xg) = up2(&mut c, &mut g, &x);
    let (ec, eg) = up2(&mut c, &mut g, &eps);
    let (acc_c, acc_g) = up2(&mut c, &mut g, &act);
    let (dac, dag) = up2(&mut c, &mut g, &da);
    let (dlc, dlg) = up2(&mut c, &mut g, &dl);
    let (dxc, dxg) = if acc {
        init2(&mut c, &mut g, &to32(&randv(seed + 4, n * 2 * a, 1.0)))
    } else {
        out2(&mut c, &mut g, n * 2 * a)
    };
    c.policy_bwd(PolicyBwd {
        squash,
        x: xc.view(),
        eps: ec.view(),
        action: acc_c.view(),
        daction: dac.view(),
        dlogp: dlc.view(),
        dx: dxc.view(),
        n,
        a,
        acc,
    })
    .unwrap();
    g.policy_bwd(PolicyBwd {
        squash,
        x: xg.view(),
        eps: eg.view(),
        action: acc_g.view(),
        daction: dag.view(),
        dlogp: dlg.view(),
        dx: dxg.view(),
        n,
        a,
        acc,
    })
    .unwrap();
    assert_close32(
        &format!("policy_bwd n={n} a={a} acc={acc} {squash:?}"),
        &read(&mut *g, dxg),
        &read(&mut c, dxc),
        GPU_TOL,
    );
}

#[test]
fn policy_bwd_gpu_matches_cpu() {
    for (i, &(n, a)) in [(8, 6), (8, 1), (300, 3), (1, 1)].iter().enumerate() {
        for squash in [Squash::Rad, Squash::Exact] {
            policy_bwd_case(20 + 10 * i as u64, n, a, false, squash);
            policy_bwd_case(25 + 10 * i as u64, n, a, true, squash);
        }
    }
}

/// dx of L = sum(daction * action) + sum(dlogp * logp) against central differences, in f64, with
/// |action| < 0.99 (away from relu's kink at 1 - action^2 = 0).
#[test]
fn policy_bwd_cpu_matches_finite_differences() {
    for (&(n, a), squash) in [(3, 6), (4, 1)]
        .iter()
        .flat_map(|c| [(c, Squash::Rad), (c, Squash::Exact)])
    {
        let (x, eps) = (randv(40, n * 2 * a, 0.8), randv(41, n * a, 1.0));
        let da = randv(42, n * a, 1.0);
        let dl = randv(43, n, 1.0);
        let fwd = |x: &[f64]| {
            let (mut act, mut lp, mut mean) = (vec![0.0; n * a], vec![0.0; n], vec![0.0; n * a]);
            cpu_rl::policy_fwd(PolicyFwd {
                squash,
                x,
                eps: &eps,
                action: &mut act,
                logp: &mut lp,
                mean_action: &mut mean,
                n,
                a,
            });
            (act, lp)
        };
        let (act, _) = fwd(&x);
        assert!(
            act.iter().all(|v| v.abs() < 0.99),
            "inputs too near the kink"
        );
        let mut dx = vec![0.0; n * 2 * a];
        cpu_rl::policy_bwd(PolicyBwd {
            squash,
            x: &x,
            eps: &eps,
            action: &act,
            daction: &da,
            dlogp: &dl,
            dx: &mut dx,
            n,
            a,
            acc: false,
        });
        let fd = fd_grad(&x, 1e-6, |x| {
            let (act, lp) = fwd(x);
            dot(&act, &da) + dot(&lp, &dl)
        });
        assert_close(
            &format!("policy dx n={n} a={a} {squash:?}"),
            &dx,
            &fd,
            FD_TOL,
        );
        // acc adds the same gradient on top.
        let mut dx2 = vec![1.0; n * 2 * a];
        cpu_rl::policy_bwd(PolicyBwd {
            squash,
            x: &x,
            eps: &eps,
            action: &act,
            daction: &da,
            dlogp: &dl,
            dx: &mut dx2,
            n,
            a,
            acc: true,
        });
        let want: Vec<f64> = dx.iter().map(|v| v + 1.0).collect();
        assert_close("policy dx acc", &dx2, &want, 1e-12);
    }
}

/// Where the action saturates (|u| up to 30, tanh(u) = +-1 in f32) the exact correction is
/// -2 log cosh(u) on both backends (to 1e-5 of its size), and RAD's stops at log(1e-6) per
/// dimension.
#[test]
fn exact_squash_holds_where_the_action_saturates() {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let mus = [0.3f64, -4.0, 9.0, -15.0, 30.0];
    let n = mus.len();
    // log_std_raw = -30 makes log_std -10 (std 4.5e-5): u is mu.
    let x: Vec<f64> = mus.iter().flat_map(|&m| [m, -30.0]).collect();
    let eps = vec![0.0; n];
    let log_std = -10.0f64;
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    for squash in [Squash::Rad, Squash::Exact] {
        let (xc, xg) = up2(&mut c, &mut g, &to32(&x));
        let (ec, eg) = up2(&mut c, &mut g, &to32(&eps));
        let (ac, ag) = out2(&mut c, &mut g, n);
        let (lc, lg) = out2(&mut c, &mut g, n);
        let (mc, mg) = out2(&mut c, &mut g, n);
        for (b, x, e, a, l, m) in [
            (&mut c as &mut dyn RlOps, xc, ec, ac, lc, mc),
            (&mut *g as &mut dyn RlOps, xg, eg, ag, lg, mg),
        ] {
            b.policy_fwd(PolicyFwd {
                x: x.view(),
                eps: e.view(),
                action: a.view(),
                logp: l.view(),
                mean_action: m.view(),
                n,
                a: 1,
                squash,
            })
            .unwrap();
        }
        for (who, got) in [("cpu", read(&mut c, lc)), ("gpu", read(&mut *g, lg))] {
            for (i, &u) in mus.iter().enumerate() {
                let got_det = -log_std - half_log_2pi - got[i] as f64;
                match squash {
                    Squash::Exact => {
                        // -2 log cosh(u), written through exp to stay finite in f64.
                        let au = u.abs();
                        let want = -2.0 * (au + (-2.0 * au).exp().ln_1p() - std::f64::consts::LN_2);
                        let err = (got_det - want).abs() / want.abs().max(1.0);
                        assert!(err < 1e-5, "{who} exact u = {u}: {got_det} vs {want}");
                    }
                    // Where 1 - tanh(u)^2 is below f32's resolution only the bound is defined.
                    Squash::Rad if u.abs() > 5.0 => {
                        let floor = 1e-6f64.ln();
                        assert!(
                            (floor - 1e-3..floor + 0.2).contains(&got_det),
                            "{who} rad u = {u}: {got_det}"
                        );
                    }
                    Squash::Rad => {
                        let want = ((1.0 - u.tanh().powi(2)) + 1e-6).ln();
                        let err = (got_det - want).abs() / want.abs().max(1.0);
                        assert!(err < 1e-5, "{who} rad u = {u}: {got_det} vs {want}");
                    }
                }
            }
        }
    }
}

/// q1 and q2 with every third pair tied exactly.
fn q_pair(seed: u64, n: usize) -> (Vec<f32>, Vec<f32>) {
    let q1 = to32(&randv(seed, n, 10.0));
    let mut q2 = to32(&randv(seed + 1, n, 10.0));
    for i in (0..n).step_by(3) {
        q2[i] = q1[i];
    }
    (q1, q2)
}

#[test]
fn min2_fwd_gpu_matches_cpu() {
    for (i, &n) in [8usize, 300, 1].iter().enumerate() {
        let mut g = gpu();
        let mut c = CpuBackend::new();
        let (q1, q2) = q_pair(50 + i as u64, n);
        let (ac, ag) = up2(&mut c, &mut g, &q1);
        let (bc, bg) = up2(&mut c, &mut g, &q2);
        let (oc, og) = out2(&mut c, &mut g, n + 2);
        c.min2_fwd(ac.view(), bc.view(), oc.slice(1, n)).unwrap();
        g.min2_fwd(ag.view(), bg.view(), og.slice(1, n)).unwrap();
        let want = read(&mut c, oc.slice(1, n));
        let direct: Vec<f32> = q1.iter().zip(&q2).map(|(a, b)| a.min(*b)).collect();
        assert_eq!(want, direct, "cpu min2");
        assert_close32(
            &format!("min2_fwd n={n}"),
            &read(&mut *g, og.slice(1, n)),
            &want,
            GPU_TOL,
        );
    }
}

fn min2_bwd_case(seed: u64, n: usize, acc: bool, shared: bool) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (q1, q2) = q_pair(seed, n);
    let dout = to32(&randv(seed + 2, n, 1.0));
    let (ac, ag) = up2(&mut c, &mut g, &q1);
    let (bc, bg) = up2(&mut c, &mut g, &q2);
    let (dc, dg) = up2(&mut c, &mut g, &dout);
    // dq1 | dq2 as two ranges of one buffer (dq2 first, a gap between), or two buffers.
    let len = 2 * n + 1;
    let (fc, fg) = if acc {
        init2(&mut c, &mut g, &to32(&randv(seed + 3, len, 1.0)))
    } else {
        out2(&mut c, &mut g, len)
    };
    let (f2c, f2g) = if acc {
        init2(&mut c, &mut g, &to32(&randv(seed + 4, len, 1.0)))
    } else {
        out2(&mut c, &mut g, len)
    };
    let (d1c, d1g) = (fc.slice(n + 1, n), fg.slice(n + 1, n));
    let (d2c, d2g) = if shared {
        (fc.slice(0, n), fg.slice(0, n))
    } else {
        (f2c.slice(0, n), f2g.slice(0, n))
    };
    c.min2_bwd(Min2Bwd {
        q1: ac.view(),
        q2: bc.view(),
        dout: dc.view(),
        dq1: d1c,
        dq2: d2c,
        acc,
    })
    .unwrap();
    g.min2_bwd(Min2Bwd {
        q1: ag.view(),
        q2: bg.view(),
        dout: dg.view(),
        dq1: d1g,
        dq2: d2g,
        acc,
    })
    .unwrap();
    let what = format!("min2_bwd n={n} acc={acc} shared={shared}");
    let (g1, g2) = (read(&mut *g, d1g), read(&mut *g, d2g));
    let (c1, c2) = (read(&mut c, d1c), read(&mut c, d2c));
    assert_close32(&format!("{what} dq1"), &g1, &c1, GPU_TOL);
    assert_close32(&format!("{what} dq2"), &g2, &c2, GPU_TOL);
    if !acc {
        // Ties send the whole gradient to q1.
        for i in (0..n).step_by(3) {
            assert_eq!((c1[i], c2[i]), (dout[i], 0.0), "{what}: tie at {i}");
        }
        let gap = read(&mut *g, fg.slice(n, 1))[0];
        assert!(!shared || gap.is_nan(), "{what}: the gap was written");
    }
}

#[test]
fn min2_bwd_gpu_matches_cpu() {
    for (i, &n) in [8usize, 300].iter().enumerate() {
        for acc in [false, true] {
            for shared in [false, true] {
                min2_bwd_case(60 + i as u64, n, acc, shared);
            }
        }
    }
}

/// dq1, dq2 of L = sum(dout * min(q1, q2)) against central differences (no ties).
#[test]
fn min2_bwd_cpu_matches_finite_differences() {
    let n = 7;
    let q1 = randv(70, n, 1.0);
    let q2 = randv(71, n, 1.0);
    let dout = randv(72, n, 1.0);
    assert!(q1.iter().zip(&q2).all(|(a, b)| (a - b).abs() > 1e-3));
    let loss = |a: &[f64], b: &[f64]| {
        let mut y = vec![0.0; n];
        cpu_rl::min2_fwd(a, b, &mut y);
        dot(&y, &dout)
    };
    let (mut d1, mut d2) = (vec![0.0; n], vec![0.0; n]);
    cpu_rl::min2_bwd(&q1, &q2, &dout, &mut d1, &mut d2, false);
    assert_close("dq1", &d1, &fd_grad(&q1, 1e-6, |a| loss(a, &q2)), FD_TOL);
    assert_close("dq2", &d2, &fd_grad(&q2, 1e-6, |b| loss(&q1, b)), FD_TOL);
}

#[test]
fn td_target_gpu_matches_cpu_and_formula() {
    for (i, &n) in [8usize, 300].iter().enumerate() {
        let seed = 80 + 10 * i as u64;
        let mut g = gpu();
        let mut c = CpuBackend::new();
        let r = to32(&randv(seed, n, 1.0));
        let nd: Vec<f32> = (0..n).map(|k| if k % 5 == 4 { 0.0 } else { 1.0 }).collect();
        let (q1, q2) = q_pair(seed + 1, n);
        let lp = to32(&randv(seed + 3, n, 5.0));
        let la = [-2.3f32];
        let discount = 0.99f32;
        let (rc, rg) = up2(&mut c, &mut g, &r);
        let (nc, ng) = up2(&mut c, &mut g, &nd);
        let (ac, ag) = up2(&mut c, &mut g, &q1);
        let (bc, bg) = up2(&mut c, &mut g, &q2);
        let (lc, lg) = up2(&mut c, &mut g, &lp);
        // log_alpha as one element inside a larger parameter buffer.
        let (pc, pg) = up2(&mut c, &mut g, &[0.5, la[0], 0.7]);
        let (yc, yg) = out2(&mut c, &mut g, n);
        c.td_target(TdTarget {
            r: rc.view(),
            not_done: nc.view(),
            q1: ac.view(),
            q2: bc.view(),
            logp: lc.view(),
            log_alpha: pc.slice(1, 1),
            y: yc.view(),
            discount,
        })
        .unwrap();
        g.td_target(TdTarget {
            r: rg.view(),
            not_done: ng.view(),
            q1: ag.view(),
            q2: bg.view(),
            logp: lg.view(),
            log_alpha: pg.slice(1, 1),
            y: yg.view(),
            discount,
        })
        .unwrap();
        let want = read(&mut c, yc);
        let alpha = (la[0] as f64).exp();
        let formula: Vec<f64> = (0..n)
            .map(|k| {
                let m = (q1[k] as f64).min(q2[k] as f64);
                r[k] as f64 + discount as f64 * nd[k] as f64 * (m - alpha * lp[k] as f64)
            })
            .collect();
        assert_close("td_target cpu vs formula", &to64(&want), &formula, 1e-6);
        assert_close32(
            &format!("td_target n={n}"),
            &read(&mut *g, yg),
            &want,
            GPU_TOL,
        );
    }
}

/// Random bytes for `nframes` frames, and those frames packed little-endian into words, each frame
/// from a whole word on (its last word partly used).
fn frame_bytes(seed: u64, s: AugmentShape, nframes: usize) -> (Vec<u8>, Vec<u32>) {
    let mut r = rng(seed);
    let bytes: Vec<u8> = (0..nframes * s.frame_bytes())
        .map(|_| r.random_range(0..=255u32) as u8)
        .collect();
    let words = pack_frames(&bytes, s.frame_bytes());
    (bytes, words)
}

fn pack_frames(bytes: &[u8], frame_bytes: usize) -> Vec<u32> {
    bytes
        .chunks(frame_bytes)
        .flat_map(|f| {
            f.chunks(4)
                .map(|c| c.iter().rev().fold(0u32, |w, &b| (w << 8) | b as u32))
        })
        .collect()
}

/// The augmented batch by direct indexing into the byte array.
fn augment_reference(bytes: &[u8], idx: &[u32], offsets: &[u32], s: AugmentShape) -> Vec<f32> {
    let (src, o, ch) = (s.src, s.out, s.channels);
    let mut out = Vec::with_capacity(s.out_len());
    for i in 0..s.n {
        let (row, col) = (offsets[2 * i] as i64, offsets[2 * i + 1] as i64);
        for k in 0..s.stack {
            let f = idx[i * s.stack + k] as usize;
            for c in 0..ch {
                for y in 0..o as i64 {
                    for x in 0..o as i64 {
                        // Shift: the frame padded by 4 copies of its edge pixels on each side.
                        let edge = |v: i64| v.clamp(0, src as i64 - 1);
                        let (sy, sx) = match s.mode {
                            AugmentMode::Crop => (y + row, x + col),
                            AugmentMode::Translate => (y - row, x - col),
                            AugmentMode::Shift => (edge(y + row - 4), edge(x + col - 4)),
                        };
                        let inside = (0..src as i64).contains(&sy) && (0..src as i64).contains(&sx);
                        out.push(if inside {
                            let b = ((f * ch + c) * src + sy as usize) * src + sx as usize;
                            bytes[b] as f32 / 255.0
                        } else {
                            0.0
                        });
                    }
                }
            }
        }
    }
    out
}

/// Per-sample offsets covering 0 and the maximum.
fn offsets_for(seed: u64, s: AugmentShape) -> Vec<u32> {
    let maxo = s.max_offset() as u32;
    let mut r = rng(seed);
    (0..2 * s.n)
        .map(|k| match k {
            0 => 0,
            1 | 2 => maxo,
            _ => r.random_range(0..=maxo),
        })
        .collect()
}

/// Uploads u32 data at a word offset inside a larger buffer, so views with offsets are exercised.
fn upload_u32_at<B: Backend>(b: &mut B, data: &[u32], pad: usize) -> View {
    let mut v = vec![0xdead_beefu32; pad];
    v.extend_from_slice(data);
    v.push(0xdead_beef);
    let buf = b.upload_u32(&v).unwrap();
    buf.slice(pad, data.len())
}

fn augment_case(seed: u64, s: AugmentShape, nframes: usize) {
    let (bytes, words) = frame_bytes(seed, s, nframes);
    let mut r = rng(seed + 1);
    let idx: Vec<u32> = (0..s.n * s.stack)
        .map(|k| {
            if k == 0 {
                nframes as u32 - 1
            } else {
                r.random_range(0..nframes as u32)
            }
        })
        .collect();
    let offsets = offsets_for(seed + 2, s);
    let want = augment_reference(&bytes, &idx, &offsets, s);
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (fc, fg) = (
        upload_u32_at(&mut c, &words, 3),
        upload_u32_at(&mut *g, &words, 3),
    );
    let (ic, ig) = (
        upload_u32_at(&mut c, &idx, 1),
        upload_u32_at(&mut *g, &idx, 1),
    );
    let (oc, og) = (
        upload_u32_at(&mut c, &offsets, 2),
        upload_u32_at(&mut *g, &offsets, 2),
    );
    let (yc, yg) = out2(&mut c, &mut g, s.out_len() + 5);
    c.augment(FrameChunks::one(&fc), ic, oc, yc.slice(5, s.out_len()), s)
        .unwrap();
    g.augment(FrameChunks::one(&fg), ig, og, yg.slice(5, s.out_len()), s)
        .unwrap();
    let got_c = read(&mut c, yc.slice(5, s.out_len()));
    assert!(
        got_c == want,
        "cpu augment {s:?} differs from direct indexing"
    );
    assert_close32(
        &format!("augment {s:?}"),
        &read(&mut *g, yg.slice(5, s.out_len())),
        &want,
        GPU_TOL,
    );
    assert!(read(&mut *g, yg.slice(0, 5)).iter().all(|v| v.is_nan()));
}

fn shape(n: usize, stack: usize, channels: usize, src: usize, out: usize) -> AugmentShape {
    AugmentShape {
        n,
        stack,
        channels,
        src,
        out,
        mode: if out <= src {
            AugmentMode::Crop
        } else {
            AugmentMode::Translate
        },
    }
}

#[test]
fn augment_real_shapes_gpu_and_cpu_match_direct_indexing() {
    augment_case(90, shape(4, 3, 3, 100, 84), 7);
    augment_case(91, shape(4, 3, 3, 100, 108), 7);
    augment_case(96, shift(4, 3, 84), 7);
}

fn shift(n: usize, stack: usize, side: usize) -> AugmentShape {
    AugmentShape {
        mode: AugmentMode::Shift,
        ..shape(n, stack, 3, side, side)
    }
}

/// Shift's window at offset 4 is the frame itself, and at the extremes the edge rows and columns
/// repeat: on a 5-pixel frame (smaller than the padding) every offset stays inside it.
#[test]
fn shift_repeats_the_edges_and_is_the_frame_at_the_centre() {
    augment_case(97, shift(3, 2, 13), 4);
    augment_case(98, shift(2, 1, 5), 2);
    let s = shift(1, 1, 6);
    let (bytes, words) = frame_bytes(99, s, 1);
    let mut c = CpuBackend::new();
    let f = c.upload_u32(&words).unwrap();
    let idx = c.upload_u32(&[0]).unwrap();
    let y = c.alloc_f32(s.out_len()).unwrap();
    let frame: Vec<f32> = bytes.iter().map(|&b| b as f32 / 255.0).collect();
    for (offs, check) in [([4u32, 4], 0), ([0, 0], 1), ([8, 8], 2)] {
        let o = c.upload_u32(&offs).unwrap();
        c.augment(
            FrameChunks::one(&f.view()),
            idx.view(),
            o.view(),
            y.view(),
            s,
        )
        .unwrap();
        let got = read(&mut c, y.view());
        let px = |v: &[f32], ch: usize, r: usize, k: usize| v[(ch * 6 + r) * 6 + k];
        for ch in 0..3 {
            for r in 0..6 {
                for k in 0..6 {
                    let want = match check {
                        0 => px(&frame, ch, r, k),
                        // Offset 0: the window starts 4 rows and columns before the frame.
                        1 => px(&frame, ch, r.saturating_sub(4), k.saturating_sub(4)),
                        _ => px(&frame, ch, (r + 4).min(5), (k + 4).min(5)),
                    };
                    assert_eq!(px(&got, ch, r, k), want, "offsets {offs:?} at {ch},{r},{k}");
                }
            }
        }
    }
    let bad = c.upload_u32(&[9, 0]).unwrap();
    let e = c.augment(
        FrameChunks::one(&f.view()),
        idx.view(),
        bad.view(),
        y.view(),
        s,
    );
    assert!(e.is_err(), "offset 9 is past shift's range");
    let wrong = AugmentShape { out: 5, ..s };
    let y5 = c.alloc_f32(wrong.out_len()).unwrap();
    let o = c.upload_u32(&[4, 4]).unwrap();
    let e = c.augment(
        FrameChunks::one(&f.view()),
        idx.view(),
        o.view(),
        y5.view(),
        wrong,
    );
    assert!(e.is_err(), "shift keeps the frame's side");
}

/// 3 x 13 x 13 = 507-byte frames, 5 of them: each frame's last word is partly used.
#[test]
fn augment_odd_shapes_gpu_and_cpu_match_direct_indexing() {
    augment_case(92, shape(3, 3, 3, 13, 10), 5);
    augment_case(93, shape(3, 3, 3, 13, 17), 5);
    augment_case(94, shape(2, 2, 1, 13, 13), 3);
    augment_case(95, shape(1, 1, 3, 5, 5), 1);
}

/// A store in chunks of `sizes[c]` frames, chunk `c` holding ids `c * per_chunk ..` (each at a
/// word offset inside a larger buffer); `idx` draws ids from every chunk, first and last frames
/// included. GPU and CPU equal direct indexing into the frames, bit for bit on the CPU.
fn augment_chunked_case(seed: u64, s: AugmentShape, per_chunk: usize, sizes: &[usize]) {
    let total: usize = sizes.iter().sum();
    let (bytes, _) = frame_bytes(seed, s, total);
    let fb = s.frame_bytes();
    // Global ids of the dense frames, in order.
    let ids: Vec<u32> = sizes
        .iter()
        .enumerate()
        .flat_map(|(c, &n)| (0..n).map(move |k| (c * per_chunk + k) as u32))
        .collect();
    let mut r = rng(seed + 1);
    let dense: Vec<usize> = (0..s.n * s.stack)
        .map(|k| match k {
            0 => 0,
            1 => total - 1,
            _ => r.random_range(0..total),
        })
        .collect();
    let idx: Vec<u32> = dense.iter().map(|&d| ids[d]).collect();
    let offsets = offsets_for(seed + 2, s);
    let want = augment_reference(
        &bytes,
        &dense.iter().map(|&d| d as u32).collect::<Vec<_>>(),
        &offsets,
        s,
    );
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (mut cc, mut cg) = (Vec::new(), Vec::new());
    let mut at = 0;
    for &n in sizes {
        // Each chunk packs its own frames from byte 0.
        let words = pack_frames(&bytes[at * fb..(at + n) * fb], fb);
        cc.push(upload_u32_at(&mut c, &words, 1 + at % 3));
        cg.push(upload_u32_at(&mut *g, &words, 1 + at % 3));
        at += n;
    }
    let (ic, ig) = (c.upload_u32(&idx).unwrap(), g.upload_u32(&idx).unwrap());
    let (oc, og) = (
        c.upload_u32(&offsets).unwrap(),
        g.upload_u32(&offsets).unwrap(),
    );
    let (yc, yg) = out2(&mut c, &mut g, s.out_len());
    let fc = FrameChunks {
        chunks: &cc,
        per_chunk,
    };
    let fg = FrameChunks {
        chunks: &cg,
        per_chunk,
    };
    c.augment(fc, ic.view(), oc.view(), yc.view(), s).unwrap();
    g.augment(fg, ig.view(), og.view(), yg.view(), s).unwrap();
    assert!(
        read(&mut c, yc.view()) == want,
        "cpu augment over chunks {sizes:?} of {per_chunk} differs from direct indexing"
    );
    assert_close32(
        &format!("augment over chunks {sizes:?} of {per_chunk}"),
        &read(&mut *g, yg.view()),
        &want,
        GPU_TOL,
    );
}

#[test]
fn augment_reads_stacks_whose_frames_lie_in_different_chunks() {
    // Full chunks and a partial last one; odd frame sizes (507 bytes); crop and translate.
    augment_chunked_case(100, shape(6, 3, 3, 13, 10), 2, &[2, 2, 2, 1]);
    augment_chunked_case(101, shape(6, 3, 3, 13, 17), 3, &[3, 3, 2]);
    augment_chunked_case(102, shape(5, 3, 3, 100, 84), 4, &[4, 4, 3]);
    // One frame a chunk: every stack straddles chunks.
    augment_chunked_case(103, shape(4, 3, 3, 100, 108), 1, &[1; 5]);
}

/// Frame ids whose byte address (id x 30000) is past 2^32: a store of 150,000 frames a chunk whose
/// second chunk holds ids 150000.. (the old single-buffer kernel's u32 byte index wrapped there).
#[test]
fn augment_frame_ids_past_four_gib_of_frames() {
    let per_chunk = 150_000;
    assert!(per_chunk as u64 * 30_000 > 1 << 32);
    augment_chunked_case(104, shape(4, 3, 3, 100, 84), per_chunk, &[2, 3]);
    augment_chunked_case(105, shape(4, 3, 3, 100, 108), per_chunk, &[2, 3]);
}

/// Out-of-range frame indices and offsets: errors on the CPU; on the GPU the kernel clamps
/// offsets and reads a frame that no chunk holds as zeros, never reading out of bounds.
#[test]
fn augment_out_of_range_values() {
    for s in [shape(2, 3, 3, 13, 10), shape(2, 3, 3, 13, 17)] {
        let nframes = 4;
        let (_, words) = frame_bytes(96, s, nframes);
        let good_idx: Vec<u32> = vec![0, 1, 2, 3, 2, 1];
        let maxo = s.max_offset() as u32;
        let good_ofs = vec![1, 2, maxo, 0];
        let mut c = CpuBackend::new();
        let f = c.upload_u32(&words).unwrap();
        let y = c.alloc_f32(s.out_len()).unwrap();
        let run = |c: &mut CpuBackend, idx: &[u32], ofs: &[u32]| {
            let i = c.upload_u32(idx).unwrap();
            let o = c.upload_u32(ofs).unwrap();
            c.augment(FrameChunks::one(&f.view()), i.view(), o.view(), y.view(), s)
        };
        assert!(run(&mut c, &good_idx, &good_ofs).is_ok());
        let mut bad_idx = good_idx.clone();
        bad_idx[4] = nframes as u32;
        let e = run(&mut c, &bad_idx, &good_ofs).unwrap_err().to_string();
        assert!(e.contains("augment") && e.contains("frame index"), "{e}");
        let mut bad_ofs = good_ofs.clone();
        bad_ofs[3] = maxo + 1;
        let e = run(&mut c, &good_idx, &bad_ofs).unwrap_err().to_string();
        assert!(e.contains("augment") && e.contains("offset"), "{e}");

        let mut g = gpu();
        let fg = g.upload_u32(&words).unwrap();
        let ig = g.upload_u32(&[0, 1, 99, 3, 2, u32::MAX]).unwrap();
        let og = g.upload_u32(&[1, 1000, maxo, u32::MAX]).unwrap();
        let (_, yg) = out2(&mut c, &mut g, s.out_len());
        g.augment(
            FrameChunks::one(&fg.view()),
            ig.view(),
            og.view(),
            yg.view(),
            s,
        )
        .unwrap();
        let got = read(&mut *g, yg);
        // Frames 99 and u32::MAX (planes 2 and 5) read as zeros; the offsets clamp.
        let clamped_idx = [0, 1, 0, 3, 2, 0];
        let clamped_ofs = [1, maxo, maxo, maxo];
        run(&mut c, &clamped_idx, &clamped_ofs).unwrap();
        let mut want = read(&mut c, y);
        let plane = s.channels * s.out * s.out;
        for p in [2, 5] {
            want[p * plane..(p + 1) * plane].fill(0.0);
        }
        assert_close32("gpu clamps", &got, &want, GPU_TOL);
    }
}

fn bad_shapes<B: Backend + RlOps>(b: &mut B) {
    let x = b.alloc_f32(2 * 2 * 3).unwrap();
    let eps = b.alloc_f32(2 * 3).unwrap();
    let act = b.alloc_f32(2 * 3).unwrap();
    let lp = b.alloc_f32(2).unwrap();
    let mean = b.alloc_f32(2 * 3).unwrap();
    let short = b.alloc_f32(5).unwrap();
    let e = b
        .policy_fwd(PolicyFwd {
            squash: Squash::Rad,
            x: x.view(),
            eps: short.view(),
            action: act.view(),
            logp: lp.view(),
            mean_action: mean.view(),
            n: 2,
            a: 3,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("policy_fwd") && e.contains("eps"), "{e}");
    // Outputs overlapping in one buffer, and an output aliasing an input.
    let flat = b.alloc_f32(20).unwrap();
    assert!(b
        .policy_fwd(PolicyFwd {
            squash: Squash::Rad,
            x: x.view(),
            eps: eps.view(),
            action: flat.slice(0, 6),
            logp: flat.slice(5, 2),
            mean_action: mean.view(),
            n: 2,
            a: 3
        })
        .is_err());
    assert!(b
        .policy_fwd(PolicyFwd {
            squash: Squash::Rad,
            x: x.view(),
            eps: eps.view(),
            action: act.view(),
            logp: lp.view(),
            mean_action: eps.view(),
            n: 2,
            a: 3
        })
        .is_err());
    let dx = b.alloc_f32(12).unwrap();
    let e = b
        .policy_bwd(PolicyBwd {
            squash: Squash::Rad,
            x: x.view(),
            eps: eps.view(),
            action: act.view(),
            daction: act.view(),
            dlogp: short.view(),
            dx: dx.view(),
            n: 2,
            a: 3,
            acc: false,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("policy_bwd") && e.contains("dlogp"), "{e}");
    let e = b
        .min2_fwd(act.view(), short.view(), mean.view())
        .unwrap_err()
        .to_string();
    assert!(e.contains("min2_fwd") && e.contains("q2"), "{e}");
    let e = b
        .min2_bwd(Min2Bwd {
            q1: act.view(),
            q2: eps.view(),
            dout: act.view(),
            dq1: mean.view(),
            dq2: short.view(),
            acc: false,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("min2_bwd") && e.contains("dq2"), "{e}");
    assert!(b
        .min2_bwd(Min2Bwd {
            q1: act.view(),
            q2: eps.view(),
            dout: act.view(),
            dq1: flat.slice(0, 6),
            dq2: flat.slice(3, 6),
            acc: false
        })
        .is_err());
    let e = b
        .td_target(TdTarget {
            r: lp.view(),
            not_done: lp.view(),
            q1: lp.view(),
            q2: lp.view(),
            logp: lp.view(),
            log_alpha: lp.view(),
            y: mean.slice(0, 2),
            discount: 0.99,
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("td_target") && e.contains("log_alpha"), "{e}");
    // augment: wrong lengths, wrong dtypes, a crop that grows, frames shorter than one frame.
    let s = shape(2, 3, 3, 13, 10);
    let frames = b.alloc(2 * 507 / 4 + 1, DType::U32).unwrap();
    let idx = b.alloc(6, DType::U32).unwrap();
    let ofs = b.alloc(4, DType::U32).unwrap();
    let out = b.alloc_f32(s.out_len()).unwrap();
    let tiny = b.alloc(10, DType::U32).unwrap();
    let mut aug = |f: Buf, i: Buf, o: Buf, y: View, s: AugmentShape| {
        b.augment(FrameChunks::one(&f.view()), i.view(), o.view(), y, s)
            .map_err(|e| e.to_string())
    };
    let e = aug(frames, idx, ofs, out.slice(0, 10), s).unwrap_err();
    assert!(e.contains("augment") && e.contains("out"), "{e}");
    let e = aug(frames, ofs, ofs, out.view(), s).unwrap_err();
    assert!(e.contains("idx"), "{e}");
    let e = aug(frames, idx, ofs, out.view(), AugmentShape { out: 14, ..s }).unwrap_err();
    assert!(e.contains("Crop"), "{e}");
    let e = aug(frames, idx, flat, out.view(), s).unwrap_err();
    assert!(e.contains("offsets") && e.contains("U32"), "{e}");
    let e = aug(tiny, idx, ofs, out.view(), s).unwrap_err();
    assert!(e.contains("less than one frame"), "{e}");
}

#[test]
fn rl_ops_reject_bad_shapes() {
    bad_shapes(&mut CpuBackend::new());
    let mut g = gpu();
    bad_shapes::<GpuBackend>(&mut *g);
}
