//! finger: spin, turn_easy and turn_hard (docs/environments.md#finger).
use super::physics::Physics;
use super::randomizers::randomize_until_no_contact;
use super::rng::RandomState;
use super::Task;
use crate::Result;
use mujoco_rs::mujoco_c::mjtObj;

const SPIN_VELOCITY: f64 = 15.0;
const MAX_ATTEMPTS: usize = 1000;
/// The target site's radius in turn_easy and turn_hard.
pub const EASY_TARGET_SIZE: f64 = 0.07;
pub const HARD_TARGET_SIZE: f64 = 0.03;

/// What both tasks read: ids and sensordata addresses.
struct Parts {
    target_site: usize,
    tip_site: usize,
    hinge: usize,
    hinge_dof: usize,
    cap1: usize,
    /// proximal, distal, their velocities and the hinge's, tip, spinner, touch top/bottom, target.
    s: [usize; 10],
}

impl Parts {
    fn new(p: &Physics) -> Result<Self> {
        let hinge = p.id(mjtObj::mjOBJ_JOINT, "hinge")?;
        let mut s = [0; 10];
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
            "target",
        ]
        .iter()
        .enumerate()
        {
            s[k] = p.sensor_adr(n)?;
        }
        Ok(Parts {
            target_site: p.id(mjtObj::mjOBJ_SITE, "target")?,
            tip_site: p.id(mjtObj::mjOBJ_SITE, "tip")?,
            hinge,
            hinge_dof: p.jnt_dofadr(hinge),
            cap1: p.id(mjtObj::mjOBJ_GEOM, "cap1")?,
            s,
        })
    }

    /// `tip_position()`: the tip relative to the spinner, x and z.
    fn tip(&self, p: &Physics) -> [f64; 2] {
        let (s, tip, spin) = (p.sensordata(), self.s[5], self.s[6]);
        [s[tip] - s[spin], s[tip + 2] - s[spin + 2]]
    }

    /// `target_position()`: the target relative to the spinner, x and z.
    fn target(&self, p: &Physics) -> [f64; 2] {
        let (s, target, spin) = (p.sensordata(), self.s[9], self.s[6]);
        [s[target] - s[spin], s[target + 2] - s[spin + 2]]
    }

    /// `dist_to_target()`: from the tip to the target site's surface.
    fn dist_to_target(&self, p: &Physics) -> f64 {
        let (t, tip) = (self.target(p), self.tip(p));
        let (dx, dz) = (t[0] - tip[0], t[1] - tip[1]);
        super::blas::norm(&[dx, dz]) - p.site_size(self.target_site)[0]
    }

    /// The observation both tasks start with: position, velocity, touch.
    fn observe(&self, p: &Physics, out: &mut [f64]) {
        let s = p.sensordata();
        let [prox, dist, pv, dv, hv, _, _, top, bottom, _] = self.s;
        out[0] = s[prox];
        out[1] = s[dist];
        out[2..4].copy_from_slice(&self.tip(p));
        out[4] = s[pv];
        out[5] = s[dv];
        out[6] = s[hv];
        out[7] = s[top].ln_1p();
        out[8] = s[bottom].ln_1p();
    }
}

/// `_set_random_joint_angles`: at most 1000 redraws.
fn set_random_joint_angles(p: &mut Physics, rng: &mut RandomState, task: &str) -> Result<()> {
    randomize_until_no_contact(p, rng, Some(MAX_ATTEMPTS), task)
}

pub struct Spin(Parts);

impl Spin {
    pub fn new(p: &Physics) -> Result<Self> {
        Ok(Spin(Parts::new(p)?))
    }
}

impl Task for Spin {
    fn obs_dim(&self) -> usize {
        9
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        let f = &self.0;
        p.site_rgba_mut(f.target_site)[3] = 0.0;
        p.site_rgba_mut(f.tip_site)[3] = 0.0;
        *p.dof_damping_mut(f.hinge_dof) = 0.03;
        set_random_joint_angles(p, rng, "finger-spin")
    }

    fn reward(&self, p: &Physics) -> f64 {
        if p.sensordata()[self.0.s[4]] <= -SPIN_VELOCITY {
            1.0
        } else {
            0.0
        }
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        self.0.observe(p, out);
    }
}

/// dm_control's `Turn(target_radius)`: bring the tip into a target site on the spinner's circle.
pub struct Turn {
    parts: Parts,
    target_radius: f64,
}

impl Turn {
    pub fn new(p: &Physics, target_radius: f64) -> Result<Self> {
        Ok(Turn {
            parts: Parts::new(p)?,
            target_radius,
        })
    }
}

impl Task for Turn {
    fn obs_dim(&self) -> usize {
        12
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        let f = &self.parts;
        let angle = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
        // The anchor as the reset's forward left it; the radius is the sum of cap1's size row.
        let a = p.xanchor(f.hinge);
        let radius = p.geom_size(f.cap1).iter().fold(0.0, |s, x| s + x);
        let pos = p.site_pos_mut(f.target_site);
        pos[0] = a[0] + radius * angle.sin();
        pos[2] = a[2] + radius * angle.cos();
        p.site_size_mut(f.target_site)[0] = self.target_radius;
        set_random_joint_angles(p, rng, "finger-turn")
    }

    fn reward(&self, p: &Physics) -> f64 {
        if self.parts.dist_to_target(p) <= 0.0 {
            1.0
        } else {
            0.0
        }
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        let f = &self.parts;
        f.observe(p, out);
        out[9..11].copy_from_slice(&f.target(p));
        out[11] = f.dist_to_target(p);
    }
}
