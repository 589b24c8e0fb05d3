//! Recording: dispatches are recorded with their uniform blocks and submitted together by
//! `flush`, each block in a content-addressed slot of one uniform arena.
use super::registry::Kernel;
use super::{GpuBackend, Recorded, UNIFORM_SLOT, UNIFORM_SLOTS, WG};
use crate::backend::Buf;
use crate::{Error, Result};

impl GpuBackend {
    /// Records one dispatch of `key` ("file::entry") with `params` as its uniform block and `bufs` as
    /// bindings 1.. in order.
    pub(crate) fn dispatch(
        &mut self,
        kernel: Kernel,
        params: &[u8],
        bufs: &[Buf],
        groups: [u32; 3],
    ) -> Result<()> {
        let op: &'static str = "dispatch";
        let key = kernel.key();
        let pipeline = self.registry.pipeline(kernel);
        let file = &self.registry.files[self.registry.pipelines[pipeline].file];
        crate::error::ensure(op, file.slots.len() == bufs.len() + 1, || {
            format!(
                "{key} binds {} storage buffers, {} given",
                file.slots.len() - 1,
                bufs.len()
            )
        })?;
        crate::error::ensure(op, params.len() <= UNIFORM_SLOT, || {
            format!("{key}: uniform block of {} bytes", params.len())
        })?;
        let maxg = self.limits.max_compute_workgroups_per_dimension;
        for g in groups {
            if g > maxg {
                return Err(Error::Limit {
                    op: "dispatch",
                    what: "workgroups per dimension",
                    need: g as u64,
                    limit: maxg as u64,
                });
            }
        }
        if groups.contains(&0) {
            return Ok(());
        }
        let uniform_off = self.uniform_bytes.len();
        self.uniform_bytes.extend_from_slice(params);
        // Each block takes a whole 256-byte slot (the dynamic-offset alignment), zero-padded.
        self.uniform_bytes.resize(uniform_off + UNIFORM_SLOT, 0);
        self.dispatches += 1;
        self.pending.push(Recorded {
            pipeline,
            uniform_off,
            bufs: bufs.iter().map(|b| b.id).collect(),
            groups,
        });
        Ok(())
    }

    /// Workgroups for `threads` invocations of a `WG`-wide kernel, spread over x and y when x alone
    /// would pass the per-dimension limit. Kernels rebuild the index as `gid.x + gid.y * nwg.x * WG`.
    pub(crate) fn groups_1d(&self, threads: usize) -> [u32; 3] {
        let wgs = threads.div_ceil(WG as usize) as u64;
        let maxg = self.limits.max_compute_workgroups_per_dimension as u64;
        if wgs <= maxg {
            [wgs as u32, 1, 1]
        } else {
            let y = wgs.div_ceil(maxg);
            [wgs.div_ceil(y) as u32, y as u32, 1]
        }
    }

    /// One workgroup per row (or column), spread over x and y past the per-dimension limit; kernels
    /// rebuild the index as `wg.x + wg.y * nwg.x`.
    pub(crate) fn groups_rows(&self, rows: usize) -> [u32; 3] {
        let maxg = self.limits.max_compute_workgroups_per_dimension as usize;
        let y = rows.div_ceil(maxg).max(1);
        [rows.div_ceil(y) as u32, y as u32, 1]
    }

    /// Submits everything recorded so far.
    pub fn flush(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        if self.slots_used as usize + self.pending.len() > UNIFORM_SLOTS as usize {
            self.slot_of.clear();
            self.slots_used = 0;
        }
        let pending = std::mem::take(&mut self.pending);
        let mut offsets = Vec::with_capacity(pending.len());
        for r in &pending {
            let block = &self.uniform_bytes[r.uniform_off..r.uniform_off + UNIFORM_SLOT];
            let slot = match self.slot_of.get(block) {
                Some(&s) => s,
                None => {
                    let s = self.slots_used;
                    self.slots_used += 1;
                    self.queue
                        .write_buffer(&self.uniform, s as u64 * UNIFORM_SLOT as u64, block);
                    // The dispatches' parameters are host-to-device traffic too.
                    self.bytes_up += UNIFORM_SLOT as u64;
                    self.slot_of.insert(block.to_vec(), s);
                    s
                }
            };
            offsets.push(slot * UNIFORM_SLOT as u32);
            self.ensure_bind_group(r.pipeline, &r.bufs);
        }
        let groups: Vec<&wgpu::BindGroup> = pending
            .iter()
            .map(|r| {
                let file = self.registry.pipelines[r.pipeline].file;
                &self.bind_groups[&(file, r.bufs.clone())]
            })
            .collect();
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        let n = pending.len();
        let query = if self.profiling {
            let qs = self.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: None,
                ty: wgpu::QueryType::Timestamp,
                count: 2 * n as u32,
            });
            Some(qs)
        } else {
            None
        };
        if let Some(qs) = &query {
            for (i, (r, bg)) in pending.iter().zip(&groups).enumerate() {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: None,
                    timestamp_writes: Some(wgpu::ComputePassTimestampWrites {
                        query_set: qs,
                        beginning_of_pass_write_index: Some(2 * i as u32),
                        end_of_pass_write_index: Some(2 * i as u32 + 1),
                    }),
                });
                pass.set_pipeline(&self.registry.pipelines[r.pipeline].pipeline);
                pass.set_bind_group(0, *bg, &[offsets[i]]);
                pass.dispatch_workgroups(r.groups[0], r.groups[1], r.groups[2]);
            }
        } else {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: None,
                timestamp_writes: None,
            });
            for ((r, bg), off) in pending.iter().zip(&groups).zip(&offsets) {
                pass.set_pipeline(&self.registry.pipelines[r.pipeline].pipeline);
                pass.set_bind_group(0, *bg, &[*off]);
                pass.dispatch_workgroups(r.groups[0], r.groups[1], r.groups[2]);
            }
        }
        let resolved = query.as_ref().map(|qs| {
            let bytes = 16 * n as u64;
            let resolve = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: None,
                size: bytes,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            let staging = self.staging(bytes);
            enc.resolve_query_set(qs, 0..2 * n as u32, &resolve, 0);
            enc.copy_buffer_to_buffer(&resolve, 0, &staging, 0, bytes);
            staging
        });
        self.queue.submit(Some(enc.finish()));
        self.uniform_bytes.clear();
        if let Some(staging) = resolved {
            self.add_profile(&pending, &staging)?;
        }
        self.check_errors()
    }
}

impl GpuBackend {
    /// The bind group of `pipeline`'s file over `bufs` (binding 0 the uniform slot), made once.
    fn ensure_bind_group(&mut self, pipeline: usize, bufs: &[u32]) {
        let file = self.registry.pipelines[pipeline].file;
        let key = (file, bufs.to_vec());
        if !self.bind_groups.contains_key(&key) {
            let layout = &self.registry.files[file].layout;
            let mut entries = vec![wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &self.uniform,
                    offset: 0,
                    size: std::num::NonZeroU64::new(UNIFORM_SLOT as u64),
                }),
            }];
            for (i, &id) in bufs.iter().enumerate() {
                entries.push(wgpu::BindGroupEntry {
                    binding: i as u32 + 1,
                    resource: self.bufs[id as usize].0.as_entire_binding(),
                });
            }
            let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout,
                entries: &entries,
            });
            self.bind_groups.insert(key, bg);
        }
    }

    /// Adds the timestamps resolved into `staging` to the per-pipeline profile.
    fn add_profile(&mut self, pending: &[Recorded], staging: &wgpu::Buffer) -> Result<()> {
        let ticks: Vec<u64> = bytemuck::cast_slice(&self.map_read(staging)?).to_vec();
        let period = self.queue.get_timestamp_period() as f64;
        for (i, r) in pending.iter().enumerate() {
            let dt = ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * period / 1e6;
            let e = self
                .profile
                .entry(self.registry.pipelines[r.pipeline].key.clone())
                .or_default();
            e.calls += 1;
            e.total_ms += dt;
        }
        Ok(())
    }
}
