//! relu, tanh, layernorm, concat/split: GPU against CPU (odd and real shapes, NaN-poisoned outputs,
//! acc), every CPU backward against central finite differences in f64, and bad shapes.
use crate::common::*;
use pcr_gpu::backend::cpu::{nn as k, CpuBackend};
use pcr_gpu::backend::gpu::GpuBackend;
use pcr_gpu::backend::{Backend, Cols, LayerNormBwd, LayerNormFwd, NnOps, View};
use pcr_gpu::Result;

#[derive(Clone, Copy, Debug)]
enum Act {
    Relu,
    Tanh,
}

fn act_fwd<B: NnOps>(b: &mut B, a: Act, x: View, y: View) -> Result<()> {
    match a {
        Act::Relu => b.relu_fwd(x, y),
        Act::Tanh => b.tanh_fwd(x, y),
    }
}

fn act_bwd<B: NnOps>(b: &mut B, a: Act, y: View, dy: View, dx: View, acc: bool) -> Result<()> {
    match a {
        Act::Relu => b.relu_bwd(y, dy, dx, acc),
        Act::Tanh => b.tanh_bwd(y, dy, dx, acc),
    }
}

fn act_gpu_vs_cpu(a: Act, seed: u64, x: &[f32]) {
    let len = x.len();
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let dy = to32(&randv(seed, len, 1.0));
    let (xc, xg) = up2(&mut c, &mut g, x);
    let (dyc, dyg) = up2(&mut c, &mut g, &dy);
    let (yc, yg) = out2(&mut c, &mut g, len);
    act_fwd(&mut c, a, xc.view(), yc.view()).unwrap();
    act_fwd(&mut *g, a, xg.view(), yg.view()).unwrap();
    let want = read(&mut c, yc);
    assert_close32(
        &format!("{a:?} fwd len {len}"),
        &read(&mut *g, yg),
        &want,
        GPU_TOL,
    );
    for acc in [false, true] {
        let (dxc, dxg) = if acc {
            init2(&mut c, &mut g, &to32(&randv(seed + 1, len, 1.0)))
        } else {
            out2(&mut c, &mut g, len)
        };
        act_bwd(&mut c, a, yc.view(), dyc.view(), dxc.view(), acc).unwrap();
        act_bwd(&mut *g, a, yg.view(), dyg.view(), dxg.view(), acc).unwrap();
        assert_close32(
            &format!("{a:?} bwd len {len} acc={acc}"),
            &read(&mut *g, dxg),
            &read(&mut c, dxc),
            GPU_TOL,
        );
    }
}

/// Odd lengths, and the agent's at batch 4: the F = 50 feature and the 1024-wide hidden layers.
#[test]
fn relu_tanh_gpu_matches_cpu() {
    for a in [Act::Relu, Act::Tanh] {
        for (i, &len) in [1000, 1, 257, 4 * 50, 4 * 1024].iter().enumerate() {
            act_gpu_vs_cpu(a, 10 * i as u64, &to32(&randv(i as u64, len, 3.0)));
        }
    }
}

/// tanh far into saturation (no inf / inf) and near zero (no lost digits).
#[test]
fn tanh_extreme_inputs_gpu_matches_cpu() {
    let x = [
        -100.0, -50.0, -20.0, -9.0, -0.5, -0.1, -1e-3, -1e-6, 0.0, 1e-6, 1e-3, 0.2499, 0.25, 0.5,
        9.0, 20.0, 50.0, 100.0,
    ];
    act_gpu_vs_cpu(Act::Tanh, 5, &x);
    let mut g = gpu();
    let xg = g.upload(&x).unwrap();
    let yg = g.alloc_f32(x.len()).unwrap();
    g.tanh_fwd(xg.view(), yg.view()).unwrap();
    // Element-wise relative error too: small outputs must be accurate, not just small. The bound
    // leaves room for a few ulps of the driver's exp (Vulkan allows 3 + 2|x|); cancellation in
    // 1 - exp(-2x) would exceed it a thousandfold at 1e-6.
    for (&xi, &yi) in x.iter().zip(&read(&mut *g, yg)) {
        let want = (xi as f64).tanh();
        assert!(
            (yi as f64 - want).abs() <= 1e-5 * want.abs().max(1e-30),
            "tanh({xi}) = {yi}, want {want}"
        );
    }
}

/// Inputs at least `gap` from zero, clear of relu's kink.
fn away_from_zero(v: Vec<f64>, gap: f64) -> Vec<f64> {
    v.into_iter().map(|x| x + gap * x.signum()).collect()
}

#[test]
fn relu_tanh_bwd_cpu_matches_finite_differences() {
    let len = 23;
    let x = away_from_zero(randv(1, len, 2.0), 0.1);
    let dy = randv(2, len, 1.0);
    type Fwd = fn(&[f64], &mut [f64]);
    type Bwd = fn(&[f64], &[f64], &mut [f64], bool);
    let ops: [(&str, Fwd, Bwd); 2] = [
        ("relu", k::relu_fwd, k::relu_bwd),
        ("tanh", k::tanh_fwd, k::tanh_bwd),
    ];
    for (name, fwd, bwd) in ops {
        let loss = |x: &[f64]| {
            let mut y = vec![0.0; len];
            fwd(x, &mut y);
            dot(&y, &dy)
        };
        let mut y = vec![0.0; len];
        fwd(&x, &mut y);
        let mut dx = vec![0.0; len];
        bwd(&y, &dy, &mut dx, false);
        assert_close(name, &dx, &fd_grad(&x, 1e-6, loss), FD_TOL);
        // acc adds to what is there.
        let mut dx2 = vec![1.0; len];
        bwd(&y, &dy, &mut dx2, true);
        let want: Vec<f64> = dx.iter().map(|d| d + 1.0).collect();
        assert_close(&format!("{name} acc"), &dx2, &want, 1e-15);
    }
}

/// Two poisoned outputs of `len` on each backend: ranges of one buffer (after a 3-element gap), or
/// each in its own.
fn pair2(c: &mut CpuBackend, g: &mut GpuBackend, len: usize, shared: bool) -> [(View, View); 2] {
    if shared {
        let (bc, bg) = out2(c, g, 3 + 2 * len);
        [
            (bc.slice(3, len), bg.slice(3, len)),
            (bc.slice(3 + len, len), bg.slice(3 + len, len)),
        ]
    } else {
        let (ac, ag) = out2(c, g, len);
        let (bc, bg) = out2(c, g, len);
        [(ac.view(), ag.view()), (bc.view(), bg.view())]
    }
}

/// mean and rstd as ranges of one buffer, or each its own; dgain and dbias likewise.
fn layernorm_case(seed: u64, n: usize, f: usize, shared: bool, acc: bool) {
    let what = format!("layernorm n={n} f={f} shared={shared} acc={acc}");
    let mut g = gpu();
    let mut c = CpuBackend::new();
    // Rows with a mean away from zero, gains around 1 (their init).
    let x: Vec<f32> = to32(&randv(seed, n * f, 2.0))
        .iter()
        .map(|v| v + 0.7)
        .collect();
    let gain: Vec<f32> = to32(&randv(seed + 1, f, 0.5))
        .iter()
        .map(|v| v + 1.0)
        .collect();
    let bias = to32(&randv(seed + 2, f, 0.5));
    let dy = to32(&randv(seed + 3, n * f, 1.0));
    let (xc, xg) = up2(&mut c, &mut g, &x);
    let (gc, gg) = up2(&mut c, &mut g, &gain);
    let (bc, bg) = up2(&mut c, &mut g, &bias);
    let (dyc, dyg) = up2(&mut c, &mut g, &dy);
    let (yc, yg) = out2(&mut c, &mut g, n * f);
    let [(mc, mg), (rc, rg)] = pair2(&mut c, &mut g, n, shared);
    c.layernorm_fwd(LayerNormFwd {
        x: xc.view(),
        gain: gc.view(),
        bias: bc.view(),
        y: yc.view(),
        mean: mc,
        rstd: rc,
        n,
        f,
    })
    .unwrap();
    g.layernorm_fwd(LayerNormFwd {
        x: xg.view(),
        gain: gg.view(),
        bias: bg.view(),
        y: yg.view(),
        mean: mg,
        rstd: rg,
        n,
        f,
    })
    .unwrap();
    for (name, vc, vg) in [
        ("y", yc.view(), yg.view()),
        ("mean", mc, mg),
        ("rstd", rc, rg),
    ] {
        assert_close32(
            &format!("{what} {name}"),
            &read(&mut *g, vg),
            &read(&mut c, vc),
            GPU_TOL,
        );
    }
    let [(dgc, dgg), (dbc, dbg)] = pair2(&mut c, &mut g, f, shared);
    let (dxc, dxg) = out2(&mut c, &mut g, n * f);
    if acc {
        let v = to32(&randv(seed + 4, n * f, 1.0));
        c.write(dxc.view(), &v).unwrap();
        g.write(dxg.view(), &v).unwrap();
        for (i, (vc, vg)) in [(dgc, dgg), (dbc, dbg)].into_iter().enumerate() {
            let v = to32(&randv(seed + 5 + i as u64, f, 1.0));
            c.write(vc, &v).unwrap();
            g.write(vg, &v).unwrap();
        }
    }
    c.layernorm_bwd(LayerNormBwd {
        x: xc.view(),
        gain: gc.view(),
        mean: mc,
        rstd: rc,
        dy: dyc.view(),
        dx: dxc.view(),
        dgain: dgc,
        dbias: dbc,
        n,
        f,
        acc,
    })
    .unwrap();
    g.layernorm_bwd(LayerNormBwd {
        x: xg.view(),
        gain: gg.view(),
        mean: mg,
        rstd: rg,
        dy: dyg.view(),
        dx: dxg.view(),
        dgain: dgg,
        dbias: dbg,
        n,
        f,
        acc,
    })
    .unwrap();
    for (name, vc, vg) in [
        ("dx", dxc.view(), dxg.view()),
        ("dgain", dgc, dgg),
        ("dbias", dbc, dbg),
    ] {
        assert_close32(
            &format!("{what} {name}"),
            &read(&mut *g, vg),
            &read(&mut c, vc),
            GPU_TOL,
        );
    }
}

/// Odd shapes (f past one workgroup, n past one workgroup for the parameter-gradient tree) and the
/// agent's LayerNorm(50) at batches 2, 4, 8.
#[test]
fn layernorm_gpu_matches_cpu() {
    let shapes = [(7, 300), (300, 5), (1, 1), (2, 50), (4, 50), (8, 50)];
    for (i, &(n, f)) in shapes.iter().enumerate() {
        for (shared, acc) in [(false, false), (true, false), (true, true), (false, true)] {
            layernorm_case(100 * i as u64, n, f, shared, acc);
        }
    }
}

#[test]
fn layernorm_bwd_cpu_matches_finite_differences() {
    let (n, f) = (3, 7);
    let x: Vec<f64> = randv(1, n * f, 2.0).iter().map(|v| v + 0.3).collect();
    let gain: Vec<f64> = randv(2, f, 0.5).iter().map(|v| v + 1.0).collect();
    let bias = randv(3, f, 0.5);
    let dy = randv(4, n * f, 1.0);
    let fwd = |x: &[f64], g: &[f64], b: &[f64]| {
        let (mut y, mut m, mut r) = (vec![0.0; n * f], vec![0.0; n], vec![0.0; n]);
        k::layernorm_fwd(LayerNormFwd {
            x,
            gain: g,
            bias: b,
            y: &mut y,
            mean: &mut m,
            rstd: &mut r,
            n,
            f,
        });
        (y, m, r)
    };
    let loss = |x: &[f64], g: &[f64], b: &[f64]| dot(&fwd(x, g, b).0, &dy);
    let (_, m, r) = fwd(&x, &gain, &bias);
    let (mut dx, mut dg, mut db) = (vec![0.0; n * f], vec![0.0; f], vec![0.0; f]);
    k::layernorm_bwd(LayerNormBwd {
        x: &x,
        gain: &gain,
        mean: &m,
        rstd: &r,
        dy: &dy,
        dx: &mut dx,
        dgain: &mut dg,
        dbias: &mut db,
        n,
        f,
        acc: false,
    });
    let h = 1e-6;
    assert_close(
        "dx",
        &dx,
        &fd_grad(&x, h, |x| loss(x, &gain, &bias)),
        FD_TOL,
    );
    assert_close(
        "dgain",
        &dg,
        &fd_grad(&gain, h, |g| loss(&x, g, &bias)),
        FD_TOL,
    );
    assert_close(
        "dbias",
        &db,
        &fd_grad(&bias, h, |b| loss(&x, &gain, b)),
        FD_TOL,
    );
    // acc adds the parameter gradients to what is there; dx is overwritten.
    let (mut dx2, mut dg2, mut db2) = (vec![1.0; n * f], vec![1.0; f], vec![1.0; f]);
    k::layernorm_bwd(LayerNormBwd {
        x: &x,
        gain: &gain,
        mean: &m,
        rstd: &r,
        dy: &dy,
        dx: &mut dx2,
        dgain: &mut dg2,
        dbias: &mut db2,
        n,
        f,
        acc: true,
    });
    for (name, got, want) in [("dx", dx2, dx), ("dgain", dg2, dg), ("dbias", db2, db)] {
        let add = if name == "dx" { 0.0 } else { 1.0 };
        let want: Vec<f64> = want.iter().map(|v| v + add).collect();
        assert_close(&format!("{name} acc"), &got, &want, 1e-15);
    }
}

fn concat_split_case(seed: u64, n: usize, fa: usize, fb: usize) {
    let what = format!("concat n={n} fa={fa} fb={fb}");
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let w = fa + fb;
    let a = to32(&randv(seed, n * fa, 1.0));
    let b = to32(&randv(seed + 1, n * fb, 1.0));
    let (ac, ag) = up2(&mut c, &mut g, &a);
    let (bc, bg) = up2(&mut c, &mut g, &b);
    let (oc, og) = out2(&mut c, &mut g, 2 + n * w);
    let (oc, og) = (oc.slice(2, n * w), og.slice(2, n * w));
    c.concat(ac.view(), bc.view(), oc, Cols { n, fa, fb })
        .unwrap();
    g.concat(ag.view(), bg.view(), og, Cols { n, fa, fb })
        .unwrap();
    let want = read(&mut c, oc);
    assert_close32(&what, &read(&mut *g, og), &want, GPU_TOL);
    let exact: Vec<f32> = (0..n)
        .flat_map(|i| [&a[i * fa..(i + 1) * fa], &b[i * fb..(i + 1) * fb]].concat())
        .collect();
    assert_eq!(want, exact, "{what}: CPU concat");

    let src = to32(&randv(seed + 2, n * w, 1.0));
    let (sc, sg) = up2(&mut c, &mut g, &src);
    // (a, b wanted, both in one buffer, acc)
    for (wa, wb, one_buf, acc) in [
        (true, true, false, false),
        (true, true, true, false),
        (true, true, true, true),
        (true, false, false, true),
        (false, true, false, false),
    ] {
        let what = format!("split n={n} fa={fa} fb={fb} a={wa} b={wb} one_buf={one_buf} acc={acc}");
        let init = to32(&randv(seed + 3, 1 + n * w, 1.0));
        let (dc, dg) = if acc {
            init2(&mut c, &mut g, &init)
        } else {
            out2(&mut c, &mut g, 1 + n * w)
        };
        // da and db after a 1-element gap, in that buffer or each in its own.
        let (dac, dag) = (dc.slice(1, n * fa), dg.slice(1, n * fa));
        let (dbc, dbg) = if one_buf {
            (dc.slice(1 + n * fa, n * fb), dg.slice(1 + n * fa, n * fb))
        } else if acc {
            let (x, y) = init2(&mut c, &mut g, &init[..n * fb]);
            (x.view(), y.view())
        } else {
            let (x, y) = out2(&mut c, &mut g, n * fb);
            (x.view(), y.view())
        };
        let pick = |on: bool, v: View| on.then_some(v);
        c.split(
            sc.view(),
            pick(wa, dac),
            pick(wb, dbc),
            Cols { n, fa, fb },
            acc,
        )
        .unwrap();
        g.split(
            sg.view(),
            pick(wa, dag),
            pick(wb, dbg),
            Cols { n, fa, fb },
            acc,
        )
        .unwrap();
        for (on, name, vc, vg) in [(wa, "da", dac, dag), (wb, "db", dbc, dbg)] {
            let (got, want) = (read(&mut *g, vg), read(&mut c, vc));
            if on {
                assert_close32(&format!("{what} {name}"), &got, &want, GPU_TOL);
            } else {
                // Skipped outputs stay as they were (NaN poison or the initial values) on both.
                assert!(
                    got.iter()
                        .zip(&want)
                        .all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan())),
                    "{what}: {name} was written"
                );
            }
        }
    }
}

/// Odd shapes and the Q head's input (z: F = 50, action: |A| = 6 or 1) at batches 2, 4.
#[test]
fn concat_split_gpu_matches_cpu() {
    for (i, &(n, fa, fb)) in [(7, 300, 37), (3, 1, 257), (4, 50, 6), (2, 50, 1)]
        .iter()
        .enumerate()
    {
        concat_split_case(10 * i as u64, n, fa, fb);
    }
}

/// split is concat's adjoint: its outputs are the gradient of L = sum(dy * concat(a, b)).
#[test]
fn split_cpu_matches_finite_differences_of_concat() {
    let (n, fa, fb) = (3, 4, 5);
    let a = randv(1, n * fa, 1.0);
    let b = randv(2, n * fb, 1.0);
    let dy = randv(3, n * (fa + fb), 1.0);
    let loss = |a: &[f64], b: &[f64]| {
        let mut out = vec![0.0; n * (fa + fb)];
        k::concat(a, b, &mut out, Cols { n, fa, fb });
        dot(&out, &dy)
    };
    let (mut da, mut db) = (vec![0.0; n * fa], vec![0.0; n * fb]);
    k::split(&dy, Some(&mut da), Some(&mut db), Cols { n, fa, fb }, false);
    assert_close("da", &da, &fd_grad(&a, 1e-6, |a| loss(a, &b)), FD_TOL);
    assert_close("db", &db, &fd_grad(&b, 1e-6, |b| loss(&a, b)), FD_TOL);
}

fn bad_shapes<B: Backend + NnOps>(be: &mut B) {
    let x = be.upload(&[1.0; 12]).unwrap();
    let y = be.alloc_f32(12).unwrap();
    let small = be.alloc_f32(5).unwrap();
    let stats = be.alloc_f32(8).unwrap();
    let err = |r: Result<()>, op: &str, name: &str| {
        let e = r.expect_err("a bad shape must be an error").to_string();
        assert!(e.contains(op) && e.contains(name), "{e}");
    };
    err(be.relu_fwd(x.view(), small.view()), "relu_fwd", "x");
    err(
        be.tanh_bwd(y.view(), small.view(), x.slice(0, 12), false),
        "tanh_bwd",
        "dy",
    );
    // Output in the input's buffer.
    err(be.relu_fwd(x.slice(0, 6), x.slice(6, 6)), "relu_fwd", "x");
    err(
        be.layernorm_fwd(LayerNormFwd {
            x: x.view(),
            gain: small.view(),
            bias: small.view(),
            y: y.view(),
            mean: stats.slice(0, 3),
            rstd: stats.slice(3, 3),
            n: 3,
            f: 4,
        }),
        "layernorm_fwd",
        "gain",
    );
    // Overlapping outputs.
    let g4 = be.upload(&[1.0; 4]).unwrap();
    err(
        be.layernorm_fwd(LayerNormFwd {
            x: x.view(),
            gain: g4.view(),
            bias: g4.view(),
            y: y.view(),
            mean: stats.slice(0, 3),
            rstd: stats.slice(2, 3),
            n: 3,
            f: 4,
        }),
        "layernorm_fwd",
        "overlap",
    );
    err(
        be.layernorm_bwd(LayerNormBwd {
            x: x.view(),
            gain: g4.view(),
            mean: stats.slice(0, 3),
            rstd: stats.slice(3, 3),
            dy: x.view(),
            dx: y.view(),
            dgain: small.slice(0, 4),
            dbias: small.slice(0, 1),
            n: 3,
            f: 4,
            acc: false,
        }),
        "layernorm_bwd",
        "dbias",
    );
    err(
        be.concat(
            x.slice(0, 6),
            x.slice(6, 6),
            small.view(),
            Cols { n: 3, fa: 2, fb: 2 },
        ),
        "concat",
        "out",
    );
    err(
        be.split(
            x.view(),
            Some(small.view()),
            None,
            Cols { n: 3, fa: 2, fb: 2 },
            false,
        ),
        "split",
        "a",
    );
}

#[test]
fn nn_ops_reject_bad_shapes() {
    bad_shapes(&mut CpuBackend::new());
    bad_shapes(&mut *gpu());
}

#[test]
fn gather_rows_gpu_cpu_exact() {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let (rows, d) = (7, 5);
    let src = to32(&randv(41, rows * d, 1.0));
    let idx: Vec<u32> = vec![6, 0, 3, 3, 1];
    let (sc, sg) = up2(&mut c, &mut g, &src);
    let ic = c.upload_u32(&idx).unwrap();
    let ig = g.upload_u32(&idx).unwrap();
    let (oc, og) = out2(&mut c, &mut g, 1 + idx.len() * d);
    let (oc, og) = (oc.slice(1, idx.len() * d), og.slice(1, idx.len() * d));
    c.gather_rows(sc.view(), ic.view(), oc, d).unwrap();
    g.gather_rows(sg.view(), ig.view(), og, d).unwrap();
    let want: Vec<f32> = idx
        .iter()
        .flat_map(|&r| src[r as usize * d..][..d].to_vec())
        .collect();
    assert_eq!(read(&mut c, oc), want, "CPU gather_rows");
    assert_eq!(read(&mut *g, og), want, "GPU gather_rows");
    // An index past the rows is an error on the CPU; a length mismatch on both.
    let bad = c.upload_u32(&[7]).unwrap();
    let o1 = c.alloc_f32(d).unwrap();
    assert!(c.gather_rows(sc.view(), bad.view(), o1.view(), d).is_err());
    assert!(g
        .gather_rows(sg.view(), ig.view(), og.slice(0, d), d)
        .is_err());
}

/// copy and add: `dst = src` and `dst += src` on both backends, exactly; a length mismatch is an
/// error.
#[test]
fn copy_and_add_on_both_backends() {
    fn run<B: Backend + NnOps>(b: &mut B) -> (Vec<f32>, Vec<f32>) {
        let src = b.upload(&[1.5, -2.0, 0.25, 8.0, 3.0]).unwrap().view();
        let dst = b.upload(&[10.0, 20.0, 30.0, 40.0, 50.0]).unwrap().view();
        b.add(src.slice(0, 4), dst.slice(1, 4)).unwrap();
        let added = b.read(dst).unwrap();
        b.copy(src.slice(1, 3), dst.slice(0, 3)).unwrap();
        let copied = b.read(dst).unwrap();
        assert!(b.copy(src, dst.slice(0, 4)).is_err());
        (added, copied)
    }
    let want = (
        vec![10.0, 21.5, 28.0, 40.25, 58.0],
        vec![-2.0, 0.25, 8.0, 40.25, 58.0],
    );
    assert_eq!(run(&mut CpuBackend::new()), want);
    assert_eq!(run(&mut *gpu()), want);
}
