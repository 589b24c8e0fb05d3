//! cheetah-run (docs/environments.md#cheetah-run).
use super::physics::Physics;
use super::rewards::{tol, Sigmoid};
use super::rng::RandomState;
use super::Task;
use crate::Result;

pub struct Run {
    speed: usize,
}

impl Run {
    pub fn new(p: &Physics) -> Result<Self> {
        Ok(Run {
            speed: p.sensor_adr("torso_subtreelinvel")?,
        })
    }
}

impl Task for Run {
    fn obs_dim(&self) -> usize {
        17
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        // nq == njnt here, so joint j is qpos[j]; limited joints drawn in id order.
        let njnt = p.m().njnt as usize;
        for j in 0..njnt {
            if p.jnt_limited(j) {
                let (lo, hi) = p.jnt_range(j);
                p.qpos_mut()[j] = rng.uniform(lo, hi);
            }
        }
        // Settle with the legacy sequence: the first mj_step2 runs on reset()'s stale stage at qpos0.
        p.step(200)?;
        p.set_time(0.0);
        Ok(())
    }

    fn reward(&self, p: &Physics) -> f64 {
        let v = p.sensordata()[self.speed];
        tol(v, (10.0, f64::INFINITY), 10.0, Sigmoid::Linear, 0.0)
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        out[0..8].copy_from_slice(&p.qpos()[1..]);
        out[8..17].copy_from_slice(p.qvel());
    }
}
