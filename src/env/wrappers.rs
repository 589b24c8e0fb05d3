//! What an agent steps: dmc2gym's state-vector wrapper ([`StateEnv`]; its pixel twin is
//! [`PixelEnv`]) and [`RunEnv`], either of them, as a run's training or evaluation environment.
use super::{Env, Frame, PixelEnv, RandomState};
use crate::{Error, Result};

/// dmc2gym's `_convert_action`, checked first as its `Box.contains` assert does: an agent action
/// in [-1, 1] (float32) onto the spec's bounds `[lo, hi]`, which dmc2gym holds as float32. It
/// computes in float64, but the bounds' width `hi - lo` in float32, and casts the result to
/// float32; for [-1, 1] that is the identity, for quadruped's [-1, 1.1] not quite.
pub(crate) fn dmc2gym_action(env: &Env, action: &[f32], ctrl: &mut [f64]) -> Result<()> {
    let name = env.name();
    if action.len() != ctrl.len() {
        return Err(Error::Env(format!(
            "{name}: action has {} values, expected {}",
            action.len(),
            ctrl.len()
        )));
    }
    let (low, high) = env.action_bounds();
    for (i, &a) in action.iter().enumerate() {
        // NaN fails this too.
        if !(-1.0..=1.0).contains(&a) {
            return Err(Error::Env(format!(
                "{name}: action[{i}] = {a} is outside the action space [-1, 1]"
            )));
        }
        let (lo, hi) = (low[i] as f32, high[i] as f32);
        let unit = (a as f64 + 1.0) / 2.0;
        ctrl[i] = (unit * (hi - lo) as f64 + lo as f64) as f32 as f64;
    }
    Ok(())
}

/// A state-vector environment with dmc2gym's action repeat.
pub struct StateEnv {
    pub env: Env,
    repeat: usize,
    /// The current observation, as f32.
    pub obs: Vec<f32>,
    ctrl: Vec<f64>,
}

impl StateEnv {
    pub fn new(task: &str, seed: u32, repeat: usize) -> Result<Self> {
        let env = Env::new(task, seed)?;
        let ctrl = vec![0.0; env.action_dim()];
        let obs = vec![0.0; env.obs_dim()];
        Ok(Self {
            env,
            repeat,
            obs,
            ctrl,
        })
    }
    pub fn reset(&mut self) -> Result<()> {
        self.env.reset()?;
        self.copy_obs();
        Ok(())
    }
    fn copy_obs(&mut self) {
        for (o, &v) in self.obs.iter_mut().zip(self.env.observation()) {
            *o = v as f32;
        }
    }
    /// (reward summed over the repeat, done).
    pub fn step(&mut self, action: &[f32]) -> Result<(f64, bool)> {
        dmc2gym_action(&self.env, action, &mut self.ctrl)?;
        let mut reward = 0.0;
        for _ in 0..self.repeat {
            let t = self.env.step(&self.ctrl)?;
            reward += t.reward.unwrap_or(0.0);
            if t.last {
                self.copy_obs();
                return Ok((reward, true));
            }
        }
        self.copy_obs();
        Ok((reward, false))
    }
}

/// The training or evaluation environment of a run.
pub enum RunEnv {
    Pixels(Box<PixelEnv>),
    State(Box<StateEnv>),
}

impl RunEnv {
    /// Pixels of camera `camera` rendered at `render` x `render` when given, else state vectors.
    pub fn new(
        task: &str,
        seed: u32,
        repeat: usize,
        render: Option<(usize, usize)>,
    ) -> Result<Self> {
        Ok(match render {
            Some((side, camera)) => RunEnv::Pixels(Box::new(PixelEnv::with_camera(
                task, seed, repeat, side, camera,
            )?)),
            None => RunEnv::State(Box::new(StateEnv::new(task, seed, repeat)?)),
        })
    }
    pub fn inner(&self) -> &Env {
        match self {
            RunEnv::Pixels(p) => p.env(),
            RunEnv::State(s) => &s.env,
        }
    }
    pub fn action_dim(&self) -> usize {
        self.inner().action_dim()
    }
    pub fn state_dim(&self) -> usize {
        self.inner().obs_dim()
    }
    pub fn rng_words(&self) -> Vec<u32> {
        self.inner().rng().to_words()
    }
    pub fn set_rng(&mut self, rng: RandomState) {
        match self {
            RunEnv::Pixels(p) => p.env_mut().set_rng(rng),
            RunEnv::State(s) => s.env.set_rng(rng),
        }
    }
    pub fn reset(&mut self) -> Result<()> {
        match self {
            RunEnv::Pixels(p) => p.reset().map(|_| ()),
            RunEnv::State(s) => s.reset(),
        }
    }
    /// The current observation: the stacked frames or the state.
    pub fn obs(&self) -> Frame<'_> {
        match self {
            RunEnv::Pixels(p) => Frame::Pixels(p.observation()),
            RunEnv::State(s) => Frame::State(&s.obs),
        }
    }
    /// The newest frame alone (what the replay stores per step).
    pub fn newest(&self) -> Frame<'_> {
        match self {
            RunEnv::Pixels(p) => {
                let o = p.observation();
                Frame::Pixels(&o[o.len() - p.frame_len()..])
            }
            RunEnv::State(s) => Frame::State(&s.obs),
        }
    }
    /// (reward, done).
    pub fn step(&mut self, action: &[f32]) -> Result<(f64, bool)> {
        match self {
            RunEnv::Pixels(p) => p.step(action).map(|s| (s.reward, s.done)),
            RunEnv::State(s) => s.step(action),
        }
    }
    /// Seconds spent rendering so far.
    pub fn render_s(&self) -> f64 {
        match self {
            RunEnv::Pixels(p) => p.render_s,
            RunEnv::State(_) => 0.0,
        }
    }
}
