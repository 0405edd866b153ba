//! L_mv on the GPU against its f64 twin `reference::multiview` on ray-cast analytic scenes: the
//! homography of a known plane, zero geometric error on the true plane, the occlusion filter on a
//! two-plane scene, every gradient (both renders) against central finite differences of the f64
//! reference, determinism, the gray conversion and the neighbour lists.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use glam::{DVec2, DVec3};
use gs2m_core::gpu::GpuContext;
use gs2m_core::loss::multiview::{multiview_loss, neighbours, to_gray, MultiViewWeights, MvSide};
use gs2m_core::loss::{Gray, ImageView};
use gs2m_core::reference::multiview::{self as rm, MvView, MvWeights};
use gs2m_core::reference::{self as r, SplitMix64};
use gs2m_core::render::Camera;

/// f32 kernels vs f64: terms are means of f32 values over thousands of pixels.
const TERM_RTOL: f64 = 2e-3;
/// GPU (f32) gradients vs f64 central differences.
const GRAD_RTOL: f64 = 5e-3;

use common::f32_camera;

fn camera(eye: [f64; 3], target: [f64; 3], w: usize, h: usize) -> r::Camera {
    common::exact_camera(eye, target, w, h, 1.2)
}

/// Scene primitives: a sphere, an infinite plane n·X + d = 0, or a rectangle of that plane with
/// |X.x − cx| < hx and |X.y| < hy.
#[derive(Clone, Copy)]
enum Prim {
    Sphere(DVec3, f64),
    Plane(DVec3, f64),
    Rect(DVec3, f64, f64, f64, f64),
}

fn texture(x: DVec3) -> f64 {
    0.5 + 0.25 * (4.1 * x.x + 1.3 * x.y).sin() + 0.2 * (3.3 * x.y - 2.1 * x.z + 0.7 * x.x).cos()
}

/// Nearest hit along X(t) = o + t·dir: (t, world normal).
fn hit(p: Prim, o: DVec3, dir: DVec3) -> Option<(f64, DVec3)> {
    match p {
        Prim::Sphere(c, rad) => {
            let oc = o - c;
            let (b, cc) = (oc.dot(dir), oc.dot(oc) - rad * rad);
            let disc = b * b - dir.dot(dir) * cc;
            let t = (-b - disc.max(0.0).sqrt()) / dir.dot(dir);
            (disc >= 0.0 && t > 0.0).then(|| (t, (o + dir * t - c) / rad))
        }
        Prim::Plane(n, d) | Prim::Rect(n, d, ..) => {
            let t = -(n.dot(o) + d) / n.dot(dir);
            let x = o + dir * t;
            let inside = match p {
                Prim::Rect(_, _, cx, hx, hy) => (x.x - cx).abs() < hx && x.y.abs() < hy,
                _ => true,
            };
            (t > 0.0 && inside).then_some((t, n))
        }
    }
}

/// One ray-cast view: maps rounded to f32, as the GPU sees them.
#[derive(Clone)]
struct View {
    cam: r::Camera,
    depth: Vec<f64>,
    normal: Vec<f64>,
    distance: Vec<f64>,
    /// `[s·H, s·W]` with s = `gray_scale`.
    gray: Vec<f64>,
    gray_scale: usize,
    /// Feature 3 of the G-buffer (the roughness L_mv may weight the NCC with).
    roughness: Vec<f64>,
}

fn cast(cam: r::Camera, prims: &[Prim]) -> View {
    cast_scaled(cam, prims, 1)
}

/// The nearest hit along the ray through `ray` (camera coordinates): (t, camera normal facing the camera).
fn nearest(cam: &r::Camera, prims: &[Prim], ray: DVec3) -> Option<(f64, DVec3)> {
    let rot = cam.rotation();
    let (o, dir) = (cam.centre(), rot.transpose() * ray);
    let (t, nw) = prims.iter().filter_map(|&q| hit(q, o, dir)).min_by(|a, b| a.0.total_cmp(&b.0))?;
    let nc = rot * nw;
    Some((t, if nc.dot(ray) > 0.0 { -nc } else { nc }))
}

/// [`cast`] with the gray image `s` times finer than the maps, each gray pixel cast through its centre.
fn cast_scaled(cam: r::Camera, prims: &[Prim], s: usize) -> View {
    let (w, h) = (cam.width, cam.height);
    let mut v = View {
        depth: vec![0.0; w * h],
        normal: vec![0.0; 3 * w * h],
        distance: vec![0.0; w * h],
        gray: vec![0.0; s * s * w * h],
        gray_scale: s,
        roughness: (0..w * h).map(|p| 0.1 + 0.8 * ((p as f64 * 0.13).sin() * 0.5 + 0.5)).collect(),
        cam: cam.clone(),
    };
    for p in 0..w * h {
        let ray = DVec3::from_array(r::pixel_ray(&cam, p % w, p / w));
        let Some((t, nc)) = nearest(&cam, prims, ray) else { continue };
        v.depth[p] = t;
        v.normal[3 * p..3 * p + 3].copy_from_slice(&nc.to_array());
        v.distance[p] = -nc.dot(ray * t);
    }
    let sf = s as f64;
    for g in 0..s * s * w * h {
        let u = [((g % (s * w)) as f64 + 0.5) / sf, ((g / (s * w)) as f64 + 0.5) / sf];
        let ray = DVec3::new((u[0] - cam.cx()) / cam.fx(), (u[1] - cam.cy()) / cam.fy(), 1.0);
        if let Some((t, _)) = nearest(&cam, prims, ray) {
            v.gray[g] = texture(cam.centre() + cam.rotation().transpose() * ray * t);
        }
    }
    v.round();
    v
}

impl View {
    fn round(&mut self) {
        for m in [&mut self.depth, &mut self.normal, &mut self.distance, &mut self.gray, &mut self.roughness] {
            m.iter_mut().for_each(|x| *x = *x as f32 as f64);
        }
    }

    fn mv(&self) -> MvView<'_> {
        MvView {
            cam: &self.cam,
            depth: &self.depth,
            normal: &self.normal,
            distance: &self.distance,
            gray: &self.gray,
            gray_scale: self.gray_scale,
            roughness: None,
        }
    }

    /// G-buffer [H, W, 10 + F]: colour, normal, distance, features, alpha, depth, replay.
    fn gbuffer(&self, f: usize) -> Vec<f32> {
        let s = 10 + f;
        let mut g = vec![0.375f32; self.depth.len() * s];
        for p in 0..self.depth.len() {
            (0..3).for_each(|c| g[p * s + 3 + c] = self.normal[3 * p + c] as f32);
            g[p * s + 6] = self.distance[p] as f32;
            if f >= 4 {
                g[p * s + 7 + 3] = self.roughness[p] as f32;
            }
            g[p * s + 7 + f] = 1.0;
            g[p * s + 8 + f] = self.depth[p] as f32;
        }
        g
    }
}

/// What one GPU call gives: terms, gradients per pixel ([depth, normal 3, distance] for the
/// reference, [depth, normal 3, 0] for the neighbour) and the raw gradient buffers.
struct Gpu {
    terms: [f32; 4],
    g_ref: Vec<[f64; 5]>,
    g_nb: Vec<[f64; 5]>,
    raw: (Vec<f32>, Vec<f32>),
}

const F: usize = 4;

fn gpu(ctx: &GpuContext, rv: &View, nv: &View, w: &MultiViewWeights) -> Gpu {
    gpu_with(ctx, rv, nv, w, F)
}

/// [`gpu`] with the neighbour's G-buffer (and gradient) carrying `nf` features.
fn gpu_with(ctx: &GpuContext, rv: &View, nv: &View, w: &MultiViewWeights, nf: usize) -> Gpu {
    let (vs, ns) = (9 + F, 9 + nf);
    // Initial gradient values by channel, the last two (alpha, depth) alike in every layout.
    let base = |n: usize, s: usize| -> Vec<f32> {
        let key = |c: usize| if c + 2 >= s { c + 22 - s } else { c };
        (0..n * s).map(|i| (key(i % s) % 5) as f32 * 0.25 - 0.5).collect()
    };
    let (br, bn) = (base(rv.depth.len(), vs), base(nv.depth.len(), ns));
    let buf = |name, d: &[f32]| ctx.buffer_from(name, d).unwrap();
    let grays = |v: &View| v.gray.iter().map(|&g| g as f32).collect::<Vec<_>>();
    let (rg, ng) = (buf("ref gbuffer", &rv.gbuffer(F)), buf("nb gbuffer", &nv.gbuffer(nf)));
    let (rgray, ngray) = (buf("ref gray", &grays(rv)), buf("nb gray", &grays(nv)));
    let (vr, vn) = (buf("v_ref", &br), buf("v_nb", &bn));
    let terms = ctx.buffer_zeroed::<f32>("terms", 4).unwrap();
    let view = |b, stride| ImageView { buffer: b, stride: stride as u32, offset: 0 };
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let (rc, nc) = (f32_camera(&rv.cam), f32_camera(&nv.cam));
    let reference = MvSide {
        gbuffer: view(&rg, 10 + F),
        gray: Gray { buffer: &rgray, scale: rv.gray_scale as u32 },
        camera: &rc,
        features: F as u32,
        grad: view(&vr, vs),
    };
    let neighbour = MvSide {
        gbuffer: view(&ng, 10 + nf),
        gray: Gray { buffer: &ngray, scale: nv.gray_scale as u32 },
        camera: &nc,
        features: nf as u32,
        grad: view(&vn, ns),
    };
    multiview_loss(ctx, &mut enc, &reference, &neighbour, w, &terms).unwrap();
    ctx.queue.submit([enc.finish()]);
    let t: Vec<f32> = ctx.read(&terms, 4).unwrap();
    let (ar, an): (Vec<f32>, Vec<f32>) = (ctx.read(&vr, br.len()).unwrap(), ctx.read(&vn, bn.len()).unwrap());
    let grads = |a: &[f32], b: &[f32], s: usize, dist: bool| -> Vec<[f64; 5]> {
        (0..a.len() / s)
            .map(|p| {
                let d = |c: usize| f64::from(a[p * s + c] - b[p * s + c]);
                [d(s - 1), d(3), d(4), d(5), if dist { d(6) } else { 0.0 }]
            })
            .collect()
    };
    let (g_ref, g_nb) = (grads(&ar, &br, vs, true), grads(&an, &bn, ns, false));
    Gpu { terms: [t[0], t[1], t[2], t[3]], g_ref, g_nb, raw: (ar, an) }
}

fn assert_terms(what: &str, g: &[f32; 4], want: &[f64; 4], atol: f64) {
    for k in 0..4 {
        let (a, b) = (f64::from(g[k]), want[k]);
        assert!(
            (a - b).abs() <= TERM_RTOL * b.abs() + atol,
            "{what} term {k}: GPU {a} vs reference {b} (all: {g:?} vs {want:?})"
        );
    }
}

/// The median per-pixel NCC (the mean is dominated by low-contrast and zero-padded border patches).
fn median_ncc(res: &rm::MvResult) -> f64 {
    let mut v: Vec<f64> = res.pixels.iter().filter_map(|p| p.ncc).collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn plane_world() -> (DVec3, f64) {
    (DVec3::new(0.1, -0.2, -1.0).normalize(), 4.0)
}

#[test]
fn homography_maps_a_known_plane_exactly() {
    let (rc, nc) = (camera([0.0, 0.0, 0.0], [0.1, 0.0, 5.0], 77, 53), camera([0.6, 0.2, 0.1], [0.0, 0.0, 5.0], 64, 48));
    let (n, d) = plane_world();
    let ref_n = rc.rotation() * n;
    let ref_d = d - ref_n.dot(rc.translation());
    let hm = rm::homography(&rc, &nc, ref_n.to_array(), ref_d);
    for (x, y) in [(0.5, 0.5), (10.5, 40.5), (76.5, 52.5), (33.25, 17.75)] {
        let ray = DVec3::new((x - rc.cx()) / rc.fx(), (y - rc.cy()) / rc.fy(), 1.0);
        let xc = ray * (ref_d / -ref_n.dot(ray));
        let xn = nc.rotation() * (rc.rotation().transpose() * (xc - rc.translation())) + nc.translation();
        let want = [nc.fx() * xn.x / xn.z + nc.cx(), nc.fy() * xn.y / xn.z + nc.cy()];
        let got = rm::warp(&hm, [x, y]);
        assert!((got[0] - want[0]).hypot(got[1] - want[1]) < 1e-8, "({x}, {y}): warp {got:?} vs projection {want:?}");
    }
}

#[test]
fn the_true_plane_has_no_geometric_error_and_a_perturbed_one_has() {
    let ctx = common::gpu();
    let (n, d) = plane_world();
    let prims = [Prim::Plane(n, d)];
    let rv = cast(camera([0.0, 0.0, 0.0], [0.1, 0.0, 5.0], 77, 53), &prims);
    let nv = cast(camera([0.6, 0.2, 0.1], [0.0, 0.0, 5.0], 64, 48), &prims);
    let w = MultiViewWeights::default();
    let g = gpu(&ctx, &rv, &nv, &w);
    let want = rm::multiview(&rv.mv(), &nv.mv(), &MvWeights::from(&w));
    assert!(want.terms[3] > 0.6 && g.terms[3] > 0.6, "too few valid pixels: {:?}", g.terms);
    // f32 depths of ~5 reproject within ~1e-4 px; θ sits on the acos clamp, acos(1 − 1e-6) ≈ 1.4e-3.
    // (The reference's 4e-5 px: bilinear interpolation of a plane's depth, which is not affine in
    // the pixel coordinates.)
    assert!(
        want.terms[0] < 1e-4 && g.terms[0] < 2e-3,
        "pixel error of the true plane: {} / {}",
        g.terms[0],
        want.terms[0]
    );
    assert!(
        g.terms[1] < 3.2e-3 && want.terms[1] < 3.0e-3,
        "angle term of the true plane: {} / {}",
        g.terms[1],
        want.terms[1]
    );
    assert_terms("true plane", &g.terms, &want.terms, 2e-3);
    let true_ncc = median_ncc(&want);
    assert!(true_ncc < 1e-3, "the true plane's homography must register the textures: median NCC {true_ncc}");
    let mut bent = rv.clone();
    bent.depth.iter_mut().for_each(|z| *z *= 0.99); // in front of the surface: not occluded
    bent.normal.chunks_exact_mut(3).for_each(|c| c[0] += 0.15);
    bent.distance.iter_mut().for_each(|z| *z *= 0.99);
    bent.round();
    let g = gpu(&ctx, &bent, &nv, &w);
    let want = rm::multiview(&bent.mv(), &nv.mv(), &MvWeights::from(&w));
    // The tilted plane's homography does not register them.
    assert!(
        want.terms[0] > 0.05 && want.terms[1] > 0.1 && median_ncc(&want) > 100.0 * true_ncc,
        "the perturbation must show: {:?}",
        want.terms
    );
    assert_terms("perturbed plane", &g.terms, &want.terms, 1e-4);
}

#[test]
fn the_occlusion_filter_drops_points_the_neighbour_cannot_see() {
    let ctx = common::gpu();
    // A wall at z = 6 and, in front of it, a board at z = 3 that hides part of the wall from the
    // neighbour (moved right) but not the same part from the reference.
    let wall = Prim::Plane(DVec3::new(0.0, 0.0, -1.0), 6.0);
    let board = Prim::Rect(DVec3::new(0.0, 0.0, -1.0), 3.0, -0.45, 0.3, 2.0);
    let (rc, nc) = (camera([0.0, 0.0, 0.0], [0.0, 0.0, 6.0], 77, 53), camera([0.8, 0.0, 0.0], [0.0, 0.0, 6.0], 77, 53));
    let (rv, nv) = (cast(rc.clone(), &[wall, board]), cast(nc.clone(), &[wall, board]));
    let w = MultiViewWeights::default();
    let want = rm::multiview(&rv.mv(), &nv.mv(), &MvWeights::from(&w));
    let (mut hidden, mut agree, mut total) = (0, 0, 0);
    for (p, px) in want.pixels.iter().enumerate() {
        let ray = DVec3::from_array(r::pixel_ray(&rc, p % 77, p / 77));
        let xw = rc.rotation().transpose() * ray * rv.depth[p] + rc.centre();
        let q = nc.rotation() * xw + nc.translation();
        let uv = DVec2::new(nc.fx() * q.x / q.z + nc.cx(), nc.fy() * q.y / q.z + nc.cy());
        if !(uv.x > 2.0 && uv.x < 75.0 && uv.y > 2.0 && uv.y < 51.0) {
            continue; // outside the neighbour, or on its border
        }
        // Hidden: the segment from the neighbour's centre to the point crosses the board first.
        let (o, dir) = (nc.centre(), xw - nc.centre());
        let blocked = hit(board, o, dir).is_some_and(|(t, _)| t < 1.0 - 1e-6);
        let shifted = |px: f64| hit(board, o, dir + DVec3::new(px * q.z / nc.fx(), 0.0, 0.0)).is_some();
        let edge = shifted(-1.5) != blocked || shifted(1.5) != blocked;
        if edge {
            continue; // within 1.5 px of the board's silhouette: bilinear depths mix
        }
        total += 1;
        hidden += usize::from(blocked);
        agree += usize::from(px.valid != blocked);
    }
    assert!(hidden > total / 10, "the board must hide a real part of the wall ({hidden} of {total})");
    assert_eq!(agree, total, "the reference's validity must be the analytic visibility off the silhouettes");
    let g = gpu(&ctx, &rv, &nv, &w);
    // Validity flips only where f32 and f64 fall on either side of a threshold: a pixel or two.
    assert!(
        (f64::from(g.terms[3]) - want.terms[3]).abs() <= 3.0 / (77.0 * 53.0),
        "valid fraction {} vs {}",
        g.terms[3],
        want.terms[3]
    );
    let off = MultiViewWeights { occlusion: 1e3, ..w.clone() };
    let unfiltered = rm::multiview(&rv.mv(), &nv.mv(), &MvWeights::from(&off));
    assert!(
        unfiltered.terms[3] > want.terms[3] + 0.05,
        "without the filter the hidden points count: {:?}",
        unfiltered.terms
    );
}

/// A sphere seen from two cameras, with smooth perturbations that keep every pixel away from the
/// masks' thresholds: the neighbour's depth lies 0.025–0.055 behind the surface (e ≈ 0.2–0.5 px, far
/// from the occlusion threshold), its normals are tilted (θ ≈ 5–15°), the reference normals too
/// (so the homography misregisters and the NCC is neither 0 nor near 0.9 everywhere).
fn smooth_pair(rs: (usize, usize), ns: (usize, usize), gray_scale: usize) -> (View, View) {
    let ball = [Prim::Sphere(DVec3::new(0.0, 0.0, 5.0), 2.5)];
    let mut rv = cast_scaled(camera([0.0, 0.0, 0.0], [0.0, 0.0, 5.0], rs.0, rs.1), &ball, gray_scale);
    let mut nv = cast_scaled(camera([0.7, 0.15, 0.0], [0.0, 0.0, 5.0], ns.0, ns.1), &ball, gray_scale);
    for (p, z) in nv.depth.iter_mut().enumerate() {
        *z += 0.04 + 0.015 * (p as f64 * 0.37).sin();
    }
    for (p, c) in nv.normal.chunks_exact_mut(3).enumerate() {
        c[0] += 0.15 + 0.05 * (p as f64 * 0.11).cos();
        c[1] -= 0.1;
    }
    // Finer gray patches span fewer render pixels: tilt more (measured: s³) so they still misregister.
    for (p, c) in rv.normal.chunks_exact_mut(3).enumerate() {
        c[1] += 0.015 * gray_scale.pow(3) as f64 * (p as f64 * 0.23).sin();
    }
    rv.round();
    nv.round();
    (rv, nv)
}

#[test]
fn multiview_matches_the_reference_on_a_smooth_scene() {
    let ctx = common::gpu();
    for s in [1, 2] {
        let (rv, nv) = smooth_pair((77, 53), (64, 48), s);
        let w = MultiViewWeights::default();
        let want = rm::multiview(&rv.mv(), &nv.mv(), &MvWeights::from(&w));
        let pix = want.pixels.iter().filter(|p| p.pix_ok).count();
        assert!(pix > 2000, "too few pix_ok pixels ({pix}) for a meaningful test");
        assert_terms(&format!("smooth sphere, gray scale {s}"), &gpu(&ctx, &rv, &nv, &w).terms, &want.terms, 1e-5);
    }
}

#[test]
fn finer_gray_images_register_through_the_true_plane() {
    let ctx = common::gpu();
    let (n, d) = plane_world();
    let prims = [Prim::Plane(n, d)];
    let w = MultiViewWeights::default();
    for s in [2, 3] {
        let rv = cast_scaled(camera([0.0, 0.0, 0.0], [0.1, 0.0, 5.0], 45, 31), &prims, s);
        let nv = cast_scaled(camera([0.6, 0.2, 0.1], [0.0, 0.0, 5.0], 38, 29), &prims, s);
        let want = rm::multiview(&rv.mv(), &nv.mv(), &MvWeights::from(&w));
        let true_ncc = median_ncc(&want);
        assert!(true_ncc < 1e-3, "gray scale {s}: the true plane must register the fine textures: {true_ncc}");
        // The same image one render pixel off does not register (the check can fail).
        let mut shifted = rv.clone();
        shifted.gray.rotate_left(s / 2 + 1);
        let off = median_ncc(&rm::multiview(&shifted.mv(), &nv.mv(), &MvWeights::from(&w)));
        assert!(off > 10.0 * true_ncc.max(1e-5), "gray scale {s}: a shifted image must not register: {off}");
        assert_terms(&format!("true plane, gray scale {s}"), &gpu(&ctx, &rv, &nv, &w).terms, &want.terms, 2e-3);
    }
}

#[test]
fn the_material_stage_weights_the_ncc_by_roughness_squared() {
    let ctx = common::gpu();
    let (rv, nv) = smooth_pair((77, 53), (64, 48), 1);
    let w = MultiViewWeights { roughness_weighted: true, ..Default::default() };
    let weighted = MvView { roughness: Some(&rv.roughness), ..rv.mv() };
    let want = rm::multiview(&weighted, &nv.mv(), &MvWeights::from(&w));
    let plain = rm::multiview(&rv.mv(), &nv.mv(), &MvWeights::from(&w));
    assert!(want.terms[2] < 0.8 * plain.terms[2], "R² < 1 must lower L_ncc: {:?} vs {:?}", want.terms, plain.terms);
    assert_eq!(want.terms[..2], plain.terms[..2], "the geometric terms do not change");
    assert_terms("roughness-weighted", &gpu(&ctx, &rv, &nv, &w).terms, &want.terms, 1e-5);
}

#[test]
fn multiview_gradients_match_finite_differences() {
    let ctx = common::gpu();
    for (geo, ncc, s) in [(1.0, 0.0, 1), (0.0, 1.0, 1), (0.0, 1.0, 2)] {
        let (rv, nv) = smooth_pair((40, 30), (36, 28), s);
        let w = MultiViewWeights { geo, ncc, ..Default::default() };
        let rw = MvWeights::from(&w);
        let g = gpu(&ctx, &rv, &nv, &w);
        // w is detached: differentiate with the confidences of the unperturbed maps.
        let base = rm::multiview(&rv.mv(), &nv.mv(), &rw).pixels;
        let frozen: Vec<f64> = base.iter().map(|p| p.w).collect();
        let total = |a: &View, b: &View| rm::multiview_detached(&a.mv(), &b.mv(), &rw, Some(&frozen)).total;
        let mut rng = SplitMix64::new(9);
        let mut checked = 0;
        for _ in 0..200 {
            let on_ref = rng.next_f64() < 0.6;
            let v = if on_ref { &rv } else { &nv };
            let p = rng.below(v.depth.len());
            let ch = rng.below(if on_ref { 5 } else { 4 });
            // Near-perfect matches: f32 sums cannot resolve 1 − ρ² < 1e-3 to this tolerance.
            if on_ref && ncc > 0.0 && base[p].ncc.is_some_and(|v| v < 1e-3) {
                continue;
            }
            let gpu_g = if on_ref { g.g_ref[p][ch] } else { g.g_nb[p][ch] };
            let h = 1e-6;
            let eval = |delta: f64| {
                let mut m = v.clone();
                match ch {
                    0 => m.depth[p] += delta,
                    1..=3 => m.normal[3 * p + ch - 1] += delta,
                    _ => m.distance[p] += delta,
                }
                if on_ref {
                    total(&m, &nv)
                } else {
                    total(&rv, &m)
                }
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h);
            checked += usize::from(fd != 0.0);
            // 5e-6 absolute: the f32 rounding of the pre-filled base values the gradient is added to.
            assert!(
                (gpu_g - fd).abs() <= GRAD_RTOL * fd.abs() + 5e-6,
                "geo {geo} ncc {ncc} gray scale {s}: {} pixel {p} channel {ch}: GPU {gpu_g} vs finite differences {fd}",
                if on_ref { "reference" } else { "neighbour" }
            );
        }
        assert!(checked > 20, "geo {geo} ncc {ncc} gray scale {s}: too few entries with a gradient ({checked})");
        // And along one random direction through every input of both renders at once.
        let dir = |v: &View, rng: &mut SplitMix64| -> Vec<[f64; 5]> {
            (0..v.depth.len()).map(|_| [0; 5].map(|_| rng.uniform(-1.0, 1.0))).collect()
        };
        let (dr, dn) = (dir(&rv, &mut rng), dir(&nv, &mut rng));
        let moved = |v: &View, d: &[[f64; 5]], s: f64, nb: bool| {
            let mut m = v.clone();
            for (p, e) in d.iter().enumerate() {
                m.depth[p] += s * e[0];
                (0..3).for_each(|c| m.normal[3 * p + c] += s * e[1 + c]);
                if !nb {
                    m.distance[p] += s * e[4];
                }
            }
            m
        };
        let h = 1e-7;
        let fd = (total(&moved(&rv, &dr, h, false), &moved(&nv, &dn, h, true))
            - total(&moved(&rv, &dr, -h, false), &moved(&nv, &dn, -h, true)))
            / (2.0 * h);
        let dot = |g: &[[f64; 5]], d: &[[f64; 5]]| -> f64 {
            g.iter().zip(d).map(|(a, b)| (0..5).map(|k| a[k] * b[k]).sum::<f64>()).sum()
        };
        let analytic = dot(&g.g_ref, &dr) + dot(&g.g_nb, &dn);
        assert!(
            (analytic - fd).abs() <= GRAD_RTOL * fd.abs().max(1e-3),
            "geo {geo} ncc {ncc} gray scale {s}: directional derivative {analytic} vs {fd}"
        );
    }
}

#[test]
fn multiview_loss_is_deterministic() {
    let ctx = common::gpu();
    let (rv, nv) = smooth_pair((77, 53), (64, 48), 1);
    let w = MultiViewWeights::default();
    let (a, b) = (gpu(&ctx, &rv, &nv, &w), gpu(&ctx, &rv, &nv, &w));
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.terms), bits(&b.terms));
    assert_eq!(bits(&a.raw.0), bits(&b.raw.0), "v_ref differs between runs");
    assert_eq!(bits(&a.raw.1), bits(&b.raw.1), "v_nb differs between runs");
    assert!(a.g_nb.iter().any(|g| g[0] != 0.0), "the neighbour must receive a gradient");
    // The trainer renders the neighbour without features: the same terms and gradients, bit for bit.
    let plain = gpu_with(&ctx, &rv, &nv, &w, 0);
    assert_eq!(bits(&a.terms), bits(&plain.terms));
    assert_eq!(bits(&a.raw.0), bits(&plain.raw.0), "v_ref depends on the neighbour's layout");
    assert!(a.g_nb.iter().zip(&plain.g_nb).all(|(x, y)| x.map(f64::to_bits) == y.map(f64::to_bits)), "v_nb differs");
}

#[test]
fn to_gray_matches_the_reference() {
    let ctx = common::gpu();
    let mut rng = SplitMix64::new(2);
    let (w, h) = (77u32, 53u32);
    let rgb: Vec<f32> = (0..(w * h * 4)).map(|_| rng.uniform(0.0, 1.0) as f32).collect();
    let img = ctx.buffer_from("rgba", &rgb).unwrap();
    let gray = ctx.buffer_zeroed::<f32>("gray", (w * h) as usize).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    to_gray(&ctx, &mut enc, ImageView { buffer: &img, stride: 4, offset: 1 }, w, h, &gray).unwrap();
    ctx.queue.submit([enc.finish()]);
    let got: Vec<f32> = ctx.read(&gray, (w * h) as usize).unwrap();
    let rgb64: Vec<f64> = rgb.chunks_exact(4).flat_map(|c| [c[1], c[2], c[3]].map(f64::from)).collect();
    for (a, b) in got.iter().zip(rm::to_gray(&rgb64)) {
        assert!((f64::from(*a) - b).abs() < 1e-6, "gray {a} vs {b}");
    }
}

#[test]
fn neighbours_keep_close_views_with_similar_directions_nearest_first() {
    // Twelve cameras on a circle of radius 2 looking at the origin (30° apart), plus one close to
    // camera 0 but looking away.
    let mut cams: Vec<Camera> = (0..12)
        .map(|i| {
            let a = i as f64 * std::f64::consts::PI / 6.0;
            f32_camera(&camera([2.0 * a.cos(), 0.3, 2.0 * a.sin()], [0.0; 3], 32, 24))
        })
        .collect();
    cams.push(f32_camera(&camera([2.0, 0.35, 0.05], [4.0, 0.3, 0.0], 32, 24)));
    let lists = neighbours(&cams, 2.5);
    // Distance 2·2·sin(15°) = 1.04 < 1.5 and angle 30° (inclusive): the two circle neighbours.
    assert_eq!(lists[0], vec![1, 11], "camera 0: only its circle neighbours (the close one looks away)");
    assert!(lists.iter().enumerate().all(|(i, l)| !l.contains(&i) && l.len() <= 8));
    // The same rig scaled ×10: relative thresholds give the same lists.
    let scaled: Vec<Camera> = cams
        .iter()
        .map(|c| Camera { viewmat: c.viewmat.map(|r| [r[0], r[1], r[2], 10.0 * r[3]]), ..c.clone() })
        .collect();
    assert_eq!(neighbours(&scaled, 25.0), lists);
}
