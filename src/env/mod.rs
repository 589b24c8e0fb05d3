//! DeepMind Control tasks on MuJoCo, seed for seed identical to dm_control 1.0.50 (the
//! specification is docs/environments.md): the task RNG, `tolerance`, the physics wrapper, one
//! file per domain, and the control loop ([`Env`]). Also locates what `scripts/setup` installed.
use crate::{Error, Result};
use std::path::PathBuf;

mod acrobot;
mod ball_in_cup;
pub mod bench;
pub mod blas;
mod cartpole;
mod cheetah;
mod finger;
mod hopper;
mod humanoid;
mod pendulum;
pub mod physics;
pub mod pixels;
mod point_mass;
mod quadruped;
mod randomizers;
mod reacher;
pub mod replay;
pub mod rewards;
pub mod rng;
mod walker;
pub mod wrappers;

pub use physics::Physics;
pub use pixels::{PixelEnv, PixelStep, Renderer};
pub use rng::RandomState;
pub use wrappers::{RunEnv, StateEnv};

/// One observation: stacked camera frames (uint8, channels first) or a state vector.
#[derive(Clone, Copy, Debug)]
pub enum Frame<'a> {
    Pixels(&'a [u8]),
    State(&'a [f32]),
}

/// One task: its domain, dm_control's control timestep and time limit, and how its task is built.
#[derive(Clone, Copy)]
pub struct TaskSpec {
    /// `domain-task`, with dm_control's names.
    pub name: &'static str,
    pub domain: &'static str,
    /// dm_control's `control_timestep`; None: the physics timestep (one substep).
    control_dt: Option<f64>,
    time_limit: f64,
    /// One of the paper's six (its Table 1).
    pub paper: bool,
    /// The camera its pixels come from: what DrQ, DrQ-v2 and Dreamer render for the task.
    pub camera: usize,
    /// Loads the task's model: the domain's XML, or for quadruped an edited one.
    model: fn(&str) -> Result<Physics>,
    build: fn(&Physics) -> Result<Box<dyn Task + Send>>,
}

macro_rules! spec {
    ($name:literal, $domain:literal, $dt:expr, $limit:expr, $paper:expr, |$p:ident| $make:expr) => {
        spec!($name, $domain, $dt, $limit, $paper, camera 0, model Physics::load, |$p| $make)
    };
    ($name:literal, $domain:literal, $dt:expr, $limit:expr, $paper:expr, camera $camera:expr,
     model $model:expr, |$p:ident| $make:expr) => {
        TaskSpec {
            name: $name,
            domain: $domain,
            control_dt: $dt,
            time_limit: $limit,
            paper: $paper,
            camera: $camera,
            model: $model,
            build: |$p| Ok(Box::new($make?)),
        }
    };
}

/// Every task, the paper's six first, then by domain (docs/environments.md#tasks).
pub const SPECS: [TaskSpec; 25] = [
    spec!("cartpole-swingup", "cartpole", None, 10.0, true, |p| {
        cartpole::Balance::new(p, true, false)
    }),
    spec!("reacher-easy", "reacher", None, 20.0, true, |p| {
        reacher::Reacher::new(p, reacher::EASY_TARGET)
    }),
    spec!("cheetah-run", "cheetah", None, 10.0, true, |p| {
        cheetah::Run::new(p)
    }),
    spec!("walker-walk", "walker", Some(0.025), 25.0, true, |p| {
        walker::PlanarWalker::new(p, walker::WALK_SPEED)
    }),
    spec!(
        "ball_in_cup-catch",
        "ball_in_cup",
        Some(0.02),
        20.0,
        true,
        |p| ball_in_cup::Catch::new(p)
    ),
    spec!("finger-spin", "finger", Some(0.02), 20.0, true, |p| {
        finger::Spin::new(p)
    }),
    spec!("cartpole-balance", "cartpole", None, 10.0, false, |p| {
        cartpole::Balance::new(p, false, false)
    }),
    spec!(
        "cartpole-balance_sparse",
        "cartpole",
        None,
        10.0,
        false,
        |p| cartpole::Balance::new(p, false, true)
    ),
    spec!(
        "cartpole-swingup_sparse",
        "cartpole",
        None,
        10.0,
        false,
        |p| cartpole::Balance::new(p, true, true)
    ),
    spec!("reacher-hard", "reacher", None, 20.0, false, |p| {
        reacher::Reacher::new(p, reacher::HARD_TARGET)
    }),
    spec!("finger-turn_easy", "finger", Some(0.02), 20.0, false, |p| {
        finger::Turn::new(p, finger::EASY_TARGET_SIZE)
    }),
    spec!("finger-turn_hard", "finger", Some(0.02), 20.0, false, |p| {
        finger::Turn::new(p, finger::HARD_TARGET_SIZE)
    }),
    spec!("walker-stand", "walker", Some(0.025), 25.0, false, |p| {
        walker::PlanarWalker::new(p, 0.0)
    }),
    spec!("walker-run", "walker", Some(0.025), 25.0, false, |p| {
        walker::PlanarWalker::new(p, walker::RUN_SPEED)
    }),
    spec!("acrobot-swingup", "acrobot", None, 10.0, false, |p| {
        acrobot::Balance::new(p, false)
    }),
    spec!(
        "acrobot-swingup_sparse",
        "acrobot",
        None,
        10.0,
        false,
        |p| acrobot::Balance::new(p, true)
    ),
    spec!("pendulum-swingup", "pendulum", None, 20.0, false, |p| {
        pendulum::Swingup::new(p)
    }),
    spec!("hopper-stand", "hopper", Some(0.02), 20.0, false, |p| {
        hopper::Hopper::new(p, false)
    }),
    spec!("hopper-hop", "hopper", Some(0.02), 20.0, false, |p| {
        hopper::Hopper::new(p, true)
    }),
    spec!(
        "humanoid-stand",
        "humanoid",
        Some(0.025),
        25.0,
        false,
        |p| humanoid::Humanoid::new(p, 0.0)
    ),
    spec!("humanoid-walk", "humanoid", Some(0.025), 25.0, false, |p| {
        humanoid::Humanoid::new(p, humanoid::WALK_SPEED)
    }),
    spec!("humanoid-run", "humanoid", Some(0.025), 25.0, false, |p| {
        humanoid::Humanoid::new(p, humanoid::RUN_SPEED)
    }),
    spec!("point_mass-easy", "point_mass", None, 20.0, false, |p| {
        point_mass::Easy::new(p)
    }),
    spec!(
        "quadruped-walk",
        "quadruped",
        Some(0.02),
        quadruped::TIME_LIMIT,
        false,
        camera 2,
        model |_| quadruped::model(quadruped::TIME_LIMIT * quadruped::WALK_SPEED),
        |p| quadruped::Move::new(p, quadruped::WALK_SPEED)
    ),
    spec!(
        "quadruped-run",
        "quadruped",
        Some(0.02),
        quadruped::TIME_LIMIT,
        false,
        camera 2,
        model |_| quadruped::model(quadruped::TIME_LIMIT * quadruped::RUN_SPEED),
        |p| quadruped::Move::new(p, quadruped::RUN_SPEED)
    ),
];

/// The tasks' names, in [`SPECS`]'s order.
pub const TASKS: [&str; SPECS.len()] = {
    let mut out = [""; SPECS.len()];
    let mut i = 0;
    while i < SPECS.len() {
        out[i] = SPECS[i].name;
        i += 1;
    }
    out
};

/// The paper's six, in its order.
pub const PAPER_TASKS: [&str; 6] = {
    let mut out = [""; 6];
    let mut i = 0;
    while i < 6 {
        assert!(SPECS[i].paper);
        out[i] = SPECS[i].name;
        i += 1;
    }
    out
};

/// The spec of a task by name.
pub fn spec(task: &str) -> Option<&'static TaskSpec> {
    SPECS.iter().find(|s| s.name == task)
}

/// How many cameras the task's model has (each model is loaded once, on first ask).
pub fn camera_count(task: &str) -> Result<usize> {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static COUNTS: OnceLock<Mutex<HashMap<&'static str, usize>>> = OnceLock::new();
    let spec = spec(task).ok_or_else(|| Error::Env(unknown_task(task)))?;
    let counts = COUNTS.get_or_init(Default::default);
    if let Some(&n) = counts.lock().expect("camera counts").get(spec.domain) {
        return Ok(n);
    }
    let n = (spec.model)(spec.domain)?.m().ncam as usize;
    counts.lock().expect("camera counts").insert(spec.domain, n);
    Ok(n)
}

/// What an unknown task name is told, in one line: the nearest task (by edit distance) and all.
pub fn unknown_task(task: &str) -> String {
    let nearest = TASKS
        .iter()
        .min_by_key(|t| strsim::levenshtein(task, t))
        .expect("there are tasks");
    format!(
        "unknown task '{task}': did you mean '{nearest}'? (`pcr-gpu tasks` lists all {}: {})",
        TASKS.len(),
        TASKS.join(", ")
    )
}

/// What a domain file provides: the episode initialisation, reward and flat observation.
pub(crate) trait Task {
    fn obs_dim(&self) -> usize;
    /// Runs between `physics.reset()` and the final forward; may edit the model.
    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut RandomState) -> Result<()>;
    fn reward(&self, p: &Physics) -> f64;
    /// Writes the observation dict's values, concatenated in dm_control's key order.
    fn observe(&self, p: &Physics, out: &mut [f64]);
}

/// What one `step` returned: dm_control's TimeStep without the observation (see [`Env::observation`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeStep {
    /// None on the first step of an episode (a reset).
    pub reward: Option<f64>,
    pub discount: Option<f64>,
    pub first: bool,
    pub last: bool,
}

/// One task with dm_control's `control.Environment` loop (docs/environments.md#control-loop): the
/// RNG is seeded once and every reset draws from it in sequence; episodes last 1000 control steps.
pub struct Env {
    name: &'static str,
    camera: usize,
    physics: Physics,
    task: Box<dyn Task + Send>,
    rng: RandomState,
    n_sub_steps: usize,
    step_limit: f64,
    step_count: u64,
    reset_next: bool,
    obs: Vec<f64>,
    action_low: Vec<f64>,
    action_high: Vec<f64>,
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env")
            .field("task", &self.name)
            .field("step_count", &self.step_count)
            .finish()
    }
}

impl Env {
    /// `suite.load(domain, task, task_kwargs={'random': seed})`, not yet reset.
    pub fn new(task: &str, seed: u32) -> Result<Env> {
        let spec = spec(task).ok_or_else(|| Error::Env(unknown_task(task)))?;
        let (name, control_dt, time_limit) = (spec.name, spec.control_dt, spec.time_limit);
        let physics = (spec.model)(spec.domain)?;
        let task = (spec.build)(&physics)?;
        let dt = physics.m().opt.timestep;
        let n_sub_steps = match control_dt {
            Some(c) => {
                let n = (c / dt).round();
                if (n * dt - c).abs() > 1e-8 {
                    return Err(Error::Env(format!(
                        "{name}: control timestep {c} is not a multiple of {dt}"
                    )));
                }
                n as usize
            }
            None => 1,
        };
        let obs = vec![0.0; task.obs_dim()];
        let (action_low, action_high) = physics.action_bounds();
        Ok(Env {
            name,
            camera: spec.camera,
            step_limit: time_limit / (dt * n_sub_steps as f64),
            physics,
            task,
            rng: RandomState::new(seed),
            n_sub_steps,
            step_count: 0,
            reset_next: true,
            obs,
            action_low,
            action_high,
        })
    }

    pub fn name(&self) -> &'static str {
        self.name
    }
    /// The camera the task's pixels come from ([`TaskSpec::camera`]).
    pub fn camera(&self) -> usize {
        self.camera
    }
    pub fn action_dim(&self) -> usize {
        self.physics.nu()
    }
    pub fn obs_dim(&self) -> usize {
        self.obs.len()
    }
    /// The action spec's bounds, per actuator: its ctrlrange ([-1, 1] but for quadruped's).
    pub fn action_bounds(&self) -> (&[f64], &[f64]) {
        (&self.action_low, &self.action_high)
    }
    pub fn n_sub_steps(&self) -> usize {
        self.n_sub_steps
    }
    /// Control steps per episode (1000 for every task).
    pub fn step_limit(&self) -> f64 {
        self.step_limit
    }
    pub fn physics(&self) -> &Physics {
        &self.physics
    }
    /// For state injection; call [`Env::refresh_observation`] after editing.
    pub fn physics_mut(&mut self) -> &mut Physics {
        &mut self.physics
    }
    /// The task RNG (for checkpoints; only meaningful between episodes).
    pub fn rng(&self) -> &RandomState {
        &self.rng
    }
    /// Replaces the task RNG and ends the episode: the next step resets.
    pub fn set_rng(&mut self, rng: RandomState) {
        self.rng = rng;
        self.reset_next = true;
    }
    /// The observation of the current state (flat, dm_control's key order).
    pub fn observation(&self) -> &[f64] {
        &self.obs
    }
    pub fn refresh_observation(&mut self) {
        self.task.observe(&self.physics, &mut self.obs);
    }
    /// The reward of the current state.
    pub fn reward(&self) -> f64 {
        self.task.reward(&self.physics)
    }

    /// Starts an episode: reset, the task's draws from the shared RNG, forward.
    pub fn reset(&mut self) -> Result<TimeStep> {
        self.step_count = 0;
        self.reset_next = false;
        // dm_control swallows physics errors of the reset itself (reset_context).
        let _ = self.physics.reset();
        if let Err(e) = self
            .task
            .initialize_episode(&mut self.physics, &mut self.rng)
            .and_then(|_| self.physics.forward())
        {
            self.reset_next = true;
            return Err(e);
        }
        self.refresh_observation();
        Ok(TimeStep {
            reward: None,
            discount: None,
            first: true,
            last: false,
        })
    }

    /// One control step: `ctrl = action` (f64, unclipped), `n_sub_steps` physics steps, then reward
    /// and observation of the new state. The action space is ctrlrange ([`Env::action_bounds`]), but
    /// like dm_control a finite value outside it is applied as given: MuJoCo clamps it to
    /// ctrlrange, and cartpole's control cost sees the raw value. Wrong length or a non-finite
    /// value is an error. After the last step (or before the first) it resets
    /// instead, ignoring the action, as dm_control does. No allocation.
    pub fn step(&mut self, action: &[f64]) -> Result<TimeStep> {
        if self.reset_next {
            return self.reset();
        }
        let nu = self.physics.nu();
        if action.len() != nu {
            return Err(Error::Env(format!(
                "{}: action has {} values, expected {nu}",
                self.name,
                action.len()
            )));
        }
        if let Some((i, a)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(Error::Env(format!(
                "{}: action[{i}] = {a} is not finite",
                self.name
            )));
        }
        self.physics.ctrl_mut().copy_from_slice(action);
        if let Err(e) = self.physics.step(self.n_sub_steps) {
            // MuJoCo reset the data on a bad state; the episode cannot go on.
            self.reset_next = true;
            return Err(e);
        }
        let reward = self.task.reward(&self.physics);
        self.refresh_observation();
        self.step_count += 1;
        let last = self.step_count as f64 >= self.step_limit;
        self.reset_next = last;
        Ok(TimeStep {
            reward: Some(reward),
            discount: Some(1.0),
            first: false,
            last,
        })
    }
}

/// Where `scripts/setup` unpacked MuJoCo and the suite XMLs: `PCR_ASSETS_DIR` at run time, else the
/// repository's `.deps/` as recorded at build time (.cargo/config.toml).
pub fn assets_dir() -> PathBuf {
    std::env::var_os("PCR_ASSETS_DIR")
        .map(PathBuf::from)
        .or_else(|| option_env!("PCR_ASSETS_DIR").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(".deps"))
}

/// The dm_control 1.0.50 suite folder (`*.xml`, `common/*.xml`).
pub fn suite_dir() -> Result<PathBuf> {
    suite_dir_in(&assets_dir())
}

fn suite_dir_in(assets: &std::path::Path) -> Result<PathBuf> {
    let dir = assets.join("dm_control").join("suite");
    if dir.join(".complete").is_file() {
        Ok(dir)
    } else {
        Err(Error::Setup(format!(
            "the dm_control suite XMLs are missing from {}",
            dir.display()
        )))
    }
}

/// The XML of one domain, e.g. `cartpole`.
pub fn domain_xml(domain: &str) -> Result<PathBuf> {
    let p = suite_dir()?.join(format!("{domain}.xml"));
    if p.is_file() {
        Ok(p)
    } else {
        Err(Error::Setup(format!("{} is missing", p.display())))
    }
}

/// The MuJoCo version the binary is running against, e.g. "3.17.0".
pub fn mujoco_version() -> String {
    // SAFETY: returns a pointer to a static NUL-terminated string.
    unsafe { std::ffi::CStr::from_ptr(mujoco_rs::mujoco_c::mj_versionString()) }
        .to_string_lossy()
        .into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mujoco_rs::prelude::*;

    #[test]
    fn setup_provides_mujoco_3_17_and_every_paper_domain() {
        assert_eq!(mujoco_version(), "3.17.0");
        for d in [
            "cartpole",
            "reacher",
            "cheetah",
            "walker",
            "ball_in_cup",
            "finger",
        ] {
            let m = MjModel::from_xml(domain_xml(d).unwrap()).unwrap();
            let mut data = m.make_data();
            for _ in 0..10 {
                data.step();
            }
            assert!(m.ffi().nq > 0, "{d}");
        }
    }

    #[test]
    fn missing_assets_name_the_setup_script() {
        let empty = std::env::temp_dir().join(format!("pcr-no-assets-{}", std::process::id()));
        std::fs::create_dir_all(&empty).unwrap();
        let e = suite_dir_in(&empty).unwrap_err().to_string();
        assert!(e.contains("scripts/setup") && e.contains("missing"), "{e}");
        std::fs::remove_dir_all(&empty).unwrap();
    }
}
