//! Single-view geometric losses: L_plane (method §2.2) and the depth–normal consistency L_dn (§2.4).
//!
//! Kernels (shaders/geometry.wgsl), recorded into the caller's encoder:
//! - [`plane_loss`] records `plane_partials` (per Gaussian, per-workgroup sums of min scale and count) →
//!   `geo_reduce` (fixed-order total → `terms[0]` and the count) → `plane_grad` (ADDS the gradient,
//!   which needs the count);
//! - [`depth_normal_loss`] records `dn_image_grad` (image-gradient map of the GT and per-workgroup min/max)
//!   → `dn_image_range` → `dn_forward` (per pixel loss; ADDS the normal and alpha gradients; stores
//!   the gradient of the two difference vectors) → `dn_depth_grad` (gathers the depth gradient from
//!   the four neighbours: a gather, so no two invocations write one slot) → `geo_reduce`.
//!
//! No float atomics anywhere: results are bit-identical run to run. The f64 twins are in
//! `crate::reference::geometry`.

use super::image::ImageView;
use super::{check_floats, check_view, MapView, PixelCamera};
use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};
use crate::render::params::SPLAT_STRIDE;
use crate::render::Camera;
use bytemuck::Zeroable;

/// Invocations per workgroup of every geometry kernel; one partial sum per workgroup.
pub const GEO_WORKGROUP: u32 = 256;

gpu_struct! {
    /// Parameter block of the geometry kernels; mirrors `GeoParams` in geometry.wgsl.
    pub struct GeoParams {
        /// The camera (depth–normal).
        pub cam: PixelCamera,
        /// Gaussians (plane) or pixels (depth–normal).
        pub count: u32,
        /// ceil(count / 256).
        pub num_partials: u32,
        /// G-buffer view.
        pub gb: MapView,
        /// GT image view.
        pub img: MapView,
        /// Upstream-gradient view.
        pub vg: MapView,
        /// Features of the G-buffer.
        pub num_features: u32,
        /// 1: terms\[0\] = sum / denominator; 0: sum / count.
        pub fixed_denominator: u32,
        /// Loss weight (scales the gradient only).
        pub weight: f32,
        /// The fixed denominator (H·W for L_dn).
        pub denominator: f32,
    }
}

/// The layout of [`GeoParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<GeoParams>(kernel_specs().swap_remove(0))
}

/// The kernel variants of this module (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    ["plane_partials", "geo_reduce", "plane_grad", "dn_image_grad", "dn_image_range", "dn_forward", "dn_depth_grad"]
        .into_iter()
        .map(spec)
        .collect()
}

fn spec(entry: &'static str) -> KernelSpec {
    KernelSpec::new(shaders::GEOMETRY, entry)
}

fn params(count: u32) -> GeoParams {
    GeoParams {
        cam: PixelCamera { focal: [1.0; 2], ..PixelCamera::zeroed() },
        count,
        num_partials: count.div_ceil(GEO_WORKGROUP),
        gb: MapView::zeroed(),
        img: MapView::zeroed(),
        vg: MapView::zeroed(),
        num_features: 0,
        fixed_denominator: 0,
        weight: 0.0,
        denominator: 0.0,
    }
}

/// Records L_plane = weight · mean over visible Gaussians (radius > 0 at index 7 of `splats`
/// `[N, 8]`, as written by the renderer's `project`) of min_k exp(log_scales[i, k]).
///
/// ADDS dL/dlog_scales into `grad_log_scales` `[N, 3]` (weight / count · exp(s_k) at the smallest
/// axis k, the first one on ties) and writes the unweighted mean into `terms[0]` (0, and no gradient,
/// when no Gaussian is visible). Nothing runs until the caller submits `enc`.
#[allow(clippy::too_many_arguments)]
pub fn plane_loss(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    log_scales: &wgpu::Buffer,
    splats: &wgpu::Buffer,
    n: u32,
    weight: f32,
    grad_log_scales: &wgpu::Buffer,
    terms: &wgpu::Buffer,
) -> Result<()> {
    let nn = u64::from(n);
    check_floats("plane_loss log_scales", log_scales, 3 * nn)?;
    check_floats("plane_loss splats", splats, SPLAT_STRIDE as u64 * nn)?;
    check_floats("plane_loss grad_log_scales", grad_log_scales, 3 * nn)?;
    check_floats("plane_loss terms", terms, 1)?;
    if grad_log_scales == log_scales || grad_log_scales == splats {
        return Err(Error::bad_input(
            "plane_loss grad_log_scales",
            "shares its buffer with an input; the gradient needs a buffer of its own",
        ));
    }
    if !weight.is_finite() {
        return Err(Error::bad_input("plane_loss weight", format!("{weight} must be finite")));
    }
    let p = GeoParams { weight, ..params(n) };
    let gp = ctx.params("plane_loss params", &p);
    let partials = ctx.buffer_zeroed::<[f32; 2]>("plane partial sums", p.num_partials as usize)?;
    let stats = ctx.buffer_zeroed::<f32>("plane sum and count", 2)?;
    let gauss = Work::Threads(n);
    let b = [("gp", &gp), ("log_scales", log_scales), ("plane_splats", splats), ("partials_out", &partials)];
    record(ctx, enc, &spec("plane_partials"), &b, gauss)?;
    let b = [("gp", &gp), ("partials_in", &partials), ("geo_terms", terms), ("geo_stats", &stats)];
    record(ctx, enc, &spec("geo_reduce"), &b, Work::Groups([1, 1, 1]))?;
    let b = [
        ("gp", &gp),
        ("log_scales", log_scales),
        ("plane_splats", splats),
        ("stats_in", &stats),
        ("grad_log_scales", grad_log_scales),
    ];
    record(ctx, enc, &spec("plane_grad"), &b, gauss)
}

/// Records L_dn = weight · mean over the H·W pixels of w(p)·Σ_c |α(p)·n_d(p) − N(p)|, in WORLD
/// space as the reference does (the L1 norm is not rotation invariant): N = Rᵀ·(the blended camera
/// normal, not normalised), n_d = Rᵀ·normalize(a × b) with a = X(x+1) − X(x−1), b = X(y−1) − X(y+1),
/// X = depth · ray through the pixel centre (+0.5, unlike the reference code's integer pixels),
/// α = the rendered alpha (not detached). w = clamp(1 − ĝ, 0, 1)² (detached) with ĝ the min–max
/// normalised (over interior pixels) max of the x and y mean absolute central differences of the GT
/// image; on the 1-pixel border ĝ = 1 (the reference code pads with 1), so w = 0 there. A constant
/// image (max = min) gives ĝ = 0.
///
/// Views: `gbuffer` the whole G-buffer (9 + F channels used from its offset: normal 3..6, alpha
/// 7 + F, depth 8 + F), `image` GT RGB (3 channels), `v_gbuffer` the upstream-gradient view
/// (9 + F channels: normal 3..6, alpha 7 + F, depth 8 + F), into which the gradients are ADDED.
/// `terms[0]` = the unweighted mean. Needs W, H ≥ 3. Nothing runs until the caller submits `enc`.
#[allow(clippy::too_many_arguments)]
pub fn depth_normal_loss(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    gbuffer: ImageView,
    image: ImageView,
    v_gbuffer: ImageView,
    camera: &Camera,
    num_features: u32,
    weight: f32,
    terms: &wgpu::Buffer,
) -> Result<()> {
    camera.validate()?;
    let (w, h) = (camera.width, camera.height);
    if w < 3 || h < 3 {
        return Err(Error::bad_input("depth_normal_loss camera", format!("{w}×{h}: needs at least 3×3 pixels")));
    }
    let pixels = u64::from(w) * u64::from(h);
    if pixels * 6 > u64::from(u32::MAX) {
        return Err(Error::bad_input("depth_normal_loss camera", format!("{w}×{h}: too many pixels")));
    }
    let pixels = pixels as u32;
    check_view("depth_normal_loss gbuffer", &gbuffer, 9 + num_features, pixels)?;
    check_view("depth_normal_loss image", &image, 3, pixels)?;
    check_view("depth_normal_loss v_gbuffer", &v_gbuffer, 9 + num_features, pixels)?;
    check_floats("depth_normal_loss terms", terms, 1)?;
    if v_gbuffer.buffer == gbuffer.buffer || v_gbuffer.buffer == image.buffer {
        return Err(Error::bad_input(
            "depth_normal_loss v_gbuffer",
            "shares its buffer with an input; the gradient needs a buffer of its own",
        ));
    }
    if !weight.is_finite() {
        return Err(Error::bad_input("depth_normal_loss weight", format!("{weight} must be finite")));
    }
    let p = GeoParams {
        cam: camera.into(),
        gb: gbuffer.into(),
        img: image.into(),
        vg: v_gbuffer.into(),
        num_features,
        fixed_denominator: 1,
        weight,
        denominator: pixels as f32,
        ..params(pixels)
    };
    let gp = ctx.params("depth_normal_loss params", &p);
    let n = pixels as usize;
    let gmap = ctx.buffer_zeroed::<f32>("dn image gradient", n)?;
    let diff = ctx.buffer_zeroed::<f32>("dn difference-vector gradients", 6 * n)?;
    let range_partials = ctx.buffer_zeroed::<[f32; 2]>("dn image gradient min/max", p.num_partials as usize)?;
    let range = ctx.buffer_zeroed::<f32>("dn image gradient range", 2)?;
    let partials = ctx.buffer_zeroed::<[f32; 2]>("dn partial sums", p.num_partials as usize)?;
    let stats = ctx.buffer_zeroed::<f32>("dn sum", 2)?;
    let threads = Work::Threads(pixels);
    let one = Work::Groups([1, 1, 1]);
    record(
        ctx,
        enc,
        &spec("dn_image_grad"),
        &[("gp", &gp), ("dn_image", image.buffer), ("dn_gmap", &gmap), ("partials_out", &range_partials)],
        threads,
    )?;
    record(
        ctx,
        enc,
        &spec("dn_image_range"),
        &[("gp", &gp), ("partials_in", &range_partials), ("geo_stats", &range)],
        one,
    )?;
    let b = [
        ("gp", &gp),
        ("dn_gbuffer", gbuffer.buffer),
        ("dn_gmap_in", &gmap),
        ("stats_in", &range),
        ("dn_vgrad", v_gbuffer.buffer),
        ("dn_diff", &diff),
        ("partials_out", &partials),
    ];
    record(ctx, enc, &spec("dn_forward"), &b, threads)?;
    record(
        ctx,
        enc,
        &spec("dn_depth_grad"),
        &[("gp", &gp), ("dn_diff_in", &diff), ("dn_vgrad", v_gbuffer.buffer)],
        threads,
    )?;
    record(
        ctx,
        enc,
        &spec("geo_reduce"),
        &[("gp", &gp), ("partials_in", &partials), ("geo_terms", terms), ("geo_stats", &stats)],
        one,
    )
}
