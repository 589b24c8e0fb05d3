//! dm_control's `randomize_limited_and_rotational_joints` (docs/environments.md#joint-randomizer).
use super::physics::Physics;
use super::rng::RandomState;
use crate::{Error, Result};
use mujoco_rs::mujoco_c::mjtJoint;

/// Numpy's pi, so an unlimited hinge is drawn from `uniform(-pi, pi)` exactly.
const PI: f64 = std::f64::consts::PI;

/// `v /= np.linalg.norm(v)`.
pub(crate) fn normalize(v: &mut [f64]) {
    let n = super::blas::norm(v);
    v.iter_mut().for_each(|x| *x /= n);
}

/// Draws every joint in id order: limited hinge/slide uniform in range, unlimited hinge in
/// [-pi, pi), unlimited ball a normalised Gaussian quaternion, free joints a normalised uniform
/// quaternion; unlimited slides keep qpos0. No forward is run.
pub fn randomize_limited_and_rotational_joints(
    p: &mut Physics,
    rng: &mut RandomState,
) -> Result<()> {
    let njnt = p.m().njnt as usize;
    for j in 0..njnt {
        let (ty, limited, adr) = (p.jnt_type(j), p.jnt_limited(j), p.jnt_qposadr(j));
        let (lo, hi) = p.jnt_range(j);
        let hinge = ty == mjtJoint::mjJNT_HINGE as i32;
        let slide = ty == mjtJoint::mjJNT_SLIDE as i32;
        let ball = ty == mjtJoint::mjJNT_BALL as i32;
        let free = ty == mjtJoint::mjJNT_FREE as i32;
        if limited {
            if hinge || slide {
                p.qpos_mut()[adr] = rng.uniform(lo, hi);
            } else if ball {
                // Not in any of the six tasks; kept out rather than approximated.
                return Err(Error::Env("limited ball joints are not supported".into()));
            }
        } else if hinge {
            p.qpos_mut()[adr] = rng.uniform(-PI, PI);
        } else if ball {
            let mut q = [0.0; 4];
            q.iter_mut().for_each(|x| *x = rng.standard_normal());
            normalize(&mut q);
            p.qpos_mut()[adr..adr + 4].copy_from_slice(&q);
        } else if free {
            let mut q = [0.0; 4];
            q.iter_mut().for_each(|x| *x = rng.random_sample());
            normalize(&mut q);
            p.qpos_mut()[adr + 3..adr + 7].copy_from_slice(&q);
        }
    }
    Ok(())
}

/// The joint randomizer, a forward, again while anything is in contact: finger's
/// `_set_random_joint_angles` (at most `max_attempts`, then an error naming `task`) and humanoid's
/// loop (no limit: `None`).
pub fn randomize_until_no_contact(
    p: &mut Physics,
    rng: &mut RandomState,
    max_attempts: Option<usize>,
    task: &str,
) -> Result<()> {
    let mut attempts = 0;
    while max_attempts.is_none_or(|m| attempts < m) {
        randomize_limited_and_rotational_joints(p, rng)?;
        p.forward()?;
        if p.ncon() == 0 {
            return Ok(());
        }
        attempts += 1;
    }
    Err(Error::Env(format!(
        "{task}: no contact-free initial state in {attempts} attempts"
    )))
}
