//! finger-spin (docs/environments.md#finger-spin).
use super::physics::Physics;
use super::randomizers::randomize_limited_and_rotational_joints;
use super::rng::RandomState;
use super::Task;
use crate::{Error, Result};
use mujoco_rs::mujoco_c::mjtObj;

const SPIN_VELOCITY: f64 = 15.0;
const MAX_ATTEMPTS: usize = 1000;

pub struct Spin {
    target_site: usize,
    tip_site: usize,
    hinge_dof: usize,
    /// sensordata addresses: proximal, distal, their velocities and the hinge's, tip, spinner, touch top/bottom.
    s: [usize; 9],
}

impl Spin {
    pub fn new(p: &Physics) -> Result<Self> {
        let hinge = p.id(mjtObj::mjOBJ_JOINT, "hinge")?;
        let mut s = [0; 9];
        for (k, n) in [
            "proximal",
            "distal",
            "proximal_velocity",
            "distal_velocity",
            "hinge_velocity",
            "tip",
            "spinner",
            "touchtop",
            "touchbottom",
        ]
        .iter()
        .enumerate()
        {
            s[k] = p.sensor_adr(n)?;
        }
        Ok(Spin {
            target_site: p.id(mjtObj::mjOBJ_SITE, "target")?,
            tip_site: p.id(mjtObj::mjOBJ_SITE, "tip")?,
            hinge_dof: p.jnt_dofadr(hinge),
            s,
        })
    }
}

impl Task for Spin {
    fn obs_dim(&self) -> usize {
        9
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        p.site_rgba_mut(self.target_site)[3] = 0.0;
        p.site_rgba_mut(self.tip_site)[3] = 0.0;
        *p.dof_damping_mut(self.hinge_dof) = 0.03;
        for _ in 0..MAX_ATTEMPTS {
            randomize_limited_and_rotational_joints(p, rng)?;
            p.forward()?;
            if p.ncon() == 0 {
                return Ok(());
            }
        }
        Err(Error::Env(format!(
            "finger-spin: no contact-free initial state in {MAX_ATTEMPTS} attempts"
        )))
    }

    fn reward(&self, p: &Physics) -> f64 {
        if p.sensordata()[self.s[4]] <= -SPIN_VELOCITY {
            1.0
        } else {
            0.0
        }
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        let s = p.sensordata();
        let [prox, dist, pv, dv, hv, tip, spin, top, bottom] = self.s;
        out[0] = s[prox];
        out[1] = s[dist];
        out[2] = s[tip] - s[spin];
        out[3] = s[tip + 2] - s[spin + 2];
        out[4] = s[pv];
        out[5] = s[dv];
        out[6] = s[hv];
        out[7] = s[top].ln_1p();
        out[8] = s[bottom].ln_1p();
    }
}
