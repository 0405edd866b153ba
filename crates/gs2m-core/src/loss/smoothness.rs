//! Edge-aware smoothness of the G-buffer maps: L_tv on the normals weighted by the (detached)
//! roughness (method §2.6) and L_sm on the BRDF maps (§2.7): TV² of the roughness and TV¹ of the
//! albedo, plus TV² of a learned metallic where there is one, all with the GT-image edge weight
//! exp(−mean_c |ΔI|).
//!
//! Kernels (shaders/smoothness.wgsl): `normal_tv` / `brdf_tv` (one invocation per pixel: the
//! pairs it starts for the loss, the gradient of every pair it belongs to — a gather, no atomics)
//! and `sm_reduce` (fixed order). The normal TV runs on WORLD normals Rᵀ·N_cam, as the reference
//! (the G-buffer holds camera normals; the gradient goes back by R). Blended maps are used as
//! rendered (not normalised, not clamped).

use super::{MapView, PixelCamera};
use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};
use crate::loss::ImageView;
use crate::render::params::{GEOM_CHANNELS, MAX_FEATURES};
use crate::render::Camera;
use crate::shading::{check_distinct, check_floats, check_view};

const SM_WG: u32 = 256;

/// Floats of a smoothness `terms` buffer.
pub const SM_TERMS: u32 = 3;

gpu_struct! {
    /// `SmParams` of smoothness.wgsl, byte for byte.
    struct SmParams {
        cam: PixelCamera,
        gb: MapView,
        img: MapView,
        vg: MapView,
        num_partials: u32,
        metallic: u32,
        inv_y: f32,
        inv_x: f32,
        w_a: f32,
        w_b: f32,
        w_c: f32,
        pad: [u32; 3],
    }
}

/// The layout of [`SmParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<SmParams>(kernel_specs().swap_remove(0))
}

fn spec(entry: &'static str, num_features: u32) -> KernelSpec {
    KernelSpec::new(shaders::SMOOTHNESS, entry).with("NUM_FEATURES", num_features)
}

/// Every kernel variant of this module (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    (4..=MAX_FEATURES as u32).flat_map(|f| ["normal_tv", "brdf_tv", "sm_reduce"].map(|e| spec(e, f))).collect()
}

#[allow(clippy::too_many_arguments)]
fn run(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    entry: &'static str,
    gbuffer: ImageView,
    image: ImageView,
    camera: &Camera,
    num_features: u32,
    weights: [f32; 3],
    metallic: bool,
    v_gbuffer: ImageView,
    terms: &wgpu::Buffer,
) -> Result<()> {
    camera.validate()?;
    let min = if metallic { 5 } else { 4 };
    if !(min..=MAX_FEATURES as u32).contains(&num_features) {
        return Err(Error::bad_input(
            format!("{entry} num_features"),
            format!("is {num_features}; albedo, roughness (and a learned metallic) need F in {min}..={MAX_FEATURES}"),
        ));
    }
    if !weights.iter().all(|w| w.is_finite()) {
        return Err(Error::bad_input(entry, format!("weights {weights:?} must be finite")));
    }
    let (w, h) = (camera.width, camera.height);
    let pixels = w * h;
    let channels = GEOM_CHANNELS as u32 + num_features + 2;
    check_view(&format!("{entry} gbuffer"), &gbuffer, channels, pixels)?;
    check_view(&format!("{entry} image"), &image, 3, pixels)?;
    check_view(&format!("{entry} v_gbuffer"), &v_gbuffer, channels, pixels)?;
    check_floats(&format!("{entry} terms"), terms, u64::from(SM_TERMS))?;
    check_distinct(&format!("{entry} v_gbuffer"), v_gbuffer.buffer, &[gbuffer.buffer, image.buffer, terms])?;
    check_distinct(&format!("{entry} terms"), terms, &[gbuffer.buffer, image.buffer])?;
    let inv = |n: u32| if n == 0 { 0.0 } else { (1.0 / f64::from(n)) as f32 };
    let num_partials = pixels.div_ceil(SM_WG);
    let p = SmParams {
        cam: camera.into(),
        gb: gbuffer.into(),
        img: image.into(),
        vg: v_gbuffer.into(),
        num_partials,
        metallic: u32::from(metallic),
        inv_y: inv((h - 1) * w),
        inv_x: inv(h * (w - 1)),
        w_a: weights[0],
        w_b: weights[1],
        w_c: weights[2],
        pad: [0; 3],
    };
    let smp = ctx.params("smoothness params", &p);
    let partials = ctx.buffer_zeroed::<[f32; 4]>("smoothness partials", num_partials as usize)?;
    let b = [
        ("smp", &smp),
        ("sm_gbuffer", gbuffer.buffer),
        ("sm_image", image.buffer),
        ("v_gbuffer", v_gbuffer.buffer),
        ("sm_partials", &partials),
    ];
    record(ctx, enc, &spec(entry, num_features), &b, Work::Threads(pixels))?;
    let b = [("smp", &smp), ("sm_partials_in", &partials), ("sm_terms", terms)];
    record(ctx, enc, &spec("sm_reduce", num_features), &b, Work::Groups([1, 1, 1]))
}

/// Records L_tv = weight · TV¹_w(N) (method §2.6) on the world normals of `gbuffer` (a view
/// whose `offset` is channel 0 of the G-buffer layout) with the GT `image` (3 channels) as the
/// edge guide and the detached roughness weight w = 0.5·tanh(8·((1 − R) − 0.5)) + 0.5. ADDS the
/// gradient into the camera-normal slots 3..6 of `v_gbuffer` (gradient layout) and writes the
/// unweighted TV into `terms[0]` (`terms[1..3]` = 0; [`SM_TERMS`] floats). The method's weight is
/// λ_n (0.1 by default).
#[allow(clippy::too_many_arguments)]
pub fn normal_tv(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    gbuffer: ImageView,
    image: ImageView,
    camera: &Camera,
    num_features: u32,
    weight: f32,
    v_gbuffer: ImageView,
    terms: &wgpu::Buffer,
) -> Result<()> {
    run(ctx, enc, "normal_tv", gbuffer, image, camera, num_features, [weight, 0.0, 0.0], false, v_gbuffer, terms)
}

/// Records L_sm = λ_sm · TV²(R) + λ_a · TV¹(A) (method §2.7) on the roughness (feature 3) and
/// albedo (features 0..3) of `gbuffer`, edge-aware with the GT `image`, no roughness weight, plus
/// λ_m · TV²(M) on a learned metallic (feature 4) where `lambda_metallic` is `Some(λ_m)`. ADDS
/// the gradients into the roughness, albedo (and metallic) slots of `v_gbuffer` and writes the
/// unweighted [TV²(R), TV¹(A), TV²(M) or 0] into `terms`. The method's weights: λ_sm per scene (0
/// by default), λ_a = 0.01.
#[allow(clippy::too_many_arguments)]
pub fn brdf_smoothness(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    gbuffer: ImageView,
    image: ImageView,
    camera: &Camera,
    num_features: u32,
    lambda_rough: f32,
    lambda_albedo: f32,
    lambda_metallic: Option<f32>,
    v_gbuffer: ImageView,
    terms: &wgpu::Buffer,
) -> Result<()> {
    let weights = [lambda_rough, lambda_albedo, lambda_metallic.unwrap_or(0.0)];
    run(ctx, enc, "brdf_tv", gbuffer, image, camera, num_features, weights, lambda_metallic.is_some(), v_gbuffer, terms)
}
