//! CPU reference for TSDF integration: the oracle the WGSL kernel (`mesh::fusion`) is tested against.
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

use crate::error::{Error, Result};
use crate::mesh::{DepthView, Integration, TsdfChunk};
use crate::render::Camera;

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
    check(view)?;
    let cam = view.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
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

/// The view's buffers must have the camera's size (the reference's own check, not the fusion's).
fn check(view: &DepthView<'_>) -> Result<()> {
    let n = view.camera.width as usize * view.camera.height as usize;
    let sizes = [
        ("depth", view.depth.len(), n),
        ("colour", view.color.map_or(3 * n, <[f32]>::len), 3 * n),
        ("mask", view.mask.map_or(n, <[bool]>::len), n),
    ];
    match sizes.iter().find(|(_, got, want)| got != want || n == 0) {
        Some((what, got, want)) => {
            Err(Error::bad_input("reference TSDF", format!("{what} has {got} values, want {want}")))
        }
        None => Ok(()),
    }
}

/// The rows of `P = K · M`, computed in `f64` and rounded to `f32` once per view.
pub fn projection(cam: &Camera) -> [[f32; 4]; 3] {
    let mut p = [[0.0f32; 4]; 3];
    for (r, row) in p.iter_mut().enumerate() {
        for (c, out) in row.iter_mut().enumerate() {
            let dot: f64 = (0..3).map(|i| f64::from(cam.k[r][i]) * f64::from(cam.viewmat[i][c])).sum();
            *out = dot as f32;
        }
    }
    p
}
