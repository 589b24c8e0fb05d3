//! point_mass-easy (docs/environments.md#point_mass).
use super::physics::Physics;
use super::randomizers::randomize_limited_and_rotational_joints;
use super::rewards::{small_control, tol, Sigmoid};
use super::rng::RandomState;
use super::Task;
use crate::Result;
use mujoco_rs::mujoco_c::mjtObj;

/// dm_control's `PointMass(randomize_gains=False)`: move the mass to the target at the centre.
pub struct Easy {
    target: usize,
    mass: usize,
}

impl Easy {
    pub fn new(p: &Physics) -> Result<Self> {
        Ok(Easy {
            target: p.id(mjtObj::mjOBJ_GEOM, "target")?,
            mass: p.id(mjtObj::mjOBJ_GEOM, "pointmass")?,
        })
    }
}

impl Task for Easy {
    fn obs_dim(&self) -> usize {
        4
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        randomize_limited_and_rotational_joints(p, rng)
    }

    fn reward(&self, p: &Physics) -> f64 {
        let (t, m) = (p.geom_xpos(self.target), p.geom_xpos(self.mass));
        let d = [t[0] - m[0], t[1] - m[1], t[2] - m[2]];
        let dist = super::blas::norm(&d);
        let size = p.geom_size(self.target)[0];
        let near = tol(dist, (0.0, size), size, Sigmoid::Gaussian, 0.1);
        near * ((small_control(p.ctrl()) + 4.0) / 5.0)
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        out[0..2].copy_from_slice(p.qpos());
        out[2..4].copy_from_slice(p.qvel());
    }
}
