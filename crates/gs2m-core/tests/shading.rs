//! PBR shading against its f64 reference (`reference::shading`): the LUT (same Hammersley set and
//! an independent quadrature), the mip chain (constant and impulse environments, random ones, the
//! transpose), the deferred shading and its backward (reference, finite differences, the detached
//! slots), determinism, and the timings (ignored test `timings`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::time::Instant;

use glam::DVec3;
use gs2m_core::gpu::GpuContext;
use gs2m_core::loss::ImageView;
use gs2m_core::reference as r;
use gs2m_core::reference::shading as rs;
use gs2m_core::render::Camera;
use gs2m_core::rng::SplitMix64;
use gs2m_core::shading::{self, envmap, EnvMap, EnvMips, Metallic, ShadeGrads};

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

fn max_abs(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// A camera looking at the origin, rounded to f32 on both sides.
fn cameras(eye: [f64; 3], w: usize, h: usize) -> (r::Camera, Camera) {
    let c = common::exact_camera(eye, [0.0; 3], w, h, 0.9);
    let g = common::f32_camera(&c);
    (c, g)
}

/// A random G-buffer `[P, stride]` with channel 0 at `offset`: blended camera normals facing the
/// camera (scaled by alpha), albedo in [−0.05, 1.05] (some clamped), roughness ≤ alpha, ~10 %
/// background pixels (alpha 0, zero normal).
fn random_gbuffer(rng: &mut SplitMix64, pixels: usize, f: usize, stride: usize, offset: usize) -> Vec<f32> {
    let mut g = vec![0.0f32; pixels * stride];
    for p in 0..pixels {
        let b = p * stride + offset;
        for c in 0..stride {
            g[p * stride + c] = rng.uniform(-1.0, 1.0) as f32; // junk outside the view
        }
        let bg = rng.next_f64() < 0.1;
        let alpha = if bg { 0.0 } else { rng.uniform(0.3, 1.0) };
        let n = DVec3::new(rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7), -rng.uniform(0.3, 1.0)).normalize() * alpha;
        let vals = [rng.next_f64(), rng.next_f64(), rng.next_f64(), n.x, n.y, n.z, rng.uniform(0.5, 2.0) * alpha];
        for (c, v) in vals.iter().enumerate() {
            g[b + c] = *v as f32;
        }
        for c in 0..3 {
            g[b + 7 + c] = (rng.uniform(-0.05, 1.05) * alpha) as f32;
        }
        g[b + 10] = (rng.next_f64() * alpha) as f32;
        for c in 4..f {
            g[b + 7 + c] = rng.next_f64() as f32;
        }
        g[b + 7 + f] = alpha as f32;
        g[b + 8 + f] = rng.uniform(1.0, 3.0) as f32;
    }
    g
}

fn random_env(rng: &mut SplitMix64, res: u32, lo: f64, hi: f64) -> Vec<f32> {
    (0..18 * (res as usize).pow(2)).map(|_| rng.uniform(lo, hi) as f32).collect()
}

fn run(ctx: &GpuContext, f: impl FnOnce(&mut wgpu::CommandEncoder)) {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    f(&mut enc);
    ctx.queue.submit([enc.finish()]);
    ctx.finish("test").unwrap();
}

fn gpu_mips(ctx: &GpuContext, res: u32, texels: &[f32]) -> (EnvMap, EnvMips) {
    let env = EnvMap::from_texels(ctx, res, texels).unwrap();
    let mips = EnvMips::new(ctx, res).unwrap();
    run(ctx, |enc| envmap::build_mips(ctx, enc, &env, &mips).unwrap());
    (env, mips)
}

#[test]
fn lut_matches_reference_and_quadrature() {
    let ctx = common::gpu();
    let samples: u32 = std::env::var("LUT_N").ok().and_then(|v| v.parse().ok()).unwrap_or(shading::LUT_SAMPLES);
    let t = Instant::now();
    let lut = f64s(&ctx.read::<f32>(&shading::brdf_lut::brdf_lut_with(&ctx, samples).unwrap(), 2 * 256 * 256).unwrap());
    eprintln!("LUT with {samples} samples: {:.3} s", t.elapsed().as_secs_f64());
    let mut rng = SplitMix64::new(3);
    let (mut twin, mut quad, mut quad_grazing) = (0.0f64, 0.0f64, 0.0f64);
    let mut texels: Vec<(usize, usize)> = (0..40).map(|_| (rng.below(256), rng.below(256))).collect();
    texels.extend([(0, 0), (0, 255), (255, 0), (255, 255), (128, 3)]);
    for (i, j) in texels {
        let (ga, gb) = (lut[2 * (i * 256 + j)], lut[2 * (i * 256 + j) + 1]);
        let (ta, tb) = rs::brdf_lut_texel(i, j, samples);
        twin = twin.max((ga - ta).abs()).max((gb - tb).abs());
        let (qa, qb) = rs::dfg_quadrature((i as f64 + 0.5) / 256.0, (j as f64 + 0.5) / 256.0, 1024);
        let e = (ga - qa).abs().max((gb - qb).abs());
        if j < 8 {
            quad_grazing = quad_grazing.max(e)
        } else {
            quad = quad.max(e)
        }
    }
    eprintln!(
        "LUT: vs f64 Hammersley twin {twin:.2e}, vs midpoint quadrature {quad:.2e} (grazing NoV {quad_grazing:.2e})"
    );
    // Same samples in f32 vs f64: only rounding (1024-term sums of O(1) values).
    assert!(twin < 2e-5, "GPU LUT vs its f64 twin: {twin}");
    // Hammersley QMC error with 1024 samples (measured 6.2e-3, 2.9e-3 with 4096; the 1024² midpoint
    // rule has ~1e-3 of its own at the N·L = 0 kink): a sample count, not a bug, is what this bounds.
    assert!(quad < 8e-3, "LUT vs quadrature: {quad}");
    assert!(quad_grazing < 1e-2, "LUT vs quadrature at grazing NoV: {quad_grazing}");
    // Known values: smooth surface at normal incidence reflects F0 fully, A + B ≈ 1.
    let (a, b) = (lut[2 * 255], lut[2 * 255 + 1]);
    assert!((a + b - 1.0).abs() < 0.02, "A + B at r≈0, NoV≈1: {}", a + b);
}

#[test]
fn constant_environment_stays_constant() {
    let ctx = common::gpu();
    let res = 32;
    let texels: Vec<f32> = (0..18 * res * res).map(|i| [0.3f32, 0.6, 0.9][i % 3]).collect();
    let (_, mips) = gpu_mips(&ctx, res as u32, &texels);
    let maps = f64s(&ctx.read::<f32>(&mips.maps, 3 * mips.total_texels as usize).unwrap());
    let d0 = 3 * mips.diffuse_offset as usize;
    let spec = (0..d0).map(|i| (maps[i] - [0.3, 0.6, 0.9][i % 3]).abs()).fold(0.0, f64::max);
    let diff =
        (d0..maps.len()).map(|i| (maps[i] - [0.3, 0.6, 0.9][i % 3]).abs() / [0.3, 0.6, 0.9][i % 3]).fold(0.0, f64::max);
    eprintln!("constant env: specular max err {spec:.2e}, irradiance max rel err {diff:.2e}");
    // Normalised filter: exact up to f32 rounding of Σw·c / Σw.
    assert!(spec < 2e-6, "specular levels of a constant env: {spec}");
    // Σ clamp(cos)·Ω/π over a 16² cube is π/π up to the cosine's discretisation.
    assert!(diff < 5e-3, "irradiance of a constant env: {diff}");
}

#[test]
fn bright_texel_spreads_as_the_ggx_lobe() {
    let ctx = common::gpu();
    let res = 64u32;
    let mut texels = vec![0.0f32; 18 * (res * res) as usize];
    // One bright texel on +Z near the face centre. Level 1 (32², roughness 0.5, a 63° lobe) is
    // filtered from the 16² level, which sees it as a 1/16 share of texel (8, 7).
    let (x0, y0) = (33usize, 30usize);
    let t0 = 4 * (res * res) as usize + y0 * res as usize + x0;
    texels[3 * t0..3 * t0 + 3].copy_from_slice(&[100.0, 50.0, 25.0]);
    let (_, mips) = gpu_mips(&ctx, res, &texels);
    let k = 1;
    let lr = mips.levels[k] as usize;
    assert!((mips.roughness[k] - 0.5).abs() < 1e-12);
    let off = mips.offsets[k] as usize;
    let sres = mips.levels[mips.source[k]] as usize;
    assert_eq!(sres, 16, "the wide lobe reads the coarsest level");
    let step = res as usize / sres;
    let maps = f64s(&ctx.read::<f32>(&mips.maps, 3 * mips.total_texels as usize).unwrap());
    let wsum = f64s(&ctx.read::<f32>(&mips.wsum, mips.diffuse_offset as usize).unwrap());
    // The pooled ancestor: 1/step² of the value at texel (x0, y0)/step of +Z.
    let lp = rs::texel_dir(4, x0 / step, y0 / step, sres);
    let omega = envmap::texel_solid_angle((x0 / step) as u32, (y0 / step) as u32, sres as u32);
    let share = 25.0 * 4.0 / (step * step) as f64;
    let a2 = 0.5f64.powi(4);
    let (mut worst, mut inside, mut peak) = (0.0f64, 0, (0.0, 0usize));
    for t in 0..6 * lr * lr {
        let rdir = rs::texel_dir(t / (lr * lr), t % lr, (t / lr) % lr, lr);
        let got = maps[3 * (off + t)];
        let lrdot = lp.dot(rdir);
        // The GGX lobe: w = (L·R)·D(α², R·H)·Ω/4, normalised by the texel's Σw.
        let want = if lrdot >= mips.cos_cut[k] {
            inside += 1;
            let h = (lp + rdir).normalize();
            share * lrdot * envmap::ndf_ggx(a2, rdir.dot(h)) * omega / 4.0 / wsum[off + t]
        } else {
            0.0
        };
        worst = worst.max((got - want).abs() / (1e-3 + want));
        if got > peak.0 {
            peak = (got, t);
        }
        // Channels keep their ratio.
        assert!((maps[3 * (off + t) + 1] - 0.5 * got).abs() <= 1e-5 * got + 1e-12);
    }
    eprintln!("bright texel: lobe covers {inside} texels, worst rel err {worst:.2e}");
    assert!(inside > 20 && inside < 6 * lr * lr / 2, "lobe size {inside}");
    let p = peak.1;
    let pdir = rs::texel_dir(p / (lr * lr), p % lr, (p / lr) % lr, lr);
    let texel = std::f64::consts::FRAC_PI_2 / lr as f64;
    assert!(pdir.dot(lp) >= texel.cos(), "the peak sits within a texel of the bright one");
    assert!(worst < 1e-4, "lobe shape: {worst}");
}

#[test]
fn mips_match_reference_and_transpose() {
    let ctx = common::gpu();
    let mut rng = SplitMix64::new(11);
    // R = 64: levels 64², 32² (filtered from the 16² level: a source other than itself) and 16².
    let res = 64u32;
    let texels = random_env(&mut rng, res, 0.0, 2.0);
    let (env, mips) = gpu_mips(&ctx, res, &texels);
    assert_eq!(mips.source, vec![0, 2, 2]);
    let reference = rs::build_mips(res, &f64s(&texels));
    let maps = f64s(&ctx.read::<f32>(&mips.maps, 3 * mips.total_texels as usize).unwrap());
    let err = max_abs_diff(&maps, &reference.maps) / max_abs(&reference.maps);
    eprintln!("build_mips R=64 vs f64: max err {err:.2e} (relative to max)");
    assert!(err < 1e-5, "build_mips vs reference: {err}");
    // Backward vs the reference transpose, and the adjoint identity ⟨M x, y⟩ = ⟨x, Mᵀ y⟩.
    let g: Vec<f32> = (0..3 * mips.total_texels as usize).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    ctx.queue.write_buffer(&mips.grad_maps, 0, bytemuck::cast_slice(&g));
    let grad = ctx.buffer_from("grad base", &vec![0.5f32; texels.len()]).unwrap();
    run(&ctx, |enc| envmap::build_mips_backward(&ctx, enc, &env, &mips, &grad).unwrap());
    let got: Vec<f64> = f64s(&ctx.read::<f32>(&grad, texels.len()).unwrap()).iter().map(|v| v - 0.5).collect();
    let want = rs::build_mips_backward(&reference, &f64s(&g));
    let err = max_abs_diff(&got, &want) / max_abs(&want);
    let lhs: f64 = reference.maps.iter().zip(&g).map(|(m, g)| m * f64::from(*g)).sum();
    let rhs: f64 = want.iter().zip(&texels).map(|(a, b)| a * f64::from(*b)).sum();
    eprintln!(
        "build_mips_backward vs f64 transpose: {err:.2e}; adjoint identity {:.2e}",
        (lhs - rhs).abs() / lhs.abs()
    );
    assert!((lhs - rhs).abs() < 1e-9 * lhs.abs().max(1.0), "reference transpose is not the adjoint");
    assert!(err < 1e-5, "build_mips_backward vs reference: {err}");
}

struct Scene {
    cam: r::Camera,
    gcam: Camera,
    gb: Vec<f32>,
    stride: usize,
    offset: usize,
    f: usize,
    metallic: Metallic,
    texels: Vec<f32>,
    v_pbr: Vec<f32>,
}

impl Scene {
    fn features(&self) -> rs::Features {
        rs::Features { count: self.f, metallic: self.metallic }
    }
}

fn scene(seed: u64, w: usize, h: usize, f: usize, offset: usize, env_hi: f64) -> Scene {
    let mut rng = SplitMix64::new(seed);
    let (cam, gcam) = cameras([1.5, -0.7, 2.2], w, h);
    let stride = offset + 7 + f + 3 + 1;
    let gb = random_gbuffer(&mut rng, w * h, f, stride, offset);
    let texels = random_env(&mut rng, 32, 0.05, env_hi);
    let v_pbr = (0..3 * w * h).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    Scene { cam, gcam, gb, stride, offset, f, metallic: Metallic::Rule, texels, v_pbr }
}

struct GpuRun {
    out: Vec<f32>,
    v_gbuffer: Vec<f32>,
    grad_maps: Vec<f32>,
    grad_base: Vec<f32>,
}

fn gpu_shade(ctx: &GpuContext, s: &Scene, lut: &wgpu::Buffer, v_init: &[f32], grads: ShadeGrads) -> GpuRun {
    let (env, mips) = gpu_mips(ctx, 32, &s.texels);
    let gb = ctx.buffer_from("gb", &s.gb).unwrap();
    let n = s.cam.width * s.cam.height;
    let out = ctx.buffer_zeroed::<f32>("out", 9 * n).unwrap();
    let vp = ctx.buffer_from("v_pbr", &s.v_pbr).unwrap();
    let vg = ctx.buffer_from("v_gb", v_init).unwrap();
    let vs = (7 + s.f + 2) as u32;
    let view = ImageView { buffer: &gb, stride: s.stride as u32, offset: s.offset as u32 };
    run(ctx, |enc| {
        mips.zero_grads(enc);
        env.zero_grad(enc);
        shading::shade(ctx, enc, view, s.f as u32, s.metallic, &s.gcam, &mips, lut, [0.1, 0.2, 0.3], &out).unwrap();
        let vpv = ImageView { buffer: &vp, stride: 3, offset: 0 };
        let vgv = ImageView { buffer: &vg, stride: vs, offset: 0 };
        shading::shade_backward(ctx, enc, view, s.f as u32, s.metallic, &s.gcam, &mips, lut, vpv, vgv, grads).unwrap();
        envmap::build_mips_backward(ctx, enc, &env, &mips, &env.grad).unwrap();
    });
    GpuRun {
        out: ctx.read(&out, 9 * n).unwrap(),
        v_gbuffer: ctx.read(&vg, v_init.len()).unwrap(),
        grad_maps: ctx.read(&mips.grad_maps, 3 * mips.total_texels as usize).unwrap(),
        grad_base: ctx.read(&env.grad, s.texels.len()).unwrap(),
    }
}

fn loss(s: &Scene, gb: &[f64], texels: &[f64], lut: &[f64]) -> f64 {
    let mips = rs::build_mips(32, texels);
    let out = rs::shade(gb, s.stride, s.offset, s.features(), &s.cam, &mips, lut, [0.1, 0.2, 0.3]);
    (0..s.cam.width * s.cam.height)
        .map(|p| (0..3).map(|c| out[9 * p + c] * f64::from(s.v_pbr[3 * p + c])).sum::<f64>())
        .sum()
}

#[test]
fn shade_matches_reference_and_finite_differences() {
    let ctx = common::gpu();
    let lut_buf = shading::brdf_lut(&ctx).unwrap();
    let lut = f64s(&ctx.read::<f32>(&lut_buf, 2 * 256 * 256).unwrap());
    for (seed, w, h, f, offset, metallic) in [
        (1u64, 37usize, 23usize, 4usize, 0usize, Metallic::Rule),
        (2, 19, 41, 6, 2, Metallic::Rule),
        (5, 23, 17, 5, 1, Metallic::Learned),
    ] {
        let s = Scene { metallic, ..scene(seed, w, h, f, offset, 1.2) };
        let n = w * h;
        let vs = 7 + f + 2;
        let mut rng = SplitMix64::new(seed + 100);
        let v_init: Vec<f32> = (0..vs * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let g = gpu_shade(&ctx, &s, &lut_buf, &v_init, ShadeGrads::default());
        let mips = rs::build_mips(32, &f64s(&s.texels));
        let gb = f64s(&s.gb);
        let want = rs::shade(&gb, s.stride, s.offset, s.features(), &s.cam, &mips, &lut, [0.1, 0.2, 0.3]);
        let err = max_abs_diff(&f64s(&g.out), &want);
        // f32 shading of O(1) values through normalisations and 3 bilinear lookups.
        eprintln!("shade {w}×{h} F={f} {metallic:?}: max abs err {err:.2e}");
        assert!(err < 2e-5, "shade vs reference: {err}");

        let v_pbr = f64s(&s.v_pbr);
        let (vg, gm) = rs::shade_backward(
            &gb,
            s.stride,
            s.offset,
            s.features(),
            &s.cam,
            &mips,
            &lut,
            &v_pbr,
            ShadeGrads::default(),
        );
        let got_vg: Vec<f64> = g.v_gbuffer.iter().zip(&v_init).map(|(a, b)| f64::from(*a) - f64::from(*b)).collect();
        // The detached slots (colour, normal, distance, roughness, other features, alpha, depth)
        // are untouched bit for bit; only the albedo slots 7..10 (and a learned metallic's 11) move.
        let moves = |c: usize| (7..10).contains(&c) || (c == 11 && metallic == Metallic::Learned);
        for p in 0..n {
            for c in (0..vs).filter(|c| !moves(*c)) {
                assert_eq!(
                    g.v_gbuffer[vs * p + c].to_bits(),
                    v_init[vs * p + c].to_bits(),
                    "slot {c} of pixel {p} changed: it is detached"
                );
            }
        }
        let err_a = max_abs_diff(&got_vg, &vg);
        let err_m = max_abs_diff(&f64s(&g.grad_maps), &gm) / max_abs(&gm);
        eprintln!(
            "shade_backward: albedo (metallic) max abs err {err_a:.2e}, maps max err {err_m:.2e} (relative to max)"
        );
        assert!(err_a < 1e-5, "albedo (metallic) gradient vs reference: {err_a}");
        if metallic == Metallic::Learned {
            assert!((0..n).any(|p| got_vg[vs * p + 11].abs() > 1e-3), "no metallic gradient to check");
        }
        assert!(err_m < 1e-5, "map gradients vs reference: {err_m}");

        if seed != 1 {
            continue;
        }
        // Finite differences of the f64 reference (L = Σ v_pbr·pbr) against the GPU backward.
        let texels = f64s(&s.texels);
        let h_fd = 1e-5;
        let mut checked = 0;
        for p in (0..n).step_by(7) {
            let b = p * s.stride + s.offset;
            if gb[b + 7 + f] <= 1e-4 {
                continue;
            }
            for c in 0..3 {
                let a = gb[b + 7 + c];
                if a.abs() < 1e-3 || (a - 1.0).abs() < 1e-3 {
                    continue; // the clamp's kink
                }
                let (mut up, mut dn) = (gb.clone(), gb.clone());
                up[b + 7 + c] += h_fd;
                dn[b + 7 + c] -= h_fd;
                let fd = (loss_px(&s, &up, &mips, &lut) - loss_px(&s, &dn, &mips, &lut)) / (2.0 * h_fd);
                let got = got_vg[vs * p + 7 + c];
                assert!((fd - got).abs() < 1e-4 * (1.0 + fd.abs()), "albedo FD {fd} vs GPU {got} at pixel {p}");
                checked += 1;
            }
        }
        assert!(checked > 50);
        // Cubemap texels: the GPU chain shade_backward → build_mips_backward vs central FD of the
        // whole f64 pipeline (build_mips + shade), at the texels with the largest gradients.
        let mut order: Vec<usize> = (0..texels.len()).collect();
        order.sort_by(|&a, &b| g.grad_base[b].abs().total_cmp(&g.grad_base[a].abs()));
        for &i in order.iter().take(3) {
            let h_t = 1e-3;
            let (mut up, mut dn) = (texels.clone(), texels.clone());
            up[i] += h_t;
            dn[i] -= h_t;
            let fd = (loss(&s, &gb, &up, &lut) - loss(&s, &gb, &dn, &lut)) / (2.0 * h_t);
            let got = f64::from(g.grad_base[i]);
            eprintln!("texel {i}: FD {fd:.6e} GPU {got:.6e}");
            assert!((fd - got).abs() < 1e-4 * fd.abs().max(1e-3), "texel FD {fd} vs GPU {got}");
        }
    }
}

/// The normal and roughness gradients the method detaches, when asked for: GPU vs the f64
/// reference on every pixel, and both vs central finite differences of the f64 shading where the
/// loss is smooth (one-sided differences agree: no texel, face, level or clamp boundary inside).
#[test]
fn shade_normal_and_roughness_gradients_match_reference_and_finite_differences() {
    let ctx = common::gpu();
    let lut_buf = shading::brdf_lut(&ctx).unwrap();
    let lut = f64s(&ctx.read::<f32>(&lut_buf, 2 * 256 * 256).unwrap());
    let all = ShadeGrads { normal: true, roughness: true };
    for (seed, w, h, f, offset, metallic) in [
        (3u64, 29usize, 17usize, 4usize, 1usize, Metallic::Rule),
        (4, 13, 31, 5, 0, Metallic::Rule),
        (6, 17, 13, 5, 2, Metallic::Learned),
    ] {
        let s = Scene { metallic, ..scene(seed, w, h, f, offset, 1.5) };
        let (n, vs) = (w * h, 7 + f + 2);
        let v_init = vec![0.0f32; vs * n];
        let g = gpu_shade(&ctx, &s, &lut_buf, &v_init, all);
        let mips = rs::build_mips(32, &f64s(&s.texels));
        let gb = f64s(&s.gb);
        let (vg, _) =
            rs::shade_backward(&gb, s.stride, s.offset, s.features(), &s.cam, &mips, &lut, &f64s(&s.v_pbr), all);
        let got = f64s(&g.v_gbuffer);
        let learned = metallic == Metallic::Learned;
        let slots: Vec<usize> = [3usize, 4, 5, 7, 8, 9, 10].into_iter().chain(learned.then_some(11)).collect();
        for p in 0..n {
            for c in (0..vs).filter(|c| !slots.contains(c)) {
                assert_eq!(g.v_gbuffer[vs * p + c], 0.0, "slot {c} of pixel {p}: detached");
            }
        }
        for &c in &slots {
            let want: Vec<f64> = (0..n).map(|p| vg[vs * p + c]).collect();
            let have: Vec<f64> = (0..n).map(|p| got[vs * p + c]).collect();
            let err = max_abs_diff(&have, &want) / max_abs(&want).max(1e-9);
            eprintln!("{w}×{h} slot {c}: max |GPU − reference| {err:.2e} of max {:.3e}", max_abs(&want));
            assert!(max_abs(&want) > 1e-3, "slot {c}: no gradient to check");
            assert!(err < 2e-4, "slot {c}: GPU vs reference {err}");
        }
        let h_fd = 1e-6;
        let (mut checked, mut kinks) = (0, 0);
        for p in 0..n {
            let b = p * s.stride + s.offset;
            for &c in [3usize, 4, 5, 10, 11].iter().filter(|&&c| c != 11 || learned) {
                let at = |dx: f64| {
                    let mut x = gb[b..b + 7 + f + 2].to_vec();
                    x[c] += dx;
                    pixel_loss(&s, &x, &mips, &lut, p)
                };
                let (l0, up, dn) = (at(0.0), at(h_fd), at(-h_fd));
                let (fwd, bwd) = ((up - l0) / h_fd, (l0 - dn) / h_fd);
                if (fwd - bwd).abs() > 1e-4 * (1.0 + fwd.abs()) {
                    kinks += 1;
                    continue;
                }
                let fd = (up - dn) / (2.0 * h_fd);
                let (r, gpu) = (vg[vs * p + c], got[vs * p + c]);
                assert!((fd - r).abs() < 1e-5 * (1.0 + fd.abs()), "slot {c} pixel {p}: FD {fd} vs reference {r}");
                assert!((fd - gpu).abs() < 2e-3 * (1.0 + fd.abs()), "slot {c} pixel {p}: FD {fd} vs GPU {gpu}");
                checked += 1;
            }
        }
        eprintln!("{w}×{h}: {checked} finite differences checked, {kinks} at kinks skipped");
        let per_pixel = if learned { 5 } else { 4 };
        assert!(checked > (per_pixel - 1) * n, "too few smooth points: {checked} of {}", per_pixel * n);
    }
}

/// Σ_c v_pbr·pbr of pixel p alone (`gb` = that pixel's channels from channel 0 of the layout).
fn pixel_loss(s: &Scene, gb: &[f64], mips: &rs::Mips, lut: &[f64], p: usize) -> f64 {
    let sh = rs::shade_pixel(gb, s.features(), &s.cam, &mips.chain, &mips.maps, lut, p);
    let bg = [0.1, 0.2, 0.3];
    (0..3)
        .map(|c| f64::from(s.v_pbr[3 * p + c]) * if sh.fg { (sh.diff[c] + sh.spec[c]).clamp(0.0, 1.0) } else { bg[c] })
        .sum()
}

fn loss_px(s: &Scene, gb: &[f64], mips: &rs::Mips, lut: &[f64]) -> f64 {
    let out = rs::shade(gb, s.stride, s.offset, s.features(), &s.cam, mips, lut, [0.1, 0.2, 0.3]);
    (0..s.cam.width * s.cam.height)
        .map(|p| (0..3).map(|c| out[9 * p + c] * f64::from(s.v_pbr[3 * p + c])).sum::<f64>())
        .sum()
}

#[test]
fn shading_is_deterministic() {
    let ctx = common::gpu();
    let lut = shading::brdf_lut(&ctx).unwrap();
    let s = scene(7, 45, 31, 4, 0, 1.0);
    let v_init = vec![0.0f32; (7 + 4 + 2) * 45 * 31];
    let a = gpu_shade(&ctx, &s, &lut, &v_init, ShadeGrads { normal: true, roughness: true });
    let b = gpu_shade(&ctx, &s, &lut, &v_init, ShadeGrads { normal: true, roughness: true });
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.out), bits(&b.out));
    assert_eq!(bits(&a.v_gbuffer), bits(&b.v_gbuffer));
    assert_eq!(bits(&a.grad_maps), bits(&b.grad_maps));
    assert_eq!(bits(&a.grad_base), bits(&b.grad_base));
}

#[test]
fn bad_inputs_are_errors() {
    let ctx = common::gpu();
    assert!(EnvMap::new(&ctx, 48, 0).is_err());
    assert!(EnvMap::new(&ctx, 8, 0).is_err());
    let env = EnvMap::new(&ctx, 32, 0).unwrap();
    let mips = EnvMips::new(&ctx, 64).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    assert!(envmap::build_mips(&ctx, &mut enc, &env, &mips).is_err());
    let lut = ctx.buffer_zeroed::<f32>("lut", 2 * 256 * 256).unwrap();
    let (_, cam) = cameras([0.0, 0.0, 3.0], 8, 8);
    let gb = ctx.buffer_zeroed::<f32>("gb", 8 * 8 * 13).unwrap();
    let out = ctx.buffer_zeroed::<f32>("out", 8 * 8 * 9).unwrap();
    let view = ImageView { buffer: &gb, stride: 13, offset: 0 };
    let mips = EnvMips::new(&ctx, 32).unwrap();
    let mut shade = |f: u32, metallic: Metallic, out: &wgpu::Buffer| {
        shading::shade(&ctx, &mut enc, view, f, metallic, &cam, &mips, &lut, [0.0; 3], out).is_ok()
    };
    assert!(!shade(3, Metallic::Rule, &out), "F < 4");
    assert!(!shade(4, Metallic::Learned, &out), "a learned metallic needs F ≥ 5");
    assert!(!shade(5, Metallic::Rule, &out), "view too small");
    assert!(!shade(4, Metallic::Rule, &gb), "aliasing");
    assert!(shade(4, Metallic::Rule, &out));
}

#[test]
fn equirect_of_constant_faces() {
    let ctx = common::gpu();
    let res = 16usize;
    let texels: Vec<f32> = (0..18 * res * res).map(|i| (i / (3 * res * res)) as f32).collect();
    let env = EnvMap::from_texels(&ctx, 16, &texels).unwrap();
    let img = shading::equirect(&ctx, &env, 64).unwrap();
    assert_eq!(img.len(), 64 * 32 * 3);
    assert!((img[3 * 32] - 2.0).abs() < 1e-5, "row 0 looks up (+Y = face 2)");
    assert!((img[3 * (31 * 64 + 5)] - 3.0).abs() < 1e-5, "last row looks down (−Y = face 3)");
    assert!((img[3 * (16 * 64 + 32)] - 5.0).abs() < 1e-5, "φ = 0 at the equator looks along −Z (face 5)");
}
