//! conv2d on the GPU: shaders/conv2d.wgsl (the direct kernels, and every software adapter; the bias gradient is
//! `sum_axes`) and shaders/conv2d_gemm.wgsl (the gemm kernels under GPU tuning: implicit GEMMs through workgroup
//! memory, the bias gradient in the weight gradient's pass).
use super::registry::Kernel;
use super::{GpuBackend, Tuning};
use crate::backend::{Axes, Conv2dBwd, Conv2dFwd, Conv2dOps, Conv2dShape, ReduceOps, View};
use crate::Result;

uniform! {
    struct Params for "conv2d" {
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
        nb: u32,
        relu: u32,
        _pad: [u32; 2],
    }
}

/// Pixels per row segment, invocations per workgroup, channels per invocation of the forward and
/// dx kernels, output channels per dw workgroup: given to conv2d.wgsl as constants of these names.
const SEG: usize = 8;
const WG: usize = 64;
const CH: usize = 8;
const DW_CH: usize = 4;
// The kernels unroll over these: 8 pixels as two vec4 of channels, 4 dw channels as one vec4.
const _: () = assert!(SEG == 8 && CH == 8 && DW_CH == 4);

/// The constants conv2d.wgsl is built with.
pub(super) const SHADER_CONSTS: &[(&str, u32)] = &[
    ("SEG", SEG as u32),
    ("WG", WG as u32),
    ("CH", CH as u32),
    ("DW_CH", DW_CH as u32),
];

fn params(s: Conv2dShape, src: View, wts: View, aux: View, dst: View, acc: bool) -> Params {
    Params {
        n: s.n as u32,
        c_in: s.c_in as u32,
        h: s.h as u32,
        w: s.w as u32,
        c_out: s.c_out as u32,
        ho: s.ho() as u32,
        wo: s.wo() as u32,
        stride: s.stride as u32,
        src_off: src.off as u32,
        wts_off: wts.off as u32,
        aux_off: aux.off as u32,
        dst_off: dst.off as u32,
        acc: acc as u32,
        step_b: 0,
        step_y: 0,
        step_x: 0,
        nb: s.n as u32,
        relu: 0,
        _pad: [0; 2],
    }
}

uniform! {
    struct GemmParams for "conv2d_gemm" {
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
        relu: u32,
        db_off: u32,
        slab: u32,
        per_split: u32,
        _pad: [u32; 3],
    }
}

/// conv2d_gemm.wgsl's tiles: pixels and channels per fwd/dx workgroup, input channels staged per
/// step (K = 9 of each), input channels and pixels per dw workgroup and chunk.
const TP: usize = 64;
const TC: usize = 32;
const CI_STEP: usize = 2;
const DW_CI: usize = 8;
const DW_PK: usize = 16;
// Its lane layouts: 16 x 4 lanes own 4 pixels x 8 channels (fwd, dx), 8 x 8 lanes own 4 channels
// of one input channel (dw), and DW_PK divides the workgroup.
const _: () = assert!(WG == 64 && TP == 64 && TC == 32 && DW_CI == 8 && WG.is_multiple_of(DW_PK));

/// The constants conv2d_gemm.wgsl is built with.
pub(super) const GEMM_CONSTS: &[(&str, u32)] = &[
    ("WG", WG as u32),
    ("TP", TP as u32),
    ("TC", TC as u32),
    ("CI_STEP", CI_STEP as u32),
    ("DW_CI", DW_CI as u32),
    ("DW_PK", DW_PK as u32),
];

fn gemm_params(s: Conv2dShape, src: View, wts: View, aux: View, dst: View) -> GemmParams {
    GemmParams {
        n: s.n as u32,
        c_in: s.c_in as u32,
        h: s.h as u32,
        w: s.w as u32,
        c_out: s.c_out as u32,
        ho: s.ho() as u32,
        wo: s.wo() as u32,
        stride: s.stride as u32,
        src_off: src.off as u32,
        wts_off: wts.off as u32,
        aux_off: aux.off as u32,
        dst_off: dst.off as u32,
        ..Default::default()
    }
}

/// Workgroups for `segs` row segments (`WG` per workgroup) by `channels` in tiles of `CH`.
fn seg_groups(segs: usize, channels: usize) -> [u32; 3] {
    [segs.div_ceil(WG) as u32, channels.div_ceil(CH) as u32, 1]
}

impl Conv2dOps for GpuBackend {
    fn conv2d_fwd(&mut self, p: Conv2dFwd) -> Result<()> {
        p.check()?;
        let Conv2dFwd {
            x,
            w,
            b,
            y,
            shape: s,
            relu,
        } = p;
        if self.gpu_kernels() {
            let p = GemmParams {
                relu: relu as u32,
                ..gemm_params(s, x, w, b, y)
            };
            let key = if s.stride == 1 {
                Kernel::Conv2dFwdGemmS1
            } else {
                Kernel::Conv2dFwdGemmS2
            };
            let px = s.n * s.ho() * s.wo();
            let groups = [px.div_ceil(TP) as u32, s.c_out.div_ceil(TC) as u32, 1];
            return self.dispatch(
                key,
                bytemuck::bytes_of(&p),
                &[x.buf, w.buf, b.buf, y.buf],
                groups,
            );
        }
        let mut p = params(s, x, w, b, y, false);
        p.relu = relu as u32;
        let key = if s.stride == 1 {
            Kernel::Conv2dFwdS1
        } else {
            Kernel::Conv2dFwdS2
        };
        let segs = s.n * s.ho() * s.wo().div_ceil(SEG);
        self.dispatch(
            key,
            bytemuck::bytes_of(&p),
            &[x.buf, w.buf, b.buf, y.buf],
            seg_groups(segs, s.c_out),
        )
    }

    fn conv2d_bwd(&mut self, p: Conv2dBwd) -> Result<()> {
        p.check()?;
        let Conv2dBwd {
            x,
            w,
            dy,
            dx,
            dw,
            db,
            shape: s,
            acc,
            mask,
        } = p;
        let gemm = self.gpu_kernels();
        if let Some(dx) = dx {
            self.conv2d_dx(s, w, dy, dx, mask)?;
        }
        // The GEMM weight gradient writes db in the same pass: into dw's buffer.
        if gemm && db.buf == dw.buf {
            return self.conv2d_dw_gemm(s, x, dy, dw, db, acc);
        }
        self.conv2d_dw_direct(s, x, dy, dw, acc)?;
        self.sum_axes(
            dy,
            db,
            Axes {
                outer: s.n,
                mid: s.c_out,
                inner: s.ho() * s.wo(),
            },
            1.0,
            acc,
        )
    }
}

impl GpuBackend {
    /// conv2d's input gradient into `dx` (overwritten), through `mask`'s ReLU if given.
    fn conv2d_dx(
        &mut self,
        s: Conv2dShape,
        w: View,
        dy: View,
        dx: View,
        mask: Option<View>,
    ) -> Result<()> {
        if self.gpu_kernels() && s.stride == 1 {
            let aux = mask.unwrap_or(dy);
            let p = GemmParams {
                relu: mask.is_some() as u32,
                ..gemm_params(s, dy, w, aux, dx)
            };
            let px = s.n * s.h * s.w;
            let groups = [px.div_ceil(TP) as u32, s.c_in.div_ceil(TC) as u32, 1];
            self.dispatch(
                Kernel::Conv2dDxGemmS1,
                bytemuck::bytes_of(&p),
                &[dy.buf, w.buf, aux.buf, dx.buf],
                groups,
            )?;
        } else {
            // The mask takes the aux binding; dx is overwritten.
            let mut p = params(s, dy, w, mask.unwrap_or(dy), dx, false);
            p.relu = mask.is_some() as u32;
            let (key, groups) = if s.stride == 1 {
                let segs = s.n * s.h * s.w.div_ceil(SEG);
                (Kernel::Conv2dDxS1, seg_groups(segs, s.c_in))
            } else {
                // Two pixels per invocation.
                let px = s.n * s.h * s.w;
                (Kernel::Conv2dDxS2, seg_groups(px.div_ceil(2), s.c_in))
            };
            self.dispatch(
                key,
                bytemuck::bytes_of(&p),
                &[dy.buf, w.buf, mask.unwrap_or(dy).buf, dx.buf],
                groups,
            )?;
        }
        Ok(())
    }

    /// The direct kernels' weight gradient (`acc`: add into dw), batch slabs split and summed.
    fn conv2d_dw_direct(
        &mut self,
        s: Conv2dShape,
        x: View,
        dy: View,
        dw: View,
        acc: bool,
    ) -> Result<()> {
        let splits = self.dw_splits(s);
        let nb = s.n.div_ceil(splits);
        let splits = s.n.div_ceil(nb);
        // Split partials go to scratch slabs, added into dw by a tree reduction afterwards.
        let (out, p_acc) = if splits > 1 {
            (self.scratch(splits * s.w_len())?.view(), false)
        } else {
            (dw, acc)
        };
        let mut p = params(s, x, x, dy, out, p_acc);
        p.nb = nb as u32;
        // The stride of 64 work items in (sample, row, segment) digits.
        let nseg = s.wo().div_ceil(SEG);
        let per_sample = s.ho() * nseg;
        let rem = WG % per_sample;
        p.step_b = (WG / per_sample) as u32;
        p.step_y = (rem / nseg) as u32;
        p.step_x = (rem % nseg) as u32;
        let key = if s.stride == 1 {
            Kernel::Conv2dDwS1
        } else {
            Kernel::Conv2dDwS2
        };
        self.dispatch(
            key,
            bytemuck::bytes_of(&p),
            &[x.buf, x.buf, dy.buf, out.buf],
            [s.c_in as u32, s.c_out.div_ceil(DW_CH) as u32, splits as u32],
        )?;
        if splits > 1 {
            let parts = out.slice(0, splits * s.w_len());
            self.sum_axes(
                parts,
                dw,
                Axes {
                    outer: splits,
                    mid: s.w_len(),
                    inner: 1,
                },
                1.0,
                acc,
            )?;
        }
        Ok(())
    }

    /// Batch splits of a conv2d_dw: one workgroup per (input channel, 4 output channels) is a
    /// few hundred for the encoder, too few to fill a GPU at batch 512, so the batch is cut
    /// into slabs until there are about 2048 workgroups (at least 4 samples each). On lavapipe,
    /// one split (two cores are full already). `PCR_CONV_DW_SPLITS=N` (read when the backend
    /// opens) or `set_dw_splits` overrides.
    pub fn dw_splits(&self, s: Conv2dShape) -> usize {
        if let Some(n) = self.dw_splits {
            return n.clamp(1, s.n.max(1));
        }
        if self.tuning() == Tuning::Software {
            return 1;
        }
        let groups = s.c_in * s.c_out.div_ceil(DW_CH);
        2048usize.div_ceil(groups.max(1)).min(s.n / 4).clamp(1, 64)
    }
}

impl GpuBackend {
    /// The gemm set's dw and db: the pixels cut into splits until there are about 2048 workgroups (at
    /// least 256 pixels each; `PCR_CONV_DW_SPLITS` or `set_dw_splits` overrides), each split's
    /// [dw | db] into a scratch slab, and one tree reduction into dw and db where db follows dw
    /// (a layer's gradients do); elsewhere one split, written in place.
    fn conv2d_dw_gemm(
        &mut self,
        s: Conv2dShape,
        x: View,
        dy: View,
        dw: View,
        db: View,
        acc: bool,
    ) -> Result<()> {
        let px = s.n * s.ho() * s.wo();
        let groups = s.c_in.div_ceil(DW_CI) * s.c_out.div_ceil(TC);
        let want = match self.dw_splits {
            Some(n) => n,
            None => 2048usize.div_ceil(groups).min(px / 256),
        };
        let adjacent = db.off == dw.off + s.w_len();
        let splits = if adjacent {
            want.clamp(1, px.max(1))
        } else {
            1
        };
        let per_split = px.div_ceil(splits);
        let splits = px.div_ceil(per_split);
        let slab = s.w_len() + s.c_out;
        let out = if splits > 1 {
            self.scratch(splits * slab)?.view()
        } else {
            dw
        };
        let p = GemmParams {
            acc: acc as u32,
            db_off: db.off as u32,
            slab: if splits > 1 { slab as u32 } else { 0 },
            per_split: per_split as u32,
            ..gemm_params(s, x, x, dy, out)
        };
        let key = if s.stride == 1 {
            Kernel::Conv2dDwGemmS1
        } else {
            Kernel::Conv2dDwGemmS2
        };
        self.dispatch(
            key,
            bytemuck::bytes_of(&p),
            &[x.buf, x.buf, dy.buf, out.buf],
            [
                s.c_in.div_ceil(DW_CI) as u32,
                s.c_out.div_ceil(TC) as u32,
                splits as u32,
            ],
        )?;
        if splits > 1 {
            let both = View {
                buf: dw.buf,
                off: dw.off,
                len: slab,
            };
            self.sum_axes(
                out.slice(0, splits * slab),
                both,
                Axes {
                    outer: splits,
                    mid: slab,
                    inner: 1,
                },
                1.0,
                acc,
            )?;
        }
        Ok(())
    }
}
