//! The critic step: SAC's soft TD target averaged over the batch's next-observation views, the
//! squared-error loss summed over its observation views (docs/algorithm.md#update-order).
use super::*;

impl Agent {
    /// Critic loss gradients into the critic's grads (convs included): with K next views and M
    /// views of the observation, `y = (1/K) sum_k [r + gamma (min Q'(s'_k, a'_k) - alpha log
    /// pi(a'_k|s'_k))]`, `a'_k ~ pi(s'_k)` with noise of its own per view, and the loss
    /// `sum_m (Q1(s_m, a) - y)^2 + (Q2(s_m, a) - y)^2` (each term a mean over the batch). With
    /// K = M = 1 this is RAD's.
    pub(super) fn critic_grads<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        let n = self.cfg.batch;
        let views = self.batch.views;
        if !self.testing.freeze_targets {
            for k in 0..views.next {
                let next = self.next_views(k);
                let s = stream::next_policy(k);
                self.actor
                    .sample(b, next, (self.clock.slice(0, 2), s), None)?;
                let (t1, t2) = self.critic_target.forward(b, next, self.actor.a, n, true)?;
                let y = match self.batch.ys {
                    Some(ys) => ys.slice(k * n, n),
                    None => self.y,
                };
                let bt = &self.batch;
                b.td_target(TdTarget {
                    r: bt.rew,
                    not_done: bt.not_done,
                    q1: t1,
                    q2: t2,
                    logp: self.actor.logp,
                    log_alpha: self.log_alpha.params.view(),
                    y,
                    discount: self.cfg.discount,
                })?;
            }
            if let Some(ys) = self.batch.ys {
                let axes = Axes {
                    outer: views.next,
                    mid: n,
                    inner: 1,
                };
                b.sum_axes(ys, self.y, axes, 1.0 / views.next as f32, false)?;
            }
        }
        let st = self.stats;
        for m in 0..views.obs {
            let obs = self.obs_views(m);
            let (q1, q2) = self.critic.forward(b, obs, self.batch.act, n, false)?;
            let (dq1, dq2) = self.critic.dq();
            // View 0 writes the statistics; each further view adds its terms to them.
            let out = match (m, self.batch.mse) {
                (0, _) | (_, None) => st.slice(S_Q1, 2),
                (_, Some(mse)) => mse,
            };
            b.mse_fwd(q1, self.y, out.slice(0, 1))?;
            b.mse_fwd(q2, self.y, out.slice(1, 1))?;
            if m > 0 {
                b.add(out, st.slice(S_Q1, 2))?;
            }
            b.mse_bwd(q1, self.y, 1.0, dq1, false)?;
            b.mse_bwd(q2, self.y, 1.0, dq2, false)?;
            self.critic.backward(b, m > 0)?;
        }
        Ok(())
    }

    pub(super) fn critic_step<B: Ops>(&mut self, b: &mut B) -> Result<()> {
        self.critic_grads(b)?;
        self.opt.critic.step(b, &self.critic.set)
    }
}
