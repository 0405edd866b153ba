//! The fused volume's layout: an axis-aligned box of cubic voxels, cut into dense chunks.
//!
//! **Voxel convention (used everywhere in `mesh`):** a voxel is a *sample point at its centre*.
//! Voxel `(i, j, k)` (global index) sits at `origin + (index + 0.5) · voxel_size`, so the voxels
//! tile the box `[origin, origin + dims · voxel_size]` and the outermost samples lie half a voxel
//! inside it. Marching-cubes cells have voxel centres as corners: cell `(i, j, k)` spans voxels
//! `(i..=i+1, j..=j+1, k..=k+1)`, so a volume of `dims` voxels has `dims − 1` cells per axis.
//!
//! **Chunks.** The volume is processed as dense chunks of at most `C³` voxels. Along each axis chunk
//! `n` starts at voxel `n · (C − 1)` and holds `min(C, dims − start)` voxels, so two neighbours
//! share one voxel layer. Every cell then lies in exactly one chunk, and the marching cubes of the
//! chunks, joined on global edge ids, form the same mesh as one chunk over the whole volume.
//!
//! **Arrays** are stored x fastest, then y, then z: local voxel `(x, y, z)` is element
//! `x + dims[0] · (y + dims[1] · z)`.

use super::invalid;
use crate::error::Result;

/// Bytes one voxel takes in a [`TsdfChunk`]: tsdf `f32` + weight `f32` + colour `3 × f32` +
/// colour weight `f32`.
pub const BYTES_PER_VOXEL: u64 = 24;
/// Default chunk edge `C` in voxels of the CPU path (a 128³ chunk takes 48 MiB).
pub const DEFAULT_CHUNK_SIZE: usize = 128;
/// Default truncation distance, in voxels, when none is given.
pub const DEFAULT_TRUNCATION_VOXELS: f64 = 4.0;

/// An axis-aligned voxel volume: where it is, how fine, how big, and the TSDF truncation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VolumeSpec {
    /// World position of the volume's minimum corner (not of the first voxel centre).
    pub origin: [f64; 3],
    /// Edge length of one cubic voxel, in world units.
    pub voxel_size: f64,
    /// Number of voxels along x, y, z.
    pub dims: [usize; 3],
    /// Truncation distance of the signed distance, in world units (Open3D's `sdf_trunc`).
    pub truncation: f64,
}

/// The voxel range of one chunk: global index of its first voxel and its size, overlap included.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkRegion {
    /// Global voxel index of the chunk's first voxel.
    pub offset: [usize; 3],
    /// Number of voxels along x, y, z (at most the chunk size).
    pub dims: [usize; 3],
}

/// Iterator over the chunks of a volume, x fastest, then y, then z (see [`VolumeSpec::chunks`]).
#[derive(Clone, Debug)]
pub struct ChunkIter {
    dims: [usize; 3],
    chunk_size: usize,
    counts: [usize; 3],
    next: usize,
}

impl VolumeSpec {
    /// Checks and builds a spec: voxel size and truncation positive and finite, every dim ≥ 2.
    pub fn new(origin: [f64; 3], voxel_size: f64, dims: [usize; 3], truncation: f64) -> Result<Self> {
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(invalid(format!("voxel size must be positive and finite, got {voxel_size}")));
        }
        if !(truncation.is_finite() && truncation > 0.0) {
            return Err(invalid(format!("truncation must be positive and finite, got {truncation}")));
        }
        if origin.iter().any(|o| !o.is_finite()) {
            return Err(invalid(format!("volume origin must be finite, got {origin:?}")));
        }
        if dims.iter().any(|&d| d < 2) {
            return Err(invalid(format!(
                "the volume needs at least 2 voxels per axis to hold one marching-cubes cell, got {dims:?}"
            )));
        }
        Ok(Self { origin, voxel_size, dims, truncation })
    }

    /// A spec covering the box `[min, max]` with voxels of `voxel_size` (the default is the fusion
    /// plan's, `plan::default_voxel_size`); truncation defaults to [`DEFAULT_TRUNCATION_VOXELS`]
    /// voxels. The box is grown to a whole number of voxels (at least 2) per axis.
    pub fn from_bounds(min: [f64; 3], max: [f64; 3], voxel_size: f64, truncation: Option<f64>) -> Result<Self> {
        let mut extent = [0.0f64; 3];
        for a in 0..3 {
            extent[a] = max[a] - min[a];
            if !(extent[a].is_finite() && extent[a] > 0.0) {
                return Err(invalid(format!(
                    "bounding box must have max > min on every axis, got min {min:?} max {max:?}"
                )));
            }
        }
        let v = voxel_size;
        let t = truncation.unwrap_or(DEFAULT_TRUNCATION_VOXELS * v);
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(format!("voxel size must be positive, got {v}")));
        }
        let mut dims = [0usize; 3];
        for a in 0..3 {
            dims[a] = ((extent[a] / v).ceil() as usize).max(2);
        }
        Self::new(min, v, dims, t)
    }

    /// World position of the centre of global voxel `index`: `origin + (index + 0.5) · voxel_size`.
    pub fn voxel_center(&self, index: [usize; 3]) -> [f64; 3] {
        [
            self.origin[0] + (index[0] as f64 + 0.5) * self.voxel_size,
            self.origin[1] + (index[1] as f64 + 0.5) * self.voxel_size,
            self.origin[2] + (index[2] as f64 + 0.5) * self.voxel_size,
        ]
    }

    /// Number of voxels in the whole volume.
    pub fn voxel_count(&self) -> u64 {
        self.dims.iter().map(|&d| d as u64).product()
    }

    /// Global linear index of global voxel `index` (x fastest); the basis of edge ids.
    pub fn linear_index(&self, index: [usize; 3]) -> u64 {
        index[0] as u64 + self.dims[0] as u64 * (index[1] as u64 + self.dims[1] as u64 * index[2] as u64)
    }

    /// The chunks of at most `chunk_size³` voxels, overlapping by one voxel layer.
    /// `chunk_size` must be at least 2 (a chunk must hold a cell).
    pub fn chunks(&self, chunk_size: usize) -> Result<ChunkIter> {
        if chunk_size < 2 {
            return Err(invalid(format!("chunk size must be at least 2 voxels, got {chunk_size}")));
        }
        let counts = self.dims.map(|d| axis_chunk_count(d, chunk_size));
        Ok(ChunkIter { dims: self.dims, chunk_size, counts, next: 0 })
    }

    /// Number of chunks [`chunks`](Self::chunks) yields (0 for `chunk_size < 2`).
    pub fn chunk_count(&self, chunk_size: usize) -> usize {
        if chunk_size < 2 {
            return 0;
        }
        self.dims.iter().map(|&d| axis_chunk_count(d, chunk_size)).product()
    }

    /// Bytes of the largest chunk (what one [`TsdfChunk`] holds in memory at a time).
    pub fn bytes_per_chunk(&self, chunk_size: usize) -> u64 {
        self.dims.iter().map(|&d| d.min(chunk_size) as u64).product::<u64>() * BYTES_PER_VOXEL
    }

    /// Bytes the whole volume would take as one dense grid.
    pub fn total_bytes_if_dense(&self) -> u64 {
        self.voxel_count() * BYTES_PER_VOXEL
    }

    /// A one-line statement of the volume and the memory it will take, to print before fusing.
    pub fn memory_report(&self, chunk_size: usize) -> String {
        const MIB: f64 = 1024.0 * 1024.0;
        format!(
            "TSDF volume {}x{}x{} voxels of {:.4} (truncation {:.4} = {:.1} voxels): {} chunk(s) of at most {}³, \
             {:.1} MiB per chunk (dense whole volume would be {:.1} MiB)",
            self.dims[0],
            self.dims[1],
            self.dims[2],
            self.voxel_size,
            self.truncation,
            self.truncation / self.voxel_size,
            self.chunk_count(chunk_size),
            chunk_size,
            self.bytes_per_chunk(chunk_size) as f64 / MIB,
            self.total_bytes_if_dense() as f64 / MIB
        )
    }
}

/// Chunks along one axis of `n` voxels: `ceil((n − 1) / (c − 1))`, at least 1.
fn axis_chunk_count(n: usize, c: usize) -> usize {
    if n <= c {
        1
    } else {
        (n - 1).div_ceil(c - 1)
    }
}

impl Iterator for ChunkIter {
    type Item = ChunkRegion;

    fn next(&mut self) -> Option<ChunkRegion> {
        let total = self.counts[0] * self.counts[1] * self.counts[2];
        if self.next >= total {
            return None;
        }
        let n = self.next;
        self.next += 1;
        let idx = [n % self.counts[0], (n / self.counts[0]) % self.counts[1], n / (self.counts[0] * self.counts[1])];
        let mut offset = [0usize; 3];
        let mut dims = [0usize; 3];
        for a in 0..3 {
            offset[a] = idx[a] * (self.chunk_size - 1);
            dims[a] = self.chunk_size.min(self.dims[a] - offset[a]);
        }
        Some(ChunkRegion { offset, dims })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let total = self.counts[0] * self.counts[1] * self.counts[2];
        let left = total.saturating_sub(self.next);
        (left, Some(left))
    }
}

impl ExactSizeIterator for ChunkIter {}

/// One dense chunk of the fused volume, as the integrator (CPU oracle or GPU) hands it over.
///
/// Unobserved voxels have `weight == 0` and never take part in a surface.
#[derive(Clone, Debug, PartialEq)]
pub struct TsdfChunk {
    /// The volume this chunk belongs to.
    pub spec: VolumeSpec,
    /// Global voxel index of the chunk's first voxel.
    pub offset: [usize; 3],
    /// Number of voxels along x, y, z.
    pub dims: [usize; 3],
    /// Truncated signed distance in `[-1, 1]` (in units of the truncation), positive in free space.
    pub tsdf: Vec<f32>,
    /// Integration weight (number of observations); 0 = never observed.
    pub weight: Vec<f32>,
    /// Mean colour, linear RGB in `[0, 1]`.
    pub color: Vec<[f32; 3]>,
    /// Number of observations that carried a colour (the colour mean's weight); empty when not
    /// tracked (chunks read back from the GPU, which keeps it on the device).
    pub color_weight: Vec<f32>,
}

impl TsdfChunk {
    /// A fresh, unobserved chunk over `region`: tsdf 1, weight 0, colour black.
    pub fn new(spec: VolumeSpec, region: ChunkRegion) -> Self {
        let n = region.dims.iter().product::<usize>();
        Self {
            spec,
            offset: region.offset,
            dims: region.dims,
            tsdf: vec![1.0; n],
            weight: vec![0.0; n],
            color: vec![[0.0; 3]; n],
            color_weight: vec![0.0; n],
        }
    }

    /// Local linear index of local voxel `(x, y, z)` (x fastest).
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.dims[0] * (y + self.dims[1] * z)
    }

    /// Number of voxels in the chunk.
    pub fn voxel_count(&self) -> usize {
        self.dims.iter().product()
    }

    /// Checks that the chunk has at least 2 voxels per axis, that the arrays have its size and
    /// that it lies inside its volume.
    pub fn validate(&self) -> Result<()> {
        if self.dims.iter().any(|&d| d < 2) {
            return Err(invalid(format!(
                "chunk at {:?} has dims {:?}; it needs at least 2 voxels per axis",
                self.offset, self.dims
            )));
        }
        let n = self.voxel_count();
        let cw = self.color_weight.len();
        if self.tsdf.len() != n || self.weight.len() != n || self.color.len() != n || (cw != 0 && cw != n) {
            return Err(invalid(format!(
                "chunk at {:?} with dims {:?} needs {n} voxels, got tsdf {}, weight {}, color {}, color weight {cw}",
                self.offset,
                self.dims,
                self.tsdf.len(),
                self.weight.len(),
                self.color.len()
            )));
        }
        for a in 0..3 {
            if self.offset[a] + self.dims[a] > self.spec.dims[a] {
                return Err(invalid(format!(
                    "chunk at {:?} with dims {:?} reaches past the volume dims {:?}",
                    self.offset, self.dims, self.spec.dims
                )));
            }
        }
        Ok(())
    }
}
