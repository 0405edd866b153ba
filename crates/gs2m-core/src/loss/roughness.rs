//! Multi-view roughness supervision L_ro (method §2.8, paper §3.2 "Multi-view roughness
//! supervision"): GT gray patches of the reference view warped into a nearby view by the rendered
//! plane's homography; their NCC error says whether the surface looks the same from both views
//! (diffuse: push the roughness up) or not (view-dependent: push it down).
//!
//! Kernels (shaders/roughness.wgsl): `ro_error` (one invocation per reference pixel: occlusion
//! test, patches, NCC or gradient-patch NCC, e = tanh(k_ro·(L_NCC − λ_ref)), the keep rule, and
//! per-workgroup sums), `ro_reduce` (one workgroup, fixed order → `terms`), `ro_grad` (ADDS
//! weight·e/kept into the roughness slot of `v_gbuffer`). Deterministic; no atomics.
//!
//! Choices: every valid reference pixel is used (no random subsampling to 102 400; a caller that
//! wants it can pass fewer pixels); the gray images may be finer than the renders ([`Gray`]: the
//! reference samples NCC at the original resolution), each tap's ray through its own gray pixel
//! centre and the plane taken at the render pixel; pixel centres are at +0.5 for the rays, the
//! patches and the projection alike (the reference code's multi-view part uses integer pixels).
//! Patches are 7×7 ([`RO_PATCH_RADIUS`] = 3, the code's size; the paper says 3×3): measured on the
//! synthetic Lambertian/mirror pair of tests/roughness.rs, both sizes separate the two, 7×7 with a
//! wider margin and fewer textureless fall-backs (see the test log).
//! Everything up to e is detached; only R(p) carries a gradient.

use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};
use crate::loss::{check_grays, Gray, ImageView, MapView};
use crate::render::params::{GEOM_CHANNELS, MAX_FEATURES};
use crate::render::Camera;
use crate::shading::{check_distinct, check_floats, check_view};

/// Patch half-size h of [`roughness_loss`]: (2h + 1)² = 49 taps.
pub const RO_PATCH_RADIUS: u32 = 3;
/// Largest supported patch half-size (registers hold two (2h+1)² patches).
pub const RO_MAX_PATCH_RADIUS: u32 = 4;
/// Floats [`roughness_loss`] writes into `terms`: [L_ro, kept pixels, valid pixels, mean L_NCC].
pub const RO_TERMS: u32 = 4;
const RO_WG: u32 = 256;

gpu_struct! {
    /// `RoParams` of roughness.wgsl, byte for byte.
    struct RoParams {
        rel: [[f32; 4]; 3],
        t_rel: [f32; 4],
        ref_focal: [f32; 2],
        ref_principal: [f32; 2],
        nb_focal: [f32; 2],
        nb_principal: [f32; 2],
        ref_w: u32,
        ref_h: u32,
        nb_w: u32,
        nb_h: u32,
        gb: MapView,
        nb: MapView,
        vg: MapView,
        num_partials: u32,
        gray_scale: u32,
        lambda_ref: f32,
        k_ro: f32,
        weight: f32,
        pad1: f32,
    }
}

/// The layout of [`RoParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<RoParams>(kernel_specs().swap_remove(0))
}

fn spec(entry: &'static str, num_features: u32, radius: u32) -> KernelSpec {
    KernelSpec::new(shaders::ROUGHNESS, entry).with("NUM_FEATURES", num_features).with("PATCH_RADIUS", radius)
}

/// Every kernel variant of this module (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    let mut v = Vec::new();
    for f in 4..=MAX_FEATURES as u32 {
        for r in [1, RO_PATCH_RADIUS] {
            for e in ["ro_error", "ro_reduce", "ro_grad"] {
                v.push(spec(e, f, r));
            }
        }
    }
    v
}

/// The relative pose (R_rel = R_n R_rᵀ, t_rel = t_n − R_rel t_r), in f64 then rounded.
fn relative_pose(r: &Camera, n: &Camera) -> ([[f32; 4]; 3], [f32; 4]) {
    let rot =
        |c: &Camera| -> [[f64; 3]; 3] { std::array::from_fn(|i| std::array::from_fn(|j| f64::from(c.viewmat[i][j]))) };
    let tr = |c: &Camera| -> [f64; 3] { std::array::from_fn(|i| f64::from(c.viewmat[i][3])) };
    let (rr, rn, t_r, t_n) = (rot(r), rot(n), tr(r), tr(n));
    let mut rel = [[0.0f64; 3]; 3];
    for (i, row) in rel.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| rn[i][k] * rr[j][k]).sum();
        }
    }
    let t: [f64; 3] = std::array::from_fn(|i| t_n[i] - (0..3).map(|k| rel[i][k] * t_r[k]).sum::<f64>());
    (rel.map(|row| [row[0] as f32, row[1] as f32, row[2] as f32, 0.0]), [t[0] as f32, t[1] as f32, t[2] as f32, 0.0])
}

/// Records L_ro = mean over kept pixels of e·R (method §2.8) for the reference render `ref_gbuffer`
/// (a view whose `offset` is channel 0 of the G-buffer layout; roughness = feature 3, so F ≥ 4)
/// with its GT gray image `ref_gray` against a nearby view: `nb_depth`, a view of its depth channel
/// for the occlusion test (so the nearby render may carry any number of features), and `nb_gray` at
/// the same scale. Patches have half-size `patch_radius` (1 = 3×3 as the paper, 3 = 7×7 as the
/// code; gs2m uses [`RO_PATCH_RADIUS`]). ADDS weight·e/kept into the roughness slot (7 + 3) of
/// `v_gbuffer` (gradient layout, `offset` = its channel 0) and writes [`RO_TERMS`] floats into
/// `terms`: the unweighted L_ro, the kept and valid pixel counts and the mean NCC error over valid
/// pixels. Typical values: λ_ref 0.6–1.0, k_ro = 8, weight 1e-4.
#[allow(clippy::too_many_arguments)]
pub fn roughness_loss(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    ref_gbuffer: ImageView,
    ref_gray: Gray,
    ref_cam: &Camera,
    nb_depth: ImageView,
    nb_gray: Gray,
    nb_cam: &Camera,
    num_features: u32,
    lambda_ref: f32,
    k_ro: f32,
    weight: f32,
    v_gbuffer: ImageView,
    terms: &wgpu::Buffer,
    patch_radius: u32,
) -> Result<()> {
    ref_cam.validate()?;
    nb_cam.validate()?;
    if !(4..=MAX_FEATURES as u32).contains(&num_features) {
        return Err(Error::bad_input(
            "roughness_loss num_features",
            format!("is {num_features}; roughness is feature 3, so F must be 4..={MAX_FEATURES}"),
        ));
    }
    if !(1..=RO_MAX_PATCH_RADIUS).contains(&patch_radius) {
        return Err(Error::bad_input(
            "roughness_loss patch_radius",
            format!("is {patch_radius}; use 1..={RO_MAX_PATCH_RADIUS}"),
        ));
    }
    if ![lambda_ref, k_ro, weight].iter().all(|v| v.is_finite()) {
        return Err(Error::bad_input(
            "roughness_loss",
            format!("lambda_ref {lambda_ref}, k_ro {k_ro} and weight {weight} must be finite"),
        ));
    }
    let rp_pixels = ref_cam.width * ref_cam.height;
    let nb_pixels = nb_cam.width * nb_cam.height;
    let channels = GEOM_CHANNELS as u32 + num_features + 2;
    check_view("roughness_loss ref_gbuffer", &ref_gbuffer, channels, rp_pixels)?;
    check_view("roughness_loss nb_depth", &nb_depth, 1, nb_pixels)?;
    check_view("roughness_loss v_gbuffer", &v_gbuffer, channels, rp_pixels)?;
    let gray_scale = check_grays("roughness_loss", (&ref_gray, ref_cam), (&nb_gray, nb_cam))?;
    let (ref_gray, nb_gray) = (ref_gray.buffer, nb_gray.buffer);
    check_floats("roughness_loss terms", terms, u64::from(RO_TERMS))?;
    let inputs = [ref_gbuffer.buffer, ref_gray, nb_depth.buffer, nb_gray];
    check_distinct("roughness_loss v_gbuffer", v_gbuffer.buffer, &inputs)?;
    check_distinct(
        "roughness_loss terms",
        terms,
        &[ref_gbuffer.buffer, ref_gray, nb_depth.buffer, nb_gray, v_gbuffer.buffer],
    )?;
    let (rel, t_rel) = relative_pose(ref_cam, nb_cam);
    let num_partials = rp_pixels.div_ceil(RO_WG);
    let p = RoParams {
        rel,
        t_rel,
        ref_focal: [ref_cam.k[0][0], ref_cam.k[1][1]],
        ref_principal: [ref_cam.k[0][2], ref_cam.k[1][2]],
        nb_focal: [nb_cam.k[0][0], nb_cam.k[1][1]],
        nb_principal: [nb_cam.k[0][2], nb_cam.k[1][2]],
        ref_w: ref_cam.width,
        ref_h: ref_cam.height,
        nb_w: nb_cam.width,
        nb_h: nb_cam.height,
        gb: ref_gbuffer.into(),
        nb: nb_depth.into(),
        vg: v_gbuffer.into(),
        num_partials,
        gray_scale,
        lambda_ref,
        k_ro,
        weight,
        pad1: 0.0,
    };
    let rp = ctx.params("roughness params", &p);
    let e_map = ctx.buffer_zeroed::<f32>("ro e map", rp_pixels as usize)?;
    let partials = ctx.buffer_zeroed::<[f32; 4]>("ro partials", num_partials as usize)?;
    let s = |e| spec(e, num_features, patch_radius);
    let b = [
        ("rp", &rp),
        ("ro_gbuffer", ref_gbuffer.buffer),
        ("ref_gray", ref_gray),
        ("nb_gbuffer", nb_depth.buffer),
        ("nb_gray", nb_gray),
        ("e_map", &e_map),
        ("ro_partials", &partials),
    ];
    record(ctx, enc, &s("ro_error"), &b, Work::Threads(rp_pixels))?;
    record(
        ctx,
        enc,
        &s("ro_reduce"),
        &[("rp", &rp), ("ro_partials_in", &partials), ("ro_terms", terms)],
        Work::Groups([1, 1, 1]),
    )?;
    let b = [("rp", &rp), ("e_map_in", &e_map), ("ro_terms_in", terms), ("v_gbuffer", v_gbuffer.buffer)];
    record(ctx, enc, &s("ro_grad"), &b, Work::Threads(rp_pixels))
}
