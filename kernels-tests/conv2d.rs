//! conv2d: GPU against CPU (forward, dx, dw, db) at odd shapes and the encoder's layer shapes, the
//! CPU backward against finite differences, and shape errors.
use crate::common::*;
use pcr_gpu::backend::cpu::conv::{conv2d_bwd_b, conv2d_bwd_w, conv2d_bwd_x, conv2d_fwd};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::{Backend, Conv2dBwd, Conv2dFwd, Conv2dOps, Conv2dShape};

fn shape(n: usize, c_in: usize, c_out: usize, h: usize, w: usize, stride: usize) -> Conv2dShape {
    Conv2dShape {
        n,
        c_in,
        h,
        w,
        c_out,
        stride,
    }
}

/// Forward and backward on both backends from the same random inputs. The gradients are ranges of
/// one flat buffer `[dx | dw | db]` (as a network's gradient buffer holds them), NaN-poisoned, or
/// holding random start values when `acc`.
fn gpu_vs_cpu(seed: u64, s: Conv2dShape, acc: bool, with_dx: bool) {
    gpu_vs_cpu_split(seed, s, acc, with_dx, None)
}

/// As `gpu_vs_cpu`, with conv2d_dw's batch cut into `splits` slabs.
fn gpu_vs_cpu_split(seed: u64, s: Conv2dShape, acc: bool, with_dx: bool, splits: Option<usize>) {
    let mut g = gpu();
    g.set_dw_splits(splits);
    let mut c = CpuBackend::new();
    let what = format!("{s:?} acc={acc} dx={with_dx} dw splits {splits:?}");
    let x = to32(&randv(seed, s.x_len(), 1.0));
    let w = to32(&randv(seed + 1, s.w_len(), 0.5));
    let b = to32(&randv(seed + 2, s.c_out, 0.5));
    let dy = to32(&randv(seed + 3, s.y_len(), 1.0));
    let (xc, xg) = up2(&mut c, &mut g, &x);
    let (wc, wg) = up2(&mut c, &mut g, &w);
    let (bc, bg) = up2(&mut c, &mut g, &b);
    let (dyc, dyg) = up2(&mut c, &mut g, &dy);
    let (yc, yg) = out2(&mut c, &mut g, s.y_len());
    // Plain, then with the fused ReLU: GPU against CPU each time.
    let mut outs = Vec::new();
    for relu in [false, true] {
        c.conv2d_fwd(Conv2dFwd {
            x: xc.view(),
            w: wc.view(),
            b: bc.view(),
            y: yc.view(),
            shape: s,
            relu,
        })
        .unwrap();
        g.conv2d_fwd(Conv2dFwd {
            x: xg.view(),
            w: wg.view(),
            b: bg.view(),
            y: yg.view(),
            shape: s,
            relu,
        })
        .unwrap();
        let want = read(&mut c, yc);
        let name = format!("conv2d y relu={relu} {what}");
        assert_close32(&name, &read(&mut *g, yg), &want, GPU_TOL);
        outs.push(want);
    }
    let (plain, fused) = (&outs[0], &outs[1]);
    // On the CPU the fused ReLU is exactly relu_fwd of the plain output.
    let mut want = vec![0.0f32; plain.len()];
    pcr_gpu::backend::cpu::nn::relu_fwd(plain, &mut want);
    assert!(
        fused
            .iter()
            .zip(&want)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "conv2d relu(y) {what}: the fused ReLU differs from relu_fwd"
    );
    assert!(
        fused.len() < 16 || (fused.contains(&0.0) && fused.iter().any(|v| *v > 0.0)),
        "{what}: the ReLU should clip some outputs and keep others"
    );

    let xl = if with_dx { s.x_len() } else { 0 };
    let total = xl + s.w_len() + s.c_out;
    let (gc, gg) = if acc {
        init2(&mut c, &mut g, &to32(&randv(seed + 4, total, 1.0)))
    } else {
        out2(&mut c, &mut g, total)
    };
    let dx = |v: pcr_gpu::backend::Buf| with_dx.then(|| v.slice(0, xl));
    c.conv2d_bwd(Conv2dBwd {
        x: xc.view(),
        w: wc.view(),
        dy: dyc.view(),
        dx: dx(gc),
        dw: gc.slice(xl, s.w_len()),
        db: gc.slice(xl + s.w_len(), s.c_out),
        shape: s,
        acc,
        mask: None,
    })
    .unwrap();
    g.conv2d_bwd(Conv2dBwd {
        x: xg.view(),
        w: wg.view(),
        dy: dyg.view(),
        dx: dx(gg),
        dw: gg.slice(xl, s.w_len()),
        db: gg.slice(xl + s.w_len(), s.c_out),
        shape: s,
        acc,
        mask: None,
    })
    .unwrap();
    let got = read(&mut *g, gg);
    g.set_dw_splits(None);
    let want = read(&mut c, gc);
    let parts = [
        ("dx", 0, xl),
        ("dw", xl, s.w_len()),
        ("db", xl + s.w_len(), s.c_out),
    ];
    for (name, off, len) in parts {
        if len > 0 {
            assert_close32(
                &format!("conv2d {name} {what}"),
                &got[off..off + len],
                &want[off..off + len],
                GPU_TOL,
            );
        }
    }
}

#[test]
fn conv2d_odd_shapes_gpu_matches_cpu() {
    let shapes = [
        shape(3, 5, 7, 13, 13, 1),
        shape(3, 5, 7, 13, 13, 2),
        shape(2, 3, 9, 11, 8, 1),
        shape(2, 3, 9, 10, 15, 2),
        shape(1, 1, 1, 3, 3, 1),
        shape(2, 1, 5, 4, 3, 2),
        // More pixels than one workgroup's tile, and a channel count past one tile.
        shape(2, 10, 13, 17, 12, 1),
        // Past the GPU-tuned kernels' 32-channel tiles, on both sides, and an odd input count
        // (their staging takes 2 input channels a step).
        shape(2, 35, 40, 9, 10, 1),
        shape(2, 33, 37, 11, 9, 2),
    ];
    for (i, &s) in shapes.iter().enumerate() {
        let seed = 10 * i as u64;
        gpu_vs_cpu(seed, s, false, true);
        gpu_vs_cpu(seed + 5, s, true, true);
        gpu_vs_cpu(seed + 7, s, i % 2 == 0, false);
    }
}

/// conv2d_dw with its batch cut into slabs (as on a GPU at large batch): even and uneven splits,
/// one sample per split, and the accumulate path.
#[test]
fn conv2d_dw_batch_splits_gpu_matches_cpu() {
    let cases = [
        (shape(6, 5, 7, 13, 13, 1), 3, false),
        (shape(7, 3, 9, 10, 15, 2), 3, true),
        (shape(3, 10, 13, 17, 12, 1), 3, true),
        (shape(5, 9, 32, 21, 21, 2), 2, false),
    ];
    for (i, &(s, splits, acc)) in cases.iter().enumerate() {
        gpu_vs_cpu_split(300 + i as u64, s, acc, false, Some(splits));
    }
}

/// The encoder's four layers at batch 2 for an 84 x 84 input: 9 -> 32 stride 2, then three
/// 32 -> 32 stride 1 (84 -> 41 -> 39 -> 37 -> 35).
#[test]
fn conv2d_encoder_shapes_gpu_matches_cpu() {
    let layers = [
        shape(2, 9, 32, 84, 84, 2),
        shape(2, 32, 32, 41, 41, 1),
        shape(2, 32, 32, 39, 39, 1),
        shape(2, 32, 32, 37, 37, 1),
    ];
    for (i, &s) in layers.iter().enumerate() {
        // The first layer never needs dx in the agent; the others take the acc path once.
        gpu_vs_cpu(100 + i as u64, s, i == 2, i > 0);
    }
}

/// The CPU backward in f64 against central differences of L = sum(dy * conv(x, w, b)).
#[test]
fn conv2d_bwd_cpu_matches_finite_differences() {
    for (i, s) in [shape(2, 2, 3, 7, 6, 1), shape(2, 2, 3, 7, 8, 2)]
        .into_iter()
        .enumerate()
    {
        let seed = 50 + 10 * i as u64;
        let x = randv(seed, s.x_len(), 1.0);
        let w = randv(seed + 1, s.w_len(), 1.0);
        let b = randv(seed + 2, s.c_out, 1.0);
        let dy = randv(seed + 3, s.y_len(), 1.0);
        let loss = |x: &[f64], w: &[f64], b: &[f64]| {
            let mut y = vec![0.0; s.y_len()];
            conv2d_fwd(x, w, b, &mut y, s, false);
            dot(&y, &dy)
        };
        let mut dx = vec![0.0; s.x_len()];
        let mut dw = vec![0.0; s.w_len()];
        let mut db = vec![0.0; s.c_out];
        conv2d_bwd_x(&w, &dy, &mut dx, s, false);
        conv2d_bwd_w(&x, &dy, &mut dw, s, false);
        conv2d_bwd_b(&dy, &mut db, s, false);
        let h = 1e-6;
        let what = format!("{s:?}");
        let fdx = fd_grad(&x, h, |x| loss(x, &w, &b));
        assert_close(&format!("dx {what}"), &dx, &fdx, FD_TOL);
        let fdw = fd_grad(&w, h, |w| loss(&x, w, &b));
        assert_close(&format!("dw {what}"), &dw, &fdw, FD_TOL);
        let fdb = fd_grad(&b, h, |b| loss(&x, &w, b));
        assert_close(&format!("db {what}"), &db, &fdb, FD_TOL);

        // acc adds to what is there.
        let start: Vec<f64> = randv(seed + 4, s.w_len(), 1.0);
        let mut dw2 = start.clone();
        conv2d_bwd_w(&x, &dy, &mut dw2, s, true);
        let want: Vec<f64> = start.iter().zip(&dw).map(|(a, b)| a + b).collect();
        assert_close(&format!("dw acc {what}"), &dw2, &want, 1e-12);
        let start: Vec<f64> = randv(seed + 5, s.x_len(), 1.0);
        let mut dx2 = start.clone();
        conv2d_bwd_x(&w, &dy, &mut dx2, s, true);
        let want: Vec<f64> = start.iter().zip(&dx).map(|(a, b)| a + b).collect();
        assert_close(&format!("dx acc {what}"), &dx2, &want, 1e-12);
    }
}

/// The forward in f64 against a direct 7-deep loop, so the im2col layout is checked on its own.
#[test]
fn conv2d_fwd_cpu_matches_direct_loop() {
    for s in [shape(2, 3, 4, 9, 7, 1), shape(2, 3, 4, 9, 10, 2)] {
        let x = randv(1, s.x_len(), 1.0);
        let w = randv(2, s.w_len(), 1.0);
        let b = randv(3, s.c_out, 1.0);
        let mut y = vec![0.0; s.y_len()];
        conv2d_fwd(&x, &w, &b, &mut y, s, false);
        let (ho, wo) = (s.ho(), s.wo());
        let mut want = vec![0.0; s.y_len()];
        for n in 0..s.n {
            for co in 0..s.c_out {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut v = b[co];
                        for ci in 0..s.c_in {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let xi = ((n * s.c_in + ci) * s.h + oy * s.stride + ky) * s.w
                                        + ox * s.stride
                                        + kx;
                                    v += x[xi] * w[((co * s.c_in + ci) * 3 + ky) * 3 + kx];
                                }
                            }
                        }
                        want[((n * s.c_out + co) * ho + oy) * wo + ox] = v;
                    }
                }
            }
        }
        assert_close(&format!("y {s:?}"), &y, &want, 1e-12);
    }
}

#[test]
fn conv2d_rejects_bad_shapes() {
    let s = shape(2, 3, 4, 9, 9, 1);
    fn check<B: Backend + Conv2dOps>(be: &mut B, s: Conv2dShape) {
        let x = be.alloc_f32(s.x_len()).unwrap();
        let w = be.alloc_f32(s.w_len()).unwrap();
        let b = be.alloc_f32(s.c_out).unwrap();
        let y = be.alloc_f32(s.y_len()).unwrap();
        let g = be.alloc_f32(s.x_len() + s.w_len() + s.c_out).unwrap();
        let (xv, wv, bv, yv) = (x.view(), w.view(), b.view(), y.view());
        // Sanity: the right shapes pass.
        be.conv2d_fwd(Conv2dFwd {
            x: xv,
            w: wv,
            b: bv,
            y: yv,
            shape: s,
            relu: true,
        })
        .unwrap();
        let e = be
            .conv2d_fwd(Conv2dFwd {
                x: x.slice(0, s.x_len() - 1),
                w: wv,
                b: bv,
                y: yv,
                shape: s,
                relu: false,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("conv2d_fwd") && e.contains("x has"), "{e}");
        let e = be
            .conv2d_fwd(Conv2dFwd {
                x: xv,
                w: wv,
                b: bv,
                y: y.slice(0, 5),
                shape: s,
                relu: true,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("y has"), "{e}");
        for bad in [
            Conv2dShape { stride: 3, ..s },
            Conv2dShape { h: 2, ..s },
            Conv2dShape { c_in: 0, ..s },
        ] {
            assert!(
                be.conv2d_fwd(Conv2dFwd {
                    x: xv,
                    w: wv,
                    b: bv,
                    y: yv,
                    shape: bad,
                    relu: false
                })
                .is_err(),
                "{bad:?}"
            );
        }
        // Output aliasing an input.
        assert!(be
            .conv2d_fwd(Conv2dFwd {
                x: xv,
                w: wv,
                b: bv,
                y: x.slice(0, s.y_len()),
                shape: s,
                relu: true
            })
            .is_err());
        let (wl, xl) = (s.w_len(), s.x_len());
        let dw = g.slice(xl, wl);
        let db = g.slice(xl + wl, s.c_out);
        let e = be
            .conv2d_bwd(Conv2dBwd {
                x: xv,
                w: wv,
                dy: y.slice(0, 7),
                dx: None,
                dw,
                db,
                shape: s,
                acc: false,
                mask: None,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("conv2d_bwd") && e.contains("dy has"), "{e}");
        // Overlapping outputs in one buffer.
        let e = be
            .conv2d_bwd(Conv2dBwd {
                x: xv,
                w: wv,
                dy: yv,
                dx: Some(g.slice(0, xl)),
                dw: g.slice(1, wl),
                db,
                shape: s,
                acc: false,
                mask: None,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("overlap"), "{e}");
        assert!(be
            .conv2d_bwd(Conv2dBwd {
                x: xv,
                w: wv,
                dy: yv,
                dx: None,
                dw: w.slice(0, wl),
                db,
                shape: s,
                acc: false,
                mask: None,
            })
            .is_err());
        // Disjoint ranges of one buffer are fine.
        be.conv2d_bwd(Conv2dBwd {
            x: xv,
            w: wv,
            dy: yv,
            dx: Some(g.slice(0, xl)),
            dw,
            db,
            shape: s,
            acc: false,
            mask: None,
        })
        .unwrap();
    }
    check(&mut CpuBackend::new(), s);
    check(&mut *gpu(), s);
}

/// dx masked in the kernel, and as conv2d_bwd then `relu_bwd` with the same mask, on one backend
/// (NaN-filled outputs): (fused, separate).
fn masked_dx<B: pcr_gpu::backend::Ops>(
    b: &mut B,
    s: Conv2dShape,
    seed: u64,
) -> (Vec<f32>, Vec<f32>) {
    let up = |b: &mut B, v: &[f32]| b.upload(v).unwrap().view();
    let x = up(b, &to32(&randv(seed, s.x_len(), 1.0)));
    let w = up(b, &to32(&randv(seed + 1, s.w_len(), 1.0)));
    let dy = up(b, &to32(&randv(seed + 2, s.y_len(), 1.0)));
    let mut m = to32(&randv(seed + 3, s.x_len(), 1.0));
    m.iter_mut().step_by(5).for_each(|v| *v = 0.0);
    let mask = up(b, &m);
    let nan = |b: &mut B, n: usize| up(b, &vec![f32::NAN; n]);
    let run = |b: &mut B, mask| {
        let (dx, dw, db) = (nan(b, s.x_len()), nan(b, s.w_len()), nan(b, s.c_out));
        b.conv2d_bwd(Conv2dBwd {
            x,
            w,
            dy,
            dx: Some(dx),
            dw,
            db,
            shape: s,
            acc: false,
            mask,
        })
        .unwrap();
        dx
    };
    let fused = run(b, Some(mask));
    let plain = run(b, None);
    let sep = nan(b, s.x_len());
    b.relu_bwd(mask, plain, sep, false).unwrap();
    (b.read(fused).unwrap(), b.read(sep).unwrap())
}

/// conv2d_bwd's dx mask gives the bits of a separate relu_bwd on each backend, at both strides,
/// and the GPU's masked dx matches the CPU's.
#[test]
fn conv2d_dx_mask_gives_the_separate_relu_bwd() {
    for (i, s) in [shape(2, 5, 6, 9, 11, 1), shape(3, 4, 9, 10, 9, 2)]
        .into_iter()
        .enumerate()
    {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut c = CpuBackend::new();
        let (want, sep) = masked_dx(&mut c, s, 40 + 10 * i as u64);
        assert_eq!(bits(&want), bits(&sep), "cpu {s:?}");
        assert!(want.contains(&0.0) && want.iter().any(|v| *v != 0.0));
        let (got, sep) = masked_dx(&mut *gpu(), s, 40 + 10 * i as u64);
        assert_eq!(bits(&got), bits(&sep), "gpu {s:?}");
        assert_close32(&format!("masked dx {s:?}"), &got, &want, GPU_TOL);
    }
}

/// A mask comes with dx, outside dx's buffer, at x's length.
#[test]
fn conv2d_dx_mask_is_checked() {
    let s = shape(1, 2, 3, 5, 5, 1);
    let mut c = CpuBackend::new();
    let mut v = |n| c.alloc_f32(n).unwrap().view();
    let (x, w, dy, dx, dw, db, short) = (
        v(s.x_len()),
        v(s.w_len()),
        v(s.y_len()),
        v(s.x_len()),
        v(s.w_len()),
        v(s.c_out),
        v(s.x_len() - 1),
    );
    let p = Conv2dBwd {
        x,
        w,
        dy,
        dx: Some(dx),
        dw,
        db,
        shape: s,
        acc: false,
        mask: Some(short),
    };
    for bad in [
        p,
        Conv2dBwd {
            mask: Some(x),
            dx: None,
            ..p
        },
        Conv2dBwd {
            mask: Some(dx),
            ..p
        },
    ] {
        assert!(c.conv2d_bwd(bad).is_err(), "{bad:?}");
    }
    c.conv2d_bwd(Conv2dBwd { mask: Some(x), ..p }).unwrap();
}
