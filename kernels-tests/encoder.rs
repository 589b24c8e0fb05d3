//! End to end: the whole pixel encoder (4 convs with ReLU, fc, LayerNorm) on a 9 x 84 x 84 input.
//! The CPU backward in f64 against central finite differences, and the GPU forward and backward
//! against the CPU through the backend traits.
use crate::common::*;
use pcr_gpu::backend::cpu::{conv, linear::matmul, nn, CpuBackend};
use pcr_gpu::backend::{
    Axes, Backend, Conv2dBwd, Conv2dFwd, Conv2dOps, Conv2dShape, LayerNormBwd, LayerNormFwd,
    LinearBwd, LinearFwd, LinearOps, MatmulShape, NnOps, View,
};

const C: usize = 32;
const F: usize = 50;

fn layers(n: usize, size: usize) -> Vec<Conv2dShape> {
    let mut v = Vec::new();
    let (mut c_in, mut h) = (9, size);
    for stride in [2, 1, 1, 1] {
        let s = Conv2dShape {
            n,
            c_in,
            h,
            w: h,
            c_out: C,
            stride,
        };
        h = s.ho();
        c_in = C;
        v.push(s);
    }
    v
}

/// Parameters as one flat vector with a table of ranges, as the networks keep them:
/// conv w/b x 4, fc w/b, LayerNorm gain/bias.
pub(crate) fn param_ranges(size: usize) -> (Vec<(usize, usize)>, usize) {
    let ls = layers(1, size);
    let d = ls[3].ho();
    let mut lens = Vec::new();
    for s in &ls {
        lens.push(s.w_len());
        lens.push(s.c_out);
    }
    lens.extend([F * C * d * d, F, F, F]);
    let mut off = 0;
    let r = lens
        .iter()
        .map(|&l| {
            let x = (off, l);
            off += l;
            x
        })
        .collect();
    (r, off)
}

pub(crate) fn init_params(size: usize, seed: u64) -> Vec<f64> {
    let (r, total) = param_ranges(size);
    let mut p = vec![0.0; total];
    let ls = layers(1, size);
    for (i, &(off, len)) in r.iter().enumerate() {
        // He-uniform weights keep activations O(1) through the ReLUs; small non-zero biases and
        // LayerNorm parameters so every gradient is exercised.
        let scale = match i {
            0..=7 if i % 2 == 0 => (6.0 / (ls[i / 2].c_in * 9) as f64).sqrt(),
            8 => (3.0 / (C * ls[3].ho() * ls[3].ho()) as f64).sqrt(),
            10 => 0.5,
            _ => 0.1,
        };
        let v = randv(seed + i as u64, len, scale);
        p[off..off + len].copy_from_slice(&v);
        if i == 10 {
            for g in &mut p[off..off + len] {
                *g += 1.0;
            }
        }
    }
    p
}

/// Forward in f64 with the CPU kernels; returns z and everything the backward needs.
struct Saved {
    acts: Vec<Vec<f64>>, // input, then each conv's ReLU output
    fc_out: Vec<f64>,
    mean: Vec<f64>,
    rstd: Vec<f64>,
    z: Vec<f64>,
}

fn forward(x: &[f64], p: &[f64], n: usize, size: usize) -> Saved {
    let (r, _) = param_ranges(size);
    let g = |i: usize| &p[r[i].0..r[i].0 + r[i].1];
    let mut acts = vec![x.to_vec()];
    for (l, s) in layers(n, size).into_iter().enumerate() {
        let mut y = vec![0.0; s.y_len()];
        conv::conv2d_fwd(
            acts.last().unwrap(),
            g(2 * l),
            g(2 * l + 1),
            &mut y,
            s,
            false,
        );
        let mut a = vec![0.0; y.len()];
        nn::relu_fwd(&y, &mut a);
        acts.push(a);
    }
    let flat = acts.last().unwrap().len() / n;
    let mut fc_out = vec![0.0; n * F];
    let s = MatmulShape {
        m: n,
        n: F,
        k: flat,
        trans_a: false,
        trans_b: true,
    };
    matmul(
        acts.last().unwrap(),
        g(8),
        Some(g(9)),
        &mut fc_out,
        s,
        false,
    );
    let (mut z, mut mean, mut rstd) = (vec![0.0; n * F], vec![0.0; n], vec![0.0; n]);
    nn::layernorm_fwd(LayerNormFwd {
        x: &fc_out,
        gain: g(10),
        bias: g(11),
        y: &mut z,
        mean: &mut mean,
        rstd: &mut rstd,
        n,
        f: F,
    });
    Saved {
        acts,
        fc_out,
        mean,
        rstd,
        z,
    }
}

/// Gradients of L = sum(dz * z) with respect to the parameters (flat) and the input.
fn backward(sv: &Saved, p: &[f64], dz: &[f64], n: usize, size: usize) -> (Vec<f64>, Vec<f64>) {
    let (r, total) = param_ranges(size);
    let g = |i: usize| &p[r[i].0..r[i].0 + r[i].1];
    let mut dp = vec![0.0; total];
    let mut dfc = vec![0.0; n * F];
    {
        let (a, rest) = dp.split_at_mut(r[11].0);
        nn::layernorm_bwd(LayerNormBwd {
            x: &sv.fc_out,
            gain: g(10),
            mean: &sv.mean,
            rstd: &sv.rstd,
            dy: dz,
            dx: &mut dfc,
            dgain: &mut a[r[10].0..r[10].0 + F],
            dbias: &mut rest[..F],
            n,
            f: F,
            acc: false,
        });
    }
    let last = sv.acts.last().unwrap();
    let flat = last.len() / n;
    let mut dflat = vec![0.0; n * flat];
    matmul(
        &dfc,
        g(8),
        None,
        &mut dflat,
        MatmulShape {
            m: n,
            n: flat,
            k: F,
            trans_a: false,
            trans_b: false,
        },
        false,
    );
    matmul(
        &dfc,
        last,
        None,
        &mut dp[r[8].0..r[8].0 + r[8].1],
        MatmulShape {
            m: F,
            n: flat,
            k: n,
            trans_a: true,
            trans_b: false,
        },
        false,
    );
    pcr_gpu::backend::cpu::reduce::sum_axes(
        &dfc,
        &mut dp[r[9].0..r[9].0 + F],
        Axes {
            outer: n,
            mid: F,
            inner: 1,
        },
        1.0,
        false,
    );
    let ls = layers(n, size);
    let mut dact = dflat;
    for l in (0..4).rev() {
        let s = ls[l];
        let mut dy = vec![0.0; s.y_len()];
        nn::relu_bwd(&sv.acts[l + 1], &dact, &mut dy, false);
        let mut dx = vec![0.0; s.x_len()];
        conv::conv2d_bwd_x(g(2 * l), &dy, &mut dx, s, false);
        conv::conv2d_bwd_w(
            &sv.acts[l],
            &dy,
            &mut dp[r[2 * l].0..r[2 * l].0 + r[2 * l].1],
            s,
            false,
        );
        conv::conv2d_bwd_b(&dy, &mut dp[r[2 * l + 1].0..r[2 * l + 1].0 + C], s, false);
        dact = dx;
    }
    (dp, dact)
}

#[test]
fn encoder_backward_cpu_matches_finite_differences_on_84x84() {
    let (n, size) = (1, 84);
    let x: Vec<f64> = randv(1, 9 * size * size, 0.5)
        .iter()
        .map(|v| v + 0.5)
        .collect();
    let p = init_params(size, 100);
    let dz = randv(2, n * F, 1.0);
    let loss = |x: &[f64], p: &[f64]| dot(&forward(x, p, n, size).z, &dz);
    let sv = forward(&x, &p, n, size);
    let (dp, dx) = backward(&sv, &p, &dz, n, size);
    // A small step, so that (almost surely) no ReLU pre-activation changes sign inside it: a
    // directional step moves every pre-activation at once. In f64 the rounding error at this step is
    // still ~1e-9 of the derivative.
    let h = 1e-8;
    // Directional derivatives along random directions cover every parameter and pixel at once.
    for seed in 0..2 {
        let vp = randv(300 + seed, p.len(), 1.0);
        let vx = randv(400 + seed, x.len(), 1.0);
        let shift = |t: f64| {
            let pp: Vec<f64> = p.iter().zip(&vp).map(|(a, b)| a + t * b).collect();
            let xx: Vec<f64> = x.iter().zip(&vx).map(|(a, b)| a + t * b).collect();
            loss(&xx, &pp)
        };
        let fd = (shift(h) - shift(-h)) / (2.0 * h);
        let an = dot(&dp, &vp) + dot(&dx, &vx);
        let e = (fd - an).abs() / an.abs();
        assert!(
            e <= FD_TOL,
            "directional derivative {seed}: fd {fd} vs analytic {an}, rel {e:e}"
        );
    }
    // And single coordinates of every tensor (and of the input), so no range hides behind a sum.
    let (r, _) = param_ranges(size);
    let mut rng = rng(7);
    use rand::RngExt;
    for (i, &(off, len)) in r.iter().enumerate() {
        for _ in 0..3 {
            let j = off + rng.random_range(0..len);
            let mut pp = p.clone();
            pp[j] = p[j] + h;
            let fp = loss(&x, &pp);
            pp[j] = p[j] - h;
            let fm = loss(&x, &pp);
            let fd = (fp - fm) / (2.0 * h);
            let scale = dp[off..off + len]
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(
                (fd - dp[j]).abs() <= FD_TOL * scale.max(1e-12),
                "tensor {i} element {j}: fd {fd} vs {}",
                dp[j]
            );
        }
    }
    let scale = dx.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for _ in 0..3 {
        let j = rng.random_range(0..x.len());
        let mut xx = x.clone();
        xx[j] = x[j] + h;
        let fp = loss(&xx, &p);
        xx[j] = x[j] - h;
        let fm = loss(&xx, &p);
        let fd = (fp - fm) / (2.0 * h);
        assert!(
            (fd - dx[j]).abs() <= FD_TOL * scale,
            "input {j}: fd {fd} vs {}",
            dx[j]
        );
    }
}

/// The encoder through the backend traits: forward and backward on one backend, parameters and
/// gradients in flat buffers. Returns z, the parameter gradient and the input gradient.
pub(crate) fn run_encoder<B: Backend + LinearOps + Conv2dOps + NnOps>(
    b: &mut B,
    x: &[f32],
    p: &[f32],
    dz: &[f32],
    n: usize,
    size: usize,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (r, total) = param_ranges(size);
    let pb = b.upload(p).unwrap();
    let gb = b.alloc_f32(total).unwrap();
    b.fill(gb.view(), f32::NAN).unwrap();
    let pv = |i: usize| pb.slice(r[i].0, r[i].1);
    let gv = |i: usize| gb.slice(r[i].0, r[i].1);
    let ls = layers(n, size);
    let mut acts: Vec<View> = vec![b.upload(x).unwrap().view()];
    let mut pre = Vec::new();
    for (l, s) in ls.iter().enumerate() {
        let y = b.alloc_f32(s.y_len()).unwrap().view();
        b.conv2d_fwd(Conv2dFwd {
            x: *acts.last().unwrap(),
            w: pv(2 * l),
            b: pv(2 * l + 1),
            y,
            shape: *s,
            relu: false,
        })
        .unwrap();
        let a = b.alloc_f32(s.y_len()).unwrap().view();
        b.relu_fwd(y, a).unwrap();
        pre.push(y);
        acts.push(a);
    }
    let last = *acts.last().unwrap();
    let flat = last.len / n;
    let fc = b.alloc_f32(n * F).unwrap().view();
    b.linear_fwd(LinearFwd {
        x: last,
        w: pv(8),
        b: pv(9),
        y: fc,
        n,
        inp: flat,
        out: F,
        relu: false,
    })
    .unwrap();
    let z = b.alloc_f32(n * F).unwrap().view();
    let mean = b.alloc_f32(n).unwrap().view();
    let rstd = b.alloc_f32(n).unwrap().view();
    b.layernorm_fwd(LayerNormFwd {
        x: fc,
        gain: pv(10),
        bias: pv(11),
        y: z,
        mean,
        rstd,
        n,
        f: F,
    })
    .unwrap();
    let dzb = b.upload(dz).unwrap().view();
    let dfc = b.alloc_f32(n * F).unwrap().view();
    b.layernorm_bwd(LayerNormBwd {
        x: fc,
        gain: pv(10),
        mean,
        rstd,
        dy: dzb,
        dx: dfc,
        dgain: gv(10),
        dbias: gv(11),
        n,
        f: F,
        acc: false,
    })
    .unwrap();
    let mut dact = b.alloc_f32(n * flat).unwrap().view();
    b.linear_bwd(LinearBwd {
        x: last,
        w: pv(8),
        dy: dfc,
        dx: Some(dact),
        dw: gv(8),
        db: gv(9),
        n,
        inp: flat,
        out: F,
        acc: false,
    })
    .unwrap();
    for l in (0..4).rev() {
        let s = ls[l];
        let dy = b.alloc_f32(s.y_len()).unwrap().view();
        b.relu_bwd(acts[l + 1], dact, dy, false).unwrap();
        let dx = b.alloc_f32(s.x_len()).unwrap().view();
        b.fill(dx, f32::NAN).unwrap();
        b.conv2d_bwd(Conv2dBwd {
            x: acts[l],
            w: pv(2 * l),
            dy,
            dx: Some(dx),
            dw: gv(2 * l),
            db: gv(2 * l + 1),
            shape: s,
            acc: false,
            mask: None,
        })
        .unwrap();
        dact = dx;
    }
    let _ = pre;
    (
        b.read(z).unwrap(),
        b.read(gb.view()).unwrap(),
        b.read(dact).unwrap(),
    )
}

#[test]
fn encoder_gpu_matches_cpu_at_batch_2() {
    let (n, size) = (2, 84);
    let x = to32(
        &randv(1, n * 9 * size * size, 0.5)
            .iter()
            .map(|v| v + 0.5)
            .collect::<Vec<_>>(),
    );
    let p = to32(&init_params(size, 100));
    let dz = to32(&randv(2, n * F, 1.0));
    let (zc, gc, dxc) = run_encoder(&mut CpuBackend::new(), &x, &p, &dz, n, size);
    let (zg, gg, dxg) = run_encoder(&mut *gpu(), &x, &p, &dz, n, size);
    assert_close32("encoder z", &zg, &zc, GPU_TOL);
    let (r, _) = param_ranges(size);
    for (i, &(off, len)) in r.iter().enumerate() {
        assert_close32(
            &format!("encoder grad {i}"),
            &gg[off..off + len],
            &gc[off..off + len],
            GPU_TOL,
        );
    }
    assert_close32("encoder input grad", &dxg, &dxc, GPU_TOL);
}
