//! SAC's own ops: the squashed-Gaussian policy head, the clipped double-Q target, and augmentation.
use super::{check_dtype, check_f32, check_io, check_len, DType, View};
use crate::Result;

/// log_std is squashed into `[LOG_STD_MIN, LOG_STD_MAX]` as RAD does.
pub const LOG_STD_MIN: f32 = -10.0;
pub const LOG_STD_MAX: f32 = 2.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AugmentMode {
    /// An `out x out` window of the `src x src` frame at the offset.
    Crop,
    /// The `src x src` frame pasted into a zero `out x out` canvas at the offset.
    Translate,
}

/// Frames are `[channels, src, src]` uint8, packed four to a u32, stored one after another; sample `i`
/// stacks frames `idx[i * stack ..][..stack]` (oldest first) into `out[i, stack * channels, out, out]`,
/// offset `(offsets[2i], offsets[2i + 1])` = (row, column). `frames`, `idx` and `offsets` are u32
/// buffers; frame `f` starts at byte `f * channels * src * src` of the `frames` view, byte `b` being
/// `(frames[b / 4] >> 8 (b % 4)) & 255`. Offsets run `0..=src - out` (crop) or `0..=out - src`
/// (translate).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AugmentShape {
    pub n: usize,
    pub stack: usize,
    pub channels: usize,
    pub src: usize,
    pub out: usize,
    pub mode: AugmentMode,
}

pub trait RlOps {
    /// `x[n, 2a]` holds `(mu, log_std_raw)` per row. `log_std = MIN + (MAX - MIN)(tanh(raw) + 1) / 2`,
    /// `u = mu + exp(log_std) eps`, `action = tanh(u)`, `mean_action = tanh(mu)`,
    /// `logp = sum(-eps^2 / 2 - log_std) - a log(2 pi) / 2 - sum log(relu(1 - action^2) + 1e-6)`.
    #[allow(clippy::too_many_arguments)]
    fn policy_fwd(
        &mut self,
        x: View,
        eps: View,
        action: View,
        logp: View,
        mean_action: View,
        n: usize,
        a: usize,
    ) -> Result<()>;
    /// `dx (+)=` the gradient of `sum(daction * action) + sum(dlogp * logp)` with respect to `x`
    /// (eps held fixed, as in the reparameterisation trick).
    #[allow(clippy::too_many_arguments)]
    fn policy_bwd(
        &mut self,
        x: View,
        eps: View,
        action: View,
        daction: View,
        dlogp: View,
        dx: View,
        n: usize,
        a: usize,
        acc: bool,
    ) -> Result<()>;

    /// `out = min(q1, q2)` elementwise.
    fn min2_fwd(&mut self, q1: View, q2: View, out: View) -> Result<()>;
    /// The gradient goes to the smaller of the two (to `q1` on a tie, as `torch.min` does).
    fn min2_bwd(
        &mut self,
        q1: View,
        q2: View,
        dout: View,
        dq1: View,
        dq2: View,
        acc: bool,
    ) -> Result<()>;
    /// Soft TD target: `y = r + discount * not_done * (min(q1, q2) - exp(log_alpha) * logp)`.
    #[allow(clippy::too_many_arguments)]
    fn td_target(
        &mut self,
        r: View,
        not_done: View,
        q1: View,
        q2: View,
        logp: View,
        log_alpha: View,
        y: View,
        discount: f32,
    ) -> Result<()>;

    /// uint8 frames to f32 / 255 with per-sample crop or translate offsets (see `AugmentShape`).
    /// The CPU returns an error for a frame index or offset out of range; the GPU cannot see them
    /// without a read-back, so there the caller keeps them in range (the kernel clamps them, so bad
    /// ones give wrong values, never out-of-bounds reads).
    fn augment(
        &mut self,
        frames: View,
        idx: View,
        offsets: View,
        out: View,
        s: AugmentShape,
    ) -> Result<()>;
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn check_policy_fwd(
    x: View,
    eps: View,
    action: View,
    logp: View,
    mean_action: View,
    n: usize,
    a: usize,
) -> Result<()> {
    let op = "policy_fwd";
    check_len(op, "x", x, n * 2 * a)?;
    check_len(op, "eps", eps, n * a)?;
    check_len(op, "action", action, n * a)?;
    check_len(op, "logp", logp, n)?;
    check_len(op, "mean_action", mean_action, n * a)?;
    let outs = [
        ("action", action),
        ("logp", logp),
        ("mean_action", mean_action),
    ];
    let ins = [("x", x), ("eps", eps)];
    check_f32(op, &outs)?;
    check_f32(op, &ins)?;
    check_io(op, &ins, &outs)
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn check_policy_bwd(
    x: View,
    eps: View,
    action: View,
    daction: View,
    dlogp: View,
    dx: View,
    n: usize,
    a: usize,
) -> Result<()> {
    let op = "policy_bwd";
    check_len(op, "x", x, n * 2 * a)?;
    check_len(op, "eps", eps, n * a)?;
    check_len(op, "action", action, n * a)?;
    check_len(op, "daction", daction, n * a)?;
    check_len(op, "dlogp", dlogp, n)?;
    check_len(op, "dx", dx, n * 2 * a)?;
    let outs = [("dx", dx)];
    let ins = [
        ("x", x),
        ("eps", eps),
        ("action", action),
        ("daction", daction),
        ("dlogp", dlogp),
    ];
    check_f32(op, &outs)?;
    check_f32(op, &ins)?;
    check_io(op, &ins, &outs)
}

pub(crate) fn check_min2_fwd(q1: View, q2: View, out: View) -> Result<()> {
    let op = "min2_fwd";
    let n = q1.len;
    check_len(op, "q2", q2, n)?;
    check_len(op, "out", out, n)?;
    let outs = [("out", out)];
    let ins = [("q1", q1), ("q2", q2)];
    check_f32(op, &outs)?;
    check_f32(op, &ins)?;
    check_io(op, &ins, &outs)
}

pub(crate) fn check_min2_bwd(q1: View, q2: View, dout: View, dq1: View, dq2: View) -> Result<()> {
    let op = "min2_bwd";
    let n = q1.len;
    check_len(op, "q2", q2, n)?;
    check_len(op, "dout", dout, n)?;
    check_len(op, "dq1", dq1, n)?;
    check_len(op, "dq2", dq2, n)?;
    let outs = [("dq1", dq1), ("dq2", dq2)];
    let ins = [("q1", q1), ("q2", q2), ("dout", dout)];
    check_f32(op, &outs)?;
    check_f32(op, &ins)?;
    check_io(op, &ins, &outs)
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn check_td_target(
    r: View,
    not_done: View,
    q1: View,
    q2: View,
    logp: View,
    log_alpha: View,
    y: View,
) -> Result<()> {
    let op = "td_target";
    let n = r.len;
    check_len(op, "not_done", not_done, n)?;
    check_len(op, "q1", q1, n)?;
    check_len(op, "q2", q2, n)?;
    check_len(op, "logp", logp, n)?;
    check_len(op, "log_alpha", log_alpha, 1)?;
    check_len(op, "y", y, n)?;
    let outs = [("y", y)];
    let ins = [
        ("r", r),
        ("not_done", not_done),
        ("q1", q1),
        ("q2", q2),
        ("logp", logp),
        ("log_alpha", log_alpha),
    ];
    check_f32(op, &outs)?;
    check_f32(op, &ins)?;
    check_io(op, &ins, &outs)
}

impl AugmentShape {
    /// Bytes in one frame.
    pub fn frame_bytes(&self) -> usize {
        self.channels * self.src * self.src
    }
    /// The largest valid row or column offset.
    pub fn max_offset(&self) -> usize {
        match self.mode {
            AugmentMode::Crop => self.src.saturating_sub(self.out),
            AugmentMode::Translate => self.out.saturating_sub(self.src),
        }
    }
    /// Elements of the output.
    pub fn out_len(&self) -> usize {
        self.n * self.stack * self.channels * self.out * self.out
    }
}

/// The lengths and dtypes of an augment; returns how many whole frames `frames` holds. It reads no
/// data, so the frame indices and offsets themselves are the caller's to keep in range (the CPU
/// checks them, the GPU kernel clamps them).
pub(crate) fn check_augment(
    frames: View,
    idx: View,
    offsets: View,
    out: View,
    s: AugmentShape,
) -> Result<usize> {
    let op = "augment";
    check_dtype(op, "frames", frames, DType::U32)?;
    check_dtype(op, "idx", idx, DType::U32)?;
    check_dtype(op, "offsets", offsets, DType::U32)?;
    check_dtype(op, "out", out, DType::F32)?;
    crate::error::ensure(op, s.frame_bytes() > 0 && s.out > 0, || {
        format!("empty frame or output in {s:?}")
    })?;
    crate::error::ensure(
        op,
        match s.mode {
            AugmentMode::Crop => s.out <= s.src,
            AugmentMode::Translate => s.out >= s.src,
        },
        || format!("{:?} from {} to {}", s.mode, s.src, s.out),
    )?;
    check_len(op, "idx", idx, s.n * s.stack)?;
    check_len(op, "offsets", offsets, 2 * s.n)?;
    check_len(op, "out", out, s.out_len())?;
    let nframes = 4 * frames.len / s.frame_bytes();
    crate::error::ensure(op, nframes > 0 || s.n * s.stack == 0, || {
        format!(
            "frames holds {} bytes, less than one frame of {}",
            4 * frames.len,
            s.frame_bytes()
        )
    })?;
    Ok(nframes)
}
