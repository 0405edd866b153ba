//! Deferred split-sum Cook–Torrance shading of the G-buffer (method §4.1–4.2) and its backward.
//!
//! Kernels (shaders/shade.wgsl): `shade` (one invocation per pixel) writes `[H, W, 9]`:
//! pbr = clamp(diffuse + specular, 0, 1), diffuse, specular. [`shade_backward`] records
//! `shade_backward` (per pixel: the albedo gradient ADDED into `v_gbuffer`, plus 12
//! (texel key, contribution) entries: 4 bilinear taps of the irradiance map and 2 × 4 trilinear taps
//! of the specular levels), the crate's stable radix sort of the entries by texel key, and
//! `shade_gather` (the first entry of each run of equal keys sums the run in sorted order and ADDS
//! it into `EnvMips::grad_maps`). The sort is stable, so each texel's sum runs in pixel order:
//! bit-identical run to run, no float atomics. Scratch: 20 bytes per entry (12 per pixel) plus the
//! sort's ping-pong copy.
//!
//! The method detaches the normal and the roughness in the shading (§4.1), so by default the only
//! G-buffer gradient is the albedo's: dL/da = g·(Irr + Pref·LUT_A·m), zero where the albedo or
//! the colour was clamped (PyTorch's clamp passes on the closed interval). [`ShadeGrads`] turns
//! on the two others: the normal's (through the irradiance lookup, the reflection direction and
//! the LUT's n·v column) and the roughness's (through the mip blend, the LUT's roughness row and
//! the metallic 1 − R). The alpha inside the metallic is always detached. [`Metallic::Learned`]
//! reads the metallic from feature 4 instead (the paper's future work), weighs the diffuse by
//! 1 − m (the metallic-roughness model that glTF's textures mean; the method's rule keeps the full
//! diffuse) and always returns its gradient: L_pbr is what teaches it.

use super::envmap::EnvMips;
use super::{check_distinct, check_floats, check_view, LUT_RES};
use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, sort, GpuContext, KernelSpec, Work};
use crate::loss::{ImageView, MapView, PixelCamera};
use crate::render::params::{GEOM_CHANNELS, MAX_FEATURES};
use crate::render::Camera;

pub use super::envmap::equirect;

/// Floats per pixel of `shade`'s output: pbr (3), diffuse (3), specular (3).
pub const SHADE_STRIDE: u32 = 9;
/// Texel-gradient entries per pixel.
pub const ENTRIES_PER_PIXEL: u32 = 12;
/// Pixels with alpha at or below this are background.
pub const SHADE_ALPHA_MIN: f32 = 1e-4;

gpu_struct! {
    /// `ShadeParams` of shade.wgsl, byte for byte.
    struct ShadeParams {
        cam: PixelCamera,
        gb: MapView,
        vp: MapView,
        vg: MapView,
        pad0: [u32; 2],
        background: [f32; 4],
        num_entries: u32,
        grads: u32,
        metallic: u32,
        pad: u32,
    }
}

/// The layout of [`ShadeParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<ShadeParams>(kernel_specs().swap_remove(0))
}

/// Which detached G-buffer inputs of the shading get gradients besides the albedo (both off in
/// the method).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ShadeGrads {
    /// dL/dnormal into the normal slots.
    pub normal: bool,
    /// dL/droughness into the roughness slot.
    pub roughness: bool,
}

/// Where the shading's metallic m comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Metallic {
    /// GS-2M's rule: m = clamp(1 − R, 0, 1)·alpha from the roughness R (feature 3), diffuse Irr·a.
    #[default]
    Rule,
    /// A learned channel at feature 4 (so F ≥ 5), blended like the albedo: m = clamp(M, 0, 1),
    /// diffuse (1 − m)·Irr·a.
    Learned,
}

impl ShadeGrads {
    /// shade.wgsl's `grads` bits.
    fn bits(self) -> u32 {
        u32::from(self.normal) | u32::from(self.roughness) << 1
    }
}

fn spec(entry: &'static str, num_features: u32) -> KernelSpec {
    KernelSpec::new(shaders::SHADE, entry).with("NUM_FEATURES", num_features)
}

/// Every kernel variant of this module (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    let mut v = Vec::new();
    for f in 4..=MAX_FEATURES as u32 {
        for e in ["shade", "shade_backward", "shade_gather"] {
            v.push(spec(e, f));
        }
    }
    v
}

fn setup(
    what: &str,
    gbuffer: &ImageView,
    num_features: u32,
    metallic: Metallic,
    camera: &Camera,
    lut: &wgpu::Buffer,
) -> Result<(ShadeParams, u32)> {
    camera.validate()?;
    let (min, reads) = match metallic {
        Metallic::Rule => (4, "albedo (features 0..3) and roughness (feature 3)"),
        Metallic::Learned => (5, "albedo (features 0..3), roughness (feature 3) and metallic (feature 4)"),
    };
    if !(min..=MAX_FEATURES as u32).contains(&num_features) {
        return Err(Error::bad_input(
            format!("{what} num_features"),
            format!("is {num_features}; shading reads {reads}, so F must be {min}..={MAX_FEATURES}"),
        ));
    }
    let pixels = u64::from(camera.width) * u64::from(camera.height);
    if pixels * u64::from(ENTRIES_PER_PIXEL) * 3 > u64::from(u32::MAX) {
        return Err(Error::bad_input(
            format!("{what} size"),
            format!("{}×{} is too large to shade in one call", camera.width, camera.height),
        ));
    }
    let pixels = pixels as u32;
    check_view(&format!("{what} gbuffer"), gbuffer, GEOM_CHANNELS as u32 + num_features + 2, pixels)?;
    check_floats(&format!("{what} lut"), lut, 2 * u64::from(LUT_RES * LUT_RES))?;
    let p = ShadeParams {
        cam: camera.into(),
        gb: (*gbuffer).into(),
        vp: MapView { stride: 0, offset: 0 },
        vg: MapView { stride: 0, offset: 0 },
        pad0: [0; 2],
        background: [0.0; 4],
        num_entries: pixels * ENTRIES_PER_PIXEL,
        grads: 0,
        metallic: u32::from(metallic == Metallic::Learned),
        pad: 0,
    };
    Ok((p, pixels))
}

/// Records the shading of `gbuffer` (a view whose `offset` is channel 0 of the G-buffer layout:
/// colour 0..3, camera normal 3..6, distance 6, features 7..7+F, alpha 7+F; albedo = features 0..3,
/// roughness = feature 3, so F ≥ 4, and the metallic as `metallic` says) seen by `camera`, under
/// the environment `mips` (as left by
/// `build_mips`) with the split-sum `lut`, into `out` (`[H, W, 9]`: pbr, diffuse, specular).
/// Background pixels (alpha ≤ 1e-4 or a zero normal) get pbr = `background`, diffuse = specular = 0.
#[allow(clippy::too_many_arguments)]
pub fn shade(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    gbuffer: ImageView,
    num_features: u32,
    metallic: Metallic,
    camera: &Camera,
    mips: &EnvMips,
    lut: &wgpu::Buffer,
    background: [f32; 3],
    out: &wgpu::Buffer,
) -> Result<()> {
    let (mut p, pixels) = setup("shade", &gbuffer, num_features, metallic, camera, lut)?;
    check_floats("shade out", out, u64::from(SHADE_STRIDE) * u64::from(pixels))?;
    check_distinct("shade out", out, &[gbuffer.buffer, lut, &mips.maps])?;
    if !background.iter().all(|v| v.is_finite()) {
        return Err(Error::bad_input("shade background", format!("{background:?} must be finite")));
    }
    p.background = [background[0], background[1], background[2], 0.0];
    let sp = ctx.params("shade params", &p);
    let b = [
        ("sp", &sp),
        ("ep", mips.params(0)?),
        ("gbuffer", gbuffer.buffer),
        ("maps", &mips.maps),
        ("lut", lut),
        ("shade_out", out),
    ];
    record(ctx, enc, &spec("shade", num_features), &b, Work::Threads(pixels))
}

/// Records the backward of [`shade`] for dL/dpbr `v_pbr` (3 channels at `v_pbr.offset`): ADDS
/// dL/dalbedo into `v_gbuffer` (a view whose `offset` is channel 0 of the gradient layout
/// `[7 + F channels, alpha, depth]`: the albedo slots 7..10, plus the normal slots 3..6 and the
/// roughness slot 10 where `grads` asks, the metallic slot 11 for [`Metallic::Learned`]) and
/// dL/dmaps into `mips.grad_maps` (see the module doc
/// for the deterministic scheme). `build_mips_backward` then carries `grad_maps` to the texels.
#[allow(clippy::too_many_arguments)]
pub fn shade_backward(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    gbuffer: ImageView,
    num_features: u32,
    metallic: Metallic,
    camera: &Camera,
    mips: &EnvMips,
    lut: &wgpu::Buffer,
    v_pbr: ImageView,
    v_gbuffer: ImageView,
    grads: ShadeGrads,
) -> Result<()> {
    let (mut p, pixels) = setup("shade_backward", &gbuffer, num_features, metallic, camera, lut)?;
    p.grads = grads.bits();
    check_view("shade_backward v_pbr", &v_pbr, 3, pixels)?;
    check_view("shade_backward v_gbuffer", &v_gbuffer, GEOM_CHANNELS as u32 + num_features + 2, pixels)?;
    check_distinct(
        "shade_backward v_gbuffer",
        v_gbuffer.buffer,
        &[gbuffer.buffer, v_pbr.buffer, lut, &mips.maps, &mips.grad_maps],
    )?;
    p.vp = v_pbr.into();
    p.vg = v_gbuffer.into();
    let n = p.num_entries;
    let sp = ctx.params("shade params", &p);
    let keys = ctx.buffer_zeroed::<u32>("shade entry keys", n as usize)?;
    let values = ctx.buffer_zeroed::<u32>("shade entry ids", n as usize)?;
    let contrib = ctx.buffer_zeroed::<f32>("shade entry contributions", 3 * n as usize)?;
    let b = [
        ("sp", &sp),
        ("ep", mips.params(0)?),
        ("gbuffer", gbuffer.buffer),
        ("maps", &mips.maps),
        ("lut", lut),
        ("v_pbr", v_pbr.buffer),
        ("v_gbuffer", v_gbuffer.buffer),
        ("entry_keys", &keys),
        ("entry_values", &values),
        ("entry_contrib", &contrib),
    ];
    record(ctx, enc, &spec("shade_backward", num_features), &b, Work::Threads(pixels))?;
    // KEY_NONE's low `bits` bits are all ones, above every texel key.
    let bits = 32 - mips.total_texels.leading_zeros();
    let sorted = sort::sort_pairs(ctx, enc, &keys, &values, n, bits)?;
    let b = [
        ("sp", &sp),
        ("sorted_keys", &sorted.keys),
        ("sorted_values", &sorted.values),
        ("contrib_in", &contrib),
        ("grad_maps", &mips.grad_maps),
    ];
    record(ctx, enc, &spec("shade_gather", num_features), &b, Work::Threads(n))
}
