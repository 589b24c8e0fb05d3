//! reacher: easy and hard, which differ in the target's size (docs/environments.md#reacher).
use super::physics::Physics;
use super::randomizers::randomize_limited_and_rotational_joints;
use super::rng::RandomState;
use super::Task;
use crate::Result;
use mujoco_rs::mujoco_c::mjtObj;

/// The target's radius: `_BIG_TARGET` (easy) and `_SMALL_TARGET` (hard).
pub const EASY_TARGET: f64 = 0.05;
pub const HARD_TARGET: f64 = 0.015;

pub struct Reacher {
    target_size: f64,
    target: usize,
    finger: usize,
}

impl Reacher {
    pub fn new(p: &Physics, target_size: f64) -> Result<Self> {
        Ok(Reacher {
            target_size,
            target: p.id(mjtObj::mjOBJ_GEOM, "target")?,
            finger: p.id(mjtObj::mjOBJ_GEOM, "finger")?,
        })
    }

    fn to_target(&self, p: &Physics) -> [f64; 2] {
        let t = p.geom_xpos(self.target);
        let f = p.geom_xpos(self.finger);
        [t[0] - f[0], t[1] - f[1]]
    }
}

impl Task for Reacher {
    fn obs_dim(&self) -> usize {
        6
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        let t = self.target;
        p.geom_size_mut(t)[0] = self.target_size;
        randomize_limited_and_rotational_joints(p, rng)?;
        let angle = rng.uniform(0.0, 2.0 * std::f64::consts::PI);
        let radius = rng.uniform(0.05, 0.20);
        // sin to x, cos to y, as dm_control writes it; the edit persists in the model.
        let pos = p.geom_pos_mut(t);
        pos[0] = radius * angle.sin();
        pos[1] = radius * angle.cos();
        Ok(())
    }

    fn reward(&self, p: &Physics) -> f64 {
        let radii = p.geom_size(self.target)[0] + p.geom_size(self.finger)[0];
        let [dx, dy] = self.to_target(p);
        let dist = super::blas::norm(&[dx, dy]);
        if (0.0..=radii).contains(&dist) {
            1.0
        } else {
            0.0
        }
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        out[0..2].copy_from_slice(p.qpos());
        out[2..4].copy_from_slice(&self.to_target(p));
        out[4..6].copy_from_slice(p.qvel());
    }
}
