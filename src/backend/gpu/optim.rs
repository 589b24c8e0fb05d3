//! Adam and EMA on the GPU (shaders/adam.wgsl, shaders/ema.wgsl): one dispatch each for all ranges,
//! the ranges in the uniform block.
use super::registry::Kernel;
use super::GpuBackend;
use crate::backend::optim::{check_adam, check_ema};
use crate::backend::{AdamParams, AdamViews, OptimOps, Range, View, MAX_RANGES};
use crate::Result;

/// 16 values as the shaders read them: `[r / 4][r % 4]` (an array of 4 vec4s).
type Table<T> = [[T; 4]; 4];

const _: () = assert!(MAX_RANGES == 16, "the tables hold 16 ranges");

/// The ranges' offsets, lengths and values as tables.
fn range_tables(ranges: &[Range]) -> (Table<u32>, Table<u32>, Table<f32>) {
    let (mut offs, mut lens, mut vals) = <(Table<u32>, Table<u32>, Table<f32>)>::default();
    for (r, range) in ranges.iter().enumerate() {
        offs[r / 4][r % 4] = range.off as u32;
        lens[r / 4][r % 4] = range.len as u32;
        vals[r / 4][r % 4] = range.value;
    }
    (offs, lens, vals)
}

uniform! {
    struct AdamUniform for "adam" {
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
        offs: Table<u32>,
        lens: Table<u32>,
        lr: Table<f32>,
    }
}

uniform! {
    struct EmaUniform for "ema" {
        n_ranges: u32,
        total: u32,
        on_off: u32,
        tg_off: u32,
        offs: Table<u32>,
        lens: Table<u32>,
        tau: Table<f32>,
    }
}

impl OptimOps for GpuBackend {
    fn adam(&mut self, t: AdamViews, ranges: &[Range], p: AdamParams, bias: View) -> Result<()> {
        let AdamViews {
            params,
            grads,
            m,
            v,
        } = t;
        let total = check_adam(params, grads, m, v, ranges, bias)?;
        let (offs, lens, lr) = range_tables(ranges);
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
            offs,
            lens,
            lr,
        };
        let g = self.groups_1d(total);
        self.dispatch(
            Kernel::Adam,
            bytemuck::bytes_of(&u),
            &[grads.buf, bias.buf, params.buf, m.buf, v.buf],
            g,
        )
    }

    fn ema(&mut self, online: View, target: View, ranges: &[Range]) -> Result<()> {
        let total = check_ema(online, target, ranges)?;
        let (offs, lens, tau) = range_tables(ranges);
        let u = EmaUniform {
            n_ranges: ranges.len() as u32,
            total: total as u32,
            on_off: online.off as u32,
            tg_off: target.off as u32,
            offs,
            lens,
            tau,
        };
        let g = self.groups_1d(total);
        self.dispatch(
            Kernel::Ema,
            bytemuck::bytes_of(&u),
            &[online.buf, target.buf],
            g,
        )
    }
}
