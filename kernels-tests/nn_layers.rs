//! src/nn: parameter init (orthogonal, delta-orthogonal, deterministic per seed), layers on the GPU
//! against the CPU, the PixelEncoder against kernels-tests/encoder.rs's hand composition, tied
//! ranges, and no allocation after construction.
use crate::common::*;
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::{Backend, Ops, View};
use pcr_gpu::nn::{
    EncoderConfig, Init, Mlp, MlpShape, ParamSet, ParamSpec, PixelEncoder, RELU_GAIN,
};

/// Max |M M^T - g^2 I| (rows <= cols) or |M^T M - g^2 I| (rows > cols) of a row-major matrix.
fn gram_err(m: &[f64], rows: usize, cols: usize, g: f64) -> f64 {
    let at = |i: usize, j: usize| m[i * cols + j];
    let (k, len) = (rows.min(cols), rows.max(cols));
    let mut worst = 0.0f64;
    for a in 0..k {
        for b in 0..k {
            let d: f64 = (0..len)
                .map(|t| {
                    if rows <= cols {
                        at(a, t) * at(b, t)
                    } else {
                        at(t, a) * at(t, b)
                    }
                })
                .sum();
            let want = if a == b { g * g } else { 0.0 };
            worst = worst.max((d - want).abs());
        }
    }
    worst
}

fn enc_cfg(size: usize, tanh: bool) -> EncoderConfig {
    EncoderConfig::pixels(9, size, 32, 50, tanh)
}

#[test]
fn init_is_orthogonal_and_deterministic() {
    let mut spec = ParamSpec::new();
    Mlp::register(&mut spec, "m", &MlpShape::new(64, &[16, 16], 64)).unwrap(); // wide, square, tall
    pcr_gpu::nn::Linear::register(&mut spec, "fc", 32 * 35 * 35, 50).unwrap(); // the encoder's fc
    let delta = EncoderConfig::RAD_CONV_INIT;
    let conv = pcr_gpu::nn::Conv2d::register;
    conv(&mut spec, "c0", 9, 32, delta).unwrap(); // tall centre
    conv(&mut spec, "c1", 32, 32, delta).unwrap(); // square centre
    conv(&mut spec, "c2", 32, 8, delta).unwrap(); // wide centre
                                                  // DrQ's: the [32, 9 x 9] matrix orthogonal (rows orthonormal), times the ReLU gain.
    let drq = Init::Orthogonal { gain: RELU_GAIN };
    conv(&mut spec, "c3", 9, 32, drq).unwrap();
    // CURL's W.
    let w = Init::Uniform { lo: 0.0, hi: 1.0 };
    spec.add("w", &[50, 50], pcr_gpu::nn::Kind::Weight, w)
        .unwrap();
    pcr_gpu::nn::LayerNorm::register(&mut spec, "ln", 50).unwrap();
    let p = spec.init_values(11);
    let p64 = to64(&p);
    for e in spec.entries() {
        let v = &p64[e.off..e.off + e.len];
        match e.init {
            Init::Const(c) => assert!(v.iter().all(|&x| x == c as f64), "{}", e.name),
            Init::Uniform { lo, hi } => {
                let (lo, hi) = (lo as f64, hi as f64);
                assert!(v.iter().all(|&x| (lo..hi).contains(&x)), "{}", e.name);
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                let want = (lo + hi) / 2.0;
                assert!(
                    (mean - want).abs() < 0.05 * (hi - lo),
                    "{}: mean {mean}",
                    e.name
                );
            }
            Init::Orthogonal { gain } => {
                let want = if e.name == "c3.w" { RELU_GAIN } else { 1.0 };
                assert_eq!(gain, want, "{}", e.name);
                let (rows, cols) = (e.shape[0], e.len / e.shape[0]);
                let err = gram_err(v, rows, cols, gain as f64);
                assert!(
                    err <= 1e-5,
                    "{} [{rows}, {cols}]: gram error {err:e}",
                    e.name
                );
            }
            Init::DeltaOrthogonal { gain } => {
                assert_eq!(gain, RELU_GAIN);
                let (c_out, c_in) = (e.shape[0], e.shape[1]);
                let mut centre = Vec::new();
                for (i, &x) in v.iter().enumerate() {
                    if i % 9 == 4 {
                        centre.push(x);
                    } else {
                        assert_eq!(x, 0.0, "{}: off-centre tap {i} is {x}", e.name);
                    }
                }
                let err = gram_err(&centre, c_out, c_in, gain as f64);
                assert!(err <= 1e-5, "{} centre: gram error {err:e}", e.name);
            }
        }
    }
    // Biases zero, LayerNorm gain one.
    for e in spec.entries() {
        if e.name.ends_with(".b") || e.name.ends_with(".bias") {
            assert_eq!(e.init, Init::Const(0.0), "{}", e.name);
        }
    }
    assert_eq!(spec.find("ln.gain").unwrap().init, Init::Const(1.0));
    // Deterministic per seed, different across seeds.
    assert_eq!(p, spec.init_values(11));
    let q = spec.init_values(12);
    let w = spec.find("m.0.w").unwrap();
    assert_ne!(p[w.off..w.off + w.len], q[w.off..w.off + w.len]);
    // One stream per tensor: registering another tensor first changes no other tensor's values.
    let mut other = ParamSpec::new();
    pcr_gpu::nn::Linear::register(&mut other, "extra", 7, 5).unwrap();
    Mlp::register(&mut other, "m", &MlpShape::new(64, &[16, 16], 64)).unwrap();
    let o = other.init_values(11);
    let wo = other.find("m.0.w").unwrap();
    assert_eq!(o[wo.off..wo.off + wo.len], p[w.off..w.off + w.len]);
    // ParamSet writes exactly these values and zeroes the rest.
    let mut cpu = CpuBackend::new();
    let set = ParamSet::new(&mut cpu, spec.clone(), 11).unwrap();
    assert_eq!(read(&mut cpu, set.params), p);
    for buf in [set.grads, set.adam_m, set.adam_v] {
        assert!(read(&mut cpu, buf).iter().all(|&x| x == 0.0));
    }
}

#[test]
fn optimiser_ranges_by_prefix() {
    let mut spec = ParamSpec::new();
    let cfg = enc_cfg(84, false);
    PixelEncoder::register(&mut spec, "enc", &cfg).unwrap();
    Mlp::register(&mut spec, "q1", &MlpShape::new(51, &[8], 1)).unwrap();
    Mlp::register(&mut spec, "q2", &MlpShape::new(51, &[8], 1)).unwrap();
    let mut b = CpuBackend::new();
    let set = ParamSet::new(&mut b, spec, 0).unwrap();
    let enc = set.ranges("enc.", 0.05);
    assert_eq!(enc.len(), 1, "consecutive tensors merge");
    assert_eq!((enc[0].off, enc[0].value), (0, 0.05));
    let ln = set.spec().find("enc.ln.bias").unwrap();
    assert_eq!(enc[0].len, ln.off + ln.len);
    let q = set.ranges("q", 0.01);
    assert_eq!(q.len(), 1);
    assert_eq!(q[0].off + q[0].len, set.spec().total());
    assert!(set.ranges("actor", 1.0).is_empty());
    assert!(set.get("enc.fc.w", &[50, 7]).is_err(), "shape checked");
    assert!(set.get("nope", &[1]).is_err());
}

/// An Mlp forward and backward (batch 5 of a max 8), then a second backward with `acc`.
/// Returns y, the gradient buffer after one and after two backwards, and dx.
fn run_mlp<B: Ops>(b: &mut B) -> [Vec<f32>; 4] {
    let (inp, hidden, out, n) = (20, [64, 48], 6, 5);
    let shape = MlpShape::new(inp, &hidden, out);
    let mut spec = ParamSpec::new();
    Mlp::register(&mut spec, "m", &shape).unwrap();
    let set = ParamSet::new(b, spec, 3).unwrap();
    let mut mlp = Mlp::new(b, &set, "m", &shape, 8, true).unwrap();
    let x = b.upload(&to32(&randv(1, n * inp, 1.0))).unwrap().view();
    let dy = b.upload(&to32(&randv(2, n * out, 1.0))).unwrap().view();
    b.fill(set.grads.view(), f32::NAN).unwrap();
    let y = mlp.forward(b, x, n).unwrap();
    let dx = mlp.backward_dx(b, dy, false).unwrap();
    let (y, g1, dx) = (read(b, y), read(b, set.grads), read(b, dx));
    mlp.backward(b, dy, true).unwrap();
    let g2 = read(b, set.grads);
    [y, g1, g2, dx]
}

#[test]
fn mlp_gpu_matches_cpu() {
    let c = run_mlp(&mut CpuBackend::new());
    let g = run_mlp(&mut *gpu());
    for (i, what) in ["mlp y", "mlp grads", "mlp grads acc", "mlp dx"]
        .iter()
        .enumerate()
    {
        assert_close32(what, &g[i], &c[i], GPU_TOL);
    }
    let twice: Vec<f32> = c[1].iter().map(|x| 2.0 * x).collect();
    assert_close32("mlp acc doubles the gradient", &c[2], &twice, 1e-6);
}

struct EncRun {
    z: Vec<f32>,
    grads: Vec<f32>,
    z_detached: Vec<f32>,
    grads_detached: Vec<f32>,
    spec: ParamSpec,
}

/// The PixelEncoder at batch n: forward + backward through everything, then again detached (grads
/// poisoned with NaN first, so untouched ranges stay NaN).
fn run_encoder_nn<B: Ops>(
    b: &mut B,
    cfg: EncoderConfig,
    n: usize,
    params: Option<&[f32]>,
) -> EncRun {
    let mut spec = ParamSpec::new();
    PixelEncoder::register(&mut spec, "enc", &cfg).unwrap();
    let set = ParamSet::new(b, spec.clone(), 5).unwrap();
    if let Some(p) = params {
        b.write(set.params.view(), p).unwrap();
    }
    let mut enc = PixelEncoder::new(b, &set, "enc", cfg, n, true).unwrap();
    let x: Vec<f64> = randv(1, n * cfg.c_in * cfg.size * cfg.size, 0.5)
        .iter()
        .map(|v| v + 0.5)
        .collect();
    let x = b.upload(&to32(&x)).unwrap().view();
    let dz = b
        .upload(&to32(&randv(2, n * cfg.feature_dim, 1.0)))
        .unwrap()
        .view();
    let run = |b: &mut B, enc: &mut PixelEncoder, detach: bool| {
        b.fill(set.grads.view(), f32::NAN).unwrap();
        let z = enc.forward(b, x, n, detach).unwrap();
        enc.backward(b, dz, false).unwrap();
        (read(b, z), read(b, set.grads))
    };
    let (z, grads) = run(b, &mut enc, false);
    let (z_detached, grads_detached) = run(b, &mut enc, true);
    EncRun {
        z,
        grads,
        z_detached,
        grads_detached,
        spec,
    }
}

fn check_encoder_gpu_cpu(cfg: EncoderConfig, n: usize) {
    let c = run_encoder_nn(&mut CpuBackend::new(), cfg, n, None);
    let g = run_encoder_nn(&mut *gpu(), cfg, n, None);
    assert_close32("encoder z", &g.z, &c.z, GPU_TOL);

    assert_eq!(c.z, c.z_detached, "detach changes no value");
    assert_close32("encoder z detached", &g.z_detached, &c.z_detached, GPU_TOL);
    for e in c.spec.entries() {
        let r = e.off..e.off + e.len;
        assert_close32(&e.name, &g.grads[r.clone()], &c.grads[r.clone()], GPU_TOL);
        let (gd, cd) = (&g.grads_detached[r.clone()], &c.grads_detached[r.clone()]);
        if e.name.contains(".conv") {
            assert!(
                gd.iter().chain(cd).all(|x| x.is_nan()),
                "{}: a detached backward wrote conv gradients",
                e.name
            );
        } else {
            assert_close32(&format!("{} detached", e.name), gd, cd, GPU_TOL);
            assert_close32(
                &format!("{} detached = full", e.name),
                cd,
                &c.grads[r],
                1e-6,
            );
        }
    }
}

#[test]
fn pixel_encoder_gpu_matches_cpu_84x84_batch_2() {
    check_encoder_gpu_cpu(enc_cfg(84, false), 2);
}

#[test]
fn pixel_encoder_with_tanh_gpu_matches_cpu() {
    check_encoder_gpu_cpu(enc_cfg(24, true), 3);
}

/// The layer composition gives the hand composition's z and parameter gradients (same parameters,
/// same inputs, the same CPU ops), and its table is the hand composition's.
#[test]
fn pixel_encoder_matches_hand_composition() {
    let (n, size) = (2, 84);
    let (ranges, total) = crate::encoder::param_ranges(size);
    let p = to32(&crate::encoder::init_params(size, 100));
    let mine = run_encoder_nn(&mut CpuBackend::new(), enc_cfg(size, false), n, Some(&p));
    let table: Vec<(usize, usize)> = mine.spec.entries().iter().map(|e| (e.off, e.len)).collect();
    assert_eq!(table, ranges);
    assert_eq!(mine.spec.total(), total);
    // The same inputs as run_encoder_nn draws.
    let x = to32(
        &randv(1, n * 9 * size * size, 0.5)
            .iter()
            .map(|v| v + 0.5)
            .collect::<Vec<_>>(),
    );
    let dz = to32(&randv(2, n * 50, 1.0));
    let (z, g, _) = crate::encoder::run_encoder(&mut CpuBackend::new(), &x, &p, &dz, n, size);
    assert_close32("z vs hand", &mine.z, &z, 1e-6);
    for e in mine.spec.entries() {
        let r = e.off..e.off + e.len;
        assert_close32(
            &format!("{} vs hand", e.name),
            &mine.grads[r.clone()],
            &g[r],
            1e-6,
        );
    }
}

/// The actor's encoder runs on the critic's conv ranges: the same views, so a write through the
/// critic's is seen by the actor, and a detached actor backward leaves the critic's gradients alone.
#[test]
fn tied_convs_are_shared_ranges() {
    let mut b = CpuBackend::new();
    let cfg = enc_cfg(20, false);
    let mut cs = ParamSpec::new();
    PixelEncoder::register(&mut cs, "enc", &cfg).unwrap();
    let mut as_ = ParamSpec::new();
    PixelEncoder::register_head(&mut as_, "actor.enc", &cfg).unwrap();
    assert!(
        as_.find("actor.enc.conv0.w").is_none(),
        "the actor holds no conv copy"
    );
    let critic = ParamSet::new(&mut b, cs, 1).unwrap();
    let actor = ParamSet::new(&mut b, as_, 2).unwrap();
    let n = 2;
    let mut cenc = PixelEncoder::new(&mut b, &critic, "enc", cfg, n, true).unwrap();
    let (convs, head) = ((&critic, "enc"), (&actor, "actor.enc"));
    let mut aenc = PixelEncoder::with_convs_from(&mut b, convs, head, cfg, n, false).unwrap();
    for (a, c) in aenc.convs.iter().zip(&cenc.convs) {
        assert_eq!(a.w, c.w);
        assert_eq!(a.b, c.b);
    }
    let w0 = critic.get("enc.conv0.w", &[32, 9, 3, 3]).unwrap();
    let data = to32(&randv(9, w0.value.len, 0.3));
    b.write(w0.value, &data).unwrap();
    assert_eq!(read(&mut b, aenc.convs[0].w.value), data);
    // Same convs, so the actor's conv activations equal the critic's.
    let x = b.upload(&to32(&randv(3, n * 9 * 400, 1.0))).unwrap().view();
    let zc = cenc.forward(&mut b, x, n, false).unwrap();
    let za = aenc.forward(&mut b, x, n, true).unwrap();
    let (zc, za) = (read(&mut b, zc), read(&mut b, za));
    assert_ne!(zc, za, "different heads");
    let dz = b.upload(&to32(&randv(4, n * 50, 1.0))).unwrap().view();
    aenc.backward(&mut b, dz, false).unwrap();
    assert!(read(&mut b, critic.grads).iter().all(|&g| g == 0.0));
    assert!(read(&mut b, actor.grads).iter().any(|&g| g != 0.0));
    // An encoder built without conv gradients refuses a non-detached forward.
    assert!(aenc.forward(&mut b, x, n, false).is_err());
}

/// Builds an encoder and an Mlp, then runs `passes` forward + backward passes; returns the buffer
/// count after construction and after the passes.
fn count_buffers<B: Ops>(b: &mut B, count: impl Fn(&B) -> usize, warm_up: bool) -> (usize, usize) {
    let cfg = enc_cfg(24, true);
    let n = 3;
    let mut spec = ParamSpec::new();
    PixelEncoder::register(&mut spec, "enc", &cfg).unwrap();
    let q_shape = MlpShape::new(50, &[32, 32], 1);
    Mlp::register(&mut spec, "q", &q_shape).unwrap();
    let set = ParamSet::new(b, spec, 1).unwrap();
    let mut enc = PixelEncoder::new(b, &set, "enc", cfg, n, true).unwrap();
    let mut q = Mlp::new(b, &set, "q", &q_shape, n, true).unwrap();
    let x = b.upload(&to32(&randv(1, n * 9 * 576, 1.0))).unwrap().view();
    let dq = b.upload(&to32(&randv(2, n, 1.0))).unwrap().view();
    let mut pass = |b: &mut B, detach: bool, batch: usize| {
        let z = enc
            .forward(b, x.slice(0, batch * 9 * 576), batch, detach)
            .unwrap();
        q.forward(b, z, batch).unwrap();
        let dz: View = q.backward_dx(b, dq.slice(0, batch), false).unwrap();
        enc.backward(b, dz, true).unwrap();
        b.sync().unwrap();
    };
    if warm_up {
        pass(b, false, n);
    }
    let before = count(b);
    pass(b, false, n);
    pass(b, true, n);
    pass(b, false, 1);
    (before, count(b))
}

#[test]
fn no_allocation_after_construction() {
    let (before, after) = count_buffers(&mut CpuBackend::new(), |b| b.buffer_count(), false);
    assert_eq!(before, after, "cpu: buffers allocated in forward/backward");
    // The GPU backend grows one matmul scratch buffer on first need (a backend detail, not a
    // layer's): count after one warm-up pass.
    let (before, after) = count_buffers(&mut *gpu(), |b| b.buffer_count(), true);
    assert_eq!(before, after, "gpu: buffers allocated in forward/backward");
}
