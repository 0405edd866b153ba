//! Analytic sanity checks of the f64 reference renderer (spec-render.md): closed-form cases,
//! culling, bin + sort order, observe counts, the Exact-mode cut-offs, Exact vs Smooth, and the
//! spherical harmonics against an independent evaluation.
#![allow(clippy::unwrap_used)]

use gs2m_core::reference as r;

use glam::{DMat3, DQuat, DVec3};
use r::{Camera, GBufferGrads, Gaussians, Mode, Projected, RenderOptions};

/// The world point that projects to pixel coordinates (mx, my) at camera depth z.
fn world_at(cam: &Camera, mx: f64, my: f64, z: f64) -> [f64; 3] {
    let p = DVec3::new((mx - cam.cx()) / cam.fx() * z, (my - cam.cy()) / cam.fy() * z, z);
    (cam.rotation().transpose() * (p - cam.translation())).to_array()
}

/// Plain-RGB Gaussians with F features each.
fn gaussians(
    means: Vec<[f64; 3]>,
    quats: Vec<[f64; 4]>,
    scales: Vec<[f64; 3]>,
    opacities: Vec<f64>,
    features: Vec<f64>,
    num_features: usize,
) -> Gaussians {
    let n = means.len();
    let colors = (0..n * 3).map(|j| 0.1 + 0.05 * j as f64).collect();
    Gaussians { means, quats, scales, opacities, colors, num_coeffs: 1, sh_degree: None, features, num_features }
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn isotropic_gaussian_has_alpha_o_at_its_centre_pixel() {
    let cam = r::look_at_camera([0.3, -0.2, -5.0], [0.0, 0.1, 0.0], 40, 30, 50.0);
    let (mx, my, z, s, o) = (17.5, 12.5, 5.0, 0.3, 0.7);
    let g = gaussians(vec![world_at(&cam, mx, my, z)], vec![[1.0, 0.0, 0.0, 0.0]], vec![[s; 3]], vec![o], vec![], 0);
    let opts = RenderOptions::default();
    let p = r::project(&g, &cam, &opts);
    assert!((p[0].mean2d[0] - mx).abs() < 1e-12 && (p[0].mean2d[1] - my).abs() < 1e-12);
    assert!((p[0].depth - z).abs() < 1e-12);
    // Σ2 = s²·J Jᵀ + 0.3 I in closed form (isotropic Σc = s² I).
    let (u, v) = ((mx - cam.cx()) / cam.fx(), (my - cam.cy()) / cam.fy());
    let (ax, ay) = (cam.fx() / z, cam.fy() / z);
    let a = s * s * ax * ax * (1.0 + u * u) + 0.3;
    let b = s * s * ax * ay * u * v;
    let c = s * s * ay * ay * (1.0 + v * v) + 0.3;
    let det = a * c - b * b;
    let conic = [c / det, -b / det, a / det];
    for (k, (got, want)) in p[0].conic.iter().zip(conic).enumerate() {
        assert!((got - want).abs() < 1e-12 * want.abs().max(1.0), "conic {k}");
    }
    let mid = 0.5 * (a + c);
    let radius = (3.0 * (mid + (mid * mid - det).max(0.1).sqrt()).sqrt()).ceil();
    assert_eq!(p[0].radius, radius as u32);
    let tile = |m: f64, n: u32| {
        (
            ((m - radius) / 16.0).floor().clamp(0.0, n as f64) as u32,
            (((m + radius) / 16.0).floor() + 1.0).clamp(0.0, n as f64) as u32,
        )
    };
    let ((x0, x1), (y0, y1)) = (tile(mx, 3), tile(my, 2));
    assert_eq!(p[0].rect, [x0, y0, x1, y1]);

    let gb = r::rasterize(&p, &cam, &opts);
    let centre = 12 * 40 + 17;
    assert!((gb.alpha[centre] - o).abs() < 1e-14, "alpha {} at the centre, o = {o}", gb.alpha[centre]);
    // Elsewhere α = o·exp(−½ dᵀΣ2⁻¹d) wherever it is drawn.
    for (px, py) in [(18, 12), (15, 14), (20, 9)] {
        let (dx, dy) = (px as f64 + 0.5 - mx, py as f64 + 0.5 - my);
        let want = o * (-0.5 * (conic[0] * dx * dx + conic[2] * dy * dy) - conic[1] * dx * dy).exp();
        assert!((gb.alpha[py * 40 + px] - want).abs() < 1e-12);
    }
}

#[test]
fn flat_gaussian_facing_the_camera_has_plane_depth_and_normal_minus_z() {
    let cam = r::look_at_camera([1.5, -0.8, -4.0], [0.2, 0.1, 0.5], 37, 29, 40.0);
    // Rq = Rᵀ puts the Gaussian's axes on the camera's; its thin axis (2) is the optical axis.
    let rq: DMat3 = cam.rotation().transpose();
    let q = DQuat::from_mat3(&rq);
    let quat = [q.w, q.x, q.y, q.z].map(|x| 1.7 * x); // not unit on purpose
    let z = 4.0;
    let g = gaussians(vec![world_at(&cam, 10.3, 17.8, z)], vec![quat], vec![[0.4, 0.3, 0.004]], vec![0.8], vec![], 0);
    for mode in [Mode::Exact, Mode::Smooth] {
        let opts = RenderOptions { mode, ..RenderOptions::default() };
        let gb = r::render(&g, &cam, &opts);
        let mut covered = 0;
        for pix in 0..37 * 29 {
            let a = gb.alpha[pix];
            if a == 0.0 {
                continue;
            }
            covered += 1;
            // den = −(normal·ray) = alpha here (normal = −alpha·ẑ, ray.z = 1): depth is z exactly
            // where den > 1e-8, 0 below (only reached in Smooth mode, where nothing is skipped).
            let want = if a > 1.0001e-8 {
                z
            } else if a < 0.9999e-8 {
                0.0
            } else {
                gb.depth[pix]
            };
            assert!((gb.depth[pix] - want).abs() < 1e-12 * z, "{mode:?}: depth {} at pixel {pix}", gb.depth[pix]);
            // alpha = 1 − T carries an absolute rounding error of ~1e-16, hence the floor.
            let tol = 1e-12 * a + 1e-15;
            assert!(gb.normal[pix * 3].abs() < tol && gb.normal[pix * 3 + 1].abs() < tol);
            assert!((gb.normal[pix * 3 + 2] + a).abs() < tol, "{mode:?}: normal.z at {pix}");
            assert!((gb.distance[pix] - a * z).abs() < tol * z);
        }
        assert!(covered > 100, "{mode:?}: covered only {covered} pixels");
    }
}

#[test]
fn gaussians_outside_near_far_or_transparent_are_culled_with_zero_gradients() {
    let cam = r::look_at_camera([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], 23, 17, 25.0);
    let opts = RenderOptions { far: 100.0, ..RenderOptions::default() };
    let depths = [0.005, -1.0, 150.0, 3.0, 0.012];
    let opacities = [0.9, 0.9, 0.9, 0.003, 0.9];
    let g = gaussians(
        depths.iter().map(|&z| world_at(&cam, 11.0, 8.0, z)).collect(),
        vec![[0.9, 0.1, -0.2, 0.3]; 5],
        depths.iter().map(|&z| [0.1 * z.abs(), 0.08 * z.abs(), 0.01 * z.abs()]).collect(),
        opacities.to_vec(),
        vec![0.5; 10],
        2,
    );
    let p = r::project(&g, &cam, &opts);
    let radii: Vec<u32> = p.iter().map(|q| q.radius).collect();
    assert_eq!(&radii[..4], &[0, 0, 0, 0], "behind near, behind the camera, past far, o < 1/255");
    assert!(radii[4] > 0, "just in front of the near plane is visible");
    let culled_only = gaussians(
        g.means[..4].to_vec(),
        g.quats[..4].to_vec(),
        g.scales[..4].to_vec(),
        g.opacities[..4].to_vec(),
        vec![0.5; 8],
        2,
    );
    for mode in [Mode::Exact, Mode::Smooth] {
        let opts = RenderOptions { mode, background: [0.1, 0.2, 0.3], ..opts.clone() };
        let gb = r::render(&culled_only, &cam, &opts);
        assert!(gb.alpha.iter().all(|&a| a == 0.0) && gb.observe.iter().all(|&o| o == 0));
        let full = r::render(&g, &cam, &opts);
        let gr = r::render_backward(&g, &cam, &opts, &r::random_grads(3, &full));
        for i in 0..4 {
            assert_eq!(gr.means[i], [0.0; 3]);
            assert_eq!(gr.quats[i], [0.0; 4]);
            assert_eq!(gr.scales[i], [0.0; 3]);
            assert_eq!(gr.opacities[i], 0.0);
            assert_eq!(&gr.colors[i * 3..i * 3 + 3], &[0.0; 3]);
            assert_eq!(&gr.features[i * 2..i * 2 + 2], &[0.0; 2]);
            assert_eq!(gr.means2d[i], [0.0; 2]);
        }
        assert!(gr.means[4].iter().any(|&x| x != 0.0));
    }
}

/// A splat wide enough to reach every tile of its rect.
fn splat(depth: f64, radius: u32, rect: [u32; 4]) -> Projected {
    Projected { mean2d: [0.0; 2], conic: [1e-6, 0.0, 1e-6], depth, radius, rect, opacity: 0.5, channels: vec![0.0; 7] }
}

#[test]
fn tile_lists_order_by_depth_then_index() {
    let cam = r::look_at_camera([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], 40, 30, 40.0); // 3×2 tiles
    let p = vec![
        splat(2.0, 5, [0, 0, 2, 1]),
        splat(1.0, 5, [1, 0, 3, 2]),
        splat(2.0, 5, [0, 0, 3, 2]),
        splat(1.0, 5, [0, 0, 1, 2]),
        splat(0.1, 0, [0, 0, 3, 2]), // culled: listed nowhere
        splat(0.5, 5, [2, 1, 3, 2]),
    ];
    let want: Vec<Vec<u32>> = vec![vec![3, 0, 2], vec![1, 0, 2], vec![1, 2], vec![3, 2], vec![1, 2], vec![5, 1, 2]];
    assert_eq!(r::tile_lists(&p, &cam), want);
}

/// The tile test against brute force over the tile's 256 pixel centres, on random ellipses.
#[test]
fn tile_test_keeps_exactly_the_tiles_a_pixel_can_reach() {
    let mut rng = r::SplitMix64::new(8);
    let (mut kept, mut dropped) = (0, 0);
    for _ in 0..400 {
        let (sx, sy, angle) = (rng.uniform(0.5, 30.0), rng.uniform(0.5, 4.0), rng.uniform(0.0, std::f64::consts::PI));
        let (c, s) = (angle.cos(), angle.sin());
        // Covariance R·diag(sx², sy²)·Rᵀ and its inverse (the conic).
        let (a, b, d) =
            (c * c * sx * sx + s * s * sy * sy, c * s * (sx * sx - sy * sy), s * s * sx * sx + c * c * sy * sy);
        let det = a * d - b * b;
        let p = Projected {
            mean2d: [rng.uniform(-20.0, 68.0), rng.uniform(-20.0, 68.0)],
            conic: [d / det, -b / det, a / det],
            opacity: rng.uniform(0.01, 1.0),
            ..splat(1.0, 5, [0, 0, 3, 3])
        };
        let thr = 2.0 * (p.opacity / r::ALPHA_MIN).ln() + r::rasterize::TILE_HIT_SLACK;
        for (tx, ty) in (0..3).flat_map(|y| (0..3).map(move |x| (x, y))) {
            let margin = r::rasterize::tile_hit_margin(&p, tx, ty);
            let best = (0..256)
                .map(|i| {
                    let dx = (tx * 16 + i % 16) as f64 + 0.5 - p.mean2d[0];
                    let dy = (ty * 16 + i / 16) as f64 + 0.5 - p.mean2d[1];
                    p.conic[0] * dx * dx + 2.0 * p.conic[1] * dx * dy + p.conic[2] * dy * dy
                })
                .fold(f64::INFINITY, f64::min);
            // The continuous minimum is at most the pixels' one, and near it within a pixel step.
            assert!(margin <= best - thr + 1e-9, "the test must never drop a tile a pixel reaches");
            if best - thr <= 0.0 {
                kept += 1;
            } else if margin > 0.0 {
                dropped += 1;
            }
        }
    }
    assert!(kept > 300 && dropped > 1000, "kept {kept}, dropped {dropped}: the cases must exercise both");
}

#[test]
fn observe_counts_pixels_blended_with_t_above_half() {
    let cam = r::look_at_camera([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], 37, 29, 30.0);
    let g = gaussians(
        vec![world_at(&cam, 15.0, 13.0, 3.0), world_at(&cam, 21.0, 15.0, 4.0), world_at(&cam, 33.0, 4.0, 5.0)],
        vec![[1.0, 0.2, 0.1, -0.3], [0.5, -0.5, 0.3, 0.1], [1.0, 0.0, 0.0, 0.0]],
        vec![[0.4, 0.25, 0.02], [0.6, 0.5, 0.05], [0.3, 0.3, 0.02]],
        vec![0.8, 0.6, 0.9],
        vec![],
        0,
    );
    let opts = RenderOptions::default();
    let p = r::project(&g, &cam, &opts);
    let gb = r::rasterize(&p, &cam, &opts);
    // Direct count: Gaussians in depth order 0, 1, 2; each pixel walks the ones whose rect holds it.
    let mut want = [0u32; 3];
    for py in 0..29 {
        for px in 0..37 {
            let mut t: f64 = 1.0;
            for (i, q) in p.iter().enumerate() {
                let [x0, y0, x1, y1] = q.rect;
                let (tx, ty) = ((px / 16) as u32, (py / 16) as u32);
                if !(x0 <= tx && tx < x1 && y0 <= ty && ty < y1) {
                    continue;
                }
                let (dx, dy) = (px as f64 + 0.5 - q.mean2d[0], py as f64 + 0.5 - q.mean2d[1]);
                let a = (q.opacity
                    * (-0.5 * (q.conic[0] * dx * dx + q.conic[2] * dy * dy) - q.conic[1] * dx * dy).exp())
                .min(0.99);
                if a < 1.0 / 255.0 {
                    continue;
                }
                if t > 0.5 {
                    want[i] += 1;
                }
                t *= 1.0 - a;
            }
        }
    }
    assert_eq!(gb.observe, want.to_vec());
    assert!(want.iter().all(|&c| c > 0) && want[1] < 29 * 37);
}

/// Six nearly uniform Gaussians of opacity 0.95 stacked over a one-tile image: after three,
/// T = (1 − α)³ ≥ 1.25e-4, and a fourth would take it below 1e-4, so the pixel stops there.
#[test]
fn transmittance_stop_blends_only_the_first_three_opaque_gaussians() {
    let cam = r::look_at_camera([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], 8, 8, 10.0);
    let n = 6;
    let depths: Vec<f64> = (0..n).map(|j| 2.0 + j as f64).collect();
    let g = gaussians(
        depths.iter().map(|&z| world_at(&cam, 4.0, 4.0, z)).collect(),
        vec![[1.0, 0.0, 0.0, 0.0]; n],
        depths.iter().map(|&z| [10.0 * z, 10.0 * z, 0.1 * z]).collect(),
        vec![0.95; n],
        (0..n).map(|j| 1.0 + j as f64).collect(),
        1,
    );
    let opts = RenderOptions::default();
    let p = r::project(&g, &cam, &opts);
    let gb = r::rasterize(&p, &cam, &opts);
    for pix in 0..64 {
        let (px, py) = (pix % 8, pix / 8);
        let (mut t, mut f) = (1.0, 0.0);
        for q in &p[..3] {
            let (dx, dy) = (px as f64 + 0.5 - q.mean2d[0], py as f64 + 0.5 - q.mean2d[1]);
            let a = 0.95 * (-0.5 * (q.conic[0] * dx * dx + q.conic[2] * dy * dy) - q.conic[1] * dx * dy).exp();
            f += q.channels[7] * a * t;
            t *= 1.0 - a;
        }
        assert!((gb.alpha[pix] - (1.0 - t)).abs() < 1e-14 && (gb.features[pix] - f).abs() < 1e-12, "pixel {pix}");
    }
    assert_eq!(gb.observe, vec![64, 0, 0, 0, 0, 0]);
    let v = r::random_grads(5, &gb);
    let gp = r::rasterize_backward(&p, &cam, &opts, &v);
    for (i, q) in gp.iter().enumerate() {
        let blended = q.channels.iter().any(|&x| x != 0.0);
        assert_eq!(blended, i < 3, "Gaussian {i}");
    }
    // Smooth mode has no stop: all six are blended.
    let smooth = r::rasterize(&p, &cam, &RenderOptions { mode: Mode::Smooth, ..opts });
    assert!(smooth.alpha[0] > gb.alpha[0] && 1.0 - smooth.alpha[0] < 1e-6);
}

#[test]
fn alpha_clamps_at_0_99_without_gradient_to_opacity_and_mean() {
    let cam = r::look_at_camera([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], 8, 8, 10.0);
    let g = gaussians(
        vec![world_at(&cam, 4.0, 4.0, 3.0)],
        vec![[1.0, 0.0, 0.0, 0.0]],
        vec![[30.0, 30.0, 0.3]],
        vec![1.0],
        vec![],
        0,
    );
    let opts = RenderOptions::default();
    let gb = r::render(&g, &cam, &opts);
    assert!(gb.alpha.iter().all(|&a| a == 0.99));
    let gr = r::render_backward(&g, &cam, &opts, &r::random_grads(9, &gb));
    assert_eq!(gr.opacities[0], 0.0);
    assert_eq!(gr.means2d[0], [0.0; 2]);
    assert!(gr.colors.iter().all(|&c| c != 0.0));
}

/// A scene where no cut-off triggers in Exact mode (one tile, every α in [1/255, 0.99], T well
/// above 1e-4) renders and differentiates as in Smooth mode; a random scene does not.
#[test]
fn exact_and_smooth_agree_when_no_cutoff_triggers() {
    let cam = r::look_at_camera([0.4, -0.3, -5.0], [0.0, 0.0, 0.0], 13, 11, 14.0);
    let mut g = r::random_scene(31, 4, 2, Some(2), &cam);
    for i in 0..4 {
        g.means[i] = world_at(&cam, 5.0 + i as f64, 6.0 - 0.5 * i as f64, 2.0 + i as f64);
        // Screen sigmas ≥ 8 px on a 13×11 image: α ≥ o·exp(−½(13/8)²) > 1/255 at every pixel.
        g.scales[i] = [3.0 + 0.2 * i as f64, 2.5, 2.0].map(|s| s * (2.0 + i as f64) / 14.0 * 4.0);
        g.opacities[i] = 0.2 + 0.05 * i as f64;
    }
    let exact = RenderOptions { background: [0.3, 0.2, 0.1], ..RenderOptions::default() };
    let smooth = RenderOptions { mode: Mode::Smooth, ..exact.clone() };
    let (ge, gs) = (r::render(&g, &cam, &exact), r::render(&g, &cam, &smooth));
    assert!(ge.alpha.iter().all(|&a| a > 4.0 * (1.0 / 255.0) && a < 0.99));
    for (name, a, b) in [
        ("color", &ge.color, &gs.color),
        ("alpha", &ge.alpha, &gs.alpha),
        ("depth", &ge.depth, &gs.depth),
        ("normal", &ge.normal, &gs.normal),
        ("distance", &ge.distance, &gs.distance),
        ("features", &ge.features, &gs.features),
    ] {
        let d = max_abs_diff(a, b);
        assert!(d < 1e-13, "{name} differs by {d:e}");
    }
    let v = r::random_grads(32, &ge);
    let (be, bs) = (r::render_backward(&g, &cam, &exact, &v), r::render_backward(&g, &cam, &smooth, &v));
    let flat = |x: &r::GaussianGrads| -> Vec<f64> {
        let mut out: Vec<f64> = x
            .means
            .iter()
            .flatten()
            .chain(x.quats.iter().flatten())
            .chain(x.scales.iter().flatten())
            .cloned()
            .collect();
        out.extend(x.opacities.iter().chain(&x.colors).chain(&x.features));
        out.extend(x.means2d.iter().flatten().chain(x.means2d_abs.iter().flatten()));
        out
    };
    let (fe, fs) = (flat(&be), flat(&bs));
    let scale = fe.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(max_abs_diff(&fe, &fs) < 1e-12 * scale, "gradients differ");

    let rs = r::random_scene(33, 12, 0, None, &r::look_at_camera([0.4, -0.3, -5.0], [0.0; 3], 37, 29, 40.0));
    let cam2 = r::look_at_camera([0.4, -0.3, -5.0], [0.0; 3], 37, 29, 40.0);
    let d = max_abs_diff(&r::render(&rs, &cam2, &exact).alpha, &r::render(&rs, &cam2, &smooth).alpha);
    assert!(d > 1e-4, "modes should differ once cut-offs trigger (max diff {d:e})");
}

#[test]
fn means2d_abs_sums_per_pixel_magnitudes() {
    let cam = r::look_at_camera([0.4, -0.3, -5.0], [0.0; 3], 37, 29, 40.0);
    let g = r::random_scene(41, 10, 1, Some(1), &cam);
    let opts = RenderOptions::default();
    let gb = r::render(&g, &cam, &opts);
    let gr = r::render_backward(&g, &cam, &opts, &r::random_grads(42, &gb));
    let mut strict = 0;
    for i in 0..g.len() {
        for c in 0..2 {
            assert!(gr.means2d_abs[i][c] >= gr.means2d[i][c].abs() * (1.0 - 1e-12));
            strict += (gr.means2d_abs[i][c] > 1.01 * gr.means2d[i][c].abs()) as usize;
        }
    }
    assert!(strict > 0, "random cotangents should cancel somewhere");
    // One pixel with a cotangent: no cancellation, |sum| = sum of |·|.
    let mut v = GBufferGrads { alpha: vec![0.0; 37 * 29], ..GBufferGrads::default() };
    v.alpha[14 * 37 + 18] = 1.0;
    let gr = r::render_backward(&g, &cam, &opts, &v);
    for i in 0..g.len() {
        for c in 0..2 {
            assert!((gr.means2d_abs[i][c] - gr.means2d[i][c].abs()).abs() <= 1e-15);
        }
    }
}

#[test]
fn sh_coefficients_past_the_degree_are_ignored() {
    let cam = r::look_at_camera([0.4, -0.3, -5.0], [0.0; 3], 23, 17, 25.0);
    let g1 = r::random_scene(51, 6, 0, Some(1), &cam);
    let mut g3 = g1.clone();
    g3.num_coeffs = 16;
    g3.colors = (0..g1.len())
        .flat_map(|i| {
            let mut c = g1.colors[i * 12..(i + 1) * 12].to_vec();
            c.extend((0..36).map(|j| 0.3 + 0.01 * j as f64));
            c
        })
        .collect();
    let opts = RenderOptions::default();
    let (a, b) = (r::render(&g1, &cam, &opts), r::render(&g3, &cam, &opts));
    assert_eq!(a.color, b.color);
    let gr = r::render_backward(&g3, &cam, &opts, &r::random_grads(52, &b));
    for i in 0..g3.len() {
        assert!(gr.colors[i * 48 + 12..(i + 1) * 48].iter().all(|&x| x == 0.0));
    }
}

/// Real SH from associated Legendre functions (Condon–Shortley phase), index l² + l + m: the
/// textbook definition, independent of the polynomial table in `sh.rs`.
fn legendre_real_sh(l: i32, m: i32, dir: [f64; 3]) -> f64 {
    let (theta, phi) = (dir[2].clamp(-1.0, 1.0).acos(), dir[1].atan2(dir[0]));
    let x = theta.cos();
    let am = m.abs();
    let mut pmm = 1.0; // P_m^m = (−1)^m (2m−1)!! (1 − x²)^{m/2}
    for k in 1..=am {
        pmm *= -(2 * k - 1) as f64 * (1.0 - x * x).sqrt();
    }
    let plm = if l == am {
        pmm
    } else {
        let (mut a, mut b) = (pmm, x * (2 * am + 1) as f64 * pmm);
        for ll in am + 2..=l {
            let c = ((2 * ll - 1) as f64 * x * b - (ll + am - 1) as f64 * a) / (ll - am) as f64;
            a = b;
            b = c;
        }
        b
    };
    let fact = |n: i32| (1..=n).fold(1.0, |p, k| p * k as f64);
    let k = ((2 * l + 1) as f64 / (4.0 * std::f64::consts::PI) * fact(l - am) / fact(l + am)).sqrt();
    match m.signum() {
        0 => k * plm,
        1 => std::f64::consts::SQRT_2 * k * (am as f64 * phi).cos() * plm,
        _ => std::f64::consts::SQRT_2 * k * (am as f64 * phi).sin() * plm,
    }
}

#[test]
fn sh_basis_matches_associated_legendre_definition() {
    let mut rng = r::SplitMix64::new(61);
    for _ in 0..20 {
        let d = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize().to_array();
        for deg in 0..=3u32 {
            let basis = r::sh::sh_basis(deg, d);
            assert_eq!(basis.len(), r::sh::num_sh_coeffs(deg));
            for l in 0..=deg as i32 {
                for m in -l..=l {
                    let want = legendre_real_sh(l, m, d);
                    let got = basis[(l * l + l + m) as usize];
                    assert!((got - want).abs() < 1e-12, "Y({l},{m}) at {d:?}: {got} vs {want}");
                }
            }
        }
    }
}

#[test]
fn sh_backward_matches_finite_differences() {
    let mut rng = r::SplitMix64::new(71);
    for deg in 0..=3u32 {
        let k = r::sh::num_sh_coeffs(deg) + 2; // extra, unused coefficients
        let coeffs: Vec<f64> = (0..k * 3).map(|_| rng.normal()).collect();
        let dir = [rng.normal(), rng.normal(), rng.normal()];
        let dout = [rng.normal(), rng.normal(), rng.normal()];
        let loss = |c: &[f64], d: [f64; 3]| -> f64 {
            let o = r::sh::eval_sh(deg, c, d);
            (0..3).map(|j| o[j] * dout[j]).sum()
        };
        let (dc, dd) = r::sh::eval_sh_backward(deg, &coeffs, dir, dout);
        let h = 1e-6;
        for j in 0..k * 3 {
            let (mut cp, mut cm) = (coeffs.clone(), coeffs.clone());
            cp[j] += h;
            cm[j] -= h;
            let fd = (loss(&cp, dir) - loss(&cm, dir)) / (2.0 * h);
            assert!((fd - dc[j]).abs() < 1e-8 * (1.0 + fd.abs()), "deg {deg} coeff {j}: {} vs {fd}", dc[j]);
        }
        for a in 0..3 {
            let (mut dp, mut dm) = (dir, dir);
            dp[a] += h;
            dm[a] -= h;
            let fd = (loss(&coeffs, dp) - loss(&coeffs, dm)) / (2.0 * h);
            assert!((fd - dd[a]).abs() < 1e-8 * (1.0 + fd.abs()), "deg {deg} dir {a}: {} vs {fd}", dd[a]);
        }
    }
}

#[test]
fn rng_is_seeded_and_normal_has_unit_variance() {
    let (mut a, mut b) = (r::SplitMix64::new(7), r::SplitMix64::new(7));
    assert_eq!(a.next_u64(), b.next_u64());
    assert_ne!(r::SplitMix64::new(8).next_u64(), r::SplitMix64::new(7).next_u64());
    let xs: Vec<f64> = (0..20000).map(|_| a.normal()).collect();
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / xs.len() as f64;
    assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "mean {mean} var {var}");
    let u: Vec<f64> = (0..1000).map(|_| a.uniform(-2.0, 3.0)).collect();
    assert!(u.iter().all(|&x| (-2.0..3.0).contains(&x)));
}

#[test]
fn random_scene_keeps_its_promises() {
    let cam = r::look_at_camera([0.4, -0.3, -5.0], [0.0; 3], 37, 29, 40.0);
    let g = r::random_scene(81, 24, 3, Some(3), &cam);
    g.check();
    let p = r::project(&g, &cam, &RenderOptions::default());
    assert!(p[11].radius == 0 && p[3].radius > 0 && p[3].depth < 0.05, "near-plane Gaussians");
    for i in 0..g.len() {
        let o = g.opacities[i];
        assert!((0.1..=0.95).contains(&o));
        let mut s = g.scales[i];
        s.sort_by(f64::total_cmp);
        assert!(s[0] <= 0.5 * s[1], "Gaussian {i}: no clearly smallest axis");
        let ql: f64 = g.quats[i].iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((ql - 1.0).abs() > 1e-6, "unit quaternion");
    }
    assert!(g.colors.iter().chain(&g.features).all(|&x| x != 0.0));
}
