//! SAC's ops on the GPU (shaders/policy.wgsl, shaders/qtarget.wgsl, shaders/augment.wgsl,
//! shaders/sample.wgsl, shaders/temperature.wgsl).
use super::registry::Kernel;
use super::{outputs_by_buffer, GpuBackend, Tuning, WG};
use crate::backend::rl::{check_augment, check_min2_fwd, check_randint, check_randn};
use crate::backend::{
    stream, AugmentMode, AugmentShape, FrameChunks, Min2Bwd, PolicyBwd, PolicyFwd, RlOps,
    SampleBatch, Squash, TdTarget, Temperature, View,
};
use crate::{Error, Result};

/// sample.wgsl's constants: its workgroup size and the streams of its draws.
pub(super) const SHADER_CONSTS: &[(&str, u32)] = &[
    ("WG", WG),
    ("STREAM_TRANSITION", stream::TRANSITION),
    ("STREAM_OFFSETS_OBS", stream::OFFSETS_OBS),
    ("STREAM_OFFSETS_NEXT", stream::OFFSETS_NEXT),
];

uniform! {
    struct PolicyParams for "policy" {
        n: u32,
        a: u32,
        mask: u32,
        acc: u32,
        x_off: u32,
        eps_off: u32,
        act_off: u32,
        dact_off: u32,
        dlogp_off: u32,
        y_act: u32,
        y_logp: u32,
        y_mean: u32,
        y_dx: u32,
        exact: u32,
        _pad: [u32; 2],
    }
}

uniform! {
    struct QParams for "qtarget" {
        n: u32,
        mask: u32,
        acc: u32,
        _p0: u32,
        q1_off: u32,
        q2_off: u32,
        c_off: u32,
        nd_off: u32,
        logp_off: u32,
        la_off: u32,
        y_off: u32,
        y2_off: u32,
        discount: f32,
        _pad: [u32; 3],
    }
}

uniform! {
    struct AugmentParams for "augment" {
        n: u32,
        stack: u32,
        channels: u32,
        src: u32,
        out: u32,
        mode: u32,
        first: u32,
        span: u32,
        nframes: u32,
        plane: u32,
        fr_off: u32,
        idx_off: u32,
        ofs_off: u32,
        out_off: u32,
        max_ofs: u32,
        stride: u32,
    }
}

uniform! {
    /// sample.wgsl's uniform block (sample_batch and randn).
    struct SampleParams for "sample" {
        key_off: u32,
        cap: u32,
        _p0: u32,
        n: u32,
        stack: u32,
        a: u32,
        max_off: u32,
        same: u32,
        mask: u32,
        table_off: u32,
        act_off: u32,
        rew_off: u32,
        y_io: u32,
        y_in: u32,
        y_oo: u32,
        y_on: u32,
        y_act: u32,
        y_rew: u32,
        stream: u32,
        len: u32,
        y_out: u32,
        _pad: [u32; 3],
    }
}

uniform! {
    struct TemperatureParams for "temperature" {
        n: u32,
        mask: u32,
        lp_off: u32,
        la_off: u32,
        y_dlogp: u32,
        y_dla: u32,
        y_ent: u32,
        target_entropy: f32,
    }
}

/// Element indices the kernels form in u32.
fn fits_u32(op: &'static str, what: &'static str, n: usize) -> Result<()> {
    if n > u32::MAX as usize {
        return Err(Error::Limit {
            op,
            what,
            need: n as u64,
            limit: u32::MAX as u64,
        });
    }
    Ok(())
}

impl RlOps for GpuBackend {
    fn policy_fwd(&mut self, p: PolicyFwd) -> Result<()> {
        p.check()?;
        let PolicyFwd {
            x,
            eps,
            action,
            logp,
            mean_action,
            n,
            a,
            squash,
        } = p;
        let base = PolicyParams {
            n: n as u32,
            a: a as u32,
            x_off: x.off as u32,
            eps_off: eps.off as u32,
            y_act: action.off as u32,
            y_logp: logp.off as u32,
            y_mean: mean_action.off as u32,
            exact: (squash == Squash::Exact) as u32,
            ..Default::default()
        };
        let g = self.groups_1d(n);
        for (buf, mask) in outputs_by_buffer(&[(action, 1), (logp, 2), (mean_action, 4)]) {
            let p = PolicyParams { mask, ..base };
            self.dispatch(
                Kernel::PolicyFwd,
                bytemuck::bytes_of(&p),
                &[x.buf, eps.buf, x.buf, x.buf, x.buf, buf],
                g,
            )?;
        }
        Ok(())
    }

    fn policy_bwd(&mut self, p: PolicyBwd) -> Result<()> {
        p.check()?;
        let PolicyBwd {
            x,
            eps,
            action,
            daction,
            dlogp,
            dx,
            n,
            a,
            acc,
            squash,
        } = p;
        let p = PolicyParams {
            n: n as u32,
            a: a as u32,
            acc: acc as u32,
            x_off: x.off as u32,
            eps_off: eps.off as u32,
            act_off: action.off as u32,
            dact_off: daction.off as u32,
            dlogp_off: dlogp.off as u32,
            y_dx: dx.off as u32,
            exact: (squash == Squash::Exact) as u32,
            ..Default::default()
        };
        let g = self.groups_1d(n);
        self.dispatch(
            Kernel::PolicyBwd,
            bytemuck::bytes_of(&p),
            &[x.buf, eps.buf, action.buf, daction.buf, dlogp.buf, dx.buf],
            g,
        )
    }

    fn min2_fwd(&mut self, q1: View, q2: View, out: View) -> Result<()> {
        check_min2_fwd(q1, q2, out)?;
        let p = QParams {
            n: q1.len as u32,
            q1_off: q1.off as u32,
            q2_off: q2.off as u32,
            y_off: out.off as u32,
            ..Default::default()
        };
        let g = self.groups_1d(q1.len);
        self.dispatch(
            Kernel::Min2Fwd,
            bytemuck::bytes_of(&p),
            &[q1.buf, q2.buf, q1.buf, q1.buf, q1.buf, q1.buf, out.buf],
            g,
        )
    }

    fn min2_bwd(&mut self, p: Min2Bwd) -> Result<()> {
        p.check()?;
        let Min2Bwd {
            q1,
            q2,
            dout,
            dq1,
            dq2,
            acc,
        } = p;
        let base = QParams {
            n: q1.len as u32,
            acc: acc as u32,
            q1_off: q1.off as u32,
            q2_off: q2.off as u32,
            c_off: dout.off as u32,
            y_off: dq1.off as u32,
            y2_off: dq2.off as u32,
            ..Default::default()
        };
        let g = self.groups_1d(q1.len);
        for (buf, mask) in outputs_by_buffer(&[(dq1, 1), (dq2, 2)]) {
            let p = QParams { mask, ..base };
            self.dispatch(
                Kernel::Min2Bwd,
                bytemuck::bytes_of(&p),
                &[q1.buf, q2.buf, dout.buf, q1.buf, q1.buf, q1.buf, buf],
                g,
            )?;
        }
        Ok(())
    }

    fn td_target(&mut self, p: TdTarget) -> Result<()> {
        p.check()?;
        let TdTarget {
            r,
            not_done,
            q1,
            q2,
            logp,
            log_alpha,
            y,
            discount,
        } = p;
        let p = QParams {
            n: r.len as u32,
            q1_off: q1.off as u32,
            q2_off: q2.off as u32,
            c_off: r.off as u32,
            nd_off: not_done.off as u32,
            logp_off: logp.off as u32,
            la_off: log_alpha.off as u32,
            y_off: y.off as u32,
            discount,
            ..Default::default()
        };
        let g = self.groups_1d(r.len);
        self.dispatch(
            Kernel::TdTarget,
            bytemuck::bytes_of(&p),
            &[
                q1.buf,
                q2.buf,
                r.buf,
                not_done.buf,
                logp.buf,
                log_alpha.buf,
                y.buf,
            ],
            g,
        )
    }

    fn augment(
        &mut self,
        frames: FrameChunks,
        idx: View,
        offsets: View,
        out: View,
        s: AugmentShape,
    ) -> Result<()> {
        let counts = check_augment(frames, idx, offsets, out, s)?;
        // Output indices are u32 in the kernel, as are byte addresses within a chunk.
        fits_u32("augment", "output elements", out.off + s.out_len())?;
        let plane = s.channels * s.out * s.out;
        let rows = s.n * s.stack;
        let maxg = self.limits.max_compute_workgroups_per_dimension as usize;
        let gy = rows.clamp(1, maxg);
        // Workgroups per row: on a software adapter each costs ~1 us to launch even when its row
        // belongs to another chunk, so one, looping; on a GPU enough for ~8 elements a lane.
        let per_row = match self.tuning() {
            Tuning::Software => 1,
            Tuning::Gpu => plane.div_ceil(8 * WG as usize),
        };
        let groups = [per_row as u32, gy as u32, rows.div_ceil(gy) as u32];
        let last = frames.chunks.len() - 1;
        for (c, (v, &nframes)) in frames.chunks.iter().zip(&counts).enumerate() {
            fits_u32("augment", "frames chunk bytes", 4 * v.len)?;
            fits_u32("augment", "frames chunk elements", v.off + v.len)?;
            let first = frames.first(c);
            fits_u32("augment", "first frame id of a chunk", first)?;
            // The last chunk takes every id from its first on, so that an id past the store
            // reads as zeros rather than leaving its plane unwritten.
            // span: the chunk's ids after its first (its frames - 1, or all ids for the last).
            let span = if c == last {
                u32::MAX - first as u32
            } else {
                (frames.per_chunk - 1).min(u32::MAX as usize) as u32
            };
            let p = AugmentParams {
                n: s.n as u32,
                stack: s.stack as u32,
                channels: s.channels as u32,
                src: s.src as u32,
                out: s.out as u32,
                mode: match s.mode {
                    AugmentMode::Crop => 0,
                    AugmentMode::Translate => 1,
                    AugmentMode::Shift => 2,
                },
                first: first as u32,
                span,
                nframes: nframes as u32,
                plane: plane as u32,
                fr_off: v.off as u32,
                idx_off: idx.off as u32,
                ofs_off: offsets.off as u32,
                out_off: out.off as u32,
                max_ofs: s.max_offset() as u32,
                stride: 4 * s.frame_words() as u32,
            };
            self.dispatch(
                Kernel::Augment,
                bytemuck::bytes_of(&p),
                &[v.buf, idx.buf, offsets.buf, out.buf],
                groups,
            )?;
        }
        Ok(())
    }

    fn sample_batch(&mut self, p: SampleBatch) -> Result<()> {
        p.check()?;
        let SampleBatch {
            key,
            table,
            actions,
            rewards,
            idx_obs,
            idx_next,
            offs_obs,
            offs_next,
            act_out,
            rew_out,
            shape: s,
        } = p;
        // Table rows and gathered actions are indexed in u32 (view offset included).
        fits_u32("sample_batch", "table elements", table.off + table.len)?;
        fits_u32("sample_batch", "action elements", actions.off + actions.len)?;
        fits_u32(
            "sample_batch",
            "output elements",
            2 * s.n + s.n * (s.stack + s.a),
        )?;
        let base = SampleParams {
            key_off: key.off as u32,
            cap: rewards.len as u32,
            n: s.n as u32,
            stack: s.stack as u32,
            a: s.a as u32,
            max_off: s.max_off,
            same: s.same_offsets as u32,
            table_off: table.off as u32,
            act_off: actions.off as u32,
            rew_off: rewards.off as u32,
            y_io: idx_obs.off as u32,
            y_in: idx_next.off as u32,
            y_oo: offs_obs.off as u32,
            y_on: offs_next.off as u32,
            y_act: act_out.off as u32,
            y_rew: rew_out.off as u32,
            ..Default::default()
        };
        let g = self.groups_1d(s.n);
        let outs = [
            (idx_obs, 1),
            (idx_next, 2),
            (offs_obs, 4),
            (offs_next, 8),
            (act_out, 16),
            (rew_out, 32),
        ];
        for (buf, mask) in outputs_by_buffer(&outs) {
            let p = SampleParams { mask, ..base };
            self.dispatch(
                Kernel::SampleBatch,
                bytemuck::bytes_of(&p),
                &[key.buf, table.buf, actions.buf, rewards.buf, buf],
                g,
            )?;
        }
        Ok(())
    }

    fn randn(&mut self, key: View, stream: u32, out: View) -> Result<()> {
        check_randn(key, out)?;
        // Draws 2j and 2j + 1 are u32.
        fits_u32("randn", "2 x elements", 2 * out.len)?;
        self.elementwise_draw(Kernel::Randn, key, stream, out, 0)
    }

    fn randint(&mut self, key: View, stream: u32, out: View, range: u32) -> Result<()> {
        check_randint(key, out, range)?;
        fits_u32("randint", "elements", out.len)?;
        // The shader takes max_off = range - 1, as the batch's offsets do.
        self.elementwise_draw(Kernel::Randint, key, stream, out, range - 1)
    }

    fn temperature(&mut self, p: Temperature) -> Result<()> {
        p.check()?;
        let Temperature {
            logp,
            log_alpha,
            target_entropy,
            dlogp,
            dlog_alpha,
            entropy,
        } = p;
        fits_u32("temperature", "logp elements", logp.len)?;
        let base = TemperatureParams {
            n: logp.len as u32,
            lp_off: logp.off as u32,
            la_off: log_alpha.off as u32,
            y_dlogp: dlogp.off as u32,
            y_dla: dlog_alpha.off as u32,
            y_ent: entropy.off as u32,
            target_entropy,
            ..Default::default()
        };
        for (buf, mask) in outputs_by_buffer(&[(dlogp, 1), (dlog_alpha, 2), (entropy, 4)]) {
            let p = TemperatureParams { mask, ..base };
            self.dispatch(
                Kernel::Temperature,
                bytemuck::bytes_of(&p),
                &[logp.buf, log_alpha.buf, buf],
                [1, 1, 1],
            )?;
        }
        Ok(())
    }
}

impl GpuBackend {
    /// One of sample.wgsl's per-element draws (randn, randint) into `out`, one invocation each.
    fn elementwise_draw(
        &mut self,
        kernel: Kernel,
        key: View,
        stream: u32,
        out: View,
        max_off: u32,
    ) -> Result<()> {
        let p = SampleParams {
            key_off: key.off as u32,
            stream,
            len: out.len as u32,
            y_out: out.off as u32,
            max_off,
            ..Default::default()
        };
        // These read nothing; sample.wgsl's input slots take the backend's scratch buffer.
        let dummy = self.scratch(1)?;
        let g = self.groups_1d(out.len);
        self.dispatch(
            kernel,
            bytemuck::bytes_of(&p),
            &[key.buf, dummy, dummy, dummy, out.buf],
            g,
        )
    }
}
