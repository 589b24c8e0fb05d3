//! `pcr-gpu parity-export`: one complete update of a small agent of each variant, with everything
//! an independent implementation needs to repeat it and compare (`scripts/torch-parity`): the
//! parameters and optimiser state before and after, the batch and the policy noise the update
//! used, its losses and each network's tensor table. Not the optimisers' settings: the other
//! implementation takes each algorithm's from its paper, so that a wrong preset shows.
use crate::agent::{Agent, AgentConfig};
use crate::backend::Ops;
use crate::checkpoint::Checkpoint;
use crate::config::{Augmentation, Config, ObsKind, Variant};
use crate::Result;
use serde_json::json;
use std::path::{Path, PathBuf};

/// The exported file's name, under `DIR/checkpoints/`.
pub const FILE: &str = "parity.safetensors";

/// The small agent of `variant`: its preset on cartpole-swingup (one action), batch 8, hidden 32,
/// features 8, 4 filters, aux hidden 16, and a render giving a 17-pixel encoder input under its
/// augmentation.
pub fn parity_config(variant: Variant) -> Result<(Config, AgentConfig)> {
    let mut cfg = Config::preset("cartpole-swingup", variant, ObsKind::Pixels)?;
    for kv in [
        "batch_size=8",
        "hidden_dim=32",
        "feature_dim=8",
        "num_filters=4",
        "aux_hidden_dim=16",
        "replay_capacity=64",
    ] {
        cfg.apply_set(kv)?;
    }
    cfg.image_size = match cfg.augmentation {
        Augmentation::Crop => 33,
        Augmentation::Translate => 9,
        Augmentation::Shift => 17,
    };
    cfg.validate()?;
    let agent = crate::train::agent_config(&cfg, 1, 0);
    Ok((cfg, agent))
}

/// Writes `dir/checkpoints/parity.safetensors` for `variant` on backend `b`: tensors `before.*`
/// and `after.*` (the agent's checkpoint tensors, [`Agent::save`]), `batch.*`
/// ([`Agent::batch_tensors`]), and metadata `parity` (JSON: the config, the update's statistics,
/// the tensor tables). Returns the path.
pub fn export<B: Ops>(b: &mut B, variant: Variant, dir: &Path) -> Result<PathBuf> {
    let (cfg, acfg) = parity_config(variant)?;
    let replay = crate::bench_update::random_replay(b, &acfg, 32, 5)?;
    let mut agent = Agent::new(b, acfg.clone())?;
    generic_point(b, &agent)?;
    let mut ck = Checkpoint::new();
    let mut before = Checkpoint::new();
    agent.save(b, &mut before)?;
    for (name, t) in agent.batch_tensors(b, &replay)? {
        ck.put_f32(&format!("batch.{name}"), t);
    }
    // Agent step 0: the actor, the temperature and the EMA run too.
    agent.update(b, &replay, 0)?;
    let st = agent.stats(b)?;
    let mut after = Checkpoint::new();
    agent.save(b, &mut after)?;
    for (prefix, c) in [("before", before), ("after", after)] {
        for (name, t) in c.tensors {
            ck.tensors.insert(format!("{prefix}.{name}"), t);
        }
    }
    let tables: serde_json::Map<String, serde_json::Value> = agent
        .param_sets()
        .into_iter()
        .map(|(name, set)| {
            let rows: Vec<_> = set
                .spec()
                .entries()
                .iter()
                .map(|e| json!({"name": e.name, "off": e.off, "len": e.len, "shape": e.shape}))
                .collect();
            (name.to_string(), json!(rows))
        })
        .collect();
    let terms: serde_json::Map<String, serde_json::Value> =
        st.terms().map(|(k, v)| (k.to_string(), json!(v))).collect();
    let meta = json!({
        "variant": variant.name(),
        "config": cfg.to_toml(),
        "views": {"obs": acfg.views.obs, "next": acfg.views.next, "positive": acfg.views.positive},
        "stats": {
            "critic_loss": st.critic_loss,
            "actor_loss": st.actor_loss,
            "alpha": st.alpha,
            "entropy": st.entropy,
            "terms": terms,
        },
        "tables": tables,
    });
    ck.set_meta("parity", meta);
    std::fs::create_dir_all(dir).map_err(|e| {
        crate::Error::Train(format!("{}: cannot create the folder: {e}", dir.display()))
    })?;
    ck.save_as(dir, FILE)
}

/// Moves the fresh agent to a generic point, so that the comparison sees what an init hides: every
/// parameter set (the critic target on its own, so that the two cannot be mistaken for each other)
/// gets uniform noise in [-0.05, 0.05] (no bias is zero, no conv tap is exactly zero), and the
/// actor's mu is scaled up 1000 times, so that most actions saturate fully (|u| well past 9,
/// where tanh is 1 in f32 and the squash corrections differ) while the rest stay clear of the band
/// where RAD's correction hangs on tanh's last ulp (`benches/torch_parity.py` refuses a point with
/// a u there).
fn generic_point<B: Ops>(b: &mut B, agent: &Agent) -> Result<()> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(23);
    for (name, set) in agent.param_sets() {
        let mut v = b.read(set.params.view())?;
        for x in v.iter_mut() {
            *x += rng.random_range(-0.05..0.05);
        }
        if name == "actor" {
            // The mu half of the last layer (`mu | log_std`): the first half of its weight's rows
            // and of its bias.
            for e in set
                .spec()
                .entries()
                .iter()
                .filter(|e| e.name.starts_with("trunk.2."))
            {
                v[e.off..e.off + e.len / 2]
                    .iter_mut()
                    .for_each(|x| *x *= 1000.0);
            }
        }
        b.write(set.params.view(), &v)?;
    }
    Ok(())
}
