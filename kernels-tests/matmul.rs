//! matmul and linear: GPU (both kernels) against CPU, and the linear backward against finite
//! differences.
use crate::common::*;
use pcr_gpu::backend::cpu::{linear::matmul, CpuBackend};
use pcr_gpu::backend::gpu::{gemm_k_splits, vec_nn_ok, MatmulKernel, GEMV_MAX_N};
use pcr_gpu::backend::{
    Axes, Backend, Epilogue, LinearBwd, LinearFwd, LinearOps, Matmul, MatmulShape, Ops,
};

fn gpu_vs_cpu(seed: u64, s: MatmulShape, bias: bool, acc: bool, kernel: MatmulKernel) {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let a = to32(&randv(seed, s.m * s.k, 1.0));
    let b = to32(&randv(seed + 1, s.k * s.n, 1.0));
    let bi = to32(&randv(seed + 2, s.n, 1.0));
    let c0 = to32(&randv(seed + 3, s.m * s.n, 1.0));
    let (ac, ag) = up2(&mut c, &mut g, &a);
    let (bc, bg) = up2(&mut c, &mut g, &b);
    let (bic, big) = up2(&mut c, &mut g, &bi);
    let (cc, cg) = if acc {
        init2(&mut c, &mut g, &c0)
    } else {
        out2(&mut c, &mut g, s.m * s.n)
    };
    let bias_c = bias.then(|| bic.view());
    let bias_g = bias.then(|| big.view());
    c.matmul(Matmul {
        a: ac.view(),
        b: bc.view(),
        bias: bias_c,
        c: cc.view(),
        shape: s,
        acc,
        epilogue: Epilogue::None,
    })
    .unwrap();
    let p = Matmul {
        a: ag.view(),
        b: bg.view(),
        bias: bias_g,
        c: cg.view(),
        shape: s,
        acc,
        epilogue: Epilogue::None,
    };
    g.matmul_with(kernel, p).unwrap();
    let want = read(&mut c, cc);
    let got = read(&mut *g, cg);
    assert_close32(
        &format!("matmul {s:?} bias={bias} acc={acc} {kernel:?}"),
        &got,
        &want,
        GPU_TOL,
    );
}

fn shapes() -> Vec<MatmulShape> {
    let mut v = Vec::new();
    // (3, 5, 3001) and (70, 9, 4100) are cut into K-splits.
    for &(m, n, k) in &[
        (5, 70, 33),
        (1, 1, 1),
        (67, 3, 129),
        (130, 65, 17),
        (3, 5, 3001),
        (70, 9, 4100),
    ] {
        for ta in [false, true] {
            for tb in [false, true] {
                v.push(MatmulShape {
                    m,
                    n,
                    k,
                    trans_a: ta,
                    trans_b: tb,
                });
            }
        }
    }
    v
}

/// Every kernel that can run the shape (the vec kernels need 4-aligned dimensions; the test views
/// start at offset 0).
fn kernels_for(s: MatmulShape) -> Vec<MatmulKernel> {
    let mut v = vec![
        MatmulKernel::Reg,
        MatmulKernel::Rows,
        MatmulKernel::Tiled,
        MatmulKernel::Gemm,
    ];
    if s.n.min(s.m) <= GEMV_MAX_N {
        v.push(MatmulKernel::Gemv);
    }
    let mut c = CpuBackend::new();
    let a = c.alloc_f32(s.m * s.k).unwrap().view();
    let b = c.alloc_f32(s.k * s.n).unwrap().view();
    if vec_nn_ok(a, b, s) {
        v.push(MatmulKernel::VecNN);
    }
    v
}

#[test]
fn matmul_odd_shapes_gpu_matches_cpu() {
    let mut all = shapes();
    // 4-aligned odd shapes for the vec kernels, split-K included.
    for &(m, n, k) in &[
        (9, 20, 36),
        (3, 260, 4100),
        (70, 12, 8),
        (12, 20, 36),
        (20, 300, 4200),
    ] {
        for ta in [false, true] {
            for tb in [false, true] {
                all.push(MatmulShape {
                    m,
                    n,
                    k,
                    trans_a: ta,
                    trans_b: tb,
                });
            }
        }
    }
    for (i, s) in all.into_iter().enumerate() {
        for kernel in kernels_for(s) {
            gpu_vs_cpu(10 * i as u64, s, i % 2 == 0, i % 3 == 0, kernel);
        }
    }
}

/// matmul_gemm reads vec4s only where a view and its stride are 4-aligned: views at offsets 0, 1,
/// 3 and 4 (each operand and c), 4-aligned and odd sizes, every transpose, split along k (k >= 2048)
/// and not,
/// against the CPU.
#[test]
fn matmul_gemm_at_any_view_offset() {
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let mut seed = 900;
    for &(m, n, k) in &[(20, 36, 2300), (9, 70, 40), (66, 4, 2100), (1, 8, 260)] {
        for (ta, tb) in [(false, false), (false, true), (true, false), (true, true)] {
            let s = MatmulShape {
                m,
                n,
                k,
                trans_a: ta,
                trans_b: tb,
            };
            for (oa, ob, oc) in [(0, 0, 0), (1, 0, 3), (0, 3, 1), (4, 4, 4)] {
                seed += 10;
                let pad = |off: usize, v: Vec<f32>| [vec![7.0; off], v].concat();
                let a = pad(oa, to32(&randv(seed, m * k, 1.0)));
                let b = pad(ob, to32(&randv(seed + 1, k * n, 1.0)));
                let c0 = pad(oc, to32(&randv(seed + 2, m * n, 1.0)));
                let (ac, ag) = up2(&mut c, &mut g, &a);
                let (bc, bg) = up2(&mut c, &mut g, &b);
                let (cc, cg) = init2(&mut c, &mut g, &c0);
                let p = |a: pcr_gpu::backend::Buf,
                         b: pcr_gpu::backend::Buf,
                         cb: pcr_gpu::backend::Buf| {
                    Matmul {
                        a: a.slice(oa, m * k),
                        b: b.slice(ob, k * n),
                        bias: None,
                        c: cb.slice(oc, m * n),
                        shape: s,
                        acc: seed % 20 == 0,
                        epilogue: Epilogue::None,
                    }
                };
                c.matmul(p(ac, bc, cc)).unwrap();
                g.matmul_with(MatmulKernel::Gemm, p(ag, bg, cg)).unwrap();
                let (want, got) = (read(&mut c, cc), read(&mut *g, cg));
                assert_eq!(&got[..oc], &want[..oc], "{s:?}: before c's view");
                assert_close32(
                    &format!("gemm {s:?} offsets {oa} {ob} {oc}"),
                    &got[oc..],
                    &want[oc..],
                    GPU_TOL,
                );
            }
        }
    }
}

/// The gemm set's split policy: k at least the minimum (never below 256) and fewer tiles than twice the units
/// it aims at; as many splits as keep tiles x splits within that, each at least 128 deep, at most 64.
#[test]
fn gemm_splits_follow_the_policy() {
    // The encoder fc at batch 512: 8 x 1 tiles over k = 39200.
    assert_eq!(gemm_k_splits(8, 39200, 2048), 33);
    // A head at batch 512 (8 tiles, k = 1024): split only under a lower minimum.
    assert_eq!(gemm_k_splits(8, 1024, 2048), 1);
    assert_eq!(gemm_k_splits(8, 1024, 256), 8);
    // The hidden layers' weight gradient at batch 512 (16 x 16 tiles): doubling would pass 264.
    assert_eq!(gemm_k_splits(256, 512, 256), 1);
    assert_eq!(gemm_k_splits(100, 512, 256), 2);
    // Never below k = 256, nor shallower than 128 a split, nor more than 64.
    assert_eq!(gemm_k_splits(1, 255, 0), 1);
    assert_eq!(gemm_k_splits(1, 300, 0), 2);
    assert_eq!(gemm_k_splits(1, 1 << 20, 2048), 64);
}

/// The twin Q heads' layers as `matmul_pair`: each kernel, forward (bias, ReLU), input gradient
/// (ReLU mask, shared input) and weight gradient (acc, row sums beside it), with both twins in one
/// buffer at a fixed stride. The GPU runs a pair as one dispatch with the bits of two `matmul`
/// calls, and the CPU's pair is two calls; a pair whose second reads the first's output, or whose
/// twins are not at one stride, runs as two, in order.
#[test]
fn matmul_pair_is_two_matmuls() {
    use pcr_gpu::backend::Buf;
    let mut g = gpu();
    let (m, n, k) = (9, 20, 36);
    let s = |ta, tb, m, n, k| MatmulShape {
        m,
        n,
        k,
        trans_a: ta,
        trans_b: tb,
    };
    // Buffers holding both twins: inputs at stride (len + 4), outputs at stride (len + 8).
    fn both<B: Ops>(b: &mut B, seed: u64, len: usize, gap: usize) -> (Buf, usize) {
        let v = to32(&randv(seed, 2 * (len + gap), 1.0));
        (b.upload(&v).unwrap(), len + gap)
    }
    type Case = (MatmulShape, Epilogue, bool, bool);
    // (shape, epilogue kind (its view filled in below), bias, acc)
    let cases: [Case; 4] = [
        (s(false, true, m, n, k), Epilogue::Relu, true, false),
        (
            s(false, false, m, n, k),
            Epilogue::ReluMask(dummy()),
            false,
            false,
        ),
        (
            s(true, false, m, n, k),
            Epilogue::RowSums(dummy()),
            false,
            true,
        ),
        (s(false, true, m, n, k), Epilogue::None, true, true),
    ];
    fn dummy() -> pcr_gpu::backend::View {
        let mut c = CpuBackend::new();
        c.alloc_f32(1).unwrap().view()
    }
    fn run<B: Ops>(b: &mut B, case: Case, seed: u64, pair: bool) -> (Vec<f32>, Option<u64>) {
        let (sh, epi, bias, acc) = case;
        let (a, sa) = both(b, seed, sh.m * sh.k, 4);
        let (w, sw) = both(b, seed + 1, sh.k * sh.n, 4);
        let (bi, sbi) = both(b, seed + 2, sh.n, 4);
        let (mask, smask) = both(b, seed + 3, sh.m * sh.n, 0);
        // [c | sums] per twin, in one buffer.
        let (out, so) = both(b, seed + 4, sh.m * sh.n + sh.m, 8);
        let mm = |t: usize| Matmul {
            a: a.slice(t * sa, sh.m * sh.k),
            b: w.slice(t * sw, sh.k * sh.n),
            bias: bias.then(|| bi.slice(t * sbi, sh.n)),
            c: out.slice(t * so, sh.m * sh.n),
            shape: sh,
            acc,
            epilogue: match epi {
                Epilogue::ReluMask(_) => Epilogue::ReluMask(mask.slice(t * smask, sh.m * sh.n)),
                Epilogue::RowSums(_) => Epilogue::RowSums(out.slice(t * so + sh.m * sh.n, sh.m)),
                e => e,
            },
        };
        let d0 = b.dispatches();
        if pair {
            b.matmul_pair([mm(0), mm(1)]).unwrap();
        } else {
            b.matmul(mm(0)).unwrap();
            b.matmul(mm(1)).unwrap();
        }
        let d = b.dispatches().zip(d0).map(|(x, y)| x - y);
        (b.read(out.view()).unwrap(), d)
    }
    for (i, &case) in cases.iter().enumerate() {
        let seed = 700 + 10 * i as u64;
        let (want, _) = run(&mut CpuBackend::new(), case, seed, false);
        let (cpu_pair, _) = run(&mut CpuBackend::new(), case, seed, true);
        assert_eq!(bits(&cpu_pair), bits(&want), "cpu pair {case:?}");
        for kernel in kernels_for(case.0) {
            g.set_matmul(Some(kernel));
            let (apart, d2) = run(&mut *g, case, seed, false);
            let (fused, d1) = run(&mut *g, case, seed, true);
            g.set_matmul(None);
            let what = format!("{kernel:?} {case:?}");
            assert_eq!(
                bits(&fused),
                bits(&apart),
                "{what}: fused against two calls"
            );
            assert_close32(&what, &fused, &want, GPU_TOL);
            // Row sums the kernel does not fuse run as sum_axes, beside each twin's matmul.
            assert!(
                d1 < d2,
                "{what}: {d1:?} dispatches as a pair, {d2:?} as two"
            );
        }
    }
    // The second twin reads the first's output (and writes the first's input buffer): the pair
    // runs in order, as on the CPU.
    fn dependent<B: Ops>(b: &mut B) -> Vec<f32> {
        let sh = MatmulShape {
            m: 4,
            n: 4,
            k: 4,
            trans_a: false,
            trans_b: true,
        };
        let x = b.upload(&to32(&randv(1, 32, 1.0))).unwrap();
        let w = b.upload(&to32(&randv(2, 16, 1.0))).unwrap();
        let y = b.alloc_f32(32).unwrap();
        let first = Matmul {
            a: x.slice(0, 16),
            b: w.view(),
            bias: None,
            c: y.slice(0, 16),
            shape: sh,
            acc: false,
            epilogue: Epilogue::None,
        };
        let second = Matmul {
            a: y.slice(0, 16),
            c: x.slice(16, 16),
            ..first
        };
        b.matmul_pair([first, second]).unwrap();
        b.read(x.view()).unwrap()
    }
    let want = dependent(&mut CpuBackend::new());
    assert_close32("dependent pair", &dependent(&mut *g), &want, GPU_TOL);
}

/// Under GPU tuning the gemm set sends outputs at most 64 wide (or tall) to matmul_gemv, unless the GEMM
/// would split them (the encoder fc's long k) or takes row sums beside them (weight gradients);
/// the direct set never.
#[test]
fn gemm_set_takes_gemv_for_narrow_outputs() {
    use pcr_gpu::backend::gpu::{KernelSet, Tuning};
    let mut g = gpu();
    let kernels = g.kernels();
    g.set_tuning(Some(Tuning::Gpu));
    let buf = g.alloc_f32(1 << 22).unwrap();
    let case = |m, n, k, trans_b, sums: bool| {
        let s = MatmulShape {
            m,
            n,
            k,
            trans_a: false,
            trans_b,
        };
        Matmul {
            a: buf.slice(0, m * k),
            b: buf.slice(0, k * n),
            bias: None,
            c: buf.slice(0, m * n),
            shape: s,
            acc: false,
            epilogue: if sums {
                Epilogue::RowSums(buf.slice(0, m))
            } else {
                Epilogue::None
            },
        }
    };
    let picks = |g: &pcr_gpu::backend::gpu::GpuBackend| {
        [
            // A Q head (n = 1), the actor's output (12), a first layer's input gradient (56).
            g.kernel_for(&case(512, 1, 1024, true, false)),
            g.kernel_for(&case(512, 12, 1024, true, false)),
            g.kernel_for(&case(512, 56, 1024, false, false)),
            // Acting at batch 1: 1 tall, transposed.
            g.kernel_for(&case(1, 1024, 56, true, false)),
            // 65 by 65, the encoder fc's k = 70688 (split), and row sums beside (wide, tall).
            g.kernel_for(&case(65, 65, 1024, true, false)),
            g.kernel_for(&case(8, 50, 70688, true, false)),
            g.kernel_for(&case(8, 50, 64, true, true)),
            g.kernel_for(&case(12, 1024, 64, false, true)),
            // A column of 300,000 rows: 75,000 GEMV workgroups, past the grid's 65,535.
            g.kernel_for(&case(300_000, 1, 8, true, false)),
        ]
    };
    g.set_kernels(KernelSet::Gemm);
    let gemm = picks(&g);
    g.set_kernels(KernelSet::Direct);
    let direct = picks(&g);
    g.set_kernels(kernels);
    g.set_tuning(None);
    use MatmulKernel::{Gemm, Gemv, Tiled};
    assert_eq!(gemm, [Gemv, Gemv, Gemv, Gemv, Gemm, Gemm, Gemm, Gemm, Gemm]);
    assert_eq!(direct, [Tiled; 9]);
}

#[test]
fn vec_kernel_refuses_unaligned_views() {
    let mut g = gpu();
    let a = g.alloc_f32(64).unwrap();
    let b = g.alloc_f32(64).unwrap();
    let c = g.alloc_f32(64).unwrap();
    let s = MatmulShape {
        m: 4,
        n: 4,
        k: 2,
        trans_a: true,
        trans_b: false,
    };
    let e = g.matmul_with(
        MatmulKernel::VecNN,
        Matmul {
            a: a.slice(0, 8),
            b: b.slice(1, 8),
            bias: None,
            c: c.slice(0, 16),
            shape: s,
            acc: false,
            epilogue: Epilogue::None,
        },
    );
    assert!(e.unwrap_err().to_string().contains("4-aligned"));
    // The same shape aligned runs.
    g.matmul_with(
        MatmulKernel::VecNN,
        Matmul {
            a: a.slice(0, 8),
            b: b.slice(4, 8),
            bias: None,
            c: c.slice(0, 16),
            shape: s,
            acc: false,
            epilogue: Epilogue::None,
        },
    )
    .unwrap();
}

/// The layer shapes of the agent at batch 4: encoder fc (forward, weight grad, input grad), the
/// critic's 1024-wide hidden layer, and a Q head's first layer (F + |A| = 56 inputs).
#[test]
fn linear_layer_shapes_gpu_matches_cpu() {
    let n = 4;
    for &(inp, out) in &[(32 * 35 * 35, 50), (1024, 1024), (56, 1024), (1024, 1)] {
        let fwd = MatmulShape {
            m: n,
            n: out,
            k: inp,
            trans_a: false,
            trans_b: true,
        };
        let dx = MatmulShape {
            m: n,
            n: inp,
            k: out,
            trans_a: false,
            trans_b: false,
        };
        let dw = MatmulShape {
            m: out,
            n: inp,
            k: n,
            trans_a: true,
            trans_b: false,
        };
        for kernel in kernels_for(fwd) {
            gpu_vs_cpu(1, fwd, true, false, kernel);
        }
        for kernel in kernels_for(dx) {
            gpu_vs_cpu(2, dx, false, true, kernel);
        }
        for kernel in kernels_for(dw) {
            gpu_vs_cpu(3, dw, false, false, kernel);
        }
    }
}

/// Whole linear forward + backward through the trait on both backends.
#[test]
fn linear_bwd_gpu_matches_cpu() {
    let (n, inp, out) = (7, 45, 19);
    let mut g = gpu();
    let mut c = CpuBackend::new();
    let x = to32(&randv(1, n * inp, 1.0));
    let w = to32(&randv(2, out * inp, 0.5));
    let b = to32(&randv(3, out, 0.5));
    let dy = to32(&randv(4, n * out, 1.0));
    let (xc, xg) = up2(&mut c, &mut g, &x);
    // Weights and bias as ranges of one flat buffer, as the networks keep them.
    let flat: Vec<f32> = [w.clone(), b.clone()].concat();
    let (pc, pg) = up2(&mut c, &mut g, &flat);
    let (dyc, dyg) = up2(&mut c, &mut g, &dy);
    let (yc, yg) = out2(&mut c, &mut g, n * out);
    let (dxc, dxg) = out2(&mut c, &mut g, n * inp);
    let (gc, gg) = out2(&mut c, &mut g, flat.len());
    let wl = out * inp;
    c.linear_fwd(LinearFwd {
        x: xc.view(),
        w: pc.slice(0, wl),
        b: pc.slice(wl, out),
        y: yc.view(),
        n,
        inp,
        out,
        relu: false,
    })
    .unwrap();
    g.linear_fwd(LinearFwd {
        x: xg.view(),
        w: pg.slice(0, wl),
        b: pg.slice(wl, out),
        y: yg.view(),
        n,
        inp,
        out,
        relu: false,
    })
    .unwrap();
    c.linear_bwd(LinearBwd {
        x: xc.view(),
        w: pc.slice(0, wl),
        dy: dyc.view(),
        dx: Some(dxc.view()),
        dw: gc.slice(0, wl),
        db: gc.slice(wl, out),
        n,
        inp,
        out,
        acc: false,
    })
    .unwrap();
    g.linear_bwd(LinearBwd {
        x: xg.view(),
        w: pg.slice(0, wl),
        dy: dyg.view(),
        dx: Some(dxg.view()),
        dw: gg.slice(0, wl),
        db: gg.slice(wl, out),
        n,
        inp,
        out,
        acc: false,
    })
    .unwrap();
    assert_close32("linear y", &read(&mut *g, yg), &read(&mut c, yc), GPU_TOL);
    assert_close32(
        "linear dx",
        &read(&mut *g, dxg),
        &read(&mut c, dxc),
        GPU_TOL,
    );
    assert_close32(
        "linear dw|db",
        &read(&mut *g, gg),
        &read(&mut c, gc),
        GPU_TOL,
    );
}

/// The CPU linear backward (as the trait composes it from matmul and sum_axes) in f64 against
/// central differences of L = sum(dy * y).
#[test]
fn linear_bwd_cpu_matches_finite_differences() {
    let (n, inp, out) = (3, 5, 4);
    let x = randv(1, n * inp, 1.0);
    let w = randv(2, out * inp, 1.0);
    let b = randv(3, out, 1.0);
    let dy = randv(4, n * out, 1.0);
    let fwd = MatmulShape {
        m: n,
        n: out,
        k: inp,
        trans_a: false,
        trans_b: true,
    };
    let loss = |x: &[f64], w: &[f64], b: &[f64]| {
        let mut y = vec![0.0; n * out];
        matmul(x, w, Some(b), &mut y, fwd, false);
        dot(&y, &dy)
    };
    let mut dx = vec![0.0; n * inp];
    matmul(
        &dy,
        &w,
        None,
        &mut dx,
        MatmulShape {
            m: n,
            n: inp,
            k: out,
            trans_a: false,
            trans_b: false,
        },
        false,
    );
    let mut dw = vec![0.0; out * inp];
    matmul(
        &dy,
        &x,
        None,
        &mut dw,
        MatmulShape {
            m: out,
            n: inp,
            k: n,
            trans_a: true,
            trans_b: false,
        },
        false,
    );
    let mut db = vec![0.0; out];
    pcr_gpu::backend::cpu::reduce::sum_axes(
        &dy,
        &mut db,
        Axes {
            outer: n,
            mid: out,
            inner: 1,
        },
        1.0,
        false,
    );
    assert_close("dx", &dx, &fd_grad(&x, 1e-6, |x| loss(x, &w, &b)), FD_TOL);
    assert_close("dw", &dw, &fd_grad(&w, 1e-6, |w| loss(&x, w, &b)), FD_TOL);
    assert_close("db", &db, &fd_grad(&b, 1e-6, |b| loss(&x, &w, b)), FD_TOL);
}

#[test]
fn matmul_rejects_bad_shapes() {
    let mut c = CpuBackend::new();
    let a = c.alloc_f32(6).unwrap();
    let b = c.alloc_f32(6).unwrap();
    let y = c.alloc_f32(4).unwrap();
    let s = MatmulShape {
        m: 2,
        n: 2,
        k: 4,
        trans_a: false,
        trans_b: false,
    };
    let e = c
        .matmul(Matmul {
            a: a.view(),
            b: b.view(),
            bias: None,
            c: y.view(),
            shape: s,
            acc: false,
            epilogue: Epilogue::None,
        })
        .unwrap_err();
    assert!(
        e.to_string().contains("matmul") && e.to_string().contains("expected 8"),
        "{e}"
    );
    let mut g = gpu();
    let a = g.alloc_f32(6).unwrap();
    let b = g.alloc_f32(6).unwrap();
    let y = g.alloc_f32(4).unwrap();
    assert!(g
        .matmul(Matmul {
            a: a.view(),
            b: b.view(),
            bias: None,
            c: y.view(),
            shape: s,
            acc: false,
            epilogue: Epilogue::None,
        })
        .is_err());
    // Output aliasing an input is refused too.
    let s2 = MatmulShape {
        m: 2,
        n: 1,
        k: 3,
        trans_a: false,
        trans_b: false,
    };
    assert!(g
        .matmul(Matmul {
            a: a.slice(0, 6),
            b: a.slice(0, 3),
            bias: None,
            c: a.slice(0, 2),
            shape: s2,
            acc: false,
            epilogue: Epilogue::None,
        })
        .is_err());
}

/// The CPU matmul (and conv, which runs per-sample GEMMs) gives the same bits on 1 and on 3 threads:
/// blocks are cut by shape, never by core count, so a resumed run matches on any machine size.
#[test]
fn cpu_results_do_not_depend_on_the_thread_count() {
    use pcr_gpu::backend::cpu::conv::{conv2d_bwd_w, conv2d_bwd_x, conv2d_fwd};
    use pcr_gpu::backend::Conv2dShape;
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut outs = Vec::new();
            // Deep and small (split over depth), wide (split over columns), tall (over rows), and
            // a b^T with a small a (transposed first); each above the serial threshold.
            for (m, n, k, ta, tb) in [
                (16, 64, 32768, false, true),
                (64, 1024, 512, false, false),
                (1024, 64, 512, true, false),
                (32, 2048, 512, false, true),
            ] {
                let s = MatmulShape {
                    m,
                    n,
                    k,
                    trans_a: ta,
                    trans_b: tb,
                };
                let a = to32(&randv(1, m * k, 1.0));
                let b = to32(&randv(2, k * n, 1.0));
                let mut c = vec![0.0f32; m * n];
                matmul(&a, &b, None, &mut c, s, false);
                outs.push(c);
            }
            let s = Conv2dShape {
                n: 5,
                c_in: 8,
                h: 21,
                w: 21,
                c_out: 16,
                stride: 1,
            };
            let x = to32(&randv(3, s.x_len(), 1.0));
            let w = to32(&randv(4, s.w_len(), 0.5));
            let bias = vec![0.1f32; s.c_out];
            let dy = to32(&randv(5, s.y_len(), 1.0));
            let mut y = vec![0.0f32; s.y_len()];
            conv2d_fwd(&x, &w, &bias, &mut y, s, false);
            let mut dw = vec![0.0f32; s.w_len()];
            conv2d_bwd_w(&x, &dy, &mut dw, s, false);
            let mut dx = vec![0.0f32; s.x_len()];
            conv2d_bwd_x(&w, &dy, &mut dx, s, false);
            outs.extend([y, dw, dx]);
            outs
        })
    };
    let (one, three) = (run(1), run(3));
    for (i, (a, b)) in one.iter().zip(&three).enumerate() {
        let same = a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "case {i}: 1 and 3 threads differ");
    }
}

/// relu(a b + bias) and mask ⊙ (a b), each fused into the matmul and as matmul then `relu_fwd` /
/// `relu_bwd`, on one backend (`mm` runs the matmul): [(fused, separate); 2]. NaN-filled outputs.
fn fused_and_separate<B: Ops>(
    b: &mut B,
    s: MatmulShape,
    seed: u64,
    mm: impl Fn(&mut B, Matmul) -> pcr_gpu::Result<()>,
) -> [(Vec<f32>, Vec<f32>); 2] {
    let up = |b: &mut B, v: &[f32]| b.upload(v).unwrap().view();
    let a = up(b, &to32(&randv(seed, s.m * s.k, 1.0)));
    let w = up(b, &to32(&randv(seed + 1, s.k * s.n, 1.0)));
    let bias = up(b, &to32(&randv(seed + 2, s.n, 1.0)));
    // Exact zeros in the mask too: the gradient stops there.
    let mut mask = to32(&randv(seed + 3, s.m * s.n, 1.0));
    mask.iter_mut().step_by(7).for_each(|x| *x = 0.0);
    let mask = up(b, &mask);
    let out = |b: &mut B| up(b, &vec![f32::NAN; s.m * s.n]);
    let p = |bias, c, epilogue| Matmul {
        a,
        b: w,
        bias,
        c,
        shape: s,
        acc: false,
        epilogue,
    };
    let mut res = Vec::new();
    for (bias, epi) in [
        (Some(bias), Epilogue::Relu),
        (None, Epilogue::ReluMask(mask)),
    ] {
        let (fused, plain, sep) = (out(b), out(b), out(b));
        mm(b, p(bias, fused, epi)).unwrap();
        mm(b, p(bias, plain, Epilogue::None)).unwrap();
        match epi {
            Epilogue::Relu => b.relu_fwd(plain, sep).unwrap(),
            _ => b.relu_bwd(mask, plain, sep, false).unwrap(),
        }
        res.push((b.read(fused).unwrap(), b.read(sep).unwrap()));
    }
    res.try_into().unwrap()
}

/// The fused ReLU and ReLU mask give the separate ops' bits on each backend and with every GPU
/// kernel, and the GPU matches the CPU as any matmul does. K = 3001 would be split without the
/// epilogue (a fused matmul is not), so there the GPU is compared with the CPU only.
#[test]
fn matmul_epilogues_give_the_separate_ops() {
    let mut all = shapes();
    all.push(MatmulShape {
        m: 12,
        n: 20,
        k: 36,
        trans_a: true,
        trans_b: false,
    });
    for (i, s) in all.into_iter().enumerate() {
        let seed = 100 + 10 * i as u64;
        let mut c = CpuBackend::new();
        let want = fused_and_separate(&mut c, s, seed, |c, p| c.matmul(p));
        for (fused, sep) in &want {
            assert_eq!(bits(fused), bits(sep), "cpu {s:?}");
        }
        for kernel in kernels_for(s) {
            let mut g = gpu();
            let got = fused_and_separate(&mut *g, s, seed, |g, p| g.matmul_with(kernel, p));
            for ((fused, sep), (cpu, _)) in got.iter().zip(&want) {
                if s.k < 2048 {
                    assert_eq!(bits(fused), bits(sep), "{kernel:?} {s:?}");
                }
                assert_close32(&format!("epilogue {kernel:?} {s:?}"), fused, cpu, GPU_TOL);
            }
        }
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// An epilogue does not combine with acc, nor a mask with a bias.
#[test]
fn matmul_epilogue_refuses_acc_and_a_masked_bias() {
    let mut c = CpuBackend::new();
    let s = MatmulShape {
        m: 2,
        n: 3,
        k: 4,
        trans_a: false,
        trans_b: false,
    };
    let v = |c: &mut CpuBackend, n| c.alloc_f32(n).unwrap().view();
    let (a, b, bias, out, mask) = (
        v(&mut c, 8),
        v(&mut c, 12),
        v(&mut c, 3),
        v(&mut c, 6),
        v(&mut c, 6),
    );
    let p = Matmul {
        a,
        b,
        bias: None,
        c: out,
        shape: s,
        acc: true,
        epilogue: Epilogue::Relu,
    };
    assert!(c.matmul(p).unwrap_err().to_string().contains("acc"));
    let p = Matmul {
        acc: false,
        bias: Some(bias),
        epilogue: Epilogue::ReluMask(mask),
        ..p
    };
    assert!(c.matmul(p).unwrap_err().to_string().contains("mask"));
    c.matmul(Matmul { bias: None, ..p }).unwrap();
}

/// `RowSums` beside a matmul, with sums in c's buffer (the tiled kernel sums as it stages) and in
/// a buffer of their own, with and without acc, split-K shapes included: the GPU (every kernel)
/// matches the CPU, and the CPU's sums have the bits of `sum_axes`.
#[test]
fn matmul_row_sums_match_sum_axes() {
    fn run<B: Ops>(
        b: &mut B,
        s: MatmulShape,
        seed: u64,
        acc: bool,
        shared: bool,
        mm: impl Fn(&mut B, Matmul) -> pcr_gpu::Result<()>,
    ) -> (Vec<f32>, Vec<f32>) {
        let up = |b: &mut B, v: &[f32]| b.upload(v).unwrap();
        let a = up(b, &to32(&randv(seed, s.m * s.k, 1.0))).view();
        let w = up(b, &to32(&randv(seed + 1, s.k * s.n, 1.0))).view();
        // [c | sums] in one buffer (as a gradient buffer holds dw and db), or two.
        let init = to32(&randv(seed + 2, s.m * s.n + s.m, 1.0));
        let start = |v: &[f32]| {
            if acc {
                v.to_vec()
            } else {
                vec![f32::NAN; v.len()]
            }
        };
        let (c, sums) = if shared {
            let g = up(b, &start(&init));
            (g.slice(0, s.m * s.n), g.slice(s.m * s.n, s.m))
        } else {
            let c = up(b, &start(&init[..s.m * s.n])).view();
            (c, up(b, &start(&init[s.m * s.n..])).view())
        };
        let p = Matmul {
            a,
            b: w,
            bias: None,
            c,
            shape: s,
            acc,
            epilogue: Epilogue::RowSums(sums),
        };
        mm(b, p).unwrap();
        let mut got = b.read(c).unwrap();
        got.extend(b.read(sums).unwrap());
        // The same sums by sum_axes.
        let alone = up(b, &start(&init[s.m * s.n..])).view();
        b.sum_axes(a, alone, p.row_sum_axes(), 1.0, acc).unwrap();
        (got, b.read(alone).unwrap())
    }
    let mut all = shapes();
    all.push(MatmulShape {
        m: 130,
        n: 70,
        k: 300,
        trans_a: true,
        trans_b: false,
    });
    for (i, s) in all.into_iter().enumerate() {
        let (acc, shared) = (i % 2 == 1, i % 3 != 2);
        let seed = 300 + 10 * i as u64;
        let mut c = CpuBackend::new();
        let (want, alone) = run(&mut c, s, seed, acc, shared, |c, p| c.matmul(p));
        let sums = &want[s.m * s.n..];
        assert_eq!(bits(sums), bits(&alone), "cpu {s:?}");
        for kernel in kernels_for(s) {
            let mut g = gpu();
            let (got, _) = run(&mut *g, s, seed, acc, shared, |g, p| {
                g.matmul_with(kernel, p)
            });
            let what = format!("row sums {kernel:?} {s:?} acc={acc} shared={shared}");
            assert_close32(&what, &got, &want, GPU_TOL);
        }
    }
}
