//! Op benchmarks at the agent's real shapes, shared by `pcr-gpu bench ops` and `cargo bench`.
//!
//! Each case is timed as the median of several samples; a sample runs the op enough times back to
//! back (then one sync) to last at least ~10 ms, so submit overhead is amortised the way a training
//! update amortises it.
use crate::backend::{
    AdamParams, AdamViews, AugmentMode, AugmentShape, Axes, Backend, Conv2dBwd, Conv2dFwd,
    Conv2dShape, CosineBwd, DType, Epilogue, FrameChunks, InfoNceBwd, InfoNceFwd, InfoNceScratch,
    LayerNormBwd, LayerNormFwd, LinearOps, Matmul, MatmulShape, PolicyBwd, PolicyFwd, Range,
    TdTarget, View,
};
use crate::Result;
use std::time::Instant;

/// One measurement, as `pcr-gpu bench ops` prints it (one JSON line each).
#[derive(Clone, Debug, serde::Serialize)]
pub struct OpResult {
    pub op: String,
    pub shape: String,
    pub backend: String,
    pub adapter: String,
    pub median_ms: f64,
    pub gflops: f64,
    pub peak_fraction: f64,
    /// Memory-bound ops: bytes moved per second (reads + writes, each element once).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gbps: Option<f64>,
}

/// Median milliseconds of one call of `f`.
pub fn time_ms<B: Backend>(
    b: &mut B,
    samples: usize,
    mut f: impl FnMut(&mut B) -> Result<()>,
) -> Result<f64> {
    f(b)?;
    b.sync()?;
    let t = Instant::now();
    f(b)?;
    b.sync()?;
    let one = t.elapsed().as_secs_f64();
    let reps = ((0.01 / one.max(1e-7)).ceil() as usize).clamp(1, 1000);
    let mut times = Vec::with_capacity(samples);
    for _ in 0..samples.max(1) {
        let t = Instant::now();
        for _ in 0..reps {
            f(b)?;
        }
        b.sync()?;
        times.push(t.elapsed().as_secs_f64() * 1e3 / reps as f64);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// A benchmark case: an op at one shape, with its work.
pub struct Case<B> {
    pub op: &'static str,
    pub shape: String,
    pub flops: f64,
    /// Bytes moved, for memory-bound ops (None for compute-bound ones).
    pub bytes: Option<f64>,
    #[allow(clippy::type_complexity)]
    pub run: Box<dyn FnMut(&mut B) -> Result<()>>,
}

fn filled<B: Backend>(b: &mut B, len: usize, seed: u32) -> Result<View> {
    // A cheap deterministic fill: benchmark inputs need realistic magnitudes, not randomness.
    let data: Vec<f32> = (0..len)
        .map(|i| {
            let h = (i as u32)
                .wrapping_mul(2654435761)
                .wrapping_add(seed.wrapping_mul(97));
            (h >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        })
        .collect();
    Ok(b.upload(&data)?.view())
}

fn linear_cases<B: Backend + LinearOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
    inp: usize,
    out: usize,
    label: &str,
) -> Result<()> {
    let x = filled(b, n * inp, 1)?;
    let w = filled(b, out * inp, 2)?;
    let bias = filled(b, out, 3)?;
    let y = filled(b, n * out, 4)?;
    let dy = filled(b, n * out, 5)?;
    let dx = filled(b, n * inp, 6)?;
    let dw = filled(b, out * inp, 7)?;
    let fwd = MatmulShape {
        m: n,
        n: out,
        k: inp,
        trans_a: false,
        trans_b: true,
    };
    let sdx = MatmulShape {
        m: n,
        n: inp,
        k: out,
        trans_a: false,
        trans_b: false,
    };
    let sdw = MatmulShape {
        m: out,
        n: inp,
        k: n,
        trans_a: true,
        trans_b: false,
    };
    cases.push(Case {
        op: "linear_fwd",
        shape: format!("{label} x[{n},{inp}] w[{out},{inp}]"),
        flops: fwd.flops(),
        bytes: None,
        run: Box::new(move |b: &mut B| {
            b.matmul(Matmul {
                a: x,
                b: w,
                bias: Some(bias),
                c: y,
                shape: fwd,
                acc: false,
                epilogue: Epilogue::None,
            })
        }),
    });
    cases.push(Case {
        op: "linear_bwd_dx",
        shape: format!("{label} dy[{n},{out}] w[{out},{inp}]"),
        flops: sdx.flops(),
        bytes: None,
        run: Box::new(move |b: &mut B| {
            b.matmul(Matmul {
                a: dy,
                b: w,
                bias: None,
                c: dx,
                shape: sdx,
                acc: false,
                epilogue: Epilogue::None,
            })
        }),
    });
    cases.push(Case {
        op: "linear_bwd_dw",
        shape: format!("{label} dy[{n},{out}]^T x[{n},{inp}]"),
        flops: sdw.flops(),
        bytes: None,
        run: Box::new(move |b: &mut B| {
            b.matmul(Matmul {
                a: dy,
                b: x,
                bias: None,
                c: dw,
                shape: sdw,
                acc: false,
                epilogue: Epilogue::None,
            })
        }),
    });
    Ok(())
}

/// A memory-bound case: `flops` counted loosely (one per element touched), `bytes` what moves.
fn mem_case<B>(
    op: &'static str,
    shape: String,
    flops: f64,
    bytes: f64,
    run: impl FnMut(&mut B) -> Result<()> + 'static,
) -> Case<B> {
    Case {
        op,
        shape,
        flops,
        bytes: Some(bytes),
        run: Box::new(run),
    }
}

/// The op families every backend implements, as the benchmark cases need them.
pub trait BenchOps: crate::backend::Ops {}
impl<T: crate::backend::Ops> BenchOps for T {}

/// Every op at the agent's shapes for a batch of `n` (the paper trains at 512): F = 50 features,
/// H = 1024 hidden, |A| = 6 (cheetah, walker, finger... the widest action), 84 x 84 crops.
pub fn cases<B: BenchOps + 'static>(b: &mut B, n: usize) -> Result<Vec<Case<B>>> {
    let mut cases = Vec::new();
    conv_cases(b, &mut cases, n)?;
    dense_cases(b, &mut cases, n)?;
    activation_cases(b, &mut cases, n)?;
    feature_cases(b, &mut cases, n)?;
    critic_cases(b, &mut cases, n)?;
    policy_cases(b, &mut cases, n)?;
    optim_cases(b, &mut cases)?;
    augment_cases(b, &mut cases, n)?;
    Ok(cases)
}

/// The paper's feature, hidden and (cheetah's, walker's) action sizes.
const F: usize = 50;
const H: usize = 1024;
const A: usize = 6;

/// The encoder's four convs, forward and backward.
fn conv_cases<B: BenchOps + 'static>(b: &mut B, cases: &mut Vec<Case<B>>, n: usize) -> Result<()> {
    // The encoder's four convs at 84 x 84 (9 -> 32 stride 2, then 32 -> 32 three times).
    let (mut c_in, mut h) = (9, 84);
    for (l, stride) in [2, 1, 1, 1].into_iter().enumerate() {
        let s = Conv2dShape {
            n,
            c_in,
            h,
            w: h,
            c_out: 32,
            stride,
        };
        let x = filled(b, s.x_len(), 60 + l as u32)?;
        let w = filled(b, s.w_len(), 70 + l as u32)?;
        let bias = filled(b, 32, 80)?;
        let y = filled(b, s.y_len(), 90)?;
        let dy = filled(b, s.y_len(), 91)?;
        let dx = filled(b, s.x_len(), 92)?;
        let dw = filled(b, s.w_len() + 32, 93)?;
        let shape = format!(
            "conv{} [{n},{c_in},{h},{h}] -> [{n},32,{o},{o}] s{stride}",
            l + 1,
            o = s.ho()
        );
        cases.push(Case {
            op: "conv2d_fwd",
            shape: shape.clone(),
            flops: s.flops(),
            bytes: None,
            run: Box::new(move |b: &mut B| {
                b.conv2d_fwd(Conv2dFwd {
                    x,
                    w,
                    b: bias,
                    y,
                    shape: s,
                    relu: true,
                })
            }),
        });
        // The first conv takes pixels, so the agent never asks for its input gradient.
        let dxo = (l > 0).then_some(dx);
        cases.push(Case {
            op: "conv2d_bwd",
            shape,
            flops: s.flops() * if l > 0 { 2.0 } else { 1.0 },
            bytes: None,
            run: Box::new(move |b: &mut B| {
                b.conv2d_bwd(Conv2dBwd {
                    x,
                    w,
                    dy,
                    dx: dxo,
                    dw: dw.slice(0, s.w_len()),
                    db: dw.slice(s.w_len(), 32),
                    shape: s,
                    acc: false,
                    mask: None,
                })
            }),
        });
        c_in = 32;
        h = s.ho();
    }
    Ok(())
}

/// The encoder fc, the hidden layer, a Q head's input; a column sum.
fn dense_cases<B: BenchOps + 'static>(b: &mut B, cases: &mut Vec<Case<B>>, n: usize) -> Result<()> {
    // Encoder fc at 84 x 84 (35 x 35 x 32 features), the critic's hidden layer, a Q head's input.
    linear_cases(b, cases, n, 32 * 35 * 35, F, "encoder_fc")?;
    linear_cases(b, cases, n, H, H, "hidden")?;
    linear_cases(b, cases, n, F + A, H, "q_in")?;
    {
        let x = filled(b, n * H, 8)?;
        let o = filled(b, H, 9)?;
        cases.push(mem_case(
            "sum_axes",
            format!("columns of [{n},{H}]"),
            (n * H) as f64,
            4.0 * (n * H + H) as f64,
            move |b: &mut B| {
                b.sum_axes(
                    x,
                    o,
                    Axes {
                        outer: n,
                        mid: H,
                        inner: 1,
                    },
                    1.0,
                    false,
                )
            },
        ));
    }
    Ok(())
}

/// ReLU and tanh on the largest activation.
fn activation_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
) -> Result<()> {
    // Activations on the first conv's output, the largest activation of the update.
    let act = n * 32 * 41 * 41;
    {
        let x = filled(b, act, 10)?;
        let y = filled(b, act, 11)?;
        let dy = filled(b, act, 12)?;
        let dx = filled(b, act, 13)?;
        let shape = format!("[{n},32,41,41]");
        let by = 8.0 * act as f64;
        cases.push(mem_case(
            "relu_fwd",
            shape.clone(),
            act as f64,
            by,
            move |b: &mut B| b.relu_fwd(x, y),
        ));
        cases.push(mem_case(
            "relu_bwd",
            shape.clone(),
            act as f64,
            1.5 * by,
            move |b: &mut B| b.relu_bwd(y, dy, dx, false),
        ));
        cases.push(mem_case(
            "tanh_fwd",
            shape,
            act as f64,
            by,
            move |b: &mut B| b.tanh_fwd(x, y),
        ));
    }
    Ok(())
}

/// LayerNorm and the auxiliary losses on [n, feature] rows.
fn feature_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
) -> Result<()> {
    {
        let x = filled(b, n * F, 14)?;
        let g = filled(b, F, 15)?;
        let bi = filled(b, F, 16)?;
        let y = filled(b, n * F, 17)?;
        let mean = filled(b, n, 18)?;
        let rstd = filled(b, n, 19)?;
        let dy = filled(b, n * F, 20)?;
        let dx = filled(b, n * F, 21)?;
        let dg = filled(b, 2 * F, 22)?;
        let by = 4.0 * (3 * n * F) as f64;
        cases.push(mem_case(
            "layernorm_fwd",
            format!("[{n},{F}]"),
            (8 * n * F) as f64,
            by,
            move |b: &mut B| {
                b.layernorm_fwd(LayerNormFwd {
                    x,
                    gain: g,
                    bias: bi,
                    y,
                    mean,
                    rstd,
                    n,
                    f: F,
                })
            },
        ));
        cases.push(mem_case(
            "layernorm_bwd",
            format!("[{n},{F}]"),
            (12 * n * F) as f64,
            by,
            move |b: &mut B| {
                b.layernorm_bwd(LayerNormBwd {
                    x,
                    gain: g,
                    mean,
                    rstd,
                    dy,
                    dx,
                    dgain: dg.slice(0, F),
                    dbias: dg.slice(F, F),
                    n,
                    f: F,
                    acc: false,
                })
            },
        ));
        let t = filled(b, n * F, 23)?;
        let loss = filled(b, 1, 24)?;
        cases.push(mem_case(
            "cosine_fwd",
            format!("[{n},{F}]"),
            (6 * n * F) as f64,
            8.0 * (n * F) as f64,
            move |b: &mut B| b.cosine_fwd(x, t, loss, n, F),
        ));
        cases.push(mem_case(
            "cosine_bwd",
            format!("[{n},{F}]"),
            (10 * n * F) as f64,
            12.0 * (n * F) as f64,
            move |b: &mut B| {
                b.cosine_bwd(CosineBwd {
                    p: x,
                    t,
                    scale: 1.0,
                    dp: dx,
                    n,
                    f: F,
                    acc: false,
                })
            },
        ));
        let w = filled(b, F * F, 25)?;
        let kw = filled(b, n * F, 26)?;
        let prob = filled(b, n * n, 27)?;
        let dl = filled(b, n * n, 28)?;
        let dlk = filled(b, n * F, 29)?;
        let dw = filled(b, F * F, 30)?;
        let sc = InfoNceScratch {
            kw,
            prob,
            dlogits: dl,
            dlk,
        };
        let fwd_flops = (2 * n * F * F + 2 * n * n * F + 4 * n * n) as f64;
        cases.push(Case {
            op: "infonce_fwd",
            shape: format!("[{n},{F}] w[{F},{F}]"),
            flops: fwd_flops,
            bytes: None,
            run: Box::new(move |b: &mut B| {
                b.infonce_fwd(InfoNceFwd {
                    q: x,
                    k: t,
                    w,
                    loss,
                    scratch: sc,
                    n,
                    f: F,
                })
            }),
        });
        cases.push(Case {
            op: "infonce_bwd",
            shape: format!("[{n},{F}] w[{F},{F}]"),
            flops: (2 * n * n * F * 2 + 2 * n * F * F) as f64,
            bytes: None,
            run: Box::new(move |b: &mut B| {
                b.infonce_bwd(InfoNceBwd {
                    q: x,
                    k: t,
                    w,
                    scratch: sc,
                    scale: 1.0,
                    dq: dx,
                    dw,
                    n,
                    f: F,
                    acc: false,
                })
            }),
        });
    }
    Ok(())
}

/// The critic's losses and target.
fn critic_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
) -> Result<()> {
    {
        let q = filled(b, n, 31)?;
        let t = filled(b, n, 32)?;
        let loss = filled(b, 1, 33)?;
        let dq = filled(b, n, 34)?;
        cases.push(mem_case(
            "mse_fwd",
            format!("[{n}]"),
            (3 * n) as f64,
            8.0 * n as f64,
            move |b: &mut B| b.mse_fwd(q, t, loss),
        ));
        cases.push(mem_case(
            "mse_bwd",
            format!("[{n}]"),
            (3 * n) as f64,
            12.0 * n as f64,
            move |b: &mut B| b.mse_bwd(q, t, 1.0, dq, false),
        ));
        let r = filled(b, n, 35)?;
        let nd = filled(b, n, 36)?;
        let lp = filled(b, n, 37)?;
        let la = filled(b, 1, 38)?;
        let y = filled(b, n, 39)?;
        cases.push(mem_case(
            "td_target",
            format!("[{n}]"),
            (6 * n) as f64,
            24.0 * n as f64,
            move |b: &mut B| {
                b.td_target(TdTarget {
                    r,
                    not_done: nd,
                    q1: q,
                    q2: t,
                    logp: lp,
                    log_alpha: la,
                    y,
                    discount: 0.99,
                })
            },
        ));
        cases.push(mem_case(
            "min2_fwd",
            format!("[{n}]"),
            n as f64,
            12.0 * n as f64,
            move |b: &mut B| b.min2_fwd(q, t, y),
        ));
    }
    Ok(())
}

/// The policy head, forward and backward.
fn policy_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
) -> Result<()> {
    {
        let x = filled(b, n * 2 * A, 40)?;
        let eps = filled(b, n * A, 41)?;
        let act = filled(b, n * A, 42)?;
        let lp = filled(b, n, 43)?;
        let mean = filled(b, n * A, 44)?;
        let da = filled(b, n * A, 45)?;
        let dlp = filled(b, n, 46)?;
        let dx = filled(b, n * 2 * A, 47)?;
        cases.push(mem_case(
            "policy_fwd",
            format!("[{n},{}]", 2 * A),
            (30 * n * A) as f64,
            4.0 * (5 * n * A) as f64,
            move |b: &mut B| {
                b.policy_fwd(PolicyFwd {
                    x,
                    eps,
                    action: act,
                    logp: lp,
                    mean_action: mean,
                    n,
                    a: A,
                })
            },
        ));
        cases.push(mem_case(
            "policy_bwd",
            format!("[{n},{}]", 2 * A),
            (40 * n * A) as f64,
            4.0 * (6 * n * A) as f64,
            move |b: &mut B| {
                b.policy_bwd(PolicyBwd {
                    x,
                    eps,
                    action: act,
                    daction: da,
                    dlogp: dlp,
                    dx,
                    n,
                    a: A,
                    acc: false,
                })
            },
        ));
    }
    Ok(())
}

/// Adam and EMA over the critic's parameters.
fn optim_cases<B: BenchOps + 'static>(b: &mut B, cases: &mut Vec<Case<B>>) -> Result<()> {
    {
        // The critic's parameters at 84 x 84: encoder (~1.97M) and two Q heads (~1.11M each).
        let len = 32 * 9 * 9
            + 3 * 32 * 32 * 9
            + 4 * 32
            + 32 * 35 * 35 * F
            + 3 * F
            + 2 * ((F + A) * H + H * H + H + 2 * H + 1);
        let p = filled(b, len, 48)?;
        let g = filled(b, len, 49)?;
        let m = filled(b, len, 50)?;
        let v = b.alloc(len, DType::F32)?.view();
        b.fill(v, 0.01)?;
        let t = filled(b, len, 51)?;
        let ranges = [Range {
            off: 0,
            len,
            value: 1e-3,
        }];
        let adam = AdamParams {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let bias = b.upload(&adam.bias(10))?.view();
        cases.push(mem_case(
            "adam",
            format!("{len} params"),
            (12 * len) as f64,
            28.0 * len as f64,
            move |b: &mut B| {
                b.adam(
                    AdamViews {
                        params: p,
                        grads: g,
                        m,
                        v,
                    },
                    &ranges,
                    adam,
                    bias,
                )
            },
        ));
        let tau = [Range {
            off: 0,
            len,
            value: 0.01,
        }];
        cases.push(mem_case(
            "ema",
            format!("{len} params"),
            (3 * len) as f64,
            12.0 * len as f64,
            move |b: &mut B| b.ema(p, t, &tau),
        ));
    }
    Ok(())
}

/// Crop and translate of a batch of frame stacks.
fn augment_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
) -> Result<()> {
    for (mode, out, label) in [
        (AugmentMode::Crop, 84, "crop 100->84"),
        (AugmentMode::Translate, 108, "translate 100->108"),
    ] {
        let s = AugmentShape {
            n,
            stack: 3,
            channels: 3,
            src: 100,
            out,
            mode,
        };
        let frames = (n * 3 + 3).max(4);
        let words = (frames * s.frame_bytes()).div_ceil(4);
        let fr = b.alloc(words, DType::U32)?.view();
        b.write_u32(
            fr,
            &(0..words as u32)
                .map(|i| i.wrapping_mul(2654435761))
                .collect::<Vec<_>>(),
        )?;
        let idx = b
            .upload_u32(&(0..(n * 3) as u32).collect::<Vec<_>>())?
            .view();
        let offs = b
            .upload_u32(
                &(0..(2 * n) as u32)
                    .map(|i| i % (s.max_offset() as u32 + 1))
                    .collect::<Vec<_>>(),
            )?
            .view();
        let o = b.alloc_f32(s.out_len())?.view();
        let len = s.out_len() as f64;
        cases.push(mem_case(
            "augment",
            format!("[{n},9,{out},{out}] {label}"),
            len,
            5.0 * len,
            move |b: &mut B| b.augment(FrameChunks::one(&fr), idx, offs, o, s),
        ));
    }
    Ok(())
}

/// Runs the cases whose op name or shape contains `filter` and returns one result each.
pub fn run_cases<B: Backend>(
    b: &mut B,
    cases: Vec<Case<B>>,
    filter: Option<&str>,
    samples: usize,
    adapter: &str,
    peak_gflops: f64,
) -> Result<Vec<OpResult>> {
    let backend = if b.describe().starts_with("gpu") {
        "gpu"
    } else {
        "cpu"
    };
    let mut out = Vec::new();
    for mut c in cases {
        if filter.is_some_and(|f| !c.op.contains(f) && !c.shape.contains(f)) {
            continue;
        }
        let ms = time_ms(b, samples, &mut c.run)?;
        let gflops = c.flops / ms / 1e6;
        out.push(OpResult {
            op: c.op.to_string(),
            shape: c.shape,
            backend: backend.to_string(),
            adapter: adapter.to_string(),
            median_ms: ms,
            gflops,
            peak_fraction: gflops / peak_gflops,
            gbps: c.bytes.map(|by| by / ms / 1e6),
        });
    }
    Ok(out)
}

/// The CPU's attainable fp32 rate: the best of 3 runs each of a few GEMM shapes (1024^3, and the
/// wide and deep kinds the networks have) on all threads, as the CPU backend runs them.
pub fn cpu_peak_gflops() -> f64 {
    [(1024, 1024, 1024), (128, 1024, 1024), (512, 512, 2048)]
        .into_iter()
        .map(|(m, n, k)| {
            let a = vec![0.5f32; m * k];
            let bm = vec![0.25f32; k * n];
            let mut c = vec![0.0f32; m * n];
            let s = MatmulShape {
                m,
                n,
                k,
                trans_a: false,
                trans_b: false,
            };
            (0..3)
                .map(|_| {
                    let t = Instant::now();
                    crate::backend::cpu::linear::matmul(&a, &bm, None, &mut c, s, false);
                    s.flops() / t.elapsed().as_secs_f64() / 1e9
                })
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}
