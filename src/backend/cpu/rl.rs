//! SAC's ops on the CPU: the squashed-Gaussian policy head, min2 and the TD target, augmentation,
//! replay sampling, noise and the temperature gradients.
use super::{store, CpuBackend, Scalar};
use crate::backend::rl::Squash;
use crate::backend::rl::{
    check_augment, check_min2_fwd, check_randint, check_randn, check_sample_size,
};
use crate::backend::{
    draw, randn_value, stream, AugmentMode, AugmentShape, FrameChunks, Min2Bwd, PolicyBwd,
    PolicyFwd, RlOps, SampleBatch, SampleShape, TdTarget, Temperature, View, LOG_STD_MAX,
    LOG_STD_MIN, SHIFT_PAD, SQUASH_EPS,
};
use crate::{Error, Result};

fn squash_log_std<T: Scalar>(raw: T) -> (T, T) {
    let t = raw.tanh();
    let (lo, hi) = (T::lit(LOG_STD_MIN as f64), T::lit(LOG_STD_MAX as f64));
    (lo + T::lit(0.5) * (hi - lo) * (t + T::one()), t)
}

/// `x[n, 2a] = (mu | log_std_raw)` to the action, its log-probability and the mean action.
pub fn policy_fwd<T: Scalar>(p: PolicyFwd<&[T], &mut [T]>) {
    let PolicyFwd {
        x,
        eps,
        action,
        logp,
        mean_action,
        n,
        a,
        squash,
    } = p;
    let half_log_2pi = T::lit(0.5 * (2.0 * std::f64::consts::PI).ln());
    let ln2 = T::lit(std::f64::consts::LN_2);
    for i in 0..n {
        let xr = &x[i * 2 * a..(i + 1) * 2 * a];
        let mut lp = -T::lit(a as f64) * half_log_2pi;
        for j in 0..a {
            let mu = xr[j];
            let (ls, _) = squash_log_std(xr[a + j]);
            let e = eps[i * a + j];
            let u = mu + ls.exp() * e;
            let act = u.tanh();
            let log_det = match squash {
                Squash::Rad => ((T::one() - act * act).max(T::zero()) + T::lit(SQUASH_EPS)).ln(),
                Squash::Exact => {
                    let au = u.abs();
                    T::lit(2.0) * (ln2 - au - (T::lit(-2.0) * au).exp().ln_1p())
                }
            };
            lp = lp - T::lit(0.5) * e * e - ls - log_det;
            action[i * a + j] = act;
            mean_action[i * a + j] = mu.tanh();
        }
        logp[i] = lp;
    }
}

/// `dx (+)=` the gradient of `sum(daction * action) + sum(dlogp * logp)`, eps fixed; `action` is the
/// forward's.
pub fn policy_bwd<T: Scalar>(p: PolicyBwd<&[T], &mut [T]>) {
    let PolicyBwd {
        x,
        eps,
        action,
        daction,
        dlogp,
        dx,
        n,
        a,
        acc,
        squash,
    } = p;
    let half_range = T::lit(0.5 * (LOG_STD_MAX - LOG_STD_MIN) as f64);
    for i in 0..n {
        let dl = dlogp[i];
        for j in 0..a {
            let (ls, t) = squash_log_std(x[i * 2 * a + a + j]);
            let e = eps[i * a + j];
            let act = action[i * a + j];
            let q = T::one() - act * act;
            let g_u = match squash {
                Squash::Rad => {
                    let mut g_act = daction[i * a + j];
                    // d/d act of -log(relu(1 - act^2) + eps); relu's gradient is 0 at and below 0.
                    if q > T::zero() {
                        g_act = g_act + dl * T::lit(2.0) * act / (q + T::lit(SQUASH_EPS));
                    }
                    g_act * q
                }
                // d/du of -log(1 - tanh(u)^2) is 2 tanh(u).
                Squash::Exact => daction[i * a + j] * q + dl * T::lit(2.0) * act,
            };
            let g_ls = g_u * ls.exp() * e - dl;
            let g_raw = g_ls * half_range * (T::one() - t * t);
            store(&mut dx[i * 2 * a + j], g_u, acc);
            store(&mut dx[i * 2 * a + a + j], g_raw, acc);
        }
    }
}

/// Which of the two gets the gradient: q1 on a tie, as `torch.min` does.
fn first_is_min<T: Scalar>(q1: T, q2: T) -> bool {
    q1 <= q2
}

pub fn min2_fwd<T: Scalar>(q1: &[T], q2: &[T], out: &mut [T]) {
    for ((o, &a), &b) in out.iter_mut().zip(q1).zip(q2) {
        *o = if first_is_min(a, b) { a } else { b };
    }
}

pub fn min2_bwd<T: Scalar>(
    q1: &[T],
    q2: &[T],
    dout: &[T],
    dq1: &mut [T],
    dq2: &mut [T],
    acc: bool,
) {
    for i in 0..q1.len() {
        let first = first_is_min(q1[i], q2[i]);
        let (g1, g2) = if first {
            (dout[i], T::zero())
        } else {
            (T::zero(), dout[i])
        };
        store(&mut dq1[i], g1, acc);
        store(&mut dq2[i], g2, acc);
    }
}

/// `y = r + discount * not_done * (min(q1, q2) - exp(log_alpha[0]) * logp)`.
pub fn td_target<T: Scalar>(p: TdTarget<&[T], &mut [T]>) {
    let TdTarget {
        r,
        not_done,
        q1,
        q2,
        logp,
        log_alpha,
        y,
        discount,
    } = p;
    let discount = T::lit(discount as f64);
    let alpha = log_alpha[0].exp();
    for i in 0..r.len() {
        let m = if first_is_min(q1[i], q2[i]) {
            q1[i]
        } else {
            q2[i]
        };
        y[i] = r[i] + discount * not_done[i] * (m - alpha * logp[i]);
    }
}

/// Byte `b` of a buffer of u32 words holding bytes little-endian.
pub fn byte_at(words: &[u32], b: usize) -> u8 {
    (words[b / 4] >> (8 * (b % 4))) as u8
}

/// Gathers frames `idx` (stacked per sample) into `out` as f32 / 255, cropped or translated by
/// `offsets`; frame `f` is in `chunks[f / per_chunk]` at frame `f % per_chunk` (see
/// `FrameChunks`). An index or offset out of range is an error and leaves `out` unwritten.
pub fn augment<T: Scalar>(
    chunks: &[&[u32]],
    per_chunk: usize,
    idx: &[u32],
    offsets: &[u32],
    out: &mut [T],
    s: AugmentShape,
) -> Result<()> {
    let fw = s.frame_words().max(1);
    let bad = |msg: String| Error::Shape { op: "augment", msg };
    let locate = |f: u32| -> Option<(&[u32], usize)> {
        let (c, local) = (f as usize / per_chunk, f as usize % per_chunk);
        let chunk = chunks.get(c)?;
        (local < chunk.len() / fw).then_some((*chunk, 4 * local * fw))
    };
    if let Some((k, &f)) = idx.iter().enumerate().find(|(_, &f)| locate(f).is_none()) {
        let total: usize = chunks.iter().map(|c| c.len() / fw).sum();
        return Err(bad(format!(
            "frame index {f} (idx[{k}]) is in no chunk of the {total} frames"
        )));
    }
    let maxo = s.max_offset();
    if let Some((k, &o)) = offsets.iter().enumerate().find(|(_, &o)| o as usize > maxo) {
        return Err(bad(format!(
            "offset {o} (offsets[{k}]) is past {maxo} for {:?} {} -> {}",
            s.mode, s.src, s.out
        )));
    }
    let (src, o) = (s.src, s.out);
    let full = T::lit(255.0);
    let plane = o * o;
    for i in 0..s.n {
        let (row, col) = (offsets[2 * i] as usize, offsets[2 * i + 1] as usize);
        for k in 0..s.stack {
            let (frames, base) = locate(idx[i * s.stack + k]).expect("checked above");
            for c in 0..s.channels {
                let dst = &mut out[((i * s.stack + k) * s.channels + c) * plane..][..plane];
                let chan = base + c * src * src;
                for y in 0..o {
                    for x in 0..o {
                        let v = match s.mode {
                            AugmentMode::Crop => {
                                Some(byte_at(frames, chan + (y + row) * src + x + col))
                            }
                            AugmentMode::Translate => {
                                let inside =
                                    (row..row + src).contains(&y) && (col..col + src).contains(&x);
                                inside.then(|| byte_at(frames, chan + (y - row) * src + x - col))
                            }
                            AugmentMode::Shift => {
                                let at = |v: usize, o: usize| {
                                    (v + o).saturating_sub(SHIFT_PAD).min(src - 1)
                                };
                                Some(byte_at(frames, chan + at(y, row) * src + at(x, col)))
                            }
                        };
                        dst[y * o + x] = v.map_or(T::zero(), |b| T::lit(b as f64) / full);
                    }
                }
            }
        }
    }
    Ok(())
}

/// What a minibatch is drawn from: the key's words and the replay's tensors.
pub struct Draw<'a, T> {
    pub seed: u32,
    pub counter: u32,
    pub size: u32,
    pub table: &'a [u32],
    pub actions: &'a [T],
    pub rewards: &'a [T],
}

/// The sampled batch, written by `sample_batch`.
pub struct SampledBatch<'a, T> {
    pub idx_obs: &'a mut [u32],
    pub idx_next: &'a mut [u32],
    pub offs_obs: &'a mut [u32],
    pub offs_next: &'a mut [u32],
    pub act_out: &'a mut [T],
    pub rew_out: &'a mut [T],
}

/// A replay minibatch (see `SampleBatch`): transitions `draw(seed, counter, 0, i) % size`,
/// their frame ids, actions and rewards gathered, and augmentation offsets drawn from streams 1 and 2.
pub fn sample_batch<T: Scalar>(d: Draw<T>, out: SampledBatch<T>, s: SampleShape) {
    let (st, a) = (s.stack, s.a);
    let range = s.max_off + 1;
    let (seed, counter) = (d.seed, d.counter);
    for i in 0..s.n {
        let t = (draw(seed, counter, stream::TRANSITION, i as u32) % d.size) as usize;
        let row = &d.table[t * (st + 1)..(t + 1) * (st + 1)];
        out.idx_obs[i * st..(i + 1) * st].copy_from_slice(&row[..st]);
        out.idx_next[i * st..(i + 1) * st].copy_from_slice(&row[1..]);
        out.act_out[i * a..(i + 1) * a].copy_from_slice(&d.actions[t * a..(t + 1) * a]);
        out.rew_out[i] = d.rewards[t];
        for k in 2 * i..2 * i + 2 {
            let o = draw(seed, counter, stream::OFFSETS_OBS, k as u32) % range;
            out.offs_obs[k] = o;
            out.offs_next[k] = if s.same_offsets {
                o
            } else {
                draw(seed, counter, stream::OFFSETS_NEXT, k as u32) % range
            };
        }
    }
}

/// `out[j] = randn_value(seed, counter, stream, j)`.
pub fn randn(seed: u32, counter: u32, stream: u32, out: &mut [f32]) {
    for (j, o) in out.iter_mut().enumerate() {
        *o = randn_value(seed, counter, stream, j as u32);
    }
}

/// `out[j] = draw(seed, counter, stream, j) % range`.
pub fn randint(seed: u32, counter: u32, stream: u32, out: &mut [u32], range: u32) {
    for (j, o) in out.iter_mut().enumerate() {
        *o = draw(seed, counter, stream, j as u32) % range;
    }
}

/// `dlogp[i] = alpha / n`, `entropy = -mean(logp)`, `dlog_alpha = alpha (entropy - target_entropy)`
/// with `alpha = exp(log_alpha)`.
pub fn temperature<T: Scalar>(
    logp: &[T],
    log_alpha: T,
    target_entropy: T,
    dlogp: &mut [T],
    dlog_alpha: &mut T,
    entropy: &mut T,
) {
    let n = T::lit(logp.len() as f64);
    let alpha = log_alpha.exp();
    let ent = -(logp.iter().copied().sum::<T>() / n);
    dlogp.fill(alpha / n);
    *entropy = ent;
    *dlog_alpha = alpha * (ent - target_entropy);
}

impl RlOps for CpuBackend {
    fn policy_fwd(&mut self, p: PolicyFwd) -> Result<()> {
        p.check()?;
        self.with_outs(
            [p.action, p.logp, p.mean_action],
            |me, [action, logp, mean_action]| {
                let (x, eps) = (me.f(p.x)?, me.f(p.eps)?);
                let (n, a) = (p.n, p.a);
                policy_fwd(PolicyFwd {
                    x,
                    eps,
                    action,
                    logp,
                    mean_action,
                    n,
                    a,
                    squash: p.squash,
                });
                Ok(())
            },
        )
    }

    fn policy_bwd(&mut self, p: PolicyBwd) -> Result<()> {
        p.check()?;
        self.with_out(p.dx, |me, dx| {
            policy_bwd(PolicyBwd {
                x: me.f(p.x)?,
                eps: me.f(p.eps)?,
                action: me.f(p.action)?,
                daction: me.f(p.daction)?,
                dlogp: me.f(p.dlogp)?,
                dx,
                n: p.n,
                a: p.a,
                acc: p.acc,
                squash: p.squash,
            });
            Ok(())
        })
    }

    fn min2_fwd(&mut self, q1: View, q2: View, out: View) -> Result<()> {
        check_min2_fwd(q1, q2, out)?;
        self.with_out(out, |me, o| {
            min2_fwd(me.f(q1)?, me.f(q2)?, o);
            Ok(())
        })
    }

    fn min2_bwd(&mut self, p: Min2Bwd) -> Result<()> {
        p.check()?;
        let Min2Bwd {
            q1,
            q2,
            dout,
            dq1,
            dq2,
            acc,
        } = p;
        self.with_outs([dq1, dq2], |me, [g1, g2]| {
            min2_bwd(me.f(q1)?, me.f(q2)?, me.f(dout)?, g1, g2, acc);
            Ok(())
        })
    }

    fn td_target(&mut self, p: TdTarget) -> Result<()> {
        p.check()?;
        self.with_out(p.y, |me, y| {
            td_target(TdTarget {
                r: me.f(p.r)?,
                not_done: me.f(p.not_done)?,
                q1: me.f(p.q1)?,
                q2: me.f(p.q2)?,
                logp: me.f(p.logp)?,
                log_alpha: me.f(p.log_alpha)?,
                y,
                discount: p.discount,
            });
            Ok(())
        })
    }

    fn augment(
        &mut self,
        frames: FrameChunks,
        idx: View,
        offsets: View,
        out: View,
        s: AugmentShape,
    ) -> Result<()> {
        check_augment(frames, idx, offsets, out, s)?;
        self.with_out(out, |me, o| {
            let chunks = frames
                .chunks
                .iter()
                .map(|&v| me.u(v))
                .collect::<Result<Vec<_>>>()?;
            augment(&chunks, frames.per_chunk, me.u(idx)?, me.u(offsets)?, o, s)
        })
    }

    fn sample_batch(&mut self, p: SampleBatch) -> Result<()> {
        p.check()?;
        let (seed, counter, size) = match *self.u(p.key)? {
            [seed, counter, size] => (seed, counter, size),
            _ => unreachable!("check_key: 3 words"),
        };
        check_sample_size(size, p.rewards)?;
        // The u32 outputs are built here and written after (outputs never share an input's buffer).
        let mut io = vec![0; p.idx_obs.len];
        let mut inx = vec![0; p.idx_next.len];
        let mut oo = vec![0; p.offs_obs.len];
        let mut on = vec![0; p.offs_next.len];
        self.with_outs([p.act_out, p.rew_out], |me, [act_out, rew_out]| {
            let draw = Draw {
                seed,
                counter,
                size,
                table: me.u(p.table)?,
                actions: me.f(p.actions)?,
                rewards: me.f(p.rewards)?,
            };
            let out = SampledBatch {
                idx_obs: &mut io,
                idx_next: &mut inx,
                offs_obs: &mut oo,
                offs_next: &mut on,
                act_out,
                rew_out,
            };
            sample_batch(draw, out, p.shape);
            Ok(())
        })?;
        self.store_u32(p.idx_obs, &io)?;
        self.store_u32(p.idx_next, &inx)?;
        self.store_u32(p.offs_obs, &oo)?;
        self.store_u32(p.offs_next, &on)
    }

    fn randn(&mut self, key: View, stream: u32, out: View) -> Result<()> {
        check_randn(key, out)?;
        let (seed, counter) = self.key2(key)?;
        self.with_out(out, |_, o| {
            randn(seed, counter, stream, o);
            Ok(())
        })
    }

    fn randint(&mut self, key: View, stream: u32, out: View, range: u32) -> Result<()> {
        check_randint(key, out, range)?;
        let (seed, counter) = self.key2(key)?;
        let mut o = vec![0; out.len];
        randint(seed, counter, stream, &mut o, range);
        self.store_u32(out, &o)
    }

    fn temperature(&mut self, p: Temperature) -> Result<()> {
        p.check()?;
        let Temperature {
            logp,
            log_alpha,
            target_entropy,
            dlogp,
            dlog_alpha,
            entropy,
        } = p;
        self.with_outs([dlogp, dlog_alpha, entropy], |me, [dl, da, en]| {
            temperature(
                me.f(logp)?,
                me.f(log_alpha)?[0],
                target_entropy,
                dl,
                &mut da[0],
                &mut en[0],
            );
            Ok(())
        })
    }
}

impl CpuBackend {
    /// A checked two-word draw key (`[seed, counter]`).
    fn key2(&self, key: View) -> Result<(u32, u32)> {
        match *self.u(key)? {
            [seed, counter] => Ok((seed, counter)),
            _ => unreachable!("check_key: 2 words"),
        }
    }
}
