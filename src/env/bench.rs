//! `pcr-gpu bench env`: control steps per second of each task, physics only (state observations)
//! and with pixels (a 100 x 100 render from the task's camera after every `repeat` control steps,
//! as [`PixelEnv`] does), under uniform random actions. benches/dmc_reference.py measures
//! dm_control the same way. With several trials a line gives their median rate: a pixel rate on a
//! shared VM moves by up to 40% from one measurement to the next.
use super::{Env, PixelEnv, RandomState};
use crate::Result;
use serde::Serialize;
use std::time::Instant;

#[derive(Serialize, Debug, Clone)]
pub struct EnvRate {
    pub implementation: &'static str,
    pub task: String,
    /// "state" (physics, reward and observation only) or "pixels".
    pub mode: &'static str,
    /// Control steps per render in pixel mode (1: a render after every control step).
    pub repeat: usize,
    /// Control steps of one trial.
    pub control_steps: usize,
    /// `control_steps` at the median rate (the median trial's seconds for an odd count).
    pub seconds: f64,
    /// The median of the trials' rates.
    pub control_steps_per_s: f64,
    pub trials: usize,
    /// Each trial's rate, in the order measured.
    pub trial_rates: Vec<f64>,
}

impl EnvRate {
    /// The trials of one task and mode, as one line: their median rate (the mean of the middle
    /// two for an even count).
    pub fn median(trials: &[EnvRate]) -> EnvRate {
        assert!(!trials.is_empty(), "no trials");
        let rates: Vec<f64> = trials.iter().map(|t| t.control_steps_per_s).collect();
        let mut sorted = rates.clone();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = (sorted[(n - 1) / 2] + sorted[n / 2]) / 2.0;
        let first = &trials[0];
        EnvRate {
            seconds: first.control_steps as f64 / median,
            control_steps_per_s: median,
            trials: n,
            trial_rates: rates,
            task: first.task.clone(),
            ..*first
        }
    }
}

/// `n` actions of `nu` values, uniform in [-1, 1] as float32 (numpy MT19937, seed 7).
fn actions(nu: usize, n: usize) -> Vec<f32> {
    let mut rng = RandomState::new(7);
    (0..n * nu).map(|_| rng.uniform(-1.0, 1.0) as f32).collect()
}

/// Times `steps` control steps of `task` (episodes reset as they end; resets are included).
pub fn state_rate(task: &str, steps: usize) -> Result<EnvRate> {
    let mut env = Env::new(task, 0)?;
    let nu = env.action_dim();
    let acts: Vec<f64> = actions(nu, 1000).iter().map(|&a| a as f64).collect();
    env.reset()?;
    let t = Instant::now();
    for k in 0..steps {
        let a = &acts[(k % 1000) * nu..(k % 1000 + 1) * nu];
        if env.step(a)?.last {
            env.reset()?;
        }
    }
    Ok(rate("state", task, 1, steps, t.elapsed().as_secs_f64()))
}

/// Times `steps` control steps of `task` through [`PixelEnv`] with action repeat `repeat`.
pub fn pixel_rate(task: &str, steps: usize, repeat: usize) -> Result<EnvRate> {
    let mut env = PixelEnv::new(task, 0, repeat, super::pixels::IMAGE_SIZE)?;
    let nu = env.action_dim();
    let acts = actions(nu, 1000);
    env.reset()?;
    let agent_steps = steps.div_ceil(repeat);
    let t = Instant::now();
    let mut control = 0;
    for k in 0..agent_steps {
        let a = &acts[(k % 1000) * nu..(k % 1000 + 1) * nu];
        let ts = env.step(a)?;
        control += repeat;
        if ts.done {
            env.reset()?;
        }
    }
    Ok(rate(
        "pixels",
        task,
        repeat,
        control,
        t.elapsed().as_secs_f64(),
    ))
}

fn rate(mode: &'static str, task: &str, repeat: usize, steps: usize, s: f64) -> EnvRate {
    EnvRate {
        implementation: "pcr-gpu",
        task: task.to_string(),
        mode,
        repeat,
        control_steps: steps,
        seconds: s,
        control_steps_per_s: steps as f64 / s,
        trials: 1,
        trial_rates: vec![steps as f64 / s],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_of_trials_is_the_middle_rate() {
        let t = |s: f64| rate("pixels", "cartpole-swingup", 1, 300, s);
        // 300 steps in 10, 2 and 5 s: 30, 150 and 60 a second; the median is 60, not the mean 80.
        let m = EnvRate::median(&[t(10.0), t(2.0), t(5.0)]);
        assert_eq!((m.control_steps_per_s, m.seconds, m.trials), (60.0, 5.0, 3));
        assert_eq!(m.trial_rates, vec![30.0, 150.0, 60.0]);
        assert_eq!((m.mode, m.control_steps), ("pixels", 300));
        let even = EnvRate::median(&[t(10.0), t(2.0), t(5.0), t(3.0)]);
        assert_eq!(even.control_steps_per_s, 80.0);
    }
}
