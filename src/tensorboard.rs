//! TensorBoard event files: `DIR/tb/events.out.tfevents.*`, one scalar event for every number of
//! metrics.jsonl, written with it (docs/design.md#tensorboard).
//!
//! metrics.jsonl stays the record: the events are a pure function of its lines ([`scalars`]), so a
//! resume, which cuts the log back to its checkpoint, rewrites the event file from the lines it
//! keeps (with their old wall times where the old file has them) and nothing past the checkpoint
//! survives in either. Live TensorBoards that already read the dropped events discard them at the
//! `SessionLog.START` each session writes after what it kept.
//!
//! The format: TFRecord framing (each record `u64` length, masked CRC-32C of the length, the bytes,
//! masked CRC-32C of the bytes) around `tensorflow.Event` protobufs. The messages are declared
//! here for prost with TensorFlow's field numbers (event.proto, summary.proto), only the fields
//! written.
use crate::{Error, Result};
use prost::Message;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// The folder of a run directory that holds the event file.
pub const TB_DIR: &str = "tb";
/// What every event file's name contains (TensorBoard's test for one).
const EVENTS_NAME: &str = "events.out.tfevents.";
const FILE_VERSION: &str = "brain.Event:2";

/// `tensorflow.Event`.
#[derive(Clone, PartialEq, Message)]
pub struct Event {
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    #[prost(int64, tag = "2")]
    pub step: i64,
    #[prost(oneof = "What", tags = "3, 5, 7")]
    pub what: Option<What>,
}

/// `tensorflow.Event.what`, the variants written.
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
    #[prost(message, tag = "7")]
    SessionLog(SessionLog),
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, Message)]
pub struct Summary {
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value` with `simple_value` (TensorBoard's scalars).
#[derive(Clone, PartialEq, Message)]
pub struct SummaryValue {
    #[prost(string, tag = "1")]
    pub tag: String,
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
}

/// `tensorflow.SessionLog`; status 1 is START.
#[derive(Clone, PartialEq, Message)]
pub struct SessionLog {
    #[prost(int32, tag = "1")]
    pub status: i32,
}

const SESSION_START: i32 = 1;

/// One scalar of a metrics line.
#[derive(Clone, Debug, PartialEq)]
pub struct Scalar {
    pub tag: String,
    pub step: i64,
    pub value: f32,
}

impl Scalar {
    /// Equal, NaNs included.
    pub fn same(&self, o: &Scalar) -> bool {
        self.tag == o.tag && self.step == o.step && self.value.to_bits() == o.value.to_bits()
    }
}

/// The scalars of one metrics line (a JSON object with `kind` and `env_step`), in field order:
/// a number `f` of a `kind` line is `kind/f` (`steps_per_s` is `perf/steps_per_s`), a list of
/// numbers (an evaluation's per-episode values) is `kind/f/mean`, `kind/f/min` and `kind/f/max`;
/// `null` (a NaN) is NaN. The env step is the step.
pub fn scalars(line: &serde_json::Value) -> Vec<Scalar> {
    let Some(obj) = line.as_object() else {
        return Vec::new();
    };
    let kind = obj
        .get("kind")
        .and_then(|k| k.as_str())
        .unwrap_or("metrics");
    let step = obj.get("env_step").and_then(|s| s.as_i64()).unwrap_or(0);
    let num = |v: &serde_json::Value| v.as_f64().map_or(f32::NAN, |x| x as f32);
    let mut out = Vec::new();
    let mut push = |tag: String, value: f32| out.push(Scalar { tag, step, value });
    for (field, v) in obj {
        if field == "kind" || field == "env_step" {
            continue;
        }
        match v {
            serde_json::Value::Number(_) | serde_json::Value::Null => {
                let tag = match field.as_str() {
                    "steps_per_s" => "perf/steps_per_s".to_string(),
                    f => format!("{kind}/{f}"),
                };
                push(tag, num(v));
            }
            serde_json::Value::Array(xs) if !xs.is_empty() => {
                // In f64, then rounded, as a number field is (a list's mean equals the field
                // the line may hold it in).
                let xs: Vec<f64> = xs.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect();
                let mean = (xs.iter().sum::<f64>() / xs.len() as f64) as f32;
                let min = xs.iter().copied().fold(f64::INFINITY, f64::min) as f32;
                let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max) as f32;
                push(format!("{kind}/{field}/mean"), mean);
                push(format!("{kind}/{field}/min"), min);
                push(format!("{kind}/{field}/max"), max);
            }
            _ => {}
        }
    }
    out
}

/// TFRecord's masked CRC-32C.
fn masked_crc(bytes: &[u8]) -> u32 {
    const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);
    let c = CRC32C.checksum(bytes);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One event as a TFRecord record.
pub fn record(e: &Event) -> Vec<u8> {
    let data = e.encode_to_vec();
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(&data);
    out.extend_from_slice(&masked_crc(&data).to_le_bytes());
    out
}

/// The events of a file, up to the first record that is cut short or fails its checksum (a
/// write a crash interrupted).
pub fn read_events(path: &Path) -> std::io::Result<Vec<Event>> {
    let mut bytes = Vec::new();
    File::open(path)?.read_to_end(&mut bytes)?;
    let mut out = Vec::new();
    let mut rest = &bytes[..];
    while rest.len() >= 12 {
        let (len, tail) = rest.split_at(8);
        let crc = u32::from_le_bytes(tail[..4].try_into().expect("4 bytes"));
        if masked_crc(len) != crc {
            break;
        }
        let n = u64::from_le_bytes(len.try_into().expect("8 bytes"));
        let tail = &tail[4..];
        if (tail.len() as u64) < n.saturating_add(4) {
            break;
        }
        let (data, tail) = tail.split_at(n as usize);
        let crc = u32::from_le_bytes(tail[..4].try_into().expect("4 bytes"));
        if masked_crc(data) != crc {
            break;
        }
        match Event::decode(data) {
            Ok(e) => out.push(e),
            Err(_) => break,
        }
        rest = &tail[4..];
    }
    Ok(out)
}

/// The scalar events of `events`, in order, with their wall times.
pub fn scalar_events(events: &[Event]) -> Vec<(Scalar, f64)> {
    let mut out = Vec::new();
    for e in events {
        if let Some(What::Summary(s)) = &e.what {
            for v in &s.value {
                if let Some(value) = v.simple_value {
                    let sc = Scalar {
                        tag: v.tag.clone(),
                        step: e.step,
                        value,
                    };
                    out.push((sc, e.wall_time));
                }
            }
        }
    }
    out
}

/// The event files in `dir`, oldest (by name, which starts with the creation time) first.
pub fn event_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    match std::fs::read_dir(dir) {
        Ok(rd) => {
            for entry in rd {
                let p = entry?.path();
                let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
                if name.is_some_and(|n| n.starts_with(EVENTS_NAME)) {
                    files.push(p);
                }
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    files.sort();
    Ok(files)
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn scalar_event(s: &Scalar, wall_time: f64) -> Event {
    Event {
        wall_time,
        step: s.step,
        what: Some(What::Summary(Summary {
            value: vec![SummaryValue {
                tag: s.tag.clone(),
                simple_value: Some(s.value),
            }],
        })),
    }
}

/// An event file (or its folder) that cannot be written.
fn err(p: &Path, e: std::io::Error) -> Error {
    Error::Train(format!(
        "{}: cannot write the TensorBoard events: {e}; check free space, or pass --set tensorboard=false",
        p.display()
    ))
}

/// The event file of a run session, appended to as metrics.jsonl is.
#[derive(Debug)]
pub struct TbLog {
    file: File,
    path: PathBuf,
}

impl TbLog {
    /// Starts this session's event file in `run_dir/tb` holding the scalars of `kept` (the
    /// metrics lines already on disk), then removes the older files. A kept scalar takes its
    /// wall time from the newest older file while that file agrees with the lines, else now.
    pub fn open(run_dir: &Path, kept: &[serde_json::Value]) -> Result<Self> {
        let dir = run_dir.join(TB_DIR);
        std::fs::create_dir_all(&dir).map_err(|e| err(&dir, e))?;
        let older = event_files(&dir).map_err(|e| err(&dir, e))?;
        let old = match older.last() {
            Some(p) => scalar_events(&read_events(p).unwrap_or_default()),
            None => Vec::new(),
        };
        let t = now();
        let mut bytes = record(&Event {
            wall_time: t,
            step: 0,
            what: Some(What::FileVersion(FILE_VERSION.into())),
        });
        let mut old = old.into_iter();
        let mut trusted = true;
        let mut last_step = -1;
        for s in kept.iter().flat_map(scalars) {
            // Past the first disagreement nothing of the old file is trusted.
            let wall = match old.next() {
                Some((o, w)) if trusted && o.same(&s) => w,
                _ => {
                    trusted = false;
                    t
                }
            };
            last_step = last_step.max(s.step);
            bytes.extend(record(&scalar_event(&s, wall)));
        }
        // Events at or past this step seen before this session are stale (TensorBoard purges
        // them on START).
        bytes.extend(record(&Event {
            wall_time: t,
            step: last_step + 1,
            what: Some(What::SessionLog(SessionLog {
                status: SESSION_START,
            })),
        }));
        let secs = t as u64;
        let path = dir.join(format!("{EVENTS_NAME}{secs:010}.pcr-gpu"));
        crate::atomic::write_atomic(&path, &bytes).map_err(|e| err(&path, e))?;
        for p in older.iter().filter(|p| **p != path) {
            std::fs::remove_file(p).map_err(|e| err(p, e))?;
        }
        let file = OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| err(&path, e))?;
        Ok(Self { file, path })
    }

    /// Appends the scalars of one metrics line and flushes them (a live TensorBoard follows).
    pub fn write(&mut self, line: &serde_json::Value) -> Result<()> {
        let t = now();
        let mut bytes = Vec::new();
        for s in scalars(line) {
            bytes.extend(record(&scalar_event(&s, t)));
        }
        self.file
            .write_all(&bytes)
            .and_then(|()| self.file.flush())
            .map_err(|e| err(&self.path, e))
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
    fn masked_crc_of_known_bytes() {
        // CRC-32C("123456789") is 0xE3069283 (the catalogue's check value); the mask rotates
        // right by 15 and adds 0xa282ead8.
        let c: u32 = 0xE306_9283;
        assert_eq!(
            masked_crc(b"123456789"),
            c.rotate_right(15).wrapping_add(0xa282_ead8)
        );
    }

    #[test]
    fn a_metrics_line_maps_to_stable_tags() {
        let line = json!({"kind": "eval", "env_step": 2000, "mean_return": 1.5,
            "returns": [1.0, 2.0], "q_start": [null, 3.0], "steps_per_s": 7.0});
        let s = scalars(&line);
        let tags: Vec<&str> = s.iter().map(|x| x.tag.as_str()).collect();
        assert_eq!(
            tags,
            [
                "eval/mean_return",
                "eval/returns/mean",
                "eval/returns/min",
                "eval/returns/max",
                "eval/q_start/mean",
                "eval/q_start/min",
                "eval/q_start/max",
                "perf/steps_per_s"
            ]
        );
        assert!(s.iter().all(|x| x.step == 2000));
        assert_eq!(s[1].value, 1.5);
        assert_eq!((s[2].value, s[3].value), (1.0, 2.0));
        assert!(s[4].value.is_nan());
    }

    #[test]
    fn records_read_back_and_a_torn_tail_is_dropped() {
        let dir = std::env::temp_dir().join(format!("pcr-tb-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let lines = [
            json!({"kind": "train", "env_step": 1000, "episode_return": 3.25}),
            json!({"kind": "update", "env_step": 1008, "critic_loss": 0.5}),
        ];
        let mut tb = TbLog::open(&dir, &lines[..1]).unwrap();
        tb.write(&lines[1]).unwrap();
        let path = tb.path().to_path_buf();
        drop(tb);
        let got = scalar_events(&read_events(&path).unwrap());
        let want: Vec<Scalar> = lines.iter().flat_map(scalars).collect();
        assert_eq!(got.iter().map(|g| g.0.clone()).collect::<Vec<_>>(), want);
        // A crash mid-record: the whole records before it still read.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.truncate(bytes.len() - 3);
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(scalar_events(&read_events(&path).unwrap()).len(), 1);
        // A resume keeping the first line: one file, that line's event with its old wall time.
        let w0 = got[0].1;
        let tb = TbLog::open(&dir, &lines[..1]).unwrap();
        let files = event_files(&dir.join(TB_DIR)).unwrap();
        assert_eq!(files, [tb.path().to_path_buf()]);
        let again = scalar_events(&read_events(tb.path()).unwrap());
        assert_eq!(again.len(), 1);
        assert_eq!((&again[0].0, again[0].1), (&want[0], w0));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
