//! Saving and loading an agent: every parameter set, Adam moment and counter.
use super::*;

impl Agent {
    /// Every parameter set with its optimiser state, and the counters, into `ck` under `agent.*`.
    pub fn save<B: Ops>(&self, b: &mut B, ck: &mut Checkpoint) -> Result<()> {
        for (name, set) in self.param_sets() {
            ck.put_f32(&format!("agent.{name}.params"), b.read(set.params.view())?);
            if name != "critic_target" {
                ck.put_f32(&format!("agent.{name}.adam_m"), b.read(set.adam_m.view())?);
                ck.put_f32(&format!("agent.{name}.adam_v"), b.read(set.adam_v.view())?);
            }
        }
        if let Some(aux) = &self.aux {
            ck.put_f32("agent.aux.enc_m", b.read(aux.enc_m.view())?);
            ck.put_f32("agent.aux.enc_v", b.read(aux.enc_v.view())?);
        }
        ck.put_u32("agent.steps", self.opt.steps().to_vec());
        ck.put_u64("agent.updates", vec![self.updates]);
        // The statistics slots keep the last actor step's values between actor steps, so the
        // update lines after a resume at any step read what the uninterrupted run's do.
        ck.put_f32("agent.stats", b.read(self.stats.view())?);
        Ok(())
    }

    /// The inverse of [`Agent::save`] into an agent built with the same config.
    pub fn load<B: Ops>(&mut self, b: &mut B, ck: &Checkpoint) -> Result<()> {
        let put = |b: &mut B, name: &str, buf: Buf| -> Result<()> {
            let v = ck.f32(name)?;
            if v.len() != buf.len() {
                return Err(Error::Checkpoint(format!(
                    "checkpoint: {name} has {} values, this run's network has {}; was it written by another configuration?",
                    v.len(),
                    buf.len()
                )));
            }
            b.write(buf.view(), v)
        };
        let sets: Vec<(&str, Buf, Buf, Buf)> = self
            .param_sets()
            .into_iter()
            .map(|(n, s)| (n, s.params, s.adam_m, s.adam_v))
            .collect();
        for (name, p, m, v) in sets {
            put(b, &format!("agent.{name}.params"), p)?;
            if name != "critic_target" {
                put(b, &format!("agent.{name}.adam_m"), m)?;
                put(b, &format!("agent.{name}.adam_v"), v)?;
            }
        }
        if let Some(aux) = &self.aux {
            let (m, v) = (aux.enc_m, aux.enc_v);
            put(b, "agent.aux.enc_m", m)?;
            put(b, "agent.aux.enc_v", v)?;
        }
        let steps = ck.u32("agent.steps")?;
        let updates = ck.u64("agent.updates")?;
        if steps.len() != Optimisers::COUNT || updates.len() != 1 {
            return Err(Error::Checkpoint("checkpoint: bad agent counters".into()));
        }
        for (o, &s) in self.opt.all_mut().into_iter().zip(steps) {
            o.step = s;
        }
        self.updates = updates[0];
        // Checkpoints before it start from zeroed slots, as they always did.
        if ck.has("agent.stats") {
            put(b, "agent.stats", self.stats)?;
        }
        Ok(())
    }

    /// Each network's parameter set by its checkpoint name (`critic`, `critic_target`, `actor`,
    /// `log_alpha`, and `aux` for a variant with an auxiliary loss).
    pub fn param_sets(&self) -> Vec<(&'static str, &ParamSet)> {
        let mut v = vec![
            ("critic", &self.critic.set),
            ("critic_target", &self.critic_target.set),
            ("actor", &self.actor.set),
            ("log_alpha", &self.log_alpha),
        ];
        if let Some(aux) = &self.aux {
            v.push(("aux", aux.loss.params()));
        }
        v
    }
}
