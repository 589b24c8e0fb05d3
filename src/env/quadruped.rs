//! quadruped: walk and run (docs/environments.md#quadruped).
use super::physics::Physics;
use super::randomizers::normalize;
use super::rewards::{tol, Sigmoid};
use super::rng::RandomState;
use super::Task;
use crate::{Error, Result};
use mujoco_rs::mujoco_c::{mjtJoint, mjtObj, mjtSensor};
use mujoco_rs::prelude::*;

pub const WALK_SPEED: f64 = 0.5;
pub const RUN_SPEED: f64 = 5.0;
/// dm_control sizes the floor to what the time limit lets the robot cover: 20 s x the speed.
pub const TIME_LIMIT: f64 = 20.0;
/// dm_control gives up its height search after this many 1 cm raises.
const MAX_RAISES: usize = 10_000;

/// The model of the move tasks: quadruped.xml with the floor `floor` x `floor` x .5 and the walls,
/// ball, target site, terrain geom and rangefinder sensors taken out (dm_control's `make_model`).
pub fn model(floor: f64) -> Result<Physics> {
    Physics::load_edited("quadruped", |spec| {
        let missing = |kind: &str, name: &str| {
            Error::Env(format!(
                "quadruped.xml has no {kind} '{name}' (scripts/setup installs dm_control's)"
            ))
        };
        *spec
            .geom_mut("floor")
            .ok_or_else(|| missing("geom", "floor"))?
            .size_mut() = [floor, floor, 0.5];
        let err = |e: MjEditError| Error::Env(format!("quadruped.xml: {e}"));
        // SAFETY (each delete): the element is found by name just before, deleted once, and no
        // handle to it is kept.
        for wall in ["wall_px", "wall_py", "wall_nx", "wall_ny", "terrain"] {
            let g = spec.geom_mut(wall).ok_or_else(|| missing("geom", wall))?;
            unsafe { g.delete() }.map_err(err)?;
        }
        let ball = spec
            .body_mut("ball")
            .ok_or_else(|| missing("body", "ball"))?;
        unsafe { ball.delete() }.map_err(err)?;
        let target = spec
            .site_mut("target")
            .ok_or_else(|| missing("site", "target"))?;
        unsafe { target.delete() }.map_err(err)?;
        let rangefinders: Vec<String> = spec
            .sensor_iter()
            .filter(|s| s.type_() == MjtSensor::mjSENS_RANGEFINDER)
            .map(|s| s.name().to_owned())
            .collect();
        for name in &rangefinders {
            let s = spec
                .sensor_mut(name)
                .ok_or_else(|| missing("sensor", name))?;
            unsafe { s.delete() }.map_err(err)?;
        }
        Ok(())
    })
}

/// dm_control's `Move(desired_speed)`: upright, and forward at `speed` or faster.
pub struct Move {
    speed: f64,
    torso: usize,
    root_qpos: usize,
    /// The hinges' qpos and qvel addresses, in joint id order.
    hinges: Vec<(usize, usize)>,
    na: usize,
    velocimeter: usize,
    /// (address, dimension) of the accelerometer and gyro, then of the force and torque sensors.
    imu: Vec<(usize, usize)>,
    force_torque: Vec<(usize, usize)>,
}

impl Move {
    pub fn new(p: &Physics, speed: f64) -> Result<Self> {
        let hinges = (0..p.m().njnt as usize)
            .filter(|&j| p.jnt_type(j) == mjtJoint::mjJNT_HINGE as i32)
            .map(|j| (p.jnt_qposadr(j), p.jnt_dofadr(j)))
            .collect();
        let root = p.id(mjtObj::mjOBJ_JOINT, "root")?;
        Ok(Move {
            speed,
            torso: p.id(mjtObj::mjOBJ_BODY, "torso")?,
            root_qpos: p.jnt_qposadr(root),
            hinges,
            na: p.na(),
            velocimeter: p.sensor_adr("velocimeter")?,
            imu: p.sensors_of_type(&[mjtSensor::mjSENS_GYRO, mjtSensor::mjSENS_ACCELEROMETER]),
            force_torque: p.sensors_of_type(&[mjtSensor::mjSENS_FORCE, mjtSensor::mjSENS_TORQUE]),
        })
    }

    fn upright(&self, p: &Physics) -> f64 {
        p.xmat(self.torso)[8]
    }

    /// Raises the torso from z = 0 in 1 cm steps until nothing touches (dm_control's
    /// `_find_non_contacting_height`): each try is a reset, the root's pose, and a forward; a try
    /// whose forward fails (a full contact buffer) counts as touching.
    fn find_non_contacting_height(&self, p: &mut Physics, orientation: &[f64; 4]) -> Result<()> {
        let mut z = 0.0;
        for _ in 0..=MAX_RAISES {
            // reset_context: a failing reset is ignored, a failing forward skips the count update.
            let _ = p.reset();
            let q = &mut p.qpos_mut()[self.root_qpos..self.root_qpos + 7];
            q[..3].copy_from_slice(&[0.0, 0.0, z]);
            q[3..].copy_from_slice(orientation);
            let _ = p.forward();
            if p.ncon() == 0 {
                return Ok(());
            }
            z += 0.01;
        }
        Err(Error::Env(
            "quadruped: no non-contacting height in 10000 raises".into(),
        ))
    }
}

impl Task for Move {
    fn obs_dim(&self) -> usize {
        let sensors = |s: &[(usize, usize)]| s.iter().map(|&(_, d)| d).sum::<usize>();
        // egocentric state (hinge qpos, hinge qvel, act), velocity, upright, imu, force-torque.
        2 * self.hinges.len() + self.na + 3 + 1 + sensors(&self.imu) + sensors(&self.force_torque)
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()> {
        let mut orientation = [0.0; 4];
        orientation
            .iter_mut()
            .for_each(|x| *x = rng.standard_normal());
        normalize(&mut orientation);
        self.find_non_contacting_height(p, &orientation)
    }

    fn reward(&self, p: &Physics) -> f64 {
        // Zero upside down, one with the torso's z-axis up.
        let upright = tol(
            self.upright(p),
            (1.0, f64::INFINITY),
            2.0,
            Sigmoid::Linear,
            0.0,
        );
        let forward = p.sensordata()[self.velocimeter];
        let moving = tol(
            forward,
            (self.speed, f64::INFINITY),
            self.speed,
            Sigmoid::Linear,
            0.5,
        );
        upright * moving
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        let (qpos, qvel, s) = (p.qpos(), p.qvel(), p.sensordata());
        let mut i = 0;
        let mut push = |v: f64| {
            out[i] = v;
            i += 1;
        };
        self.hinges.iter().for_each(|&(q, _)| push(qpos[q]));
        self.hinges.iter().for_each(|&(_, v)| push(qvel[v]));
        p.act().iter().for_each(|&a| push(a));
        s[self.velocimeter..self.velocimeter + 3]
            .iter()
            .for_each(|&v| push(v));
        push(self.upright(p));
        for &(adr, dim) in &self.imu {
            s[adr..adr + dim].iter().for_each(|&v| push(v));
        }
        for &(adr, dim) in &self.force_torque {
            s[adr..adr + dim].iter().for_each(|&v| push(v.asinh()));
        }
    }
}
