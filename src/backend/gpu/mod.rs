//! The wgpu backend: adapter choice, the pipeline registry, buffers, and dispatch recording.
//!
//! Ops record dispatches; `sync`, `read` and `write` submit them. Each dispatch gets a 256-byte slot
//! of one uniform arena for its parameters (shapes, element offsets of its views), so views into flat
//! buffers need no aligned binding offsets.

/// A uniform block shared with WGSL: `#[repr(C)]`, `Pod`, and the member offsets that
/// `uniform_layouts_match_the_shaders` compares with naga's layout of each shader's `Params`.
macro_rules! uniform {
    ($(#[$m:meta])* struct $name:ident for $($shader:literal),+ { $($f:ident : $t:ty),* $(,)? }) => {
        $(#[$m])*
        #[repr(C)]
        #[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
        pub(super) struct $name {
            $($f: $t),*
        }
        impl $crate::backend::gpu::Uniform for $name {
            const SHADERS: &'static [&'static str] = &[$($shader),+];
            fn members() -> Vec<(&'static str, usize, &'static str)> {
                vec![$((stringify!($f), std::mem::offset_of!($name, $f), stringify!($t))),*]
            }
        }
    };
}

/// What the layout test knows of a [`uniform!`] block.
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) trait Uniform: bytemuck::Pod {
    /// The files of `registry::SHADERS` whose `Params` this block is.
    const SHADERS: &'static [&'static str];
    /// (name, byte offset, Rust type) of each member.
    fn members() -> Vec<(&'static str, usize, &'static str)>;
}

mod conv;

mod linear;
mod loss;
mod nn;
mod optim;
mod peak;
mod reduce;
pub mod registry;
mod rl;

pub use linear::{vec_nn_ok, MatmulKernel};

use super::{Backend, Buf, DType, View};
use crate::{Error, Result};
use registry::{Kernel, Reflected, Registry};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// Workgroup size of the 1-D elementwise kernels (`@workgroup_size(256)` in the shaders).
pub const WG: u32 = 256;
const UNIFORM_SLOT: usize = 256;
/// Slots in the uniform arena (4 MiB); when a flush would overflow it, the table starts over
/// (safe: queue writes land after every earlier submission and before the next).
const UNIFORM_SLOTS: u32 = 16384;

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

fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY),
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    })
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

/// Every adapter, in the order they are preferred: discrete, integrated, virtual, CPU.
pub fn adapters() -> Vec<wgpu::Adapter> {
    let mut v = pollster::block_on(instance().enumerate_adapters(wgpu::Backends::all()));
    v.sort_by_key(|a| type_rank(a.get_info().device_type));
    v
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
        "none found".to_string()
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

struct Recorded {
    pipeline: usize,
    uniform_off: usize,
    bufs: Vec<u32>,
    groups: [u32; 3],
}

/// Per-op GPU time from timestamp queries, when profiling is on.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct OpTime {
    pub calls: u64,
    pub total_ms: f64,
}

pub struct GpuBackend {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    /// Whose limits `limits` are (`PCR_LIMITS`).
    pub limits_mode: LimitsMode,
    registry: Registry,
    bufs: Vec<(wgpu::Buffer, DType)>,
    pending: Vec<Recorded>,
    uniform_bytes: Vec<u8>,
    /// Uniform slots (256 bytes each), content-addressed: a dispatch whose parameters are already
    /// in a slot reuses it, so a training update, the same fixed sequence of dispatches each time,
    /// uploads only the few blocks that change (counters, Adam's step).
    uniform: wgpu::Buffer,
    slot_of: HashMap<Vec<u8>, u32>,
    slots_used: u32,
    /// Bind groups by (shader file, storage buffers), the uniform at a dynamic offset.
    bind_groups: HashMap<(usize, Vec<u32>), wgpu::BindGroup>,
    errors: Arc<Mutex<Vec<String>>>,
    timestamps: bool,
    profiling: bool,
    profile: BTreeMap<String, OpTime>,
    /// Split-K partial sums of matmul and conv2d_dw, grown on first need and then reused.
    scratch: Option<Buf>,
    /// A fixed number of conv2d_dw batch splits (`PCR_CONV_DW_SPLITS`, tests, benches).
    dw_splits: Option<usize>,
    /// `PCR_MATMUL`'s kernel, where it applies.
    matmul_forced: Option<linear::MatmulKernel>,
    /// sum_axes's split partials (apart from `scratch`, whose slabs sum_axes reduces).
    reduce_scratch: Option<Buf>,
    /// Tests: a fixed number of sum_axes splits.
    reduce_splits: Option<usize>,
    /// What kernel choices and splits are tuned for (from the adapter unless overridden).
    tuning: Tuning,
    /// Bytes sent host to device by `write`, for the per-update transfer counter.
    pub bytes_up: u64,
    /// Bytes read back by `read`.
    pub bytes_down: u64,
}

impl GpuBackend {
    /// How many buffers have been allocated, the matmul scratch included (tests check that layers
    /// allocate only at construction).
    pub fn buffer_count(&self) -> usize {
        self.bufs.len()
    }

    /// Fixes conv2d_dw's batch splits (None: chosen per adapter and shape).
    pub fn set_dw_splits(&mut self, splits: Option<usize>) {
        self.dw_splits = splits;
    }

    /// Fixes sum_axes's splits of its outer axis (None: chosen per adapter and shape).
    pub fn set_reduce_splits(&mut self, splits: Option<usize>) {
        self.reduce_splits = splits;
    }

    /// Opens the preferred adapter (or `wanted`) and compiles every shader.
    pub fn new(wanted: Option<&str>) -> Result<Self> {
        let adapter = choose_adapter(wanted)?;
        Self::from_adapter(adapter)
    }

    /// As [`GpuBackend::new`], with the limits `mode` instead of `PCR_LIMITS`'s.
    pub fn with_limits(wanted: Option<&str>, mode: LimitsMode) -> Result<Self> {
        Self::open(choose_adapter(wanted)?, mode)
    }

    pub fn from_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        Self::open(adapter, LimitsMode::from_env()?)
    }

    fn open(adapter: wgpu::Adapter, limits_mode: LimitsMode) -> Result<Self> {
        let info = adapter.get_info();
        // The environment's switches, read once here (a bad value stops the start, naming it).
        let tuning = match std::env::var("PCR_TUNING") {
            Ok(v) => v.parse()?,
            Err(_) => Self::adapter_tuning(&info),
        };
        let matmul_forced = match std::env::var("PCR_MATMUL") {
            Ok(v) if !v.is_empty() => Some(v.parse()?),
            _ => None,
        };
        let dw_splits = match std::env::var("PCR_CONV_DW_SPLITS") {
            Ok(v) if !v.is_empty() => Some(v.parse::<usize>().map_err(|_| {
                Error::Config(format!(
                    "PCR_CONV_DW_SPLITS={v}: expected a whole number of splits (or unset it)"
                ))
            })?),
            _ => None,
        };
        let shaders = registry::reflect_all()?;
        let limits = required_limits(&adapter, &shaders, limits_mode)?;
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let features = if timestamps {
            wgpu::Features::TIMESTAMP_QUERY
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("pcr-gpu"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::Device {
            adapter: info.name.clone(),
            reason: e.to_string(),
        })?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            sink.lock().unwrap().push(e.to_string());
        }));
        let checked =
            cfg!(debug_assertions) || std::env::var("PCR_SHADER_CHECKS").is_ok_and(|v| v == "1");
        let registry = Registry::build(&device, &shaders, checked)?;
        let uniform = Self::make_uniform(&device, UNIFORM_SLOTS as usize * UNIFORM_SLOT);
        let profiling = timestamps && std::env::var("PCR_PROFILE").is_ok_and(|v| v == "1");
        let gpu = GpuBackend {
            device,
            queue,
            info,
            limits,
            limits_mode,
            registry,
            bufs: Vec::new(),
            pending: Vec::new(),
            uniform_bytes: Vec::new(),
            uniform,
            slot_of: HashMap::new(),
            slots_used: 0,
            bind_groups: HashMap::new(),
            errors,
            timestamps,
            profiling,
            profile: BTreeMap::new(),
            scratch: None,
            dw_splits,
            matmul_forced,
            reduce_scratch: None,
            reduce_splits: None,
            tuning,
            bytes_up: 0,
            bytes_down: 0,
        };
        gpu.check_errors()?;
        Ok(gpu)
    }

    fn make_uniform(device: &wgpu::Device, size: usize) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("uniform arena"),
            size: size as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    pub fn adapter_name(&self) -> &str {
        &self.info.name
    }

    pub fn is_cpu_adapter(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    fn adapter_tuning(info: &wgpu::AdapterInfo) -> Tuning {
        if info.device_type == wgpu::DeviceType::Cpu {
            Tuning::Software
        } else {
            Tuning::Gpu
        }
    }

    pub fn tuning(&self) -> Tuning {
        self.tuning
    }

    /// Tunes kernel choices and splits for `t` (None: for this adapter).
    pub fn set_tuning(&mut self, t: Option<Tuning>) {
        self.tuning = t.unwrap_or_else(|| Self::adapter_tuning(&self.info));
    }

    pub fn has_timestamps(&self) -> bool {
        self.timestamps
    }

    /// Times every dispatch with timestamp queries (one pass per dispatch, so slower). Returns false
    /// where the adapter has no timestamp queries.
    pub fn set_profiling(&mut self, on: bool) -> bool {
        self.profiling = on && self.timestamps;
        self.profiling
    }

    /// Accumulated GPU time per pipeline since the last call, and resets it.
    pub fn take_profile(&mut self) -> BTreeMap<String, OpTime> {
        std::mem::take(&mut self.profile)
    }

    fn check_errors(&self) -> Result<()> {
        let mut e = self.errors.lock().unwrap();
        if e.is_empty() {
            Ok(())
        } else {
            let msg = e.join("; ");
            e.clear();
            Err(Error::Gpu(msg))
        }
    }

    /// A scratch buffer of at least `len` elements. Work already recorded keeps the old buffer
    /// alive, so growing it never disturbs a pending dispatch.
    pub(crate) fn scratch(&mut self, len: usize) -> Result<Buf> {
        let b = self.at_least(self.scratch, len)?;
        self.scratch = Some(b);
        Ok(b)
    }

    pub(crate) fn reduce_scratch(&mut self, len: usize) -> Result<Buf> {
        let b = self.at_least(self.reduce_scratch, len)?;
        self.reduce_scratch = Some(b);
        Ok(b)
    }

    /// `cur` if it holds `len` floats, else a new buffer that does.
    fn at_least(&mut self, cur: Option<Buf>, len: usize) -> Result<Buf> {
        match cur {
            Some(b) if b.len >= len => Ok(b),
            _ => self.alloc(len, DType::F32),
        }
    }

    pub(crate) fn raw(&self, b: Buf) -> &wgpu::Buffer {
        &self.bufs[b.id as usize].0
    }

    /// Records one dispatch of `key` ("file::entry") with `params` as its uniform block and `bufs` as
    /// bindings 1.. in order.
    pub(crate) fn dispatch(
        &mut self,
        kernel: Kernel,
        params: &[u8],
        bufs: &[Buf],
        groups: [u32; 3],
    ) -> Result<()> {
        let op: &'static str = "dispatch";
        let key = kernel.key();
        let pipeline = self.registry.pipeline(kernel);
        let file = &self.registry.files[self.registry.pipelines[pipeline].file];
        crate::error::ensure(op, file.slots.len() == bufs.len() + 1, || {
            format!(
                "{key} binds {} storage buffers, {} given",
                file.slots.len() - 1,
                bufs.len()
            )
        })?;
        crate::error::ensure(op, params.len() <= UNIFORM_SLOT, || {
            format!("{key}: uniform block of {} bytes", params.len())
        })?;
        let maxg = self.limits.max_compute_workgroups_per_dimension;
        for g in groups {
            if g > maxg {
                return Err(Error::Limit {
                    op: "dispatch",
                    what: "workgroups per dimension",
                    need: g as u64,
                    limit: maxg as u64,
                });
            }
        }
        if groups.contains(&0) {
            return Ok(());
        }
        let uniform_off = self.uniform_bytes.len();
        self.uniform_bytes.extend_from_slice(params);
        // Each block takes a whole 256-byte slot (the dynamic-offset alignment), zero-padded.
        self.uniform_bytes.resize(uniform_off + UNIFORM_SLOT, 0);
        self.pending.push(Recorded {
            pipeline,
            uniform_off,
            bufs: bufs.iter().map(|b| b.id).collect(),
            groups,
        });
        Ok(())
    }

    /// Workgroups for `threads` invocations of a `WG`-wide kernel, spread over x and y when x alone
    /// would pass the per-dimension limit. Kernels rebuild the index as `gid.x + gid.y * nwg.x * WG`.
    pub(crate) fn groups_1d(&self, threads: usize) -> [u32; 3] {
        let wgs = threads.div_ceil(WG as usize) as u64;
        let maxg = self.limits.max_compute_workgroups_per_dimension as u64;
        if wgs <= maxg {
            [wgs as u32, 1, 1]
        } else {
            let y = wgs.div_ceil(maxg);
            [wgs.div_ceil(y) as u32, y as u32, 1]
        }
    }

    /// One workgroup per row (or column), spread over x and y past the per-dimension limit; kernels
    /// rebuild the index as `wg.x + wg.y * nwg.x`.
    pub(crate) fn groups_rows(&self, rows: usize) -> [u32; 3] {
        let maxg = self.limits.max_compute_workgroups_per_dimension as usize;
        let y = rows.div_ceil(maxg).max(1);
        [rows.div_ceil(y) as u32, y as u32, 1]
    }

    /// Submits everything recorded so far.
    pub fn flush(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        if self.slots_used as usize + self.pending.len() > UNIFORM_SLOTS as usize {
            self.slot_of.clear();
            self.slots_used = 0;
        }
        let pending = std::mem::take(&mut self.pending);
        let mut offsets = Vec::with_capacity(pending.len());
        for r in &pending {
            let block = &self.uniform_bytes[r.uniform_off..r.uniform_off + UNIFORM_SLOT];
            let slot = match self.slot_of.get(block) {
                Some(&s) => s,
                None => {
                    let s = self.slots_used;
                    self.slots_used += 1;
                    self.queue
                        .write_buffer(&self.uniform, s as u64 * UNIFORM_SLOT as u64, block);
                    // The dispatches' parameters are host-to-device traffic too.
                    self.bytes_up += UNIFORM_SLOT as u64;
                    self.slot_of.insert(block.to_vec(), s);
                    s
                }
            };
            offsets.push(slot * UNIFORM_SLOT as u32);
            let file = self.registry.pipelines[r.pipeline].file;
            let key = (file, r.bufs.clone());
            if !self.bind_groups.contains_key(&key) {
                let layout = &self.registry.files[file].layout;
                let mut entries = vec![wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &self.uniform,
                        offset: 0,
                        size: std::num::NonZeroU64::new(UNIFORM_SLOT as u64),
                    }),
                }];
                for (i, &id) in r.bufs.iter().enumerate() {
                    entries.push(wgpu::BindGroupEntry {
                        binding: i as u32 + 1,
                        resource: self.bufs[id as usize].0.as_entire_binding(),
                    });
                }
                let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: None,
                    layout,
                    entries: &entries,
                });
                self.bind_groups.insert(key.clone(), bg);
            }
        }
        let groups: Vec<&wgpu::BindGroup> = pending
            .iter()
            .map(|r| {
                let file = self.registry.pipelines[r.pipeline].file;
                &self.bind_groups[&(file, r.bufs.clone())]
            })
            .collect();
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        let n = pending.len();
        let query = if self.profiling {
            let qs = self.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: None,
                ty: wgpu::QueryType::Timestamp,
                count: 2 * n as u32,
            });
            Some(qs)
        } else {
            None
        };
        if let Some(qs) = &query {
            for (i, (r, bg)) in pending.iter().zip(&groups).enumerate() {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: None,
                    timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                        query_set: qs,
                        beginning_of_pass_write_index: Some(2 * i as u32),
                        end_of_pass_write_index: Some(2 * i as u32 + 1),
                    }),
                });
                pass.set_pipeline(&self.registry.pipelines[r.pipeline].pipeline);
                pass.set_bind_group(0, *bg, &[offsets[i]]);
                pass.dispatch_workgroups(r.groups[0], r.groups[1], r.groups[2]);
            }
        } else {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: None,
                timestamp_writes: None,
            });
            for ((r, bg), off) in pending.iter().zip(&groups).zip(&offsets) {
                pass.set_pipeline(&self.registry.pipelines[r.pipeline].pipeline);
                pass.set_bind_group(0, *bg, &[*off]);
                pass.dispatch_workgroups(r.groups[0], r.groups[1], r.groups[2]);
            }
        }
        let resolved = query.as_ref().map(|qs| {
            let bytes = 16 * n as u64;
            let resolve = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: None,
                size: bytes,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            let staging = self.staging(bytes);
            enc.resolve_query_set(qs, 0..2 * n as u32, &resolve, 0);
            enc.copy_buffer_to_buffer(&resolve, 0, &staging, 0, bytes);
            staging
        });
        self.queue.submit(Some(enc.finish()));
        self.uniform_bytes.clear();
        if let Some(staging) = resolved {
            let ticks: Vec<u64> = bytemuck::cast_slice(&self.map_read(&staging)?).to_vec();
            let period = self.queue.get_timestamp_period() as f64;
            for (i, r) in pending.iter().enumerate() {
                let dt = ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * period / 1e6;
                let e = self
                    .profile
                    .entry(self.registry.pipelines[r.pipeline].key.clone())
                    .or_default();
                e.calls += 1;
                e.total_ms += dt;
            }
        }
        self.check_errors()
    }

    fn staging(&self, bytes: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("staging"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn map_read(&self, staging: &wgpu::Buffer) -> Result<Vec<u8>> {
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(e.to_string()))?;
        rx.recv()
            .map_err(|e| Error::Gpu(e.to_string()))?
            .map_err(|e| Error::Gpu(e.to_string()))?;
        let out = slice
            .get_mapped_range()
            .map_err(|e| Error::Gpu(e.to_string()))?
            .to_vec();
        staging.unmap();
        Ok(out)
    }

    fn read_bytes(&mut self, src: View) -> Result<Vec<u8>> {
        self.flush()?;
        let bytes = 4 * src.len as u64;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let staging = self.staging(bytes);
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        enc.copy_buffer_to_buffer(self.raw(src.buf), 4 * src.off as u64, &staging, 0, bytes);
        self.queue.submit(Some(enc.finish()));
        let out = self.map_read(&staging)?;
        self.bytes_down += bytes;
        self.check_errors()?;
        Ok(out)
    }

    fn write_bytes(&mut self, dst: View, bytes: &[u8]) -> Result<()> {
        crate::error::ensure("write", bytes.len() == 4 * dst.len, || {
            format!("{} values into a view of {}", bytes.len() / 4, dst.len)
        })?;
        // write_buffer lands before the next submission's commands: flush what was recorded first so
        // the write is ordered after it.
        self.flush()?;
        if !bytes.is_empty() {
            self.queue
                .write_buffer(&self.bufs[dst.buf.id as usize].0, 4 * dst.off as u64, bytes);
            self.bytes_up += bytes.len() as u64;
        }
        Ok(())
    }
}

/// Outputs grouped by buffer, each with the mask bits of the outputs that live in it: kernels with
/// several outputs write them all through one read_write binding, one dispatch per buffer, so no
/// buffer is bound twice.
pub(crate) fn outputs_by_buffer(outs: &[(View, u32)]) -> Vec<(Buf, u32)> {
    let mut v: Vec<(Buf, u32)> = Vec::new();
    for &(view, bit) in outs {
        match v.iter_mut().find(|(b, _)| *b == view.buf) {
            Some((_, m)) => *m |= bit,
            None => v.push((view.buf, bit)),
        }
    }
    v
}

uniform! {
    struct FillParams for "fill" {
        off: u32,
        len: u32,
        value: f32,
        _pad: u32,
    }
}

impl Backend for GpuBackend {
    fn describe(&self) -> String {
        format!("gpu:{}", self.info.name)
    }

    fn alloc(&mut self, len: usize, dtype: DType) -> Result<Buf> {
        // A zero-length binding is invalid, and kernels that read vec4s bind any buffer as an array of
        // 16-byte elements: sizes are rounded up to a whole number of those.
        let bytes = (4 * len as u64).max(16).div_ceil(16) * 16;
        if bytes > self.limits.max_buffer_size {
            return Err(Error::Limit {
                op: "alloc",
                what: "buffer bytes",
                need: bytes,
                limit: self.limits.max_buffer_size,
            });
        }
        if bytes > self.limits.max_storage_buffer_binding_size {
            return Err(Error::Limit {
                op: "alloc",
                what: "storage binding bytes",
                need: bytes,
                limit: self.limits.max_storage_buffer_binding_size,
            });
        }
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: None,
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let id = self.bufs.len() as u32;
        self.bufs.push((buffer, dtype));
        Ok(Buf { id, len, dtype })
    }

    fn max_binding_bytes(&self) -> u64 {
        self.limits
            .max_buffer_size
            .min(self.limits.max_storage_buffer_binding_size)
    }

    fn write(&mut self, dst: View, data: &[f32]) -> Result<()> {
        super::check_dtype("write", "dst", dst, DType::F32)?;
        self.write_bytes(dst, bytemuck::cast_slice(data))
    }

    fn write_u32(&mut self, dst: View, data: &[u32]) -> Result<()> {
        super::check_dtype("write_u32", "dst", dst, DType::U32)?;
        self.write_bytes(dst, bytemuck::cast_slice(data))
    }

    fn read(&mut self, src: View) -> Result<Vec<f32>> {
        super::check_dtype("read", "src", src, DType::F32)?;
        Ok(bytemuck::pod_collect_to_vec(&self.read_bytes(src)?))
    }

    fn read_u32(&mut self, src: View) -> Result<Vec<u32>> {
        super::check_dtype("read_u32", "src", src, DType::U32)?;
        Ok(bytemuck::pod_collect_to_vec(&self.read_bytes(src)?))
    }

    fn fill(&mut self, dst: View, value: f32) -> Result<()> {
        let p = FillParams {
            off: dst.off as u32,
            len: dst.len as u32,
            value,
            _pad: 0,
        };
        let g = self.groups_1d(dst.len);
        self.dispatch(Kernel::Fill, bytemuck::bytes_of(&p), &[dst.buf], g)
    }

    fn flush(&mut self) -> Result<()> {
        GpuBackend::flush(self)
    }

    fn traffic(&self) -> (u64, u64) {
        (self.bytes_up, self.bytes_down)
    }

    fn allocated_bytes(&self) -> u64 {
        self.bufs.iter().map(|(b, _)| b.size()).sum()
    }

    fn sync(&mut self) -> Result<()> {
        GpuBackend::flush(self)?;
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(e.to_string()))?;
        self.check_errors()
    }
}

#[cfg(test)]
mod uniform_tests {
    use super::{conv, linear, loss, nn, optim, peak, reduce, registry, rl, FillParams, Uniform};
    use std::collections::BTreeSet;

    type Layout = (
        &'static [&'static str],
        usize,
        Vec<(&'static str, usize, &'static str)>,
    );

    fn layout<U: Uniform>() -> Layout {
        (U::SHADERS, std::mem::size_of::<U>(), U::members())
    }

    /// Every `uniform!` block against naga's layout of the `Params` struct of each shader it
    /// names: the same size, every named (non-`_`) member at the same offset with the same scalar
    /// type, and no shader left without a block.
    #[test]
    fn uniform_layouts_match_the_shaders() {
        let all = [
            layout::<conv::Params>(),
            layout::<linear::Params>(),
            layout::<loss::MseParams>(),
            layout::<loss::CosParams>(),
            layout::<loss::NceParams>(),
            layout::<FillParams>(),
            layout::<nn::EwParams>(),
            layout::<nn::GatherParams>(),
            layout::<nn::LnParams>(),
            layout::<nn::CatParams>(),
            layout::<optim::AdamUniform>(),
            layout::<optim::EmaUniform>(),
            layout::<peak::Params>(),
            layout::<reduce::Params>(),
            layout::<rl::PolicyParams>(),
            layout::<rl::QParams>(),
            layout::<rl::AugmentParams>(),
            layout::<rl::SampleParams>(),
            layout::<rl::TemperatureParams>(),
        ];
        let mut covered = BTreeSet::new();
        for (shaders, size, rust) in all {
            for &sh in shaders {
                covered.insert(sh);
                let file = registry::SHADERS
                    .iter()
                    .find(|(n, _)| *n == sh)
                    .unwrap_or_else(|| panic!("{sh}: not in registry::SHADERS"))
                    .1;
                let module = naga::front::wgsl::parse_str(&registry::source(sh, file)).unwrap();
                let g = module
                    .global_variables
                    .iter()
                    .find(|(_, g)| g.space == naga::AddressSpace::Uniform)
                    .unwrap_or_else(|| panic!("{sh}: no uniform"))
                    .1;
                let naga::TypeInner::Struct { members, span } = &module.types[g.ty].inner else {
                    panic!("{sh}: the uniform is not a struct");
                };
                assert_eq!(
                    *span as usize, size,
                    "{sh}: Params is {span} bytes, Rust {size}"
                );
                for m in members {
                    let name = m.name.as_deref().unwrap_or("");
                    if name.starts_with('_') {
                        continue;
                    }
                    let Some(&(_, off, ty)) = rust.iter().find(|r| r.0 == name) else {
                        panic!("{sh}: Params.{name} has no Rust member");
                    };
                    assert_eq!(m.offset as usize, off, "{sh}: Params.{name} offset");
                    if let naga::TypeInner::Scalar(s) = module.types[m.ty].inner {
                        let want = match s.kind {
                            naga::ScalarKind::Uint => "u32",
                            naga::ScalarKind::Sint => "i32",
                            naga::ScalarKind::Float => "f32",
                            _ => "?",
                        };
                        assert_eq!(ty, want, "{sh}: Params.{name} type");
                    }
                }
                for (name, _, _) in &rust {
                    assert!(
                        name.starts_with('_')
                            || members.iter().any(|m| m.name.as_deref() == Some(name)),
                        "{sh}: Rust member {name} is not in the shader's Params"
                    );
                }
            }
        }
        for (n, src) in registry::SHADERS {
            if src.contains("var<uniform>") {
                assert!(
                    covered.contains(n),
                    "{n}: no uniform! block names this shader"
                );
            }
        }
    }
}
