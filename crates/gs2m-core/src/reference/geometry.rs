//! f64 reference of the single-view geometric losses: L_plane (method §2.2) and the depth–normal
//! consistency L_dn (§2.4), written from the definitions; the twins of `loss::geometry`.
//!
//! Maps are row-major (pixel `py · W + px`): depth, alpha `[H, W]`; normals `[H, W, 3]` in CAMERA
//! space (as the G-buffer stores them); the GT image `[H, W, 3]`. Rays go through pixel centres
//! (+0.5), like the rasterizer (the reference code's integer-pixel rays sit half a pixel off).

use glam::DVec3;

use super::{pixel_ray, Camera};

/// F.normalize's floor under the length.
pub const NORMALIZE_EPS: f64 = 1e-12;

/// L_plane: the mean over visible Gaussians (radius > 0) of min_k exp(log_scales\[i\]\[k\]); 0 when
/// none is visible.
pub fn plane_loss(log_scales: &[[f64; 3]], radii: &[f64]) -> f64 {
    let mins: Vec<f64> = log_scales
        .iter()
        .zip(radii)
        .filter(|(_, r)| **r > 0.0)
        .map(|(s, _)| s.iter().copied().fold(f64::INFINITY, f64::min).exp())
        .collect();
    if mins.is_empty() {
        0.0
    } else {
        mins.iter().sum::<f64>() / mins.len() as f64
    }
}

/// Camera-space point X = depth · ray of pixel (x, y).
fn point(depth: &[f64], cam: &Camera, x: usize, y: usize) -> DVec3 {
    DVec3::from_array(pixel_ray(cam, x, y)) * depth[y * cam.width + x]
}

/// Normal from the depth map, camera space: normalize((X(x+1) − X(x−1)) × (X(y−1) − X(y+1)))
/// (x/max(|x|, 1e-12)), zero on the 1-pixel border. It faces the camera.
pub fn depth_normals(depth: &[f64], cam: &Camera) -> Vec<[f64; 3]> {
    let (w, h) = (cam.width, cam.height);
    let mut out = vec![[0.0; 3]; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let a = point(depth, cam, x + 1, y) - point(depth, cam, x - 1, y);
            let b = point(depth, cam, x, y - 1) - point(depth, cam, x, y + 1);
            let c = a.cross(b);
            out[y * w + x] = (c / c.length().max(NORMALIZE_EPS)).to_array();
        }
    }
    out
}

/// The detached image weight w = clamp(1 − ĝ, 0, 1)², ĝ = the min–max normalised (over interior
/// pixels) max of mean_c |I(x+1) − I(x−1)| and mean_c |I(y−1) − I(y+1)|; ĝ = 1 on the border (the
/// reference code pads with 1, so w = 0 there), ĝ = 0 everywhere when max = min.
pub fn image_weight(image: &[f64], w: usize, h: usize) -> Vec<f64> {
    let px = |x: usize, y: usize, c: usize| image[3 * (y * w + x) + c];
    let mut g = vec![f64::NAN; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let gx: f64 = (0..3).map(|c| (px(x + 1, y, c) - px(x - 1, y, c)).abs()).sum::<f64>() / 3.0;
            let gy: f64 = (0..3).map(|c| (px(x, y - 1, c) - px(x, y + 1, c)).abs()).sum::<f64>() / 3.0;
            g[y * w + x] = gx.max(gy);
        }
    }
    let inner = g.iter().copied().filter(|v| !v.is_nan());
    let (lo, hi) = inner.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    g.iter()
        .map(|&v| {
            let gn = if v.is_nan() {
                1.0
            } else if hi > lo {
                (v - lo) / (hi - lo)
            } else {
                0.0
            };
            (1.0 - gn).clamp(0.0, 1.0).powi(2)
        })
        .collect()
}

/// L_dn = mean over the H·W pixels of w(p)·Σ_c |Rᵀ(α·n_d − N)|_c in world space, n_d from
/// [`depth_normals`], N the blended camera normal (not normalised), α the rendered alpha, w from
/// [`image_weight`] of the GT image.
pub fn depth_normal_loss(depth: &[f64], normal: &[f64], alpha: &[f64], image: &[f64], cam: &Camera) -> f64 {
    let (w, h) = (cam.width, cam.height);
    let nd = depth_normals(depth, cam);
    let weight = image_weight(image, w, h);
    let rt = cam.rotation().transpose();
    let mut sum = 0.0;
    for p in 0..w * h {
        let n = DVec3::new(normal[3 * p], normal[3 * p + 1], normal[3 * p + 2]);
        let d = rt * (DVec3::from_array(nd[p]) * alpha[p] - n);
        sum += weight[p] * (d.x.abs() + d.y.abs() + d.z.abs());
    }
    sum / (w * h) as f64
}
