//! The wgpu backend: the device and its buffers, and the op families' files. Adapters and limits
//! are in `adapter.rs`, the pipeline registry in `registry.rs`, dispatch recording in `record.rs`,
//! reads and writes in `transfer.rs`, uniform blocks in `uniform.rs`.
//!
//! Ops record dispatches; `sync`, `read` and `write` submit them. Each dispatch gets a 256-byte slot
//! of one uniform arena for its parameters (shapes, element offsets of its views), so views into flat
//! buffers need no aligned binding offsets.

#[macro_use]
mod uniform;

mod adapter;
mod conv;
mod linear;
mod loss;
mod nn;
mod optim;
mod peak;
mod record;
mod reduce;
pub mod registry;
mod rl;
mod shaders;
mod transfer;

pub use adapter::{
    adapters, backend_names, choose_adapter, compiled_backends, private_runtime_dir, report,
    required_limits, searched_backends_text, summary, AdapterReport, AdapterSummary, KernelSet,
    LimitUse, LimitsMode, Tuning,
};
pub use linear::{gemm_k_splits, vec_nn_ok, MatmulKernel, GEMV_MAX_N};
pub use shaders::*;
pub(crate) use uniform::Uniform;

use super::{Backend, Buf, DType, View};
use crate::{Error, Result};
use registry::{Kernel, Registry};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// Workgroup size of the 1-D elementwise kernels (`@workgroup_size(256)` in the shaders).
pub const WG: u32 = 256;
const UNIFORM_SLOT: usize = 256;
/// Slots in the uniform arena (4 MiB); when a flush would overflow it, the table starts over
/// (safe: queue writes land after every earlier submission and before the next).
const UNIFORM_SLOTS: u32 = 16384;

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
    /// The shortest k that matmul_gemm splits (`PCR_SPLIT_MIN_K`, default [`linear::GEMM_SPLIT_MIN_K`]).
    pub(crate) split_min_k: usize,
    /// sum_axes's split partials (apart from `scratch`, whose slabs sum_axes reduces).
    reduce_scratch: Option<Buf>,
    /// Tests: a fixed number of sum_axes splits.
    reduce_splits: Option<usize>,
    /// What kernel choices and splits are tuned for (from the adapter unless overridden).
    tuning: Tuning,
    /// `PCR_KERNELS`: which kernels a GPU tuning runs.
    kernels: KernelSet,
    /// Bytes sent host to device by `write`, for the per-update transfer counter.
    pub bytes_up: u64,
    /// Bytes read back by `read`.
    pub bytes_down: u64,
    /// Dispatches recorded (empty ones skipped), for `bench update`'s per-update count.
    dispatches: u64,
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

    /// Forces one matmul kernel (as `PCR_MATMUL`; None: chosen per adapter and shape).
    pub fn set_matmul(&mut self, k: Option<linear::MatmulKernel>) {
        self.matmul_forced = k;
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
        let kernels = match std::env::var("PCR_KERNELS") {
            Ok(v) if !v.is_empty() => v.parse()?,
            _ => KernelSet::Gemm,
        };
        let matmul_forced = match std::env::var("PCR_MATMUL") {
            Ok(v) if !v.is_empty() => Some(v.parse()?),
            _ => None,
        };
        let split_min_k = match std::env::var("PCR_SPLIT_MIN_K") {
            Ok(v) if !v.is_empty() => v.parse::<usize>().map_err(|_| {
                Error::Config(format!(
                    "PCR_SPLIT_MIN_K={v}: expected the shortest k to split, a whole number (or unset it)"
                ))
            })?,
            _ => linear::GEMM_SPLIT_MIN_K,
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
            split_min_k,
            reduce_scratch: None,
            reduce_splits: None,
            tuning,
            kernels,
            bytes_up: 0,
            bytes_down: 0,
            dispatches: 0,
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

    /// Whether the gemm kernels run: GPU tuning, and `PCR_KERNELS` not direct.
    pub fn gpu_kernels(&self) -> bool {
        self.tuning == Tuning::Gpu && self.kernels == KernelSet::Gemm
    }

    pub fn kernels(&self) -> KernelSet {
        self.kernels
    }

    /// Chooses the kernel set (see [`KernelSet`]).
    pub fn set_kernels(&mut self, k: KernelSet) {
        self.kernels = k;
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

    fn dispatches(&self) -> Option<u64> {
        Some(self.dispatches)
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
mod uniform_tests;
