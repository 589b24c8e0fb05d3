//! The aggregate statistics of Agarwal et al. 2021 ("Deep RL at the edge of the statistical
//! precipice", NeurIPS; its `rliable` library): the interquartile mean (IQM) and the probability of
//! improvement, each with a 95% percentile interval from a bootstrap stratified by task
//! (docs/statistics.md).
//!
//! Scores are given per task: `scores[t]` holds one task's samples (one per run, or one per run
//! and evaluation episode when pooled). A stratified resample draws, for each task on its own,
//! as many samples as it has, with replacement, from that task's samples only.
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

/// The bootstrap's resample count: rliable's default.
pub const BOOTSTRAP_REPS: usize = 50_000;
/// The bootstrap's fixed seed, so a report is the same each time it is made.
pub const BOOTSTRAP_SEED: u64 = 20211206;
/// The interval's coverage.
pub const CONFIDENCE: f64 = 0.95;

/// A point estimate and its percentile interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Interval {
    pub point: f64,
    pub lo: f64,
    pub hi: f64,
}

/// How the intervals are drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bootstrap {
    pub reps: usize,
    pub seed: u64,
    pub confidence: f64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Bootstrap {
            reps: BOOTSTRAP_REPS,
            seed: BOOTSTRAP_SEED,
            confidence: CONFIDENCE,
        }
    }
}

/// The 25%-trimmed mean of all samples pooled: sorted, `floor(n / 4)` dropped from each end, the
/// rest averaged (SciPy's `trim_mean(x, 0.25)`, which rliable's IQM is). With fewer than four
/// samples nothing is dropped: the IQM of three seeds is their mean.
pub fn iqm(samples: &[f64]) -> f64 {
    let mut s = samples.to_vec();
    s.sort_by(f64::total_cmp);
    let cut = s.len() / 4;
    mean(&s[cut..s.len() - cut])
}

/// The plain mean (also [`super::groups::mean_std`]'s).
pub(super) fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The sum of squared deviations from the mean: the sample variance's numerator, for
/// [`runs_for_power`]'s pooled variance and [`super::groups::mean_std`]'s standard deviation.
pub(super) fn sum_sq_dev(v: &[f64]) -> f64 {
    let m = mean(v);
    v.iter().map(|a| (a - m) * (a - m)).sum()
}

/// The IQM over every task's samples pooled (rliable's `aggregate_iqm` over a runs x tasks
/// matrix).
pub fn iqm_tasks(scores: &[Vec<f64>]) -> f64 {
    let all: Vec<f64> = scores.iter().flatten().copied().collect();
    iqm(&all)
}

/// P(X > Y) on one task: over every pair (x, y), 1 when x > y, 1/2 when equal, 0 otherwise,
/// averaged (the Mann-Whitney U statistic over n_x n_y).
pub fn improvement_one(x: &[f64], y: &[f64]) -> f64 {
    let mut u = 0.0;
    for a in x {
        for b in y {
            u += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    u / (x.len() * y.len()) as f64
}

/// P(X > Y) averaged over the tasks both were run on (`x[t]` and `y[t]` are task t's runs).
pub fn improvement(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    assert_eq!(x.len(), y.len(), "the same tasks for X and Y");
    let per: f64 = x.iter().zip(y).map(|(a, b)| improvement_one(a, b)).sum();
    per / x.len() as f64
}

/// The difference of X's and Y's means, averaged over the tasks both were run on: per task the
/// mean of X's runs minus the mean of Y's.
pub fn mean_difference(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    assert_eq!(x.len(), y.len(), "the same tasks for X and Y");
    let per: f64 = x.iter().zip(y).map(|(a, b)| mean(a) - mean(b)).sum();
    per / x.len() as f64
}

/// z at 97.5% (a two-sided test at 5%) plus z at 80% (its power).
const POWER_Z: f64 = 1.959_963_984_540_054 + 0.841_621_233_572_914_3;

/// The runs per variant and task that a two-sided test at 5% needs to find X's mean difference
/// from Y 80% of the time, if the difference and the spread of runs are what these runs show:
/// n = 2 (z_0.975 + z_0.8)^2 s^2 / (T d^2), rounded up and at least 2, where d is
/// [`mean_difference`], s^2 the tasks' mean pooled variance (n - 1 each) and T the task count
/// (the normal approximation; a t test needs about one run more). None when d is 0 or a task
/// has fewer than three runs of X and Y together, so no variance.
pub fn runs_for_power(x: &[Vec<f64>], y: &[Vec<f64>]) -> Option<u64> {
    assert_eq!(x.len(), y.len(), "the same tasks for X and Y");
    let mut var = 0.0;
    for (a, b) in x.iter().zip(y) {
        let df = (a.len() + b.len()).checked_sub(2).filter(|&d| d > 0)?;
        var += (sum_sq_dev(a) + sum_sq_dev(b)) / df as f64;
    }
    let tasks = x.len() as f64;
    let var = var / tasks;
    let d = mean_difference(x, y);
    if d == 0.0 || !d.is_finite() {
        return None;
    }
    let n = 2.0 * POWER_Z * POWER_Z * var / (tasks * d * d);
    Some((n.ceil() as u64).max(2))
}

/// The `q`-th quantile (0..=1) of sorted `s`, interpolated linearly between the two nearest
/// ranks (NumPy's default `percentile`).
pub fn quantile_sorted(s: &[f64], q: f64) -> f64 {
    let h = q * (s.len() - 1) as f64;
    let (i, frac) = (h.floor() as usize, h - h.floor());
    match s.get(i + 1) {
        Some(&next) if frac > 0.0 => s[i] + frac * (next - s[i]),
        _ => s[i],
    }
}

/// One stratified resample of `scores` into `out` (same shape): each task's samples drawn with
/// replacement from that task's own.
fn resample(rng: &mut Xoshiro256PlusPlus, scores: &[Vec<f64>], out: &mut [Vec<f64>]) {
    for (task, o) in scores.iter().zip(out.iter_mut()) {
        for v in o.iter_mut() {
            *v = task[rng.random_range(0..task.len())];
        }
    }
}

impl Bootstrap {
    /// The percentile interval of `stat` over `reps` resamples of the given score sets, each
    /// resampled on its own and stratified by task (rliable's `StratifiedBootstrap` for one
    /// set, `StratifiedIndependentBootstrap` for several).
    pub fn interval(
        &self,
        sets: &[&[Vec<f64>]],
        stat: impl Fn(&[Vec<Vec<f64>>]) -> f64,
    ) -> Interval {
        let owned: Vec<Vec<Vec<f64>>> = sets.iter().map(|s| s.to_vec()).collect();
        let point = stat(&owned);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(self.seed);
        let mut work = owned.clone();
        let mut draws = Vec::with_capacity(self.reps);
        for _ in 0..self.reps {
            for (src, dst) in owned.iter().zip(work.iter_mut()) {
                resample(&mut rng, src, dst);
            }
            draws.push(stat(&work));
        }
        draws.sort_by(f64::total_cmp);
        let tail = (1.0 - self.confidence) / 2.0;
        Interval {
            point,
            lo: quantile_sorted(&draws, tail),
            hi: quantile_sorted(&draws, 1.0 - tail),
        }
    }

    /// The IQM of `scores` (per task) with its interval.
    pub fn iqm(&self, scores: &[Vec<f64>]) -> Interval {
        self.interval(&[scores], |s| iqm_tasks(&s[0]))
    }

    /// P(X > Y) with its interval, X's and Y's runs resampled independently.
    pub fn improvement(&self, x: &[Vec<f64>], y: &[Vec<f64>]) -> Interval {
        self.interval(&[x, y], |s| improvement(&s[0], &s[1]))
    }

    /// [`mean_difference`] with its interval, X's and Y's runs resampled independently.
    pub fn mean_difference(&self, x: &[Vec<f64>], y: &[Vec<f64>]) -> Interval {
        self.interval(&[x, y], |s| mean_difference(&s[0], &s[1]))
    }
}
