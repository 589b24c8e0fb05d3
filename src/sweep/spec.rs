//! The grid: tasks x variants x seeds, the configuration of each run, its directory.
use super::*;

/// Parses `--seeds`: `1-5` (inclusive), `1,3,7`, or a mix (`1-3,7`); no duplicates.
pub fn parse_seeds(s: &str) -> Result<Vec<u32>> {
    let bad = |why: &str| Error::Config(format!("--seeds {s}: {why} (expected e.g. 1-5 or 1,3,7)"));
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim) {
        if part.is_empty() {
            return Err(bad("an empty item"));
        }
        let num = |t: &str| {
            t.trim()
                .parse::<u32>()
                .map_err(|_| bad(&format!("'{t}' is not a non-negative integer")))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    return Err(bad(&format!("the range {a}-{b} is empty")));
                }
                if b - a >= 10_000 {
                    return Err(bad("a range of more than 10000 seeds"));
                }
                out.extend(a..=b);
            }
            None => out.push(num(part)?),
        }
    }
    let mut sorted = out.clone();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(bad(&format!("seed {} appears twice", w[0])));
    }
    Ok(out)
}

/// Splits a comma-separated list, dropping empty items and duplicates (order kept).
pub fn parse_list(s: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for t in s.split(',').map(str::trim).filter(|t| !t.is_empty()) {
        if !out.iter().any(|o| o == t) {
            out.push(t.to_string());
        }
    }
    out
}

/// `drq:image_size=64` as (`drq`, `image_size=64`); None for an unqualified `key=value` (a
/// config key has no colon, so one before the `=` names a variant).
fn split_variant(kv: &str) -> Option<(&str, &str)> {
    let key = kv.split_once('=').map_or(kv, |(k, _)| k);
    let (v, _) = key.split_once(':')?;
    Some((v.trim(), kv[v.len() + 1..].trim_start()))
}

/// What to sweep.
#[derive(Clone, Debug)]
pub struct Spec {
    pub tasks: Vec<String>,
    pub variants: Vec<Variant>,
    pub seeds: Vec<u32>,
    pub obs: ObsKind,
    /// None: the preset's (or a `--set env_steps=`).
    pub env_steps: Option<u64>,
    pub root: PathBuf,
    /// `--set [VARIANT:]key=value` as typed: an unqualified one goes to every new run, a
    /// qualified one only to that variant's runs, after the unqualified ones ([`Spec::sets_for`]).
    pub sets: Vec<String>,
    /// None: the preset's.
    pub backend: Option<BackendKind>,
}

/// A sweep's command line as typed (`pcr-gpu sweep`'s flags), for [`Spec::parse`].
#[derive(Clone, Copy, Debug, Default)]
pub struct SpecArgs<'a> {
    /// Comma-separated tasks.
    pub tasks: &'a str,
    /// Comma-separated variants.
    pub variants: &'a str,
    /// `1-5` or `1,3,7`.
    pub seeds: &'a str,
    pub obs: &'a str,
    pub env_steps: Option<u64>,
    pub root: Option<&'a Path>,
    /// `--set [VARIANT:]key=value` layers (a qualified one for that variant's runs only).
    pub sets: &'a [String],
    pub backend: Option<BackendKind>,
}

impl Spec {
    /// Parses and validates the CLI's strings: unknown tasks, variants, seeds or `--set` keys
    /// fail here, before anything runs.
    pub fn parse(args: SpecArgs) -> Result<Spec> {
        let SpecArgs {
            tasks,
            variants,
            seeds,
            obs,
            env_steps,
            root,
            sets,
            backend,
        } = args;
        let tasks = parse_list(tasks);
        if tasks.is_empty() {
            return Err(Error::Config("--tasks: no task given".into()));
        }
        for t in &tasks {
            if !crate::env::TASKS.contains(&t.as_str()) {
                return Err(Error::Config(format!(
                    "--tasks: {}",
                    crate::env::unknown_task(t)
                )));
            }
        }
        let variants = parse_list(variants)
            .iter()
            .map(|v| {
                v.parse::<Variant>()
                    .map_err(|e| Error::Config(format!("--variants: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        if variants.is_empty() {
            return Err(Error::Config("--variants: no variant given".into()));
        }
        let obs: ObsKind = obs
            .parse()
            .map_err(|e| Error::Config(format!("--obs: {e}")))?;
        for kv in sets {
            let key = kv.split_once('=').map_or(kv.as_str(), |(k, _)| k).trim();
            let key = match split_variant(kv) {
                Some((v, _)) => {
                    let v: Variant = v
                        .parse()
                        .map_err(|e| Error::Config(format!("--set {kv}: {e}")))?;
                    if !variants.contains(&v) {
                        return Err(Error::Config(format!(
                            "--set {kv}: {v} is not among --variants; add it there or drop the {v}: prefix"
                        )));
                    }
                    key.split_once(':').map_or(key, |(_, k)| k).trim()
                }
                None => key,
            };
            if ["task", "variant", "seed", "obs", "env_steps", "backend"].contains(&key) {
                return Err(Error::Config(format!(
                    "--set {kv}: the sweep sets {key} itself; use --{} instead",
                    match key {
                        "task" => "tasks",
                        "variant" => "variants",
                        "seed" => "seeds",
                        "env_steps" => "env-steps",
                        k => k,
                    }
                )));
            }
        }
        if env_steps == Some(0) {
            return Err(Error::Config("--env-steps must be positive".into()));
        }
        let spec = Spec {
            tasks,
            variants,
            seeds: parse_seeds(seeds)?,
            obs,
            env_steps,
            root: root.map_or_else(|| PathBuf::from(DEFAULT_ROOT), Path::to_path_buf),
            sets: sets.to_vec(),
            backend,
        };
        for job in spec.grid() {
            spec.config(&job)?;
        }
        Ok(spec)
    }

    /// Every (task, variant, seed), tasks outermost, seeds innermost.
    pub fn grid(&self) -> Vec<Job> {
        let mut out = Vec::new();
        for t in &self.tasks {
            for &v in &self.variants {
                for &s in &self.seeds {
                    out.push(Job {
                        dir: self
                            .root
                            .join(t)
                            .join(format!("{v}-{}", self.obs))
                            .join(format!("seed{s}")),
                        task: t.clone(),
                        variant: v,
                        seed: s,
                    });
                }
            }
        }
        out
    }

    /// The `--set key=value` layers of a new run of `variant`: the unqualified ones in the order
    /// typed, then that variant's own (`drq:image_size=64`), so a variant's own value wins.
    pub fn sets_for(&self, variant: Variant) -> Vec<String> {
        let own = |kv: &String| {
            split_variant(kv).and_then(|(v, rest)| {
                (v.parse::<Variant>().ok() == Some(variant)).then(|| rest.to_string())
            })
        };
        let shared = self.sets.iter().filter(|kv| split_variant(kv).is_none());
        shared
            .cloned()
            .chain(self.sets.iter().filter_map(own))
            .collect()
    }

    /// The configuration `pcr-gpu train` will build for a new run of `job` (validated).
    pub fn config(&self, job: &Job) -> Result<Config> {
        Config::build(&crate::config::Build {
            task: &job.task,
            variant: Some(job.variant),
            obs: Some(self.obs),
            sets: &self.sets_for(job.variant),
            seed: Some(job.seed),
            env_steps: self.env_steps,
            backend: self.backend,
            ..Default::default()
        })
    }

    /// The options passed both to new runs and to resumed ones.
    pub(super) fn common_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        if let Some(n) = self.env_steps {
            a.extend(["--env-steps".to_string(), n.to_string()]);
        }
        if let Some(b) = self.backend {
            a.extend(["--backend".to_string(), b.to_string()]);
        }
        a
    }

    /// `train` arguments for a new run of `job`.
    pub fn new_args(&self, job: &Job) -> Vec<String> {
        let mut a: Vec<String> = [
            "train",
            "--task",
            &job.task,
            "--variant",
            job.variant.name(),
            "--seed",
            &job.seed.to_string(),
            "--obs",
            self.obs.name(),
            "--out",
            &job.dir.display().to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        for kv in self.sets_for(job.variant) {
            a.extend(["--set".to_string(), kv]);
        }
        a.extend(self.common_args());
        a
    }

    /// `train` arguments to continue `job`'s run from its last checkpoint.
    pub fn resume_args(&self, job: &Job) -> Vec<String> {
        let mut a = vec![
            "train".to_string(),
            "--resume".to_string(),
            job.dir.display().to_string(),
        ];
        a.extend(self.common_args());
        a
    }
}

/// One run of the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    pub task: String,
    pub variant: Variant,
    pub seed: u32,
    pub dir: PathBuf,
}

impl Job {
    pub fn name(&self) -> String {
        format!("{} {} seed {}", self.task, self.variant, self.seed)
    }
}
