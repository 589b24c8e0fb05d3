//! The uniform blocks against the shaders' `Params` structs, member by member (reflected by naga).
use super::{conv, linear, loss, nn, optim, peak, reduce, rl, FillParams, Uniform};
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
        layout::<conv::GemmParams>(),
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
            let file = super::SHADERS
                .iter()
                .find(|(n, _)| *n == sh)
                .unwrap_or_else(|| panic!("{sh}: not in super::SHADERS"))
                .1;
            let module = naga::front::wgsl::parse_str(&super::shader_source(sh, file)).unwrap();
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
    for (n, src) in super::SHADERS {
        if src.contains("var<uniform>") {
            assert!(
                covered.contains(n),
                "{n}: no uniform! block names this shader"
            );
        }
    }
}
