//! Scratch paths for tests, one folder per test process under the system's temp dir, so parallel
//! tests and concurrent test binaries never meet. Included by path (`#[path]`) into every test
//! crate and the library's unit tests: it uses only std.
#![allow(dead_code)]
use std::path::PathBuf;

/// `TMP/pcr-tests-PID/name`, absent: for a path a command must create itself (a run directory
/// that must not exist yet, an output file). The parent folder exists.
pub fn tmp_path(name: &str) -> PathBuf {
    let root = std::env::temp_dir().join(format!("pcr-tests-{}", std::process::id()));
    std::fs::create_dir_all(&root).expect("creating the tests' temp folder");
    let p = root.join(name);
    if p.is_dir() {
        std::fs::remove_dir_all(&p).expect("clearing a test's temp folder");
    } else if p.exists() {
        std::fs::remove_file(&p).expect("clearing a test's temp file");
    }
    p
}

/// [`tmp_path`], created as an empty folder.
pub fn tmp_dir(name: &str) -> PathBuf {
    let p = tmp_path(name);
    std::fs::create_dir_all(&p).expect("creating a test's temp folder");
    p
}
