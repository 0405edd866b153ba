//! The material losses against their f64 reference (`reference::shading::losses`): L_ro on a
//! synthetic plane seen by two cameras (GPU vs reference, the Lambertian/mirror behaviour, both
//! patch sizes, determinism) and the edge-aware TVs (GPU vs reference, reference vs finite
//! differences).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use glam::DVec3;
use gs2m_core::gpu::GpuContext;
use gs2m_core::loss::{roughness, smoothness, Gray, ImageView};
use gs2m_core::reference as r;
use gs2m_core::reference::shading::losses as rl;
use gs2m_core::render::Camera;
use gs2m_core::rng::SplitMix64;

const F: usize = 4;
const STRIDE: usize = 7 + F + 3;

fn cameras(eye: [f64; 3], target: [f64; 3], w: usize, h: usize) -> (r::Camera, Camera) {
    let c = common::exact_camera(eye, target, w, h, 0.95);
    let g = common::f32_camera(&c);
    (c, g)
}

#[derive(Clone, Copy, PartialEq)]
enum Surface {
    Lambertian,
    Mirror,
}

/// The plane z = 0 seen by `cam`: its G-buffer `[P, STRIDE]` (alpha 1, roughness from `rough`)
/// and its GT gray image, `gray_scale` times finer (each gray pixel cast through its centre).
fn plane_view(
    cam: &r::Camera,
    surface: Surface,
    rough: &mut dyn FnMut() -> f64,
    gray_scale: usize,
) -> (Vec<f32>, Vec<f32>) {
    let rot = cam.rotation();
    let t = cam.translation();
    let c = cam.centre();
    let mut n = rot * DVec3::Z;
    let d = n.dot(t);
    if d > 0.0 {
        n = -n; // face the camera: n·X = −dist on the plane
    }
    let dist = n.dot(t).abs();
    // Depth along the ray through pixel coordinates u, and the gray the surface shows there.
    let trace = |u: [f64; 2]| -> (f64, f64) {
        let ray = DVec3::new((u[0] - cam.cx()) / cam.fx(), (u[1] - cam.cy()) / cam.fy(), 1.0);
        let s = -dist / n.dot(ray);
        let xw = rot.transpose() * (s * ray - t);
        let v = (xw - c).normalize();
        let g = match surface {
            Surface::Lambertian => {
                0.5 + 0.2 * (9.0 * xw.x + 1.0).sin() * (7.0 * xw.y).cos() + 0.15 * (23.0 * xw.x - 17.0 * xw.y).sin()
            }
            Surface::Mirror => {
                let rf = v - 2.0 * v.z * DVec3::Z;
                0.5 + 0.4 * (30.0 * rf.x).sin() * (30.0 * rf.y).cos()
            }
        };
        (s, g)
    };
    let mut gb = vec![0.0f32; cam.width * cam.height * STRIDE];
    for p in 0..cam.width * cam.height {
        let (s, g) = trace([(p % cam.width) as f64 + 0.5, (p / cam.width) as f64 + 0.5]);
        let vals = [g, g, g, n.x, n.y, n.z, dist, 0.5, 0.5, 0.5, rough(), 1.0, s];
        for (k, v) in vals.iter().enumerate() {
            gb[p * STRIDE + k] = *v as f32;
        }
    }
    let (gw, sf) = (gray_scale * cam.width, gray_scale as f64);
    let gray = (0..gw * gray_scale * cam.height)
        .map(|q| trace([((q % gw) as f64 + 0.5) / sf, ((q / gw) as f64 + 0.5) / sf]).1 as f32)
        .collect();
    (gb, gray)
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

struct Pair {
    rc: r::Camera,
    rg: Camera,
    nc: r::Camera,
    ng: Camera,
    gb: Vec<f32>,
    gray: Vec<f32>,
    nb_gb: Vec<f32>,
    nb_gray: Vec<f32>,
    gray_scale: usize,
}

fn pair(surface: Surface, seed: u64, (w, h): (usize, usize), gray_scale: usize) -> Pair {
    let mut rng = SplitMix64::new(seed);
    let (rc, rg) = cameras([0.3, -0.2, 2.0], [0.0, 0.0, 0.0], w, h);
    let (nc, ng) = cameras([-0.05, 0.15, 2.1], [0.02, 0.01, 0.0], w + 5, h - 3);
    let (gb, gray) = plane_view(&rc, surface, &mut || rng.next_f64(), gray_scale);
    let (nb_gb, nb_gray) = plane_view(&nc, surface, &mut || 0.5, gray_scale);
    Pair { rc, rg, nc, ng, gb, gray, nb_gb, nb_gray, gray_scale }
}

/// GPU L_ro: (terms, v_gbuffer − its initial value).
fn gpu_ro(ctx: &GpuContext, s: &Pair, lambda_ref: f32, radius: u32, v_init: &[f32]) -> ([f32; 4], Vec<f32>) {
    let scale = s.gray_scale as u32;
    try_ro(ctx, s, lambda_ref, radius, v_init, (scale, scale), F).unwrap()
}

/// [`gpu_ro`] with the gray images' scales given (reference, nearby) and the nearby G-buffer
/// repacked with `nb_features` features (its depth is all L_ro reads).
fn try_ro(
    ctx: &GpuContext,
    s: &Pair,
    lambda_ref: f32,
    radius: u32,
    v_init: &[f32],
    scales: (u32, u32),
    nb_features: usize,
) -> gs2m_core::error::Result<([f32; 4], Vec<f32>)> {
    let gb = ctx.buffer_from("gb", &s.gb).unwrap();
    let nb_stride = 7 + nb_features + 3;
    let nb_gb: Vec<f32> = s
        .nb_gb
        .chunks_exact(STRIDE)
        .flat_map(|px| {
            let mut out = vec![0.0; nb_stride];
            out[..7].copy_from_slice(&px[..7]);
            out[7 + nb_features..].copy_from_slice(&px[7 + F..]);
            out[7..7 + nb_features].copy_from_slice(&px[7..7 + nb_features.min(F)]);
            out
        })
        .collect();
    let nb = ctx.buffer_from("nb", &nb_gb).unwrap();
    let gray = ctx.buffer_from("gray", &s.gray).unwrap();
    let nb_gray = ctx.buffer_from("nb gray", &s.nb_gray).unwrap();
    let vg = ctx.buffer_from("vg", v_init).unwrap();
    let terms = ctx.buffer_zeroed::<f32>("terms", 4).unwrap();
    let vs = (7 + F + 2) as u32;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    roughness::roughness_loss(
        ctx,
        &mut enc,
        ImageView { buffer: &gb, stride: STRIDE as u32, offset: 0 },
        Gray { buffer: &gray, scale: scales.0 },
        &s.rg,
        ImageView { buffer: &nb, stride: nb_stride as u32, offset: (7 + nb_features + 1) as u32 }, // its depth
        Gray { buffer: &nb_gray, scale: scales.1 },
        &s.ng,
        F as u32,
        lambda_ref,
        8.0,
        2.0,
        ImageView { buffer: &vg, stride: vs, offset: 0 },
        &terms,
        radius,
    )?;
    ctx.queue.submit([enc.finish()]);
    let t: Vec<f32> = ctx.read(&terms, 4)?;
    let v: Vec<f32> = ctx.read(&vg, v_init.len())?;
    Ok(([t[0], t[1], t[2], t[3]], v.iter().zip(v_init).map(|(a, b)| a - b).collect()))
}

#[test]
fn gray_images_must_fit_their_scale_and_share_it() {
    let ctx = common::gpu();
    let s = pair(Surface::Lambertian, 3, (21, 17), 2);
    let v = vec![0.0; (7 + F + 2) * 21 * 17];
    let err = |scales| try_ro(&ctx, &s, 0.6, 3, &v, scales, F).unwrap_err().to_string();
    assert!(err((2, 1)).contains("must match"), "{}", err((2, 1)));
    assert!(err((3, 3)).contains("holds"), "{}", err((3, 3)));
    assert!(err((5, 5)).contains("use 1..=4"), "{}", err((5, 5)));
    assert!(try_ro(&ctx, &s, 0.6, 3, &v, (2, 2), F).is_ok());
}

fn ref_ro(s: &Pair, lambda_ref: f64, radius: usize) -> rl::RoOut {
    rl::roughness_loss(
        &f64s(&s.gb),
        (STRIDE, 0),
        &f64s(&s.gray),
        &s.rc,
        &f64s(&s.nb_gb),
        (STRIDE, 0),
        &f64s(&s.nb_gray),
        &s.nc,
        F,
        lambda_ref,
        8.0,
        radius,
        s.gray_scale,
    )
}

#[test]
fn lambertian_pushes_roughness_up_mirror_pushes_it_down() {
    let ctx = common::gpu();
    let vs = 7 + F + 2;
    for (radius, scale) in [(1u32, 1), (3, 1), (3, 2)] {
        let mut means = Vec::new();
        for surface in [Surface::Lambertian, Surface::Mirror] {
            let s = pair(surface, 5, (64, 48), scale);
            let n = 64 * 48;
            let (terms, grad) = gpu_ro(&ctx, &s, 0.6, radius, &vec![0.0; vs * n]);
            let want = ref_ro(&s, 0.6, radius as usize);
            let valid = (0..n).filter(|&p| want.ncc[p].is_finite()).count();
            eprintln!(
                "{}×{} at gray scale {scale} {}: valid {} kept {} mean L_NCC {:.3} (reference {:.3}), L_ro {:.3}",
                2 * radius + 1,
                2 * radius + 1,
                if surface == Surface::Mirror { "mirror" } else { "Lambertian" },
                terms[2],
                terms[1],
                terms[3],
                want.terms[3],
                terms[0],
            );
            assert!(valid as f32 == terms[2] && terms[2] > 0.5 * n as f32, "most pixels see the plane in both views");
            let rough: Vec<f32> = (0..n).map(|p| grad[vs * p + 10]).collect();
            let (up, down) = (rough.iter().filter(|g| **g < 0.0).count(), rough.iter().filter(|g| **g > 0.0).count());
            eprintln!("    pixels pushed up {up}, down {down}");
            // Measured shares of kept pixels pushed the right way: 3×3 95 % (Lambertian) / 73 %
            // (mirror), 7×7 85 % / 94 % (the near-Nyquist texture term hurts the larger patch).
            let share = if radius == 1 { 0.65 } else { 0.8 };
            match surface {
                Surface::Lambertian => {
                    assert!(terms[3] < 0.15, "consistent texture: low NCC error, got {}", terms[3]);
                    assert!(
                        up as f32 > share * terms[1] && terms[0] < 0.0,
                        "pushes roughness up ({up} up, {down} down)"
                    );
                }
                Surface::Mirror => {
                    assert!(terms[3] > 0.65, "view-dependent reflection: high NCC error, got {}", terms[3]);
                    assert!(
                        down as f32 > share * terms[1] && terms[0] > 0.0,
                        "pushes roughness down ({up} up, {down} down)"
                    );
                }
            }
            // The other slots are untouched.
            assert!((0..vs * n).filter(|i| i % vs != 10).all(|i| grad[i] == 0.0));
            means.push(terms[3]);
        }
        eprintln!(
            "{0}×{0} at gray scale {scale}: separation of mean L_NCC mirror − Lambertian = {1:.3}",
            2 * radius + 1,
            means[1] - means[0]
        );
    }
}

#[test]
fn roughness_loss_matches_reference_and_is_deterministic() {
    let ctx = common::gpu();
    let vs = 7 + F + 2;
    let cases =
        [(Surface::Lambertian, (53usize, 41usize), 1), (Surface::Mirror, (37, 29), 1), (Surface::Mirror, (29, 23), 2)];
    for (surface, size, scale) in cases {
        let s = pair(surface, 9, size, scale);
        let n = size.0 * size.1;
        let mut rng = SplitMix64::new(1);
        let v_init: Vec<f32> = (0..vs * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let (terms, grad) = gpu_ro(&ctx, &s, 0.6, 3, &v_init);
        let (terms2, grad2) = gpu_ro(&ctx, &s, 0.6, 3, &v_init);
        assert_eq!(terms.map(f32::to_bits), terms2.map(f32::to_bits));
        assert!(grad.iter().zip(&grad2).all(|(a, b)| a.to_bits() == b.to_bits()));
        // The trainer renders the nearby view without features: the same depth, the same bits.
        let (terms0, grad0) = try_ro(&ctx, &s, 0.6, 3, &v_init, (scale as u32, scale as u32), 0).unwrap();
        assert_eq!(terms.map(f32::to_bits), terms0.map(f32::to_bits));
        assert!(grad.iter().zip(&grad0).all(|(a, b)| a.to_bits() == b.to_bits()));
        let want = ref_ro(&s, 0.6, 3);
        // Pixel counts are exact; the NCC error runs through f32 patch sums (49 taps, O(1)).
        assert_eq!(terms[2] as f64, want.terms[2], "valid pixels");
        let kept_diff = (f64::from(terms[1]) - want.terms[1]).abs();
        assert!(kept_diff <= 0.01 * want.terms[1], "kept pixels {} vs {}", terms[1], want.terms[1]);
        let err_ncc = (f64::from(terms[3]) - want.terms[3]).abs();
        let err_l = (f64::from(terms[0]) - want.terms[0]).abs();
        // Per pixel: dL/dR = weight·e/kept, weight 2.
        let mut worst = 0.0f64;
        for p in 0..n {
            let g = f64::from(grad[vs * p + 10]);
            let w = 2.0 * want.e[p] / want.terms[1];
            worst = worst.max((g - w).abs() * want.terms[1] / 2.0);
        }
        eprintln!(
            "L_ro {size:?} at gray scale {scale}: |ΔL| {err_l:.2e}, |Δ mean NCC| {err_ncc:.2e}, worst |Δe| {worst:.2e}"
        );
        assert!(err_ncc < 1e-3 && err_l < 1e-3, "terms vs reference");
        assert!(worst < 2e-2, "per-pixel e vs reference: {worst}");
    }
}

#[test]
fn smoothness_matches_reference_and_finite_differences() {
    smoothness_case(F, false);
    smoothness_case(F + 1, true);
}

/// The TVs of a G-buffer with `f` features, the last one a learned metallic where `metallic`.
fn smoothness_case(f: usize, metallic: bool) {
    let ctx = common::gpu();
    let (w, h) = (29usize, 19usize);
    let n = w * h;
    let (rc, rg) = cameras([1.0, -0.5, 2.0], [0.0, 0.0, 0.0], w, h);
    let mut rng = SplitMix64::new(4);
    let stride = 7 + f + 5;
    let gbv: Vec<f32> = (0..n * stride).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let img: Vec<f32> = (0..3 * n).map(|_| rng.next_f64() as f32).collect();
    let vs = 7 + f + 2;
    let v_init: Vec<f32> = (0..vs * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let gb = ctx.buffer_from("gb", &gbv).unwrap();
    let im = ctx.buffer_from("img", &img).unwrap();
    let vg = ctx.buffer_from("vg", &v_init).unwrap();
    let terms = smoothness::SM_TERMS as usize;
    let t1 = ctx.buffer_zeroed::<f32>("t1", terms).unwrap();
    let t2 = ctx.buffer_zeroed::<f32>("t2", terms).unwrap();
    let lambda_m = metallic.then_some(0.3);
    let view = ImageView { buffer: &gb, stride: stride as u32, offset: 1 };
    let iv = ImageView { buffer: &im, stride: 3, offset: 0 };
    let vv = ImageView { buffer: &vg, stride: vs as u32, offset: 0 };
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    smoothness::normal_tv(&ctx, &mut enc, view, iv, &rg, f as u32, 0.1, vv, &t1).unwrap();
    smoothness::brdf_smoothness(&ctx, &mut enc, view, iv, &rg, f as u32, 0.5, 0.01, lambda_m, vv, &t2).unwrap();
    ctx.queue.submit([enc.finish()]);
    let t1: Vec<f32> = ctx.read(&t1, terms).unwrap();
    let t2: Vec<f32> = ctx.read(&t2, terms).unwrap();
    let got: Vec<f64> =
        ctx.read::<f32>(&vg, vs * n).unwrap().iter().zip(&v_init).map(|(a, b)| f64::from(*a) - f64::from(*b)).collect();
    let (gbd, imd) = (f64s(&gbv), f64s(&img));
    let (tv, gn) = rl::normal_tv(&gbd, (stride, 1), &imd, &rc, f);
    let (tb, gr, ga, gm) = rl::brdf_tv(&gbd, (stride, 1), &imd, &rc, f, metallic);
    eprintln!(
        "TV F={f}: normal {} vs {tv}, rough {} vs {}, albedo {} vs {}, metallic {} vs {}",
        t1[0], t2[0], tb[0], t2[1], tb[1], t2[2], tb[2]
    );
    // f32 sums of ~1k O(0.1) terms.
    assert!((f64::from(t1[0]) - tv).abs() < 1e-5 * tv.max(1.0));
    assert_eq!([t1[1], t1[2]], [0.0, 0.0]);
    for k in 0..3 {
        assert!((f64::from(t2[k]) - tb[k]).abs() < 1e-5 * tb[k].max(1.0), "term {k}");
    }
    assert_eq!(tb[2] > 0.0, metallic);
    let wm = lambda_m.map_or(0.0, f64::from);
    let want: Vec<f64> = (0..vs * n).map(|i| 0.1 * gn[i] + 0.5 * gr[i] + 0.01 * ga[i] + wm * gm[i]).collect();
    let err = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    eprintln!("TV gradients: max abs err {err:.2e}");
    assert!(err < 1e-6, "TV gradients vs reference: {err}");
    // The reference's analytic gradients vs central differences (TV¹ is piecewise linear: away
    // from kinks the difference is exact up to rounding).
    let h_fd = 1e-6;
    let metallic_pixels: &[(usize, usize)] = if metallic { &[(90, 11), (260, 11)] } else { &[] };
    for &(p, c) in [(40usize, 3usize), (200, 4), (301, 5), (77, 10), (150, 7), (222, 9)].iter().chain(metallic_pixels) {
        let i = p * stride + 1 + c;
        let (mut up, mut dn) = (gbd.clone(), gbd.clone());
        up[i] += h_fd;
        dn[i] -= h_fd;
        let value = |g: &[f64]| {
            let (a, _) = rl::normal_tv(g, (stride, 1), &imd, &rc, f);
            let (b, ..) = rl::brdf_tv(g, (stride, 1), &imd, &rc, f, metallic);
            0.1 * a + 0.5 * b[0] + 0.01 * b[1] + wm * b[2]
        };
        let fd = (value(&up) - value(&dn)) / (2.0 * h_fd);
        // The roughness weight of the normal TV is detached: exclude its FD contribution.
        let detached = if c == 10 {
            let (a_up, _) = rl::normal_tv(&up, (stride, 1), &imd, &rc, f);
            let (a_dn, _) = rl::normal_tv(&dn, (stride, 1), &imd, &rc, f);
            0.1 * (a_up - a_dn) / (2.0 * h_fd)
        } else {
            0.0
        };
        let g = want[vs * p + c];
        assert!((fd - detached - g).abs() < 1e-6, "TV FD at pixel {p} channel {c}: {} vs {g}", fd - detached);
    }
}

#[test]
fn nearby_views_span_the_allowed_baselines_evenly() {
    use gs2m_core::loss::multiview::{nearby, NEARBY_COUNT};
    // 73 cameras 4.93° apart on a circle of radius 2 around the origin: views 10°–60° away (3..=12
    // steps either side, 20 of them) qualify at extent 2.5; 16 are kept, spread over the sorted list.
    let ring = |n: usize| -> Vec<Camera> {
        (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                cameras([2.0 * a.cos(), 0.0, 2.0 * a.sin()], [0.0; 3], 32, 24).1
            })
            .collect()
    };
    let lists = nearby(&ring(73), 2.5);
    let steps = |i: usize, j: usize| (i as i64 - j as i64).rem_euclid(73).min((j as i64 - i as i64).rem_euclid(73));
    for (i, l) in lists.iter().enumerate() {
        assert_eq!(l.len(), NEARBY_COUNT, "view {i}");
        let s: Vec<i64> = l.iter().map(|&j| steps(i, j)).collect();
        assert!(s.iter().all(|d| (3..=12).contains(d)), "view {i}: {s:?} outside 10°–60°");
        assert!(s.windows(2).all(|p| p[0] <= p[1]), "view {i}: not sorted by distance: {s:?}");
        assert_eq!((s[0], s[15]), (3, 12), "view {i}: the closest and the widest baseline are both kept");
        let mut u = l.clone();
        u.sort_unstable();
        u.dedup();
        assert_eq!(u.len(), l.len(), "view {i}: duplicates");
    }
    // Fewer candidates than 16: all of them (11 views 32.7° apart: one step either side).
    assert!(nearby(&ring(11), 2.5).iter().all(|l| l.len() == 2));
}
