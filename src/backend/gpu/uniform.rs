//! The host side of the shaders' uniform blocks (the layout test is in `mod.rs`).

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
    /// The files of `gpu::SHADERS` whose `Params` this block is.
    const SHADERS: &'static [&'static str];
    /// (name, byte offset, Rust type) of each member.
    fn members() -> Vec<(&'static str, usize, &'static str)>;
}
