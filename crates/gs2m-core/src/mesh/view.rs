//! What a fusion integrates: one view's depth map with its camera, the integration rule's
//! options, the checks of a view's buffers and the per-view projection the GPU kernel uses.

use super::invalid;
use crate::error::Result;
use crate::render::Camera;

/// One view to integrate: a camera, its z-depth map and optional colour and mask (all H×W, row-major).
#[derive(Clone, Copy, Debug)]
pub struct DepthView<'a> {
    /// The camera that took the view (OpenCV axes: x right, y down, z forward).
    pub camera: &'a Camera,
    /// Z-depth per pixel, `H·W` values; `0` (or NaN, or negative) means no depth.
    pub depth: &'a [f32],
    /// Linear RGB in `[0, 1]`, `H·W·3` values, pixel-interleaved.
    pub color: Option<&'a [f32]>,
    /// `true` where the pixel may be used; `false` pixels are ignored ("masked out").
    pub mask: Option<&'a [bool]>,
}

/// The integration rule's options (Open3D's rule; `crate::reference::tsdf` writes it out).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Integration {
    /// Depth cut-off: depth values above it count as no depth (`f32::INFINITY` for none).
    pub max_depth: f32,
    /// Observe pixels without depth (masked out, 0, beyond the cut-off) as free space up to the
    /// cut-off, instead of skipping them as Open3D does.
    pub free_space: bool,
}

/// Checks a view's buffer lengths against its camera and that `K` is a pinhole matrix.
pub(crate) fn check_view(view: &DepthView<'_>) -> Result<()> {
    let cam = view.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    if w == 0 || h == 0 {
        return Err(invalid(format!("the camera image must not be empty, got {w}x{h}")));
    }
    if view.depth.len() != w * h {
        return Err(invalid(format!("depth map has {} values, the camera is {w}x{h} = {}", view.depth.len(), w * h)));
    }
    if let Some(c) = view.color {
        if c.len() != w * h * 3 {
            return Err(invalid(format!("colour image has {} values, expected {w}x{h}x3 = {}", c.len(), w * h * 3)));
        }
    }
    if let Some(m) = view.mask {
        if m.len() != w * h {
            return Err(invalid(format!("mask has {} values, the camera is {w}x{h} = {}", m.len(), w * h)));
        }
    }
    if cam.k[2] != [0.0, 0.0, 1.0] {
        return Err(invalid(format!("intrinsics must have last row [0, 0, 1], got {:?}", cam.k[2])));
    }
    Ok(())
}

/// The rows of `P = K · M` (image-plane numerators, then camera z), computed in `f64` and rounded
/// to `f32`: the per-view matrix the GPU kernel projects with.
pub fn projection(cam: &Camera) -> [[f32; 4]; 3] {
    let (k, m) = (cam.k_f64(), cam.viewmat_f64());
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|i| k[r][i] * m[i][c]).sum::<f64>() as f32))
}
