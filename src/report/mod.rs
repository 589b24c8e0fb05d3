//! `pcr-gpu report`: reads run directories (as `pcr-gpu train` writes them), groups them by
//! (task, obs, variant) across seeds and writes a Markdown report with the paper's tables beside
//! the measured ones, learning curves (Figure 2 style), auxiliary losses (Figure 5 style) and,
//! optionally, a GIF of the best seed of each group.
//!
//! A run is a directory with a `config.toml` holding at least `task`, `variant` and `seed`
//! (`obs` defaults to pixels); every other key only feeds the mixed-configuration check. The
//! statistics are the mean and the sample standard deviation (n - 1) over seeds of the evaluation
//! `mean_return` nearest the target step, within one evaluation interval of it, and beside them
//! the interquartile mean and the probability of improvement with stratified-bootstrap
//! intervals ([`stats`]; index.md's Statistics section and `stats.json`).
use crate::checkpoint;
use crate::config::{Variant, RUN_CONFIG_FILE};
use crate::error::Error;
use crate::metrics::METRICS_FILE;
use crate::Result;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

mod aggregate;
mod groups;
mod markdown;
mod paper;
pub mod plot;
mod runs;
pub mod stats;
#[cfg(test)]
mod stats_tests;
#[cfg(test)]
mod tests;

pub use aggregate::STATS_FILE;
pub use groups::*;
use markdown::*;
pub use paper::*;
pub use runs::*;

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
    for (obs, in_obs) in by_obs(&groups) {
        score_tables(&mut md, &obs, &in_obs);
    }
    aggregate::statistics(&mut md, &groups, out)?;
    config_differences(&mut md, &groups);
    figures(&mut md, &groups, out, &mut summary)?;
    if opts.gifs {
        videos(&mut md, &groups, out, &mut summary);
    }
    runs_table(&mut md, &groups, &skipped);
    crate::atomic::write_atomic(&summary.index, md.as_bytes())
        .map_err(|e| out_err(&summary.index, e))?;
    Ok(summary)
}
