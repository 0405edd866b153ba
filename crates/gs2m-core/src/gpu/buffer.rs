//! Buffer creation (checked against the device limits) and read-back.

use bytemuck::Pod;
use wgpu::util::DeviceExt;

use super::context::GpuContext;
use crate::error::{Error, Result};

/// Storage buffers are also copy sources and destinations (read-back, uploads, clears).
const STORAGE: wgpu::BufferUsages =
    wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_SRC).union(wgpu::BufferUsages::COPY_DST);

/// Bindings may not be empty: the smallest buffer holds one 16-byte element.
const MIN_BYTES: u64 = 16;

impl GpuContext {
    fn check_size(&self, what: &str, bytes: u64) -> Result<()> {
        let limit = self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size);
        if bytes > limit {
            return Err(Error::OutOfMemory { what: what.into(), bytes, limit, adapter: self.report.name.clone() });
        }
        Ok(())
    }

    fn scoped<T>(&self, what: &str, bytes: u64, make: impl FnOnce() -> T) -> Result<T> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let value = make();
        match pollster::block_on(scope.pop()) {
            None => Ok(value),
            Some(_) => {
                Err(Error::OutOfMemory { what: what.into(), bytes, limit: 0, adapter: self.report.name.clone() })
            }
        }
    }

    /// A storage buffer holding `data`.
    pub fn buffer_from<T: Pod>(&self, label: &str, data: &[T]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if (bytes.len() as u64) < MIN_BYTES {
            let mut padded = bytes.to_vec();
            padded.resize(MIN_BYTES as usize, 0);
            return self.buffer_from(label, &padded);
        }
        self.check_size(label, bytes.len() as u64)?;
        self.scoped(label, bytes.len() as u64, || {
            self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage: STORAGE,
            })
        })
    }

    /// The buffer `make` builds, built on the first call with this `key` and shared by later ones
    /// (a handle to the same buffer), so it must never be written after `make`.
    pub(crate) fn cached_buffer(
        &self,
        key: &'static str,
        make: impl FnOnce() -> Result<wgpu::Buffer>,
    ) -> Result<wgpu::Buffer> {
        if let Some(b) = self.constants.lock().ok().and_then(|m| m.get(key).cloned()) {
            return Ok(b);
        }
        let b = make()?;
        if let Ok(mut map) = self.constants.lock() {
            map.insert(key, b.clone());
        }
        Ok(b)
    }

    /// A zero-filled storage buffer of `count` elements of `T`.
    pub fn buffer_zeroed<T: Pod>(&self, label: &str, count: usize) -> Result<wgpu::Buffer> {
        let bytes = ((count * std::mem::size_of::<T>()) as u64).max(MIN_BYTES).next_multiple_of(4);
        self.check_size(label, bytes)?;
        self.scoped(label, bytes, || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: bytes,
                usage: STORAGE,
                mapped_at_creation: false,
            })
        })
    }

    /// A buffer holding one `#[repr(C)]` parameter block, which kernels bind as
    /// `var<storage, read>`: no kernel reads a uniform buffer (see `kernel::reflect`).
    pub fn params<T: Pod>(&self, label: &str, value: &T) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::bytes_of(value),
            usage: wgpu::BufferUsages::STORAGE,
        })
    }

    /// Reads the first `count` elements of `buffer` back to the host (waits for the GPU).
    pub fn read<T: Pod>(&self, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<T>> {
        self.read_slice(buffer, 0, count)
    }

    /// Reads elements `start..start + count` of `buffer` back to the host (waits for the GPU).
    pub fn read_slice<T: Pod>(&self, buffer: &wgpu::Buffer, start: usize, count: usize) -> Result<Vec<T>> {
        let size = std::mem::size_of::<T>();
        let offset = (start * size) as u64;
        let bytes = (count * size) as u64;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read-back"),
            size: bytes.next_multiple_of(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(buffer, offset, &staging, 0, Some(bytes.next_multiple_of(4)));
        self.queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.finish("read-back")?;
        rx.recv()
            .map_err(|e| Error::DeviceLost(e.to_string()))?
            .map_err(|e| Error::DeviceLost(format!("mapping a read-back buffer failed: {e}")))?;
        let view = staging.get_mapped_range(..).map_err(|e| Error::DeviceLost(e.to_string()))?;
        let out = bytemuck::pod_collect_to_vec::<u8, T>(&view[..bytes as usize]);
        drop(view);
        staging.unmap();
        Ok(out)
    }

    /// Reads a whole buffer as `T`s.
    pub fn read_all<T: Pod>(&self, buffer: &wgpu::Buffer) -> Result<Vec<T>> {
        self.read(buffer, buffer.size() as usize / std::mem::size_of::<T>())
    }
}
