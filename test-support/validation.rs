//! `PCR_VALIDATION_LOG=FILE`: wgpu's Vulkan back end reports each message of the Khronos validation
//! layer through the `log` crate; this logger appends them to FILE, one block each, so a test run
//! under the layer (scripts/test; WGPU_VALIDATION=1 in a debug build) can be checked for them.
//! Warnings and errors are written as `MESSAGE ...`; the layer's own start-up notice (an INFO
//! message) as `ACTIVE ...`, the proof that the layer was loaded at all.
#![allow(dead_code)]
use std::io::Write;

struct FileLog(std::path::PathBuf);

impl log::Log for FileLog {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.target().starts_with("wgpu_hal::vulkan") && m.level() <= log::Level::Debug
    }

    fn log(&self, r: &log::Record) {
        if !self.enabled(r.metadata()) {
            return;
        }
        let text = r.args().to_string();
        let kind = if r.level() <= log::Level::Warn {
            "MESSAGE"
        } else if text.contains("Validation Layer Active") {
            "ACTIVE"
        } else {
            return;
        };
        let line = format!("{kind} {} {}\n", r.level(), text.replace('\n', " "));
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.0)
        {
            let _ = f.write_all(line.as_bytes());
        }
    }

    fn flush(&self) {}
}

/// Installs the logger when `PCR_VALIDATION_LOG` is set; call before the first device.
pub fn install_if_asked() {
    if let Some(path) = std::env::var_os("PCR_VALIDATION_LOG") {
        if log::set_boxed_logger(Box::new(FileLog(path.into()))).is_ok() {
            // Debug, so wgpu also asks the layer for its INFO messages (the start-up notice).
            log::set_max_level(log::LevelFilter::Debug);
        }
    }
}
