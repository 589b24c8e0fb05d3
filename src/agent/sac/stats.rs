//! The statistics of an update: the slots of the device buffer, their read-back and parsing.
use super::*;

/// Slots of the on-device statistics buffer.
pub(super) const S_Q1: usize = 0;
pub(super) const S_Q2: usize = 1;
pub(super) const S_QMIN: usize = 2;
pub(super) const S_ENTROPY: usize = 3;
pub(super) const S_PRED: usize = 4;
pub(super) const S_CONS: usize = 5;
/// log alpha as the actor step used it (before the temperature step).
pub(super) const S_LOG_ALPHA: usize = 6;
pub(super) const N_STATS: usize = 8;

/// What one update measured (read back on request).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    pub critic_loss: f32,
    /// The last actor step's values (the actor steps every `actor_update_freq` updates).
    pub actor_loss: f32,
    pub alpha: f32,
    pub entropy: f32,
    pub pred_loss: Option<f32>,
    pub cons_loss: Option<f32>,
}

impl Stats {
    /// The first non-finite loss, by name.
    pub fn non_finite(&self) -> Option<(&'static str, f32)> {
        [
            ("critic_loss", Some(self.critic_loss)),
            ("actor_loss", Some(self.actor_loss)),
            ("alpha", Some(self.alpha)),
            ("entropy", Some(self.entropy)),
            ("pred_loss", self.pred_loss),
            ("cons_loss", self.cons_loss),
        ]
        .into_iter()
        .find_map(|(k, v)| v.filter(|v| !v.is_finite()).map(|v| (k, v)))
    }
}

impl Agent {
    /// The statistics of the last update, if an `act` read them back since (and nobody took
    /// them yet): (update index, stats).
    pub fn take_stats(&mut self) -> Option<(u64, Stats)> {
        self.fetched.take()
    }

    /// Whether the last update's statistics are still on the device only.
    pub fn stats_pending(&self) -> bool {
        self.pending.is_some()
    }

    pub(super) fn parse_stats(&self, s: &[f32]) -> Stats {
        let alpha = s[S_LOG_ALPHA].exp();
        let (pred, cons) = match self.cfg.aux {
            None => (false, false),
            Some(v) => (v.lambda_pred.is_some(), v.lambda_cons.is_some()),
        };
        Stats {
            critic_loss: s[S_Q1] + s[S_Q2],
            actor_loss: -alpha * s[S_ENTROPY] - s[S_QMIN],
            alpha,
            entropy: s[S_ENTROPY],
            pred_loss: pred.then_some(s[S_PRED]),
            cons_loss: cons.then_some(s[S_CONS]),
        }
    }

    /// Reads the last update's statistics back (a sync of its own; `act` brings them along).
    pub fn stats<B: Ops>(&mut self, b: &mut B) -> Result<Stats> {
        let s = b.read(self.stats.view())?;
        self.pending = None;
        Ok(self.parse_stats(&s))
    }

    /// The last update's statistics if they have not been read yet: from the device when still
    /// pending, else what `act` fetched.
    pub fn drain_stats<B: Ops>(&mut self, b: &mut B) -> Result<Option<(u64, Stats)>> {
        if let Some(u) = self.pending {
            let s = self.stats(b)?;
            return Ok(Some((u, s)));
        }
        Ok(self.fetched.take())
    }
}
