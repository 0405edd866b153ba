//! CPU reference for TSDF integration: the oracle the WGSL kernel is tested against.
//!
//! One depth map is fused into one [`TsdfChunk`] with Open3D's rule, voxel by voxel:
//!
//! 1. `p = origin + (index + 0.5) · voxel_size` (the voxel centre, see [`super::volume`]), then
//!    `q = R p + t` with the world-to-camera matrix; skip if `q.z ≤ 0`.
//! 2. `u = (K₀₀ q.x + K₀₁ q.y) / q.z + K₀₂`, `v = (K₁₀ q.x + K₁₁ q.y) / q.z + K₁₂`. Pixel `(px, py)`
//!    has its centre at `(px + 0.5, py + 0.5)`, so the nearest pixel is `(⌊u⌋, ⌊v⌋)`; skip if it
//!    is outside the image.
//! 3. `d = depth[py · W + px]` (z-depth, not ray length); skip if `d` is not `> 0`, if
//!    `d > max_depth`, or if the mask is `false` there.
//! 4. `sdf = d − q.z`; skip if `sdf < −truncation`; `tsdf = min(1, sdf / truncation)`.
//! 5. Running mean with weight 1 per observation: `tsdf ← (tsdf·w + tsdfₙ)/(w + 1)`, colour
//!    likewise (views without colour leave the colour as it is), then `w ← w + 1`.
//!
//! All per-voxel arithmetic is `f32`, in the order above, so the GPU kernel can match it closely.
//! Cameras follow OpenCV: x right, y down, z forward.

use rayon::prelude::*;

use super::{MeshError, TsdfChunk};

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

/// Integrates one view into `chunk` and returns how many voxels it updated.
///
/// `max_depth` is the depth cut-off (depth values above it are ignored; pass `f32::INFINITY` for
/// none). Errors if a buffer length disagrees with the camera's size or `K` is not a pinhole matrix.
pub fn integrate(
    chunk: &mut TsdfChunk,
    view: &DepthView<'_>,
    max_depth: f32,
) -> Result<u64, MeshError> {
    chunk.validate()?;
    let cam = view.camera;
    let (w, h) = (cam.width, cam.height);
    if view.depth.len() != w * h {
        return Err(MeshError::invalid(format!(
            "depth map has {} values, the camera is {w}x{h} = {}",
            view.depth.len(),
            w * h
        )));
    }
    if let Some(c) = view.color {
        if c.len() != w * h * 3 {
            return Err(MeshError::invalid(format!(
                "colour image has {} values, expected {w}x{h}x3 = {}",
                c.len(),
                w * h * 3
            )));
        }
    }
    if let Some(m) = view.mask {
        if m.len() != w * h {
            return Err(MeshError::invalid(format!(
                "mask has {} values, the camera is {w}x{h} = {}",
                m.len(),
                w * h
            )));
        }
    }
    if cam.k[2] != [0.0, 0.0, 1.0] {
        return Err(MeshError::invalid(format!(
            "intrinsics must have last row [0, 0, 1], got {:?}",
            cam.k[2]
        )));
    }
    let kk = cam.k.map(|r| r.map(|x| x as f32));
    let m = cam.world_to_camera.map(|r| r.map(|x| x as f32));
    let spec = chunk.spec;
    let origin = spec.origin.map(|x| x as f32);
    let vs = spec.voxel_size as f32;
    let trunc = spec.truncation as f32;
    let [nx, ny, _] = chunk.dims;
    let off = chunk.offset;
    let plane = nx * ny;
    let (wf, hf) = (w as f32, h as f32);

    let updated: u64 = chunk
        .tsdf
        .par_chunks_mut(plane)
        .zip(chunk.weight.par_chunks_mut(plane))
        .zip(chunk.color.par_chunks_mut(plane))
        .enumerate()
        .map(|(z, ((tsdf, weight), color))| {
            let mut count = 0u64;
            let pz = origin[2] + ((off[2] + z) as f32 + 0.5) * vs;
            for y in 0..ny {
                let py = origin[1] + ((off[1] + y) as f32 + 0.5) * vs;
                for x in 0..nx {
                    let px = origin[0] + ((off[0] + x) as f32 + 0.5) * vs;
                    let cx = m[0][0] * px + m[0][1] * py + m[0][2] * pz + m[0][3];
                    let cy = m[1][0] * px + m[1][1] * py + m[1][2] * pz + m[1][3];
                    let cz = m[2][0] * px + m[2][1] * py + m[2][2] * pz + m[2][3];
                    // Each guard names the condition to keep, so that NaN fails it.
                    let in_front = cz > 0.0;
                    if !in_front {
                        continue;
                    }
                    let u = (kk[0][0] * cx + kk[0][1] * cy) / cz + kk[0][2];
                    let v = (kk[1][0] * cx + kk[1][1] * cy) / cz + kk[1][2];
                    if !(u >= 0.0 && u < wf && v >= 0.0 && v < hf) {
                        continue;
                    }
                    let pix = (v.floor() as usize).min(h - 1) * w + (u.floor() as usize).min(w - 1);
                    if let Some(mask) = view.mask {
                        if !mask[pix] {
                            continue;
                        }
                    }
                    let d = view.depth[pix];
                    if !(d > 0.0 && d <= max_depth) {
                        continue;
                    }
                    let sdf = d - cz;
                    let within_truncation = sdf >= -trunc;
                    if !within_truncation {
                        continue;
                    }
                    let obs = (sdf / trunc).min(1.0);
                    let i = x + nx * y;
                    let w_old = weight[i];
                    let w_new = w_old + 1.0;
                    tsdf[i] = (tsdf[i] * w_old + obs) / w_new;
                    if let Some(c) = view.color {
                        let rgb = &c[pix * 3..pix * 3 + 3];
                        for ch in 0..3 {
                            color[i][ch] = (color[i][ch] * w_old + rgb[ch]) / w_new;
                        }
                    }
                    weight[i] = w_new;
                    count += 1;
                }
            }
            count
        })
        .sum();
    Ok(updated)
}
