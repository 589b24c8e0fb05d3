//! SAC's own ops: the squashed-Gaussian policy head, the clipped double-Q target, augmentation,
//! replay sampling and noise (from the counter-based RNG of `random.rs`), and the temperature
//! (alpha) gradients.
use super::{check_dtype, check_f32, check_io, check_len, DType, View};
use crate::Result;

/// log_std is squashed into `[LOG_STD_MIN, LOG_STD_MAX]` as RAD does.
pub const LOG_STD_MIN: f32 = -10.0;
pub const LOG_STD_MAX: f32 = 2.0;
/// The tanh squash's correction `log(relu(1 - action^2) + SQUASH_EPS)` (RAD's 1e-6).
pub const SQUASH_EPS: f64 = 1e-6;

/// How `policy_fwd` writes the tanh squash's log-determinant `log(1 - tanh(u)^2)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Squash {
    /// RAD's and CURL's `log(relu(1 - action^2) + SQUASH_EPS)`: bounded below by
    /// `log(SQUASH_EPS)` per dimension once the action saturates.
    Rad,
    /// DrQ's (PyTorch's `TanhTransform`): `2 (log 2 - |u| - log(1 + exp(-2 |u|)))`, exact for every u.
    Exact,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AugmentMode {
    /// An `out x out` window of the `src x src` frame at the offset.
    Crop,
    /// The `src x src` frame pasted into a zero `out x out` canvas at the offset.
    Translate,
    /// DrQ's random shift: the frame padded by [`SHIFT_PAD`] on each side by repeating its edge
    /// pixels, and an `src x src` window of that at the offset (`out = src`).
    Shift,
}

/// Pixels a crop removes from the rendered side (offsets uniform in `0..=16`).
pub const CROP_MARGIN: usize = 16;
/// Pixels translate adds to the rendered side (offsets uniform in `0..=8`).
pub const TRANSLATE_PAD: usize = 8;
/// Pixels shift pads each side with (offsets uniform in `0..=8`; 4 is the frame itself).
pub const SHIFT_PAD: usize = 4;

impl AugmentMode {
    /// The augmented side (the encoder's input) of a rendered side `image`: `image - 16` (crop),
    /// `image + 8` (translate) or `image` (shift). The one place this geometry is written.
    pub fn out_size(self, image: usize) -> usize {
        match self {
            AugmentMode::Crop => image.saturating_sub(CROP_MARGIN),
            AugmentMode::Translate => image + TRANSLATE_PAD,
            AugmentMode::Shift => image,
        }
    }

    /// The offset of the centre view (acting, evaluation, the aux loss's centre targets): half
    /// the offset range, 8 for crop (at most half the image), 4 for translate and for shift (the
    /// frame itself).
    pub fn center_offset(self, image: usize) -> u32 {
        match self {
            AugmentMode::Crop => (CROP_MARGIN / 2).min(image / 2) as u32,
            AugmentMode::Translate => (TRANSLATE_PAD / 2) as u32,
            AugmentMode::Shift => SHIFT_PAD as u32,
        }
    }

    /// Whether a next observation reuses its observation's offsets (translate, as RAD does); crop
    /// and shift draw them independently (RAD's crop, DrQ's shift).
    pub fn shares_offsets(self) -> bool {
        self == AugmentMode::Translate
    }
}

/// A frame store in chunks, each its own buffer (no device binds more than 2 GiB, WebGPU's
/// defaults 128 MiB): chunk `c` holds frame ids `c * per_chunk ..`, as many frames as its view
/// holds (at most `per_chunk`), no frame straddling two chunks. Every view is u32; frame ids are u32.
#[derive(Clone, Copy, Debug)]
pub struct FrameChunks<'a> {
    pub chunks: &'a [View],
    pub per_chunk: usize,
}

impl<'a> FrameChunks<'a> {
    /// A store of one buffer: frame `f` at byte `f * frame_bytes` of `v`.
    pub fn one(v: &'a View) -> Self {
        Self {
            chunks: std::slice::from_ref(v),
            per_chunk: usize::MAX,
        }
    }

    /// Chunk `c`'s first frame id.
    pub fn first(&self, c: usize) -> usize {
        c.saturating_mul(self.per_chunk)
    }
}

/// Frames are `[channels, src, src]` uint8, packed four to a u32, each starting on a whole word
/// (`frame_words` apart); sample `i`
/// stacks frames `idx[i * stack ..][..stack]` (oldest first) into `out[i, stack * channels, out, out]`,
/// offset `(offsets[2i], offsets[2i + 1])` = (row, column). `frames`, `idx` and `offsets` are u32
/// buffers; frame `f` starts at byte `4 f ceil(channels src src / 4)` of its chunk, byte `b` being
/// `(frames[b / 4] >> 8 (b % 4)) & 255`. Offsets run `0..=src - out` (crop), `0..=out - src`
/// (translate) or `0..=2 SHIFT_PAD` (shift, whose source row of output row `y` is
/// `clamp(y + offset - SHIFT_PAD, 0, src - 1)`, and likewise for columns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AugmentShape {
    pub n: usize,
    pub stack: usize,
    pub channels: usize,
    pub src: usize,
    pub out: usize,
    pub mode: AugmentMode,
}

/// `policy_fwd`: `x[n, 2a]` holds `(mu, log_std_raw)` per row.
/// `log_std = MIN + (MAX - MIN)(tanh(raw) + 1) / 2`, `u = mu + exp(log_std) eps`,
/// `action = tanh(u)`, `mean_action = tanh(mu)`,
/// `logp = sum(-eps^2 / 2 - log_std) - a log(2 pi) / 2 - sum log(relu(1 - action^2) + 1e-6)`
/// (the last sum as `squash` says).
/// `I` / `O` are the input and output tensors: views for the trait, slices for the CPU kernel.
#[derive(Clone, Copy, Debug)]
pub struct PolicyFwd<I = View, O = View> {
    pub x: I,
    pub eps: I,
    pub action: O,
    pub logp: O,
    pub mean_action: O,
    pub n: usize,
    pub a: usize,
    pub squash: Squash,
}

/// `policy_bwd`: `dx (+)=` the gradient of `sum(daction * action) + sum(dlogp * logp)` with
/// respect to `x` (eps held fixed, as in the reparameterisation trick); `action` is the forward's.
#[derive(Clone, Copy, Debug)]
pub struct PolicyBwd<I = View, O = View> {
    pub x: I,
    pub eps: I,
    pub action: I,
    pub daction: I,
    pub dlogp: I,
    pub dx: O,
    pub n: usize,
    pub a: usize,
    pub squash: Squash,
    pub acc: bool,
}

/// `min2_bwd`: the gradient of `min(q1, q2)` goes to the smaller of the two (to `q1` on a tie,
/// as `torch.min` does): `dq1 (+)= dout` where q1 is the minimum, `dq2 (+)= dout` elsewhere.
#[derive(Clone, Copy, Debug)]
pub struct Min2Bwd {
    pub q1: View,
    pub q2: View,
    pub dout: View,
    pub dq1: View,
    pub dq2: View,
    pub acc: bool,
}

/// `temperature`: SAC's temperature pieces from the policy's `logp[n]`, with
/// `alpha = exp(log_alpha[0])`: `dlogp[i] = alpha / n` (the gradient of the actor's
/// `mean(alpha logp)`, alpha held fixed), `entropy[0] = -mean(logp)`, and
/// `dlog_alpha[0] = alpha (entropy - target_entropy)` (the gradient of
/// `mean(alpha (-logp - target_entropy))` with respect to `log_alpha`). The mean is a fixed-order
/// reduction (no atomics): the same bits every run. `n` must be at least 1.
#[derive(Clone, Copy, Debug)]
pub struct Temperature {
    pub logp: View,
    pub log_alpha: View,
    pub target_entropy: f32,
    pub dlogp: View,
    pub dlog_alpha: View,
    pub entropy: View,
}

/// `td_target`: the soft TD target
/// `y = r + discount * not_done * (min(q1, q2) - exp(log_alpha) * logp)`, all of length n but
/// `log_alpha[1]`.
#[derive(Clone, Copy, Debug)]
pub struct TdTarget<I = View, O = View> {
    pub r: I,
    pub not_done: I,
    pub q1: I,
    pub q2: I,
    pub logp: I,
    pub log_alpha: I,
    pub y: O,
    pub discount: f32,
}

/// `sample_batch`: draws a replay minibatch (see [`SampleShape`] and [`draw`]). `key` is u32
/// `[seed, counter, size]` in device memory, so the dispatch's parameters stay the same from one
/// update to the next and nothing but those 12 bytes goes up per draw. Transition `t` has frame
/// ids `table[t (S + 1) ..][..S + 1]` (S = `stack`): its observation stacks the first S, its next
/// observation the last S. For sample `i`, `t = draw(seed, counter, 0, i) % size`;
/// `idx_obs[i S + j] = table[t (S + 1) + j]`, `idx_next[i S + j] = table[t (S + 1) + 1 + j]`,
/// `act_out[i, ..] = actions[t, ..]`, `rew_out[i] = rewards[t]`;
/// `offs_obs[2i + k] = draw(seed, counter, 1, 2i + k) % (max_off + 1)` (k = 0 row, 1 column), and
/// `offs_next` the same as `offs_obs` if `same_offsets`, else the same formula with stream 2.
/// The capacity is `rewards.len()`; `size` (the filled transitions) must be in `1..=capacity`:
/// the CPU returns an error otherwise, the GPU (which cannot see it without a read-back) clamps
/// it into that range. `table`, the idx and the offset views are u32; `idx_*` and `offs_*` feed
/// `augment` directly.
#[derive(Clone, Copy, Debug)]
pub struct SampleBatch {
    pub key: View,
    pub table: View,
    pub actions: View,
    pub rewards: View,
    pub idx_obs: View,
    pub idx_next: View,
    pub offs_obs: View,
    pub offs_next: View,
    pub act_out: View,
    pub rew_out: View,
    pub shape: SampleShape,
}

pub trait RlOps {
    /// The squashed-Gaussian policy head (see [`PolicyFwd`]).
    fn policy_fwd(&mut self, p: PolicyFwd) -> Result<()>;
    /// Its gradient (see [`PolicyBwd`]).
    fn policy_bwd(&mut self, p: PolicyBwd) -> Result<()>;

    /// `out = min(q1, q2)` elementwise.
    fn min2_fwd(&mut self, q1: View, q2: View, out: View) -> Result<()>;
    /// Its gradient (see [`Min2Bwd`]).
    fn min2_bwd(&mut self, p: Min2Bwd) -> Result<()>;
    /// The soft TD target (see [`TdTarget`]).
    fn td_target(&mut self, p: TdTarget) -> Result<()>;

    /// uint8 frames to f32 / 255 with per-sample crop or translate offsets (see `AugmentShape`),
    /// from a store in chunks (see `FrameChunks`). The CPU returns an error for a frame index or
    /// offset out of range; the GPU cannot see them without a read-back, so there the caller keeps
    /// them in range (the kernel clamps offsets and reads a frame that no chunk holds as zeros, so
    /// bad ones give wrong values, never out-of-bounds reads).
    fn augment(
        &mut self,
        frames: FrameChunks,
        idx: View,
        offsets: View,
        out: View,
        s: AugmentShape,
    ) -> Result<()>;

    /// Draws a replay minibatch (see [`SampleBatch`]).
    fn sample_batch(&mut self, p: SampleBatch) -> Result<()>;

    /// Standard normal noise: `out[j] = randn_value(seed, counter, stream, j)` (Box-Muller of two
    /// `draw`s; see `randn_value`), `key` being u32 `[seed, counter]` in device memory (as for
    /// `sample_batch`). CPU and GPU agree to float rounding.
    fn randn(&mut self, key: View, stream: u32, out: View) -> Result<()>;

    /// Uniform integers: `out[j] = draw(seed, counter, stream, j) % range` (see `draw`), `key`
    /// being u32 `[seed, counter]` in device memory and `out` u32; `range` in `1..=u32::MAX`. The
    /// augmentation offsets of a batch's extra views. CPU and GPU agree exactly.
    fn randint(&mut self, key: View, stream: u32, out: View, range: u32) -> Result<()>;

    /// SAC's temperature pieces (see [`Temperature`]).
    fn temperature(&mut self, p: Temperature) -> Result<()>;
}

/// The shape of a `sample_batch`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleShape {
    /// Batch size.
    pub n: usize,
    /// Frames per observation; table rows hold `stack + 1` frame ids.
    pub stack: usize,
    /// Action dimension.
    pub a: usize,
    /// Offsets are uniform in `0..=max_off` per axis (`AugmentShape::max_offset`); below `u32::MAX`.
    pub max_off: u32,
    /// true: the next observation takes the observation's offsets (translate); false: independent
    /// draws (crop).
    pub same_offsets: bool,
}

impl PolicyFwd {
    /// Lengths, dtypes and buffer rules.
    pub fn check(&self) -> Result<()> {
        let op = "policy_fwd";
        let (n, a) = (self.n, self.a);
        check_len(op, "x", self.x, n * 2 * a)?;
        check_len(op, "eps", self.eps, n * a)?;
        check_len(op, "action", self.action, n * a)?;
        check_len(op, "logp", self.logp, n)?;
        check_len(op, "mean_action", self.mean_action, n * a)?;
        let outs = [
            ("action", self.action),
            ("logp", self.logp),
            ("mean_action", self.mean_action),
        ];
        let ins = [("x", self.x), ("eps", self.eps)];
        check_f32(op, &outs)?;
        check_f32(op, &ins)?;
        check_io(op, &ins, &outs)
    }
}

impl PolicyBwd {
    /// Lengths, dtypes and buffer rules.
    pub fn check(&self) -> Result<()> {
        let op = "policy_bwd";
        let (n, a) = (self.n, self.a);
        check_len(op, "x", self.x, n * 2 * a)?;
        check_len(op, "eps", self.eps, n * a)?;
        check_len(op, "action", self.action, n * a)?;
        check_len(op, "daction", self.daction, n * a)?;
        check_len(op, "dlogp", self.dlogp, n)?;
        check_len(op, "dx", self.dx, n * 2 * a)?;
        let outs = [("dx", self.dx)];
        let ins = [
            ("x", self.x),
            ("eps", self.eps),
            ("action", self.action),
            ("daction", self.daction),
            ("dlogp", self.dlogp),
        ];
        check_f32(op, &outs)?;
        check_f32(op, &ins)?;
        check_io(op, &ins, &outs)
    }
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

impl Min2Bwd {
    pub fn check(&self) -> Result<()> {
        let Min2Bwd {
            q1,
            q2,
            dout,
            dq1,
            dq2,
            ..
        } = *self;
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
}

impl TdTarget {
    /// Lengths, dtypes and buffer rules.
    pub fn check(&self) -> Result<()> {
        let op = "td_target";
        let n = self.r.len;
        check_len(op, "not_done", self.not_done, n)?;
        check_len(op, "q1", self.q1, n)?;
        check_len(op, "q2", self.q2, n)?;
        check_len(op, "logp", self.logp, n)?;
        check_len(op, "log_alpha", self.log_alpha, 1)?;
        check_len(op, "y", self.y, n)?;
        let outs = [("y", self.y)];
        let ins = [
            ("r", self.r),
            ("not_done", self.not_done),
            ("q1", self.q1),
            ("q2", self.q2),
            ("logp", self.logp),
            ("log_alpha", self.log_alpha),
        ];
        check_f32(op, &outs)?;
        check_f32(op, &ins)?;
        check_io(op, &ins, &outs)
    }
}

impl AugmentShape {
    /// Bytes in one frame.
    pub fn frame_bytes(&self) -> usize {
        self.channels * self.src * self.src
    }
    /// Words from one frame's start to the next's (frames start on whole words).
    pub fn frame_words(&self) -> usize {
        self.frame_bytes().div_ceil(4)
    }
    /// The largest valid row or column offset.
    pub fn max_offset(&self) -> usize {
        match self.mode {
            AugmentMode::Crop => self.src.saturating_sub(self.out),
            AugmentMode::Translate => self.out.saturating_sub(self.src),
            AugmentMode::Shift => 2 * SHIFT_PAD,
        }
    }
    /// Elements of the output.
    pub fn out_len(&self) -> usize {
        self.n * self.stack * self.channels * self.out * self.out
    }
}

/// A draw's key: `len` u32 words.
pub(crate) fn check_key(op: &'static str, key: View, len: usize) -> Result<()> {
    check_dtype(op, "key", key, DType::U32)?;
    check_len(op, "key", key, len)
}

/// `size` (read from the key on the CPU) in `1..=capacity` (`rewards.len()`).
pub(crate) fn check_sample_size(size: u32, rewards: View) -> Result<()> {
    let cap = rewards.len;
    crate::error::ensure("sample_batch", size >= 1 && size as usize <= cap, || {
        format!("size {size} is not in 1..={cap} (the capacity, rewards.len)")
    })
}

impl SampleBatch {
    /// Lengths, dtypes and buffer rules (the size in the key is the backend's to check).
    pub fn check(&self) -> Result<()> {
        let op = "sample_batch";
        let s = self.shape;
        let cap = self.rewards.len;
        check_key(op, self.key, 3)?;
        crate::error::ensure(op, s.stack >= 1, || format!("stack 0 in {s:?}"))?;
        crate::error::ensure(op, s.max_off < u32::MAX, || {
            format!("max_off {} leaves no range", s.max_off)
        })?;
        check_len(op, "table", self.table, cap * (s.stack + 1))?;
        check_len(op, "actions", self.actions, cap * s.a)?;
        check_len(op, "idx_obs", self.idx_obs, s.n * s.stack)?;
        check_len(op, "idx_next", self.idx_next, s.n * s.stack)?;
        check_len(op, "offs_obs", self.offs_obs, 2 * s.n)?;
        check_len(op, "offs_next", self.offs_next, 2 * s.n)?;
        check_len(op, "act_out", self.act_out, s.n * s.a)?;
        check_len(op, "rew_out", self.rew_out, s.n)?;
        let u32s = [
            ("table", self.table),
            ("idx_obs", self.idx_obs),
            ("idx_next", self.idx_next),
            ("offs_obs", self.offs_obs),
            ("offs_next", self.offs_next),
        ];
        for (name, v) in u32s {
            check_dtype(op, name, v, DType::U32)?;
        }
        let ins = [
            ("key", self.key),
            ("table", self.table),
            ("actions", self.actions),
            ("rewards", self.rewards),
        ];
        let outs = [
            ("idx_obs", self.idx_obs),
            ("idx_next", self.idx_next),
            ("offs_obs", self.offs_obs),
            ("offs_next", self.offs_next),
            ("act_out", self.act_out),
            ("rew_out", self.rew_out),
        ];
        let f32s = [
            ("actions", self.actions),
            ("rewards", self.rewards),
            ("act_out", self.act_out),
            ("rew_out", self.rew_out),
        ];
        check_f32(op, &f32s)?;
        check_io(op, &ins, &outs)
    }
}

pub(crate) fn check_randint(key: View, out: View, range: u32) -> Result<()> {
    check_key("randint", key, 2)?;
    check_dtype("randint", "out", out, DType::U32)?;
    crate::error::ensure("randint", range >= 1, || "range is 0".into())?;
    check_io("randint", &[("key", key)], &[("out", out)])
}

pub(crate) fn check_randn(key: View, out: View) -> Result<()> {
    check_key("randn", key, 2)?;
    check_dtype("randn", "out", out, DType::F32)?;
    check_io("randn", &[("key", key)], &[("out", out)])
}

impl Temperature {
    pub fn check(&self) -> Result<()> {
        let Temperature {
            logp,
            log_alpha,
            dlogp,
            dlog_alpha,
            entropy,
            ..
        } = *self;
        let op = "temperature";
        let n = logp.len;
        crate::error::ensure(op, n >= 1, || "logp is empty".into())?;
        check_len(op, "log_alpha", log_alpha, 1)?;
        check_len(op, "dlogp", dlogp, n)?;
        check_len(op, "dlog_alpha", dlog_alpha, 1)?;
        check_len(op, "entropy", entropy, 1)?;
        let ins = [("logp", logp), ("log_alpha", log_alpha)];
        let outs = [
            ("dlogp", dlogp),
            ("dlog_alpha", dlog_alpha),
            ("entropy", entropy),
        ];
        check_f32(op, &ins)?;
        check_f32(op, &outs)?;
        check_io(op, &ins, &outs)
    }
}

/// The lengths and dtypes of an augment; returns how many whole frames each chunk holds. It reads no
/// data, so the frame indices and offsets themselves are the caller's to keep in range (the CPU
/// checks them, the GPU kernel clamps them).
pub(crate) fn check_augment(
    frames: FrameChunks,
    idx: View,
    offsets: View,
    out: View,
    s: AugmentShape,
) -> Result<Vec<usize>> {
    let op = "augment";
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
            AugmentMode::Shift => s.out == s.src,
        },
        || format!("{:?} from {} to {}", s.mode, s.src, s.out),
    )?;
    check_len(op, "idx", idx, s.n * s.stack)?;
    check_len(op, "offsets", offsets, 2 * s.n)?;
    check_len(op, "out", out, s.out_len())?;
    crate::error::ensure(
        op,
        !frames.chunks.is_empty() && frames.per_chunk > 0,
        || "a frame store of no chunks".into(),
    )?;
    let mut counts = Vec::with_capacity(frames.chunks.len());
    for (c, v) in frames.chunks.iter().enumerate() {
        check_dtype(op, "frames", *v, DType::U32)?;
        let nframes = v.len / s.frame_words();
        crate::error::ensure(op, nframes > 0 || s.n * s.stack == 0, || {
            format!(
                "frames chunk {c} holds {} bytes, less than one frame of {}",
                4 * v.len,
                s.frame_bytes()
            )
        })?;
        crate::error::ensure(op, nframes <= frames.per_chunk, || {
            format!(
                "frames chunk {c} holds {nframes} frames, more than per_chunk {}",
                frames.per_chunk
            )
        })?;
        counts.push(nframes);
    }
    for (name, v) in [("idx", idx), ("offsets", offsets)] {
        check_io(op, &[(name, v)], &[("out", out)])?;
    }
    for (c, v) in frames.chunks.iter().enumerate() {
        crate::error::ensure(op, v.buf != out.buf, || {
            format!("output out shares a buffer with frames chunk {c}")
        })?;
    }
    Ok(counts)
}
