//! The batch an update draws: indices and augmented views on the device, from the counter-based
//! streams, as many views as the variant declares ([`Views`]).
use super::*;

/// Batch buffers: the draw and its augmented observations.
pub(super) struct Batch {
    /// The views drawn: the variant's, or one of each for state observations (which are not
    /// augmented, so further views would be copies).
    pub(super) views: Views,
    pub(super) idx_both: Buf,
    pub(super) offs_obs: Buf,
    pub(super) offs_next: Buf,
    pub(super) offs_center: Buf,
    /// The offsets of the views after the first: observation views 1..M, next-observation views
    /// 1..K, then the positive view, 2n words each.
    offs_extra: Option<Buf>,
    pub(super) act: View,
    pub(super) rew: View,
    pub(super) not_done: View,
    /// `[obs views 0..M; next obs views 0..K]`, n rows each (M = K = 1: `[obs; next obs]`).
    pub(super) aug: Buf,
    /// The same as centre views, when the aux loss's targets see those.
    pub(super) center_both: Option<Buf>,
    /// The positive view, when the variant declares one.
    pub(super) positive: Option<Buf>,
    /// The TD target of each next view, when there are K > 1 (their mean is the target).
    pub(super) ys: Option<View>,
    /// The two squared errors of one further observation view, when there are M > 1.
    pub(super) mse: Option<View>,
}

impl Batch {
    pub(super) fn new<B: Ops>(b: &mut B, cfg: &AgentConfig, in_len: usize) -> Result<Self> {
        let (n, stack) = (cfg.batch, cfg.obs.stack());
        let c = cfg.obs.center_offset();
        let not_done = alloc(b, n)?;
        b.fill(not_done, 1.0)?;
        let pixels = matches!(cfg.obs, ObsSpec::Pixels { .. });
        let needs_center = cfg.algo.aux_targets() && cfg.target_center && pixels;
        let views = match pixels {
            true => cfg.views,
            false => Views {
                obs: 1,
                next: 1,
                positive: cfg.views.positive,
            },
        };
        let extra = views.obs - 1 + views.next - 1 + views.positive as usize;
        let rows = |b: &mut B, k: usize| b.alloc_f32(k * n * in_len);
        Ok(Self {
            idx_both: alloc_u32(b, 2 * n * stack)?,
            offs_obs: alloc_u32(b, 2 * n)?,
            offs_next: alloc_u32(b, 2 * n)?,
            offs_center: b.upload_u32(&vec![c; 4 * n])?,
            offs_extra: match extra {
                0 => None,
                k => Some(alloc_u32(b, 2 * n * k)?),
            },
            act: alloc(b, n * cfg.action_dim)?,
            rew: alloc(b, n)?,
            not_done,
            aug: rows(b, views.obs + views.next)?,
            center_both: match needs_center {
                true => Some(rows(b, 2)?),
                false => None,
            },
            positive: match views.positive {
                true => Some(rows(b, 1)?),
                false => None,
            },
            ys: match views.next {
                1 => None,
                k => Some(alloc(b, k * n)?),
            },
            mse: match views.obs {
                1 => None,
                _ => Some(alloc(b, 2)?),
            },
            views,
        })
    }

    /// Observation view `v` (`next`: next-observation view `v`) of `aug`, n rows.
    pub(super) fn view(&self, n: usize, in_len: usize, next: bool, v: usize) -> View {
        let row = if next { self.views.obs + v } else { v };
        self.aug.slice(row * n * in_len, n * in_len)
    }

    /// The offsets of extra view `k` (0-based over observation views 1..M, next views 1..K,
    /// positive).
    fn extra_offsets(&self, n: usize, k: usize) -> View {
        let offs = self.offs_extra.expect("no extra views");
        offs.slice(2 * n * k, 2 * n)
    }
}

impl Agent {
    /// The update's scalars into `clock` and `clock_f32` (see there).
    pub(super) fn write_clock<B: Ops>(&mut self, b: &mut B, replay: &Replay) -> Result<()> {
        b.write_u32(
            self.clock.slice(0, 3),
            &[self.cfg.seed, self.updates as u32, replay.size() as u32],
        )?;
        let bias: Vec<f32> = self
            .opt
            .all_mut()
            .into_iter()
            .flat_map(|o| o.stage())
            .collect();
        b.write(self.clock_f32.view(), &bias)
    }

    /// Draws the batch (indices, offsets, actions, rewards) and builds its observations: the
    /// views of `aug`, the centre views and the positive view when needed.
    pub(super) fn draw_batch<B: Ops>(&mut self, b: &mut B, replay: &Replay) -> Result<()> {
        let n = self.cfg.batch;
        let stack = self.cfg.obs.stack();
        // State observations have no offsets: either way draws the same batch.
        let same = match self.cfg.obs {
            ObsSpec::Pixels { mode, .. } => mode.shares_offsets(),
            ObsSpec::State { .. } => true,
        };
        let shape = SampleShape {
            n,
            stack,
            a: self.cfg.action_dim,
            max_off: self.cfg.obs.max_offset(),
            same_offsets: same,
        };
        self.write_clock(b, replay)?;
        let bt = &self.batch;
        let idx_obs = bt.idx_both.slice(0, n * stack);
        let idx_next = bt.idx_both.slice(n * stack, n * stack);
        b.sample_batch(SampleBatch {
            key: self.clock.slice(0, 3),
            table: replay.table.view(),
            actions: replay.actions.view(),
            rewards: replay.rewards.view(),
            idx_obs,
            idx_next,
            offs_obs: bt.offs_obs.view(),
            offs_next: bt.offs_next.view(),
            act_out: bt.act,
            rew_out: bt.rew,
            shape,
        })?;
        match self.cfg.obs {
            ObsSpec::Pixels { image, mode, .. } => {
                let s = AugmentShape {
                    n,
                    stack,
                    channels: 3,
                    src: image,
                    out: self.enc_cfg.size,
                    mode,
                };
                let fr = replay.frames();
                let in_len = self.enc_cfg.input_len();
                let view = |next, v| bt.view(n, in_len, next, v);
                b.augment(fr, idx_obs, bt.offs_obs.view(), view(false, 0), s)?;
                b.augment(fr, idx_next, bt.offs_next.view(), view(true, 0), s)?;
                self.draw_extra_views(b, fr, (idx_obs, idx_next), s, same)?;
                let bt = &self.batch;
                if let Some(c) = bt.center_both {
                    let s2 = AugmentShape { n: 2 * n, ..s };
                    b.augment(fr, bt.idx_both.view(), bt.offs_center.view(), c.view(), s2)?;
                }
            }
            ObsSpec::State { dim } => {
                let both = bt.aug.slice(0, 2 * n * dim);
                b.gather_rows(replay.chunks[0], bt.idx_both.view(), both, dim)?;
                if let Some(p) = bt.positive {
                    b.copy(both.slice(0, n * dim), p.view())?;
                }
            }
        }
        Ok(())
    }

    /// The pixel views after the first of each kind: each with offsets of its own stream (a next
    /// view under translate takes the observation view's of the same index, as view 0 does), and
    /// the positive view.
    fn draw_extra_views<B: Ops>(
        &self,
        b: &mut B,
        fr: FrameChunks,
        (idx_obs, idx_next): (View, View),
        s: AugmentShape,
        same: bool,
    ) -> Result<()> {
        let bt = &self.batch;
        let (n, in_len) = (self.cfg.batch, self.enc_cfg.input_len());
        let views = bt.views;
        let key = self.clock.slice(0, 2);
        let range = self.cfg.obs.max_offset() + 1;
        let obs_offs = |v: usize| bt.extra_offsets(n, v - 1);
        for v in 1..views.obs {
            b.randint(key, stream::VIEW_OBS + v as u32, obs_offs(v), range)?;
            b.augment(fr, idx_obs, obs_offs(v), bt.view(n, in_len, false, v), s)?;
        }
        for v in 1..views.next {
            let offs = if same && v < views.obs {
                obs_offs(v)
            } else {
                let o = bt.extra_offsets(n, views.obs - 1 + v - 1);
                b.randint(key, stream::VIEW_NEXT + v as u32, o, range)?;
                o
            };
            b.augment(fr, idx_next, offs, bt.view(n, in_len, true, v), s)?;
        }
        if let Some(p) = bt.positive {
            let o = bt.extra_offsets(n, views.obs - 1 + views.next - 1);
            b.randint(key, stream::POSITIVE, o, range)?;
            b.augment(fr, idx_obs, o, p.view(), s)?;
        }
        Ok(())
    }

    /// The augmented observations and next observations of the batch the next update would draw
    /// (the same draw: counter-based on the update count), f32 in [0, 1], for looking at them.
    pub fn draw_views<B: Ops>(
        &mut self,
        b: &mut B,
        replay: &Replay,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        if replay.size() == 0 {
            return Err(Error::Train("views of an empty replay".into()));
        }
        self.draw_batch(b, replay)?;
        Ok((b.read(self.obs_view())?, b.read(self.next_view())?))
    }

    /// The batch the next update draws and the noise its policy samples take, each tensor by
    /// name, for `parity-export`: `obs.V` and `next.V` (views V = 0..M, 0..K), `positive`,
    /// `center` (centre views of the observations, then of the next observations), `act`, `rew`,
    /// `eps.actor` (the actor step's) and `eps.next.V` (the TD target's of next view V).
    pub fn batch_tensors<B: Ops>(
        &mut self,
        b: &mut B,
        replay: &Replay,
    ) -> Result<Vec<(String, Vec<f32>)>> {
        if replay.size() == 0 {
            return Err(Error::Train("a batch of an empty replay".into()));
        }
        self.draw_batch(b, replay)?;
        let (n, a) = (self.cfg.batch, self.cfg.action_dim);
        let bt = &self.batch;
        let mut out = Vec::new();
        for v in 0..bt.views.obs {
            out.push((format!("obs.{v}"), b.read(self.obs_views(v))?));
        }
        for v in 0..bt.views.next {
            out.push((format!("next.{v}"), b.read(self.next_views(v))?));
        }
        if let Some(p) = bt.positive {
            out.push(("positive".into(), b.read(p.view())?));
        }
        if let Some(c) = bt.center_both {
            out.push(("center".into(), b.read(c.view())?));
        }
        out.push(("act".into(), b.read(bt.act)?));
        out.push(("rew".into(), b.read(bt.rew)?));
        let eps = b.alloc_f32(n * a)?.view();
        let key = self.clock.slice(0, 2);
        let mut streams = vec![("eps.actor".to_string(), stream::ACTOR)];
        for v in 0..bt.views.next {
            streams.push((format!("eps.next.{v}"), stream::next_policy(v)));
        }
        for (name, s) in streams {
            b.randn(key, s, eps)?;
            out.push((name, b.read(eps)?));
        }
        Ok(out)
    }

    /// Observation view 0: the one the actor, the aux loss and the first critic term see.
    pub(super) fn obs_view(&self) -> View {
        self.obs_views(0)
    }

    pub(super) fn obs_views(&self, v: usize) -> View {
        let (n, in_len) = (self.cfg.batch, self.enc_cfg.input_len());
        self.batch.view(n, in_len, false, v)
    }

    pub(super) fn next_view(&self) -> View {
        self.next_views(0)
    }

    pub(super) fn next_views(&self, v: usize) -> View {
        let (n, in_len) = (self.cfg.batch, self.enc_cfg.input_len());
        self.batch.view(n, in_len, true, v)
    }
}
