//! `pcr-gpu env-replay`: an episode file (task, seed, optional injected state, actions) replayed
//! through [`Env`], with the rewards, discounts and observations it produced.
use super::{Env, Physics};
use crate::{Error, Result};
use mujoco_rs::mujoco_c::mjtObj;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Episode {
    pub task: String,
    pub seed: u32,
    #[serde(default)]
    pub init: Option<Init>,
    pub actions: Vec<Vec<f64>>,
    #[serde(default)]
    pub frames_at: Vec<u64>,
}

/// A state written over the one the seeded reset produced.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Init {
    pub qpos: Option<Vec<f64>>,
    pub qvel: Option<Vec<f64>>,
    pub act: Option<Vec<f64>>,
    pub qacc_warmstart: Option<Vec<f64>>,
    pub time: Option<f64>,
    /// `"field:name"` -> the new row, e.g. `"geom_pos:target": [x, y, z]`.
    #[serde(default)]
    pub model: BTreeMap<String, Vec<f64>>,
}

#[derive(Serialize, Debug)]
pub struct Outcome {
    /// None (JSON null) where dm_control's TimeStep has none: a step that reset after the last one.
    pub rewards: Vec<Option<f64>>,
    pub discounts: Vec<Option<f64>>,
    pub observations: Vec<Vec<f64>>,
}

/// The model rows `"field:name"` may name: (field, object kind, values per row).
const FIELDS: &[(&str, mjtObj, usize)] = &[
    ("body_pos", mjtObj::mjOBJ_BODY, 3),
    ("body_quat", mjtObj::mjOBJ_BODY, 4),
    ("body_ipos", mjtObj::mjOBJ_BODY, 3),
    ("body_iquat", mjtObj::mjOBJ_BODY, 4),
    ("body_mass", mjtObj::mjOBJ_BODY, 1),
    ("body_inertia", mjtObj::mjOBJ_BODY, 3),
    ("jnt_range", mjtObj::mjOBJ_JOINT, 2),
    ("jnt_stiffness", mjtObj::mjOBJ_JOINT, 1),
    ("dof_damping", mjtObj::mjOBJ_JOINT, 1),
    ("dof_armature", mjtObj::mjOBJ_JOINT, 1),
    ("dof_frictionloss", mjtObj::mjOBJ_JOINT, 1),
    ("geom_pos", mjtObj::mjOBJ_GEOM, 3),
    ("geom_quat", mjtObj::mjOBJ_GEOM, 4),
    ("geom_size", mjtObj::mjOBJ_GEOM, 3),
    ("geom_friction", mjtObj::mjOBJ_GEOM, 3),
    ("geom_rgba", mjtObj::mjOBJ_GEOM, 4),
    ("site_pos", mjtObj::mjOBJ_SITE, 3),
    ("site_quat", mjtObj::mjOBJ_SITE, 4),
    ("site_size", mjtObj::mjOBJ_SITE, 3),
    ("site_rgba", mjtObj::mjOBJ_SITE, 4),
    ("actuator_gear", mjtObj::mjOBJ_ACTUATOR, 6),
    ("actuator_ctrlrange", mjtObj::mjOBJ_ACTUATOR, 2),
    ("cam_pos", mjtObj::mjOBJ_CAMERA, 3),
    ("cam_quat", mjtObj::mjOBJ_CAMERA, 4),
    ("light_pos", mjtObj::mjOBJ_LIGHT, 3),
    ("light_dir", mjtObj::mjOBJ_LIGHT, 3),
    ("mat_rgba", mjtObj::mjOBJ_MATERIAL, 4),
];

enum Row {
    F64(*mut f64),
    F32(*mut f32),
}

/// Locates the model row `"field:name"`: its first value and its length. dof_* rows are named by
/// their (single-dof) joint, as dm_control's named indexing does.
fn model_row(p: &mut Physics, key: &str) -> Result<(Row, usize)> {
    let (field, name) = key
        .split_once(':')
        .ok_or_else(|| Error::Env(format!("init.model key '{key}' is not \"field:name\"")))?;
    let &(_, kind, width) = FIELDS.iter().find(|f| f.0 == field).ok_or_else(|| {
        let names: Vec<&str> = FIELDS.iter().map(|f| f.0).collect();
        Error::Env(format!(
            "init.model: unknown field '{field}' in '{key}'; supported: {}",
            names.join(", ")
        ))
    })?;
    let id = p
        .id(kind, name)
        .map_err(|_| Error::Env(format!("init.model: '{key}': no {kind:?} named '{name}'")))?;
    let row = if field.starts_with("dof_") {
        use mujoco_rs::mujoco_c::mjtJoint;
        let (dof, ty) = (p.jnt_dofadr(id), p.jnt_type(id));
        if ty != mjtJoint::mjJNT_HINGE as i32 && ty != mjtJoint::mjJNT_SLIDE as i32 {
            return Err(Error::Env(format!(
                "init.model: '{key}': joint has several dofs"
            )));
        }
        dof
    } else {
        id
    };
    let m = p.m_mut();
    let at = row * width;
    // SAFETY: `row` is a valid id of the field's object kind and `width` its row length.
    let r = unsafe {
        match field {
            "body_pos" => Row::F64(m.body_pos.add(at)),
            "body_quat" => Row::F64(m.body_quat.add(at)),
            "body_ipos" => Row::F64(m.body_ipos.add(at)),
            "body_iquat" => Row::F64(m.body_iquat.add(at)),
            "body_mass" => Row::F64(m.body_mass.add(at)),
            "body_inertia" => Row::F64(m.body_inertia.add(at)),
            "jnt_range" => Row::F64(m.jnt_range.add(at)),
            "jnt_stiffness" => Row::F64(m.jnt_stiffness.add(at)),
            "dof_damping" => Row::F64(m.dof_damping.add(at)),
            "dof_armature" => Row::F64(m.dof_armature.add(at)),
            "dof_frictionloss" => Row::F64(m.dof_frictionloss.add(at)),
            "geom_pos" => Row::F64(m.geom_pos.add(at)),
            "geom_quat" => Row::F64(m.geom_quat.add(at)),
            "geom_size" => Row::F64(m.geom_size.add(at)),
            "geom_friction" => Row::F64(m.geom_friction.add(at)),
            "site_pos" => Row::F64(m.site_pos.add(at)),
            "site_quat" => Row::F64(m.site_quat.add(at)),
            "site_size" => Row::F64(m.site_size.add(at)),
            "actuator_gear" => Row::F64(m.actuator_gear.add(at)),
            "actuator_ctrlrange" => Row::F64(m.actuator_ctrlrange.add(at)),
            "cam_pos" => Row::F64(m.cam_pos.add(at)),
            "cam_quat" => Row::F64(m.cam_quat.add(at)),
            "light_pos" => Row::F64(m.light_pos.add(at)),
            "light_dir" => Row::F64(m.light_dir.add(at)),
            "mat_rgba" => Row::F32(m.mat_rgba.add(at)),
            // The colour rows are float32 in mjModel.
            "geom_rgba" => Row::F32(m.geom_rgba.add(at)),
            _ => Row::F32(m.site_rgba.add(at)),
        }
    };
    Ok((r, width))
}

/// Reads the model row `"field:name"` (as f64).
pub fn get_model_row(p: &mut Physics, key: &str) -> Result<Vec<f64>> {
    let (r, w) = model_row(p, key)?;
    // SAFETY: model_row returned `w` valid values.
    Ok(unsafe {
        match r {
            Row::F64(x) => std::slice::from_raw_parts(x, w).to_vec(),
            Row::F32(x) => std::slice::from_raw_parts(x, w)
                .iter()
                .map(|&v| v as f64)
                .collect(),
        }
    })
}

/// Overwrites the model row `"field:name"`.
pub fn set_model_row(p: &mut Physics, key: &str, v: &[f64]) -> Result<()> {
    let (r, w) = model_row(p, key)?;
    if v.len() != w {
        return Err(Error::Env(format!(
            "init.model: '{key}' needs {w} values, got {}",
            v.len()
        )));
    }
    // SAFETY: model_row returned `w` valid values.
    unsafe {
        match r {
            Row::F64(x) => std::slice::from_raw_parts_mut(x, w).copy_from_slice(v),
            Row::F32(x) => {
                for (k, val) in v.iter().enumerate() {
                    *x.add(k) = *val as f32;
                }
            }
        }
    }
    Ok(())
}

fn put(what: &str, dst: &mut [f64], src: &Option<Vec<f64>>) -> Result<()> {
    if let Some(v) = src {
        if v.len() != dst.len() {
            return Err(Error::Env(format!(
                "init.{what} has {} values, the model has {}",
                v.len(),
                dst.len()
            )));
        }
        dst.copy_from_slice(v);
    }
    Ok(())
}

/// Writes `init` over the current state, then forwards with actuation disabled.
pub fn inject(env: &mut Env, init: &Init) -> Result<()> {
    let p = env.physics_mut();
    put("qpos", p.qpos_mut(), &init.qpos)?;
    put("qvel", p.qvel_mut(), &init.qvel)?;
    put("act", p.act_mut(), &init.act)?;
    put(
        "qacc_warmstart",
        p.qacc_warmstart_mut(),
        &init.qacc_warmstart,
    )?;
    if let Some(t) = init.time {
        p.set_time(t);
    }
    for (k, v) in &init.model {
        set_model_row(p, k, v)?;
    }
    p.forward()?;
    env.refresh_observation();
    Ok(())
}

/// Replays an episode: build with `seed`, reset once, optionally inject, apply the actions.
pub fn replay(ep: &Episode) -> Result<Outcome> {
    replay_frames(ep, false).map(|(o, _)| o)
}

/// The 100 x 100 renders from the task's camera (height x width x 3 RGB) of the states after
/// `k` actions, for each `k` of `frames_at`, in that order.
pub type Frames = Vec<(u64, Vec<u8>)>;

/// [`replay`], and with `render` the frames of `frames_at` (each must be at most the number of
/// actions).
pub fn replay_frames(ep: &Episode, render: bool) -> Result<(Outcome, Frames)> {
    if let Some(&k) = ep.frames_at.iter().find(|&&k| k > ep.actions.len() as u64) {
        return Err(Error::Env(format!(
            "frames_at: {k} is beyond the {} actions",
            ep.actions.len()
        )));
    }
    let mut env = Env::new(&ep.task, ep.seed)?;
    let size = super::pixels::IMAGE_SIZE;
    let mut renderer = if render && !ep.frames_at.is_empty() {
        Some(super::Renderer::with_camera(
            env.physics(),
            size,
            size,
            env.camera(),
        )?)
    } else {
        None
    };
    let mut frames = Frames::new();
    let mut grab = |env: &mut Env, k: u64, frames: &mut Frames| -> Result<()> {
        if let Some(r) = renderer.as_mut() {
            if ep.frames_at.contains(&k) {
                frames.push((k, r.render_hwc(env.physics_mut())?.to_vec()));
            }
        }
        Ok(())
    };
    env.reset()?;
    if let Some(init) = &ep.init {
        inject(&mut env, init)?;
    }
    let mut out = Outcome {
        rewards: Vec::with_capacity(ep.actions.len()),
        discounts: Vec::with_capacity(ep.actions.len()),
        observations: Vec::with_capacity(ep.actions.len() + 1),
    };
    out.observations.push(env.observation().to_vec());
    grab(&mut env, 0, &mut frames)?;
    for (k, a) in ep.actions.iter().enumerate() {
        let ts = env
            .step(a)
            .map_err(|e| Error::Env(format!("action {k}: {e}")))?;
        out.rewards.push(ts.reward);
        out.discounts.push(ts.discount);
        out.observations.push(env.observation().to_vec());
        grab(&mut env, k as u64 + 1, &mut frames)?;
    }
    Ok((out, frames))
}

/// Writes each frame as `dir/frame-K.png` (each atomically; the folder is created if missing).
pub fn write_frames(dir: &Path, frames: &Frames) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::Env(format!("{}: {e}", dir.display())))?;
    let size = super::pixels::IMAGE_SIZE;
    for (k, hwc) in frames {
        crate::media::write_png(&dir.join(format!("frame-{k}.png")), hwc, size, size)?;
    }
    Ok(())
}

/// Parses an episode file; the error is one line naming the file.
pub fn read_episode(path: &Path) -> Result<Episode> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Env(format!("{}: {e}", path.display())))?;
    serde_json::from_str(&text)
        .map_err(|e| Error::Env(format!("{}: malformed episode: {e}", path.display())))
}

/// Writes `bytes` atomically ([`crate::atomic`]), so a failure never leaves a partial file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::atomic::write_atomic(path, bytes)
        .map_err(|e| Error::Env(format!("{}: {e}", path.display())))
}
