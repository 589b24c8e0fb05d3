//! Transfers: reads through a staging buffer, writes through the queue, both after a flush so
//! they are ordered with the recorded dispatches.
use super::GpuBackend;
use crate::backend::View;
use crate::{Error, Result};

impl GpuBackend {
    pub(super) fn staging(&self, bytes: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("staging"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    pub(super) fn map_read(&self, staging: &wgpu::Buffer) -> Result<Vec<u8>> {
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(e.to_string()))?;
        rx.recv()
            .map_err(|e| Error::Gpu(e.to_string()))?
            .map_err(|e| Error::Gpu(e.to_string()))?;
        let out = slice
            .get_mapped_range()
            .map_err(|e| Error::Gpu(e.to_string()))?
            .to_vec();
        staging.unmap();
        Ok(out)
    }

    pub(super) fn read_bytes(&mut self, src: View) -> Result<Vec<u8>> {
        self.flush()?;
        let bytes = 4 * src.len as u64;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let staging = self.staging(bytes);
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        enc.copy_buffer_to_buffer(self.raw(src.buf), 4 * src.off as u64, &staging, 0, bytes);
        self.queue.submit(Some(enc.finish()));
        let out = self.map_read(&staging)?;
        self.bytes_down += bytes;
        self.check_errors()?;
        Ok(out)
    }

    pub(super) fn write_bytes(&mut self, dst: View, bytes: &[u8]) -> Result<()> {
        crate::error::ensure("write", bytes.len() == 4 * dst.len, || {
            format!("{} values into a view of {}", bytes.len() / 4, dst.len)
        })?;
        // write_buffer lands before the next submission's commands: flush what was recorded first so
        // the write is ordered after it.
        self.flush()?;
        if !bytes.is_empty() {
            self.queue
                .write_buffer(&self.bufs[dst.buf.id as usize].0, 4 * dst.off as u64, bytes);
            self.bytes_up += bytes.len() as u64;
        }
        Ok(())
    }
}
