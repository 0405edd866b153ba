//! TSDF fusion on the GPU (`shaders/tsdf.wgsl`) and the whole depth-maps → mesh pipeline
//! ([`extract_from_depth`]).
//!
//! The views are uploaded once ([`GpuFusion::new`]): per pixel the z-depth as `f32` (0 where the
//! mask is false or the depth is not a positive finite number, so masking costs nothing on the
//! device) and the colour as RGBA8 (quantised to 8 bits, as Open3D's RGB8 volume and the 8-bit
//! output colours). Views are grouped so each group's buffers fit one storage binding; a voxel's
//! running mean over the views continues from one group to the next.
//!
//! The chunks of a [`FusionPlan`] are integrated in batches (many chunks per dispatch, one
//! invocation per voxel looping over the views of a group), read back per batch, cut into
//! [`TsdfChunk`]s and streamed through [`extract_chunk`] into a [`MeshBuilder`]; only one batch
//! lives on the device and on the host at a time. Inside an integrated chunk, voxels outside the
//! plan's marked bricks are written as unobserved without looking at a view.
//!
//! The kernel makes the decisions of [`integrate_with`](super::integrate_with) with the same
//! `f32` projection (same pixel, same skips), and keeps the running mean as sums within a view
//! group (one division per voxel instead of one per view): the GPU volume equals the reference's
//! to ~1e-7 (measured on lavapipe; `tests/tsdf.rs` allows 2e-6 and 1 weight flip in 20 000 voxels).

use std::time::Instant;

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;
use wgpu::util::DeviceExt;

use super::plan::{BrickMask, FusionOptions, FusionPlan, BRICK, DEVICE_BYTES_PER_PIXEL};
use super::{
    clean, extract_chunk, mesh_stats, ChunkRegion, DepthView, Integration, Keep, Mesh, MeshBuilder, MeshStats,
};
use super::{TsdfChunk, VolumeSpec};
use crate::error::{Error, Result};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};

/// The integration kernel.
pub fn kernel_spec() -> KernelSpec {
    KernelSpec::new(shaders::TSDF, "tsdf_integrate")
}

/// Mirror of `TsdfParams` in tsdf.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct TsdfParams {
    origin: [f32; 3],
    voxel_size: f32,
    truncation: f32,
    depth_max: f32,
    chunk_size: u32,
    num_chunks: u32,
    num_views: u32,
    first_group: u32,
    free_space: u32,
    inv_truncation: f32,
    brick_dims: [u32; 2],
    _pad: [u32; 2],
}

/// Views per group (`MAX_VIEWS` in tsdf.wgsl: one uniform block of cameras).
const MAX_VIEWS: usize = 128;

/// Mirror of `TsdfView` in tsdf.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct GpuView {
    rows: [[f32; 4]; 3],
    meta: [u32; 4],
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
    chunks: usize,
    info: wgpu::Buffer,
    tsdf: wgpu::Buffer,
    weight: wgpu::Buffer,
    color: wgpu::Buffer,
    color_weight: wgpu::Buffer,
}

/// Views uploaded to the device, ready to integrate chunks of any volume.
pub struct GpuFusion<'c> {
    ctx: &'c GpuContext,
    groups: Vec<ViewGroup>,
    rule: Integration,
    batch: Option<Batch>,
    bricks: Option<(Vec<u32>, wgpu::Buffer)>,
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
            super::tsdf_reference::check_view(v)?;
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
        Ok(Self { ctx, groups, rule, batch: None, bricks: None })
    }

    /// Most chunks of edge `chunk_size` one batch may hold on this device (colour binding limit).
    pub fn max_chunks_per_batch(&self, chunk_size: usize) -> usize {
        let slot = (chunk_size.pow(3) * 12) as u64;
        ((binding_limit(self.ctx) / slot) as usize).clamp(1, u32::MAX as usize / chunk_size.pow(3))
    }

    /// Integrates every view into the chunks `regions` of `spec` (each at most `chunk_size` voxels
    /// per axis) in one batch and reads them back; voxels outside the marked bricks of `bricks`
    /// (all marked when `None`) are written as unobserved. The chunks' `color_weight` stays on the
    /// device (it is returned empty).
    pub fn integrate(
        &mut self,
        spec: &VolumeSpec,
        regions: &[ChunkRegion],
        chunk_size: usize,
        bricks: Option<&BrickMask>,
    ) -> Result<Vec<TsdfChunk>> {
        let all;
        let bricks = match bricks {
            Some(b) => b,
            None => {
                let dims = spec.dims.map(|d| d.div_ceil(BRICK));
                all = BrickMask { dims, bits: vec![u32::MAX; dims.iter().product::<usize>().div_ceil(32)] };
                &all
            }
        };
        if bricks.dims != spec.dims.map(|d| d.div_ceil(BRICK)) {
            return Err(super::invalid(format!(
                "brick mask of {:?} bricks does not fit the volume {:?}",
                bricks.dims, spec.dims
            )));
        }
        let cached = self.bricks.as_ref().is_some_and(|(bits, _)| *bits == bricks.bits);
        if !cached {
            self.bricks = Some((bricks.bits.clone(), self.ctx.buffer_from("tsdf bricks", &bricks.bits)?));
        }
        let brick_buf = match &self.bricks {
            Some((_, buf)) => buf.clone(),
            None => return Err(Error::DeviceLost("brick mask missing".into())),
        };
        if regions.is_empty() {
            return Ok(Vec::new());
        }
        if let Some(r) = regions.iter().find(|r| r.dims.iter().any(|&d| d > chunk_size || d < 2)) {
            return Err(super::invalid(format!(
                "chunk {r:?} does not fit the chunk size {chunk_size} (or is thinner than 2)"
            )));
        }
        let slot = chunk_size.pow(3);
        let threads = regions.len() * slot;
        if threads > u32::MAX as usize {
            return Err(super::invalid(format!(
                "{} chunks of {chunk_size}³ are too many for one batch",
                regions.len()
            )));
        }
        let info: Vec<[u32; 4]> = regions
            .iter()
            .flat_map(|r| {
                [
                    [r.offset[0] as u32, r.offset[1] as u32, r.offset[2] as u32, 0],
                    [r.dims[0] as u32, r.dims[1] as u32, r.dims[2] as u32, 0],
                ]
            })
            .collect();
        let rule = self.rule;
        let ctx = self.ctx;
        let groups = &self.groups;
        {
            let batch = ensure_batch(ctx, &mut self.batch, threads, regions.len())?;
            ctx.queue.write_buffer(&batch.info, 0, bytemuck::cast_slice(&info));
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            for (gi, g) in groups.iter().enumerate() {
                let params = TsdfParams {
                    origin: spec.origin.map(|x| x as f32),
                    voxel_size: spec.voxel_size as f32,
                    truncation: spec.truncation as f32,
                    depth_max: if rule.max_depth.is_finite() { rule.max_depth } else { f32::MAX },
                    chunk_size: chunk_size as u32,
                    num_chunks: regions.len() as u32,
                    num_views: g.count,
                    first_group: u32::from(gi == 0),
                    free_space: u32::from(rule.free_space),
                    inv_truncation: 1.0 / spec.truncation as f32,
                    brick_dims: [bricks.dims[0] as u32, bricks.dims[1] as u32],
                    _pad: [0; 2],
                };
                let uniform = ctx.uniform("tsdf params", &params);
                record(
                    ctx,
                    &mut enc,
                    &kernel_spec(),
                    &[
                        ("params", &uniform),
                        ("views", &g.views),
                        ("chunk_info", &batch.info),
                        ("depth", &g.depth),
                        ("colors", &g.colors),
                        ("tsdf", &batch.tsdf),
                        ("weight", &batch.weight),
                        ("color", &batch.color),
                        ("color_weight", &batch.color_weight),
                        ("bricks", &brick_buf),
                    ],
                    Work::Threads(threads as u32),
                )?;
            }
            ctx.queue.submit([enc.finish()]);
            let last = regions.len() - 1;
            let used = last * slot + regions[last].dims.iter().product::<usize>();
            let tsdf: Vec<f32> = ctx.read(&batch.tsdf, used)?;
            let weight: Vec<f32> = ctx.read(&batch.weight, used)?;
            let color: Vec<[f32; 3]> = ctx.read(&batch.color, used)?;
            ctx.check("tsdf_integrate")?;
            Ok(regions
                .par_iter()
                .enumerate()
                .map(|(c, r)| {
                    let range = c * slot..c * slot + r.dims.iter().product::<usize>();
                    TsdfChunk {
                        spec: *spec,
                        offset: r.offset,
                        dims: r.dims,
                        tsdf: tsdf[range.clone()].to_vec(),
                        weight: weight[range.clone()].to_vec(),
                        color: color[range].to_vec(),
                        color_weight: Vec::new(),
                    }
                })
                .collect())
        }
    }
}

/// The batch buffers in `slot`, (re)allocated when they are missing or too small.
fn ensure_batch<'b>(ctx: &GpuContext, slot: &'b mut Option<Batch>, voxels: usize, chunks: usize) -> Result<&'b Batch> {
    let fits = slot.as_ref().is_some_and(|b| b.voxels >= voxels && b.chunks >= chunks);
    if !fits {
        *slot = None;
        *slot = Some(Batch {
            voxels,
            chunks,
            info: ctx.buffer_zeroed::<[u32; 4]>("tsdf chunk info", 2 * chunks)?,
            tsdf: ctx.buffer_zeroed::<f32>("tsdf", voxels)?,
            weight: ctx.buffer_zeroed::<f32>("tsdf weight", voxels)?,
            color: ctx.buffer_zeroed::<f32>("tsdf color", 3 * voxels)?,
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
        records.push(GpuView {
            rows: super::tsdf_reference::projection(cam),
            meta: [cam.width as u32, cam.height as u32, depth.len() as u32, u32::from(v.color.is_some())],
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
    records.resize(MAX_VIEWS, GpuView::zeroed());
    let views_buf = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("tsdf views"),
        contents: bytemuck::cast_slice(&records),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    Ok(ViewGroup {
        views: views_buf,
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
    /// Chunks integrated on the device.
    pub chunks_integrated: usize,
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
            "{}\nintegrated {} chunks ({} with surface) in {:.3} s; extraction {:.3} s; before clean-up: {}",
            self.memory,
            self.chunks_integrated,
            self.chunks_with_surface,
            self.fusion_seconds,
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
    let t = Instant::now();
    let plan = FusionPlan::new(views, opts)?;
    let planning = t.elapsed().as_secs_f64();
    let (mesh, stats, mut report) = extract_with_plan(ctx, &plan, views, opts.keep)?;
    report.fusion_seconds += planning;
    Ok((mesh, stats, report))
}

/// Runs a plan: integrates its chunks batch by batch, streams them through marching cubes, merges,
/// cleans up (`keep`) and measures the mesh. Errors with the empty-volume error when no surface
/// is found or clean-up keeps nothing.
pub fn extract_with_plan(
    ctx: &GpuContext,
    plan: &FusionPlan,
    views: &[DepthView<'_>],
    keep: Keep,
) -> Result<(Mesh, MeshStats, FusionReport)> {
    let t0 = Instant::now();
    let mut fusion = GpuFusion::new(ctx, views, plan.rule)?;
    let per_batch = plan.chunks_per_batch.min(fusion.max_chunks_per_batch(plan.chunk_size)).max(1);
    let mut fusion_seconds = t0.elapsed().as_secs_f64();
    let mut extraction_seconds = 0.0;
    let mut builder = MeshBuilder::new();
    let mut with_surface = 0;
    for regions in plan.chunks.chunks(per_batch) {
        let t = Instant::now();
        let chunks = fusion.integrate(&plan.spec, regions, plan.chunk_size, Some(&plan.bricks))?;
        fusion_seconds += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let surfaces = chunks.par_iter().map(extract_chunk).collect::<Result<Vec<_>>>()?;
        drop(chunks);
        for s in surfaces {
            with_surface += usize::from(!s.triangles.is_empty());
            builder.add(s);
        }
        extraction_seconds += t.elapsed().as_secs_f64();
    }
    let t = Instant::now();
    let raw_mesh = builder.finish()?;
    let raw = mesh_stats(&raw_mesh)?;
    let mesh = clean(&raw_mesh, keep)?;
    drop(raw_mesh);
    let stats = mesh_stats(&mesh)?;
    extraction_seconds += t.elapsed().as_secs_f64();
    let report = FusionReport {
        memory: plan.memory_report(),
        chunks_integrated: plan.chunks.len(),
        chunks_with_surface: with_surface,
        fusion_seconds,
        extraction_seconds,
        raw,
    };
    Ok((mesh, stats, report))
}
