//! Mesh extraction from a fused TSDF: volume layout and chunks ([`volume`]), the sparse volume of
//! the bricks that may hold surface ([`bricks`]), the views a fusion integrates and the rule's
//! options ([`view`]; the CPU integrator the GPU kernel must match is `reference::tsdf`), marching cubes with global
//! edge-id vertex sharing ([`marching_cubes`]), connected-component clean-up and statistics
//! ([`components`]), binary PLY in/out ([`ply`]), and the GPU path: the plan of a fusion (volume,
//! chunks, memory; [`plan`]) and the WGSL integration with the whole depth → mesh pipeline
//! ([`fusion`], [`extract_from_depth`]).
//!
//! Pipeline: [`VolumeSpec`] → for each [`ChunkRegion`] a [`TsdfChunk`] is integrated (all views;
//! on the GPU, the marked bricks of a [`SparseVolume`], made dense per chunk) → [`extract_chunk`]
//! → [`MeshBuilder::add`] → [`MeshBuilder::finish`] → [`clean`] → [`write_ply`].

pub mod bricks;
pub mod components;
pub mod fusion;
pub mod marching_cubes;
pub mod plan;
pub mod ply;
pub mod view;
pub mod volume;

pub use bricks::{BrickMask, SparseVolume, Voxel, BRICK};
pub use components::{clean, mesh_stats, Keep, MeshStats};
pub use fusion::{extract_from_depth, extract_with_plan, fuse, Fused, FusionReport, GpuFusion};
pub use marching_cubes::{extract_chunk, extract_mesh, ChunkSurface, MeshBuilder};
pub use plan::{default_voxel_size, FusionOptions, FusionPlan, VoxelRule};
pub use ply::{read_ply, write_ply};
pub use view::{DepthView, Integration};
pub use volume::{ChunkRegion, TsdfChunk, VolumeSpec};

use crate::error::{Error, Result};

/// The error of an argument that does not fit the others (buffer lengths, a volume spec, a
/// camera): [`Error::BadInput`] with `what = "invalid input"`.
pub(crate) fn invalid(why: impl Into<String>) -> Error {
    Error::bad_input("invalid input", why)
}

/// An indexed triangle mesh. `normals` and `colors` are either empty or one per vertex.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions in world units.
    pub vertices: Vec<[f32; 3]>,
    /// Unit vertex normals (zero where undefined), pointing into free space.
    pub normals: Vec<[f32; 3]>,
    /// Vertex colours, 8-bit RGB.
    pub colors: Vec<[u8; 3]>,
    /// Triangles as vertex indices, counter-clockwise seen from outside (free space).
    pub faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// Checks the array lengths agree and every face index is in range.
    pub fn validate(&self) -> Result<()> {
        let n = self.vertices.len();
        if !self.normals.is_empty() && self.normals.len() != n {
            return Err(invalid(format!("mesh has {n} vertices but {} normals", self.normals.len())));
        }
        if !self.colors.is_empty() && self.colors.len() != n {
            return Err(invalid(format!("mesh has {n} vertices but {} colours", self.colors.len())));
        }
        if let Some((fi, f)) = self.faces.iter().enumerate().find(|(_, f)| f.iter().any(|&i| i as usize >= n)) {
            return Err(invalid(format!("face {fi} {f:?} refers past the {n} vertices")));
        }
        Ok(())
    }
}
