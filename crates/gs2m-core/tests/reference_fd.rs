//! Finite-difference checks of the reference's analytic backward (spec §4).
//!
//! Smooth mode has no cut-offs, so L(inputs) = Σ v ⊙ render(inputs) is smooth in every input and
//! central differences must match `render_backward` for every component of every Gaussian. The
//! Exact mode's rasterizer is linear in the channels, so its channel gradients are finite-
//! differenced as is. Scenes come from `random_scene`, which keeps every decision (depth order,
//! normal sign, SH clamp, frustum clamp, near plane) a margin away from its threshold.
#![allow(clippy::unwrap_used)]

use gs2m_core::reference as r;

use r::{Camera, GBuffer, GBufferGrads, Gaussians, Mode, RenderOptions};

/// Relative tolerance per component.
const RTOL: f64 = 1e-5;
/// Absolute floor per component: this many times the central difference's own rounding error
/// ε·Σ|v ⊙ outputs| / h (measured: the FD noise stays below 0.5 of that bound).
const ROUNDING_FLOOR: f64 = 4.0;

/// Σ f(v ⊙ outputs) over every map (an empty cotangent map contributes nothing).
fn sum_maps(gb: &GBuffer, v: &GBufferGrads, f: impl Fn(f64) -> f64) -> f64 {
    let dot = |a: &[f64], b: &[f64]| -> f64 { a.iter().zip(b).map(|(x, y)| f(x * y)).sum() };
    dot(&gb.color, &v.color)
        + dot(&gb.alpha, &v.alpha)
        + dot(&gb.depth, &v.depth)
        + dot(&gb.normal, &v.normal)
        + dot(&gb.distance, &v.distance)
        + dot(&gb.features, &v.features)
}

/// L = Σ v ⊙ outputs.
fn loss(gb: &GBuffer, v: &GBufferGrads) -> f64 {
    sum_maps(gb, v, |x| x)
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Mean,
    Quat,
    Scale,
    Opacity,
    Color,
    Feature,
}

/// One scalar input: Gaussian, kind, component.
#[derive(Clone, Copy, Debug)]
struct Param(usize, Kind, usize);

fn params(g: &Gaussians) -> Vec<Param> {
    let mut out = Vec::new();
    for i in 0..g.len() {
        out.extend((0..3).map(|c| Param(i, Kind::Mean, c)));
        out.extend((0..4).map(|c| Param(i, Kind::Quat, c)));
        out.extend((0..3).map(|c| Param(i, Kind::Scale, c)));
        out.push(Param(i, Kind::Opacity, 0));
        out.extend((0..g.num_coeffs * 3).map(|c| Param(i, Kind::Color, c)));
        out.extend((0..g.num_features).map(|c| Param(i, Kind::Feature, c)));
    }
    out
}

fn slot(g: &mut Gaussians, p: Param) -> &mut f64 {
    let Param(i, kind, c) = p;
    match kind {
        Kind::Mean => &mut g.means[i][c],
        Kind::Quat => &mut g.quats[i][c],
        Kind::Scale => &mut g.scales[i][c],
        Kind::Opacity => &mut g.opacities[i],
        Kind::Color => &mut g.colors[i * g.num_coeffs * 3 + c],
        Kind::Feature => &mut g.features[i * g.num_features + c],
    }
}

fn analytic(gr: &r::GaussianGrads, g: &Gaussians, p: Param) -> f64 {
    let Param(i, kind, c) = p;
    match kind {
        Kind::Mean => gr.means[i][c],
        Kind::Quat => gr.quats[i][c],
        Kind::Scale => gr.scales[i][c],
        Kind::Opacity => gr.opacities[i],
        Kind::Color => gr.colors[i * g.num_coeffs * 3 + c],
        Kind::Feature => gr.features[i * g.num_features + c],
    }
}

/// Relative step of the nonlinear inputs, for the five-point stencil (truncation ∝ h⁴, rounding
/// ∝ ε/h). Measured worst relative errors over all these tests: 6e-7 at 1e-3; with 1e-4 or 1e-5
/// rounding dominates (worst 6e-6 and 4e-6, on a far-outside Gaussian's tiny gradients). 2h stays
/// far inside every margin `random_scene` keeps (depth order, normal sign, SH clamp, near plane).
const REL_STEP: f64 = 1e-3;

/// Step REL_STEP relative to the quantity's natural scale: a mean moves by REL_STEP of the Gaussian's
/// largest scale (its world size; |μ| would be far too coarse for a Gaussian near the near plane).
fn step(g: &Gaussians, p: Param) -> f64 {
    let Param(i, kind, c) = p;
    match kind {
        Kind::Mean => REL_STEP * g.scales[i].iter().cloned().fold(0.0, f64::max),
        Kind::Quat => REL_STEP * g.quats[i].iter().map(|x| x * x).sum::<f64>().sqrt(),
        Kind::Scale => REL_STEP * g.scales[i][c],
        Kind::Opacity => REL_STEP,
        // L is linear in these (SH: away from the clamp, which random_scene keeps ≥ 0.05 away;
        // a 1e-3 step moves a colour by < 1e-3), so a large step only removes rounding error.
        Kind::Color | Kind::Feature => 1e-3,
    }
}

struct Report {
    worst: f64,
    worst_param: Option<Param>,
    worst_values: (f64, f64),
    checked: usize,
}

/// Central differences of L = Σ v ⊙ render(g) against `render_backward`, every input component.
fn check_fd(name: &str, g: &Gaussians, cam: &Camera, opts: &RenderOptions, v: &GBufferGrads) -> Report {
    let an = r::render_backward(g, cam, opts, v);
    let ps = params(g);
    let ans: Vec<f64> = ps.iter().map(|&p| analytic(&an, g, p)).collect();
    let max_an = ans.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(max_an > 0.0, "{name}: all gradients are zero");
    let l_abs = sum_maps(&r::render(g, cam, opts), v, f64::abs);
    let mut rep = Report { worst: 0.0, worst_param: None, worst_values: (0.0, 0.0), checked: 0 };
    let mut gp = g.clone();
    for (&p, &a) in ps.iter().zip(&ans) {
        let h = step(g, p);
        let x0 = *slot(&mut gp, p);
        let mut at = |x: f64| {
            *slot(&mut gp, p) = x;
            loss(&r::render(&gp, cam, opts), v)
        };
        // Five-point central difference: truncation O(h⁴), so h can be large enough for the
        // rounding error (∝ 1/h) to stay small too.
        let fd = (8.0 * (at(x0 + h) - at(x0 - h)) - (at(x0 + 2.0 * h) - at(x0 - 2.0 * h))) / (12.0 * h);
        *slot(&mut gp, p) = x0;
        let atol = ROUNDING_FLOOR * f64::EPSILON * l_abs / h;
        let err = (a - fd).abs() / (a.abs().max(fd.abs()) + atol);
        rep.checked += 1;
        if err > rep.worst {
            rep.worst = err;
            rep.worst_param = Some(p);
            rep.worst_values = (a, fd);
        }
    }
    println!(
        "{name}: {} components, worst rel err {:.3e} at {:?} (analytic {:.6e}, fd {:.6e}), max |grad| {:.3e}",
        rep.checked, rep.worst, rep.worst_param, rep.worst_values.0, rep.worst_values.1, max_an
    );
    assert!(
        rep.worst <= RTOL,
        "{name}: worst relative error {:.3e} > {RTOL:e} at {:?}: analytic {:.9e} vs fd {:.9e}",
        rep.worst,
        rep.worst_param,
        rep.worst_values.0,
        rep.worst_values.1
    );
    rep
}

fn camera(w: usize, h: usize) -> Camera {
    r::look_at_camera([0.7, -0.4, -4.0], [0.05, 0.1, 0.3], w, h, 1.1 * w as f64)
}

fn smooth(background: [f64; 3]) -> RenderOptions {
    RenderOptions { background, mode: Mode::Smooth, ..RenderOptions::default() }
}

/// Depth cotangents are kept where den exceeds this.
const DEN_KEEP: f64 = 0.02;

/// Random cotangents on every map, the depth cotangent kept only where den = −(normal·ray) > 0.02.
///
/// Why: depth = distance/den switches to 0 where den crosses 1e-8 (a jump the analytic gradient
/// does not see) and is ill-conditioned where den is small; with random orientations some
/// pixels far from every Gaussian's centre have den ≈ 0 or < 0. Masking on the unperturbed render
/// is part of the fixed cotangent v, so L stays one fixed linear functional of the outputs, and
/// the steps move den by ≲ 1e-5, never across 1e-8 from above 0.02 (where 1/den ≤ 50).
fn masked_grads(seed: u64, gb: &GBuffer, cam: &Camera) -> GBufferGrads {
    let mut v = r::random_grads(seed, gb);
    let mut kept = 0;
    for py in 0..gb.height {
        for px in 0..gb.width {
            let pix = py * gb.width + px;
            let ray = r::pixel_ray(cam, px, py);
            let den = -(0..3).map(|c| gb.normal[pix * 3 + c] * ray[c]).sum::<f64>();
            if den > DEN_KEEP {
                kept += 1;
            } else {
                v.depth[pix] = 0.0;
            }
        }
    }
    assert!(kept * 5 > gb.width * gb.height, "depth cotangent kept on only {kept} pixels");
    v
}

/// Asserts the scene exercises what the comment on `random_scene` promises: a visible Gaussian
/// near the near plane and, when n ≥ 8, a visible one past the frustum clamp.
fn assert_coverage(g: &Gaussians, cam: &Camera, opts: &RenderOptions) {
    let p = r::project(g, cam, opts);
    let (w, h) = (cam.width as f64, cam.height as f64);
    let near = p.iter().any(|q| q.radius > 0 && q.depth < 0.1);
    assert!(near, "scene has no visible Gaussian near the near plane: pick another seed");
    if g.len() >= 8 {
        let past = p.iter().any(|q| {
            let [x, y] = q.mean2d;
            q.radius > 0 && (x < -0.3 * w || x > 1.3 * w || y < -0.3 * h || y > 1.3 * h)
        });
        assert!(past, "scene has no visible Gaussian past the frustum clamp: pick another seed");
    }
}

fn run_full(name: &str, seed: u64, n: usize, f: usize, deg: Option<u32>, (w, h): (usize, usize), bg: [f64; 3]) {
    let cam = camera(w, h);
    let opts = smooth(bg);
    let g = r::random_scene(seed, n, f, deg, &cam);
    assert_coverage(&g, &cam, &opts);
    let gb = r::render(&g, &cam, &opts);
    let v = masked_grads(seed ^ 0xABCD, &gb, &cam);
    check_fd(name, &g, &cam, &opts, &v);
}

const BG: [f64; 3] = [0.2, 0.5, 0.8];

#[test]
fn fd_smooth_rgb_f0_no_background_23x17() {
    run_full("rgb f0 23x17", 1, 6, 0, None, (23, 17), [0.0; 3]);
}

#[test]
fn fd_smooth_rgb_f3_background_37x29() {
    run_full("rgb f3 bg 37x29", 2, 8, 3, None, (37, 29), BG);
}

#[test]
fn fd_smooth_sh0_f3_23x17() {
    run_full("sh0 f3 23x17", 3, 6, 3, Some(0), (23, 17), [0.0; 3]);
}

#[test]
fn fd_smooth_sh1_f0_background_37x29() {
    run_full("sh1 f0 bg 37x29", 4, 8, 0, Some(1), (37, 29), BG);
}

#[test]
fn fd_smooth_sh2_f3_background_23x17() {
    run_full("sh2 f3 bg 23x17", 5, 7, 3, Some(2), (23, 17), BG);
}

#[test]
fn fd_smooth_sh3_f3_37x29() {
    run_full("sh3 f3 37x29", 6, 8, 3, Some(3), (37, 29), [0.0; 3]);
}

/// Cotangent on one map only, so that a wrong channel is named by the failing test.
fn run_single_map(map: &str) {
    let cam = camera(23, 17);
    let opts = smooth(BG);
    let g = r::random_scene(11, 8, 3, Some(1), &cam);
    assert_coverage(&g, &cam, &opts);
    let gb = r::render(&g, &cam, &opts);
    let all = masked_grads(12, &gb, &cam);
    let mut v = GBufferGrads::default();
    match map {
        "color" => v.color = all.color,
        "alpha" => v.alpha = all.alpha,
        "depth" => v.depth = all.depth,
        "normal" => v.normal = all.normal,
        "distance" => v.distance = all.distance,
        "features" => v.features = all.features,
        _ => panic!("unknown map {map}"),
    }
    check_fd(&format!("{map} only"), &g, &cam, &opts, &v);
}

#[test]
fn fd_smooth_color_map_only() {
    run_single_map("color");
}

#[test]
fn fd_smooth_alpha_map_only() {
    run_single_map("alpha");
}

#[test]
fn fd_smooth_depth_map_only() {
    run_single_map("depth");
}

#[test]
fn fd_smooth_normal_map_only() {
    run_single_map("normal");
}

#[test]
fn fd_smooth_distance_map_only() {
    run_single_map("distance");
}

#[test]
fn fd_smooth_features_map_only() {
    run_single_map("features");
}

/// Exact mode: the rasterizer is linear in the channels (the decisions depend on mean2d, conic
/// and opacity only), so finite differences of `rasterize` w.r.t. every channel of every visible
/// Gaussian are exact up to rounding even with all cut-offs active.
#[test]
fn fd_exact_rasterize_channels() {
    let cam = camera(37, 29);
    let opts = RenderOptions { background: BG, ..RenderOptions::default() };
    let g = r::random_scene(21, 12, 3, Some(2), &cam);
    let p = r::project(&g, &cam, &opts);
    let gb = r::rasterize(&p, &cam, &opts);
    // No depth cotangent here: depth = distance/den is not linear in the channels.
    let mut v = r::random_grads(22, &gb);
    v.depth.clear();
    let an = r::rasterize_backward(&p, &cam, &opts, &v);
    let mut worst: (f64, usize, usize) = (0.0, 0, 0);
    let mut checked = 0;
    for i in 0..p.len() {
        for ch in 0..p[i].channels.len() {
            let h = 1e-3;
            let mut pp = p.clone();
            pp[i].channels[ch] += h;
            let lp = loss(&r::rasterize(&pp, &cam, &opts), &v);
            pp[i].channels[ch] -= 2.0 * h;
            let lm = loss(&r::rasterize(&pp, &cam, &opts), &v);
            let fd = (lp - lm) / (2.0 * h);
            let a = an[i].channels[ch];
            if p[i].radius == 0 {
                assert_eq!(a, 0.0, "culled Gaussian {i} got a channel gradient");
            }
            let err = (a - fd).abs() / (a.abs().max(fd.abs()) + 1e-9);
            checked += 1;
            if err > worst.0 {
                worst = (err, i, ch);
            }
        }
    }
    println!("exact channels: {checked} components, worst rel err {:.3e} at {:?}", worst.0, (worst.1, worst.2));
    assert!(worst.0 < 1e-7, "worst rel err {:.3e} at Gaussian {} channel {}", worst.0, worst.1, worst.2);
}
