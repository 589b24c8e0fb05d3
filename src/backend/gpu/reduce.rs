//! Tree reductions on the GPU (shaders/reduce.wgsl).
use super::GpuBackend;
use crate::backend::{check_len, ReduceOps, View};
use crate::Result;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    outer: u32,
    mid: u32,
    inner: u32,
    acc: u32,
    x_off: u32,
    out_off: u32,
    scale: f32,
    _pad: u32,
}

/// Longest sum given to one invocation (a batch of 4096 rows).
const SERIAL_MAX: usize = 4096;

impl ReduceOps for GpuBackend {
    fn sum_axes(
        &mut self,
        x: View,
        out: View,
        outer: usize,
        mid: usize,
        inner: usize,
        scale: f32,
        acc: bool,
    ) -> Result<()> {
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
            _pad: 0,
        };
        // Short sums with many outputs: one invocation each. Otherwise one workgroup per output,
        // spread over x and y past the per-dimension limit.
        if outer * inner <= SERIAL_MAX && mid >= 64 {
            let g = self.groups_1d(mid);
            let bufs = [x.buf, out.buf];
            return self.dispatch("reduce::sum_axes_serial", bytemuck::bytes_of(&p), &bufs, g);
        }
        let groups = self.groups_rows(mid);
        self.dispatch(
            "reduce::sum_axes",
            bytemuck::bytes_of(&p),
            &[x.buf, out.buf],
            groups,
        )
    }
}
