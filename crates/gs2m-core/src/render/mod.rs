//! The differentiable splat renderer: project → bin + sort → rasterize, and the way back.
//!
//! Kernels (shaders/): `project`, `project_backward` (project.wgsl); `bin_keys`, `bin_count`,
//! `bin_emit`, `bin_ranges` (bin.wgsl); `rasterize` (rasterize.wgsl); `rasterize_backward_prep`,
//! `rasterize_backward`, `rasterize_backward_gather` (rasterize_backward.wgsl, with the tile kernel
//! from rasterize_backward_tile.wgsl, or rasterize_backward_subgroup.wgsl on a device with
//! subgroups). The exact function is specified by the f64 twin in `crate::reference`.

pub mod gaussians;
pub mod output;
pub mod params;

pub use gaussians::{GaussianBuffers, Splats};
pub use output::{GBuffer, GBufferGrads, SplatGrads};
pub use params::{Camera, RenderOptions, RenderParams};

use crate::error::{Error, Result};
use crate::gpu::{record, scan, shaders, sort, GpuContext, KernelSpec, Work};
use params::{gbuffer_stride, GEOM_CHANNELS, MAX_FEATURES, SPLAT_STRIDE, V_SPLAT_STRIDE};

fn spec(source: &'static str, entry: &'static str) -> KernelSpec {
    KernelSpec::new(source, entry)
}

fn featured(source: &'static str, entry: &'static str, features: u32) -> KernelSpec {
    KernelSpec::new(source, entry).with("NUM_FEATURES", features)
}

fn rasterize_spec(features: u32, observe: bool) -> KernelSpec {
    featured(shaders::RASTERIZE, "rasterize", features).with("OBSERVE", u32::from(observe))
}

/// The backward's tile kernel: per pixel with subgroup sums on a device opened with subgroups
/// of at least `subgroup_min_size`, else the portable splat-per-invocation wavefront.
fn backward_tile_spec(features: u32, subgroup_min_size: Option<u32>) -> KernelSpec {
    match subgroup_min_size {
        Some(size) => {
            featured(shaders::RASTERIZE_BACKWARD_SUBGROUP, "rasterize_backward", features).with_subgroups(size)
        }
        None => featured(shaders::RASTERIZE_BACKWARD, "rasterize_backward", features),
    }
}

/// Every render kernel variant (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    let mut all = vec![
        spec(shaders::PROJECT, "project"),
        spec(shaders::PROJECT, "project_backward"),
        spec(shaders::BIN, "bin_keys"),
        spec(shaders::BIN, "bin_count"),
        spec(shaders::BIN, "bin_emit"),
        spec(shaders::BIN, "bin_ranges"),
    ];
    for f in 0..=MAX_FEATURES as u32 {
        for observe in [false, true] {
            all.push(rasterize_spec(f, observe));
        }
        for entry in ["rasterize_backward_prep", "rasterize_backward", "rasterize_backward_gather"] {
            all.push(featured(shaders::RASTERIZE_BACKWARD, entry, f));
        }
        all.push(backward_tile_spec(f, Some(crate::gpu::MIN_SUBGROUP_SIZE)));
    }
    all
}

/// What a forward render leaves on the GPU: the G-buffer and the state its backward replays.
pub struct RenderState {
    /// The parameter block of this render.
    pub params: RenderParams,
    /// `[H, W, 7 + F + 3]`: channels, alpha, depth, replay count.
    pub gbuffer: wgpu::Buffer,
    /// `[N]` pixels each Gaussian was blended into while T > 0.5 (zeros unless `observe`).
    pub observe: wgpu::Buffer,
    /// `[N, 8]` projected splats (mean2d, conic, opacity, z, radius).
    pub splats: wgpu::Buffer,
    /// `[N, 7]` geometry channels.
    pub channels: wgpu::Buffer,
    /// `[N]` Gaussian id by depth rank.
    pub gid_from_rank: wgpu::Buffer,
    /// `[N + 1]` first intersection slot of each depth rank.
    pub offsets: wgpu::Buffer,
    /// `[I]` intersection slots in (tile, depth) order.
    pub sorted_slots: wgpu::Buffer,
    /// `[I]` Gaussian of each slot.
    pub gid_from_slot: wgpu::Buffer,
    /// `[T, 2]` start and end of each tile's list.
    pub tile_ranges: wgpu::Buffer,
    /// I.
    pub num_intersections: u32,
    /// F.
    pub num_features: u32,
}

/// Bits of the tile id the tile sort needs.
fn tile_bits(tiles: u32) -> u32 {
    (32 - tiles.saturating_sub(1).leading_zeros()).max(1)
}

/// Renders the G-buffer of `scene` seen by `camera`; the result stays on the GPU.
pub fn render(ctx: &GpuContext, scene: &GaussianBuffers, camera: &Camera, opts: &RenderOptions) -> Result<RenderState> {
    if let Some(q) = opts.first_surface.filter(|q| !(*q > 0.0 && *q < 1.0)) {
        return Err(Error::bad_input("first_surface", format!("is {q}; the accumulated opacity must be in (0, 1)")));
    }
    let n = scene.count;
    let nu = n as usize;
    let f = scene.num_features;
    let params = RenderParams::new(camera, opts, n, scene.num_coeffs, scene.sh_degree);
    let block = ctx.params("render params", &params);
    let splats = ctx.buffer_zeroed::<f32>("splats", nu * SPLAT_STRIDE)?;
    let channels = ctx.buffer_zeroed::<f32>("channels", nu * GEOM_CHANNELS)?;
    let depth_keys = ctx.buffer_zeroed::<u32>("depth_keys", nu)?;
    let depth_values = ctx.buffer_zeroed::<u32>("depth_values", nu)?;
    let tile_counts = ctx.buffer_zeroed::<u32>("tile_counts", nu)?;
    let offsets = ctx.buffer_zeroed::<u32>("offsets", nu + 1)?;

    let mut enc = ctx.device.create_command_encoder(&Default::default());
    record(
        ctx,
        &mut enc,
        &spec(shaders::PROJECT, "project"),
        &[scene.bindings(&block).as_slice(), &[("splats", &splats), ("channels", &channels)]].concat(),
        Work::Threads(n),
    )?;
    let bin = |entry| spec(shaders::BIN, entry);
    record(
        ctx,
        &mut enc,
        &bin("bin_keys"),
        &[("params", &block), ("splats", &splats), ("depth_keys", &depth_keys), ("depth_values", &depth_values)],
        Work::Threads(n),
    )?;
    let by_depth = sort::sort_pairs(ctx, &mut enc, &depth_keys, &depth_values, n, 32)?;
    let gid_from_rank = by_depth.values;
    record(
        ctx,
        &mut enc,
        &bin("bin_count"),
        &[("params", &block), ("splats", &splats), ("gid_from_rank", &gid_from_rank), ("tile_counts", &tile_counts)],
        Work::Threads(n),
    )?;
    scan::exclusive_scan(ctx, &mut enc, &tile_counts, &offsets, n)?;
    ctx.queue.submit([enc.finish()]);
    // The one host sync of a render: the intersection count sizes the buffers below.
    let total = ctx.read_slice::<u32>(&offsets, nu, 1)?.first().copied().unwrap_or(0);
    let isects = total as usize;
    let tile_keys = ctx.buffer_zeroed::<u32>("tile_keys", isects)?;
    let isect_slots = ctx.buffer_zeroed::<u32>("isect_slots", isects)?;
    let gid_from_slot = ctx.buffer_zeroed::<u32>("gid_from_slot", isects)?;
    let [tx, ty] = camera.tile_count();
    let tile_ranges = ctx.buffer_zeroed::<u32>("tile_ranges", 2 * (tx * ty) as usize)?;
    let pixels = (camera.width * camera.height) as usize;
    let gbuffer = ctx.buffer_zeroed::<f32>("gbuffer", pixels * gbuffer_stride(f) as usize)?;
    let observe = ctx.buffer_zeroed::<u32>("observe", nu)?;

    let mut enc = ctx.device.create_command_encoder(&Default::default());
    record(
        ctx,
        &mut enc,
        &bin("bin_emit"),
        &[
            ("params", &block),
            ("splats", &splats),
            ("gid_from_rank", &gid_from_rank),
            ("offsets", &offsets),
            ("tile_keys", &tile_keys),
            ("isect_slots", &isect_slots),
            ("gid_from_slot", &gid_from_slot),
        ],
        Work::Threads(n),
    )?;
    let by_tile = sort::sort_pairs(ctx, &mut enc, &tile_keys, &isect_slots, total, tile_bits(tx * ty))?;
    record(
        ctx,
        &mut enc,
        &bin("bin_ranges"),
        &[
            ("params", &block),
            ("offsets", &offsets),
            ("sorted_tile_keys", &by_tile.keys),
            ("tile_ranges", &tile_ranges),
        ],
        Work::Threads(total),
    )?;
    record(
        ctx,
        &mut enc,
        &rasterize_spec(f, opts.observe),
        &[
            ("params", &block),
            ("tile_ranges", &tile_ranges),
            ("sorted_slots", &by_tile.values),
            ("gid_from_slot", &gid_from_slot),
            ("splats", &splats),
            ("channels", &channels),
            ("features", &scene.features),
            ("gbuffer", &gbuffer),
            ("observe", &observe),
        ],
        Work::Groups([tx, ty, 1]),
    )?;
    ctx.queue.submit([enc.finish()]);
    ctx.check("render")?;
    Ok(RenderState {
        params,
        gbuffer,
        observe,
        splats,
        channels,
        gid_from_rank,
        offsets,
        sorted_slots: by_tile.values,
        gid_from_slot,
        tile_ranges,
        num_intersections: total,
        num_features: f,
    })
}

/// Gradient buffers of one backward pass.
pub struct GradBuffers {
    /// `[N, 11]`: means (3), quats (4), scales (3), opacity (1).
    pub v_geom: wgpu::Buffer,
    /// `[N, K, 3]`.
    pub v_colors: wgpu::Buffer,
    /// `[N, F]`.
    pub v_features: wgpu::Buffer,
    /// `[N, 15]`: mean2d, conic, opacity, |mean2d| sums, geometry channels.
    pub v_splats: wgpu::Buffer,
    /// F of the render these gradients come from.
    pub num_features: u32,
}

/// Back-propagates `v_gbuffer` (`[H, W, 7 + F + 2]`: channels, alpha, depth) through `state`'s render.
pub fn render_backward(
    ctx: &GpuContext,
    scene: &GaussianBuffers,
    state: &RenderState,
    v_gbuffer: &wgpu::Buffer,
) -> Result<GradBuffers> {
    let p = &state.params;
    let n = scene.count as usize;
    let f = state.num_features;
    let fu = f as usize;
    let pixels = (p.image_size[0] * p.image_size[1]) as usize;
    let num_ch = GEOM_CHANNELS + fu;
    let block = ctx.params("render params", p);
    let v_pixels = ctx.buffer_zeroed::<f32>("v_pixels", pixels * (num_ch + 3))?;
    let partials = ctx.buffer_zeroed::<f32>("partials", state.num_intersections as usize * (V_SPLAT_STRIDE + fu))?;
    let v_splats = ctx.buffer_zeroed::<f32>("v_splats", n * V_SPLAT_STRIDE)?;
    let v_features = ctx.buffer_zeroed::<f32>("v_features", n * fu)?;
    let v_geom = ctx.buffer_zeroed::<f32>("v_geom", n * 11)?;
    let v_colors = ctx.buffer_zeroed::<f32>("v_colors", n * 3 * scene.num_coeffs as usize)?;
    let back = |entry| featured(shaders::RASTERIZE_BACKWARD, entry, f);

    let mut enc = ctx.device.create_command_encoder(&Default::default());
    record(
        ctx,
        &mut enc,
        &back("rasterize_backward_prep"),
        &[("params", &block), ("gbuffer", &state.gbuffer), ("v_gbuffer", v_gbuffer), ("v_pixels", &v_pixels)],
        Work::Threads(pixels as u32),
    )?;
    record(
        ctx,
        &mut enc,
        &backward_tile_spec(f, ctx.subgroup_min_size),
        &[
            ("params", &block),
            ("tile_ranges", &state.tile_ranges),
            ("sorted_slots", &state.sorted_slots),
            ("gid_from_slot", &state.gid_from_slot),
            ("splats", &state.splats),
            ("channels", &state.channels),
            ("features", &scene.features),
            ("v_pixels_in", &v_pixels),
            ("partials", &partials),
        ],
        Work::Groups([p.tile_count[0], p.tile_count[1], 1]),
    )?;
    record(
        ctx,
        &mut enc,
        &back("rasterize_backward_gather"),
        &[
            ("params", &block),
            ("gid_from_rank", &state.gid_from_rank),
            ("offsets", &state.offsets),
            ("partials_in", &partials),
            ("v_splats", &v_splats),
            ("v_features", &v_features),
        ],
        Work::Threads(scene.count),
    )?;
    record(
        ctx,
        &mut enc,
        &spec(shaders::PROJECT, "project_backward"),
        &[scene.bindings(&block).as_slice(), &[("v_splats", &v_splats), ("v_geom", &v_geom), ("v_colors", &v_colors)]]
            .concat(),
        Work::Threads(scene.count),
    )?;
    ctx.queue.submit([enc.finish()]);
    ctx.check("render_backward")?;
    Ok(GradBuffers { v_geom, v_colors, v_features, v_splats, num_features: f })
}

/// Uploads host arrays, renders, and reads the G-buffer back (one call, for Python and tests).
pub fn render_host(ctx: &GpuContext, splats: &Splats<'_>, camera: &Camera, opts: &RenderOptions) -> Result<GBuffer> {
    camera.validate()?;
    let scene = GaussianBuffers::upload(ctx, splats)?;
    let state = render(ctx, &scene, camera, opts)?;
    GBuffer::read(ctx, &state)
}

/// Uploads host arrays, renders, back-propagates `grads` and reads the gradients back.
pub fn render_backward_host(
    ctx: &GpuContext,
    splats: &Splats<'_>,
    camera: &Camera,
    opts: &RenderOptions,
    grads: &GBufferGrads,
) -> Result<SplatGrads> {
    camera.validate()?;
    let scene = GaussianBuffers::upload(ctx, splats)?;
    let state = render(ctx, &scene, camera, opts)?;
    let packed = grads.pack((camera.width * camera.height) as usize, splats.num_features)?;
    let v_gbuffer = ctx.buffer_from("v_gbuffer", &packed)?;
    let out = render_backward(ctx, &scene, &state, &v_gbuffer)?;
    SplatGrads::read(ctx, &scene, &out)
}
