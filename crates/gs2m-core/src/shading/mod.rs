//! Physically based deferred shading (method §4): the learnable environment cubemap and its
//! prefiltered mip chain ([`envmap`]), the split-sum BRDF lookup table ([`brdf_lut`]) and the
//! Cook–Torrance shading of the G-buffer with its backward ([`shade`]).
//!
//! Everything is recorded into the caller's encoder (except the one-off LUT and the export),
//! gradients are ADDED into the caller's buffers, and every reduction has a fixed order: results
//! are bit-identical run to run. The f64 twins are in [`crate::reference::shading`].

pub mod brdf_lut;
pub mod envmap;
pub mod shade;

pub use brdf_lut::{brdf_lut, LUT_RES, LUT_SAMPLES};
pub use envmap::{build_mips, build_mips_backward, equirect, EnvMap, EnvMips};
pub use shade::{shade, shade_backward};

use crate::error::{Error, Result};
use crate::loss::ImageView;

/// Checks that `channels` floats from `view.offset` fit the stride and the buffer for `pixels`.
pub(crate) fn check_view(what: &str, view: &ImageView, channels: u32, pixels: u32) -> Result<()> {
    if view.stride == 0 || u64::from(view.offset) + u64::from(channels) > u64::from(view.stride) {
        return Err(Error::bad_input(
            what,
            format!(
                "offset {} + {channels} channels must fit in the stride {} floats per pixel",
                view.offset, view.stride
            ),
        ));
    }
    let floats = u64::from(pixels) * u64::from(view.stride);
    if floats > u64::from(u32::MAX) {
        return Err(Error::bad_input(what, format!("{pixels} pixels × stride {} exceeds 2^32 floats", view.stride)));
    }
    let needed = floats - u64::from(view.stride) + u64::from(view.offset) + u64::from(channels);
    if view.buffer.size() / 4 < needed {
        return Err(Error::bad_input(what, format!("holds {} f32, the view needs {needed}", view.buffer.size() / 4)));
    }
    Ok(())
}

/// Checks that `buffer` holds at least `needed` f32.
pub(crate) fn check_floats(what: &str, buffer: &wgpu::Buffer, needed: u64) -> Result<()> {
    if buffer.size() / 4 < needed {
        return Err(Error::bad_input(what, format!("holds {} f32, needs {needed}", buffer.size() / 4)));
    }
    Ok(())
}

/// Errors when a gradient / output buffer is also one of the inputs.
pub(crate) fn check_distinct(what: &str, out: &wgpu::Buffer, inputs: &[&wgpu::Buffer]) -> Result<()> {
    if inputs.contains(&out) {
        return Err(Error::bad_input(what, "shares its buffer with an input; it needs a buffer of its own"));
    }
    Ok(())
}

/// Rows of the world-to-camera rotation R, padded to vec4 (the shaders compute Rᵀ·d as Σ dᵢ·rowᵢ).
pub(crate) fn rotation_rows(camera: &crate::render::Camera) -> [[f32; 4]; 3] {
    let m = camera.viewmat;
    std::array::from_fn(|i| [m[i][0], m[i][1], m[i][2], 0.0])
}
