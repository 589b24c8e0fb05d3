//! The host facts of a fingerprint: CPUID, the vector extensions, sysfs's caches, the OS, the C
//! library and MuJoCo.
use serde::{Deserialize, Serialize};

/// One data or unified cache level of CPU 0 (Linux's sysfs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cache {
    pub level: u32,
    pub kind: String,
    pub bytes: u64,
    pub ways: u32,
    pub line: u32,
}

/// What the machine is, as far as a run's bits go.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Host {
    pub arch: String,
    pub cpu_vendor: String,
    pub cpu_brand: String,
    /// CPUID's display family, model and stepping (x86).
    pub cpu_family: Option<u32>,
    pub cpu_model: Option<u32>,
    pub cpu_stepping: Option<u32>,
    /// The vector extensions the kernels or the libraries below them may pick at run time.
    pub isa: Vec<String>,
    pub caches: Vec<Cache>,
    /// The `gemm` crate's f32 kernel on this CPU; its k-blocking also reads the L1 cache.
    pub gemm_kernel: String,
    pub threads: usize,
    pub os: String,
    pub libc: String,
    pub mujoco: String,
    pub pcr_gpu: String,
}

impl Host {
    /// This machine.
    pub fn detect() -> Host {
        let (cpu_vendor, cpu_brand, family, model, stepping) = cpuid();
        Host {
            arch: std::env::consts::ARCH.to_string(),
            cpu_vendor,
            cpu_brand,
            cpu_family: family,
            cpu_model: model,
            cpu_stepping: stepping,
            isa: isa(),
            caches: caches(),
            gemm_kernel: gemm_kernel().to_string(),
            threads: rayon::current_num_threads(),
            os: os_name(),
            libc: libc_version(),
            mujoco: crate::env::mujoco_version(),
            pcr_gpu: env!("CARGO_PKG_VERSION").to_string(),
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn cpuid() -> (String, String, Option<u32>, Option<u32>, Option<u32>) {
    use std::arch::x86_64::__cpuid;
    let regs = |r: std::arch::x86_64::CpuidResult, order: [u32; 4]| -> Vec<u8> {
        let all = [r.eax, r.ebx, r.ecx, r.edx];
        order
            .iter()
            .flat_map(|&i| all[i as usize].to_le_bytes())
            .collect()
    };
    let v = __cpuid(0);
    let vendor = regs(v, [1, 3, 2, 0])[..12].to_vec();
    let text = |b: Vec<u8>| {
        String::from_utf8_lossy(&b)
            .trim_matches(char::from(0))
            .trim()
            .to_string()
    };
    let brand = if __cpuid(0x8000_0000).eax >= 0x8000_0004 {
        text(
            (0x8000_0002..=0x8000_0004)
                .flat_map(|leaf| regs(__cpuid(leaf), [0, 1, 2, 3]))
                .collect(),
        )
    } else {
        String::new()
    };
    let eax = __cpuid(1).eax;
    let base = (eax >> 8) & 0xf;
    let family = if base == 0xf {
        base + ((eax >> 20) & 0xff)
    } else {
        base
    };
    let mut model = (eax >> 4) & 0xf;
    if base == 0x6 || base == 0xf {
        model |= ((eax >> 16) & 0xf) << 4;
    }
    (
        text(vendor),
        brand,
        Some(family),
        Some(model),
        Some(eax & 0xf),
    )
}

#[cfg(not(target_arch = "x86_64"))]
fn cpuid() -> (String, String, Option<u32>, Option<u32>, Option<u32>) {
    (String::new(), String::new(), None, None, None)
}

#[cfg(target_arch = "x86_64")]
fn isa() -> Vec<String> {
    let mut v = Vec::new();
    macro_rules! probe {
        ($($f:tt),*) => {$(
            if is_x86_feature_detected!($f) {
                v.push($f.to_string());
            }
        )*};
    }
    probe!("sse4.2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512dq", "avx512vl");
    v
}

#[cfg(target_arch = "aarch64")]
fn isa() -> Vec<String> {
    let mut v = vec!["neon".to_string()];
    if std::arch::is_aarch64_feature_detected!("sve") {
        v.push("sve".to_string());
    }
    v
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn isa() -> Vec<String> {
    Vec::new()
}

/// The kernel the `gemm` crate (built with its x86-v4 feature) dispatches f32 products to.
fn gemm_kernel() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") {
            return "avx512f";
        }
        if is_x86_feature_detected!("fma") && is_x86_feature_detected!("avx2") {
            return "fma";
        }
        "scalar"
    }
    #[cfg(target_arch = "aarch64")]
    {
        "neon"
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        "scalar"
    }
}

/// CPU 0's data and unified caches from sysfs (empty where there is none, as off Linux).
fn caches() -> Vec<Cache> {
    let dir = std::path::Path::new("/sys/devices/system/cpu/cpu0/cache");
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let read = |p: &std::path::Path, name: &str| {
        std::fs::read_to_string(p.join(name))
            .map(|s| s.trim().to_string())
            .unwrap_or_default()
    };
    let mut v: Vec<Cache> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("index"))
        })
        .filter_map(|p| {
            let kind = read(&p, "type");
            if kind == "Instruction" {
                return None;
            }
            let size = read(&p, "size");
            let (num, mult) = match size.chars().last() {
                Some('K') => (&size[..size.len() - 1], 1 << 10),
                Some('M') => (&size[..size.len() - 1], 1 << 20),
                Some('G') => (&size[..size.len() - 1], 1 << 30),
                _ => (size.as_str(), 1),
            };
            Some(Cache {
                level: read(&p, "level").parse().ok()?,
                kind,
                bytes: num.parse::<u64>().ok()? * mult,
                ways: read(&p, "ways_of_associativity").parse().unwrap_or(0),
                line: read(&p, "coherency_line_size").parse().unwrap_or(0),
            })
        })
        .collect();
    v.sort_by_key(|c| c.level);
    v
}

fn os_name() -> String {
    std::fs::read_to_string("/etc/os-release")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("PRETTY_NAME="))
                .map(|v| v.trim_matches('"').to_string())
        })
        .unwrap_or_else(|| std::env::consts::OS.to_string())
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn libc_version() -> String {
    // SAFETY: returns a pointer to a static NUL-terminated string.
    let v = unsafe { std::ffi::CStr::from_ptr(libc::gnu_get_libc_version()) };
    format!("glibc {}", v.to_string_lossy())
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn libc_version() -> String {
    format!("{} {}", std::env::consts::OS, "system libm")
}
