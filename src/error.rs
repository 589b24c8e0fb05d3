//! Library errors: each names what went wrong and, where there is one, the fix.
use thiserror::Error;

#[derive(Debug, Error)]
pub enum Error {
    #[error("no GPU adapter{wanted}: {available}. Install a Vulkan driver (scripts/setup installs lavapipe), or pass --backend cpu")]
    NoAdapter { wanted: String, available: String },
    #[error("could not open a device on adapter '{adapter}': {reason}")]
    Device { adapter: String, reason: String },
    #[error("{op}: shape mismatch: {msg}")]
    Shape { op: &'static str, msg: String },
    #[error("{op}: {what} = {need} exceeds the adapter's limit of {limit}")]
    Limit {
        op: &'static str,
        what: &'static str,
        need: u64,
        limit: u64,
    },
    #[error("shader {name}: {msg}")]
    Shader { name: String, msg: String },
    #[error("{0}: run scripts/setup")]
    Setup(String),
    #[error("GPU error: {0}")]
    Gpu(String),
    /// A bad task name, action, episode file or argument of the DeepMind Control environments.
    #[error("{0}")]
    Env(String),
    /// Offscreen rendering failed (no EGL, no GL context).
    #[error("{0} (offscreen rendering needs EGL: run scripts/setup, which installs Mesa EGL)")]
    Render(String),
    /// MuJoCo raised a warning that dm_control treats as a physics error (e.g. bad qacc).
    #[error("physics error: {0}")]
    Physics(String),
    /// A bad configuration key or value (TOML file, `--set`, preset): names the key.
    #[error("{0}")]
    Config(String),
    /// A missing or mismatched checkpoint or run directory.
    #[error("{0}")]
    Checkpoint(String),
    /// A checkpoint file whose bytes do not check out (truncated, a flipped bit, a bad header):
    /// `--resume` passes over it to the newest good one.
    #[error("{0}")]
    CorruptCheckpoint(String),
    /// Training stopped: a non-finite loss, an I/O failure in the run directory.
    #[error("{0}")]
    Train(String),
    /// `pcr-gpu report` / `pcr-gpu sweep`: no runs found, a bad grid, an unwritable output.
    #[error("{0}")]
    Report(String),
}

pub type Result<T> = std::result::Result<T, Error>;

/// Shape check helper: `ensure(op, cond, || format!(..))`.
pub fn ensure(op: &'static str, cond: bool, msg: impl FnOnce() -> String) -> Result<()> {
    if cond {
        Ok(())
    } else {
        Err(Error::Shape { op, msg: msg() })
    }
}
