//! mse, cosine and InfoNCE: GPU against CPU (odd and real shapes, NaN-poisoned outputs, acc), every
//! CPU backward against central finite differences in f64, and bad shapes.
use crate::common::*;
use pcr_gpu::backend::cpu::{loss as k, CpuBackend};
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::backend::{Backend, CosineBwd, InfoNceBwd, InfoNceFwd, InfoNceScratch, LossOps, View};
use pcr_gpu::Result;

/// The loss lands at element 1 of a poisoned 3-element buffer, to check the offset.
fn loss2(c: &mut CpuBackend, g: &mut GpuBackend) -> (View, View) {
    let (lc, lg) = out2(c, g, 3);
    (lc.slice(1, 1), lg.slice(1, 1))
}

/// A gradient output: poisoned, or holding the same random start values for `acc`.
fn grad2(c: &mut CpuBackend, g: &mut GpuBackend, seed: u64, len: usize, acc: bool) -> (View, View) {
    let (a, b) = if acc {
        init2(c, g, &to32(&randv(seed, len, 1.0)))
    } else {
        out2(c, g, len)
    };
    (a.view(), b.view())
}

#[test]
fn mse_gpu_matches_cpu() {
    // Odd lengths (one past a workgroup, many workgroups), a reward-sized one, and 4 x F = 50.
    for (i, &len) in [2100, 257, 1, 4 * 50].iter().enumerate() {
        let seed = 10 * i as u64;
        let mut g = gpu();
        let mut c = CpuBackend::new();
        let (pc, pg) = up2(&mut c, &mut g, &to32(&randv(seed, len, 1.0)));
        let (tc, tg) = up2(&mut c, &mut g, &to32(&randv(seed + 1, len, 1.0)));
        let (lc, lg) = loss2(&mut c, &mut g);
        c.mse_fwd(pc.view(), tc.view(), lc).unwrap();
        g.mse_fwd(pg.view(), tg.view(), lg).unwrap();
        assert_close32(
            &format!("mse len {len}"),
            &read(&mut *g, lg),
            &read(&mut c, lc),
            GPU_TOL,
        );
        for acc in [false, true] {
            let (dc, dg) = grad2(&mut c, &mut g, seed + 2, len, acc);
            c.mse_bwd(pc.view(), tc.view(), 0.7, dc, acc).unwrap();
            g.mse_bwd(pg.view(), tg.view(), 0.7, dg, acc).unwrap();
            assert_close32(
                &format!("mse_bwd len {len} acc={acc}"),
                &read(&mut *g, dg),
                &read(&mut c, dc),
                GPU_TOL,
            );
        }
    }
}

#[test]
fn mse_bwd_cpu_matches_finite_differences() {
    let p = randv(1, 17, 1.0);
    let t = randv(2, 17, 1.0);
    let scale = 0.7;
    let mut dp = vec![0.0; 17];
    k::mse_bwd(&p, &t, scale, &mut dp, false);
    let fd = fd_grad(&p, 1e-6, |p| scale * k::mse_fwd(p, &t));
    assert_close("mse dp", &dp, &fd, FD_TOL);
}

fn cosine_case(seed: u64, p: &[f32], t: &[f32], n: usize, f: usize) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (pc, pg) = up2(&mut c, &mut g, p);
    let (tc, tg) = up2(&mut c, &mut g, t);
    let (lc, lg) = loss2(&mut c, &mut g);
    c.cosine_fwd(pc.view(), tc.view(), lc, n, f).unwrap();
    g.cosine_fwd(pg.view(), tg.view(), lg, n, f).unwrap();
    assert_close32(
        &format!("cosine n={n} f={f}"),
        &read(&mut *g, lg),
        &read(&mut c, lc),
        GPU_TOL,
    );
    for acc in [false, true] {
        let (dc, dg) = grad2(&mut c, &mut g, seed + 2, n * f, acc);
        c.cosine_bwd(CosineBwd {
            p: pc.view(),
            t: tc.view(),
            scale: 1.3,
            dp: dc,
            n,
            f,
            acc,
        })
        .unwrap();
        g.cosine_bwd(CosineBwd {
            p: pg.view(),
            t: tg.view(),
            scale: 1.3,
            dp: dg,
            n,
            f,
            acc,
        })
        .unwrap();
        assert_close32(
            &format!("cosine_bwd n={n} f={f} acc={acc}"),
            &read(&mut *g, dg),
            &read(&mut c, dc),
            GPU_TOL,
        );
    }
}

/// Odd shapes (f past a workgroup; n past a workgroup, so the forward strides over rows) and the
/// agent's F = 50 at batches 2, 4, 8.
#[test]
fn cosine_gpu_matches_cpu() {
    for (i, &(n, f)) in [(7, 300), (300, 3), (1, 1), (2, 50), (4, 50), (8, 50)]
        .iter()
        .enumerate()
    {
        let seed = 10 * i as u64;
        let p = to32(&randv(seed, n * f, 1.0));
        let t = to32(&randv(seed + 1, n * f, 1.0));
        cosine_case(seed, &p, &t, n, f);
    }
}

/// A zero row in p and one in t: the eps clamp keeps everything finite, and both backends agree.
#[test]
fn cosine_zero_norm_rows_stay_finite() {
    let (n, f) = (3, 4);
    let mut p = to32(&randv(1, n * f, 1.0));
    let mut t = to32(&randv(2, n * f, 1.0));
    p[..f].fill(0.0);
    t[f..2 * f].fill(0.0);
    cosine_case(3, &p, &t, n, f);
}

#[test]
fn cosine_bwd_cpu_matches_finite_differences() {
    let (n, f) = (3, 5);
    // Rows far from zero norm, where the eps clamp is inactive.
    let p: Vec<f64> = randv(1, n * f, 1.0).iter().map(|v| v + 0.5).collect();
    let t = randv(2, n * f, 1.0);
    let scale = 0.7;
    let mut dp = vec![0.0; n * f];
    k::cosine_bwd(&p, &t, scale, &mut dp, n, f, false);
    let fd = fd_grad(&p, 1e-6, |p| scale * k::cosine_fwd(p, &t, n, f));
    assert_close("cosine dp", &dp, &fd, FD_TOL);
}

struct Scratch2 {
    c: InfoNceScratch,
    g: InfoNceScratch,
}

/// kw and prob as ranges of one buffer (allowed), dlogits and dlk each in their own.
fn scratch2(c: &mut CpuBackend, g: &mut GpuBackend, n: usize, f: usize) -> Scratch2 {
    let (sc, sg) = out2(c, g, n * f + n * n);
    let (dlc, dlg) = out2(c, g, n * n);
    let (dkc, dkg) = out2(c, g, n * f);
    let mk = |s: pcr_gpu::backend::Buf, dl: pcr_gpu::backend::Buf, dk: pcr_gpu::backend::Buf| {
        InfoNceScratch {
            kw: s.slice(0, n * f),
            prob: s.slice(n * f, n * n),
            dlogits: dl.view(),
            dlk: dk.view(),
        }
    };
    Scratch2 {
        c: mk(sc, dlc, dkc),
        g: mk(sg, dlg, dkg),
    }
}

fn infonce_case(seed: u64, n: usize, f: usize) {
    let what = format!("infonce n={n} f={f}");
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (qc, qg) = up2(&mut c, &mut g, &to32(&randv(seed, n * f, 1.0)));
    let (kc, kg) = up2(&mut c, &mut g, &to32(&randv(seed + 1, n * f, 1.0)));
    // Logits of order 1, as CURL's W sees early on.
    let (wc, wg) = up2(
        &mut c,
        &mut g,
        &to32(&randv(seed + 2, f * f, 3.0 / f as f64)),
    );
    let s = scratch2(&mut c, &mut g, n, f);
    let (lc, lg) = loss2(&mut c, &mut g);
    c.infonce_fwd(InfoNceFwd {
        q: qc.view(),
        k: kc.view(),
        w: wc.view(),
        loss: lc,
        scratch: s.c,
        n,
        f,
    })
    .unwrap();
    g.infonce_fwd(InfoNceFwd {
        q: qg.view(),
        k: kg.view(),
        w: wg.view(),
        loss: lg,
        scratch: s.g,
        n,
        f,
    })
    .unwrap();
    for (name, vc, vg) in [
        ("loss", lc, lg),
        ("kw", s.c.kw, s.g.kw),
        ("prob", s.c.prob, s.g.prob),
    ] {
        assert_close32(
            &format!("{what} {name}"),
            &read(&mut *g, vg),
            &read(&mut c, vc),
            GPU_TOL,
        );
    }
    for acc in [false, true] {
        let (dqc, dqg) = grad2(&mut c, &mut g, seed + 3, n * f, acc);
        let (dwc, dwg) = grad2(&mut c, &mut g, seed + 4, f * f, acc);
        c.infonce_bwd(InfoNceBwd {
            q: qc.view(),
            k: kc.view(),
            w: wc.view(),
            scratch: s.c,
            scale: 0.9,
            dq: dqc,
            dw: dwc,
            n,
            f,
            acc,
        })
        .unwrap();
        g.infonce_bwd(InfoNceBwd {
            q: qg.view(),
            k: kg.view(),
            w: wg.view(),
            scratch: s.g,
            scale: 0.9,
            dq: dqg,
            dw: dwg,
            n,
            f,
            acc,
        })
        .unwrap();
        for (name, vc, vg) in [("dq", dqc, dqg), ("dw", dwc, dwg)] {
            assert_close32(
                &format!("{what} {name} acc={acc}"),
                &read(&mut *g, vg),
                &read(&mut c, vc),
                GPU_TOL,
            );
        }
    }
}

/// Odd shapes and the agent's (batch 8, F = 50).
#[test]
fn infonce_gpu_matches_cpu() {
    for (i, &(n, f)) in [(7, 300), (3, 65), (1, 1), (2, 50), (8, 50)]
        .iter()
        .enumerate()
    {
        infonce_case(10 * i as u64, n, f);
    }
}

#[test]
fn infonce_bwd_cpu_matches_finite_differences() {
    let (n, f) = (4, 5);
    let q = randv(1, n * f, 1.0);
    let kk = randv(2, n * f, 1.0);
    let w = randv(3, f * f, 1.0);
    let scale = 0.7;
    let loss = |q: &[f64], w: &[f64]| {
        let (mut kw, mut lg, mut pr) = (vec![0.0; n * f], vec![0.0; n * n], vec![0.0; n * n]);
        let tmp = k::InfoNceTmp {
            kw: &mut kw,
            logits: &mut lg,
            prob: &mut pr,
        };
        scale * k::infonce_fwd(q, &kk, w, tmp, n, f)
    };
    let (mut kw, mut lg, mut pr) = (vec![0.0; n * f], vec![0.0; n * n], vec![0.0; n * n]);
    let tmp = k::InfoNceTmp {
        kw: &mut kw,
        logits: &mut lg,
        prob: &mut pr,
    };
    k::infonce_fwd(&q, &kk, &w, tmp, n, f);
    let saved = || k::InfoNceSaved {
        q: &q,
        k: &kk,
        kw: &kw,
        prob: &pr,
        n,
        f,
    };
    let (mut dq, mut dw) = (vec![0.0; n * f], vec![0.0; f * f]);
    let (mut dl, mut dlk) = (vec![0.0; n * n], vec![0.0; n * f]);
    let grads = k::InfoNceGrads {
        dq: &mut dq,
        dw: &mut dw,
        dlogits: &mut dl,
        dlk: &mut dlk,
    };
    k::infonce_bwd(saved(), scale, grads, false);
    assert_close("dq", &dq, &fd_grad(&q, 1e-6, |q| loss(q, &w)), FD_TOL);
    assert_close("dw", &dw, &fd_grad(&w, 1e-6, |w| loss(&q, w)), FD_TOL);
    // acc adds both gradients to what is there.
    let (mut dq2, mut dw2) = (vec![1.0; n * f], vec![1.0; f * f]);
    let grads = k::InfoNceGrads {
        dq: &mut dq2,
        dw: &mut dw2,
        dlogits: &mut dl,
        dlk: &mut dlk,
    };
    k::infonce_bwd(saved(), scale, grads, true);
    for (name, got, want) in [("dq", dq2, dq), ("dw", dw2, dw)] {
        let want: Vec<f64> = want.iter().map(|v| v + 1.0).collect();
        assert_close(&format!("{name} acc"), &got, &want, 1e-14);
    }
}

fn bad_shapes<B: Backend + LossOps>(be: &mut B) {
    let (n, f) = (2, 3);
    let a = be.upload(&[1.0; 6]).unwrap();
    let b = be.upload(&[0.5; 6]).unwrap();
    let out = be.alloc_f32(6).unwrap();
    let err = |r: Result<()>, op: &str, name: &str| {
        let e = r.expect_err("a bad shape must be an error").to_string();
        assert!(e.contains(op) && e.contains(name), "{e}");
    };
    err(
        be.mse_fwd(a.view(), b.slice(0, 5), out.slice(0, 1)),
        "mse_fwd",
        "t",
    );
    err(
        be.mse_fwd(a.view(), b.view(), out.slice(0, 2)),
        "mse_fwd",
        "loss",
    );
    err(
        be.mse_bwd(a.view(), b.view(), 1.0, a.slice(0, 6), false),
        "mse_bwd",
        "dp",
    );
    err(
        be.cosine_fwd(a.view(), b.view(), out.slice(0, 1), 3, 3),
        "cosine_fwd",
        "p",
    );
    err(
        be.cosine_bwd(CosineBwd {
            p: a.view(),
            t: b.view(),
            scale: 1.0,
            dp: out.slice(0, 5),
            n,
            f,
            acc: false,
        }),
        "cosine_bwd",
        "dp",
    );
    let w = be.upload(&[0.1; 9]).unwrap();
    let kwp = be.alloc_f32(n * f + n * n).unwrap();
    let dl = be.alloc_f32(n * n).unwrap();
    let dlk = be.alloc_f32(n * f).unwrap();
    let dw8 = be.alloc_f32(8).unwrap();
    let s = InfoNceScratch {
        kw: kwp.slice(0, n * f),
        prob: kwp.slice(n * f, n * n),
        dlogits: dl.view(),
        dlk: dlk.view(),
    };
    err(
        be.infonce_fwd(InfoNceFwd {
            q: a.view(),
            k: b.view(),
            w: w.slice(0, 8),
            loss: out.slice(0, 1),
            scratch: s,
            n,
            f,
        }),
        "infonce_fwd",
        "w",
    );
    // dlogits is read back within the op: it may not share prob's buffer.
    let shared = InfoNceScratch {
        dlogits: kwp.slice(n * f, n * n),
        prob: dl.view(),
        ..s
    };
    err(
        be.infonce_fwd(InfoNceFwd {
            q: a.view(),
            k: b.view(),
            w: w.view(),
            loss: out.slice(0, 1),
            scratch: shared,
            n,
            f,
        }),
        "infonce_fwd",
        "dlogits",
    );
    err(
        be.infonce_bwd(InfoNceBwd {
            q: a.view(),
            k: b.view(),
            w: w.view(),
            scratch: s,
            scale: 1.0,
            dq: out.view(),
            dw: dw8.view(),
            n,
            f,
            acc: false,
        }),
        "infonce_bwd",
        "dw",
    );
}

#[test]
fn loss_ops_reject_bad_shapes() {
    bad_shapes(&mut CpuBackend::new());
    bad_shapes(&mut *gpu());
}
