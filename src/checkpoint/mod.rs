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
//! Writes go through [`crate::atomic`]; the metrics log is [`crate::metrics`].
use crate::atomic::write_atomic_with;

type Meta = BTreeMap<String, String>;
use crate::{Error, Result};
use safetensors::tensor::{Metadata, TensorInfo};
use safetensors::Dtype;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{self, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::str::FromStr;

#[cfg(not(target_endian = "little"))]
compile_error!("checkpoint files are little-endian and are written straight from memory");

/// The value of the `__format` metadata key.
pub const FORMAT: &str = "pcr-gpu-checkpoint-1";
/// The folder of a run directory that holds the checkpoints.
pub const CHECKPOINTS_DIR: &str = "checkpoints";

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

/// One typed getter per dtype: the tensor `name`, or an error naming it and both dtypes.
macro_rules! tensor_getters {
    ($($f:ident $v:ident $d:literal),+) => {$(
        pub fn $f(&self, name: &str) -> Result<&[$f]> {
            match self.get(name, $d)? {
                Tensor::$v(v) => Ok(v),
                t => Err(Self::wrong(name, $d, t)),
            }
        }
    )+};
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

    tensor_getters!(f32 F32 "F32", u32 U32 "U32", u8 U8 "U8", u64 U64 "U64");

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
        let path = self.save_as(run_dir, &file_name(env_step))?;
        prune(&run_dir.join(CHECKPOINTS_DIR), &path, keep)?;
        Ok(path)
    }

    /// Writes `run_dir/checkpoints/name` atomically, as [`Checkpoint::save`] does, without
    /// pruning: a replay frame segment. Returns the path.
    pub fn save_as(&self, run_dir: &Path, name: &str) -> Result<PathBuf> {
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
        let path = dir.join(name);
        let header = self.header()?;
        let fault = injected_fault(name);
        write_atomic_with(&path, |w| {
            w.write_all(&header)?;
            if let Some(e) = fault {
                return Err(e);
            }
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
        Ok(path)
    }

    /// Whether it holds a tensor called `name`.
    pub fn has(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// Reads and verifies a checkpoint written by [`Checkpoint::save`].
    pub fn load(path: &Path) -> Result<Checkpoint> {
        let corrupt = |why: String| corrupt(path, why);
        let (mut r, metadata) = open_header(path)?;
        let (meta, mut sums) = split_meta(path, &metadata)?;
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

/// `crc32:<hex>` over the caller's metadata: each key and value preceded by its u64 LE length.
/// A checkpoint file opened past its verified-length header: the reader at the first tensor, and
/// the header.
fn open_header(path: &Path) -> Result<(BufReader<File>, Metadata)> {
    let corrupt = |why: String| corrupt(path, why);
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
    Ok((r, metadata))
}

/// The caller's metadata of a checkpoint file, its checksum verified, without reading the
/// tensors (pruning reads which frame segments each kept checkpoint lists).
pub(crate) fn read_meta(path: &Path) -> Result<Meta> {
    let (_, metadata) = open_header(path)?;
    Ok(split_meta(path, &metadata)?.0)
}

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

/// Tests only: `PCR_FAULT_CHECKPOINT_AT=ENV_STEP` makes the write of that step's checkpoint fail
/// half-way as a full disk would (ENOSPC), so a test can show a failed write loses nothing
/// (docs/design.md#environment-variables).
fn injected_fault(name: &str) -> Option<io::Error> {
    let step: u64 = std::env::var("PCR_FAULT_CHECKPOINT_AT")
        .ok()?
        .parse()
        .ok()?;
    const ENOSPC: i32 = 28;
    (name == file_name(step)).then(|| io::Error::from_raw_os_error(ENOSPC))
}

/// A corrupt checkpoint's error: what is wrong, and the fix.
fn corrupt(path: &Path, why: String) -> Error {
    Error::CorruptCheckpoint(format!(
        "{}: corrupt checkpoint ({why}); delete it to resume from the one before",
        path.display()
    ))
}

/// The caller's metadata and the tensors' checksums, from a header whose format key and metadata
/// checksum are verified.
fn split_meta(path: &Path, metadata: &Metadata) -> Result<(Meta, Meta)> {
    let corrupt = |why: String| corrupt(path, why);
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
    Ok((meta, sums))
}

mod dir;
use dir::prune;
pub use dir::{file_name, latest, newest_first, parse_segments, segment_name, SEGMENTS_META};

#[cfg(test)]
mod tests;
