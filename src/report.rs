//! `pcr-gpu report`: reads run directories (as `pcr-gpu train` writes them), groups them by
//! (task, obs, variant) across seeds and writes a Markdown report with the paper's tables beside
//! the measured ones, learning curves (Figure 2 style), auxiliary losses (Figure 5 style) and,
//! optionally, a GIF of the best seed of each group.
//!
//! A run is a directory with a `config.toml` holding at least `task`, `variant` and `seed`
//! (`obs` defaults to pixels); every other key only feeds the mixed-configuration check. The
//! statistics are the mean and the sample standard deviation (n - 1) over seeds of the evaluation
//! `mean_return` nearest the target step, within one evaluation interval of it.
use crate::checkpoint::{self, METRICS_FILE};
use crate::config::{Variant, RUN_CONFIG_FILE};
use crate::error::Error;
use crate::Result;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// (mean, standard deviation) as the paper prints them.
pub type MeanStd = (f64, f64);

/// The paper's Table 1, column "Ours" (PCR from pixels): (task, 100k (mean, std), 500k (mean, std)).
pub const PAPER_TABLE1: &[(&str, MeanStd, MeanStd)] = &[
    ("finger-spin", (933.0, 60.0), (985.0, 3.0)),
    ("cartpole-swingup", (839.0, 20.0), (875.0, 4.0)),
    ("reacher-easy", (443.0, 96.0), (842.0, 94.0)),
    ("cheetah-run", (507.0, 52.0), (750.0, 35.0)),
    ("walker-walk", (540.0, 59.0), (878.0, 18.0)),
    ("ball_in_cup-catch", (936.0, 14.0), (968.0, 3.0)),
];

/// The paper's Table 2 (DMControl100k, means only as printed): (task, pcr, pcr-no-cons,
/// pcr-contrastive). Its PCR row differs from Table 1's "Ours" at 100k (e.g. finger-spin 980.3
/// against 933): both are shown as the paper prints them.
pub const PAPER_TABLE2: &[(&str, f64, f64, f64)] = &[
    ("finger-spin", 980.3, 751.5, 971.5),
    ("cartpole-swingup", 839.3, 817.3, 772.4),
    ("reacher-easy", 455.0, 688.1, 578.8),
    ("cheetah-run", 503.6, 489.4, 469.5),
    ("walker-walk", 524.5, 506.7, 425.4),
    ("ball_in_cup-catch", 936.0, 914.5, 931.1),
];

/// The steps of the two benchmarks (DMControl100k and DMControl500k).
pub const TARGETS: [u64; 2] = [100_000, 500_000];

/// Keys that may differ between the seeds of one group without making it mixed.
pub const IGNORED_KEYS: &[&str] = &["seed", "eval_seed", "adapter", "backend"];

/// The paper's Table 1 "Ours" value of `task` at `step` (100k or 500k).
pub fn paper_table1(task: &str, step: u64) -> Option<(f64, f64)> {
    let row = PAPER_TABLE1.iter().find(|r| r.0 == task)?;
    match step {
        100_000 => Some(row.1),
        500_000 => Some(row.2),
        _ => None,
    }
}

/// The paper's Table 2 value of `variant` on `task` (100k).
pub fn paper_table2(task: &str, variant: &str) -> Option<f64> {
    let row = PAPER_TABLE2.iter().find(|r| r.0 == task)?;
    match variant {
        "pcr" => Some(row.1),
        "pcr-no-cons" => Some(row.2),
        "pcr-contrastive" => Some(row.3),
        _ => None,
    }
}

/// One point of the auxiliary losses (an `update` line).
#[derive(Clone, Debug, PartialEq)]
pub struct AuxPoint {
    pub env_step: u64,
    pub pred_loss: Option<f64>,
    pub cons_loss: Option<f64>,
}

/// What a metrics.jsonl holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Metrics {
    /// (env step, mean_return), sorted by step, one per step (the last line for a step wins).
    pub evals: Vec<(u64, f64)>,
    pub aux: Vec<AuxPoint>,
    /// Anything unusual: a truncated last line, malformed lines, repeated steps.
    pub notes: Vec<String>,
}

/// Parses the text of a metrics.jsonl. A last line without its newline that is not valid JSON
/// (a run killed mid-line) is skipped and noted; so is any other line that cannot be read.
pub fn parse_metrics(text: &str) -> Metrics {
    let mut m = Metrics::default();
    let mut evals: BTreeMap<u64, f64> = BTreeMap::new();
    let mut repeated = 0usize;
    let mut bad: Vec<usize> = Vec::new();
    let lines: Vec<&str> = text.split('\n').collect();
    let complete = lines.len() - 1; // the part after the last '\n' has no newline
    for (i, line) in lines.iter().enumerate() {
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(_) if i == complete => {
                m.notes.push(format!(
                    "the last line ({}) is truncated (no newline, not valid JSON): skipped",
                    i + 1
                ));
                continue;
            }
            Err(_) => {
                bad.push(i + 1);
                continue;
            }
        };
        let step = v.get("env_step").and_then(|s| s.as_u64());
        match (v.get("kind").and_then(|k| k.as_str()), step) {
            (Some("eval"), Some(step)) => match v.get("mean_return").and_then(|r| r.as_f64()) {
                Some(r) if r.is_finite() => {
                    if evals.insert(step, r).is_some() {
                        repeated += 1;
                    }
                }
                _ => bad.push(i + 1),
            },
            (Some("update"), Some(step)) => {
                let get = |k: &str| v.get(k).and_then(|x| x.as_f64()).filter(|x| x.is_finite());
                let (pred_loss, cons_loss) = (get("pred_loss"), get("cons_loss"));
                if pred_loss.is_some() || cons_loss.is_some() {
                    m.aux.push(AuxPoint {
                        env_step: step,
                        pred_loss,
                        cons_loss,
                    });
                }
            }
            (Some(_), Some(_)) => {}
            _ => bad.push(i + 1),
        }
    }
    if !bad.is_empty() {
        let shown: Vec<String> = bad.iter().take(5).map(|n| n.to_string()).collect();
        m.notes.push(format!(
            "{} unreadable line(s) skipped (line {}{})",
            bad.len(),
            shown.join(", "),
            if bad.len() > 5 { ", ..." } else { "" }
        ));
    }
    if repeated > 0 {
        m.notes.push(format!(
            "{repeated} evaluation(s) repeat an earlier step: the later line is used"
        ));
    }
    m.evals = evals.into_iter().collect();
    m
}

/// A run directory that was read.
#[derive(Clone, Debug)]
pub struct Run {
    pub dir: PathBuf,
    pub task: String,
    pub variant: String,
    pub obs: String,
    pub seed: i64,
    /// Every key of config.toml, the value as TOML text.
    pub config: BTreeMap<String, String>,
    /// config.toml's eval_every, when present.
    pub eval_every: Option<u64>,
    pub metrics: Metrics,
}

/// A run directory that could not be used, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Skipped {
    pub dir: PathBuf,
    pub reason: String,
}

impl Run {
    /// Reads a run directory; Err is the reason it is skipped.
    pub fn load(dir: &Path) -> std::result::Result<Run, String> {
        let path = dir.join(RUN_CONFIG_FILE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("cannot read {RUN_CONFIG_FILE}: {e}"))?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| {
            format!(
                "{RUN_CONFIG_FILE} is not valid TOML: {}",
                e.message().trim().replace('\n', " ")
            )
        })?;
        let string = |k: &str| -> std::result::Result<Option<String>, String> {
            match table.get(k) {
                None => Ok(None),
                Some(toml::Value::String(s)) if !s.is_empty() => Ok(Some(s.clone())),
                Some(v) => Err(format!(
                    "{RUN_CONFIG_FILE}: '{k}' must be a non-empty string, not {v}"
                )),
            }
        };
        let missing: Vec<&str> = ["task", "variant", "seed"]
            .into_iter()
            .filter(|k| !table.contains_key(*k))
            .collect();
        if !missing.is_empty() {
            return Err(format!(
                "{RUN_CONFIG_FILE} lacks {} (a run needs task, variant and seed)",
                missing.join(", ")
            ));
        }
        let task = string("task")?.unwrap_or_default();
        let variant = string("variant")?.unwrap_or_default();
        let obs = string("obs")?.unwrap_or_else(|| "pixels".into());
        let seed = table["seed"]
            .as_integer()
            .ok_or_else(|| format!("{RUN_CONFIG_FILE}: 'seed' must be an integer"))?;
        let eval_every = match table.get("eval_every") {
            None => None,
            Some(v) => match v.as_integer() {
                Some(n) if n > 0 => Some(n as u64),
                _ => {
                    return Err(format!(
                        "{RUN_CONFIG_FILE}: 'eval_every' must be a positive integer, not {v}"
                    ))
                }
            },
        };
        let config = table
            .iter()
            .map(|(k, v)| (k.clone(), v.to_string()))
            .collect();
        let mpath = dir.join(METRICS_FILE);
        let metrics = match std::fs::read(&mpath) {
            Ok(bytes) => parse_metrics(&String::from_utf8_lossy(&bytes)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Metrics {
                notes: vec![format!("no {METRICS_FILE}: no evaluations")],
                ..Default::default()
            },
            Err(e) => return Err(format!("cannot read {METRICS_FILE}: {e}")),
        };
        Ok(Run {
            dir: dir.to_path_buf(),
            task,
            variant,
            obs,
            seed,
            config,
            eval_every,
            metrics,
        })
    }

    /// The evaluation interval: config.toml's eval_every, else the median gap between the
    /// evaluation steps (counting from 0, where training starts); None without evaluations.
    pub fn interval(&self) -> Option<u64> {
        if let Some(e) = self.eval_every {
            return Some(e);
        }
        let steps: Vec<u64> = self.metrics.evals.iter().map(|e| e.0).collect();
        let mut gaps: Vec<u64> = std::iter::once(0)
            .chain(steps.iter().copied())
            .zip(steps.iter().copied())
            .map(|(a, b)| b - a)
            .filter(|&g| g > 0)
            .collect();
        if gaps.is_empty() {
            return None;
        }
        gaps.sort_unstable();
        Some(gaps[gaps.len() / 2])
    }

    /// The evaluation nearest `target` (the earlier on a tie), if within one interval of it.
    pub fn eval_near(&self, target: u64) -> Option<(u64, f64)> {
        let interval = self.interval()?;
        let &(step, r) = self
            .metrics
            .evals
            .iter()
            .min_by_key(|(s, _)| (s.abs_diff(target), *s))?;
        (step.abs_diff(target) <= interval).then_some((step, r))
    }

    /// The last evaluation's mean return.
    pub fn last_eval(&self) -> Option<f64> {
        self.metrics.evals.last().map(|e| e.1)
    }
}

/// Finds the run directories under `roots` (a directory with config.toml is a run and is not
/// descended into). Err: a root that does not exist or holds no run, named.
pub fn discover(roots: &[PathBuf]) -> Result<Vec<PathBuf>> {
    fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) {
        if dir.join(RUN_CONFIG_FILE).is_file() {
            out.push(dir.to_path_buf());
            return;
        }
        if depth == 0 {
            return;
        }
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        let mut subs: Vec<PathBuf> = rd
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        subs.sort();
        for s in subs {
            walk(&s, depth - 1, out);
        }
    }
    let mut out = Vec::new();
    for root in roots {
        if !root.is_dir() {
            return Err(Error::Report(format!(
                "{}: not a directory (pass run directories or folders that hold them)",
                root.display()
            )));
        }
        let before = out.len();
        walk(root, 16, &mut out);
        if out.len() == before {
            return Err(Error::Report(format!(
                "{}: no runs found (no folder with a {RUN_CONFIG_FILE} under it)",
                root.display()
            )));
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

/// Loads every run directory under `roots`: (runs, skipped).
pub fn load_runs(roots: &[PathBuf]) -> Result<(Vec<Run>, Vec<Skipped>)> {
    let mut runs = Vec::new();
    let mut skipped = Vec::new();
    for dir in discover(roots)? {
        match Run::load(&dir) {
            Ok(r) => runs.push(r),
            Err(reason) => skipped.push(Skipped { dir, reason }),
        }
    }
    Ok((runs, skipped))
}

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
    let mean = xs.iter().sum::<f64>() / n as f64;
    let std = (n > 1).then(|| {
        let ss: f64 = xs.iter().map(|x| (x - mean) * (x - mean)).sum();
        (ss / (n - 1) as f64).sqrt()
    });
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

fn task_rank(task: &str) -> usize {
    crate::env::TASKS
        .iter()
        .position(|t| *t == task)
        .unwrap_or(usize::MAX)
}

fn variant_rank(v: &str) -> usize {
    Variant::all()
        .iter()
        .position(|x| x.name() == v)
        .unwrap_or(usize::MAX)
}

fn obs_rank(o: &str) -> usize {
    match o {
        "pixels" => 0,
        "state" => 1,
        _ => 2,
    }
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

/// How `report` runs.
#[derive(Clone, Debug, Default)]
pub struct ReportOptions {
    /// Write a GIF of the best seed of each group (CPU backend, one episode).
    pub gifs: bool,
}

/// What `report` wrote.
#[derive(Clone, Debug, Default)]
pub struct ReportSummary {
    pub index: PathBuf,
    pub runs: usize,
    pub skipped: usize,
    pub groups: usize,
    pub pngs: Vec<PathBuf>,
    pub gifs: Vec<PathBuf>,
}

fn out_err(p: &Path, e: impl std::fmt::Display) -> Error {
    Error::Report(format!("{}: {e}", p.display()))
}

/// A file-name-safe form of `s`.
fn slug(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Writes `out/index.md` (and the PNGs, and with `opts.gifs` the GIFs) for the runs under `roots`.
pub fn report(roots: &[PathBuf], out: &Path, opts: &ReportOptions) -> Result<ReportSummary> {
    let (runs, skipped) = load_runs(roots)?;
    let roots_s: Vec<String> = roots.iter().map(|r| r.display().to_string()).collect();
    if runs.is_empty() {
        let why: Vec<String> = skipped
            .iter()
            .map(|s| format!("{}: {}", s.dir.display(), s.reason))
            .collect();
        return Err(Error::Report(format!(
            "{}: no usable runs ({} skipped: {})",
            roots_s.join(", "),
            skipped.len(),
            why.join("; ")
        )));
    }
    std::fs::create_dir_all(out).map_err(|e| out_err(out, e))?;
    let n_runs = runs.len();
    let groups = group_runs(runs);
    let mut summary = ReportSummary {
        index: out.join("index.md"),
        runs: n_runs,
        skipped: skipped.len(),
        groups: groups.len(),
        ..Default::default()
    };

    let mut md = String::new();
    intro(&mut md, &groups, &roots_s, &skipped, n_runs);
    let obs_kinds: BTreeSet<(usize, String)> = groups
        .iter()
        .map(|g| (obs_rank(&g.key.obs), g.key.obs.clone()))
        .collect();
    for (_, obs) in &obs_kinds {
        let in_obs: Vec<&Group> = groups.iter().filter(|g| &g.key.obs == obs).collect();
        score_tables(&mut md, obs, &in_obs);
    }
    config_differences(&mut md, &groups);
    figures(&mut md, &groups, out, &mut summary)?;
    if opts.gifs {
        videos(&mut md, &groups, out, &mut summary);
    }
    runs_table(&mut md, &groups, &skipped);
    checkpoint::write_atomic(&summary.index, md.as_bytes())
        .map_err(|e| out_err(&summary.index, e))?;
    Ok(summary)
}

/// The title, what was read, and how to read the cells.
fn intro(
    md: &mut String,
    groups: &[Group],
    roots_s: &[String],
    skipped: &[Skipped],
    n_runs: usize,
) {
    let _ = writeln!(md, "# pcr-gpu report\n");
    let _ = writeln!(
        md,
        "{n_runs} run(s) in {} group(s) from {}; {} skipped.\n",
        groups.len(),
        roots_s.join(", "),
        skipped.len()
    );
    let noted: Vec<&Run> = groups
        .iter()
        .flat_map(|g| g.runs.iter())
        .filter(|r| !r.metrics.notes.is_empty())
        .collect();
    if !noted.is_empty() {
        let _ = writeln!(
            md,
            "**Data notes:** {} run(s) have metrics that could not all be read (e.g. a truncated \
             last line of a run killed mid-write); only their complete lines are used. See the \
             Notes column of [Runs](#runs).\n",
            noted.len()
        );
    }
    if !skipped.is_empty() {
        let _ = writeln!(
            md,
            "**Skipped:** {} director(ies) with a config.toml are not runs; see \
             [Skipped directories](#skipped-directories).\n",
            skipped.len()
        );
    }
    let _ = writeln!(
        md,
        "Cells: mean ± sample standard deviation (n - 1) over seeds of the evaluation `mean_return` \
         nearest the step, within one evaluation interval of it; `n=` counts the seeds that reached \
         it (`n=k of m` when some of the group's m seeds did not). A blank cell: no run reached the \
         step. `mixed †`: the seeds' configurations differ (see below), so they are not averaged.\n"
    );
}

/// Table 1 (pcr and rad at 100k and 500k, the paper's "Ours" beside pcr) and Table 2 (the
/// variants at 100k, the paper's Table 2 beside each) for one observation kind.
fn score_tables(md: &mut String, obs: &str, in_obs: &[&Group]) {
    let pixels = obs == "pixels";
    let mut tasks: Vec<String> = if pixels {
        crate::env::TASKS.iter().map(|t| t.to_string()).collect()
    } else {
        Vec::new()
    };
    for g in in_obs {
        if !tasks.contains(&g.key.task) {
            tasks.push(g.key.task.clone());
        }
    }
    let find = |task: &str, variant: &str| {
        in_obs
            .iter()
            .find(|g| g.key.task == task && g.key.variant == variant)
    };
    let cell = |task: &str, variant: &str, step: u64| {
        find(task, variant).map_or(String::new(), |g| format_cell(&g.cell(step)))
    };
    // Table 1: pcr and rad at 100k and 500k, the paper's "Ours" beside pcr.
    let _ = writeln!(md, "## Table 1 ({obs} observations)\n");
    if pixels {
        let _ = writeln!(
            md,
            "`paper` is the paper's Table 1 column \"Ours\" (PCR, five seeds, from pixels).\n"
        );
    } else {
        let _ = writeln!(
            md,
            "The paper reports pixel runs only: no reference values.\n"
        );
    }
    for step in TARGETS {
        let _ = writeln!(md, "### {}k step scores\n", step / 1000);
        if pixels {
            let _ = writeln!(md, "| Task | pcr | paper (Ours) | rad |\n|---|---|---|---|");
        } else {
            let _ = writeln!(md, "| Task | pcr | rad |\n|---|---|---|");
        }
        for t in &tasks {
            let paper =
                paper_table1(t, step).map_or(String::new(), |(m, s)| format!("{m:.0} ± {s:.0}"));
            if pixels {
                let _ = writeln!(
                    md,
                    "| {t} | {} | {paper} | {} |",
                    cell(t, "pcr", step),
                    cell(t, "rad", step)
                );
            } else {
                let _ = writeln!(
                    md,
                    "| {t} | {} | {} |",
                    cell(t, "pcr", step),
                    cell(t, "rad", step)
                );
            }
        }
        md.push('\n');
    }
    // Table 2: the variants at 100k, the paper's Table 2 beside each.
    let mut variants: Vec<String> = Variant::all()
        .iter()
        .map(|v| v.name().to_string())
        .collect();
    for g in in_obs {
        if !variants.contains(&g.key.variant) {
            variants.push(g.key.variant.clone());
        }
    }
    let _ = writeln!(md, "## Table 2 ({obs} observations, 100k step scores)\n");
    if pixels {
        let _ = writeln!(
            md,
            "`paper` is the paper's Table 2 (means only, as printed; its PCR row differs from \
             Table 1's \"Ours\").\n"
        );
    }
    let mut head = String::from("| Task |");
    let mut rule = String::from("|---|");
    for v in &variants {
        head.push_str(&format!(" {v} |"));
        rule.push_str("---|");
        if pixels && paper_table2("finger-spin", v).is_some() {
            head.push_str(" paper |");
            rule.push_str("---|");
        }
    }
    let _ = writeln!(md, "{head}\n{rule}");
    for t in &tasks {
        let mut row = format!("| {t} |");
        for v in &variants {
            row.push_str(&format!(" {} |", cell(t, v, TARGETS[0])));
            if pixels && paper_table2("finger-spin", v).is_some() {
                let p = paper_table2(t, v).map_or(String::new(), |p| format!("{p:.1}"));
                row.push_str(&format!(" {p} |"));
            }
        }
        let _ = writeln!(md, "{row}");
    }
    md.push('\n');
}

/// Groups whose seeds' configurations differ, or that hold a seed twice.
fn config_differences(md: &mut String, groups: &[Group]) {
    let flagged: Vec<&Group> = groups
        .iter()
        .filter(|g| g.is_mixed() || !g.dup_seeds.is_empty())
        .collect();
    let _ = writeln!(md, "## Configuration differences\n");
    if flagged.is_empty() {
        let _ = writeln!(
            md,
            "None: within each group the seeds' config.toml agree (ignoring {}).\n",
            IGNORED_KEYS.join(", ")
        );
    }
    for g in &flagged {
        let k = &g.key;
        let _ = writeln!(
            md,
            "### † {} {} {}: not averaged\n",
            k.task, k.obs, k.variant
        );
        if !g.dup_seeds.is_empty() {
            let seeds: Vec<String> = g.dup_seeds.iter().map(|s| s.to_string()).collect();
            let _ = writeln!(
                md,
                "Seeds held by more than one run: {}.\n",
                seeds.join(", ")
            );
            for r in &g.runs {
                if g.dup_seeds.contains(&r.seed) {
                    let _ = writeln!(md, "- seed {}: `{}`", r.seed, r.dir.display());
                }
            }
            md.push('\n');
        }
        for d in &g.diffs {
            let vals: Vec<String> = d
                .values
                .iter()
                .map(|(s, v)| format!("seed {s}: {}", v.as_deref().unwrap_or("(absent)")))
                .collect();
            let _ = writeln!(md, "- `{}`: {}", d.key, vals.join(", "));
        }
        md.push('\n');
    }
}

/// A returns and an auxiliary-loss PNG per (task, observation kind).
fn figures(
    md: &mut String,
    groups: &[Group],
    out: &Path,
    summary: &mut ReportSummary,
) -> Result<()> {
    let _ = writeln!(md, "## Learning curves and auxiliary losses\n");
    let mut by_task: BTreeMap<(usize, String, usize, String), Vec<&Group>> = BTreeMap::new();
    for g in groups {
        by_task
            .entry((
                task_rank(&g.key.task),
                g.key.task.clone(),
                obs_rank(&g.key.obs),
                g.key.obs.clone(),
            ))
            .or_default()
            .push(g);
    }
    for ((_, task, _, obs), gs) in &by_task {
        let base = format!("{}-{}", slug(task), slug(obs));
        let _ = writeln!(md, "### {task} ({obs})\n");
        let ret = out.join(format!("{base}-returns.png"));
        if gs
            .iter()
            .any(|g| g.runs.iter().any(|r| !r.metrics.evals.is_empty()))
        {
            plot::returns(
                &ret,
                &format!("{task} ({obs}): evaluation return"),
                task,
                gs,
            )?;
            let _ = writeln!(md, "![{task} returns]({base}-returns.png)\n");
            summary.pngs.push(ret);
        } else {
            let _ = writeln!(md, "No evaluations yet.\n");
        }
        let aux = out.join(format!("{base}-aux-losses.png"));
        if gs
            .iter()
            .any(|g| g.runs.iter().any(|r| !r.metrics.aux.is_empty()))
        {
            plot::aux_losses(&aux, &format!("{task} ({obs}): auxiliary losses"), gs)?;
            let _ = writeln!(md, "![{task} auxiliary losses]({base}-aux-losses.png)\n");
            summary.pngs.push(aux);
        } else {
            let _ = writeln!(
                md,
                "No auxiliary losses logged (rad only, or no updates yet).\n"
            );
        }
    }

    Ok(())
}

/// A GIF of one evaluation episode of the best seed of each group.
fn videos(md: &mut String, groups: &[Group], out: &Path, summary: &mut ReportSummary) {
    let _ = writeln!(
        md,
        "## Videos (best seed of each group, one evaluation episode)\n"
    );
    for g in groups {
        let k = &g.key;
        let Some(best) = g.best_run() else {
            let _ = writeln!(
                md,
                "- {} {} {}: skipped, no evaluation to pick the best seed by",
                k.task, k.obs, k.variant
            );
            continue;
        };
        let what = format!(
            "{} {} {} seed {} (last evaluation {:.1})",
            k.task,
            k.obs,
            k.variant,
            best.seed,
            best.last_eval().unwrap_or(f64::NAN)
        );
        match checkpoint::latest(&best.dir) {
            Ok(Some(_)) => {}
            Ok(None) => {
                let _ = writeln!(md, "- {what}: skipped, no checkpoint");
                continue;
            }
            Err(e) => {
                let _ = writeln!(md, "- {what}: skipped, {e}");
                continue;
            }
        }
        let name = if k.obs == "pixels" {
            format!("{}-{}.gif", slug(&k.task), slug(&k.variant))
        } else {
            format!(
                "{}-{}-{}.gif",
                slug(&k.task),
                slug(&k.variant),
                slug(&k.obs)
            )
        };
        let path = out.join(&name);
        let mut b = crate::backend::cpu::CpuBackend::new();
        match crate::train::eval_run(&mut b, &best.dir, 1, Some(&path), None) {
            Ok(r) => {
                let _ = writeln!(
                    md,
                    "- {what}: [{name}]({name}) (this episode's return {:.1})",
                    r.first().map_or(f64::NAN, |e| e.ret)
                );
                summary.gifs.push(path);
            }
            Err(e) => {
                let _ = writeln!(md, "- {what}: skipped, {e}");
            }
        }
    }
    md.push('\n');
}

/// Every run with its last evaluation and notes, and the skipped directories.
fn runs_table(md: &mut String, groups: &[Group], skipped: &[Skipped]) {
    let _ = writeln!(md, "## Runs\n");
    let _ = writeln!(
        md,
        "| Task | Obs | Variant | Seed | Evaluations | Last eval step | Last eval | Notes | Directory |\n|---|---|---|---|---|---|---|---|---|"
    );
    for g in groups {
        for r in &g.runs {
            let last = r.metrics.evals.last();
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | {} | {} | `{}` |",
                r.task,
                r.obs,
                r.variant,
                r.seed,
                r.metrics.evals.len(),
                last.map_or(String::new(), |e| e.0.to_string()),
                last.map_or(String::new(), |e| format!("{:.1}", e.1)),
                r.metrics.notes.join("; "),
                r.dir.display()
            );
        }
    }
    md.push('\n');
    if !skipped.is_empty() {
        let _ = writeln!(md, "## Skipped directories\n");
        for s in skipped {
            let _ = writeln!(md, "- `{}`: {}", s.dir.display(), s.reason);
        }
        md.push('\n');
    }
}

/// The PNG figures (plotters, bitmap backend, an embedded font).
pub mod plot {
    use super::{mean_std, out_err, Group, Run};
    use crate::Result;
    use plotters::prelude::*;
    use std::path::Path;

    const SIZE: (u32, u32) = (900, 540);

    /// (x, mean, min, max) points of a curve with its band.
    pub type Band = Vec<(f64, f64, f64, f64)>;

    fn color(variant: &str) -> RGBColor {
        match variant {
            "pcr" => RGBColor(214, 39, 40),
            "rad" => RGBColor(31, 119, 180),
            "pcr-no-cons" => RGBColor(44, 160, 44),
            "pcr-contrastive" => RGBColor(148, 103, 189),
            _ => RGBColor(127, 127, 127),
        }
    }

    /// The band's fill: the variant's colour at this opacity over white.
    pub const BAND_ALPHA: f64 = 0.2;

    /// The fill of `variant`'s band as it lands on the white background.
    pub fn band_rgb(variant: &str) -> [u8; 3] {
        let c = color(variant);
        let mix = |x: u8| (x as f64 * BAND_ALPHA + 255.0 * (1.0 - BAND_ALPHA)).round() as u8;
        [mix(c.0), mix(c.1), mix(c.2)]
    }

    /// Registers the embedded font for plotters' "sans-serif" family once.
    fn fonts() {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            // An error only means no text; the plot itself still draws.
            let _ = plotters::style::register_font(
                "sans-serif",
                FontStyle::Normal,
                epaint_default_fonts::UBUNTU_LIGHT,
            );
        });
    }

    /// A run's evaluations on the group's grid (multiples of the interval, the nearest within
    /// half an interval).
    fn on_grid(r: &Run, interval: u64, k: u64) -> Option<f64> {
        let t = k * interval;
        let &(s, v) = r
            .metrics
            .evals
            .iter()
            .min_by_key(|(s, _)| (s.abs_diff(t), *s))?;
        (2 * s.abs_diff(t) < interval.max(1)).then_some(v)
    }

    /// (mean, min, max) of `xs`, or None for none.
    fn spread(xs: &[f64]) -> Option<(f64, f64, f64)> {
        let m = mean_std(xs)?.mean;
        let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Some((m, lo, hi))
    }

    /// (label, points) of one group's returns: the mean over seeds on the evaluation grid with
    /// the seeds' min-max band, or one line per seed for a mixed group.
    pub fn return_series(g: &Group) -> Vec<(String, Band)> {
        let v = &g.key.variant;
        if g.is_mixed() || !g.dup_seeds.is_empty() {
            return g
                .runs
                .iter()
                .map(|r| {
                    let pts = r
                        .metrics
                        .evals
                        .iter()
                        .map(|&(s, m)| (s as f64, m, m, m))
                        .collect();
                    (format!("{v} seed {} (mixed, not averaged)", r.seed), pts)
                })
                .collect();
        }
        let Some(interval) = g.interval() else {
            return Vec::new();
        };
        let max = g
            .runs
            .iter()
            .filter_map(|r| r.metrics.evals.last().map(|e| e.0))
            .max()
            .unwrap_or(0);
        let mut pts = Vec::new();
        for k in 0..=(max + interval / 2) / interval.max(1) {
            let xs: Vec<f64> = g
                .runs
                .iter()
                .filter_map(|r| on_grid(r, interval, k))
                .collect();
            if let Some((m, lo, hi)) = spread(&xs) {
                pts.push(((k * interval) as f64, m, lo, hi));
            }
        }
        let label = match g.runs.len() {
            1 => format!("{v} (1 seed)"),
            n => format!("{v} (mean of {n} seeds, band min-max)"),
        };
        vec![(label, pts)]
    }

    /// A variant's paper values: colour, label, (env step, mean, std) points.
    type Marker = (RGBColor, String, Vec<(f64, f64, f64)>);

    /// The paper's values for `variant` on `task` as (env step, mean, std): Table 1 for pcr,
    /// Table 2 (100k, no std) for the ablations.
    pub fn paper_points(task: &str, variant: &str) -> Vec<(f64, f64, f64)> {
        if variant == "pcr" {
            return super::TARGETS
                .iter()
                .filter_map(|&t| super::paper_table1(task, t).map(|(m, s)| (t as f64, m, s)))
                .collect();
        }
        super::paper_table2(task, variant)
            .map(|m| vec![(super::TARGETS[0] as f64, m, 0.0)])
            .unwrap_or_default()
    }

    /// A curve's band as one polygon: the upper edge left to right, then the lower back.
    fn band_polygon(p: &Band) -> Vec<(f64, f64)> {
        p.iter()
            .map(|q| (q.0, q.3))
            .chain(p.iter().rev().map(|q| (q.0, q.2)))
            .collect()
    }

    /// The evaluation returns of `groups` (one task): per group the mean over seeds with a
    /// min-max band, from env step 0, and the paper's values as markers with their std.
    pub fn returns(path: &Path, title: &str, task: &str, groups: &[&Group]) -> Result<()> {
        fonts();
        let series: Vec<(RGBColor, String, Band)> = groups
            .iter()
            .flat_map(|g| {
                let c = color(&g.key.variant);
                return_series(g).into_iter().map(move |(l, p)| (c, l, p))
            })
            .filter(|s| !s.2.is_empty())
            .collect();
        let (mut x1, mut y0, mut y1) = (1.0f64, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, _, lo, hi) in series.iter().flat_map(|s| s.2.iter()) {
            x1 = x1.max(x);
            y0 = y0.min(lo);
            y1 = y1.max(hi);
        }
        // The paper's markers up to the first benchmark step at or past the runs' end.
        let reach = super::TARGETS
            .iter()
            .map(|&t| t as f64)
            .find(|&t| t >= x1)
            .unwrap_or(x1);
        let mut variants: Vec<&str> = groups.iter().map(|g| g.key.variant.as_str()).collect();
        variants.dedup();
        let markers: Vec<Marker> = variants
            .iter()
            .map(|v| {
                let pts: Vec<_> = paper_points(task, v)
                    .into_iter()
                    .filter(|p| p.0 <= reach)
                    .collect();
                let src = match *v {
                    "pcr" => "Table 1, ± std",
                    _ => "Table 2",
                };
                (color(v), format!("paper {v} ({src})"), pts)
            })
            .filter(|m| !m.2.is_empty())
            .collect();
        for &(x, m, sd) in markers.iter().flat_map(|m| m.2.iter()) {
            x1 = x1.max(x);
            y0 = y0.min(m - sd);
            y1 = y1.max(m + sd);
        }
        if !y0.is_finite() {
            (y0, y1) = (0.0, 1.0);
        }
        let pad = ((y1 - y0) * 0.05).max(1.0);
        let e = |e| out_err(path, e);
        let root = BitMapBackend::new(path, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(0f64..x1 * 1.04, (y0 - pad)..(y1 + pad))
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("evaluation return")
            .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .draw()
            .map_err(e)?;
        for (c, _, p) in &series {
            if p.iter().any(|q| q.3 > q.2) {
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        band_polygon(p),
                        c.mix(BAND_ALPHA).filled(),
                    )))
                    .map_err(e)?;
            }
        }
        for (c, label, p) in &series {
            let c = *c;
            chart
                .draw_series(LineSeries::new(
                    p.iter().map(|q| (q.0, q.1)),
                    c.stroke_width(2),
                ))
                .map_err(e)?
                .label(label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        for (c, label, pts) in &markers {
            let c = *c;
            for &(x, m, sd) in pts.iter().filter(|p| p.2 > 0.0) {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x, m - sd), (x, m + sd)],
                        c.stroke_width(2),
                    )))
                    .map_err(e)?;
            }
            chart
                .draw_series(
                    pts.iter()
                        .map(|&(x, m, _)| TriangleMarker::new((x, m), 8, c.filled())),
                )
                .map_err(e)?
                .label(label.clone())
                .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, c.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
        Ok(())
    }

    /// (label, dashed, points) of one group's pred and cons losses: each seed's mean in at most
    /// 200 bins along the steps, then the mean over seeds with their min-max; only positive
    /// values (log axis).
    pub fn aux_series(g: &Group) -> Vec<(String, bool, Band)> {
        let max = g
            .runs
            .iter()
            .flat_map(|r| r.metrics.aux.iter().map(|a| a.env_step))
            .max()
            .unwrap_or(0);
        let width = (max / 200).max(1);
        let mut out = Vec::new();
        for (name, dashed) in [("pred_loss", false), ("cons_loss", true)] {
            // bin -> each seed's mean there.
            let mut bins: std::collections::BTreeMap<u64, Vec<f64>> = Default::default();
            for r in &g.runs {
                let mut mine: std::collections::BTreeMap<u64, (f64, usize)> = Default::default();
                for a in &r.metrics.aux {
                    let v = if dashed { a.cons_loss } else { a.pred_loss };
                    if let Some(v) = v.filter(|v| *v > 0.0) {
                        let b = mine.entry(a.env_step / width).or_insert((0.0, 0));
                        b.0 += v;
                        b.1 += 1;
                    }
                }
                for (b, (sum, n)) in mine {
                    bins.entry(b).or_default().push(sum / n as f64);
                }
            }
            if !bins.is_empty() {
                let pts = bins
                    .into_iter()
                    .filter_map(|(b, xs)| {
                        let (m, lo, hi) = spread(&xs)?;
                        Some((((b * width) + width / 2) as f64, m, lo, hi))
                    })
                    .collect();
                out.push((format!("{} {name}", g.key.variant), dashed, pts));
            }
        }
        out
    }

    /// The pred and cons losses of `groups`: the mean over seeds with a min-max band.
    pub fn aux_losses(path: &Path, title: &str, groups: &[&Group]) -> Result<()> {
        fonts();
        let series: Vec<(RGBColor, String, bool, Band)> = groups
            .iter()
            .flat_map(|g| {
                let c = color(&g.key.variant);
                let n = g.runs.len();
                aux_series(g).into_iter().map(move |(l, d, p)| {
                    let l = match n {
                        1 => l,
                        n => format!("{l} (mean of {n}, band min-max)"),
                    };
                    (c, l, d, p)
                })
            })
            .collect();
        let (mut x1, mut y0, mut y1) = (1.0f64, f64::INFINITY, 0.0f64);
        for &(x, _, lo, hi) in series.iter().flat_map(|s| s.3.iter()) {
            x1 = x1.max(x);
            y0 = y0.min(lo);
            y1 = y1.max(hi);
        }
        if !y0.is_finite() {
            (y0, y1) = (1e-3, 1.0);
        }
        let (y0, y1) = (y0 / 1.5, (y1 * 1.5).max(y0 * 10.0));
        let e = |e| out_err(path, e);
        let root = BitMapBackend::new(path, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(75)
            .build_cartesian_2d(0f64..x1 * 1.02, (y0..y1).log_scale())
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("loss (log scale)")
            .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
            .y_label_formatter(&|y| format!("{y:.1e}"))
            .draw()
            .map_err(e)?;
        for (c, _, _, p) in &series {
            if p.iter().any(|q| q.3 > q.2) {
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        band_polygon(p),
                        c.mix(BAND_ALPHA / 2.0).filled(),
                    )))
                    .map_err(e)?;
            }
        }
        for (c, label, dashed, p) in &series {
            let c = *c;
            let style = c.stroke_width(2);
            let line = p.iter().map(|q| (q.0, q.1));
            if *dashed {
                chart
                    .draw_series(DashedLineSeries::new(line, 8, 5, style))
                    .map_err(e)?
                    .label(label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 8, y)], c.stroke_width(2))
                    });
            } else {
                chart
                    .draw_series(LineSeries::new(line, style))
                    .map_err(e)?
                    .label(label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_dirs::tmp_dir as tmp;

    /// A run directory: config.toml (task, variant, seed, obs and `extra` lines), metrics.jsonl of
    /// `evals` plus `tail` appended verbatim.
    fn write_run(
        root: &Path,
        variant: &str,
        seed: i64,
        extra: &str,
        evals: &[(u64, f64)],
        tail: &str,
    ) -> PathBuf {
        let dir = root.join(format!("cheetah-run/{variant}-pixels/seed{seed}"));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = format!(
            "task = \"cheetah-run\"\nvariant = \"{variant}\"\nseed = {seed}\nobs = \"pixels\"\neval_seed = {}\n{extra}",
            seed + 1_000_000
        );
        std::fs::write(dir.join("config.toml"), cfg).unwrap();
        let mut m = String::new();
        for &(s, r) in evals {
            m.push_str(&format!(
                "{{\"kind\":\"update\",\"env_step\":{s},\"critic_loss\":1.0,\"actor_loss\":0.5,\"alpha\":0.1,\"entropy\":1.0,\"pred_loss\":{},\"cons_loss\":{},\"steps_per_s\":50.0}}\n",
                1.0 / (1.0 + s as f64 / 1e4),
                0.5 / (1.0 + s as f64 / 1e4)
            ));
            m.push_str(&format!(
                "{{\"kind\":\"train\",\"env_step\":{s},\"episode_return\":{r}}}\n"
            ));
            m.push_str(&format!(
                "{{\"kind\":\"eval\",\"env_step\":{s},\"mean_return\":{r},\"returns\":[{r}]}}\n"
            ));
        }
        m.push_str(tail);
        std::fs::write(dir.join(METRICS_FILE), m).unwrap();
        dir
    }

    /// Seed s returns 100 s + step / 10^4 at every 10k steps up to 500k.
    fn linear_evals(seed: i64) -> Vec<(u64, f64)> {
        (1..=50)
            .map(|k| {
                let step = k * 10_000;
                (step, 100.0 * seed as f64 + step as f64 / 1e4)
            })
            .collect()
    }

    fn run_with(evals: &[(u64, f64)], eval_every: Option<u64>) -> Run {
        Run {
            dir: PathBuf::from("x"),
            task: "cheetah-run".into(),
            variant: "pcr".into(),
            obs: "pixels".into(),
            seed: 1,
            config: BTreeMap::new(),
            eval_every,
            metrics: Metrics {
                evals: evals.to_vec(),
                ..Default::default()
            },
        }
    }

    #[test]
    fn mean_and_sample_std() {
        let s = mean_std(&[100.0, 200.0, 300.0]).unwrap();
        assert_eq!((s.n, s.mean, s.std), (3, 200.0, Some(100.0)));
        let s = mean_std(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(s.mean, 2.5);
        assert!((s.std.unwrap() - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(
            mean_std(&[5.0]),
            Some(Stat {
                n: 1,
                mean: 5.0,
                std: None
            })
        );
        assert_eq!(mean_std(&[]), None);
    }

    #[test]
    fn three_seeds_give_the_hand_computed_cells() {
        let root = tmp("three");
        for seed in 1..=3 {
            write_run(
                &root,
                "pcr",
                seed,
                "batch_size = 512\n",
                &linear_evals(seed),
                "",
            );
        }
        let (runs, skipped) = load_runs(std::slice::from_ref(&root)).unwrap();
        assert!(skipped.is_empty());
        let groups = group_runs(runs);
        assert_eq!(groups.len(), 1);
        let g = &groups[0];
        assert!(!g.is_mixed());
        // 100k: 110, 210, 310; 500k: 150, 250, 350.
        let want = |mean| Cell::Value {
            stat: Stat {
                n: 3,
                mean,
                std: Some(100.0),
            },
            of: 3,
        };
        assert_eq!(g.cell(100_000), want(210.0));
        assert_eq!(g.cell(500_000), want(250.0));
        assert_eq!(format_cell(&g.cell(100_000)), "210.0 ± 100.0 (n=3)");
        let out = root.join("report");
        let s = report(std::slice::from_ref(&root), &out, &ReportOptions::default()).unwrap();
        let md = std::fs::read_to_string(&s.index).unwrap();
        assert!(
            md.contains("| cheetah-run | 210.0 ± 100.0 (n=3) | 507 ± 52 |  |"),
            "{md}"
        );
        assert!(md.contains("| cheetah-run | 250.0 ± 100.0 (n=3) | 750 ± 35 |  |"));
        assert!(md.contains("| cartpole-swingup |  | 839 ± 20 |  |"));
        assert!(md.contains("sample standard deviation (n - 1)"));
        // Table 2 row: pcr, its paper value 503.6, then the empty variants.
        assert!(md.contains("| cheetah-run | 210.0 ± 100.0 (n=3) | 503.6 |  | 489.4 |"));
        assert!(!md.contains("Data notes"));
    }

    #[test]
    fn one_seed_has_no_std_and_missing_seeds_are_counted() {
        let root = tmp("one");
        write_run(&root, "rad", 1, "", &linear_evals(1), "");
        let short: Vec<_> = linear_evals(2).into_iter().take(10).collect(); // up to 100k
        write_run(&root, "rad", 2, "", &short, "");
        let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
        let g = &group_runs(runs)[0];
        assert_eq!(format_cell(&g.cell(500_000)), "150.0 (n=1 of 2)");
        assert_eq!(format_cell(&g.cell(100_000)), "160.0 ± 70.7 (n=2)");
    }

    #[test]
    fn the_nearest_evaluation_within_one_interval() {
        // No eval_every: the interval is the median gap (10k); 105k is nearest to 100k.
        let mut e: Vec<(u64, f64)> = (1..=9).map(|k| (k * 10_000, k as f64)).collect();
        e.push((105_000, 42.0));
        let r = run_with(&e, None);
        assert_eq!(r.interval(), Some(10_000));
        assert_eq!(r.eval_near(100_000), Some((105_000, 42.0)));
        // A tie takes the earlier.
        let r = run_with(&[(95_000, 1.0), (105_000, 2.0)], Some(10_000));
        assert_eq!(r.eval_near(100_000), Some((95_000, 1.0)));
        // Exactly one interval away: accepted; farther: blank.
        let e: Vec<(u64, f64)> = (1..=9).map(|k| (k * 10_000, k as f64)).collect();
        assert_eq!(run_with(&e, None).eval_near(100_000), Some((90_000, 9.0)));
        let e: Vec<(u64, f64)> = (1..=8).map(|k| (k * 10_000, k as f64)).collect();
        let r = run_with(&e, None);
        assert_eq!(r.eval_near(100_000), None);
        // config.toml's eval_every wins over the gaps.
        assert_eq!(
            run_with(&e, Some(25_000)).eval_near(100_000),
            Some((80_000, 8.0))
        );
        // The median gap ignores a final short one.
        let r = run_with(
            &[(10_000, 0.0), (20_000, 0.0), (30_000, 0.0), (35_000, 0.0)],
            None,
        );
        assert_eq!(r.interval(), Some(10_000));
        assert_eq!(run_with(&[], None).eval_near(100_000), None);
        // A group cell is blank when no seed is near.
        let root = tmp("blank");
        for seed in 1..=3 {
            let e: Vec<_> = linear_evals(seed).into_iter().take(8).collect();
            write_run(&root, "pcr", seed, "eval_every = 10000\n", &e, "");
        }
        let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
        let g = &group_runs(runs)[0];
        assert_eq!(g.cell(100_000), Cell::Empty);
        assert_eq!(format_cell(&g.cell(100_000)), "");
    }

    #[test]
    fn a_truncated_last_line_is_skipped_and_noted() {
        let text = "{\"kind\":\"eval\",\"env_step\":10000,\"mean_return\":1.5,\"returns\":[1.5]}\n\
                    {\"kind\":\"eval\",\"env_step\":20000,\"mean_return\":2.5,\"returns\":[2.5]}\n\
                    {\"kind\":\"eval\",\"env_st";
        let m = parse_metrics(text);
        assert_eq!(m.evals, vec![(10_000, 1.5), (20_000, 2.5)]);
        assert_eq!(m.notes.len(), 1);
        assert!(m.notes[0].contains("truncated"), "{:?}", m.notes);
        // A complete last line without its newline is used.
        let m = parse_metrics(
            "{\"kind\":\"eval\",\"env_step\":10000,\"mean_return\":1.5,\"returns\":[1.5]}",
        );
        assert_eq!((m.evals.len(), m.notes.len()), (1, 0));
        // A bad line in the middle is skipped and counted.
        let m = parse_metrics(
            "garbage\n{\"kind\":\"eval\",\"env_step\":10000,\"mean_return\":null}\n{\"kind\":\"update\",\"env_step\":5,\"pred_loss\":0.5}\n",
        );
        assert!(m.evals.is_empty());
        assert_eq!(m.aux.len(), 1);
        assert!(m.notes[0].contains("2 unreadable line(s)"), "{:?}", m.notes);

        let root = tmp("trunc");
        for seed in 1..=3 {
            write_run(
                &root,
                "pcr",
                seed,
                "",
                &linear_evals(seed),
                "{\"kind\":\"upd",
            );
        }
        let out = root.join("report");
        let s = report(std::slice::from_ref(&root), &out, &ReportOptions::default()).unwrap();
        let md = std::fs::read_to_string(&s.index).unwrap();
        assert!(md.contains("210.0 ± 100.0 (n=3)"));
        assert!(md.contains("Data notes"));
        assert!(md.contains("truncated"));
    }

    #[test]
    fn mixed_configs_are_flagged_not_averaged() {
        let root = tmp("mixed");
        write_run(
            &root,
            "pcr",
            1,
            "batch_size = 512\nbackend = \"gpu\"\n",
            &linear_evals(1),
            "",
        );
        write_run(
            &root,
            "pcr",
            2,
            "batch_size = 512\nbackend = \"cpu\"\n",
            &linear_evals(2),
            "",
        );
        write_run(
            &root,
            "pcr",
            3,
            "batch_size = 256\nbackend = \"gpu\"\n",
            &linear_evals(3),
            "",
        );
        // Different seeds, eval seeds and backends alone do not make a group mixed.
        write_run(&root, "rad", 1, "backend = \"gpu\"\n", &linear_evals(1), "");
        write_run(&root, "rad", 2, "backend = \"cpu\"\n", &linear_evals(2), "");
        let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
        let groups = group_runs(runs);
        let pcr = groups.iter().find(|g| g.key.variant == "pcr").unwrap();
        let rad = groups.iter().find(|g| g.key.variant == "rad").unwrap();
        assert!(pcr.is_mixed());
        assert_eq!(pcr.diffs.len(), 1);
        assert_eq!(pcr.diffs[0].key, "batch_size");
        assert_eq!(pcr.cell(100_000), Cell::Mixed);
        assert!(!rad.is_mixed());
        let out = root.join("report");
        let s = report(std::slice::from_ref(&root), &out, &ReportOptions::default()).unwrap();
        let md = std::fs::read_to_string(&s.index).unwrap();
        assert!(
            md.contains("| cheetah-run | mixed † | 507 ± 52 | 160.0 ± 70.7 (n=2) |"),
            "{md}"
        );
        assert!(md.contains("### † cheetah-run pixels pcr: not averaged"));
        assert!(md.contains("- `batch_size`: seed 1: 512, seed 2: 512, seed 3: 256"));
    }

    #[test]
    fn duplicate_seeds_and_observation_kinds() {
        let root = tmp("dup");
        write_run(&root, "pcr", 1, "", &linear_evals(1), "");
        let copy = root.join("copy");
        write_run(&copy, "pcr", 1, "", &linear_evals(1), "");
        // A state run of the same task, variant and seed is another group.
        let state = root.join("state/run");
        std::fs::create_dir_all(&state).unwrap();
        std::fs::write(
            state.join("config.toml"),
            "task = \"cheetah-run\"\nvariant = \"pcr\"\nseed = 1\nobs = \"state\"\n",
        )
        .unwrap();
        let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
        let groups = group_runs(runs);
        assert_eq!(groups.len(), 2);
        assert_eq!(groups[0].key.obs, "pixels");
        assert_eq!(groups[0].dup_seeds, vec![1]);
        assert_eq!(groups[0].cell(100_000), Cell::DupSeeds);
        assert_eq!(groups[1].key.obs, "state");
        assert_eq!(groups[1].cell(100_000), Cell::Empty);
    }

    #[test]
    fn bad_directories_are_errors_or_skipped() {
        let empty = tmp("empty");
        let e = report(
            std::slice::from_ref(&empty),
            &empty.join("out"),
            &ReportOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains(&empty.display().to_string()) && e.contains("no runs found"),
            "{e}"
        );
        assert!(!e.contains('\n'));
        let missing = empty.join("nope");
        let e = discover(std::slice::from_ref(&missing))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope") && e.contains("not a directory"), "{e}");

        // A config.toml without variant and seed: skipped with the reason.
        let root = tmp("skip");
        let bad = root.join("bad");
        std::fs::create_dir_all(&bad).unwrap();
        std::fs::write(bad.join("config.toml"), "task = \"cheetah-run\"\n").unwrap();
        let bad2 = root.join("bad2");
        std::fs::create_dir_all(&bad2).unwrap();
        std::fs::write(bad2.join("config.toml"), "this is = = not toml").unwrap();
        let e = report(
            std::slice::from_ref(&root),
            &root.join("out"),
            &ReportOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("no usable runs") && e.contains("lacks variant, seed"),
            "{e}"
        );
        write_run(&root, "pcr", 1, "", &linear_evals(1), "");
        let (runs, skipped) = load_runs(std::slice::from_ref(&root)).unwrap();
        assert_eq!(runs.len(), 1);
        assert_eq!(skipped.len(), 2);
        assert!(skipped[0].reason.contains("lacks variant, seed"));
        assert!(skipped[1].reason.contains("not valid TOML"));
        let s = report(
            std::slice::from_ref(&root),
            &root.join("out"),
            &ReportOptions::default(),
        )
        .unwrap();
        let md = std::fs::read_to_string(&s.index).unwrap();
        assert!(md.contains("## Skipped directories"));
        assert!(md.contains("lacks variant, seed"));
        // A run is not descended into: a config.toml below a run is not another run.
        let nested = root.join("cheetah-run/pcr-pixels/seed1/inner");
        std::fs::create_dir_all(&nested).unwrap();
        std::fs::write(nested.join("config.toml"), "task = \"x\"\n").unwrap();
        assert_eq!(discover(std::slice::from_ref(&root)).unwrap().len(), 3);
    }

    #[test]
    fn the_report_writes_pngs_and_notes_missing_checkpoints() {
        let root = tmp("png");
        for seed in 1..=3 {
            write_run(&root, "pcr", seed, "", &linear_evals(seed), "");
            write_run(&root, "rad", seed, "", &linear_evals(seed + 1), "");
        }
        let out = root.join("report");
        let s = report(
            std::slice::from_ref(&root),
            &out,
            &ReportOptions { gifs: true },
        )
        .unwrap();
        assert_eq!((s.runs, s.groups, s.skipped), (6, 2, 0));
        assert_eq!(s.pngs.len(), 2);
        for p in &s.pngs {
            let bytes = std::fs::read(p).unwrap();
            assert!(bytes.len() > 1000, "{}", p.display());
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", p.display());
        }
        let md = std::fs::read_to_string(&s.index).unwrap();
        assert!(md.contains("![cheetah-run returns](cheetah-run-pixels-returns.png)"));
        assert!(md.contains("![cheetah-run auxiliary losses](cheetah-run-pixels-aux-losses.png)"));
        // The best pcr seed is 3 (last evaluation 350).
        assert!(
            md.contains(
                "cheetah-run pixels pcr seed 3 (last evaluation 350.0): skipped, no checkpoint"
            ),
            "{md}"
        );
        assert!(s.gifs.is_empty());
    }

    /// Three seeds that differ: the curve is their mean with a min-max band, drawn in the
    /// variant's band colour (none when the seeds agree); the aux losses get the same.
    #[test]
    fn the_band_spans_the_seeds_and_is_drawn() {
        let band_pixels = |png: &Path, rgb: [u8; 3]| {
            let img = image::open(png).unwrap().to_rgb8();
            img.pixels()
                .filter(|p| p.0.iter().zip(rgb).all(|(a, b)| a.abs_diff(b) <= 2))
                .count()
        };
        for differ in [true, false] {
            let root = tmp(&format!("band-{differ}"));
            for seed in 1..=3 {
                let k = if differ { seed } else { 1 };
                let tail = format!(
                    "{{\"kind\":\"update\",\"env_step\":5000,\"critic_loss\":1.0,\"actor_loss\":0.5,\"alpha\":0.1,\"entropy\":1.0,\"pred_loss\":{},\"cons_loss\":0.5}}\n",
                    0.1 * k as f64
                );
                write_run(&root, "pcr", seed, "", &linear_evals(k), &tail);
            }
            let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
            let groups = group_runs(runs);
            let g = &groups[0];
            let series = plot::return_series(g);
            let (x, m, lo, hi) = series[0].1[0];
            assert_eq!(x, 10_000.0);
            let (m_want, lo_want, hi_want) = if differ {
                (201.0, 101.0, 301.0)
            } else {
                (101.0, 101.0, 101.0)
            };
            assert!((m - m_want).abs() < 1e-9 && lo == lo_want && hi == hi_want);
            let aux = plot::aux_series(g);
            let pred = aux.iter().find(|a| a.0.ends_with("pred_loss")).unwrap();
            let at = pred
                .2
                .iter()
                .find(|q| q.0 <= 6250.0 && q.0 >= 5000.0)
                .unwrap();
            let want = if differ { (0.1, 0.3) } else { (0.1, 0.1) };
            assert!((at.2 - want.0).abs() < 1e-12 && (at.3 - want.1).abs() < 1e-12);
            let png = root.join("returns.png");
            plot::returns(&png, "t", "cheetah-run", &[g]).unwrap();
            let n = band_pixels(&png, plot::band_rgb("pcr"));
            if differ {
                assert!(n > 10_000, "{n} band pixels");
            } else {
                assert!(n < 500, "{n} band-coloured pixels where the seeds agree");
            }
        }
    }
}
