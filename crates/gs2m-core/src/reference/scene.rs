//! Seeded test scenes for the reference and the GPU kernels: cameras, Gaussians and cotangents.
//! The scenes avoid every threshold of spec-render.md by a margin, so finite differences and
//! f32-vs-f64 comparisons do not straddle a decision.

use glam::DVec3;

use super::math::{normalize_quat, quat_to_rotmat};
use super::sh::{eval_sh, num_sh_coeffs};
use super::{Camera, GBuffer, GBufferGrads, Gaussians, SplitMix64, FRUSTUM_CLAMP};

/// The near plane [`random_scene`] assumes (the [`RenderOptions`](super::RenderOptions) default).
pub const SCENE_NEAR: f64 = 0.01;

/// An OpenCV camera at `eye` looking at `target` (world up +y, so image y points to world −y),
/// with fy = 1.04·fx and the principal point off-centre, cx = W/2 + 0.63 and cy = H/2 − 0.41,
/// so that swapped focal lengths or a centred principal point show up in tests.
pub fn look_at_camera(eye: [f64; 3], target: [f64; 3], width: usize, height: usize, fx: f64) -> Camera {
    let eye = DVec3::from_array(eye);
    let forward = (DVec3::from_array(target) - eye).normalize();
    let down = if forward.cross(DVec3::Y).length() > 1e-6 { -DVec3::Y } else { DVec3::Z };
    let right = down.cross(forward).normalize();
    let down = forward.cross(right);
    let rows = [right, down, forward];
    let t = [0, 1, 2].map(|r| -rows[r].dot(eye));
    let mut viewmat = [[0.0; 4]; 4];
    for r in 0..3 {
        viewmat[r] = [rows[r].x, rows[r].y, rows[r].z, t[r]];
    }
    viewmat[3] = [0.0, 0.0, 0.0, 1.0];
    let (w, h) = (width as f64, height as f64);
    Camera { viewmat, k: [[fx, 0.0, 0.5 * w + 0.63], [0.0, 1.04 * fx, 0.5 * h - 0.41], [0.0, 0.0, 1.0]], width, height }
}

/// Where a Gaussian of [`random_scene`] is placed.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Placement {
    Inside,
    /// Centre within a few pixels of the image border or of a tile edge.
    Straddle,
    /// Depth close to the near plane, on either side (behind it: culled).
    NearPlane,
    /// Centre beyond the Jacobian's frustum clamp (u or v clamped), size large enough to reach in.
    PastClamp,
}

fn placement(i: usize) -> Placement {
    match i % 8 {
        3 => Placement::NearPlane,
        5 => Placement::Straddle,
        7 => Placement::PastClamp,
        _ => Placement::Inside,
    }
}

/// A pixel coordinate within ±3 px of the border (0 or `size`) or of an interior tile edge.
fn straddle_coord(rng: &mut SplitMix64, size: usize) -> f64 {
    let mut edges = vec![0.0, size as f64];
    edges.extend((1..size.div_ceil(16)).map(|k| 16.0 * k as f64));
    edges[rng.below(edges.len())] + rng.uniform(-3.0, 3.0)
}

/// A coordinate past the clamp: below −0.3·size or above 1.3·size by 10–30 % of `size`.
fn past_clamp_coord(rng: &mut SplitMix64, size: usize) -> f64 {
    let s = size as f64;
    let beyond = rng.uniform(0.1, 0.3) * s;
    if rng.next_f64() < 0.5 {
        -FRUSTUM_CLAMP * s - beyond
    } else {
        (1.0 + FRUSTUM_CLAMP) * s + beyond
    }
}

/// `n` random Gaussians in front of `cam`: mostly inside the view, every 8th straddling the
/// border or a tile edge (index 5 mod 8), near the near plane 0.01 (3 mod 8: in front of it at
/// indices 3, 19, 35, …, behind it, so culled, at 11, 27, …) or centred past the frustum clamp
/// (7 mod 8). Random non-unit quaternions, anisotropic scales (one axis at most half the others),
/// opacities in [0.1, 0.95], colours (RGB in [0.05, 1]) or SH coefficients of `sh_degree`,
/// features of magnitude [0.1, 1.5]; no input is zero.
///
/// Margins kept from every decision: depths are stratified (in [2, 6], near-plane ones in
/// [0.015, 0.05] or [0.003, 0.008]) so any two differ by at least half a slot of their range / n
/// (a stable depth order for every n); no Gaussian is seen edge-on (|cos| ≥ 0.2 between its
/// normal and the view ray: a stable normal sign, den away from 0 near its centre); unclamped SH
/// colours are ≥ 0.05 away from 0; clamped u/v lie ≥ 10 % of the image past the limit.
pub fn random_scene(seed: u64, n: usize, num_features: usize, sh_degree: Option<u32>, cam: &Camera) -> Gaussians {
    let mut rng = SplitMix64::new(seed);
    let num_coeffs = sh_degree.map_or(1, num_sh_coeffs);
    let (w, h) = (cam.width, cam.height);
    let (fx, fy, cx, cy) = (cam.fx(), cam.fy(), cam.cx(), cam.cy());
    let rot_t = cam.rotation().transpose();
    let centre = cam.centre();
    let mut g = Gaussians {
        means: Vec::with_capacity(n),
        quats: Vec::with_capacity(n),
        scales: Vec::with_capacity(n),
        opacities: Vec::with_capacity(n),
        colors: Vec::with_capacity(n * num_coeffs * 3),
        num_coeffs,
        sh_degree,
        features: Vec::with_capacity(n * num_features),
        num_features,
    };
    // A random permutation of the depth slots (Fisher–Yates).
    let mut slots: Vec<usize> = (0..n).collect();
    for j in (1..n).rev() {
        slots.swap(j, rng.below(j + 1));
    }
    for (i, &slot) in slots.iter().enumerate() {
        let place = placement(i);
        let (mx, my) = match place {
            Placement::Inside | Placement::NearPlane => {
                (rng.uniform(0.1, 0.9) * w as f64, rng.uniform(0.1, 0.9) * h as f64)
            }
            Placement::Straddle => {
                if rng.next_f64() < 0.5 {
                    (straddle_coord(&mut rng, w), rng.uniform(0.1, 0.9) * h as f64)
                } else {
                    (rng.uniform(0.1, 0.9) * w as f64, straddle_coord(&mut rng, h))
                }
            }
            Placement::PastClamp => {
                if rng.next_f64() < 0.5 {
                    (past_clamp_coord(&mut rng, w), rng.uniform(0.1, 0.9) * h as f64)
                } else {
                    (rng.uniform(0.1, 0.9) * w as f64, past_clamp_coord(&mut rng, h))
                }
            }
        };
        // Stratified depth: slot k of n holds (k + [0.25, 0.75))/n of the depth range, so any two
        // Gaussians of the same kind differ in depth by at least half a slot.
        let frac = (slot as f64 + rng.uniform(0.25, 0.75)) / n as f64;
        let z = match place {
            Placement::NearPlane if (i / 8) % 2 == 1 => (0.3 + 0.5 * frac) * SCENE_NEAR,
            Placement::NearPlane => (1.5 + 3.5 * frac) * SCENE_NEAR,
            _ => 2.0 + 4.0 * frac,
        };
        let p_cam = DVec3::new((mx - cx) / fx * z, (my - cy) / fy * z, z);
        let mu = rot_t * (p_cam - cam.translation());
        g.means.push(mu.to_array());

        // Screen sigma of the large axes, in pixels.
        let min_side = w.min(h) as f64;
        let big = match place {
            Placement::PastClamp => rng.uniform(0.3, 0.45) * min_side,
            _ => rng.uniform(0.08, 0.3) * min_side,
        }
        .max(1.0)
            * z
            / fx;
        let mut s = [big * rng.uniform(0.5, 1.0), big * rng.uniform(0.5, 1.0), big * rng.uniform(0.05, 0.25)];
        s.swap(2, rng.below(3));
        let thin = (0..3).fold(0, |k, j| if s[j] < s[k] { j } else { k });
        g.scales.push(s);

        let view = (mu - centre).normalize();
        let q = loop {
            let q = [rng.normal(), rng.normal(), rng.normal(), rng.normal()];
            let len = rng.uniform(0.5, 2.0) / q.iter().map(|x| x * x).sum::<f64>().sqrt();
            let q = q.map(|x| x * len);
            let (qhat, _) = normalize_quat(q);
            if quat_to_rotmat(qhat).col(thin).dot(view).abs() >= 0.2 {
                break q;
            }
        };
        g.quats.push(q);
        g.opacities.push(rng.uniform(0.1, 0.95));

        match sh_degree {
            None => g.colors.extend([0, 1, 2].map(|_| rng.uniform(0.05, 1.0))),
            Some(deg) => loop {
                let mut c: Vec<f64> = (0..num_coeffs * 3)
                    .map(|j| if j < 3 { rng.uniform(-1.5, 1.5) } else { 0.4 * rng.normal() })
                    .collect();
                // Never an exact zero coefficient.
                c.iter_mut().filter(|x| x.abs() < 1e-3).for_each(|x| *x = 0.01);
                let raw = eval_sh(deg, &c, view.to_array());
                if raw.iter().all(|r| (r + 0.5).abs() >= 0.05) {
                    g.colors.extend(c);
                    break;
                }
            },
        }
        for _ in 0..num_features {
            let sign = if rng.next_f64() < 0.5 { -1.0 } else { 1.0 };
            g.features.push(sign * rng.uniform(0.1, 1.5));
        }
    }
    g
}

/// Random cotangents in [−1, 1) for every map of `gb` (colour, alpha, depth, normal, distance,
/// features).
pub fn random_grads(seed: u64, gb: &GBuffer) -> GBufferGrads {
    let mut rng = SplitMix64::new(seed);
    let mut fill = |len: usize| (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect::<Vec<f64>>();
    GBufferGrads {
        color: fill(gb.color.len()),
        alpha: fill(gb.alpha.len()),
        depth: fill(gb.depth.len()),
        normal: fill(gb.normal.len()),
        distance: fill(gb.distance.len()),
        features: fill(gb.features.len()),
    }
}
