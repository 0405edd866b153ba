//! Losses on the GPU, recorded into the caller's encoder: each ADDS its gradient into a gradient
//! buffer and writes its unweighted terms into a small buffer by a deterministic reduction.
//!
//! [`image`]: L1 + D-SSIM (method §2.1) and binary cross-entropy (§2.3) on strided views into
//! packed per-pixel buffers; [`geometry`]: L_plane and depth–normal consistency (§2.2, §2.4);
//! [`multiview`]: the multi-view geometric and NCC terms with the occlusion filter (§2.5);
//! [`roughness`]: L_ro (§2.8); [`smoothness`]: L_tv and L_sm (§2.6–2.7). The f64 twins are in
//! [`crate::reference`].

pub mod geometry;
pub mod image;
pub mod multiview;
pub mod roughness;
pub mod smoothness;

pub use image::{bce, l1_dssim, ImageView};

use crate::error::{Error, Result};
use crate::render::Camera;

/// Checks that `view` holds `channels` floats from its offset for each of `pixels` pixels.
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

/// Rows of the camera's rotation R (world → camera), padded to vec4 for uniform blocks.
pub(crate) fn rotation_rows(camera: &Camera) -> [[f32; 4]; 3] {
    let m = camera.viewmat;
    std::array::from_fn(|r| [m[r][0], m[r][1], m[r][2], 0.0])
}
