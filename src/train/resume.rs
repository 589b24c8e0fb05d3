//! Resuming: the loop's counters and the training env from a checkpoint, an open episode
//! replayed from its journal (a checkpoint taken mid-episode).
use super::*;

impl Counters {
    pub(super) fn load(ck: &Checkpoint) -> Result<Counters> {
        Ok(Counters {
            agent_step: ck.meta_parse("agent_step")?,
            env_step: ck.meta_parse("env_step")?,
            episodes: ck.meta_parse("episodes")?,
            next_eval: ck.meta_parse("next_eval")?,
            next_ckpt: ck.meta_parse("next_ckpt")?,
            last_eval: ck.meta("last_eval").ok().and_then(|s| s.parse().ok()),
        })
    }
}

/// The training env as the checkpoint left it: its RNG, and an open episode replayed from its
/// journal where the checkpoint has one (else the next step starts a fresh episode).
pub(super) fn restore_env(env: &mut RunEnv, ck: &Checkpoint, p: &Path) -> Result<Option<Journal>> {
    let words = ck.u32("env.rng")?;
    let rng = RandomState::from_words(words)
        .ok_or_else(|| Error::Checkpoint(format!("{}: corrupt env.rng", p.display())))?;
    env.set_rng(rng);
    if ck.has("env.episode_rng") {
        return replay_episode(env, ck, p).map(Some);
    }
    Ok(None)
}

/// An open episode's journal: the training env's RNG before its reset and every action since,
/// which replay it exactly (a checkpoint mid-episode holds them; see [`replay_episode`]), and
/// its return so far.
pub(super) struct Journal {
    pub rng: Vec<u32>,
    pub actions: Vec<f32>,
    pub ret: f64,
}

impl Journal {
    pub fn new(rng: Vec<u32>) -> Journal {
        Journal {
            rng,
            actions: Vec::new(),
            ret: 0.0,
        }
    }

    pub fn save(&self, ck: &mut Checkpoint) {
        ck.put_u32("env.episode_rng", self.rng.clone());
        ck.put_f32("env.episode_actions", self.actions.clone());
        // Hex bits: the replayed return must equal it exactly.
        ck.set_meta("episode_return", format!("{:016x}", self.ret.to_bits()));
    }
}

/// The open episode of a checkpoint taken mid-episode, replayed on `env`: its RNG set to the
/// journal's (before the episode's reset), the reset, then every action of the journal, renders
/// and all. The environment is deterministic, so this reaches the very state the run stopped in
/// (physics, the task's model changes at reset, the frame stack, the RNG); the replayed return and
/// the RNG after it must equal the checkpoint's, bit for bit.
fn replay_episode(env: &mut RunEnv, ck: &Checkpoint, path: &Path) -> Result<Journal> {
    let bad = |what: &str| {
        Error::Checkpoint(format!(
            "{}: the open episode does not replay to the checkpoint's {what}; the checkpoint is \
             from another build or machine, or damaged: resume from an episode-end checkpoint",
            path.display()
        ))
    };
    let words = ck.u32("env.episode_rng")?.to_vec();
    let actions = ck.f32("env.episode_actions")?.to_vec();
    let want: f64 = ck
        .meta("episode_return")
        .ok()
        .and_then(|h| u64::from_str_radix(h, 16).ok())
        .map(f64::from_bits)
        .ok_or_else(|| bad("return"))?;
    let after = env.rng_words();
    let a = env.action_dim();
    if actions.len() % a != 0 {
        return Err(bad("action size"));
    }
    env.set_rng(RandomState::from_words(&words).ok_or_else(|| bad("episode RNG"))?);
    env.reset()?;
    let mut ret = 0.0;
    for act in actions.chunks(a) {
        let (r, done) = env.step(act)?;
        if done {
            return Err(bad("episode length"));
        }
        ret += r;
    }
    if ret.to_bits() != want.to_bits() {
        return Err(bad("return"));
    }
    if env.rng_words() != after {
        return Err(bad("RNG"));
    }
    Ok(Journal {
        rng: words,
        actions,
        ret,
    })
}
