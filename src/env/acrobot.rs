//! acrobot: swingup and swingup_sparse (docs/environments.md#acrobot).
use super::physics::Physics;
use super::rewards::{tol, Sigmoid};
use super::rng::RandomState;
use super::Task;
use crate::Result;
use mujoco_rs::mujoco_c::mjtObj;

/// dm_control's acrobot `Balance(sparse)`: bring the tip to the target site above the shoulder.
pub struct Balance {
    sparse: bool,
    shoulder: usize,
    elbow: usize,
    upper: usize,
    lower: usize,
    target: usize,
    tip: usize,
}

impl Balance {
    pub fn new(p: &Physics, sparse: bool) -> Result<Self> {
        let q = |n| -> Result<usize> { Ok(p.jnt_qposadr(p.id(mjtObj::mjOBJ_JOINT, n)?)) };
        Ok(Balance {
            sparse,
            shoulder: q("shoulder")?,
            elbow: q("elbow")?,
            upper: p.id(mjtObj::mjOBJ_BODY, "upper_arm")?,
            lower: p.id(mjtObj::mjOBJ_BODY, "lower_arm")?,
            target: p.id(mjtObj::mjOBJ_SITE, "target")?,
            tip: p.id(mjtObj::mjOBJ_SITE, "tip")?,
        })
    }
}

impl Task for Balance {
    fn obs_dim(&self) -> usize {
        6
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        let pi = std::f64::consts::PI;
        // `uniform(-pi, pi, 2)`: shoulder first.
        let (s, e) = (rng.uniform(-pi, pi), rng.uniform(-pi, pi));
        let q = p.qpos_mut();
        q[self.shoulder] = s;
        q[self.elbow] = e;
        Ok(())
    }

    fn reward(&self, p: &Physics) -> f64 {
        let (t, tip) = (p.site_xpos(self.target), p.site_xpos(self.tip));
        let d = [t[0] - tip[0], t[1] - tip[1], t[2] - tip[2]];
        let dist = super::blas::norm(&d);
        let radius = p.site_size(self.target)[0];
        let margin = if self.sparse { 0.0 } else { 1.0 };
        tol(dist, (0.0, radius), margin, Sigmoid::Gaussian, 0.1)
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        let (u, l) = (p.xmat(self.upper), p.xmat(self.lower));
        // orientations: both arms' xz, then both zz.
        out[0] = u[2];
        out[1] = l[2];
        out[2] = u[8];
        out[3] = l[8];
        out[4..6].copy_from_slice(p.qvel());
    }
}
