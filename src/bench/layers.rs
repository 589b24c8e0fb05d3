//! The layers' ops at the agent's shapes: matmuls, convolutions, dense heads, activations.
use super::*;

pub(super) fn linear_cases<B: Backend + LinearOps + 'static>(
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

/// The encoder's four convs, forward and backward.
pub(super) fn conv_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
) -> Result<()> {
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
pub(super) fn dense_cases<B: BenchOps + 'static>(
    b: &mut B,
    cases: &mut Vec<Case<B>>,
    n: usize,
) -> Result<()> {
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
pub(super) fn activation_cases<B: BenchOps + 'static>(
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
