//! Adapters: listing and choosing one, the limits a run requests of it (`PCR_LIMITS`), what the
//! kernels are tuned for (`PCR_TUNING`), and the report `pcr-gpu devices` prints.
use super::registry::{self, Reflected};
use crate::{Error, Result};

/// What the kernel choices and work splits are tuned for: a software adapter's few cores
/// (lavapipe), or a GPU's thousands of lanes. Chosen from the adapter; `PCR_TUNING=gpu|software`
/// or [`GpuBackend::set_tuning`] overrides, so lavapipe can run the exact path a GPU takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tuning {
    Software,
    Gpu,
}

impl std::str::FromStr for Tuning {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "gpu" => Ok(Tuning::Gpu),
            "software" => Ok(Tuning::Software),
            _ => Err(Error::Config(format!(
                "PCR_TUNING={s}: expected gpu or software (or unset it)"
            ))),
        }
    }
}

/// Which kernels a GPU-tuned backend runs where both exist: `direct` (direct convolutions, one
/// thread per output element reading its window from storage, and `matmul_tiled`; tuned on
/// lavapipe, kept so a GPU can compare) or `gemm` (the convolutions as implicit GEMMs staged through
/// workgroup memory, and `matmul_gemm` / `matmul_gemv`; docs/kernels.md). `PCR_KERNELS=direct|gemm`;
/// gemm by default. Under [`Tuning::Software`] the direct kernels always run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelSet {
    Direct,
    Gemm,
}

impl KernelSet {
    pub fn name(self) -> &'static str {
        match self {
            KernelSet::Direct => "direct",
            KernelSet::Gemm => "gemm",
        }
    }
}

impl std::str::FromStr for KernelSet {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "direct" => Ok(KernelSet::Direct),
            "gemm" => Ok(KernelSet::Gemm),
            // The names before 2026-12: refused, so an old script cannot silently run the default.
            "v1" | "v2" => Err(Error::Config(format!(
                "PCR_KERNELS={s}: renamed; use direct (was v1) or gemm (was v2)"
            ))),
            _ => Err(Error::Config(format!(
                "PCR_KERNELS={s}: expected direct or gemm (or unset it)"
            ))),
        }
    }
}

/// Which limits the device is requested with: the adapter's own (buffer sizes as large as it
/// allows), or exactly WebGPU's defaults (`wgpu::Limits::default()`: 128 MiB bindings, 256 MiB
/// buffers), which any WebGPU implementation (Metal, DX12, Vulkan, browsers) offers.
/// `PCR_LIMITS=adapter|webgpu` chooses; adapter by default.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LimitsMode {
    Adapter,
    WebGpu,
}

impl LimitsMode {
    pub fn from_env() -> Result<Self> {
        match std::env::var("PCR_LIMITS") {
            Err(_) => Ok(LimitsMode::Adapter),
            Ok(v) => match v.as_str() {
                "adapter" => Ok(LimitsMode::Adapter),
                "webgpu" => Ok(LimitsMode::WebGpu),
                _ => Err(Error::Config(format!(
                    "PCR_LIMITS={v}: expected adapter or webgpu (or unset it)"
                ))),
            },
        }
    }
}

/// One adapter as `pcr-gpu devices` shows it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub driver_info: String,
}

/// Gives this process a private, empty `XDG_RUNTIME_DIR` (`TMP/pcr-gpu-xdg-UID`, mode 0700) when
/// the environment has none that is a directory. Without one, Mesa's Wayland WSI prints
/// "error: XDG_RUNTIME_DIR is invalid or not set in the environment." on every Vulkan start, though
/// nothing is wrong for a compute-only program. Call it first in `main`, before any thread starts
/// (it sets an environment variable). Linux only; elsewhere it does nothing.
pub fn private_runtime_dir() {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
        let set = std::env::var_os("XDG_RUNTIME_DIR").map(std::path::PathBuf::from);
        if set.is_some_and(|d| d.is_dir()) {
            return;
        }
        let Ok(me) = std::fs::metadata("/proc/self").map(|m| m.uid()) else {
            return;
        };
        let dir = std::env::temp_dir().join(format!("pcr-gpu-xdg-{me}"));
        let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
        // Only a folder of our own that no one else can enter: never one planted by another user.
        let ours = std::fs::symlink_metadata(&dir)
            .is_ok_and(|m| m.is_dir() && m.uid() == me && m.permissions().mode() & 0o077 == 0);
        if ours {
            std::env::set_var("XDG_RUNTIME_DIR", &dir);
        }
    }
}

/// An instance of `backends`, with wgpu's validation flags for the build (on in debug builds:
/// the Khronos layer is loaded where it is installed) as `WGPU_VALIDATION=0|1` and `WGPU_DEBUG`
/// override them.
fn instance(backends: wgpu::Backends) -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends,
        flags: wgpu::InstanceFlags::default().with_env(),
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    })
}

/// The wgpu backends this build has (Vulkan and GL on Linux; Metal on macOS; DX12, Vulkan and GL
/// on Windows), by name.
pub fn compiled_backends() -> Vec<&'static str> {
    backend_names(wgpu::Instance::enabled_backend_features())
}

/// The names of the backends in `b`, in wgpu's order.
pub fn backend_names(b: wgpu::Backends) -> Vec<&'static str> {
    [
        (wgpu::Backends::VULKAN, "vulkan"),
        (wgpu::Backends::METAL, "metal"),
        (wgpu::Backends::DX12, "dx12"),
        (wgpu::Backends::GL, "gl"),
        (wgpu::Backends::BROWSER_WEBGPU, "webgpu"),
    ]
    .into_iter()
    .filter(|(f, _)| b.contains(*f))
    .map(|(_, n)| n)
    .collect()
}

/// The backends searched for adapters: `WGPU_BACKEND` (e.g. `gl`, `vulkan,gl`) where set, else
/// Vulkan, Metal and DX12 first and GL only where those find none ([`adapters`]).
fn searched_backends() -> (wgpu::Backends, bool) {
    match wgpu::Backends::from_env() {
        Some(b) => (b, true),
        None => (wgpu::Backends::PRIMARY, false),
    }
}

/// Every adapter of `backends`, unsorted.
fn enumerate(backends: wgpu::Backends) -> Vec<wgpu::Adapter> {
    pollster::block_on(instance(backends).enumerate_adapters(backends))
}

/// One limit: what the adapter offers and what pcr-gpu requests of it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LimitUse {
    pub name: &'static str,
    pub adapter: u64,
    pub requested: u64,
}

/// Everything `pcr-gpu devices` prints about an adapter.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterReport {
    #[serde(flatten)]
    pub summary: AdapterSummary,
    pub limits: Vec<LimitUse>,
    /// Whose limits are requested (`PCR_LIMITS`).
    pub limits_mode: LimitsMode,
    /// Features pcr-gpu uses when present, and whether this adapter has them.
    pub features: Vec<(&'static str, bool)>,
    /// Why the kernels cannot run here, if they cannot.
    pub unusable: Option<String>,
}

pub fn summary(a: &wgpu::Adapter) -> AdapterSummary {
    let i = a.get_info();
    AdapterSummary {
        name: i.name,
        backend: format!("{:?}", i.backend),
        device_type: format!("{:?}", i.device_type),
        driver: i.driver,
        driver_info: i.driver_info,
    }
}

/// The adapter with the limits the kernels would request of it.
pub fn report(a: &wgpu::Adapter) -> Result<AdapterReport> {
    let shaders = registry::reflect_all()?;
    let have = a.limits();
    let mode = LimitsMode::from_env()?;
    let (need, unusable) = match required_limits(a, &shaders, mode) {
        Ok(l) => (l, None),
        Err(e) => (wgpu::Limits::default(), Some(e.to_string())),
    };
    let l = |name, h: u64, r: u64| LimitUse {
        name,
        adapter: h,
        requested: r,
    };
    let limits = vec![
        l(
            "max_storage_buffers_per_shader_stage",
            have.max_storage_buffers_per_shader_stage as u64,
            need.max_storage_buffers_per_shader_stage as u64,
        ),
        l(
            "max_compute_invocations_per_workgroup",
            have.max_compute_invocations_per_workgroup as u64,
            need.max_compute_invocations_per_workgroup as u64,
        ),
        l(
            "max_compute_workgroup_storage_size",
            have.max_compute_workgroup_storage_size as u64,
            need.max_compute_workgroup_storage_size as u64,
        ),
        l(
            "max_compute_workgroups_per_dimension",
            have.max_compute_workgroups_per_dimension as u64,
            need.max_compute_workgroups_per_dimension as u64,
        ),
        l(
            "max_storage_buffer_binding_size",
            have.max_storage_buffer_binding_size,
            need.max_storage_buffer_binding_size,
        ),
        l(
            "max_buffer_size",
            have.max_buffer_size,
            need.max_buffer_size,
        ),
    ];
    let f = a.features();
    Ok(AdapterReport {
        summary: summary(a),
        limits,
        limits_mode: mode,
        features: vec![(
            "TIMESTAMP_QUERY",
            f.contains(wgpu::Features::TIMESTAMP_QUERY),
        )],
        unusable,
    })
}

fn type_rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

/// Every adapter, in the order they are preferred: discrete, integrated, virtual, CPU. Without
/// `WGPU_BACKEND`, GL's adapters only where Vulkan, Metal and DX12 have none, so a machine
/// with a native API never runs through GL unasked; with `all`, every compiled backend's, the
/// native APIs' first within a device type.
pub fn adapters() -> Vec<wgpu::Adapter> {
    let (backends, asked) = searched_backends();
    let mut v = enumerate(backends);
    if v.is_empty() && !asked {
        v = enumerate(wgpu::Backends::GL);
    }
    v.sort_by_key(|a| {
        let i = a.get_info();
        (type_rank(i.device_type), i.backend == wgpu::Backend::Gl)
    });
    v
}

/// Which backends [`adapters`] searches, in words: `vulkan, then gl where it finds none`, or
/// `WGPU_BACKEND`'s, those this build lacks marked.
pub fn searched_backends_text() -> String {
    let have = wgpu::Instance::enabled_backend_features();
    let (b, asked) = searched_backends();
    if !asked {
        let native = backend_names(b & have).join(", ");
        return format!("{native}, then gl where none is found");
    }
    let mut names: Vec<String> = backend_names(b & have)
        .into_iter()
        .map(str::to_string)
        .collect();
    names.extend(
        backend_names(b - have)
            .into_iter()
            .map(|n| format!("{n} (not in this build)")),
    );
    format!("{} (WGPU_BACKEND)", names.join(", "))
}

/// The preferred adapter, or the first whose name contains `wanted` (case-insensitive). `None` falls
/// back to `PCR_ADAPTER`.
pub fn choose_adapter(wanted: Option<&str>) -> Result<wgpu::Adapter> {
    let env = std::env::var("PCR_ADAPTER").ok().filter(|s| !s.is_empty());
    let wanted = wanted.map(str::to_string).or(env);
    let all = adapters();
    let names: Vec<String> = all
        .iter()
        .map(|a| {
            let i = a.get_info();
            format!("{} ({:?}, {:?})", i.name, i.backend, i.device_type)
        })
        .collect();
    let available = if names.is_empty() {
        format!("none found (searched: {})", searched_backends_text())
    } else {
        format!("available: {}", names.join("; "))
    };
    let pick = match &wanted {
        Some(w) => {
            let w = w.to_lowercase();
            all.into_iter()
                .find(|a| a.get_info().name.to_lowercase().contains(&w))
        }
        None => all.into_iter().next(),
    };
    pick.ok_or(Error::NoAdapter {
        wanted: wanted
            .map(|w| format!(" matching '{w}'"))
            .unwrap_or_default(),
        available,
    })
}

/// The limits the kernels need: the defaults raised to what the shaders declare, and buffer sizes as
/// large as the adapter allows (the replay's frame chunks are the big allocations). Under
/// `LimitsMode::WebGpu`, exactly the defaults, which the shaders must then fit.
pub fn required_limits(
    adapter: &wgpu::Adapter,
    shaders: &[Reflected],
    mode: LimitsMode,
) -> Result<wgpu::Limits> {
    // A GL context below 4.3 (GLES below 3.1) has no compute shaders: nothing here could run.
    let flags = adapter.get_downlevel_capabilities().flags;
    if !flags.contains(wgpu::DownlevelFlags::COMPUTE_SHADERS) {
        return Err(Error::Device {
            adapter: adapter.get_info().name,
            reason: "no compute shaders (GL needs 4.3 or GLES 3.1); choose another adapter \
                     (--adapter NAME, WGPU_BACKEND=vulkan) or --backend cpu"
                .into(),
        });
    }
    let have = match mode {
        LimitsMode::Adapter => adapter.limits(),
        LimitsMode::WebGpu => wgpu::Limits::default(),
    };
    let mut need = wgpu::Limits::default();
    let storage = shaders
        .iter()
        .map(|r| {
            r.slots
                .iter()
                .filter(|s| **s != registry::Slot::Uniform)
                .count() as u32
        })
        .max()
        .unwrap_or(0);
    let inv = shaders.iter().map(|r| r.max_invocations).max().unwrap_or(0);
    let wg_bytes = shaders.iter().map(|r| r.workgroup_bytes).max().unwrap_or(0);
    let dims: Vec<u32> = (0..3)
        .map(|d| shaders.iter().map(|r| r.max_wg_dim[d]).max().unwrap_or(0))
        .collect();
    let checks: [(&'static str, u64, u64); 6] = [
        (
            "storage buffers per shader stage",
            storage as u64,
            have.max_storage_buffers_per_shader_stage as u64,
        ),
        (
            "invocations per workgroup",
            inv as u64,
            have.max_compute_invocations_per_workgroup as u64,
        ),
        (
            "workgroup storage bytes",
            wg_bytes as u64,
            have.max_compute_workgroup_storage_size as u64,
        ),
        (
            "workgroup size x",
            dims[0] as u64,
            have.max_compute_workgroup_size_x as u64,
        ),
        (
            "workgroup size y",
            dims[1] as u64,
            have.max_compute_workgroup_size_y as u64,
        ),
        (
            "workgroup size z",
            dims[2] as u64,
            have.max_compute_workgroup_size_z as u64,
        ),
    ];
    for (what, n, limit) in checks {
        if n > limit {
            return Err(Error::Limit {
                op: "device",
                what,
                need: n,
                limit,
            });
        }
    }
    need.max_storage_buffers_per_shader_stage =
        need.max_storage_buffers_per_shader_stage.max(storage);
    need.max_compute_invocations_per_workgroup =
        need.max_compute_invocations_per_workgroup.max(inv);
    need.max_compute_workgroup_storage_size = need.max_compute_workgroup_storage_size.max(wg_bytes);
    need.max_compute_workgroup_size_x = need.max_compute_workgroup_size_x.max(dims[0]);
    need.max_compute_workgroup_size_y = need.max_compute_workgroup_size_y.max(dims[1]);
    need.max_compute_workgroup_size_z = need.max_compute_workgroup_size_z.max(dims[2]);
    if mode == LimitsMode::WebGpu {
        return Ok(have);
    }
    need.max_storage_buffer_binding_size = have.max_storage_buffer_binding_size;
    need.max_buffer_size = have.max_buffer_size;
    Ok(need)
}
