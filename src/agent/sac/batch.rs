//! The batch an update draws: indices and augmented views on the device, from the counter-based streams.
use super::*;

/// Batch buffers: the draw and its augmented observations.
pub(super) struct Batch {
    pub(super) idx_both: Buf,
    pub(super) offs_obs: Buf,
    pub(super) offs_next: Buf,
    pub(super) offs_center: Buf,
    pub(super) act: View,
    pub(super) rew: View,
    pub(super) not_done: View,
    /// `[augmented obs; augmented next obs]`.
    pub(super) aug_both: Buf,
    /// The same as centre views, when the aux loss's targets see those.
    pub(super) center_both: Option<Buf>,
}

impl Batch {
    pub(super) fn new<B: Ops>(b: &mut B, cfg: &AgentConfig, in_len: usize) -> Result<Self> {
        let (n, stack) = (cfg.batch, cfg.obs.stack());
        let c = cfg.obs.center_offset();
        let not_done = alloc(b, n)?;
        b.fill(not_done, 1.0)?;
        let needs_center = cfg.algo.aux.is_some()
            && cfg.target_center
            && matches!(cfg.obs, ObsSpec::Pixels { .. });
        Ok(Self {
            idx_both: alloc_u32(b, 2 * n * stack)?,
            offs_obs: alloc_u32(b, 2 * n)?,
            offs_next: alloc_u32(b, 2 * n)?,
            offs_center: b.upload_u32(&vec![c; 4 * n])?,
            act: alloc(b, n * cfg.action_dim)?,
            rew: alloc(b, n)?,
            not_done,
            aug_both: b.alloc_f32(2 * n * in_len)?,
            center_both: match needs_center {
                true => Some(b.alloc_f32(2 * n * in_len)?),
                false => None,
            },
        })
    }

    /// Rows `0..n` (observations) or `n..2n` (next observations) of `aug_both`.
    pub(super) fn obs(&self, n: usize, in_len: usize, next: bool) -> View {
        self.aug_both
            .slice(if next { n * in_len } else { 0 }, n * in_len)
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

    /// Draws the batch (indices, offsets, actions, rewards) and builds its observations:
    /// `aug_both` = [augmented obs; augmented next obs], and the centre views when needed.
    pub(super) fn draw_batch<B: Ops>(&mut self, b: &mut B, replay: &Replay) -> Result<()> {
        let n = self.cfg.batch;
        let stack = self.cfg.obs.stack();
        let same = !matches!(
            self.cfg.obs,
            ObsSpec::Pixels {
                mode: crate::backend::AugmentMode::Crop,
                ..
            }
        );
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
                b.augment(fr, idx_obs, bt.offs_obs.view(), bt.obs(n, in_len, false), s)?;
                b.augment(
                    fr,
                    idx_next,
                    bt.offs_next.view(),
                    bt.obs(n, in_len, true),
                    s,
                )?;
                if let Some(c) = bt.center_both {
                    let s2 = AugmentShape { n: 2 * n, ..s };
                    b.augment(fr, bt.idx_both.view(), bt.offs_center.view(), c.view(), s2)?;
                }
            }
            ObsSpec::State { dim } => {
                b.gather_rows(
                    replay.chunks[0],
                    bt.idx_both.view(),
                    bt.aug_both.view(),
                    dim,
                )?;
            }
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

    pub(super) fn obs_view(&self) -> View {
        self.batch
            .obs(self.cfg.batch, self.enc_cfg.input_len(), false)
    }

    pub(super) fn next_view(&self) -> View {
        self.batch
            .obs(self.cfg.batch, self.enc_cfg.input_len(), true)
    }
}
