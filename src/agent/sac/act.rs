//! Acting: the policy on one observation (sampled or deterministic), and Q of an action.
use super::*;

/// Acting buffers (batch 1).
pub(super) struct Acting {
    pub(super) frames: Buf,
    pub(super) idx: Buf,
    pub(super) offs: Buf,
    pub(super) obs: View,
    pub(super) eps: View,
}

impl Acting {
    pub(super) fn new<B: Ops>(b: &mut B, cfg: &AgentConfig, in_len: usize) -> Result<Self> {
        let stack = cfg.obs.stack();
        let c = cfg.obs.center_offset();
        Ok(Self {
            frames: match cfg.obs {
                ObsSpec::Pixels { image, .. } => {
                    let words = FrameKind::Pixels {
                        bytes: 3 * image * image,
                    }
                    .words();
                    alloc_u32(b, stack * words)?
                }
                ObsSpec::State { dim } => b.alloc_f32(dim)?,
            },
            idx: b.upload_u32(&(0..stack as u32).collect::<Vec<_>>())?,
            offs: b.upload_u32(&[c, c])?,
            obs: alloc(b, in_len)?,
            eps: alloc(b, cfg.action_dim)?,
        })
    }
}

impl Agent {
    /// The action for one observation: `deterministic` gives tanh(mu) (evaluation), else a draw
    /// from the policy with noise from (seed, `counter`). Reads the action back.
    pub fn act<B: Ops>(
        &mut self,
        b: &mut B,
        obs: crate::agent::Frame,
        deterministic: bool,
        counter: u64,
    ) -> Result<Vec<f32>> {
        let a = self.cfg.action_dim;
        let ac = &self.acting;
        match (obs, self.cfg.obs) {
            (crate::agent::Frame::Pixels(px), ObsSpec::Pixels { image, mode, stack }) => {
                let frame = 3 * image * image;
                if px.len() != stack * frame {
                    return Err(Error::Train(format!(
                        "act: observation of {} bytes, expected {}",
                        px.len(),
                        stack * frame
                    )));
                }
                let words: Vec<u32> = px.chunks(frame).flat_map(pack_frame).collect();
                b.write_u32(ac.frames.view(), &words)?;
                let s = AugmentShape {
                    n: 1,
                    stack,
                    channels: 3,
                    src: image,
                    out: self.enc_cfg.size,
                    mode,
                };
                let frames = ac.frames.view();
                let frames = FrameChunks::one(&frames);
                b.augment(frames, ac.idx.view(), ac.offs.view(), ac.obs, s)?;
            }
            (crate::agent::Frame::State(x), ObsSpec::State { dim }) if x.len() == dim => {
                b.write(ac.obs, x)?;
            }
            _ => {
                return Err(Error::Train(
                    "act: the observation does not match the agent's".into(),
                ))
            }
        }
        let px = self.actor.forward(b, ac.obs, 1, None)?;
        if deterministic {
            b.fill(ac.eps, 0.0)?;
        } else {
            b.write_u32(self.clock.slice(4, 1), &[counter as u32])?;
            b.randn(self.clock.slice(3, 2), stream::ACT, ac.eps)?;
        }
        // The action goes into `out` beside the last update's statistics: one read for both.
        let (sampled, mean) = (self.actor.a.slice(0, a), self.actor.mean.slice(0, a));
        let (sampled, mean) = if deterministic {
            (sampled, self.out.slice(0, a))
        } else {
            (self.out.slice(0, a), mean)
        };
        let logp = self.actor.logp.slice(0, 1);
        b.policy_fwd(PolicyFwd {
            x: px,
            eps: ac.eps,
            action: sampled,
            logp,
            mean_action: mean,
            n: 1,
            a,
            squash: self.actor.squash,
        })?;
        let v = b.read(self.out.view())?;
        if let Some(u) = self.pending.take() {
            self.fetched = Some((u, self.parse_stats(&v[a..])));
        }
        Ok(v[..a].to_vec())
    }

    /// min(Q1, Q2) of the observation `act` was last given and `action`, from the critic (not its
    /// target): what it predicts of the discounted return from there, to set beside the return
    /// obtained. Reads back. Uses the first row of the batch buffers, which the next update
    /// overwrites before it reads them, so training is unchanged.
    pub fn q_value<B: Ops>(&mut self, b: &mut B, action: &[f32]) -> Result<f32> {
        let a = self.cfg.action_dim;
        if action.len() != a {
            return Err(Error::Train(format!(
                "q_value: action of {} values, expected {a}",
                action.len()
            )));
        }
        let act = self.batch.act.slice(0, a);
        b.write(act, action)?;
        let (q1, q2) = self.critic.forward(b, self.acting.obs, act, 1, true)?;
        Ok(b.read(q1)?[0].min(b.read(q2)?[0]))
    }
}
