//! `run_dir/metrics.jsonl`: the record of a run, one JSON value a line (keys in insertion order),
//! appended and flushed line by line, each line also sent to TensorBoard's event file.
use crate::{Error, Result};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The metrics log's name in a run directory.
pub const METRICS_FILE: &str = "metrics.jsonl";

/// `run_dir/metrics.jsonl`: one JSON value a line, appended and flushed line by line.
#[derive(Debug)]
pub struct MetricsLog {
    file: File,
    path: PathBuf,
    len: u64,
    /// Every line also goes to TensorBoard's event file.
    tb: Option<crate::tensorboard::TbLog>,
}

impl MetricsLog {
    /// Opens run_dir/metrics.jsonl for appending (creates it).
    pub fn open(run_dir: &Path) -> Result<Self> {
        let (file, path) = Self::open_file(run_dir)?;
        let len = file
            .metadata()
            .map_err(|e| Error::Train(format!("{}: {e}", path.display())))?
            .len();
        Ok(Self {
            file,
            path,
            len,
            tb: None,
        })
    }

    /// Opens for resume: truncates the file to `len` bytes first (the length recorded in the
    /// checkpoint), error if the file is shorter than len.
    pub fn open_at(run_dir: &Path, len: u64) -> Result<Self> {
        let (file, path) = Self::open_file(run_dir)?;
        let have = file
            .metadata()
            .map_err(|e| Error::Train(format!("{}: {e}", path.display())))?
            .len();
        if have < len {
            return Err(Error::Checkpoint(format!(
                "{}: {have} bytes, shorter than the {len} the checkpoint recorded: the log does \
                 not belong to this checkpoint; restore it or start a new run directory",
                path.display()
            )));
        }
        file.set_len(len)
            .map_err(|e| Error::Train(format!("{}: cannot truncate: {e}", path.display())))?;
        Ok(Self {
            file,
            path,
            len,
            tb: None,
        })
    }

    fn open_file(run_dir: &Path) -> Result<(File, PathBuf)> {
        let path = run_dir.join(METRICS_FILE);
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| {
                Error::Train(format!(
                    "{}: cannot open the metrics log: {e}; check that the run directory exists \
                     and is writable",
                    path.display()
                ))
            })?;
        Ok((file, path))
    }

    /// Appends `v` as one line and flushes it. serde_json values cannot hold NaN or infinities
    /// (`json!(f64::NAN)` is `null`), so every line is valid JSON.
    pub fn write(&mut self, v: &serde_json::Value) -> Result<()> {
        let mut line = serde_json::to_string(v)
            .map_err(|e| Error::Train(format!("{}: {e}", self.path.display())))?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|()| self.file.flush())
            .map_err(|e| {
                Error::Train(format!(
                    "{}: cannot write the metrics log: {e}; check free space",
                    self.path.display()
                ))
            })?;
        self.len += line.len() as u64;
        match &mut self.tb {
            Some(tb) => tb.write(v),
            None => Ok(()),
        }
    }

    /// Writes every line from now on to `run_dir/tb` as well, after the lines already in the log
    /// (which replace whatever event files are there: see [`crate::tensorboard`]).
    pub fn with_tensorboard(mut self, run_dir: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(&self.path)
            .map_err(|e| Error::Train(format!("{}: {e}", self.path.display())))?;
        let kept: Vec<serde_json::Value> = text
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect();
        self.tb = Some(crate::tensorboard::TbLog::open(run_dir, &kept)?);
        Ok(self)
    }

    /// Forces the lines written so far to disk: call before saving a checkpoint that records
    /// [`MetricsLog::len`], so a crash cannot leave the log shorter than the checkpoint says.
    pub fn sync(&self) -> Result<()> {
        self.file
            .sync_data()
            .map_err(|e| Error::Train(format!("{}: {e}", self.path.display())))
    }

    /// Bytes written so far (file length).
    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn metrics_log_appends_and_open_at_truncates() {
        let d = crate::test_dirs::tmp_dir("metrics");
        let mut log = MetricsLog::open(&d).unwrap();
        assert!(log.is_empty());
        log.write(&json!({"kind": "train", "env_step": 1000, "loss": 0.5}))
            .unwrap();
        let at = log.len();
        log.write(
            &json!({"kind": "eval", "env_step": 2000, "mean_return": f64::NAN,
            "returns": [1.0, f64::INFINITY, 3.5]}),
        )
        .unwrap();
        let text = std::fs::read_to_string(d.join("metrics.jsonl")).unwrap();
        assert_eq!(log.len(), text.len() as u64);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        // Key order as inserted; non-finite floats are null.
        assert_eq!(lines[0], r#"{"kind":"train","env_step":1000,"loss":0.5}"#);
        assert_eq!(
            lines[1],
            r#"{"kind":"eval","env_step":2000,"mean_return":null,"returns":[1.0,null,3.5]}"#
        );
        for l in &lines {
            serde_json::from_str::<serde_json::Value>(l).unwrap();
        }
        log.sync().unwrap();
        drop(log);
        // Reopening for append continues at the end.
        let log = MetricsLog::open(&d).unwrap();
        assert_eq!(log.len(), text.len() as u64);
        drop(log);
        // Resume from the checkpoint taken after the first line.
        let mut log = MetricsLog::open_at(&d, at).unwrap();
        assert_eq!(log.len(), at);
        log.write(&json!({"kind": "train", "env_step": 1500}))
            .unwrap();
        let text = std::fs::read_to_string(d.join("metrics.jsonl")).unwrap();
        assert_eq!(
            text,
            format!("{}\n{}\n", lines[0], r#"{"kind":"train","env_step":1500}"#)
        );
        assert_eq!(log.len(), text.len() as u64);
        drop(log);
        match MetricsLog::open_at(&d, text.len() as u64 + 1) {
            Err(Error::Checkpoint(m)) => assert!(m.contains("shorter"), "{m}"),
            other => panic!("{other:?}"),
        }
        // The failed open_at left the file alone.
        assert_eq!(
            std::fs::read_to_string(d.join("metrics.jsonl")).unwrap(),
            text
        );
        assert!(matches!(
            MetricsLog::open(&d.join("absent")),
            Err(Error::Train(_))
        ));
    }
}
