//! Runs grouped by (task, obs, variant) across seeds, and their statistics.
use super::*;

/// Mean and sample standard deviation (n - 1; None for n = 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stat {
    pub n: usize,
    pub mean: f64,
    pub std: Option<f64>,
}

/// The mean and sample standard deviation of `xs`; None when empty.
pub fn mean_std(xs: &[f64]) -> Option<Stat> {
    if xs.is_empty() {
        return None;
    }
    let n = xs.len();
    let mean = super::stats::mean(xs);
    let std = (n > 1).then(|| (super::stats::sum_sq_dev(xs) / (n - 1) as f64).sqrt());
    Some(Stat { n, mean, std })
}

/// (task, obs, variant).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct GroupKey {
    pub task: String,
    pub obs: String,
    pub variant: String,
}

/// A config key whose value differs between the seeds of a group: (seed, value or None).
#[derive(Clone, Debug, PartialEq)]
pub struct Diff {
    pub key: String,
    pub values: Vec<(i64, Option<String>)>,
}

/// The runs of one (task, obs, variant), sorted by seed.
#[derive(Clone, Debug)]
pub struct Group {
    pub key: GroupKey,
    pub runs: Vec<Run>,
    /// Keys (other than [`IGNORED_KEYS`]) whose values differ between the runs.
    pub diffs: Vec<Diff>,
    /// Seeds that more than one run of the group has.
    pub dup_seeds: Vec<i64>,
}

/// A table cell.
#[derive(Clone, Debug, PartialEq)]
pub enum Cell {
    /// No run reached the step.
    Empty,
    /// The group's configs differ: not averaged.
    Mixed,
    /// Two runs share a seed: not averaged.
    DupSeeds,
    /// `of` runs in the group.
    Value { stat: Stat, of: usize },
}

impl Group {
    pub fn is_mixed(&self) -> bool {
        !self.diffs.is_empty()
    }

    /// The statistic over seeds of the evaluation nearest `target`.
    pub fn cell(&self, target: u64) -> Cell {
        if self.is_mixed() {
            return Cell::Mixed;
        }
        if !self.dup_seeds.is_empty() {
            return Cell::DupSeeds;
        }
        let xs: Vec<f64> = self
            .runs
            .iter()
            .filter_map(|r| r.eval_near(target).map(|e| e.1))
            .collect();
        match mean_std(&xs) {
            Some(stat) => Cell::Value {
                stat,
                of: self.runs.len(),
            },
            None => Cell::Empty,
        }
    }

    /// The run with the highest last evaluation (ties: the lowest seed).
    pub fn best_run(&self) -> Option<&Run> {
        self.runs
            .iter()
            .filter(|r| r.last_eval().is_some())
            .fold(None, |best: Option<&Run>, r| match best {
                Some(b) if b.last_eval() >= r.last_eval() => Some(b),
                _ => Some(r),
            })
    }

    /// The group's evaluation interval (the largest over its runs).
    pub fn interval(&self) -> Option<u64> {
        self.runs.iter().filter_map(|r| r.interval()).max()
    }
}

pub(super) fn task_rank(task: &str) -> usize {
    crate::env::TASKS
        .iter()
        .position(|t| *t == task)
        .unwrap_or(usize::MAX)
}

pub(super) fn variant_rank(v: &str) -> usize {
    Variant::all()
        .iter()
        .position(|x| x.name() == v)
        .unwrap_or(usize::MAX)
}

pub(super) fn obs_rank(o: &str) -> usize {
    match o {
        "pixels" => 0,
        "state" => 1,
        _ => 2,
    }
}

/// The groups by observation kind, pixels first: (the kind, its groups).
pub fn by_obs(groups: &[Group]) -> Vec<(String, Vec<&Group>)> {
    let kinds: BTreeSet<(usize, String)> = groups
        .iter()
        .map(|g| (obs_rank(&g.key.obs), g.key.obs.clone()))
        .collect();
    kinds
        .into_iter()
        .map(|(_, obs)| {
            let in_obs = groups.iter().filter(|g| g.key.obs == obs).collect();
            (obs, in_obs)
        })
        .collect()
}

/// Groups runs by (task, obs, variant), in the tasks' order, pixels first, variants' order.
pub fn group_runs(runs: Vec<Run>) -> Vec<Group> {
    let mut map: BTreeMap<GroupKey, Vec<Run>> = BTreeMap::new();
    for r in runs {
        let key = GroupKey {
            task: r.task.clone(),
            obs: r.obs.clone(),
            variant: r.variant.clone(),
        };
        map.entry(key).or_default().push(r);
    }
    let mut groups: Vec<Group> = map
        .into_iter()
        .map(|(key, mut runs)| {
            runs.sort_by(|a, b| (a.seed, &a.dir).cmp(&(b.seed, &b.dir)));
            let mut seen = BTreeSet::new();
            let mut dup = BTreeSet::new();
            for r in &runs {
                if !seen.insert(r.seed) {
                    dup.insert(r.seed);
                }
            }
            let keys: BTreeSet<&String> = runs.iter().flat_map(|r| r.config.keys()).collect();
            let diffs = keys
                .into_iter()
                .filter(|k| !IGNORED_KEYS.contains(&k.as_str()))
                .filter_map(|k| {
                    let values: Vec<(i64, Option<String>)> = runs
                        .iter()
                        .map(|r| (r.seed, r.config.get(k).cloned()))
                        .collect();
                    let distinct: BTreeSet<&Option<String>> = values.iter().map(|v| &v.1).collect();
                    (distinct.len() > 1).then(|| Diff {
                        key: k.clone(),
                        values,
                    })
                })
                .collect();
            Group {
                key,
                runs,
                diffs,
                dup_seeds: dup.into_iter().collect(),
            }
        })
        .collect();
    groups.sort_by(|a, b| {
        let ka = (
            task_rank(&a.key.task),
            &a.key.task,
            obs_rank(&a.key.obs),
            &a.key.obs,
        );
        let kb = (
            task_rank(&b.key.task),
            &b.key.task,
            obs_rank(&b.key.obs),
            &b.key.obs,
        );
        ka.cmp(&kb).then_with(|| {
            (variant_rank(&a.key.variant), &a.key.variant)
                .cmp(&(variant_rank(&b.key.variant), &b.key.variant))
        })
    });
    groups
}

/// A cell as Markdown: `mean ± std (n=k)`, `mean (n=1)`, blank, or a flag.
pub fn format_cell(c: &Cell) -> String {
    match c {
        Cell::Empty => String::new(),
        Cell::Mixed => "mixed †".into(),
        Cell::DupSeeds => "duplicate seeds †".into(),
        Cell::Value { stat, of } => {
            let n = if stat.n == *of {
                format!("n={}", stat.n)
            } else {
                format!("n={} of {of}", stat.n)
            };
            match stat.std {
                Some(s) => format!("{:.1} ± {:.1} ({n})", stat.mean, s),
                None => format!("{:.1} ({n})", stat.mean),
            }
        }
    }
}
