//! DeepMind Control tasks on MuJoCo. This part locates what `scripts/setup` installed; the tasks
//! themselves follow ../shared/DMC_TASKS.md.
use crate::{Error, Result};
use std::path::PathBuf;

/// Where `scripts/setup` unpacked MuJoCo and the suite XMLs: `PCR_ASSETS_DIR` at run time, else the
/// repository's `.deps/` as recorded at build time (.cargo/config.toml).
pub fn assets_dir() -> PathBuf {
    std::env::var_os("PCR_ASSETS_DIR")
        .map(PathBuf::from)
        .or_else(|| option_env!("PCR_ASSETS_DIR").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(".deps"))
}

/// The dm_control 1.0.50 suite folder (`*.xml`, `common/*.xml`).
pub fn suite_dir() -> Result<PathBuf> {
    suite_dir_in(&assets_dir())
}

fn suite_dir_in(assets: &std::path::Path) -> Result<PathBuf> {
    let dir = assets.join("dm_control").join("suite");
    if dir.join(".complete").is_file() {
        Ok(dir)
    } else {
        Err(Error::Setup(format!(
            "the dm_control suite XMLs are missing from {}",
            dir.display()
        )))
    }
}

/// The XML of one domain, e.g. `cartpole`.
pub fn domain_xml(domain: &str) -> Result<PathBuf> {
    let p = suite_dir()?.join(format!("{domain}.xml"));
    if p.is_file() {
        Ok(p)
    } else {
        Err(Error::Setup(format!("{} is missing", p.display())))
    }
}

/// The MuJoCo version the binary is running against, e.g. "3.17.0".
pub fn mujoco_version() -> String {
    // SAFETY: returns a pointer to a static NUL-terminated string.
    unsafe { std::ffi::CStr::from_ptr(mujoco_rs::mujoco_c::mj_versionString()) }
        .to_string_lossy()
        .into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mujoco_rs::prelude::*;

    #[test]
    fn setup_provides_mujoco_3_17_and_every_paper_domain() {
        assert_eq!(mujoco_version(), "3.17.0");
        for d in [
            "cartpole",
            "reacher",
            "cheetah",
            "walker",
            "ball_in_cup",
            "finger",
        ] {
            let m = MjModel::from_xml(domain_xml(d).unwrap()).unwrap();
            let mut data = m.make_data();
            for _ in 0..10 {
                data.step();
            }
            assert!(m.ffi().nq > 0, "{d}");
        }
    }

    #[test]
    fn missing_assets_name_the_setup_script() {
        let empty = std::env::temp_dir().join(format!("pcr-no-assets-{}", std::process::id()));
        std::fs::create_dir_all(&empty).unwrap();
        let e = suite_dir_in(&empty).unwrap_err().to_string();
        assert!(e.contains("scripts/setup") && e.contains("missing"), "{e}");
        std::fs::remove_dir_all(&empty).unwrap();
    }
}
