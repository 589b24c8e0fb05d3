//! Run directories: finding them, reading their config.toml and metrics.jsonl.
use super::*;

/// One point of the auxiliary losses (an `update` line).
#[derive(Clone, Debug, PartialEq)]
pub struct AuxPoint {
    pub env_step: u64,
    /// The finite values of the registered variants' terms the line holds, by name.
    pub terms: Vec<(&'static str, f64)>,
}

impl AuxPoint {
    /// The value of the term `name`, if the line has it.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.terms.iter().find(|t| t.0 == name).map(|t| t.1)
    }
}

/// The names of every registered variant's auxiliary terms, each once, in the registry's order.
pub fn term_names() -> Vec<&'static str> {
    let mut names: Vec<&'static str> = Vec::new();
    for t in crate::agent::ALGORITHMS.iter().flat_map(|a| a.terms) {
        if !names.contains(&t.name) {
            names.push(t.name);
        }
    }
    names
}

/// What a metrics.jsonl holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Metrics {
    /// (env step, mean_return), sorted by step, one per step (the last line for a step wins).
    pub evals: Vec<(u64, f64)>,
    /// Each evaluation's episode returns (its `returns`), by step, where the line has them all
    /// finite.
    pub episodes: BTreeMap<u64, Vec<f64>>,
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
                    let returns: Option<Vec<f64>> = v.get("returns").and_then(|a| {
                        let a = a.as_array()?;
                        let xs: Vec<f64> = a.iter().filter_map(|x| x.as_f64()).collect();
                        (xs.len() == a.len() && !xs.is_empty() && xs.iter().all(|x| x.is_finite()))
                            .then_some(xs)
                    });
                    match returns {
                        Some(xs) => m.episodes.insert(step, xs),
                        None => m.episodes.remove(&step),
                    };
                }
                _ => bad.push(i + 1),
            },
            (Some("update"), Some(step)) => {
                let get = |k: &str| v.get(k).and_then(|x| x.as_f64()).filter(|x| x.is_finite());
                let terms: Vec<(&'static str, f64)> = term_names()
                    .into_iter()
                    .filter_map(|k| get(k).map(|x| (k, x)))
                    .collect();
                if !terms.is_empty() {
                    m.aux.push(AuxPoint {
                        env_step: step,
                        terms,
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

    /// The episode returns of the evaluation [`Run::eval_near`] picks, where its line has them.
    pub fn episodes_near(&self, target: u64) -> Option<&[f64]> {
        let (step, _) = self.eval_near(target)?;
        self.metrics.episodes.get(&step).map(Vec::as_slice)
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
