//! Tree reductions on the GPU (shaders/reduce.wgsl).
use super::registry::Kernel;
use super::{GpuBackend, Tuning};
use crate::backend::{check_len, Axes, ReduceOps, View};
use crate::Result;

uniform! {
    struct Params for "reduce" {
        outer: u32,
        mid: u32,
        inner: u32,
        acc: u32,
        x_off: u32,
        out_off: u32,
        scale: f32,
        os: u32,
    }
}

/// Longest sum given to one invocation (a batch of 4096 rows).
const SERIAL_MAX: usize = 4096;

impl ReduceOps for GpuBackend {
    fn sum_axes(&mut self, x: View, out: View, axes: Axes, scale: f32, acc: bool) -> Result<()> {
        let Axes { outer, mid, inner } = axes;
        check_len("sum_axes", "x", x, outer * mid * inner)?;
        check_len("sum_axes", "out", out, mid)?;
        crate::error::ensure("sum_axes", x.buf != out.buf, || {
            "the output shares a buffer with the input".into()
        })?;
        let p = Params {
            outer: outer as u32,
            mid: mid as u32,
            inner: inner as u32,
            acc: acc as u32,
            x_off: x.off as u32,
            out_off: out.off as u32,
            scale,
            os: outer as u32,
        };
        // Short sums with many outputs: one invocation each. Otherwise one workgroup per output,
        // spread over x and y past the per-dimension limit.
        if outer * inner <= SERIAL_MAX && mid >= 64 {
            let g = self.groups_1d(mid);
            let bufs = [x.buf, out.buf];
            return self.dispatch(Kernel::SumAxesSerial, bytemuck::bytes_of(&p), &bufs, g);
        }
        let splits = self.reduce_splits(outer, mid, inner);
        self.sum_split(x, out, p, splits)
    }
}

impl GpuBackend {
    /// The workgroup-per-output sum with `outer` cut into `splits`.
    fn sum_split(&mut self, x: View, out: View, p: Params, splits: usize) -> Result<()> {
        let (outer, mid) = (p.outer as usize, p.mid as usize);
        let [gx, gy, _] = self.groups_rows(mid);
        let os = outer.div_ceil(splits);
        let splits = outer.div_ceil(os).max(1);
        if splits == 1 {
            return self.dispatch(
                Kernel::SumAxes,
                bytemuck::bytes_of(&p),
                &[x.buf, out.buf],
                [gx, gy, 1],
            );
        }
        // Each split's sums into its slab of the reduction scratch, then the slabs into out.
        let slabs = self.reduce_scratch(splits * mid)?.slice(0, splits * mid);
        let p1 = Params {
            acc: 0,
            out_off: 0,
            scale: 1.0,
            os: os as u32,
            ..p
        };
        self.dispatch(
            Kernel::SumAxes,
            bytemuck::bytes_of(&p1),
            &[x.buf, slabs.buf],
            [gx, gy, splits as u32],
        )?;
        // The slabs are few: one unsplit pass (never into the scratch it reads).
        let p2 = Params {
            outer: splits as u32,
            inner: 1,
            x_off: 0,
            os: splits as u32,
            ..p
        };
        self.sum_split(slabs, out, p2, 1)
    }

    /// Splits of `outer` for a workgroup-per-output sum: few outputs over long sums (conv bias
    /// gradients: 32 outputs of 512 x 2601 at batch 512) would leave most of a GPU idle, so they
    /// take about 512 workgroups, each summing at least 16k elements. One on lavapipe, whose two
    /// cores are busy either way. `set_reduce_splits` overrides.
    pub fn reduce_splits(&self, outer: usize, mid: usize, inner: usize) -> usize {
        if let Some(n) = self.reduce_splits {
            return n.clamp(1, outer.max(1));
        }
        if self.tuning() == Tuning::Software {
            return 1;
        }
        let by_work = (outer * inner / (16 << 10)).max(1);
        512usize.div_ceil(mid.max(1)).min(by_work).min(outer).max(1)
    }
}
