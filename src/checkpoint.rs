//! Checkpoints and the metrics log of a run directory.
//!
//! A checkpoint is a safetensors file, `run_dir/checkpoints/step-{env_step:010}.safetensors`, with
//! every tensor stored 1-D in little-endian order (sorted by dtype alignment, then name, as the
//! safetensors crate does it). The `__metadata__` table holds the caller's string metadata plus
//! reserved keys (all starting with `__`):
//!
//! - `__format`: `pcr-gpu-checkpoint-1`;
//! - `__checksum:<tensor>`: `<DTYPE> <elements> crc32:<8 hex digits>`, the CRC-32 (IEEE) of the
//!   tensor's bytes, for every tensor;
//! - `__checksum_meta`: `crc32:<8 hex digits>` over the caller's metadata (keys in sorted order,
//!   each key and value preceded by its byte length as a little-endian u64).
//!
//! [`Checkpoint::load`] checks all of them, so a truncated file or a single flipped byte (in the
//! data, a checksum, a name or a metadata value) is reported as a corrupt checkpoint.
//!
//! Memory: saving streams the header and each tensor's bytes straight from the `Vec`s into the
//! file (no copy of the data); loading reads each tensor straight into its final `Vec` (no copy
//! either). The checksums cost one extra pass over the bytes each way (CRC-32 runs at several GB/s
//! with `crc32fast`).
//!
//! [`MetricsLog`] is `run_dir/metrics.jsonl`: one JSON value a line, keys in insertion order.
use crate::{Error, Result};
use safetensors::tensor::{Metadata, TensorInfo};
use safetensors::Dtype;
use std::collections::{BTreeMap, HashMap};
use std::fs::{File, OpenOptions};
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};

#[cfg(not(target_endian = "little"))]
compile_error!("checkpoint files are little-endian and are written straight from memory");

/// The value of the `__format` metadata key.
pub const FORMAT: &str = "pcr-gpu-checkpoint-1";
/// The folder of a run directory that holds the checkpoints.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// The metrics log of a run directory.
pub const METRICS_FILE: &str = "metrics.jsonl";

const FORMAT_KEY: &str = "__format";
const CHECKSUM_PREFIX: &str = "__checksum:";
const META_CHECKSUM_KEY: &str = "__checksum_meta";
const RESERVED_PREFIX: &str = "__";
/// The safetensors crate refuses larger headers.
const MAX_HEADER: u64 = 100_000_000;

/// One stored tensor: its elements, kept 1-D.
#[derive(Debug, Clone, PartialEq)]
pub enum Tensor {
    F32(Vec<f32>),
    U32(Vec<u32>),
    U8(Vec<u8>),
    U64(Vec<u64>),
}

impl Tensor {
    /// The safetensors dtype name: `F32`, `U32`, `U8` or `U64`.
    pub fn dtype_name(&self) -> &'static str {
        match self {
            Tensor::F32(_) => "F32",
            Tensor::U32(_) => "U32",
            Tensor::U8(_) => "U8",
            Tensor::U64(_) => "U64",
        }
    }

    /// The number of elements.
    pub fn len(&self) -> usize {
        match self {
            Tensor::F32(v) => v.len(),
            Tensor::U32(v) => v.len(),
            Tensor::U8(v) => v.len(),
            Tensor::U64(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn dtype(&self) -> Dtype {
        match self {
            Tensor::F32(_) => Dtype::F32,
            Tensor::U32(_) => Dtype::U32,
            Tensor::U8(_) => Dtype::U8,
            Tensor::U64(_) => Dtype::U64,
        }
    }

    /// The little-endian bytes, borrowed.
    fn bytes(&self) -> &[u8] {
        match self {
            Tensor::F32(v) => bytemuck::cast_slice(v),
            Tensor::U32(v) => bytemuck::cast_slice(v),
            Tensor::U8(v) => v,
            Tensor::U64(v) => bytemuck::cast_slice(v),
        }
    }

    /// Reads `bytes` bytes of dtype `dtype` from `r` straight into a new tensor.
    fn read(r: &mut impl Read, dtype: Dtype, bytes: usize) -> std::result::Result<Tensor, String> {
        fn fill<T: bytemuck::Pod + Default + Clone>(
            r: &mut impl Read,
            bytes: usize,
        ) -> std::result::Result<Vec<T>, String> {
            let size = std::mem::size_of::<T>();
            if !bytes.is_multiple_of(size) {
                return Err(format!("{bytes} bytes is not a whole number of elements"));
            }
            let mut v = vec![T::default(); bytes / size];
            r.read_exact(bytemuck::cast_slice_mut(&mut v))
                .map_err(|e| format!("reading the data: {e}"))?;
            Ok(v)
        }
        Ok(match dtype {
            Dtype::F32 => Tensor::F32(fill(r, bytes)?),
            Dtype::U32 => Tensor::U32(fill(r, bytes)?),
            Dtype::U8 => Tensor::U8(fill(r, bytes)?),
            Dtype::U64 => Tensor::U64(fill(r, bytes)?),
            other => return Err(format!("unsupported dtype {other:?}")),
        })
    }

    fn checksum(&self) -> String {
        format!(
            "{} {} crc32:{:08x}",
            self.dtype_name(),
            self.len(),
            crc32fast::hash(self.bytes())
        )
    }
}

/// Named tensors and string metadata: what a training run saves to resume.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Checkpoint {
    pub tensors: BTreeMap<String, Tensor>,
    pub meta: BTreeMap<String, String>,
}

impl Checkpoint {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn put_f32(&mut self, name: &str, v: Vec<f32>) {
        self.tensors.insert(name.to_string(), Tensor::F32(v));
    }

    pub fn put_u32(&mut self, name: &str, v: Vec<u32>) {
        self.tensors.insert(name.to_string(), Tensor::U32(v));
    }

    pub fn put_u8(&mut self, name: &str, v: Vec<u8>) {
        self.tensors.insert(name.to_string(), Tensor::U8(v));
    }

    pub fn put_u64(&mut self, name: &str, v: Vec<u64>) {
        self.tensors.insert(name.to_string(), Tensor::U64(v));
    }

    fn get(&self, name: &str, want: &str) -> Result<&Tensor> {
        self.tensors.get(name).ok_or_else(|| {
            Error::Checkpoint(format!(
                "checkpoint has no tensor '{name}' ({want} wanted; it has {} others): it was \
                 written by another version or configuration; resume with the matching config or \
                 start a new run directory",
                self.tensors.len()
            ))
        })
    }

    fn wrong(name: &str, want: &str, got: &Tensor) -> Error {
        Error::Checkpoint(format!(
            "checkpoint tensor '{name}' is {}, not {want}: it was written by another version; \
             start a new run directory",
            got.dtype_name()
        ))
    }

    pub fn f32(&self, name: &str) -> Result<&[f32]> {
        match self.get(name, "F32")? {
            Tensor::F32(v) => Ok(v),
            t => Err(Self::wrong(name, "F32", t)),
        }
    }

    pub fn u32(&self, name: &str) -> Result<&[u32]> {
        match self.get(name, "U32")? {
            Tensor::U32(v) => Ok(v),
            t => Err(Self::wrong(name, "U32", t)),
        }
    }

    pub fn u8(&self, name: &str) -> Result<&[u8]> {
        match self.get(name, "U8")? {
            Tensor::U8(v) => Ok(v),
            t => Err(Self::wrong(name, "U8", t)),
        }
    }

    pub fn u64(&self, name: &str) -> Result<&[u64]> {
        match self.get(name, "U64")? {
            Tensor::U64(v) => Ok(v),
            t => Err(Self::wrong(name, "U64", t)),
        }
    }

    /// Sets a metadata value. Keys starting with `__` are reserved (save refuses them).
    pub fn set_meta(&mut self, k: &str, v: impl ToString) {
        self.meta.insert(k.to_string(), v.to_string());
    }

    pub fn meta(&self, k: &str) -> Result<&str> {
        self.meta.get(k).map(String::as_str).ok_or_else(|| {
            Error::Checkpoint(format!(
                "checkpoint has no metadata key '{k}': it was written by another version; start \
                 a new run directory"
            ))
        })
    }

    pub fn meta_parse<T: FromStr>(&self, k: &str) -> Result<T>
    where
        T::Err: std::fmt::Display,
    {
        let v = self.meta(k)?;
        v.parse().map_err(|e| {
            Error::Checkpoint(format!(
                "checkpoint metadata '{k}' = '{v}' is not a valid {}: {e}; the file was written \
                 by another version or edited; start a new run directory",
                std::any::type_name::<T>()
            ))
        })
    }

    /// The tensors in file order (descending dtype alignment, then name).
    fn ordered(&self) -> Vec<(&String, &Tensor)> {
        let mut v: Vec<_> = self.tensors.iter().collect();
        v.sort_by(|(ln, lt), (rn, rt)| rt.dtype().cmp(&lt.dtype()).then(ln.cmp(rn)));
        v
    }

    /// The length prefix and JSON header of the file, padded to a multiple of 8 bytes.
    fn header(&self) -> Result<Vec<u8>> {
        let mut meta: HashMap<String, String> = HashMap::with_capacity(self.meta.len() * 2 + 2);
        for (k, v) in &self.meta {
            if k.starts_with(RESERVED_PREFIX) {
                return Err(Error::Checkpoint(format!(
                    "checkpoint metadata key '{k}' is reserved (keys starting with '__' hold the \
                     format and checksums); rename it"
                )));
            }
            meta.insert(k.clone(), v.clone());
        }
        meta.insert(FORMAT_KEY.into(), FORMAT.into());
        meta.insert(META_CHECKSUM_KEY.into(), meta_checksum(&self.meta));
        let mut infos = Vec::with_capacity(self.tensors.len());
        let mut offset = 0usize;
        for (name, t) in self.ordered() {
            if name.starts_with(RESERVED_PREFIX) {
                return Err(Error::Checkpoint(format!(
                    "checkpoint tensor name '{name}' is reserved (names starting with '__'); \
                     rename it"
                )));
            }
            meta.insert(format!("{CHECKSUM_PREFIX}{name}"), t.checksum());
            let n = t.bytes().len();
            infos.push((
                name.clone(),
                TensorInfo {
                    dtype: t.dtype(),
                    shape: vec![t.len()],
                    data_offsets: (offset, offset + n),
                },
            ));
            offset += n;
        }
        let metadata = Metadata::new(Some(meta), infos)
            .map_err(|e| Error::Checkpoint(format!("checkpoint header: {e}")))?;
        let mut json = serde_json::to_vec(&metadata)
            .map_err(|e| Error::Checkpoint(format!("checkpoint header: {e}")))?;
        json.resize(json.len().next_multiple_of(8), b' ');
        if json.len() as u64 > MAX_HEADER {
            return Err(Error::Checkpoint(format!(
                "checkpoint header is {} bytes, over the safetensors limit of {MAX_HEADER}: \
                 store fewer tensors or shorter metadata",
                json.len()
            )));
        }
        let mut out = Vec::with_capacity(8 + json.len());
        out.extend_from_slice(&(json.len() as u64).to_le_bytes());
        out.extend_from_slice(&json);
        Ok(out)
    }

    /// Writes `dir/checkpoints/step-{env_step:010}.safetensors` atomically: temp file in the same
    /// folder, fsync, rename, fsync the folder. Then removes older step-*.safetensors files except
    /// the newest `keep` (keep >= 1), and any stale temp files. Returns the path.
    ///
    /// `run_dir` must exist; its `checkpoints` folder is created. The file just written is never
    /// pruned, even when files with higher step numbers exist.
    pub fn save(&self, run_dir: &Path, env_step: u64, keep: usize) -> Result<PathBuf> {
        if keep == 0 {
            return Err(Error::Checkpoint(
                "Checkpoint::save: keep must be at least 1 (the checkpoint just written)".into(),
            ));
        }
        if !run_dir.is_dir() {
            return Err(Error::Checkpoint(format!(
                "{}: the run directory does not exist or is not a directory; create it first",
                run_dir.display()
            )));
        }
        let dir = run_dir.join(CHECKPOINTS_DIR);
        match std::fs::create_dir(&dir) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists && dir.is_dir() => {}
            Err(e) => {
                return Err(Error::Checkpoint(format!(
                    "{}: cannot create the checkpoints folder: {e}; check the run directory's \
                     permissions",
                    dir.display()
                )))
            }
        }
        let path = dir.join(file_name(env_step));
        let header = self.header()?;
        write_atomic_with(&path, |w| {
            w.write_all(&header)?;
            for (_, t) in self.ordered() {
                w.write_all(t.bytes())?;
            }
            Ok(())
        })
        .map_err(|e| {
            Error::Checkpoint(format!(
                "{}: cannot write the checkpoint: {e}; check free space and permissions",
                path.display()
            ))
        })?;
        prune(&dir, &path, keep)?;
        Ok(path)
    }

    /// Reads and verifies a checkpoint written by [`Checkpoint::save`].
    pub fn load(path: &Path) -> Result<Checkpoint> {
        let corrupt = |why: String| {
            Error::Checkpoint(format!(
                "{}: corrupt checkpoint ({why}); delete it to resume from the one before",
                path.display()
            ))
        };
        let file = File::open(path).map_err(|e| {
            Error::Checkpoint(format!(
                "{}: cannot open the checkpoint: {e}",
                path.display()
            ))
        })?;
        let file_len = file
            .metadata()
            .map_err(|e| Error::Checkpoint(format!("{}: {e}", path.display())))?
            .len();
        let mut r = BufReader::with_capacity(1 << 20, file);
        let mut n = [0u8; 8];
        r.read_exact(&mut n).map_err(|_| {
            corrupt(format!(
                "{file_len} bytes, shorter than the 8-byte header length"
            ))
        })?;
        let n = u64::from_le_bytes(n);
        if n > MAX_HEADER || 8 + n > file_len {
            return Err(corrupt(format!(
                "header length {n} does not fit the file's {file_len} bytes"
            )));
        }
        let mut json = vec![0u8; n as usize];
        r.read_exact(&mut json)
            .map_err(|e| corrupt(format!("reading the header: {e}")))?;
        let json = std::str::from_utf8(&json).map_err(|e| corrupt(format!("header: {e}")))?;
        let metadata: Metadata =
            serde_json::from_str(json).map_err(|e| corrupt(format!("header: {e}")))?;
        let want = 8 + n + metadata.data_len() as u64;
        if want != file_len {
            return Err(corrupt(format!(
                "the file is {file_len} bytes, its header describes {want}; truncated?"
            )));
        }
        let mut meta: BTreeMap<String, String> = metadata
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        match meta.remove(FORMAT_KEY).as_deref() {
            Some(FORMAT) => {}
            Some(other) => {
                return Err(Error::Checkpoint(format!(
                    "{}: checkpoint format '{other}', this build reads '{FORMAT}'; use the \
                     matching pcr-gpu version or start a new run directory",
                    path.display()
                )))
            }
            None => {
                return Err(corrupt(format!(
                    "no {FORMAT_KEY} key: not a pcr-gpu checkpoint"
                )))
            }
        }
        let meta_sum = meta
            .remove(META_CHECKSUM_KEY)
            .ok_or_else(|| corrupt(format!("no {META_CHECKSUM_KEY} key")))?;
        let mut sums: BTreeMap<String, String> = BTreeMap::new();
        meta.retain(|k, v| match k.strip_prefix(CHECKSUM_PREFIX) {
            Some(name) => {
                sums.insert(name.to_string(), std::mem::take(v));
                false
            }
            None => true,
        });
        if let Some(k) = meta.keys().find(|k| k.starts_with(RESERVED_PREFIX)) {
            return Err(corrupt(format!("unknown reserved metadata key '{k}'")));
        }
        if meta_checksum(&meta) != meta_sum {
            return Err(corrupt("metadata checksum mismatch".into()));
        }
        let mut tensors = BTreeMap::new();
        for name in metadata.offset_keys() {
            let info = metadata
                .info(&name)
                .ok_or_else(|| corrupt(format!("tensor '{name}' has no info")))?;
            let (s, e) = info.data_offsets;
            let t = Tensor::read(&mut r, info.dtype, e - s)
                .map_err(|why| corrupt(format!("tensor '{name}': {why}")))?;
            let sum = sums
                .remove(&name)
                .ok_or_else(|| corrupt(format!("no checksum for tensor '{name}'")))?;
            if t.checksum() != sum {
                return Err(corrupt(format!(
                    "tensor '{name}' checksum mismatch: stored '{sum}', read '{}'",
                    t.checksum()
                )));
            }
            tensors.insert(name, t);
        }
        if let Some(name) = sums.keys().next() {
            return Err(corrupt(format!(
                "checksum for tensor '{name}', which is not in the file"
            )));
        }
        Ok(Checkpoint { tensors, meta })
    }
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

/// The newest valid-named checkpoint in run_dir/checkpoints (by step number), None if none.
pub fn latest(run_dir: &Path) -> Result<Option<PathBuf>> {
    Ok(list(&run_dir.join(CHECKPOINTS_DIR))?.pop().map(|(_, p)| p))
}

/// Removes all checkpoints but the newest `keep` (never `written`), and stale temp files.
fn prune(dir: &Path, written: &Path, keep: usize) -> Result<()> {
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
    let rd =
        std::fs::read_dir(dir).map_err(|e| Error::Checkpoint(format!("{}: {e}", dir.display())))?;
    for entry in rd.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(".step-") && name.contains(".safetensors.tmp-") {
            remove(&entry.path())?;
        }
    }
    Ok(())
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes a file atomically: `write` fills a temp file beside `path` (`.{name}.tmp-{pid}-{n}`),
/// which is flushed, fsynced and renamed over `path`; then the folder is fsynced (on Unix). On any
/// failure the temp file is removed and `path` is untouched.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> io::Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "not a file name"))?;
    let tmp = path.with_file_name(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let r = (|| {
        let f = OpenOptions::new().write(true).create_new(true).open(&tmp)?;
        let mut w = BufWriter::with_capacity(1 << 20, f);
        write(&mut w)?;
        let f = w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = r {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    #[cfg(unix)]
    {
        let parent = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        File::open(parent)?.sync_all()?;
    }
    Ok(())
}

/// [`write_atomic_with`] for bytes in memory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// `crc32:<hex>` over the caller's metadata: each key and value preceded by its u64 LE length.
fn meta_checksum(meta: &BTreeMap<String, String>) -> String {
    let mut h = crc32fast::Hasher::new();
    for (k, v) in meta {
        for s in [k, v] {
            h.update(&(s.len() as u64).to_le_bytes());
            h.update(s.as_bytes());
        }
    }
    format!("crc32:{:08x}", h.finalize())
}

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

    /// A fresh folder under the system temp dir, removed on drop.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> Self {
            static N: AtomicU64 = AtomicU64::new(0);
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos();
            let p = std::env::temp_dir().join(format!(
                "pcr-ckpt-{tag}-{}-{nanos}-{}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&p).unwrap();
            Self(p)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn sample() -> Checkpoint {
        let mut c = Checkpoint::new();
        c.put_f32("actor.w", vec![1.5, -2.25, f32::MIN_POSITIVE, 3.0e7]);
        c.put_u32("rng", vec![7, u32::MAX, 0]);
        c.put_u8("replay.obs", (0..=255u8).cycle().take(1001).collect());
        c.put_u64("replay.step", vec![u64::MAX, 1 << 40, 3]);
        c.put_f32("empty", vec![]);
        c.set_meta("env_step", 12345u64);
        c.set_meta("task", "cheetah-run");
        c.set_meta("lr", 3e-4f64);
        c
    }

    fn assert_corrupt(r: Result<Checkpoint>, what: &str) {
        match r {
            Err(Error::Checkpoint(m)) => {
                assert!(m.contains("corrupt checkpoint"), "{what}: {m}");
                assert!(m.contains("delete it"), "{what}: {m}");
                assert!(!m.contains('\n'), "{what}: {m}");
            }
            other => panic!("{what}: expected a corrupt-checkpoint error, got {other:?}"),
        }
    }

    #[test]
    fn roundtrip_every_dtype_and_meta() {
        let d = TempDir::new("roundtrip");
        let c = sample();
        let p = c.save(&d.0, 12345, 3).unwrap();
        assert_eq!(p, d.0.join("checkpoints/step-0000012345.safetensors"));
        let back = Checkpoint::load(&p).unwrap();
        assert_eq!(back, c);
        assert_eq!(
            back.f32("actor.w").unwrap(),
            &[1.5, -2.25, f32::MIN_POSITIVE, 3.0e7]
        );
        assert_eq!(back.u32("rng").unwrap(), &[7, u32::MAX, 0]);
        assert_eq!(back.u8("replay.obs").unwrap().len(), 1001);
        assert_eq!(back.u64("replay.step").unwrap(), &[u64::MAX, 1 << 40, 3]);
        assert!(back.f32("empty").unwrap().is_empty());
        assert_eq!(back.meta("task").unwrap(), "cheetah-run");
        assert_eq!(back.meta_parse::<u64>("env_step").unwrap(), 12345);
        assert_eq!(back.meta_parse::<f64>("lr").unwrap(), 3e-4);
        // Reserved keys are not handed back.
        assert!(back.meta.keys().all(|k| !k.starts_with("__")));
        // The file is plain safetensors.
        let bytes = std::fs::read(&p).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let v = st.tensor("replay.step").unwrap();
        assert_eq!(v.dtype(), Dtype::U64);
        assert_eq!(v.shape(), &[3]);
        let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let md = md.metadata().clone().unwrap();
        assert_eq!(md["__format"], FORMAT);
        assert!(
            md["__checksum:rng"].starts_with("U32 3 crc32:"),
            "{}",
            md["__checksum:rng"]
        );
    }

    #[test]
    fn accessor_errors_name_the_tensor_and_dtype() {
        let c = sample();
        match c.f32("critic.q1.w") {
            Err(Error::Checkpoint(m)) => assert!(m.contains("'critic.q1.w'"), "{m}"),
            other => panic!("{other:?}"),
        }
        match c.u8("actor.w") {
            Err(Error::Checkpoint(m)) => {
                assert!(
                    m.contains("'actor.w'") && m.contains("F32") && m.contains("U8"),
                    "{m}"
                )
            }
            other => panic!("{other:?}"),
        }
        match c.meta("missing") {
            Err(Error::Checkpoint(m)) => assert!(m.contains("'missing'"), "{m}"),
            other => panic!("{other:?}"),
        }
        match c.meta_parse::<u64>("task") {
            Err(Error::Checkpoint(m)) => assert!(m.contains("'task'") && m.contains("u64"), "{m}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn reserved_names_are_refused() {
        let d = TempDir::new("reserved");
        let mut c = sample();
        c.set_meta("__format", "x");
        assert!(matches!(c.save(&d.0, 1, 1), Err(Error::Checkpoint(_))));
        let mut c = sample();
        c.put_u8("__metadata__", vec![1]);
        assert!(matches!(c.save(&d.0, 1, 1), Err(Error::Checkpoint(_))));
    }

    #[test]
    fn latest_picks_the_highest_step_and_ignores_other_names() {
        let d = TempDir::new("latest");
        assert_eq!(latest(&d.0).unwrap(), None);
        let c = sample();
        c.save(&d.0, 900, 10).unwrap();
        let best = c.save(&d.0, 10_000, 10).unwrap();
        c.save(&d.0, 5_000, 10).unwrap();
        let dir = d.0.join("checkpoints");
        for junk in [
            ".step-0000099999.safetensors.tmp-1-0",
            "step-0000099999.safetensors.bak",
            "step-x.safetensors",
            "step-.safetensors",
            "notes.txt",
            "step-99999999999999999999999.safetensors",
        ] {
            std::fs::write(dir.join(junk), b"junk").unwrap();
        }
        assert_eq!(latest(&d.0).unwrap(), Some(best.clone()));
        // A shorter (unpadded) valid name still sorts by number.
        std::fs::write(dir.join("step-20000.safetensors"), b"").unwrap();
        assert_eq!(
            latest(&d.0).unwrap(),
            Some(dir.join("step-20000.safetensors"))
        );
    }

    #[test]
    fn keep_prunes_old_checkpoints_and_stale_temps() {
        let d = TempDir::new("keep");
        let c = sample();
        let dir = d.0.join("checkpoints");
        std::fs::create_dir(&dir).unwrap();
        let stale = dir.join(".step-0000000007.safetensors.tmp-4242-0");
        std::fs::write(&stale, b"half").unwrap();
        for step in [1u64, 2, 3, 4, 5] {
            c.save(&d.0, step * 100, 2).unwrap();
        }
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            ["step-0000000400.safetensors", "step-0000000500.safetensors"]
        );
        // keep = 1 with a higher-numbered file present: the file just written survives.
        let p = c.save(&d.0, 450, 1).unwrap();
        assert!(p.exists());
        assert!(dir.join("step-0000000500.safetensors").exists());
        assert!(!dir.join("step-0000000400.safetensors").exists());
        assert!(matches!(c.save(&d.0, 600, 0), Err(Error::Checkpoint(_))));
    }

    #[test]
    fn truncated_file_is_corrupt() {
        let d = TempDir::new("trunc");
        let p = sample().save(&d.0, 1, 1).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        for cut in [0, 4, 8, 20, bytes.len() / 2, bytes.len() - 1] {
            std::fs::write(&p, &bytes[..cut]).unwrap();
            assert_corrupt(Checkpoint::load(&p), &format!("cut at {cut}"));
        }
        let mut longer = bytes.clone();
        longer.push(0);
        std::fs::write(&p, &longer).unwrap();
        assert_corrupt(Checkpoint::load(&p), "one byte too many");
    }

    #[test]
    fn a_flipped_byte_anywhere_is_detected() {
        let d = TempDir::new("flip");
        let p = sample().save(&d.0, 1, 1).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
        // One byte in the data of each tensor, and the last byte of the file.
        let data = 8 + n;
        let mut spots = vec![data, data + 3, bytes.len() - 1];
        // A digit of a checksum, a letter of a tensor name, a letter of a metadata value.
        spots.push(8 + header.find("crc32:").unwrap() + 7);
        spots.push(8 + header.find("replay.obs").unwrap() + 2);
        spots.push(8 + header.find("cheetah-run").unwrap() + 1);
        for at in spots {
            let mut b = bytes.clone();
            b[at] ^= 0x01;
            std::fs::write(&p, &b).unwrap();
            assert_corrupt(Checkpoint::load(&p), &format!("flip at {at}"));
        }
        // Every single byte of the data section.
        for at in data..bytes.len() {
            let mut b = bytes.clone();
            b[at] ^= 0x80;
            std::fs::write(&p, &b).unwrap();
            assert!(Checkpoint::load(&p).is_err(), "flip at {at} went unnoticed");
        }
        std::fs::write(&p, &bytes).unwrap();
        assert_eq!(Checkpoint::load(&p).unwrap(), sample());
    }

    #[test]
    fn missing_file_is_an_error_naming_it() {
        let d = TempDir::new("missing");
        let p = d.0.join("checkpoints/step-0000000001.safetensors");
        match Checkpoint::load(&p) {
            Err(Error::Checkpoint(m)) => assert!(m.contains("step-0000000001"), "{m}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn save_into_a_missing_or_unwritable_dir_is_an_error() {
        let d = TempDir::new("nodir");
        let c = sample();
        assert!(matches!(
            c.save(&d.0.join("absent"), 1, 1),
            Err(Error::Checkpoint(_))
        ));
        let file = d.0.join("a-file");
        std::fs::write(&file, b"x").unwrap();
        assert!(matches!(c.save(&file, 1, 1), Err(Error::Checkpoint(_))));
        // `checkpoints` exists but is a file.
        let run = d.0.join("run");
        std::fs::create_dir(&run).unwrap();
        std::fs::write(run.join("checkpoints"), b"x").unwrap();
        assert!(matches!(c.save(&run, 1, 1), Err(Error::Checkpoint(_))));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let ro = d.0.join("ro");
            std::fs::create_dir_all(ro.join("checkpoints")).unwrap();
            std::fs::set_permissions(
                ro.join("checkpoints"),
                std::fs::Permissions::from_mode(0o555),
            )
            .unwrap();
            // Root ignores permissions: only check where a write really fails.
            let probe = ro.join("checkpoints/probe");
            if std::fs::write(&probe, b"x").is_err() {
                assert!(matches!(c.save(&ro, 1, 1), Err(Error::Checkpoint(_))));
                let names: Vec<_> = std::fs::read_dir(ro.join("checkpoints")).unwrap().collect();
                assert!(names.is_empty());
            }
            std::fs::set_permissions(
                ro.join("checkpoints"),
                std::fs::Permissions::from_mode(0o755),
            )
            .unwrap();
        }
    }

    #[test]
    fn write_atomic_replaces_and_leaves_no_temp() {
        let d = TempDir::new("atomic");
        let p = d.0.join("x.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let failed = write_atomic_with(&p, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("boom"))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(&d.0).unwrap().count(), 1);
    }

    #[test]
    fn metrics_log_appends_and_open_at_truncates() {
        let d = TempDir::new("metrics");
        let mut log = MetricsLog::open(&d.0).unwrap();
        assert!(log.is_empty());
        log.write(&json!({"kind": "train", "env_step": 1000, "loss": 0.5}))
            .unwrap();
        let at = log.len();
        log.write(
            &json!({"kind": "eval", "env_step": 2000, "mean_return": f64::NAN,
            "returns": [1.0, f64::INFINITY, 3.5]}),
        )
        .unwrap();
        let text = std::fs::read_to_string(d.0.join("metrics.jsonl")).unwrap();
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
        let log = MetricsLog::open(&d.0).unwrap();
        assert_eq!(log.len(), text.len() as u64);
        drop(log);
        // Resume from the checkpoint taken after the first line.
        let mut log = MetricsLog::open_at(&d.0, at).unwrap();
        assert_eq!(log.len(), at);
        log.write(&json!({"kind": "train", "env_step": 1500}))
            .unwrap();
        let text = std::fs::read_to_string(d.0.join("metrics.jsonl")).unwrap();
        assert_eq!(
            text,
            format!("{}\n{}\n", lines[0], r#"{"kind":"train","env_step":1500}"#)
        );
        assert_eq!(log.len(), text.len() as u64);
        drop(log);
        match MetricsLog::open_at(&d.0, text.len() as u64 + 1) {
            Err(Error::Checkpoint(m)) => assert!(m.contains("shorter"), "{m}"),
            other => panic!("{other:?}"),
        }
        // The failed open_at left the file alone.
        assert_eq!(
            std::fs::read_to_string(d.0.join("metrics.jsonl")).unwrap(),
            text
        );
        assert!(matches!(
            MetricsLog::open(&d.0.join("absent")),
            Err(Error::Train(_))
        ));
    }
}
