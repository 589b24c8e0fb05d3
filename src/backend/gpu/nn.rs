//! nn ops on the GPU (shaders/relu.wgsl, tanh.wgsl, layernorm.wgsl, concat.wgsl).
use super::registry::Kernel;
use super::{outputs_by_buffer, GpuBackend};
use crate::backend::nn::{check_concat, check_eltwise, check_gather_rows, check_split};
use crate::backend::{Buf, Cols, LayerNormBwd, LayerNormFwd, NnOps, View, LAYERNORM_EPS};
use crate::Result;
use bytemuck::bytes_of;

impl GpuBackend {
    /// relu/tanh: `out = f(x)` or `out (+)= g(x, dy)`.
    fn eltwise(
        &mut self,
        key: Kernel,
        x: View,
        dy: Option<View>,
        out: View,
        acc: bool,
    ) -> Result<()> {
        let p = EwParams {
            len: out.len as u32,
            x_off: x.off as u32,
            dy_off: dy.map_or(0, |v| v.off as u32),
            out_off: out.off as u32,
            acc: acc as u32,
            _pad: [0; 3],
        };
        let dyb = dy.map_or(x.buf, |v| v.buf);
        let g = self.groups_1d(out.len);
        self.dispatch(key, bytes_of(&p), &[x.buf, dyb, out.buf], g)
    }
}

uniform! {
    /// relu.wgsl and tanh.wgsl share this layout.
    struct EwParams for "relu", "tanh" {
        len: u32,
        x_off: u32,
        dy_off: u32,
        out_off: u32,
        acc: u32,
        _pad: [u32; 3],
    }
}

uniform! {
    struct GatherParams for "gather" {
        n: u32,
        d: u32,
        rows: u32,
        src_off: u32,
        idx_off: u32,
        out_off: u32,
        _pad: [u32; 2],
    }
}

uniform! {
    struct LnParams for "layernorm" {
        n: u32,
        f: u32,
        x_off: u32,
        gain_off: u32,
        bias_off: u32,
        mean_off: u32,
        rstd_off: u32,
        dy_off: u32,
        y_off: u32,
        dx_off: u32,
        dg_off: u32,
        db_off: u32,
        mask: u32,
        acc: u32,
        eps: f32,
        _pad: u32,
    }
}

uniform! {
    struct CatParams for "concat" {
        n: u32,
        fa: u32,
        fb: u32,
        a_off: u32,
        b_off: u32,
        out_off: u32,
        acc: u32,
        col0: u32,
        width: u32,
        _pad: [u32; 3],
    }
}

impl NnOps for GpuBackend {
    fn gather_rows(&mut self, src: View, idx: View, out: View, d: usize) -> Result<()> {
        let rows = check_gather_rows(src, idx, out, d)?;
        let p = GatherParams {
            n: idx.len as u32,
            d: d as u32,
            rows: rows as u32,
            src_off: src.off as u32,
            idx_off: idx.off as u32,
            out_off: out.off as u32,
            _pad: [0; 2],
        };
        let g = self.groups_1d(out.len);
        self.dispatch(
            Kernel::GatherRows,
            bytes_of(&p),
            &[src.buf, idx.buf, out.buf],
            g,
        )
    }

    fn relu_fwd(&mut self, x: View, y: View) -> Result<()> {
        check_eltwise("relu_fwd", &[("x", x)], ("y", y))?;
        self.eltwise(Kernel::ReluFwd, x, None, y, false)
    }

    fn relu_bwd(&mut self, y: View, dy: View, dx: View, acc: bool) -> Result<()> {
        check_eltwise("relu_bwd", &[("y", y), ("dy", dy)], ("dx", dx))?;
        self.eltwise(Kernel::ReluBwd, y, Some(dy), dx, acc)
    }

    fn tanh_fwd(&mut self, x: View, y: View) -> Result<()> {
        check_eltwise("tanh_fwd", &[("x", x)], ("y", y))?;
        self.eltwise(Kernel::TanhFwd, x, None, y, false)
    }

    fn tanh_bwd(&mut self, y: View, dy: View, dx: View, acc: bool) -> Result<()> {
        check_eltwise("tanh_bwd", &[("y", y), ("dy", dy)], ("dx", dx))?;
        self.eltwise(Kernel::TanhBwd, y, Some(dy), dx, acc)
    }

    fn layernorm_fwd(&mut self, p: LayerNormFwd) -> Result<()> {
        p.check()?;
        let LayerNormFwd {
            x,
            gain,
            bias,
            y,
            mean,
            rstd,
            n,
            f,
        } = p;
        let groups = self.groups_rows(n);
        for (out, mask) in outputs_by_buffer(&[(y, 1), (mean, 2), (rstd, 4)]) {
            let p = LnParams {
                n: n as u32,
                f: f as u32,
                x_off: x.off as u32,
                gain_off: gain.off as u32,
                bias_off: bias.off as u32,
                mean_off: mean.off as u32,
                rstd_off: rstd.off as u32,
                y_off: y.off as u32,
                mask,
                eps: LAYERNORM_EPS,
                ..Default::default()
            };
            // mean, rstd and dy are not read here: x fills their slots.
            let bufs = [x.buf, gain.buf, bias.buf, x.buf, x.buf, x.buf, out];
            self.dispatch(Kernel::LayernormFwd, bytes_of(&p), &bufs, groups)?;
        }
        Ok(())
    }

    fn layernorm_bwd(&mut self, p: LayerNormBwd) -> Result<()> {
        p.check()?;
        let LayerNormBwd {
            x,
            gain,
            mean,
            rstd,
            dy,
            dx,
            dgain,
            dbias,
            n,
            f,
            acc,
        } = p;
        let base = LnParams {
            n: n as u32,
            f: f as u32,
            x_off: x.off as u32,
            gain_off: gain.off as u32,
            mean_off: mean.off as u32,
            rstd_off: rstd.off as u32,
            dy_off: dy.off as u32,
            dx_off: dx.off as u32,
            dg_off: dgain.off as u32,
            db_off: dbias.off as u32,
            acc: acc as u32,
            eps: LAYERNORM_EPS,
            ..Default::default()
        };
        // bias is not read by the backward: x fills its slot.
        let ins = [x.buf, gain.buf, x.buf, mean.buf, rstd.buf, dy.buf];
        let bufs = |out: Buf| {
            let mut b = ins.to_vec();
            b.push(out);
            b
        };
        let rows = self.groups_rows(n);
        self.dispatch(Kernel::LayernormBwdDx, bytes_of(&base), &bufs(dx.buf), rows)?;
        let cols = self.groups_rows(f);
        for (out, mask) in outputs_by_buffer(&[(dgain, 1), (dbias, 2)]) {
            let p = LnParams { mask, ..base };
            self.dispatch(Kernel::LayernormBwdParam, bytes_of(&p), &bufs(out), cols)?;
        }
        Ok(())
    }

    fn concat(&mut self, a: View, b: View, out: View, c: Cols) -> Result<()> {
        check_concat(a, b, out, c)?;
        let Cols { n, fa, fb } = c;
        let p = CatParams {
            n: n as u32,
            fa: fa as u32,
            fb: fb as u32,
            a_off: a.off as u32,
            b_off: b.off as u32,
            out_off: out.off as u32,
            ..Default::default()
        };
        let g = self.groups_1d(out.len);
        self.dispatch(Kernel::Concat, bytes_of(&p), &[a.buf, b.buf, out.buf], g)
    }

    fn split(
        &mut self,
        src: View,
        a: Option<View>,
        b: Option<View>,
        c: Cols,
        acc: bool,
    ) -> Result<()> {
        check_split(src, a, b, c)?;
        let Cols { n, fa, fb } = c;
        for (dst, col0, width) in [(a, 0, fa), (b, fa, fb)] {
            let Some(dst) = dst else { continue };
            let p = CatParams {
                n: n as u32,
                fa: fa as u32,
                fb: fb as u32,
                a_off: src.off as u32,
                out_off: dst.off as u32,
                acc: acc as u32,
                col0: col0 as u32,
                width: width as u32,
                ..Default::default()
            };
            let g = self.groups_1d(n * width);
            self.dispatch(Kernel::Split, bytes_of(&p), &[src.buf, src.buf, dst.buf], g)?;
        }
        Ok(())
    }
}
