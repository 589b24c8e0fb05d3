//! The RL ops at the agent's shapes: features and aux losses, critic targets, the policy, the
//! optimisers, the augmentation.
use super::*;
use crate::backend::Squash;

/// LayerNorm and (through `loss_cases`) the auxiliary losses on [n, feature] rows.
pub(super) fn feature_cases<B: BenchOps + 'static>(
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
        loss_cases(b, cases, n, x, dx)
    }
}

/// The auxiliary losses (cosine, InfoNCE) on [n, feature] rows, on LayerNorm's x and dx: the
/// losses only read x and write all of dx (acc off), so the shared buffers change no case.
fn loss_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
    x: View,
    dx: View,
) -> Result<()> {
    {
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
pub(super) fn critic_cases<B: BenchOps + 'static>(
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
pub(super) fn policy_cases<B: BenchOps + 'static>(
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
                    squash: Squash::Rad,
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
                    squash: Squash::Rad,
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
pub(super) fn optim_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
) -> Result<()> {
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
pub(super) fn augment_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
) -> Result<()> {
    for (mode, src, out, label) in [
        (AugmentMode::Crop, 100, 84, "crop 100->84"),
        (AugmentMode::Translate, 100, 108, "translate 100->108"),
        (AugmentMode::Shift, 84, 84, "shift 84->84"),
    ] {
        let s = AugmentShape {
            n,
            stack: 3,
            channels: 3,
            src,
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
