//! Losses on the GPU, recorded into the caller's encoder: each ADDS its gradient into a gradient
//! buffer and writes its unweighted terms into a small buffer by a deterministic reduction.
//!
//! [`image`]: L1 + D-SSIM (method §2.1) and binary cross-entropy (§2.3) on strided views into
//! packed per-pixel buffers; [`geometry`]: L_plane and depth–normal consistency (§2.2, §2.4);
//! [`multiview`]: the multi-view geometric and NCC terms with the occlusion filter (§2.5);
//! [`roughness`]: L_ro (§2.8); [`smoothness`]: L_tv and L_sm (§2.6–2.7). The f64 twins are in
//! `crate::reference`.

pub mod geometry;
pub mod image;
pub mod multiview;
pub mod roughness;
pub mod smoothness;

pub use image::{bce, l1_dssim, ImageView};

/// Largest [`Gray::scale`]: the reference computes NCC at the original resolution of its `-r 2`
/// runs; 4× covers the benchmarks' downscaled runs at a 16× memory cost per gray image.
pub const MAX_GRAY_SCALE: u32 = 4;

/// A GT gray image of the NCC terms (Y = 0.299R + 0.587G + 0.114B): `[s·H, s·W]` for a camera of
/// `W × H`, with `scale` = s. Pixel (x, y) of the camera covers gray pixels s·x .. s·x + s − 1;
/// patches are centred on gray pixel s·x + ⌊s/2⌋ and their taps are one gray pixel apart.
#[derive(Clone, Copy, Debug)]
pub struct Gray<'a> {
    /// The `[s·H, s·W]` values.
    pub buffer: &'a wgpu::Buffer,
    /// s, 1..=[`MAX_GRAY_SCALE`].
    pub scale: u32,
}

impl Gray<'_> {
    /// Checks the scale and that the buffer holds the image of `camera`.
    fn check(&self, what: &str, camera: &Camera) -> Result<()> {
        if !(1..=MAX_GRAY_SCALE).contains(&self.scale) {
            return Err(Error::bad_input(what, format!("scale is {}; use 1..={MAX_GRAY_SCALE}", self.scale)));
        }
        let s = u64::from(self.scale);
        check_floats(what, self.buffer, s * s * u64::from(camera.width) * u64::from(camera.height))
    }
}

/// Checks a reference and a neighbour gray image (`what` names the loss) and returns their
/// common scale.
pub(crate) fn check_grays(what: &str, (r, r_cam): (&Gray, &Camera), (n, n_cam): (&Gray, &Camera)) -> Result<u32> {
    r.check(&format!("{what} ref_gray"), r_cam)?;
    n.check(&format!("{what} nb_gray"), n_cam)?;
    if r.scale != n.scale {
        return Err(Error::bad_input(
            format!("{what} nb_gray"),
            format!("has scale {}, the reference's has {}; they must match", n.scale, r.scale),
        ));
    }
    Ok(r.scale)
}

use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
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

/// Rows of the camera's rotation R (world → camera), padded to vec4 for parameter blocks.
pub(crate) fn rotation_rows(camera: &Camera) -> [[f32; 4]; 3] {
    let m = camera.viewmat;
    std::array::from_fn(|r| [m[r][0], m[r][1], m[r][2], 0.0])
}

gpu_struct! {
    /// `MapView` of frame.wgsl: an [`ImageView`]'s stride and offset inside a parameter block.
    pub struct MapView {
        /// Floats per pixel.
        pub stride: u32,
        /// Index of the first channel used.
        pub offset: u32,
    }
}

impl From<ImageView<'_>> for MapView {
    fn from(v: ImageView<'_>) -> Self {
        Self { stride: v.stride, offset: v.offset }
    }
}

gpu_struct! {
    /// `PixelCamera` of frame.wgsl: a camera inside a parameter block.
    pub struct PixelCamera {
        /// Rows of R (world → camera), xyz used.
        pub rot: [[f32; 4]; 3],
        /// fx, fy.
        pub focal: [f32; 2],
        /// cx, cy.
        pub principal: [f32; 2],
        /// W.
        pub width: u32,
        /// H.
        pub height: u32,
        /// Alignment.
        pub pad: [u32; 2],
    }
}

impl From<&Camera> for PixelCamera {
    fn from(c: &Camera) -> Self {
        Self {
            rot: rotation_rows(c),
            focal: [c.k[0][0], c.k[1][1]],
            principal: [c.k[0][2], c.k[1][2]],
            width: c.width,
            height: c.height,
            pad: [0; 2],
        }
    }
}

/// The layouts of the blocks frame.wgsl shares, each checked in a kernel that composes it.
pub fn frame_layouts() -> Vec<StructLayout> {
    let kernel = geometry::kernel_specs().remove(0);
    vec![StructLayout::of::<MapView>(kernel.clone()), StructLayout::of::<PixelCamera>(kernel)]
}
