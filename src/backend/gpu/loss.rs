//! loss ops on the GPU (shaders/mse.wgsl, cosine.wgsl, infonce.wgsl; InfoNCE's products go through
//! the matmul op).
use super::outputs_by_buffer;
use super::registry::Kernel;
use super::GpuBackend;
use crate::backend::loss::{check_cosine, check_mse_bwd, check_mse_fwd};
use crate::backend::{
    CosineBwd, Epilogue, InfoNceBwd, InfoNceFwd, LinearOps, LossOps, Matmul, MatmulShape, View,
};
use crate::Result;
use bytemuck::bytes_of;

uniform! {
    struct MseParams for "mse" {
        len: u32,
        p_off: u32,
        t_off: u32,
        out_off: u32,
        acc: u32,
        scale: f32,
        _pad: [u32; 2],
    }
}

uniform! {
    struct CosParams for "cosine" {
        n: u32,
        f: u32,
        p_off: u32,
        t_off: u32,
        out_off: u32,
        acc: u32,
        scale: f32,
        _pad: u32,
    }
}

uniform! {
    struct NceParams for "infonce" {
        n: u32,
        src_off: u32,
        prob_off: u32,
        loss_off: u32,
        dl_off: u32,
        mask: u32,
        scale: f32,
        _pad: u32,
    }
}

/// `c[m, n] = a[m, k] b[...]`, `b` stored `[n, k]` when `trans_b`, `a` stored `[k, m]` when `trans_a`.
fn shape(m: usize, n: usize, k: usize, trans_a: bool, trans_b: bool) -> MatmulShape {
    MatmulShape {
        m,
        n,
        k,
        trans_a,
        trans_b,
    }
}

impl LossOps for GpuBackend {
    fn mse_fwd(&mut self, p: View, t: View, loss: View) -> Result<()> {
        check_mse_fwd(p, t, loss)?;
        let pr = MseParams {
            len: p.len as u32,
            p_off: p.off as u32,
            t_off: t.off as u32,
            out_off: loss.off as u32,
            ..Default::default()
        };
        self.dispatch(
            Kernel::MseFwd,
            bytes_of(&pr),
            &[p.buf, t.buf, loss.buf],
            [1, 1, 1],
        )
    }

    fn mse_bwd(&mut self, p: View, t: View, scale: f32, dp: View, acc: bool) -> Result<()> {
        check_mse_bwd(p, t, dp)?;
        let pr = MseParams {
            len: p.len as u32,
            p_off: p.off as u32,
            t_off: t.off as u32,
            out_off: dp.off as u32,
            acc: acc as u32,
            scale,
            _pad: [0; 2],
        };
        let g = self.groups_1d(p.len);
        self.dispatch(Kernel::MseBwd, bytes_of(&pr), &[p.buf, t.buf, dp.buf], g)
    }

    fn cosine_fwd(&mut self, p: View, t: View, loss: View, n: usize, f: usize) -> Result<()> {
        check_cosine("cosine_fwd", p, t, ("loss", loss), 1, n, f)?;
        let pr = CosParams {
            n: n as u32,
            f: f as u32,
            p_off: p.off as u32,
            t_off: t.off as u32,
            out_off: loss.off as u32,
            ..Default::default()
        };
        self.dispatch(
            Kernel::CosineFwd,
            bytes_of(&pr),
            &[p.buf, t.buf, loss.buf],
            [1, 1, 1],
        )
    }

    fn cosine_bwd(&mut self, c: CosineBwd) -> Result<()> {
        c.check()?;
        let CosineBwd {
            p,
            t,
            scale,
            dp,
            n,
            f,
            acc,
        } = c;
        let pr = CosParams {
            n: n as u32,
            f: f as u32,
            p_off: p.off as u32,
            t_off: t.off as u32,
            out_off: dp.off as u32,
            acc: acc as u32,
            scale,
            _pad: 0,
        };
        let g = self.groups_rows(n);
        self.dispatch(Kernel::CosineBwd, bytes_of(&pr), &[p.buf, t.buf, dp.buf], g)
    }

    fn infonce_fwd(&mut self, p: InfoNceFwd) -> Result<()> {
        p.check()?;
        let InfoNceFwd {
            q,
            k,
            w,
            loss,
            scratch: s,
            n,
            f,
        } = p;
        self.matmul(Matmul {
            a: k,
            b: w,
            bias: None,
            c: s.kw,
            shape: shape(n, f, f, false, true),
            acc: false,
            epilogue: Epilogue::None,
        })?;
        // The logits wait in dlogits until the backward overwrites them.
        self.matmul(Matmul {
            a: q,
            b: s.kw,
            bias: None,
            c: s.dlogits,
            shape: shape(n, n, f, false, true),
            acc: false,
            epilogue: Epilogue::None,
        })?;
        for (out, mask) in outputs_by_buffer(&[(s.prob, 1), (loss, 2)]) {
            let pr = NceParams {
                n: n as u32,
                src_off: s.dlogits.off as u32,
                prob_off: s.prob.off as u32,
                loss_off: loss.off as u32,
                mask,
                ..Default::default()
            };
            self.dispatch(
                Kernel::SoftmaxXent,
                bytes_of(&pr),
                &[s.dlogits.buf, out],
                [1, 1, 1],
            )?;
        }
        Ok(())
    }

    fn infonce_bwd(&mut self, p: InfoNceBwd) -> Result<()> {
        p.check()?;
        let InfoNceBwd {
            q,
            k,
            scratch: s,
            scale,
            dq,
            dw,
            n,
            f,
            acc,
            ..
        } = p;
        let pr = NceParams {
            n: n as u32,
            src_off: s.prob.off as u32,
            dl_off: s.dlogits.off as u32,
            scale,
            ..Default::default()
        };
        let g = self.groups_1d(n * n);
        self.dispatch(
            Kernel::Dlogits,
            bytes_of(&pr),
            &[s.prob.buf, s.dlogits.buf],
            g,
        )?;
        self.matmul(Matmul {
            a: s.dlogits,
            b: s.kw,
            bias: None,
            c: dq,
            shape: shape(n, f, n, false, false),
            acc,
            epilogue: Epilogue::None,
        })?;
        self.matmul(Matmul {
            a: s.dlogits,
            b: k,
            bias: None,
            c: s.dlk,
            shape: shape(n, f, n, false, false),
            acc: false,
            epilogue: Epilogue::None,
        })?;
        self.matmul(Matmul {
            a: q,
            b: s.dlk,
            bias: None,
            c: dw,
            shape: shape(f, f, n, true, false),
            acc,
            epilogue: Epilogue::None,
        })
    }
}
