//! ball_in_cup-catch (docs/environments.md#ball_in_cup-catch).
use super::physics::Physics;
use super::rng::RandomState;
use super::Task;
use crate::Result;
use mujoco_rs::mujoco_c::mjtObj;

pub struct Catch {
    ball_x: usize,
    ball_z: usize,
    ball_body: usize,
    ball_geom: usize,
    target: usize,
}

impl Catch {
    pub fn new(p: &Physics) -> Result<Self> {
        let q = |n| -> Result<usize> {
            let j = p.id(mjtObj::mjOBJ_JOINT, n)?;
            Ok(p.jnt_qposadr(j))
        };
        Ok(Catch {
            ball_x: q("ball_x")?,
            ball_z: q("ball_z")?,
            ball_body: p.id(mjtObj::mjOBJ_BODY, "ball")?,
            ball_geom: p.id(mjtObj::mjOBJ_GEOM, "ball")?,
            target: p.id(mjtObj::mjOBJ_SITE, "target")?,
        })
    }
}

impl Task for Catch {
    fn obs_dim(&self) -> usize {
        8
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        // Rejection loop without an attempt limit, as in dm_control.
        loop {
            p.qpos_mut()[self.ball_x] = rng.uniform(-0.2, 0.2);
            p.qpos_mut()[self.ball_z] = rng.uniform(0.2, 0.5);
            p.forward()?;
            if p.ncon() == 0 {
                return Ok(());
            }
        }
    }

    fn reward(&self, p: &Physics) -> f64 {
        let t = p.site_xpos(self.target);
        let b = p.xpos(self.ball_body);
        let (site, ball) = (p.site_size(self.target), p.geom_size(self.ball_geom));
        let (sx, sz, r) = (site[0], site[2], ball[0]);
        let inside = (t[0] - b[0]).abs() < sx - r && (t[2] - b[2]).abs() < sz - r;
        if inside {
            1.0
        } else {
            0.0
        }
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        out[0..4].copy_from_slice(p.qpos());
        out[4..8].copy_from_slice(p.qvel());
    }
}
