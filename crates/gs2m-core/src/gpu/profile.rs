//! Per-pass GPU timings from timestamp queries, for benchmarks.
//!
//! A context opened with [`GpuContext::new_profiled`] (which needs `TIMESTAMP_QUERY`) writes a
//! timestamp at the start and end of every compute pass begun with [`GpuContext::begin_pass`];
//! [`GpuContext::take_timings`] resolves them into (pass label, milliseconds). Without a
//! profiler, `begin_pass` is a plain labelled pass, so kernels pay nothing.

use std::sync::Mutex;

use super::context::GpuContext;
use crate::error::{Error, Result};

/// Passes recorded between two `take_timings` calls at most (later ones are not timed).
const CAPACITY: u32 = 1024;

/// The query set and the labels of the passes it timed.
pub(crate) struct Profiler {
    set: wgpu::QuerySet,
    labels: Mutex<Vec<String>>,
}

impl Profiler {
    pub(crate) fn new(device: &wgpu::Device) -> Self {
        let set = device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("pass timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count: 2 * CAPACITY,
        });
        Self { set, labels: Mutex::new(Vec::new()) }
    }
}

impl GpuContext {
    /// Opens a device like [`GpuContext::new`] but with timestamp queries on every pass.
    pub fn new_profiled(choice: &super::AdapterChoice) -> Result<Self> {
        Self::open(choice, true, !super::context::portable_env())
    }

    /// Whether this context times its passes (opened with [`GpuContext::new_profiled`]).
    pub fn is_profiled(&self) -> bool {
        self.profiler.is_some()
    }

    /// Begins a compute pass labelled `label`, timed when this context profiles.
    pub fn begin_pass<'e>(&self, encoder: &'e mut wgpu::CommandEncoder, label: &str) -> wgpu::ComputePass<'e> {
        let writes = self.profiler.as_ref().and_then(|p| {
            let mut labels = p.labels.lock().ok()?;
            let i = labels.len() as u32;
            if i >= CAPACITY {
                return None;
            }
            labels.push(label.to_string());
            Some(wgpu::ComputePassTimestampWrites {
                query_set: &p.set,
                beginning_of_pass_write_index: Some(2 * i),
                end_of_pass_write_index: Some(2 * i + 1),
            })
        });
        encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(label), timestamp_writes: writes })
    }

    /// Milliseconds of every pass timed since the last call, in recording order (waits for the GPU).
    pub fn take_timings(&self) -> Result<Vec<(String, f64)>> {
        let Some(p) = &self.profiler else {
            return Err(Error::bad_input("profiling", "this context was not opened with GpuContext::new_profiled"));
        };
        let labels = std::mem::take(&mut *p.labels.lock().map_err(|_| Error::DeviceLost("profiler poisoned".into()))?);
        if labels.is_empty() {
            return Ok(Vec::new());
        }
        let count = 2 * labels.len() as u32;
        let resolved = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("timestamps"),
            size: 8 * count as u64,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.resolve_query_set(&p.set, 0..count, &resolved, 0);
        self.queue.submit([enc.finish()]);
        let ticks: Vec<u64> = self.read(&resolved, count as usize)?;
        let period = self.queue.get_timestamp_period() as f64;
        Ok(labels
            .into_iter()
            .enumerate()
            .map(|(i, l)| (l, ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * period * 1e-6))
            .collect())
    }
}
