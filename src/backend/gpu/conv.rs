//! conv2d on the GPU (shaders/conv2d.wgsl); the bias gradient is `sum_axes`.
use super::GpuBackend;
use crate::backend::conv::{check_conv2d_bwd, check_conv2d_fwd};
use crate::backend::{Conv2dOps, Conv2dShape, ReduceOps, View};
use crate::Result;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    c_in: u32,
    h: u32,
    w: u32,
    c_out: u32,
    ho: u32,
    wo: u32,
    stride: u32,
    src_off: u32,
    wts_off: u32,
    aux_off: u32,
    dst_off: u32,
    acc: u32,
    step_b: u32,
    step_y: u32,
    step_x: u32,
}

/// Pixels and channels one workgroup of conv2d_fwd / conv2d_dx covers.
const PIX_TILE: usize = 128;
const CH_TILE: usize = 8;
/// Output channels per conv2d_dw workgroup, and its invocations (the pixel stride).
const DW_CH: usize = 4;
const DW_WG: usize = 64;

fn params(s: Conv2dShape, src: View, wts: View, aux: View, dst: View, acc: bool) -> Params {
    let (ho, wo) = (s.ho(), s.wo());
    let rem = DW_WG % (ho * wo);
    Params {
        n: s.n as u32,
        c_in: s.c_in as u32,
        h: s.h as u32,
        w: s.w as u32,
        c_out: s.c_out as u32,
        ho: ho as u32,
        wo: wo as u32,
        stride: s.stride as u32,
        src_off: src.off as u32,
        wts_off: wts.off as u32,
        aux_off: aux.off as u32,
        dst_off: dst.off as u32,
        acc: acc as u32,
        step_b: (DW_WG / (ho * wo)) as u32,
        step_y: (rem / wo) as u32,
        step_x: (rem % wo) as u32,
    }
}

impl Conv2dOps for GpuBackend {
    fn conv2d_fwd(&mut self, x: View, w: View, b: View, y: View, s: Conv2dShape) -> Result<()> {
        check_conv2d_fwd(x, w, b, y, s)?;
        let p = params(s, x, w, b, y, false);
        let npix = s.n * s.ho() * s.wo();
        let groups = [
            npix.div_ceil(PIX_TILE) as u32,
            s.c_out.div_ceil(CH_TILE) as u32,
            1,
        ];
        self.dispatch(
            "conv2d::conv2d_fwd",
            bytemuck::bytes_of(&p),
            &[x.buf, w.buf, b.buf, y.buf],
            groups,
        )
    }

    fn conv2d_bwd(
        &mut self,
        x: View,
        w: View,
        dy: View,
        dx: Option<View>,
        dw: View,
        db: View,
        s: Conv2dShape,
        acc: bool,
    ) -> Result<()> {
        check_conv2d_bwd(x, w, dy, dx, dw, db, s)?;
        if let Some(dx) = dx {
            let p = params(s, dy, w, dy, dx, acc);
            let groups = [
                (s.n * s.h * s.w).div_ceil(PIX_TILE) as u32,
                s.c_in.div_ceil(CH_TILE) as u32,
                1,
            ];
            self.dispatch(
                "conv2d::conv2d_dx",
                bytemuck::bytes_of(&p),
                &[dy.buf, w.buf, dy.buf, dx.buf],
                groups,
            )?;
        }
        let p = params(s, x, x, dy, dw, acc);
        let groups = [s.c_in as u32, s.c_out.div_ceil(DW_CH) as u32, 1];
        self.dispatch(
            "conv2d::conv2d_dw",
            bytemuck::bytes_of(&p),
            &[x.buf, x.buf, dy.buf, dw.buf],
            groups,
        )?;
        self.sum_axes(dy, db, s.n, s.c_out, s.ho() * s.wo(), 1.0, acc)
    }
}
