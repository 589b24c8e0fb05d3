//! The statistics of an update: the slots of the device buffer, their read-back and parsing.
use super::*;
use crate::agent::Term;

/// Slots of the on-device statistics buffer: the SAC core's, then one per term of the variant's
/// auxiliary loss from [`S_TERMS`] on.
pub(super) const S_Q1: usize = 0;
pub(super) const S_Q2: usize = 1;
pub(super) const S_QMIN: usize = 2;
pub(super) const S_ENTROPY: usize = 3;
/// log alpha as the actor step used it (before the temperature step).
pub(super) const S_LOG_ALPHA: usize = 4;
pub(super) const S_TERMS: usize = 5;

/// The most terms a variant's auxiliary loss may log.
pub const MAX_TERMS: usize = 4;

/// What one update measured (read back on request).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    pub critic_loss: f32,
    /// The last actor step's values (the actor steps every `actor_update_freq` updates).
    pub actor_loss: f32,
    pub alpha: f32,
    pub entropy: f32,
    /// The variant's auxiliary terms, and their values in the same order.
    terms: &'static [Term],
    values: [f32; MAX_TERMS],
}

impl Stats {
    /// The auxiliary terms as (name, value), in the variant's order.
    pub fn terms(&self) -> impl Iterator<Item = (&'static str, f32)> + '_ {
        self.terms.iter().zip(self.values).map(|(t, v)| (t.name, v))
    }

    /// The value of the auxiliary term `name`, if the variant has it.
    pub fn term(&self, name: &str) -> Option<f32> {
        self.terms().find(|t| t.0 == name).map(|t| t.1)
    }

    /// The first non-finite value, by name.
    pub fn non_finite(&self) -> Option<(&'static str, f32)> {
        [
            ("critic_loss", self.critic_loss),
            ("actor_loss", self.actor_loss),
            ("alpha", self.alpha),
            ("entropy", self.entropy),
        ]
        .into_iter()
        .chain(self.terms())
        .find(|(_, v)| !v.is_finite())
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

    /// The statistics buffer's length for this agent's variant.
    pub(super) fn n_stats(&self) -> usize {
        S_TERMS + self.cfg.algo.terms.len()
    }

    pub(super) fn parse_stats(&self, s: &[f32]) -> Stats {
        let alpha = s[S_LOG_ALPHA].exp();
        let terms = self.cfg.algo.terms;
        let mut values = [0.0; MAX_TERMS];
        values[..terms.len()].copy_from_slice(&s[S_TERMS..S_TERMS + terms.len()]);
        Stats {
            critic_loss: s[S_Q1] + s[S_Q2],
            actor_loss: -alpha * s[S_ENTROPY] - s[S_QMIN],
            alpha,
            entropy: s[S_ENTROPY],
            terms,
            values,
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
