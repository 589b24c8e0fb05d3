//! Every shader module through the compilers a user's GPU would use, without that GPU
//! (docs/portability.md): naga's MSL (Metal) and HLSL (DX12) back ends with the options wgpu 30
//! gives them, naga's SPIR-V checked by `spirv-val` at the Vulkan targets wgpu emits for, and
//! Dawn's Tint (a second WGSL compiler) through the npm package `webgpu`.
use naga::back::{hlsl, msl, spv};
use naga::proc::{BoundsCheckPolicies, BoundsCheckPolicy};
use naga::valid::{Capabilities, ModuleInfo, ValidationFlags, Validator};
use pcr_gpu::backend::gpu::registry::{reflect_all, Reflected, Slot};
use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "../test-support/mod.rs"]
mod support;
use support::cli::bin;
use support::dirs::tmp_dir as tmp;

/// The bounds checks wgpu asks of every back end where the device has no robustness feature.
const RESTRICT: BoundsCheckPolicies = BoundsCheckPolicies {
    index: BoundsCheckPolicy::Restrict,
    buffer: BoundsCheckPolicy::Restrict,
    image_load: BoundsCheckPolicy::Restrict,
    binding_array: BoundsCheckPolicy::Unchecked,
};

/// A module parsed and validated as wgpu-core does for a device with no optional features:
/// every check, no capability beyond the base ones.
fn validated(r: &Reflected) -> (naga::Module, ModuleInfo) {
    let module = naga::front::wgsl::parse_str(&r.source)
        .unwrap_or_else(|e| panic!("{}: {}", r.name, e.emit_to_string(&r.source)));
    let info = Validator::new(ValidationFlags::all(), Capabilities::empty())
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}: {}", r.name, e.emit_to_string(&r.source)));
    (module, info)
}

/// A pipeline layout as the registry builds it ([`Reflected::slots`]): group 0, binding i, each
/// slot a uniform block, read-only storage or read-write storage.
struct Layout(Vec<(naga::ResourceBinding, Slot)>);

impl Layout {
    fn of(r: &Reflected) -> Layout {
        let binding = |i: usize| naga::ResourceBinding {
            group: 0,
            binding: i as u32,
        };
        Layout(
            r.slots
                .iter()
                .enumerate()
                .map(|(i, &s)| (binding(i), s))
                .collect(),
        )
    }
}

/// Every entry point's name, for the back ends' per-entry results.
fn entry_names(module: &naga::Module) -> Vec<String> {
    module.entry_points.iter().map(|e| e.name.clone()).collect()
}

/// `text` if the back end wrote every entry point, else each one it could not write, named: the
/// back ends report those per entry point, not as an error of the call.
fn every_entry<T, E: std::fmt::Debug>(
    module: &naga::Module,
    text: String,
    results: &[Result<T, E>],
) -> Result<String, String> {
    let bad: Vec<String> = entry_names(module)
        .iter()
        .zip(results)
        .filter_map(|(n, r)| r.as_ref().err().map(|e| format!("{n}: {e:?}")))
        .collect();
    if bad.is_empty() {
        Ok(text)
    } else {
        Err(bad.join("; "))
    }
}

/// MSL as wgpu-hal's Metal back end writes it: buffers in binding order (one counter per stage),
/// the sizes buffer after them, bounds checks restricted, workgroup memory zeroed.
fn to_msl(
    module: &naga::Module,
    info: &ModuleInfo,
    layout: &Layout,
    lang: (u8, u8),
) -> Result<String, String> {
    let mut per_entry = msl::EntryPointResourceMap::new();
    for name in entry_names(module) {
        let mut resources = msl::BindingMap::new();
        for (i, (binding, slot)) in layout.0.iter().enumerate() {
            resources.insert(
                *binding,
                msl::BindTarget {
                    buffer: Some(i as u8),
                    mutable: *slot == Slot::StorageReadWrite,
                    ..Default::default()
                },
            );
        }
        let sizes_buffer = Some(layout.0.len() as u8);
        per_entry.insert(
            name,
            msl::EntryPointResources {
                resources,
                sizes_buffer,
                ..Default::default()
            },
        );
    }
    let options = msl::Options {
        lang_version: lang,
        per_entry_point_map: per_entry,
        fake_missing_bindings: false,
        bounds_check_policies: RESTRICT,
        zero_initialize_workgroup_memory: true,
        force_loop_bounding: true,
        ..Default::default()
    };
    let (text, tinfo) = msl::write_string(module, info, &options, &msl::PipelineOptions::default())
        .map_err(|e| format!("{e:?}"))?;
    every_entry(module, text, &tinfo.entry_point_names)
}

/// HLSL as wgpu-hal's DX12 back end writes it: the uniform block at b0, read-only storage at
/// t0.., read-write storage at u0.., the special constants (num_workgroups) at the next CBV.
fn to_hlsl(
    module: &naga::Module,
    info: &ModuleInfo,
    layout: &Layout,
    model: hlsl::ShaderModel,
) -> Result<String, String> {
    let mut binding_map = hlsl::BindingMap::new();
    let (mut cbv, mut srv, mut uav) = (0u32, 0u32, 0u32);
    for &(binding, slot) in &layout.0 {
        let counter = match slot {
            Slot::Uniform => &mut cbv,
            Slot::StorageReadWrite => &mut uav,
            Slot::StorageRead => &mut srv,
        };
        binding_map.insert(
            binding,
            hlsl::BindTarget {
                space: 0,
                register: *counter,
                binding_array_size: None,
                dynamic_storage_buffer_offsets_index: None,
                restrict_indexing: true,
            },
        );
        *counter += 1;
    }
    let options = hlsl::Options {
        shader_model: model,
        binding_map,
        fake_missing_bindings: false,
        special_constants_binding: Some(hlsl::BindTarget {
            space: 0,
            register: cbv,
            binding_array_size: None,
            dynamic_storage_buffer_offsets_index: None,
            restrict_indexing: false,
        }),
        zero_initialize_workgroup_memory: true,
        restrict_indexing: true,
        force_loop_bounding: true,
        ..Default::default()
    };
    let mut text = String::new();
    let reflection = hlsl::Writer::new(&mut text, &options, &hlsl::PipelineOptions::default())
        .write(module, info, None)
        .map_err(|e| format!("{e:?}"))?;
    every_entry(module, text, &reflection.entry_point_names)
}

#[test]
fn every_module_translates_to_msl_and_hlsl() {
    let mut failures = Vec::new();
    let mut count = 0;
    for r in reflect_all().unwrap() {
        let (module, info) = validated(&r);
        let layout = Layout::of(&r);
        // macOS 10.15's MSL 2.2 (the oldest wgpu's Metal back end meets in practice) and macOS
        // 15's 3.2; FXC's shader model 5.1 and DXC's 6.7, the two wgpu picks between.
        for lang in [(2, 2), (3, 2)] {
            match to_msl(&module, &info, &layout, lang) {
                Ok(text) => assert!(text.contains("kernel void"), "{}: no kernel in MSL", r.name),
                Err(e) => failures.push(format!("{} MSL {lang:?}: {e}", r.name)),
            }
        }
        for model in [hlsl::ShaderModel::V5_1, hlsl::ShaderModel::V6_7] {
            match to_hlsl(&module, &info, &layout, model) {
                Ok(text) => assert!(
                    text.contains("[numthreads("),
                    "{}: no kernel in HLSL",
                    r.name
                ),
                Err(e) => failures.push(format!("{} HLSL {model:?}: {e}", r.name)),
            }
        }
        count += module.entry_points.len();
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert_eq!(count, 49, "every compute entry point of every module");
}

/// The translation checks fail where wgpu would: a back end reports an entry point it cannot
/// write in its per-entry-point results, not as an error of the call, so a check that looked
/// only at the call's result would pass a module none of whose kernels translate. Here the layout
/// lacks the module's last binding, as a layout that disagreed with its shader would.
#[test]
fn a_binding_missing_from_the_layout_fails_both_translations() {
    let r = reflect_all()
        .unwrap()
        .into_iter()
        .find(|r| r.name == "mse")
        .unwrap();
    let (module, info) = validated(&r);
    let mut short = Layout::of(&r);
    short.0.pop();
    let msl = to_msl(&module, &info, &short, (3, 2)).unwrap_err();
    assert!(msl.contains("mse_fwd") && msl.contains("mse_bwd"), "{msl}");
    let hlsl = to_hlsl(&module, &info, &short, hlsl::ShaderModel::V6_7).unwrap_err();
    assert!(
        hlsl.contains("mse_fwd") && hlsl.contains("MissingBinding"),
        "{hlsl}"
    );
}

/// `spirv-val`, from Debian's spirv-tools (scripts/setup installs it).
fn spirv_val() -> PathBuf {
    let p = PathBuf::from("/usr/bin/spirv-val");
    assert!(
        p.exists(),
        "spirv-val not found: run scripts/setup (it installs spirv-tools)"
    );
    p
}

#[test]
fn every_entry_points_spirv_passes_spirv_val() {
    let dir = tmp("spirv");
    let val = spirv_val();
    let mut failures = Vec::new();
    let mut count = 0;
    for r in reflect_all().unwrap() {
        let (module, info) = validated(&r);
        // wgpu's choice by the device's Vulkan version: SPIR-V 1.0 for Vulkan 1.0, 1.6 for 1.3.
        for (lang, env) in [((1, 0), "vulkan1.0"), ((1, 6), "vulkan1.3")] {
            let options = spv::Options {
                lang_version: lang,
                flags: spv::WriterFlags::empty(),
                // Set = group, binding = binding: the layout wgpu builds for these shaders.
                fake_missing_bindings: true,
                bounds_check_policies: RESTRICT,
                ..Default::default()
            };
            for ep in &module.entry_points {
                let pipeline = spv::PipelineOptions {
                    shader_stage: naga::ShaderStage::Compute,
                    entry_point: ep.name.clone(),
                };
                let words = match spv::write_vec(&module, &info, &options, Some(&pipeline)) {
                    Ok(w) => w,
                    Err(e) => {
                        failures.push(format!("{}::{} SPIR-V {lang:?}: {e:?}", r.name, ep.name));
                        continue;
                    }
                };
                let path = dir.join(format!("{}-{}-{}.spv", r.name, ep.name, env));
                std::fs::write(&path, bytemuck::cast_slice::<u32, u8>(&words)).unwrap();
                let o = Command::new(&val)
                    .args(["--target-env", env])
                    .arg(&path)
                    .output()
                    .unwrap();
                if !o.status.success() {
                    let msg = String::from_utf8_lossy(&o.stderr).to_string()
                        + &String::from_utf8_lossy(&o.stdout);
                    failures.push(format!("{}::{} ({env}): {}", r.name, ep.name, msg.trim()));
                }
                count += 1;
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert_eq!(count, 2 * 49);
}

/// `scripts/tint-setup`'s folder (the npm package `webgpu`).
fn tint_dir(root: &Path) -> PathBuf {
    let o = Command::new(root.join("scripts/tint-setup"))
        .output()
        .unwrap();
    let said = |b: &[u8]| String::from_utf8_lossy(b).trim().to_string();
    assert!(
        o.status.success(),
        "scripts/tint-setup: {}",
        said(&o.stderr)
    );
    PathBuf::from(said(&o.stdout))
}

#[test]
fn tint_compiles_every_module_pcr_gpu_shaders_writes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = tmp("tint").join("shaders");
    let o = bin().args(["shaders", "--out"]).arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(
        said.contains("21 shader modules, 49 compute entry points"),
        "{said}"
    );
    let tint = tint_dir(root);
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("shaders.json")).unwrap()).unwrap();
    let files: Vec<&str> = index
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["file"].as_str().unwrap())
        .collect();
    assert_eq!(files.len(), 21);
    let mut failures = Vec::new();
    for f in files {
        // One process per file: one process over every file hung here.
        let check = || {
            Command::new("timeout")
                .args(["120", "node"])
                .arg(root.join("scripts/tint-check.mjs"))
                .arg(out.join(f))
                .env("TINT_DIR", &tint)
                .output()
                .unwrap()
        };
        let mut o = check();
        // node has died from a signal with nothing said, once in a loaded CI run (matmul.wgsl,
        // which passed before and after): a crash, not a verdict, so it gets one more try. A
        // refusal exits with a code and its message, and is never retried.
        if o.status.code().is_none() && o.stdout.is_empty() {
            o = check();
        }
        let said =
            String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
        if !o.status.success() || !said.starts_with(&format!("PASS {f}")) {
            failures.push(format!("{f} (exit {:?}): {}", o.status.code(), said.trim()));
        }
    }
    assert!(
        failures.is_empty(),
        "Tint refused:\n{}",
        failures.join("\n")
    );
}

/// Tint holds WGSL to rules naga 30 does not check: a barrier under a condition that differs
/// between invocations (WGSL's uniformity analysis) is refused by Tint, as Chrome and Dawn would
/// refuse the shader, while naga accepts it. The check names the file, line and Tint's message.
#[test]
fn tint_refuses_a_barrier_in_non_uniform_control_flow_that_naga_accepts() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tmp("tint-bad");
    let source = "@group(0) @binding(0) var<storage, read_write> out: array<f32>;\n\
                  var<workgroup> tile: array<f32, 64>;\n\
                  @compute @workgroup_size(64)\n\
                  fn k(@builtin(local_invocation_index) li: u32) {\n    \
                  tile[li] = f32(li);\n    \
                  if (out[li] > 0.0) {\n        \
                  workgroupBarrier();\n    \
                  }\n    \
                  out[li] = tile[63u - li];\n\
                  }\n";
    let module = naga::front::wgsl::parse_str(source).unwrap();
    Validator::new(ValidationFlags::all(), Capabilities::all())
        .validate(&module)
        .expect("naga accepts it");
    std::fs::write(dir.join("bad.wgsl"), source).unwrap();
    std::fs::write(
        dir.join("shaders.json"),
        r#"[{"file": "bad.wgsl", "entries": ["k"]}]"#,
    )
    .unwrap();
    let o = Command::new("node")
        .arg(root.join("scripts/tint-check.mjs"))
        .arg(dir.join("bad.wgsl"))
        .env("TINT_DIR", tint_dir(root))
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{said}");
    assert!(said.starts_with("FAIL bad.wgsl:7:"), "{said}");
    assert!(said.contains("uniform control flow"), "{said}");
}
