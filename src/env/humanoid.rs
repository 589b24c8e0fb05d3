//! humanoid: stand, walk and run (docs/environments.md#humanoid).
use super::physics::Physics;
use super::randomizers::randomize_until_no_contact;
use super::rewards::{small_control, tol, Sigmoid};
use super::rng::RandomState;
use super::Task;
use crate::Result;
use mujoco_rs::mujoco_c::mjtObj;

const STAND_HEIGHT: f64 = 1.4;
pub const WALK_SPEED: f64 = 1.0;
pub const RUN_SPEED: f64 = 10.0;

/// dm_control's `Humanoid(move_speed, pure_state=False)`: a zero speed rewards standing still.
pub struct Humanoid {
    move_speed: f64,
    torso: usize,
    head: usize,
    /// left hand, left foot, right hand, right foot: dm_control's order.
    extremities: [usize; 4],
    com_velocity: usize,
}

impl Humanoid {
    pub fn new(p: &Physics, move_speed: f64) -> Result<Self> {
        let body = |n| p.id(mjtObj::mjOBJ_BODY, n);
        Ok(Humanoid {
            move_speed,
            torso: body("torso")?,
            head: body("head")?,
            extremities: [
                body("left_hand")?,
                body("left_foot")?,
                body("right_hand")?,
                body("right_foot")?,
            ],
            com_velocity: p.sensor_adr("torso_subtreelinvel")?,
        })
    }
}

impl Task for Humanoid {
    fn obs_dim(&self) -> usize {
        67
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        // Redraw until nothing penetrates: dm_control sets no attempt limit.
        randomize_until_no_contact(p, rng, None, "humanoid")
    }

    fn reward(&self, p: &Physics) -> f64 {
        let head = p.xpos(self.head)[2];
        let standing = tol(
            head,
            (STAND_HEIGHT, f64::INFINITY),
            STAND_HEIGHT / 4.0,
            Sigmoid::Gaussian,
            0.1,
        );
        let zz = p.xmat(self.torso)[8];
        let upright = tol(zz, (0.9, f64::INFINITY), 1.9, Sigmoid::Linear, 0.0);
        let stand = standing * upright;
        let small_control = (4.0 + small_control(p.ctrl())) / 5.0;
        let v = &p.sensordata()[self.com_velocity..self.com_velocity + 2];
        if self.move_speed == 0.0 {
            let still = |x: f64| tol(x, (0.0, 0.0), 2.0, Sigmoid::Gaussian, 0.1);
            let dont_move = (still(v[0]) + still(v[1])) / 2.0;
            return small_control * stand * dont_move;
        }
        let speed = super::blas::norm(&v[..2]);
        let m = tol(
            speed,
            (self.move_speed, f64::INFINITY),
            self.move_speed,
            Sigmoid::Linear,
            0.0,
        );
        small_control * stand * ((5.0 * m + 1.0) / 6.0)
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        // joint_angles, head_height, extremities, torso_vertical, com_velocity, velocity.
        let nq = p.nq();
        out[..nq - 7].copy_from_slice(&p.qpos()[7..]);
        let mut k = nq - 7;
        out[k] = p.xpos(self.head)[2];
        k += 1;
        let frame = p.xmat(self.torso);
        let torso = p.xpos(self.torso);
        for &b in &self.extremities {
            let x = p.xpos(b);
            let d = [x[0] - torso[0], x[1] - torso[1], x[2] - torso[2]];
            // `torso_to_limb.dot(torso_frame)`: the row vector times the 3 x 3 frame.
            for j in 0..3 {
                out[k + j] = super::blas::dot(d, [frame[j], frame[3 + j], frame[6 + j]]);
            }
            k += 3;
        }
        // `xmat['torso', ['zx', 'zy', 'zz']]`: the frame's last row.
        out[k..k + 3].copy_from_slice(&frame[6..9]);
        k += 3;
        let s = p.sensordata();
        out[k..k + 3].copy_from_slice(&s[self.com_velocity..self.com_velocity + 3]);
        k += 3;
        out[k..].copy_from_slice(p.qvel());
    }
}
