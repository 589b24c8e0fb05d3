//! Every shader of [`super::SHADERS`], compiled once at start-up: one explicit bind-group layout per file
//! (reflected with naga, so entry points of one file share it) and one pipeline per entry point.
use crate::{Error, Result};
use std::collections::HashMap;

macro_rules! kernels {
    ($($v:ident = $key:literal,)*) => {
        /// Every compute entry point the backend dispatches. [`Registry::build`] fails at start-up
        /// if one is missing from the shaders, and a test fails if a shader has one not listed.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum Kernel {
            $($v),*
        }
        impl Kernel {
            pub const ALL: &'static [Kernel] = &[$(Kernel::$v),*];
            /// `"file::entry"`.
            pub fn key(self) -> &'static str {
                match self {
                    $(Kernel::$v => $key),*
                }
            }
        }
    };
}

kernels! {
    Fill = "fill::fill",
    Peak = "peak::peak",
    MatmulReg = "matmul::matmul_reg",
    MatmulRows = "matmul::matmul_rows",
    MatmulVecNn = "matmul::matmul_vec_nn",
    MatmulTiled = "matmul::matmul_tiled",
    MatmulGemm = "matmul::matmul_gemm",
    MatmulGemv = "matmul::matmul_gemv",
    SumAxesSerial = "reduce::sum_axes_serial",
    SumAxes = "reduce::sum_axes",
    Conv2dFwdS1 = "conv2d::conv2d_fwd_s1",
    Conv2dFwdS2 = "conv2d::conv2d_fwd_s2",
    Conv2dDxS1 = "conv2d::conv2d_dx_s1",
    Conv2dDxS2 = "conv2d::conv2d_dx_s2",
    Conv2dDwS1 = "conv2d::conv2d_dw_s1",
    Conv2dDwS2 = "conv2d::conv2d_dw_s2",
    Conv2dFwdGemmS1 = "conv2d_gemm::conv2d_fwd_gemm_s1",
    Conv2dFwdGemmS2 = "conv2d_gemm::conv2d_fwd_gemm_s2",
    Conv2dDxGemmS1 = "conv2d_gemm::conv2d_dx_gemm_s1",
    Conv2dDwGemmS1 = "conv2d_gemm::conv2d_dw_gemm_s1",
    Conv2dDwGemmS2 = "conv2d_gemm::conv2d_dw_gemm_s2",
    ReluFwd = "relu::relu_fwd",
    ReluBwd = "relu::relu_bwd",
    TanhFwd = "tanh::tanh_fwd",
    TanhBwd = "tanh::tanh_bwd",
    LayernormFwd = "layernorm::layernorm_fwd",
    LayernormBwdDx = "layernorm::layernorm_bwd_dx",
    LayernormBwdParam = "layernorm::layernorm_bwd_param",
    Concat = "concat::concat",
    Split = "concat::split",
    MseFwd = "mse::mse_fwd",
    MseBwd = "mse::mse_bwd",
    CosineFwd = "cosine::cosine_fwd",
    CosineBwd = "cosine::cosine_bwd",
    SoftmaxXent = "infonce::softmax_xent",
    Dlogits = "infonce::dlogits",
    PolicyFwd = "policy::policy_fwd",
    PolicyBwd = "policy::policy_bwd",
    Min2Fwd = "qtarget::min2_fwd",
    Min2Bwd = "qtarget::min2_bwd",
    TdTarget = "qtarget::td_target",
    Adam = "adam::adam",
    Ema = "ema::ema",
    Augment = "augment::augment",
    GatherRows = "gather::gather_rows",
    SampleBatch = "sample::sample_batch",
    Randn = "sample::randn",
    Randint = "sample::randint",
    Temperature = "temperature::temperature",
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    Uniform,
    StorageRead,
    StorageReadWrite,
}

/// What a parsed shader file declares and needs.
pub struct Reflected {
    pub name: &'static str,
    /// As compiled ([`source`]).
    pub source: String,
    /// By binding number, from 0, with no gaps.
    pub slots: Vec<Slot>,
    pub entries: Vec<String>,
    pub max_invocations: u32,
    pub max_wg_dim: [u32; 3],
    /// The most workgroup memory one entry point uses.
    pub workgroup_bytes: u32,
}

/// Parses and validates every shader without a device, so the limits they need are known before the
/// device is requested.
pub fn reflect_all() -> Result<Vec<Reflected>> {
    super::SHADERS.iter().map(|&(n, s)| reflect(n, s)).collect()
}

pub fn reflect(name: &'static str, file: &'static str) -> Result<Reflected> {
    let source = super::shader_source(name, file);
    let err = |msg: String| Error::Shader {
        name: name.to_string(),
        msg,
    };
    let module =
        naga::front::wgsl::parse_str(&source).map_err(|e| err(e.emit_to_string(&source)))?;
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| err(e.emit_to_string(&source)))?;
    let mut layouter = naga::proc::Layouter::default();
    layouter
        .update(module.to_ctx())
        .map_err(|e| err(format!("{e:?}")))?;
    let (slots, mut storage) = resource_bindings(&module).map_err(err)?;
    let slots: Vec<Slot> = slots
        .into_iter()
        .enumerate()
        .map(|(i, s)| {
            s.ok_or_else(|| err(format!("binding {i} is missing: bindings must be 0..n")))
        })
        .collect::<Result<_>>()?;
    if !slots.is_empty() && slots[0] != Slot::Uniform {
        return Err(err("binding 0 must be the uniform block".into()));
    }
    storage.sort();
    let names: Vec<&str> = storage.iter().map(|(_, n)| n.as_str()).collect();
    check_binding_names(name, &names).map_err(err)?;
    let mut max_invocations = 0;
    let mut max_wg_dim = [0u32; 3];
    let mut entries = Vec::new();
    // An entry point needs the workgroup memory it uses, not the file's (matmul.wgsl's kernels
    // each stage through arrays of their own).
    let mut workgroup_bytes = 0;
    for (i, ep) in module.entry_points.iter().enumerate() {
        let uses = info.get_entry_point(i);
        let bytes: u32 = module
            .global_variables
            .iter()
            .filter(|(h, g)| g.space == naga::AddressSpace::WorkGroup && !uses[*h].is_empty())
            .map(|(_, g)| layouter[g.ty].size)
            .sum();
        workgroup_bytes = workgroup_bytes.max(bytes);
        let ws = ep.workgroup_size;
        max_invocations = max_invocations.max(ws[0] * ws[1] * ws[2]);
        for d in 0..3 {
            max_wg_dim[d] = max_wg_dim[d].max(ws[d]);
        }
        entries.push(ep.name.clone());
    }
    Ok(Reflected {
        name,
        source,
        slots,
        entries,
        max_invocations,
        max_wg_dim,
        workgroup_bytes,
    })
}

/// Each binding's slot (by binding number), and the storage bindings' (number, name).
type Bindings = (Vec<Option<Slot>>, Vec<(u32, String)>);

fn resource_bindings(module: &naga::Module) -> std::result::Result<Bindings, String> {
    let mut slots: Vec<Option<Slot>> = Vec::new();
    let mut storage: Vec<(u32, String)> = Vec::new();
    for (_, g) in module.global_variables.iter() {
        match g.space {
            naga::AddressSpace::Uniform | naga::AddressSpace::Storage { .. } => {
                let rb = g
                    .binding
                    .as_ref()
                    .ok_or_else(|| "resource without a binding".to_string())?;
                if rb.group != 0 {
                    return Err(format!(
                        "binding in group {}, only group 0 is used",
                        rb.group
                    ));
                }
                let slot = match g.space {
                    naga::AddressSpace::Uniform => Slot::Uniform,
                    naga::AddressSpace::Storage { access } => {
                        if access.contains(naga::StorageAccess::STORE) {
                            Slot::StorageReadWrite
                        } else {
                            Slot::StorageRead
                        }
                    }
                    _ => unreachable!(),
                };
                if slot != Slot::Uniform {
                    storage.push((rb.binding, g.name.clone().unwrap_or_default()));
                }
                let b = rb.binding as usize;
                if slots.len() <= b {
                    slots.resize(b + 1, None);
                }
                slots[b] = Some(slot);
            }
            _ => {}
        }
    }
    Ok((slots, storage))
}

/// The storage bindings a shader declares (by binding number) against `SHADER_BINDINGS`.
pub fn check_binding_names(name: &str, reflected: &[&str]) -> std::result::Result<(), String> {
    let declared = super::SHADER_BINDINGS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, b)| *b)
        .ok_or_else(|| "not in SHADER_BINDINGS (src/backend/gpu/mod.rs)".to_string())?;
    if declared != reflected {
        return Err(format!(
            "storage bindings are {reflected:?} in the shader but {declared:?} in \
             SHADER_BINDINGS (src/backend/gpu/mod.rs): the dispatches pass buffers in that order"
        ));
    }
    Ok(())
}

pub struct ShaderFile {
    pub layout: wgpu::BindGroupLayout,
    pub slots: Vec<Slot>,
}

pub struct Pipeline {
    pub pipeline: wgpu::ComputePipeline,
    pub file: usize,
    pub key: String,
}

/// The shader files and their pipelines, found by [`Kernel`].
pub struct Registry {
    pub files: Vec<ShaderFile>,
    pub pipelines: Vec<Pipeline>,
    by_kernel: Vec<usize>,
}

impl Registry {
    pub fn build(device: &wgpu::Device, shaders: &[Reflected], checked: bool) -> Result<Registry> {
        let mut files = Vec::new();
        let mut pipelines = Vec::new();
        let mut index = HashMap::new();
        for (fi, r) in shaders.iter().enumerate() {
            let entries: Vec<wgpu::BindGroupLayoutEntry> = r
                .slots
                .iter()
                .enumerate()
                .map(|(i, s)| wgpu::BindGroupLayoutEntry {
                    binding: i as u32,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: match s {
                            Slot::Uniform => wgpu::BufferBindingType::Uniform,
                            Slot::StorageRead => {
                                wgpu::BufferBindingType::Storage { read_only: true }
                            }
                            Slot::StorageReadWrite => {
                                wgpu::BufferBindingType::Storage { read_only: false }
                            }
                        },
                        // The uniform block is bound at a dynamic offset into the
                        // backend's slot arena, so a bind group serves every dispatch of a
                        // pipeline over the same buffers.
                        has_dynamic_offset: *s == Slot::Uniform,
                        min_binding_size: None,
                    },
                    count: None,
                })
                .collect();
            let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(r.name),
                entries: &entries,
            });
            let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(r.name),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
            let desc = wgpu::ShaderModuleDescriptor {
                label: Some(r.name),
                source: wgpu::ShaderSource::Wgsl(r.source.as_str().into()),
            };
            // Kernels guard their own indices; the runtime checks wgpu adds cost up to a third of a
            // matmul's speed. Debug builds (and PCR_SHADER_CHECKS=1) keep them to catch indexing bugs.
            let module = if checked {
                device.create_shader_module(desc)
            } else {
                // SAFETY: every kernel bounds its indices by the shape it is given, and the host checks
                // that each view fits its buffer before a dispatch is recorded.
                unsafe {
                    device
                        .create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked())
                }
            };
            for e in &r.entries {
                let key = format!("{}::{}", r.name, e);
                let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(&key),
                    layout: Some(&pl),
                    module: &module,
                    entry_point: Some(e),
                    compilation_options: Default::default(),
                    cache: None,
                });
                index.insert(key.clone(), pipelines.len());
                pipelines.push(Pipeline {
                    pipeline,
                    file: fi,
                    key,
                });
            }
            files.push(ShaderFile {
                layout,
                slots: r.slots.clone(),
            });
        }
        let by_kernel = Kernel::ALL
            .iter()
            .map(|k| {
                index.get(k.key()).copied().ok_or_else(|| Error::Shader {
                    name: k.key().to_string(),
                    msg: "no such entry point in the shaders".into(),
                })
            })
            .collect::<Result<_>>()?;
        Ok(Registry {
            files,
            pipelines,
            by_kernel,
        })
    }

    /// The pipeline of `k`.
    pub fn pipeline(&self, k: Kernel) -> usize {
        self.by_kernel[k as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::{check_binding_names, reflect_all, Kernel};

    /// A shader whose storage bindings are renamed or reordered is refused, naming both lists.
    #[test]
    fn storage_bindings_are_checked_by_name() {
        assert!(check_binding_names("mse", &["pred", "targ", "out"]).is_ok());
        let e = check_binding_names("mse", &["targ", "pred", "out"]).unwrap_err();
        assert!(
            e.contains("[\"targ\", \"pred\", \"out\"]") && e.contains("SHADER_BINDINGS"),
            "{e}"
        );
        assert!(check_binding_names("mse", &["pred", "targ"]).is_err());
        assert!(check_binding_names("no_such_shader", &[]).is_err());
    }

    /// The shaders' entry points are exactly [`Kernel::ALL`].
    #[test]
    fn every_entry_point_is_a_kernel_and_back() {
        let mut shaders: Vec<String> = reflect_all()
            .unwrap()
            .iter()
            .flat_map(|r| r.entries.iter().map(move |e| format!("{}::{e}", r.name)))
            .collect();
        let mut kernels: Vec<String> = Kernel::ALL.iter().map(|k| k.key().to_string()).collect();
        shaders.sort();
        kernels.sort();
        assert_eq!(shaders, kernels);
    }

    /// The names of the functions `text` defines (`fn NAME(` at the start of a line).
    fn defined(text: &str) -> Vec<&str> {
        text.lines()
            .filter_map(|l| l.strip_prefix("fn "))
            .filter_map(|l| l.split('(').next())
            .collect()
    }

    /// A snippet's helpers are defined there only: no shader file writes one again, every
    /// snippet is used, and each final source defines each function once.
    #[test]
    fn snippets_are_the_one_definition_of_their_helpers() {
        use super::super::{shader_constants, SHADERS, SNIPPETS};
        for (snippet, text) in SNIPPETS {
            let users: Vec<&str> = SHADERS
                .iter()
                .filter(|(n, _)| shader_constants(n).snippets.contains(snippet))
                .map(|(n, _)| *n)
                .collect();
            assert!(!users.is_empty(), "snippet {snippet} is injected nowhere");
            for helper in defined(text) {
                for (n, file) in SHADERS {
                    assert!(
                        !defined(file).contains(&helper),
                        "shaders/{n}.wgsl defines {helper} again: it is snippet {snippet}'s"
                    );
                }
            }
        }
        for r in reflect_all().unwrap() {
            let mut names = defined(&r.source);
            names.sort();
            let before = names.len();
            names.dedup();
            assert_eq!(names.len(), before, "{}: a function defined twice", r.name);
        }
    }

    /// Workgroup memory is counted per entry point: matmul.wgsl holds matmul_tiled's staging (8 KiB)
    /// and matmul_gemm's double-buffered one (16 KiB), and needs the larger, not their sum. Every shader
    /// fits WebGPU's default 16 KiB.
    #[test]
    fn workgroup_memory_is_what_one_entry_point_uses() {
        let all = reflect_all().unwrap();
        let of = |n: &str| all.iter().find(|r| r.name == n).unwrap().workgroup_bytes;
        let (tile, bk) = (64, 16);
        assert_eq!(of("matmul"), 2 * 2 * bk * tile * 4);
        assert_eq!(of("fill"), 0);
        let default = wgpu::Limits::default().max_compute_workgroup_storage_size;
        for r in &all {
            assert!(
                r.workgroup_bytes <= default,
                "{}: {}",
                r.name,
                r.workgroup_bytes
            );
        }
    }
}
