//! What the commands need of a backend besides its ops, and the one place a command opens one.
use super::*;

/// What the commands need of a backend besides its ops: a name and a peak probe for benchmark
/// lines, the start-up line of a run, and per-dispatch profiling where there is one.
pub(super) trait CliBackend: pcr_gpu::backend::Ops {
    fn name(&self) -> String;
    /// The FMA (GPU) or sgemm (CPU) peak probe in GFLOP/s, also printed on stderr.
    fn peak(&mut self) -> Result<f64>;
    /// What a run prints first about the backend.
    fn announce(&self) {}
    /// Per-dispatch timestamps on or off; false where the backend has none.
    fn set_profiling(&mut self, _on: bool) -> bool {
        false
    }
    fn take_profile(&mut self) -> std::collections::BTreeMap<String, gpu::OpTime> {
        Default::default()
    }
}

impl CliBackend for GpuBackend {
    fn name(&self) -> String {
        self.adapter_name().to_string()
    }
    fn peak(&mut self) -> Result<f64> {
        let peak = self.peak_gflops(5)?;
        eprintln!("{}: FMA peak probe {peak:.1} GFLOP/s", self.name());
        Ok(peak)
    }
    fn announce(&self) {
        let limits = match self.limits_mode {
            gpu::LimitsMode::WebGpu => " (WebGPU's default limits)",
            gpu::LimitsMode::Adapter => "",
        };
        eprintln!("adapter: {}{limits}", self.adapter_name());
    }
    fn set_profiling(&mut self, on: bool) -> bool {
        GpuBackend::set_profiling(self, on)
    }
    fn take_profile(&mut self) -> std::collections::BTreeMap<String, gpu::OpTime> {
        GpuBackend::take_profile(self)
    }
}

impl CliBackend for CpuBackend {
    fn name(&self) -> String {
        // The pool the kernels run on (RAYON_NUM_THREADS may shrink it).
        format!("cpu ({} threads)", rayon::current_num_threads())
    }
    fn peak(&mut self) -> Result<f64> {
        let peak = bench::cpu_peak_gflops();
        eprintln!("{}: sgemm peak probe {peak:.1} GFLOP/s", self.name());
        Ok(peak)
    }
}

/// `$f(&mut backend, $args..)` on the backend `$kind` names (the GPU opened on `$adapter`): the
/// one place a command opens a backend.
macro_rules! on_backend {
    ($kind:expr, $adapter:expr, $f:ident($($arg:expr),* $(,)?)) => {
        match $kind {
            pcr_gpu::config::BackendKind::Gpu => {
                let mut g = GpuBackend::new($adapter).context("opening the GPU")?;
                $f(&mut g, $($arg),*)
            }
            pcr_gpu::config::BackendKind::Cpu => $f(&mut CpuBackend::new(), $($arg),*),
        }
    };
}

/// `--profile` times GPU dispatches only.
pub(super) fn check_profile(kind: pcr_gpu::config::BackendKind, profile: bool) -> Result<()> {
    if profile && kind == pcr_gpu::config::BackendKind::Cpu {
        anyhow::bail!("--profile times GPU dispatches: use it with --backend gpu");
    }
    Ok(())
}

pub(super) fn backend_kind(b: BackendKind) -> pcr_gpu::config::BackendKind {
    match b {
        BackendKind::Gpu => pcr_gpu::config::BackendKind::Gpu,
        BackendKind::Cpu => pcr_gpu::config::BackendKind::Cpu,
    }
}
