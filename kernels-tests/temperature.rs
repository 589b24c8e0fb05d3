//! SAC's temperature pieces: GPU against CPU, the CPU (f64 and f32) against finite differences of
//! the two losses, and bad shapes.
use crate::common::*;
use pcr_gpu::backend::cpu::{rl as cpu_rl, CpuBackend};
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::backend::{Backend, Buf, RlOps, Temperature};

/// logp in [-4, 2] shifted by `shift` (SAC's logp for a 6-d action sits around -5..5).
fn logp_values(seed: u64, n: usize, shift: f64) -> Vec<f64> {
    randv(seed, n, 3.0)
        .iter()
        .map(|v| v - 1.0 + shift)
        .collect()
}

fn temperature_case(seed: u64, n: usize, shared: bool) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let lp = to32(&logp_values(seed, n, 0.5));
    let (la, target) = (-1.3f32, -6.0f32);
    let (lc, lg) = up2(&mut c, &mut g, &lp);
    // log_alpha as one element of a parameter buffer.
    let (pc, pg) = up2(&mut c, &mut g, &[0.25, 9.0, la]);
    // Outputs apart, or [entropy][gap][dlogp][dlog_alpha] in one buffer.
    let (fc, fg) = out2(&mut c, &mut g, n + 3);
    let (oc, og) = out2(&mut c, &mut g, n);
    let (ac, ag) = out2(&mut c, &mut g, 1);
    let (ec, eg) = out2(&mut c, &mut g, 1);
    let views = |f: Buf, o: Buf, a: Buf, e: Buf| {
        if shared {
            (f.slice(2, n), f.slice(n + 2, 1), f.slice(0, 1))
        } else {
            (o.view(), a.view(), e.view())
        }
    };
    let (dlc, dac, enc) = views(fc, oc, ac, ec);
    let (dlg, dag, eng) = views(fg, og, ag, eg);
    c.temperature(Temperature {
        logp: lc.view(),
        log_alpha: pc.slice(2, 1),
        target_entropy: target,
        dlogp: dlc,
        dlog_alpha: dac,
        entropy: enc,
    })
    .unwrap();
    g.temperature(Temperature {
        logp: lg.view(),
        log_alpha: pg.slice(2, 1),
        target_entropy: target,
        dlogp: dlg,
        dlog_alpha: dag,
        entropy: eng,
    })
    .unwrap();
    let what = format!("temperature n={n} shared={shared}");
    for (name, gv, cv) in [
        ("dlogp", dlg, dlc),
        ("dlog_alpha", dag, dac),
        ("entropy", eng, enc),
    ] {
        assert_close32(
            &format!("{what} {name}"),
            &read(&mut *g, gv),
            &read(&mut c, cv),
            1e-5,
        );
    }
    // Against the formula in f64.
    let alpha = (la as f64).exp();
    let ent = -lp.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    assert_close("entropy formula", &to64(&read(&mut c, enc)), &[ent], 1e-6);
    assert_close(
        "dlog_alpha formula",
        &to64(&read(&mut c, dac)),
        &[alpha * (ent - target as f64)],
        1e-6,
    );
    assert_close(
        "dlogp formula",
        &to64(&read(&mut c, dlc)),
        &vec![alpha / n as f64; n],
        1e-6,
    );
    if shared {
        assert!(
            read(&mut *g, fg.slice(1, 1))[0].is_nan(),
            "{what}: gap written"
        );
    }
}

/// One element, under one workgroup's width, past it, and a few thousand.
#[test]
fn temperature_gpu_matches_cpu() {
    for (i, &n) in [1usize, 7, 256, 300, 3000].iter().enumerate() {
        temperature_case(500 + i as u64, n, false);
        temperature_case(510 + i as u64, n, true);
    }
}

/// dlogp against the gradient of the actor's mean(alpha logp) (alpha fixed), dlog_alpha against
/// the gradient of mean(exp(log_alpha) (-logp - target)), in f64 and (looser) in f32.
#[test]
fn temperature_cpu_matches_finite_differences() {
    for &(n, la, target) in &[(5usize, -0.7f64, -6.0f64), (12, 0.4, -1.0)] {
        let lp = logp_values(600 + n as u64, n, 0.0);
        let actor = |lp: &[f64]| lp.iter().map(|&v| la.exp() * v).sum::<f64>() / n as f64;
        let alpha_loss =
            |x: &[f64]| lp.iter().map(|&v| x[0].exp() * (-v - target)).sum::<f64>() / n as f64;
        let (mut dl, mut da, mut en) = (vec![0.0; n], 0.0, 0.0);
        cpu_rl::temperature(&lp, la, target, &mut dl, &mut da, &mut en);
        let fd_dl = fd_grad(&lp, 1e-6, actor);
        let fd_da = fd_grad(&[la], 1e-6, alpha_loss);
        assert_close("dlogp f64", &dl, &fd_dl, FD_TOL);
        assert_close("dlog_alpha f64", &[da], &fd_da, FD_TOL);
        let ent = -lp.iter().sum::<f64>() / n as f64;
        assert_close("entropy f64", &[en], &[ent], 1e-12);

        let mut c = CpuBackend::new();
        let l = c.upload(&to32(&lp)).unwrap();
        let a = c.upload(&[la as f32]).unwrap();
        let o = c.alloc_f32(n + 2).unwrap();
        c.temperature(Temperature {
            logp: l.view(),
            log_alpha: a.view(),
            target_entropy: target as f32,
            dlogp: o.slice(0, n),
            dlog_alpha: o.slice(n, 1),
            entropy: o.slice(n + 1, 1),
        })
        .unwrap();
        let got = to64(&read(&mut c, o));
        assert_close("dlogp f32", &got[..n], &fd_dl, 1e-5);
        assert_close("dlog_alpha f32", &got[n..n + 1], &fd_da, 1e-5);
        assert_close("entropy f32", &got[n + 1..], &[ent], 1e-5);
    }
}

fn bad_temperature<B: Backend + RlOps>(b: &mut B) {
    let lp = b.alloc_f32(4).unwrap();
    let la = b.alloc_f32(2).unwrap();
    let d = b.alloc_f32(4).unwrap();
    let one = b.alloc_f32(1).unwrap();
    let one2 = b.alloc_f32(1).unwrap();
    let run = |b: &mut B, lp, la, d, a, e| {
        b.temperature(Temperature {
            logp: lp,
            log_alpha: la,
            target_entropy: -1.0,
            dlogp: d,
            dlog_alpha: a,
            entropy: e,
        })
        .map_err(|e| e.to_string())
    };
    assert!(run(
        b,
        lp.view(),
        la.slice(0, 1),
        d.view(),
        one.view(),
        one2.view()
    )
    .is_ok());
    let e = run(
        b,
        lp.slice(0, 0),
        la.slice(0, 1),
        d.slice(0, 0),
        one.view(),
        one2.view(),
    )
    .unwrap_err();
    assert!(e.contains("temperature") && e.contains("empty"), "{e}");
    let e = run(b, lp.view(), la.view(), d.view(), one.view(), one2.view()).unwrap_err();
    assert!(e.contains("log_alpha"), "{e}");
    let e = run(
        b,
        lp.view(),
        la.slice(0, 1),
        d.slice(0, 3),
        one.view(),
        one2.view(),
    )
    .unwrap_err();
    assert!(e.contains("dlogp"), "{e}");
    // An output in an input's buffer, and two outputs overlapping.
    assert!(run(
        b,
        lp.view(),
        la.slice(0, 1),
        d.view(),
        la.slice(1, 1),
        one2.view()
    )
    .is_err());
    assert!(run(
        b,
        lp.view(),
        la.slice(0, 1),
        d.view(),
        d.slice(3, 1),
        one2.view()
    )
    .is_err());
}

#[test]
fn temperature_rejects_bad_shapes() {
    bad_temperature(&mut CpuBackend::new());
    let mut g = gpu();
    bad_temperature::<GpuBackend>(&mut *g);
}
