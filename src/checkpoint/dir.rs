//! The checkpoints folder of a run directory: names, the latest, and pruning.
use super::CHECKPOINTS_DIR;
use crate::{Error, Result};
use std::io;
use std::path::{Path, PathBuf};

/// The metadata key of a checkpoint's list of replay frame segments: `start-end,start-end,...`
/// (`agent::Replay::save_segments`).
pub const SEGMENTS_META: &str = "replay_segments";

/// The file name of the replay frame segment of serials `start..end`.
pub fn segment_name(start: u64, end: u64) -> String {
    format!("frames-{start:012}-{end:012}.safetensors")
}

/// `start-end,...` as (start, end) pairs, each start below its end.
pub fn parse_segments(s: &str) -> Option<Vec<(u64, u64)>> {
    if s.is_empty() {
        return Some(Vec::new());
    }
    s.split(',')
        .map(|p| {
            let (a, b) = p.split_once('-')?;
            let (a, b): (u64, u64) = (a.parse().ok()?, b.parse().ok()?);
            (a < b).then_some((a, b))
        })
        .collect()
}

/// `step-{env_step:010}.safetensors`.
pub fn file_name(env_step: u64) -> String {
    format!("step-{env_step:010}.safetensors")
}

/// The step number of a valid checkpoint file name (`step-<digits>.safetensors`).
fn parse_step(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("step-")?.strip_suffix(".safetensors")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// The checkpoint files in `dir` with their steps; a missing folder has none.
fn list(dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::Checkpoint(format!("{}: {e}", dir.display()))),
    };
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| Error::Checkpoint(format!("{}: {e}", dir.display())))?;
        let name = entry.file_name();
        if let Some(step) = name.to_str().and_then(parse_step) {
            out.push((step, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// Every valid-named checkpoint in run_dir/checkpoints, newest (highest step) first.
pub fn newest_first(run_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut all = list(&run_dir.join(CHECKPOINTS_DIR))?;
    all.reverse();
    Ok(all.into_iter().map(|(_, p)| p).collect())
}

/// The newest valid-named checkpoint in run_dir/checkpoints (by step number), None if none.
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
    Ok(list(&run_dir.join(CHECKPOINTS_DIR))?.pop().map(|(_, p)| p))
}

/// Removes all checkpoints but the newest `keep` (never `written`), the replay frame segments no
/// kept checkpoint lists, and stale temp files.
pub(super) fn prune(dir: &Path, written: &Path, keep: usize) -> Result<()> {
    let remove = |p: &Path| match std::fs::remove_file(p) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::Checkpoint(format!(
            "{}: cannot remove an old checkpoint: {e}; check the folder's permissions",
            p.display()
        ))),
    };
    let files = list(dir)?;
    let old = files.len().saturating_sub(keep);
    for (_, p) in &files[..old] {
        if p != written {
            remove(p)?;
        }
    }
    // The frame segments the kept checkpoints list; with one unreadable, all are kept.
    let mut listed = Some(std::collections::BTreeSet::new());
    for (_, p) in list(dir)? {
        let segs = match super::read_meta(&p) {
            // A checkpoint of the format before segments lists none.
            Ok(m) => m
                .get(SEGMENTS_META)
                .map_or(Some(Vec::new()), |s| parse_segments(s)),
            Err(_) => None,
        };
        match (segs, listed.as_mut()) {
            (Some(v), Some(set)) => set.extend(v.into_iter().map(|(a, z)| segment_name(a, z))),
            _ => listed = None,
        }
    }
    let rd =
        std::fs::read_dir(dir).map_err(|e| Error::Checkpoint(format!("{}: {e}", dir.display())))?;
    for entry in rd.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        let temp = (name.starts_with(".step-") || name.starts_with(".frames-"))
            && name.contains(".safetensors.tmp-");
        let unlisted = name.starts_with("frames-")
            && name.ends_with(".safetensors")
            && listed.as_ref().is_some_and(|l| !l.contains(name.as_ref()));
        if temp || unlisted {
            remove(&entry.path())?;
        }
    }
    Ok(())
}
