//! The shader table: each WGSL file of `shaders/`, the constants and snippets put before it, and
//! the final source every compiler receives.
use super::{conv, linear, rl, WG};

// The shader table: each file with the constants its op injects. The registry reflects and
// builds it; the ops own their numbers.
/// `SHADERS` and `SHADER_BINDINGS` from one list: each file's name and its storage bindings.
macro_rules! shader_files {
    ($($name:ident [$($binding:ident),*]),+ $(,)?) => {
        /// The shader files, by op name. Binding 0 of each is its uniform block; bindings 1.. are
        /// storage buffers, passed to `GpuBackend::dispatch` in binding order. A file may use
        /// constants that the Rust side of its op defines ([`shader_constants`]); they are put
        /// before its source.
        pub const SHADERS: &[(&str, &str)] = &[$((
            stringify!($name),
            include_str!(concat!("../../../shaders/", stringify!($name), ".wgsl")),
        )),+];
        /// Each file's storage bindings by name, in binding order (1..): the order its dispatches
        /// pass their buffers in. The registry refuses a shader whose reflected names differ.
        pub const SHADER_BINDINGS: &[(&str, &[&str])] =
            &[$((stringify!($name), &[$(stringify!($binding)),*])),+];
    };
}
shader_files!(
    fill[dst],
    peak[out],
    matmul[a, b, bias, c, a4, b4],
    reduce[x, out],
    conv2d[src, wts, aux, dst],
    conv2d_gemm[src, wts, aux, dst],
    relu[x, dy, out],
    tanh[x, dy, out],
    layernorm[x, gain, bias, mean, rstd, dy, out],
    concat[a, b, out],
    mse[pred, targ, out],
    cosine[pred, targ, out],
    infonce[src, out],
    policy[x, eps, act, dact, dlogp, y],
    qtarget[q1, q2, c, not_done, logp, log_alpha, y],
    adam[grads, bias, params, m, v],
    ema[online, target_],
    augment[frames, idx, offsets, y],
    gather[src, idx, out],
    sample[key, table, actions, rewards, y],
    temperature[logp, log_alpha, y],
);

/// The constants (name, value) a shader is built with, written once in Rust: the op's own u32
/// numbers, so a tile size lives in one place and the shader's array sizes are expressions of it,
/// and the f32s it shares with the CPU twin of its op.
pub struct ShaderConsts {
    pub u32s: &'static [(&'static str, u32)],
    pub f32s: &'static [(&'static str, f64)],
    /// The helper functions of `shaders/snippets/` it calls ([`SNIPPETS`]), each written once for
    /// every file that uses it, so every compiler sees one definition.
    pub snippets: &'static [&'static str],
}

impl ShaderConsts {
    /// A shader with no f32 to share and no snippet.
    const fn only_u32s(u32s: &'static [(&'static str, u32)]) -> Self {
        ShaderConsts {
            u32s,
            f32s: &[],
            snippets: &[],
        }
    }
}

/// The shared helpers, by name: `index` (`elem`, a 1-D kernel's element from its 2-D grid),
/// `tanh` (`tanh_s`), `rng` (`pcg` and `draw`, the host's `backend::rl::draw`).
pub const SNIPPETS: &[(&str, &str)] = &[
    (
        "index",
        include_str!("../../../shaders/snippets/index.wgsl"),
    ),
    ("tanh", include_str!("../../../shaders/snippets/tanh.wgsl")),
    ("rng", include_str!("../../../shaders/snippets/rng.wgsl")),
];

/// The 1-D kernels (every shader with no arm of its own below) are `WG` wide: their workgroup
/// size, their reduction trees and the index they rebuild from a 2-D grid (`groups_1d`,
/// `groups_rows`).
const ONE_D: ShaderConsts = ShaderConsts::only_u32s(&[("WG", WG)]);

/// Shader `name`'s constants, all of them in its one arm.
pub fn shader_constants(name: &str) -> ShaderConsts {
    use crate::backend::{loss::COSINE_EPS, LOG_STD_MAX, LOG_STD_MIN, SQUASH_EPS};
    match name {
        "conv2d" => ShaderConsts::only_u32s(conv::SHADER_CONSTS),
        "conv2d_gemm" => ShaderConsts::only_u32s(conv::GEMM_CONSTS),
        "matmul" => ShaderConsts::only_u32s(linear::SHADER_CONSTS),
        "sample" => ShaderConsts {
            snippets: &["index", "rng"],
            ..ShaderConsts::only_u32s(rl::SHADER_CONSTS)
        },
        "policy" => ShaderConsts {
            f32s: &[
                ("LOG_STD_MIN", LOG_STD_MIN as f64),
                ("LOG_STD_MAX", LOG_STD_MAX as f64),
                ("SQUASH_EPS", SQUASH_EPS),
            ],
            snippets: &["index", "tanh"],
            ..ONE_D
        },
        "tanh" => ShaderConsts {
            snippets: &["index", "tanh"],
            ..ONE_D
        },
        "qtarget" => ShaderConsts {
            snippets: &["index"],
            ..ONE_D
        },
        "cosine" => ShaderConsts {
            f32s: &[("COSINE_EPS", COSINE_EPS)],
            ..ONE_D
        },
        _ => ONE_D,
    }
}

/// Shader `name`'s source as compiled: its [`shader_constants`], f32s then u32s, then its
/// snippets, then the file.
pub fn shader_source(name: &str, file: &str) -> String {
    let consts = shader_constants(name);
    let mut s = String::new();
    for (k, v) in consts.f32s {
        // The f32 the CPU's f32 twin uses, printed exactly (as the f64 it widens to), so WGSL's
        // abstract-float literal converts to that same f32 with no second rounding.
        s.push_str(&format!("const {k}: f32 = {:?};\n", (*v as f32) as f64));
    }
    for (k, v) in consts.u32s {
        s.push_str(&format!("const {k}: u32 = {v}u;\n"));
    }
    for want in consts.snippets {
        let (_, text) = SNIPPETS
            .iter()
            .find(|(n, _)| n == want)
            .unwrap_or_else(|| panic!("shader {name}: no snippet '{want}' in SNIPPETS"));
        s.push_str(text);
    }
    s.push_str(file);
    s
}
