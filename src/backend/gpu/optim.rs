//! Adam and EMA on the GPU (shaders/adam.wgsl, shaders/ema.wgsl): one dispatch each for all ranges,
//! the ranges in the uniform block.
use super::GpuBackend;
use crate::backend::optim::{check_adam, check_ema};
use crate::backend::{AdamParams, OptimOps, Range, View, MAX_RANGES};
use crate::Result;

/// Ranges as the shaders read them: `[r / 4][r % 4]`.
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct RangeTable {
    offs: [[u32; 4]; 4],
    lens: [[u32; 4]; 4],
    vals: [[f32; 4]; 4],
}

const _: () = assert!(MAX_RANGES == 16, "RangeTable holds 16 ranges");

impl RangeTable {
    fn new(ranges: &[Range], value: impl Fn(&Range) -> f32) -> Self {
        let mut t = RangeTable::default();
        for (r, range) in ranges.iter().enumerate() {
            t.offs[r / 4][r % 4] = range.off as u32;
            t.lens[r / 4][r % 4] = range.len as u32;
            t.vals[r / 4][r % 4] = value(range);
        }
        t
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct AdamUniform {
    n_ranges: u32,
    total: u32,
    p_off: u32,
    g_off: u32,
    m_off: u32,
    v_off: u32,
    b1: f32,
    b2: f32,
    eps: f32,
    bias_off: u32,
    _pad: [u32; 2],
    table: RangeTable,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct EmaUniform {
    n_ranges: u32,
    total: u32,
    on_off: u32,
    tg_off: u32,
    table: RangeTable,
}

impl OptimOps for GpuBackend {
    fn adam(
        &mut self,
        params: View,
        grads: View,
        m: View,
        v: View,
        ranges: &[Range],
        p: AdamParams,
        bias: View,
    ) -> Result<()> {
        let total = check_adam(params, grads, m, v, ranges, bias)?;
        let u = AdamUniform {
            n_ranges: ranges.len() as u32,
            total: total as u32,
            p_off: params.off as u32,
            g_off: grads.off as u32,
            m_off: m.off as u32,
            v_off: v.off as u32,
            b1: p.beta1,
            b2: p.beta2,
            eps: p.eps,
            bias_off: bias.off as u32,
            _pad: [0; 2],
            table: RangeTable::new(ranges, |r| r.value),
        };
        let g = self.groups_1d(total);
        self.dispatch(
            "adam::adam",
            bytemuck::bytes_of(&u),
            &[grads.buf, bias.buf, params.buf, m.buf, v.buf],
            g,
        )
    }

    fn ema(&mut self, online: View, target: View, ranges: &[Range]) -> Result<()> {
        let total = check_ema(online, target, ranges)?;
        let u = EmaUniform {
            n_ranges: ranges.len() as u32,
            total: total as u32,
            on_off: online.off as u32,
            tg_off: target.off as u32,
            table: RangeTable::new(ranges, |r| r.value),
        };
        let g = self.groups_1d(total);
        self.dispatch(
            "ema::ema",
            bytemuck::bytes_of(&u),
            &[online.buf, target.buf],
            g,
        )
    }
}
