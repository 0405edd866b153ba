//! CPU reference for TSDF integration: the oracle the WGSL kernel is tested against.
//!
//! One depth map is fused into one [`TsdfChunk`] with Open3D's rule, voxel by voxel:
//!
//! 1. `p = origin + (index + 0.5) · voxel_size` (the voxel centre, see [`super::volume`]), then
//!    `q = R p + t` with the world-to-camera matrix; skip if `q.z ≤ 0`.
//! 2. `(u, v) = (P₀ · [p, 1], P₁ · [p, 1]) · (1 / q.z)` with `P = K M` (rounded to `f32` once per
//!    view, [`projection`]), i.e. `u = (K₀₀ q.x + K₀₁ q.y) / q.z + K₀₂` and alike. Pixel `(px, py)`
//!    has its centre at `(px + 0.5, py + 0.5)`, so the nearest pixel is `(⌊u⌋, ⌊v⌋)`; skip if it
//!    is outside the image.
//! 3. `d = depth[py · W + px]` (z-depth, not ray length). The pixel has *no depth* if the mask is
//!    `false` there, if `d` is not `> 0` (0, negative, NaN), if it is infinite, or if `d > max_depth`. Without
//!    [`Integration::free_space`] such a pixel is skipped (Open3D); with it, the voxel is observed
//!    as free space, `tsdfₙ = 1`, if `q.z ≤ max_depth`, and its colour is left alone.
//! 4. `sdf = d − q.z`; skip if `sdf < −truncation`; `tsdfₙ = min(1, sdf · (1 / truncation))`.
//! 5. Running mean with weight 1 per observation: `tsdf ← (tsdf·w + tsdfₙ)/(w + 1)`, then
//!    `w ← w + 1`. The colour is the running mean of the observations that carry one (step 4 in a
//!    view with colour), counted by `color_weight`: `c ← (c·w_c + rgb)/(w_c + 1)`, `w_c ← w_c + 1`.
//!    When every view has colour and free space is off, `w_c = w` and this is Open3D's rule.
//!
//! All per-voxel arithmetic is `f32`, in the order above, so the GPU kernel can match it closely.
//! Cameras follow OpenCV: x right, y down, z forward.

use rayon::prelude::*;

use super::{invalid, TsdfChunk};
use crate::error::Result;

/// A pinhole camera: intrinsics, extrinsics and image size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Intrinsics `K`, row-major; the last row must be `[0, 0, 1]`. Pixel centres are at `+0.5`.
    pub k: [[f64; 3]; 3],
    /// World-to-camera rigid transform, row-major 4×4 (`q = M · [p, 1]`).
    pub world_to_camera: [[f64; 4]; 4],
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
}

/// One view to integrate: a camera, its z-depth map and optional colour and mask (all H×W, row-major).
#[derive(Clone, Copy, Debug)]
pub struct DepthView<'a> {
    /// The camera that took the view.
    pub camera: &'a Camera,
    /// Z-depth per pixel, `H·W` values; `0` (or NaN, or negative) means no depth.
    pub depth: &'a [f32],
    /// Linear RGB in `[0, 1]`, `H·W·3` values, pixel-interleaved.
    pub color: Option<&'a [f32]>,
    /// `true` where the pixel may be used; `false` pixels are ignored ("masked out").
    pub mask: Option<&'a [bool]>,
}

/// The integration rule's options (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Integration {
    /// Depth cut-off: depth values above it count as no depth (`f32::INFINITY` for none).
    pub max_depth: f32,
    /// Observe pixels without depth (masked out, 0, beyond the cut-off) as free space up to the
    /// cut-off, instead of skipping them as Open3D does.
    pub free_space: bool,
}

/// Integrates one view into `chunk` with Open3D's rule and returns how many voxels it updated.
///
/// `max_depth` is the depth cut-off (depth values above it are ignored; pass `f32::INFINITY` for
/// none). Errors if a buffer length disagrees with the camera's size or `K` is not a pinhole matrix.
pub fn integrate(chunk: &mut TsdfChunk, view: &DepthView<'_>, max_depth: f32) -> Result<u64> {
    let rule = Integration { max_depth, free_space: false };
    integrate_with(chunk, view, &rule)
}

/// [`integrate`] with every option of the rule.
pub fn integrate_with(chunk: &mut TsdfChunk, view: &DepthView<'_>, rule: &Integration) -> Result<u64> {
    let max_depth = rule.max_depth;
    let free_space = rule.free_space;
    chunk.validate()?;
    if chunk.color_weight.is_empty() {
        chunk.color_weight = chunk.weight.clone();
    }
    check_view(view)?;
    let cam = view.camera;
    let (w, h) = (cam.width, cam.height);
    let m = projection(cam);
    let spec = chunk.spec;
    let origin = spec.origin.map(|x| x as f32);
    let vs = spec.voxel_size as f32;
    let trunc = spec.truncation as f32;
    let inv_trunc = 1.0 / trunc;
    let [nx, ny, _] = chunk.dims;
    let off = chunk.offset;
    let plane = nx * ny;
    let (wf, hf) = (w as f32, h as f32);

    let updated: u64 = chunk
        .tsdf
        .par_chunks_mut(plane)
        .zip(chunk.weight.par_chunks_mut(plane))
        .zip(chunk.color.par_chunks_mut(plane))
        .zip(chunk.color_weight.par_chunks_mut(plane))
        .enumerate()
        .map(|(z, (((tsdf, weight), color), color_weight))| {
            let mut count = 0u64;
            let pz = origin[2] + ((off[2] + z) as f32 + 0.5) * vs;
            for y in 0..ny {
                let py = origin[1] + ((off[1] + y) as f32 + 0.5) * vs;
                for x in 0..nx {
                    let px = origin[0] + ((off[0] + x) as f32 + 0.5) * vs;
                    let pu = m[0][0] * px + m[0][1] * py + m[0][2] * pz + m[0][3];
                    let pv = m[1][0] * px + m[1][1] * py + m[1][2] * pz + m[1][3];
                    let cz = m[2][0] * px + m[2][1] * py + m[2][2] * pz + m[2][3];
                    // Each guard names the condition to keep, so that NaN fails it.
                    let in_front = cz > 0.0;
                    if !in_front {
                        continue;
                    }
                    let iz = 1.0 / cz;
                    let u = pu * iz;
                    let v = pv * iz;
                    if !(u >= 0.0 && u < wf && v >= 0.0 && v < hf) {
                        continue;
                    }
                    let pix = (v.floor() as usize).min(h - 1) * w + (u.floor() as usize).min(w - 1);
                    let unmasked = view.mask.is_none_or(|mask| mask[pix]);
                    let d = view.depth[pix];
                    let obs;
                    let mut rgb = None;
                    if unmasked && d > 0.0 && d.is_finite() && d <= max_depth {
                        let sdf = d - cz;
                        let within_truncation = sdf >= -trunc;
                        if !within_truncation {
                            continue;
                        }
                        obs = (sdf * inv_trunc).min(1.0);
                        rgb = view.color.map(|c| &c[pix * 3..pix * 3 + 3]);
                    } else {
                        let before_cut_off = cz <= max_depth;
                        if !(free_space && before_cut_off) {
                            continue;
                        }
                        obs = 1.0;
                    }
                    let i = x + nx * y;
                    let w_old = weight[i];
                    let w_new = w_old + 1.0;
                    tsdf[i] = (tsdf[i] * w_old + obs) / w_new;
                    weight[i] = w_new;
                    if let Some(rgb) = rgb {
                        let c_old = color_weight[i];
                        let c_new = c_old + 1.0;
                        for ch in 0..3 {
                            color[i][ch] = (color[i][ch] * c_old + rgb[ch]) / c_new;
                        }
                        color_weight[i] = c_new;
                    }
                    count += 1;
                }
            }
            count
        })
        .sum();
    Ok(updated)
}

/// Checks a view's buffer lengths against its camera and that `K` is a pinhole matrix.
pub(crate) fn check_view(view: &DepthView<'_>) -> Result<()> {
    let cam = view.camera;
    let (w, h) = (cam.width, cam.height);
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
/// to `f32`: the per-view matrix both the reference and the GPU kernel project with.
pub fn projection(cam: &Camera) -> [[f32; 4]; 3] {
    let (k, m) = (cam.k, cam.world_to_camera);
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|i| k[r][i] * m[i][c]).sum::<f64>() as f32))
}
