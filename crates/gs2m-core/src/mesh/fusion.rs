//! TSDF fusion on the GPU (`shaders/tsdf.wgsl`) and the whole depth-maps → mesh pipeline
//! ([`extract_from_depth`]).
//!
//! The views are uploaded once ([`GpuFusion::new`]): per pixel the z-depth as `f32` (0 where the
//! mask is false or the depth is not a positive finite number, so masking costs nothing on the
//! device) and the colour as RGBA8 (quantised to 8 bits, as Open3D's RGB8 volume and the 8-bit
//! output colours). Views are grouped so each group's buffers fit one storage binding; a voxel's
//! running mean over the views continues from one group to the next.
//!
//! Only the bricks a [`FusionPlan`] marks are integrated, in batches (one invocation per voxel of
//! a listed brick, looping over the views of a group), and read back compactly into a
//! [`SparseVolume`]: the dense volume is never allocated, on the device or on the host, and no
//! invocation is spent on a voxel that can be no corner of a crossing cell. Marching cubes then
//! runs over the plan's chunks, each made dense from the bricks it meets ([`SparseVolume::chunk`])
//! and fed through [`extract_chunk`] into a [`MeshBuilder`].
//!
//! The kernel makes the decisions of `reference::tsdf::integrate_with` with the same
//! `f32` projection (same pixel, same skips), and keeps the running mean as sums within a view
//! group (one division per voxel instead of one per view): the GPU volume equals the reference's
//! to ~1e-7 (measured on lavapipe; `tests/tsdf.rs` allows 2e-6 and 1 weight flip in 20 000 voxels).

use bytemuck::Zeroable;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;

use super::bricks::{BrickMask, SparseVolume, Voxel, BRICK, BRICK_VOXELS};
use super::plan::{FusionOptions, FusionPlan, DEVICE_BYTES_PER_PIXEL};
use super::{
    clean, extract_chunk, mesh_stats, write_ply, DepthView, Integration, Keep, Mesh, MeshBuilder, MeshStats, VolumeSpec,
};
use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};

/// The integration kernel.
pub fn kernel_spec() -> KernelSpec {
    KernelSpec::new(shaders::TSDF, "tsdf_integrate").with("BRICK", BRICK as u32)
}

gpu_struct! {
    /// Mirror of `TsdfParams` in tsdf.wgsl.
    struct TsdfParams {
        origin: [f32; 3],
        voxel_size: f32,
        dims: [u32; 3],
        truncation: f32,
        brick_dims: [u32; 2],
        first_brick: u32,
        num_voxels: u32,
        depth_max: f32,
        inv_truncation: f32,
        num_views: u32,
        flags: u32,
    }
}

/// Views per group (`MAX_VIEWS` in tsdf.wgsl: one parameter block of cameras).
const MAX_VIEWS: usize = 128;

gpu_struct! {
    /// Mirror of `TsdfView` in tsdf.wgsl.
    struct TsdfView {
        rows: [[f32; 4]; 3],
        meta: [u32; 4],
    }
}

/// The layouts of [`TsdfParams`], [`TsdfView`] and [`Voxel`] and the kernel that declares their WGSL twins.
pub(crate) fn layouts() -> Vec<StructLayout> {
    vec![
        StructLayout::of::<TsdfParams>(kernel_spec()),
        StructLayout::of::<TsdfView>(kernel_spec()),
        StructLayout::of::<Voxel>(kernel_spec()),
    ]
}

/// One group of views on the device.
struct ViewGroup {
    views: wgpu::Buffer,
    depth: wgpu::Buffer,
    colors: wgpu::Buffer,
    count: u32,
}

/// The batch buffers, reused while large enough.
struct Batch {
    voxels: usize,
    fused: wgpu::Buffer,
    color_weight: wgpu::Buffer,
}

/// Views uploaded to the device, ready to integrate chunks of any volume.
pub struct GpuFusion<'c> {
    ctx: &'c GpuContext,
    groups: Vec<ViewGroup>,
    rule: Integration,
    batch: Option<Batch>,
}

fn binding_limit(ctx: &GpuContext) -> u64 {
    ctx.limits.max_storage_buffer_binding_size.min(ctx.limits.max_buffer_size)
}

impl<'c> GpuFusion<'c> {
    /// Uploads `views` (validated as by the reference) for integration with `rule`, in groups
    /// that fit one storage binding of the device.
    pub fn new(ctx: &'c GpuContext, views: &[DepthView<'_>], rule: Integration) -> Result<Self> {
        Self::with_group_pixels(ctx, views, rule, binding_limit(ctx) / 4)
    }

    /// [`GpuFusion::new`] with at most `group_pixels` pixels per group of views (a view larger
    /// than that is an error): smaller groups save nothing, but test the continuation between them.
    pub fn with_group_pixels(
        ctx: &'c GpuContext,
        views: &[DepthView<'_>],
        rule: Integration,
        group_pixels: u64,
    ) -> Result<Self> {
        for v in views {
            super::view::check_view(v)?;
        }
        let limit = group_pixels.min(binding_limit(ctx) / 4);
        let mut groups = Vec::new();
        let mut start = 0;
        while start < views.len() {
            let mut end = start;
            let mut pixels = 0u64;
            while end < views.len()
                && end - start < MAX_VIEWS
                && (end == start || pixels + views[end].depth.len() as u64 <= limit)
            {
                pixels += views[end].depth.len() as u64;
                end += 1;
            }
            if pixels > limit {
                return Err(Error::OutOfMemory {
                    what: format!("depth map of view {start}"),
                    bytes: pixels * DEVICE_BYTES_PER_PIXEL / 2,
                    limit: limit * 4,
                    adapter: ctx.report.name.clone(),
                });
            }
            groups.push(upload_group(ctx, &views[start..end])?);
            start = end;
        }
        Ok(Self { ctx, groups, rule, batch: None })
    }

    /// Most bricks one batch may hold on this device (binding limit of the fused voxels).
    pub fn max_bricks_per_batch(&self) -> usize {
        let slot = (BRICK_VOXELS * std::mem::size_of::<Voxel>()) as u64;
        ((binding_limit(self.ctx) / slot) as usize).clamp(1, u32::MAX as usize / BRICK_VOXELS)
    }

    /// Integrates every view into the marked bricks of `bricks`, `per_batch` bricks per dispatch,
    /// and reads their voxels back.
    pub fn integrate(&mut self, spec: &VolumeSpec, bricks: &BrickMask, per_batch: usize) -> Result<SparseVolume> {
        if bricks.dims() != spec.dims.map(|d| d.div_ceil(BRICK)) {
            return Err(super::invalid(format!(
                "brick mask of {:?} bricks does not fit the volume {:?}",
                bricks.dims(),
                spec.dims
            )));
        }
        let per_batch = per_batch.clamp(1, self.max_bricks_per_batch());
        let ids = bricks.marked();
        let ids_buf = self.ctx.buffer_from("tsdf brick ids", &ids)?;
        let mut voxels = Vec::with_capacity(ids.len() * BRICK_VOXELS);
        for first in (0..ids.len()).step_by(per_batch) {
            let n = (ids.len() - first).min(per_batch) * BRICK_VOXELS;
            let fused = self.integrate_batch(spec, bricks, &ids_buf, first, n)?;
            if voxels.is_empty() {
                voxels = fused;
            } else {
                voxels.extend_from_slice(&fused);
            }
        }
        Ok(SparseVolume { spec: *spec, bricks: bricks.clone(), voxels })
    }

    /// One dispatch per view group over the `voxels` voxels of the bricks `ids[first..]`, and
    /// their read-back.
    fn integrate_batch(
        &mut self,
        spec: &VolumeSpec,
        bricks: &BrickMask,
        ids: &wgpu::Buffer,
        first: usize,
        voxels: usize,
    ) -> Result<Vec<Voxel>> {
        let (ctx, rule, groups) = (self.ctx, self.rule, &self.groups);
        let batch = ensure_batch(ctx, &mut self.batch, voxels)?;
        let [bx, by, _] = bricks.dims();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        for (gi, g) in groups.iter().enumerate() {
            let params = TsdfParams {
                origin: spec.origin.map(|x| x as f32),
                voxel_size: spec.voxel_size as f32,
                dims: spec.dims.map(|d| d as u32),
                truncation: spec.truncation as f32,
                brick_dims: [bx as u32, by as u32],
                first_brick: first as u32,
                num_voxels: voxels as u32,
                depth_max: if rule.max_depth.is_finite() { rule.max_depth } else { f32::MAX },
                inv_truncation: 1.0 / spec.truncation as f32,
                num_views: g.count,
                flags: u32::from(gi == 0) | u32::from(rule.free_space) << 1,
            };
            let block = ctx.params("tsdf params", &params);
            record(
                ctx,
                &mut enc,
                &kernel_spec(),
                &[
                    ("params", &block),
                    ("views", &g.views),
                    ("brick_ids", ids),
                    ("depth", &g.depth),
                    ("colors", &g.colors),
                    ("voxels", &batch.fused),
                    ("color_weight", &batch.color_weight),
                ],
                Work::Threads(voxels as u32),
            )?;
        }
        ctx.queue.submit([enc.finish()]);
        let fused = ctx.read(&batch.fused, voxels)?;
        ctx.check("tsdf_integrate")?;
        Ok(fused)
    }
}

/// The batch buffers in `slot`, (re)allocated when they are missing or too small.
fn ensure_batch<'b>(ctx: &GpuContext, slot: &'b mut Option<Batch>, voxels: usize) -> Result<&'b Batch> {
    if slot.as_ref().is_none_or(|b| b.voxels < voxels) {
        *slot = None;
        *slot = Some(Batch {
            voxels,
            fused: ctx.buffer_zeroed::<Voxel>("tsdf voxels", voxels)?,
            color_weight: ctx.buffer_zeroed::<f32>("tsdf color weight", voxels)?,
        });
    }
    slot.as_ref().ok_or_else(|| Error::DeviceLost("batch buffers missing".into()))
}

fn upload_group(ctx: &GpuContext, views: &[DepthView<'_>]) -> Result<ViewGroup> {
    let pixels: usize = views.iter().map(|v| v.depth.len()).sum();
    let mut depth = Vec::with_capacity(pixels);
    let mut colors = Vec::with_capacity(pixels);
    let mut records = Vec::with_capacity(views.len());
    for v in views {
        let cam = v.camera;
        records.push(TsdfView {
            rows: super::view::projection(cam),
            meta: [cam.width, cam.height, depth.len() as u32, u32::from(v.color.is_some())],
        });
        let start = depth.len();
        depth.extend_from_slice(v.depth);
        depth[start..].par_iter_mut().enumerate().for_each(|(p, d)| {
            let keep = *d > 0.0 && d.is_finite() && v.mask.is_none_or(|m| m[p]);
            if !keep {
                *d = 0.0;
            }
        });
        match v.color {
            Some(c) => colors.par_extend(c.par_chunks_exact(3).map(|rgb| {
                let q = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u32;
                q(rgb[0]) | q(rgb[1]) << 8 | q(rgb[2]) << 16 | 0xff00_0000
            })),
            None => colors.resize(depth.len(), 0),
        }
    }
    records.resize(MAX_VIEWS, TsdfView::zeroed());
    Ok(ViewGroup {
        views: ctx.buffer_from("tsdf views", &records)?,
        depth: ctx.buffer_from("tsdf depth", &depth)?,
        colors: ctx.buffer_from("tsdf colors", &colors)?,
        count: views.len() as u32,
    })
}

/// What a fusion did: the plan's memory statement, chunk counts, times and mesh statistics.
#[derive(Clone, Debug)]
pub struct FusionReport {
    /// [`FusionPlan::memory_report`], stated before the fusion started.
    pub memory: String,
    /// Bricks integrated on the device.
    pub bricks_integrated: usize,
    /// Chunks marching cubes ran over.
    pub chunks_meshed: usize,
    /// Chunks whose marching cubes produced triangles.
    pub chunks_with_surface: usize,
    /// Seconds spent uploading, integrating and reading back (and planning, for
    /// [`extract_from_depth`]).
    pub fusion_seconds: f64,
    /// Seconds spent in marching cubes, merging, clean-up and statistics.
    pub extraction_seconds: f64,
    /// Statistics of the mesh before clean-up.
    pub raw: MeshStats,
}

impl std::fmt::Display for FusionReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}\nintegrated {} bricks in {:.3} s; marching cubes over {} chunks ({} with surface) and clean-up \
             {:.3} s; before clean-up: {}",
            self.memory,
            self.bricks_integrated,
            self.fusion_seconds,
            self.chunks_meshed,
            self.chunks_with_surface,
            self.extraction_seconds,
            self.raw
        )
    }
}

/// Fuses depth maps into a TSDF on the GPU and extracts the cleaned mesh: plan the volume
/// ([`FusionPlan::new`]), then [`extract_with_plan`].
pub fn extract_from_depth(
    ctx: &GpuContext,
    views: &[DepthView<'_>],
    opts: &FusionOptions,
) -> Result<(Mesh, MeshStats, FusionReport)> {
    fuse(ctx, views, opts, &mut |_| Ok(()), None).map(|f| (f.mesh, f.stats, f.report))
}

/// What [`fuse`] produced: the mesh, its statistics, the report and the plan it followed.
#[derive(Debug)]
pub struct Fused {
    /// The cleaned mesh.
    pub mesh: Mesh,
    /// Its statistics.
    pub stats: MeshStats,
    /// Sizes and times of the fusion.
    pub report: FusionReport,
    /// The volume and rule it fused with.
    pub plan: FusionPlan,
}

/// A whole fusion as a caller asks for it: the plan, handed to `on_plan` before anything runs on
/// the device (to log its memory report; an error stops there), then [`extract_with_plan`], and
/// the mesh written to `out` (binary PLY, atomically) when given.
pub fn fuse(
    ctx: &GpuContext,
    views: &[DepthView<'_>],
    opts: &FusionOptions,
    on_plan: &mut dyn FnMut(&FusionPlan) -> Result<()>,
    out: Option<&Path>,
) -> Result<Fused> {
    let t = Instant::now();
    let plan = FusionPlan::new(views, opts)?;
    let planning = t.elapsed().as_secs_f64();
    on_plan(&plan)?;
    let (mesh, stats, mut report) = extract_with_plan(ctx, &plan, views, opts.keep)?;
    report.fusion_seconds += planning;
    if let Some(path) = out {
        write_ply(path, &mesh)?;
    }
    Ok(Fused { mesh, stats, report, plan })
}

/// Runs a plan: integrates its bricks batch by batch, runs marching cubes over its chunks, merges,
/// cleans up (`keep`) and measures the mesh. Errors with the empty-volume error when no surface
/// is found or clean-up keeps nothing.
pub fn extract_with_plan(
    ctx: &GpuContext,
    plan: &FusionPlan,
    views: &[DepthView<'_>],
    keep: Keep,
) -> Result<(Mesh, MeshStats, FusionReport)> {
    let t = Instant::now();
    let volume = GpuFusion::new(ctx, views, plan.rule)?.integrate(&plan.spec, &plan.bricks, plan.bricks_per_batch)?;
    let fusion_seconds = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let surfaces = plan.chunks.par_iter().map(|&r| extract_chunk(&volume.chunk(r))).collect::<Result<Vec<_>>>()?;
    drop(volume);
    let mut builder = MeshBuilder::new();
    let mut with_surface = 0;
    for s in surfaces {
        with_surface += usize::from(!s.triangles.is_empty());
        builder.add(s);
    }
    let raw_mesh = builder.finish()?;
    let raw = mesh_stats(&raw_mesh)?;
    let mesh = clean(&raw_mesh, keep)?;
    drop(raw_mesh);
    let stats = mesh_stats(&mesh)?;
    let report = FusionReport {
        memory: plan.memory_report(),
        bricks_integrated: plan.bricks.count(),
        chunks_meshed: plan.chunks.len(),
        chunks_with_surface: with_surface,
        fusion_seconds,
        extraction_seconds: t.elapsed().as_secs_f64(),
        raw,
    };
    Ok((mesh, stats, report))
}
