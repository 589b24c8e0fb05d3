//! Batches of more views than RAD's one: M views of the observation and K of the next (DrQ's
//! shape), and a positive view for a contrastive key (CURL's), through test-only algorithms
//! declared as a new variant's file would declare them.
use crate::agent::{
    check_falls, check_fd, check_same_update, filled, fixed_batch, tiny, tiny_pixels,
};
use pcr_gpu::agent::algos::rad::RAD;
use pcr_gpu::agent::{Agent, AgentConfig, Algorithm, Aux, AuxBatch, AuxiliaryLoss, Term, Views};
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::{AugmentMode, Ops, View};
use pcr_gpu::nn::{Mlp, MlpShape, ParamSet, ParamSpec};
use pcr_gpu::Result;
use std::cell::RefCell;

/// DrQ's batch: the critic loss over two views of the observation, the target over two views of
/// the next observation, no auxiliary loss.
const VIEWS_2X2: Algorithm = Algorithm {
    name: "views-2x2",
    views: Views {
        obs: 2,
        next: 2,
        positive: false,
    },
    ..RAD
};

/// A loss on the positive view: `mean((z - W zbar_pos)^2)`, W a learned linear map.
const PROBE: Algorithm = Algorithm {
    name: "positive-probe",
    views: Views {
        positive: true,
        ..Views::ONE
    },
    terms: &[Term {
        name: "pos_loss",
        weight_key: None,
        weight: 1.0,
    }],
    aux: Some(Aux::before_target(|b, cfg, seed| {
        Ok(Box::new(Probe::new(b, cfg, seed)?))
    })),
    ..RAD
};

thread_local! {
    /// What the probe was handed, per call that recomputed its targets: (zbar_pos, zbar_t).
    static SEEN: RefCell<Vec<(Vec<f32>, Vec<f32>)>> = const { RefCell::new(Vec::new()) };
}

struct Probe {
    set: ParamSet,
    w: Mlp,
    dp: View,
    dz: View,
    n: usize,
}

impl Probe {
    fn new(b: &mut dyn Ops, cfg: &AgentConfig, seed: u64) -> Result<Self> {
        let (n, f) = (cfg.batch, cfg.feature_dim);
        let shape = MlpShape::new(f, &[], f);
        let mut s = ParamSpec::new();
        Mlp::register(&mut s, "w", &shape)?;
        let set = ParamSet::new(b, s, seed)?;
        Ok(Self {
            w: Mlp::new(b, &set, "w", &shape, n, false)?,
            dp: b.alloc_f32(n * f)?.view(),
            dz: b.alloc_f32(n * f)?.view(),
            set,
            n,
        })
    }
}

impl AuxiliaryLoss for Probe {
    fn params(&self) -> &ParamSet {
        &self.set
    }

    fn grads(&mut self, b: &mut dyn Ops, x: &AuxBatch) -> Result<View> {
        let pos = x.zbar_pos.expect("the probe declares a positive view");
        if !x.frozen_targets {
            let seen = (b.read(pos)?, b.read(x.zbar_t.expect("targets"))?);
            SEEN.with(|s| s.borrow_mut().push(seen));
        }
        let p = self.w.forward(b, pos, self.n)?;
        b.mse_fwd(x.z, p, x.stats.slice(0, 1))?;
        b.mse_bwd(x.z, p, 1.0, self.dz, false)?;
        b.mse_bwd(p, x.z, 1.0, self.dp, false)?;
        self.w.backward(b, self.dp, false)?;
        Ok(self.dz)
    }
}

fn crop_pixels() -> pcr_gpu::agent::ObsSpec {
    pcr_gpu::agent::ObsSpec::Pixels {
        stack: 3,
        image: 33,
        mode: AugmentMode::Crop,
    }
}

#[test]
fn more_views_learn_a_fixed_batch_on_the_cpu() {
    for algo in [&VIEWS_2X2, &PROBE] {
        for obs in [
            tiny_pixels(),
            crop_pixels(),
            pcr_gpu::agent::ObsSpec::State { dim: 5 },
        ] {
            let st = fixed_batch(&mut CpuBackend::new(), tiny(obs, algo, 4), 100);
            check_falls(&format!("{} {obs:?}", algo.name), &st, algo);
        }
    }
}

#[test]
fn more_views_match_finite_differences() {
    check_fd(&VIEWS_2X2);
    check_fd(&PROBE);
}

#[test]
fn more_views_give_the_same_update_on_the_gpu() {
    let mut g = crate::agent::gpu();
    for algo in [&VIEWS_2X2, &PROBE] {
        for obs in [tiny_pixels(), crop_pixels()] {
            check_same_update(&mut g, &tiny(obs, algo, 4), 2, algo.name);
        }
    }
}

/// The critic loss of two observation views is the sum of each view's: at the first update, on
/// the same batch and weights, it lies between one and three times RAD's (two terms of one size)
/// and differs from it (the second view is drawn and counted).
#[test]
fn the_critic_loss_counts_every_observation_view() {
    let loss = |algo: &'static Algorithm| {
        let mut b = CpuBackend::new();
        let cfg = tiny(crop_pixels(), algo, 8);
        let replay = filled(&mut b, &cfg, 16, 5);
        let mut agent = Agent::new(&mut b, cfg).unwrap();
        agent.update(&mut b, &replay, 0).unwrap();
        agent.stats(&mut b).unwrap().critic_loss
    };
    let (one, two) = (loss(&RAD), loss(&VIEWS_2X2));
    assert!(one > 0.0 && two != one, "rad {one}, two views {two}");
    assert!(
        two > 1.0 * one && two < 3.0 * one,
        "rad {one}, two views {two}"
    );
}

/// The positive view is the observation itself for state (no augmentation: its target features
/// equal zbar_t bit for bit) and an augmentation independent of the one the online encoder sees
/// for pixels under crop (zbar_t of the same augmented view differs from it).
#[test]
fn the_positive_view_is_an_independent_augmentation() {
    for (obs, same) in [
        (pcr_gpu::agent::ObsSpec::State { dim: 5 }, true),
        (crop_pixels(), false),
    ] {
        SEEN.with(|s| s.borrow_mut().clear());
        let mut b = CpuBackend::new();
        let mut cfg = tiny(obs, &PROBE, 4);
        cfg.target_center = false;
        let replay = filled(&mut b, &cfg, 8, 3);
        let mut agent = Agent::new(&mut b, cfg).unwrap();
        agent.update(&mut b, &replay, 0).unwrap();
        let seen = SEEN.with(|s| s.borrow().clone());
        assert_eq!(seen.len(), 1);
        let (pos, zbar_t) = &seen[0];
        assert!(
            pos.iter().any(|&v| v != 0.0),
            "{obs:?}: positive features all zero"
        );
        assert_eq!(pos == zbar_t, same, "{obs:?}");
    }
}

/// View counts outside 1..=8, and several observation views with an auxiliary loss on augmented
/// targets, are refused with a line naming the variant.
#[test]
fn bad_view_declarations_are_refused() {
    const NONE: Algorithm = Algorithm {
        name: "no-views",
        views: Views {
            obs: 0,
            next: 1,
            positive: false,
        },
        ..RAD
    };
    const MANY: Algorithm = Algorithm {
        name: "many-views",
        views: Views {
            obs: 1,
            next: 9,
            positive: false,
        },
        ..RAD
    };
    const AUG: Algorithm = Algorithm {
        name: "views-aux",
        views: Views {
            obs: 2,
            ..Views::ONE
        },
        ..PROBE
    };
    for (algo, center, needle) in [
        (&NONE, true, "1..=8"),
        (&MANY, true, "1..=8"),
        (&AUG, false, "target_view = center"),
    ] {
        let mut cfg = tiny(tiny_pixels(), algo, 4);
        cfg.target_center = center;
        let e = Agent::new(&mut CpuBackend::new(), cfg)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(algo.name) && e.contains(needle), "{e}");
    }
    let mut cfg = tiny(tiny_pixels(), &AUG, 4);
    cfg.target_center = true;
    assert!(Agent::new(&mut CpuBackend::new(), cfg).is_ok());
}
