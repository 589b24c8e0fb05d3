//! cartpole-swingup (docs/environments.md#cartpole-swingup).
use super::physics::Physics;
use super::rewards::{tol, Sigmoid};
use super::rng::RandomState;
use super::Task;
use crate::Result;
use mujoco_rs::mujoco_c::mjtObj;

pub struct Swingup {
    slider: usize,
    hinge: usize,
    pole: usize,
}

impl Swingup {
    pub fn new(p: &Physics) -> Result<Self> {
        let q = |n| -> Result<usize> {
            let j = p.id(mjtObj::mjOBJ_JOINT, n)?;
            Ok(p.jnt_qposadr(j))
        };
        Ok(Swingup {
            slider: q("slider")?,
            hinge: q("hinge_1")?,
            pole: p.id(mjtObj::mjOBJ_BODY, "pole_1")?,
        })
    }
}

impl Task for Swingup {
    fn obs_dim(&self) -> usize {
        5
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        let q = p.qpos_mut();
        q[self.slider] = 0.01 * rng.standard_normal();
        q[self.hinge] = std::f64::consts::PI + 0.01 * rng.standard_normal();
        // `.1 * randn(nv - 2)` for further poles: none with one pole.
        for v in q.iter_mut().skip(2) {
            *v = 0.1 * rng.standard_normal();
        }
        for v in p.qvel_mut() {
            *v = 0.01 * rng.standard_normal();
        }
        Ok(())
    }

    fn reward(&self, p: &Physics) -> f64 {
        let g = Sigmoid::Gaussian;
        let upright = (p.xmat(self.pole)[8] + 1.0) / 2.0;
        let centered = (1.0 + tol(p.qpos()[self.slider], (0.0, 0.0), 2.0, g, 0.1)) / 2.0;
        // dm_control reads the raw (unclipped) ctrl here.
        let small_control =
            (4.0 + tol(p.ctrl()[0], (0.0, 0.0), 1.0, Sigmoid::Quadratic, 0.0)) / 5.0;
        let small_velocity = p.qvel()[1..]
            .iter()
            .map(|&w| tol(w, (0.0, 0.0), 5.0, g, 0.1))
            .fold(f64::INFINITY, f64::min);
        let small_velocity = (1.0 + small_velocity) / 2.0;
        upright * small_control * small_velocity * centered
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        let x = p.xmat(self.pole);
        out[0] = p.qpos()[self.slider];
        out[1] = x[8];
        out[2] = x[2];
        out[3..5].copy_from_slice(p.qvel());
    }
}
