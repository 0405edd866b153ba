//! L_plane and L_dn on the GPU against their f64 twins in `reference::geometry`: forward values,
//! every gradient against central finite differences of the f64 reference (away from the masks'
//! thresholds), normal-from-depth on analytic surfaces, determinism, and input checks.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use glam::DVec3;
use gs2m_core::gpu::GpuContext;
use gs2m_core::loss::geometry::{depth_normal_loss, plane_loss};
use gs2m_core::loss::ImageView;
use gs2m_core::reference::{self as r, geometry as rg, SplitMix64};
use gs2m_core::Error;

/// f32 kernels vs f64 sums of a few thousand terms.
const VALUE_RTOL: f64 = 2e-5;
/// GPU (f32) gradient vs f64 central differences: f32 rounding of the chain.
const GRAD_RTOL: f64 = 2e-3;
/// Relative step of the central differences (f64).
const FD_STEP: f64 = 1e-6;

use common::f32_camera;

fn camera(eye: [f64; 3], target: [f64; 3], w: usize, h: usize) -> r::Camera {
    common::exact_camera(eye, target, w, h, 0.9)
}

fn round(v: &mut [f64]) {
    v.iter_mut().for_each(|x| *x = *x as f32 as f64);
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

fn run(ctx: &GpuContext, f: impl FnOnce(&mut wgpu::CommandEncoder)) {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    f(&mut enc);
    ctx.queue.submit([enc.finish()]);
    ctx.check("test").unwrap();
}

/// Runs `plane_loss` with the gradient buffer pre-filled with `base`; returns (term, gradient).
fn gpu_plane(ctx: &GpuContext, ls: &[f32], radii: &[f32], base: &[f32]) -> (f32, Vec<f32>) {
    let n = radii.len();
    let mut splats = vec![0.5f32; 8 * n];
    (0..n).for_each(|i| splats[8 * i + 7] = radii[i]);
    let (lb, sb) = (ctx.buffer_from("ls", ls).unwrap(), ctx.buffer_from("splats", &splats).unwrap());
    let grad = ctx.buffer_from("grad", base).unwrap();
    let terms = ctx.buffer_zeroed::<f32>("terms", 4).unwrap();
    run(ctx, |enc| plane_loss(ctx, enc, &lb, &sb, n as u32, 100.0, &grad, &terms).unwrap());
    let g: Vec<f32> = ctx.read(&grad, 3 * n).unwrap();
    (ctx.read::<f32>(&terms, 1).unwrap()[0], g.iter().zip(base).map(|(a, b)| a - b).collect())
}

#[test]
fn plane_loss_and_its_gradient_match_the_reference() {
    let ctx = common::gpu();
    let mut rng = SplitMix64::new(7);
    let n = 1000; // four workgroups, the last one partial
    let ls: Vec<[f64; 3]> = (0..n).map(|_| [0; 3].map(|_| rng.uniform(-5.0, -1.0) as f32 as f64)).collect();
    let radii: Vec<f64> = (0..n).map(|i| if i % 3 == 1 { 0.0 } else { rng.uniform(1.0, 9.0).ceil() }).collect();
    let flat: Vec<f32> = ls.iter().flatten().map(|&v| v as f32).collect();
    let base: Vec<f32> = (0..3 * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let (term, grad) = gpu_plane(&ctx, &flat, &f32s(&radii), &base);
    let want = rg::plane_loss(&ls, &radii);
    assert!(((term as f64) - want).abs() <= VALUE_RTOL * want, "L_plane {term} vs {want}");
    for i in 0..n {
        for k in 0..3 {
            let h = FD_STEP;
            let mut p = ls.clone();
            p[i][k] += h;
            let mut m = ls.clone();
            m[i][k] -= h;
            let fd = 100.0 * (rg::plane_loss(&p, &radii) - rg::plane_loss(&m, &radii)) / (2.0 * h);
            let g = grad[3 * i + k] as f64;
            // 1e-7 absolute: the f32 noise of the ±1 base values the gradient was added to.
            assert!((g - fd).abs() <= GRAD_RTOL * fd.abs() + 1e-6, "Gaussian {i} axis {k}: {g} vs {fd}");
        }
    }
    let (none, g0) = gpu_plane(&ctx, &flat[..30], &[0.0; 10], &[0.0; 30]);
    assert_eq!((none, g0.iter().any(|v| *v != 0.0)), (0.0, false), "no visible Gaussian: no loss, no gradient");
}

/// Maps for L_dn: depth, camera normal (3), alpha, on an analytic or perturbed surface.
struct DnCase {
    cam: r::Camera,
    depth: Vec<f64>,
    normal: Vec<f64>,
    alpha: Vec<f64>,
    image: Vec<f64>,
    features: u32,
}

impl DnCase {
    fn gbuffer(&self) -> Vec<f32> {
        let f = self.features as usize;
        let s = 10 + f;
        let n = self.depth.len();
        let mut g = vec![0.25f32; n * s];
        for p in 0..n {
            (0..3).for_each(|c| g[p * s + 3 + c] = self.normal[3 * p + c] as f32);
            g[p * s + 6] = 3.0;
            g[p * s + 7 + f] = self.alpha[p] as f32;
            g[p * s + 8 + f] = self.depth[p] as f32;
        }
        g
    }

    fn reference(&self) -> f64 {
        rg::depth_normal_loss(&self.depth, &self.normal, &self.alpha, &self.image, &self.cam)
    }

    /// GPU term and gradient (depth, normal 3, alpha per pixel), with v_gbuffer pre-filled.
    fn gpu(&self, ctx: &GpuContext, weight: f32) -> (f32, Vec<[f32; 5]>, Vec<f32>) {
        let f = self.features;
        let n = self.depth.len();
        let vs = (9 + f) as usize;
        let base: Vec<f32> = (0..n * vs).map(|i| (i % 7) as f32 * 0.125 - 0.5).collect();
        let gb = ctx.buffer_from("gbuffer", &self.gbuffer()).unwrap();
        let img = ctx.buffer_from("image", &f32s(&self.image)).unwrap();
        let vg = ctx.buffer_from("v_gbuffer", &base).unwrap();
        let terms = ctx.buffer_zeroed::<f32>("terms", 4).unwrap();
        let cam = f32_camera(&self.cam);
        let view = |b, stride| ImageView { buffer: b, stride, offset: 0 };
        run(ctx, |enc| {
            depth_normal_loss(ctx, enc, view(&gb, 10 + f), view(&img, 3), view(&vg, 9 + f), &cam, f, weight, &terms)
                .unwrap()
        });
        let raw: Vec<f32> = ctx.read(&vg, n * vs).unwrap();
        let fu = f as usize;
        let g = (0..n)
            .map(|p| {
                let d = |c: usize| raw[p * vs + c] - base[p * vs + c];
                [d(8 + fu), d(3), d(4), d(5), d(7 + fu)]
            })
            .collect();
        (ctx.read::<f32>(&terms, 1).unwrap()[0], g, raw)
    }
}

/// Camera-space hit of the pixel ray with a world sphere (nearest) or plane: (depth, unit normal
/// facing the camera), depth 0 on a miss.
fn cast(cam: &r::Camera, x: usize, y: usize, sphere: Option<(DVec3, f64)>, plane: (DVec3, f64)) -> (f64, DVec3) {
    let rot = cam.rotation();
    let ray = DVec3::from_array(r::pixel_ray(cam, x, y));
    let (o, dir) = (cam.centre(), rot.transpose() * ray); // X_w(D) = o + D·dir
    let (depth, nw) = match sphere {
        Some((c, rad)) => {
            let oc = o - c;
            let (a, b, cc) = (dir.dot(dir), 2.0 * oc.dot(dir), oc.dot(oc) - rad * rad);
            let disc = b * b - 4.0 * a * cc;
            if disc < 0.0 {
                return (0.0, DVec3::ZERO);
            }
            let t = (-b - disc.sqrt()) / (2.0 * a);
            (t, (o + dir * t - c) / rad)
        }
        None => {
            let (n, d) = plane; // n·X + d = 0
            (-(n.dot(o) + d) / n.dot(dir), n)
        }
    };
    let mut nc = rot * nw;
    if nc.dot(ray) > 0.0 {
        nc = -nc;
    }
    (depth, nc)
}

fn analytic_case(w: usize, h: usize, sphere: Option<(DVec3, f64)>, seed: u64) -> (DnCase, Vec<DVec3>) {
    let cam = camera([0.2, -0.3, -4.0], [0.0, 0.0, 0.0], w, h);
    let mut rng = SplitMix64::new(seed);
    let plane = (DVec3::new(0.3, -0.2, -1.0).normalize(), -0.5);
    let hits: Vec<(f64, DVec3)> = (0..w * h).map(|p| cast(&cam, p % w, p / w, sphere, plane)).collect();
    let mut depth: Vec<f64> = hits.iter().map(|h| h.0).collect();
    round(&mut depth);
    let truth: Vec<DVec3> = hits.iter().map(|h| h.1).collect();
    let normal: Vec<f64> = truth.iter().flat_map(|n| n.to_array()).collect();
    let image: Vec<f64> = (0..3 * w * h).map(|_| rng.uniform(0.0, 1.0) as f32 as f64).collect();
    (DnCase { cam, depth, normal, alpha: vec![1.0; w * h], image, features: 1 }, truth)
}

#[test]
fn normal_from_depth_matches_the_true_normal_on_a_plane_and_a_sphere() {
    let ctx = common::gpu();
    // (surface, largest angle to the true normal in the reference, GPU L_dn bound). The sphere's
    // central differences err by O(pixel footprint / radius)²; the plane only by f32 depths.
    let sphere = Some((DVec3::new(0.0, 0.0, 1.0), 3.0));
    for (what, surf, angle_tol, loss_tol) in [("plane", None, 2e-4, 1e-4), ("sphere", sphere, 2e-3, 2e-3)] {
        let (case, truth) = analytic_case(61, 47, surf, 3);
        assert!(case.depth.iter().all(|d| *d > 1.0), "{what}: the surface must cover the image");
        let nd = rg::depth_normals(&case.depth, &case.cam);
        let (w, h) = (case.cam.width, case.cam.height);
        for p in 0..w * h {
            let (x, y) = (p % w, p / w);
            if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                assert_eq!(nd[p], [0.0; 3], "{what}: border normal must be zero");
                continue;
            }
            let angle = DVec3::from_array(nd[p]).dot(truth[p]).clamp(-1.0, 1.0).acos();
            assert!(angle < angle_tol, "{what} pixel ({x}, {y}): {angle} rad off the true normal");
        }
        let (gpu, _, _) = case.gpu(&ctx, 1.0);
        assert!(
            (gpu as f64) < loss_tol && case.reference() < loss_tol,
            "{what}: L_dn {gpu} (reference {}) should vanish",
            case.reference()
        );
    }
}

/// A smooth, non-degenerate configuration: a sphere's depth, perturbed normals and alphas.
fn smooth_case(w: usize, h: usize, seed: u64) -> DnCase {
    let (mut c, _) = analytic_case(w, h, Some((DVec3::new(0.0, 0.0, 1.0), 3.0)), seed);
    let mut rng = SplitMix64::new(seed + 1);
    c.normal.iter_mut().for_each(|v| *v = (*v * 0.8 + rng.uniform(-0.3, 0.3)) as f32 as f64);
    c.alpha.iter_mut().for_each(|a| *a = rng.uniform(0.5, 0.99) as f32 as f64);
    c.depth
        .iter_mut()
        .enumerate()
        .for_each(|(p, d)| *d = (*d * (1.0 + 0.02 * ((p % w) as f64 * 0.3).sin())) as f32 as f64);
    c
}

#[test]
fn depth_normal_loss_matches_the_reference_on_a_rendered_scene() {
    let ctx = common::gpu();
    let cam = camera([0.3, -0.4, -4.0], [0.0, 0.0, 0.0], 77, 53);
    let scene = r::random_scene(21, 120, 2, None, &cam);
    let gb = r::render(&scene, &cam, &r::RenderOptions::default());
    let mut rng = SplitMix64::new(5);
    let mut case = DnCase {
        cam,
        depth: gb.depth.clone(),
        normal: gb.normal.clone(),
        alpha: gb.alpha.clone(),
        image: (0..3 * 77 * 53).map(|_| rng.uniform(0.0, 1.0)).collect(),
        features: 2,
    };
    for v in [&mut case.depth, &mut case.normal, &mut case.alpha, &mut case.image] {
        round(v);
    }
    let (gpu, _, _) = case.gpu(&ctx, 0.03);
    let want = case.reference();
    assert!(want > 0.05, "degenerate test scene: L_dn = {want}");
    // Silhouette pixels have nearly parallel difference vectors: f32 cross products lose digits.
    let tol = 1e-3;
    assert!(((gpu as f64) - want).abs() <= tol * want, "L_dn {gpu} vs {want}");
}

#[test]
fn depth_normal_gradients_match_finite_differences() {
    let ctx = common::gpu();
    let case = smooth_case(23, 17, 11);
    let weight = 0.5;
    let (term, grad, _) = case.gpu(&ctx, weight as f32);
    let want = case.reference();
    assert!(((term as f64) - want).abs() <= VALUE_RTOL * want * 10.0, "L_dn {term} vs {want}");
    let n = case.depth.len();
    let mut worst: f64 = 0.0;
    #[allow(clippy::needless_range_loop)] // p and ch index several parallel arrays
    for p in 0..n {
        for ch in 0..5 {
            let eval = |delta: f64| {
                let mut c = DnCase {
                    cam: case.cam.clone(),
                    depth: case.depth.clone(),
                    normal: case.normal.clone(),
                    alpha: case.alpha.clone(),
                    image: case.image.clone(),
                    features: 1,
                };
                match ch {
                    0 => c.depth[p] += delta,
                    1..=3 => c.normal[3 * p + ch - 1] += delta,
                    _ => c.alpha[p] += delta,
                }
                c.reference()
            };
            let h = FD_STEP * if ch == 0 { case.depth[p].abs().max(1.0) } else { 1.0 };
            let fd = weight * (eval(h) - eval(-h)) / (2.0 * h);
            let g = grad[p][ch] as f64;
            // 2e-6 absolute: the f32 rounding of the pre-filled base values.
            let err = (g - fd).abs() - GRAD_RTOL * fd.abs();
            worst = worst.max(err);
            assert!(err <= 2e-6, "pixel {p} channel {ch}: GPU {g} vs finite differences {fd}");
        }
    }
    eprintln!("L_dn gradient: worst excess over {GRAD_RTOL} relative: {worst:e}");
}

#[test]
fn geometry_losses_are_deterministic() {
    let ctx = common::gpu();
    let case = smooth_case(77, 53, 4);
    let (t1, _, a) = case.gpu(&ctx, 1.0);
    let (t2, _, b) = case.gpu(&ctx, 1.0);
    assert_eq!(t1.to_bits(), t2.to_bits());
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "v_gbuffer differs between runs");
}

#[test]
fn bad_inputs_are_rejected_with_their_names() {
    let ctx = common::gpu();
    let small = ctx.buffer_zeroed::<f32>("small", 10).unwrap();
    let big = ctx.buffer_zeroed::<f32>("big", 10_000).unwrap();
    let other = ctx.buffer_zeroed::<f32>("other", 10_000).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let e = plane_loss(&ctx, &mut enc, &small, &big, 100, 1.0, &other, &other).unwrap_err();
    assert!(matches!(&e, Error::BadInput { what, .. } if what.contains("log_scales")), "{e}");
    let cam = f32_camera(&camera([0.0, 0.0, -4.0], [0.0; 3], 20, 10));
    let v = |b| ImageView { buffer: b, stride: 10, offset: 0 };
    let e = depth_normal_loss(
        &ctx,
        &mut enc,
        v(&big),
        ImageView { buffer: &small, stride: 3, offset: 0 },
        v(&other),
        &cam,
        1,
        1.0,
        &other,
    )
    .unwrap_err();
    assert!(matches!(&e, Error::BadInput { .. }), "{e}");
    let e = depth_normal_loss(
        &ctx,
        &mut enc,
        v(&big),
        ImageView { buffer: &big, stride: 3, offset: 0 },
        v(&big),
        &cam,
        0,
        1.0,
        &other,
    )
    .unwrap_err();
    assert!(e.to_string().contains("v_gbuffer"), "{e}");
}
