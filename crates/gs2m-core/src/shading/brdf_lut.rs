//! The split-sum DFG lookup table (method §4.3), generated on the device at start-up by
//! `brdf_lut` (shaders/brdf_lut.wgsl): Hammersley GGX importance sampling, never shipped as a blob.
//!
//! Layout `[256 rows = roughness][256 columns = NoV][2 = (A, B)]` f32 at texel centres
//! `r = (i + 0.5)/256`, `NoV = (j + 0.5)/256`. The f64 twin is
//! `crate::reference::shading::brdf_lut_texel` (same sample set).

use crate::error::{Error, Result};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};

/// Texels per side of the LUT.
pub const LUT_RES: u32 = 256;
/// Hammersley samples per texel of [`brdf_lut`]: 1024 keeps the QMC error of A and B within
/// ~6e-3 of a 1024² midpoint quadrature (2.9e-3 with 4096 samples; tests/shading.rs) and takes
/// ~0.5 s on lavapipe (4096: ~2.6 s); use [`brdf_lut_with`] for more.
pub const LUT_SAMPLES: u32 = 1024;

/// The kernel variant for `samples` Hammersley samples per texel.
pub fn kernel_spec(samples: u32) -> KernelSpec {
    KernelSpec::new(shaders::BRDF_LUT, "brdf_lut").with("LUT_SAMPLES", samples)
}

/// The LUT with [`LUT_SAMPLES`] samples per texel: generated on the first call on `ctx` (submits
/// and waits), the same read-only buffer afterwards, so every material run shares one.
pub fn brdf_lut(ctx: &GpuContext) -> Result<wgpu::Buffer> {
    ctx.cached_buffer("brdf lut", || brdf_lut_with(ctx, LUT_SAMPLES))
}

/// Generates the LUT with `samples` (≥ 1) Hammersley samples per texel (submits and waits).
pub fn brdf_lut_with(ctx: &GpuContext, samples: u32) -> Result<wgpu::Buffer> {
    if samples == 0 {
        return Err(Error::bad_input("brdf_lut samples", "must be at least 1"));
    }
    let texels = LUT_RES * LUT_RES;
    let lut = ctx.buffer_zeroed::<f32>("brdf lut", 2 * texels as usize)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    record(ctx, &mut enc, &kernel_spec(samples), &[("lut_out", &lut)], Work::Threads(texels))?;
    ctx.queue.submit([enc.finish()]);
    ctx.finish("brdf_lut")?;
    Ok(lut)
}
