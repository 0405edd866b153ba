//! The training engine on a synthetic scene: images rendered by the renderer itself from a ring
//! of cameras are fitted from a random start; resume is bit-identical; the splat PLY round-trips.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::sync::Arc;
use std::time::Instant;

use gs2m_core::gpu::{AdapterChoice, GpuContext};

use gs2m_core::reference as r;
use gs2m_core::render::{self, Camera, GaussianBuffers, RenderOptions, Splats};
use gs2m_core::train::checkpoint::Checkpoint;
use gs2m_core::train::densify;
use gs2m_core::train::params::HostParams;
use gs2m_core::train::splats_ply::{read_splats, write_splats};
use gs2m_core::train::trainer::REFINE;
use gs2m_core::train::{Dataset, TrainConfig, Trainer, View};

const SIZE: usize = 48;

fn camera(i: usize, n: usize) -> Camera {
    let a = std::f64::consts::TAU * i as f64 / n as f64;
    let eye = [3.0 * a.cos(), -0.8 + 0.3 * (a * 2.0).sin(), 3.0 * a.sin()];
    let c = r::look_at_camera(eye, [0.0, 0.0, 0.0], SIZE, SIZE, 1.1 * SIZE as f64);
    Camera {
        viewmat: c.viewmat.map(|row| row.map(|v| v as f32)),
        k: c.k.map(|row| row.map(|v| v as f32)),
        width: SIZE as u32,
        height: SIZE as u32,
    }
}

/// A ground-truth scene: coloured blobs around the origin, rendered with a mask (its alpha).
fn dataset(views: usize) -> Dataset {
    let mut rng = gs2m_core::rng::SplitMix64::new(5);
    let n = 60;
    let mut s = (vec![], vec![], vec![], vec![], vec![]);
    for _ in 0..n {
        s.0.extend([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)].map(|v| v as f32));
        s.1.extend([rng.normal(), rng.normal(), rng.normal(), rng.normal()].map(|v| v as f32));
        s.2.extend([rng.uniform(0.08, 0.2), rng.uniform(0.08, 0.2), rng.uniform(0.03, 0.08)].map(|v| v as f32));
        s.3.push(rng.uniform(0.6, 0.95) as f32);
        s.4.extend([rng.uniform(0.1, 0.9), rng.uniform(0.1, 0.9), rng.uniform(0.1, 0.9)].map(|v| v as f32));
    }
    let ctx = common::gpu();
    let splats = Splats {
        means: &s.0,
        quats: &s.1,
        scales: &s.2,
        opacities: &s.3,
        colors: &s.4,
        num_coeffs: 1,
        sh_degree: None,
        features: &[],
        num_features: 0,
    };
    let g = GaussianBuffers::upload(&ctx, &splats).unwrap();
    let views = (0..views)
        .map(|i| {
            let cam = camera(i, views);
            let out = render::GBuffer::read(&ctx, &render::render(&ctx, &g, &cam, &RenderOptions::default()).unwrap())
                .unwrap();
            View { camera: cam, name: format!("v{i}"), image: out.color, mask: Some(out.alpha), gray: None }
        })
        .collect();
    Dataset { views, ..Default::default() }
}

fn config(iterations: u32) -> TrainConfig {
    TrainConfig {
        iterations,
        init_points: 400,
        densify_from: 20,
        densify_every: 20,
        densify_until: 150,
        opacity_reset_every: 0,
        trim_every: 50,
        sh_up_every: 40,
        lr_means_steps: iterations,
        ..Default::default()
    }
}

fn psnr(t: &Trainer, data: &Dataset) -> f64 {
    let mut mse = 0.0;
    let mut count = 0.0;
    for v in &data.views {
        let (out, _) = t.render(&v.camera, None, None).unwrap();
        for (a, b) in out.color.iter().zip(&v.image) {
            mse += ((a - b) as f64).powi(2);
            count += 1.0;
        }
    }
    -10.0 * (mse / count).log10()
}

#[test]
fn training_fits_a_synthetic_scene() {
    let data = dataset(8);
    let mut t = Trainer::new(common::gpu(), data.clone(), config(200)).unwrap();
    let before = psnr(&t, &data);
    let first = t.step().unwrap();
    let mut last = first.clone();
    for _ in 1..200 {
        last = t.step().unwrap();
    }
    let after = psnr(&t, &data);
    eprintln!(
        "PSNR {before:.2} -> {after:.2} dB, loss {:.4} -> {:.4}, {} Gaussians",
        first.loss, last.loss, last.num_gaussians
    );
    assert!(after > before + 8.0, "PSNR rose only from {before:.2} to {after:.2} dB");
    assert!(last.loss < 0.5 * first.loss, "loss {} -> {}", first.loss, last.loss);
    assert!(last.num_gaussians != 400, "densification never changed the scene");
}

#[test]
fn resume_continues_bit_identically() {
    let data = dataset(4);
    let dir = std::env::temp_dir().join(format!("gs2m-resume-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.ckpt");
    let mut a = Trainer::new(common::gpu(), data.clone(), config(90)).unwrap();
    for _ in 0..50 {
        a.step().unwrap();
    }
    a.save_checkpoint(&path).unwrap();
    let mut b = Trainer::resume(common::gpu(), data, config(90), &path).unwrap();
    for _ in 0..40 {
        let (x, y) = (a.step().unwrap(), b.step().unwrap());
        assert_eq!(x, y);
    }
    assert_eq!(a.checkpoint().unwrap(), b.checkpoint().unwrap());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn checkpoint_and_splat_ply_round_trip() {
    let data = dataset(3);
    let mut t = Trainer::new(common::gpu(), data, config(10)).unwrap();
    for _ in 0..5 {
        t.step().unwrap();
    }
    let dir = std::env::temp_dir().join(format!("gs2m-ply-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let c = t.checkpoint().unwrap();
    c.save(&dir.join("a.ckpt")).unwrap();
    assert_eq!(Checkpoint::load(&dir.join("a.ckpt")).unwrap(), c);
    t.export_splats(&dir.join("s.ply")).unwrap();
    assert_eq!(read_splats(&dir.join("s.ply")).unwrap(), c.params);
    write_splats(&dir.join("s2.ply"), &c.params).unwrap();
    assert_eq!(std::fs::read(dir.join("s.ply")).unwrap(), std::fs::read(dir.join("s2.ply")).unwrap());
    std::fs::write(dir.join("bad.ckpt"), b"GS2MCKPT\x03\0\0\0trunc").unwrap();
    let err = Checkpoint::load(&dir.join("bad.ckpt")).unwrap_err().to_string();
    assert!(err.contains("truncated or corrupt"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// 3DGS-DR's raise: every 1000 iterations after 3000, not on the 3000-multiples (resets), and
/// opacity held for 200 iterations after each; the values are bounds, the Adam moments restart.
#[test]
fn opacity_raises_follow_the_schedule_and_bound_from_below() {
    let cfg = TrainConfig { opacity_raise_every: 1000, opacity_raise_from: 3000, ..Default::default() };
    let raised: Vec<u32> = (1..=cfg.iterations).filter(|&it| cfg.raises_opacity_at(it)).collect();
    assert_eq!(raised, [4000, 5000, 7000, 8000, 10000, 11000, 13000, 14000]);
    assert!(!TrainConfig::default().raises_opacity_at(4000), "off by default (GS-2M)");
    // 3DGS-DR densifies every 500 while it propagates, every 100 before.
    let slow = TrainConfig { opacity_raise_densify_every: 500, ..cfg.clone() };
    let densified: Vec<u32> = (2800..=4000).filter(|&it| slow.densifies_at(it)).collect();
    assert_eq!(densified, [2800, 2900, 3000, 3500, 4000]);
    assert_eq!((2800..=4000).filter(|&it| cfg.densifies_at(it)).count(), 13, "0: densify_every throughout");
    for it in [4001, 4200, 14200] {
        assert!(cfg.holds_opacity_at(it), "{it}");
        assert_eq!(cfg.learning_rates(it, 1.0)[3], 0.0);
    }
    for it in [4000, 4201, 6001, 6100, 15001] {
        assert!(!cfg.holds_opacity_at(it), "{it}");
        assert_eq!(cfg.learning_rates(it, 1.0)[3], cfg.lr_opacity);
    }
    let mut host = HostParams::default();
    for logit in [-4.0f32, 1.0, 3.0] {
        host.push([
            &[0.0; 3],
            &[1.0, 0.0, 0.0, 0.0],
            &[0.0; 3],
            &[logit],
            &[0.0; 3],
            &[0.0; 45],
            &[1.0; 3],
            &[1.0],
            &[0.0],
        ]);
    }
    let (mut m, mut v) = (host.clone(), host.clone());
    let mut only_smooth = host.clone();
    only_smooth.groups[7] = vec![-3.0, 2.0, -3.0]; // roughness 0.05, 0.88, 0.05
    let (mut ms, mut vs) = (only_smooth.clone(), only_smooth.clone());
    densify::raise_opacity(&mut only_smooth, &mut ms, &mut vs, 0.9, 0.5);
    assert_eq!(only_smooth.row(3, 1)[0], 1.0, "a rough Gaussian is not raised");
    assert!((only_smooth.row(3, 0)[0] - (0.9f32 / 0.1).ln()).abs() < 1e-6);
    densify::raise_opacity(&mut host, &mut m, &mut v, 0.9, 1.0);
    let opacity: Vec<f32> = (0..3).map(|i| 1.0 / (1.0 + (-host.row(3, i)[0]).exp())).collect();
    assert!((opacity[0] - 0.9).abs() < 1e-6 && (opacity[1] - 0.9).abs() < 1e-6, "{opacity:?}");
    assert_eq!(host.row(3, 2)[0], 3.0, "an opacity above the value is kept");
    assert!(m.groups[3].iter().chain(&v.groups[3]).all(|&x| x == 0.0));
    densify::reset_opacity(&mut host, &mut m, &mut v, 0.01);
    assert!((0..3).all(|i| host.row(3, i)[0] <= (0.01f32 / 0.99).ln()));
    // Normal propagation: only the smooth Gaussians (roughness logit −3 → 0.047 < 0.3) grow,
    // on their two larger axes; the smallest (the normal) is kept.
    let mut host = HostParams::default();
    for (scales, rough) in [([-3.0f32, -5.0, -4.0], -3.0f32), ([-3.0, -5.0, -4.0], 2.0), ([-4.0, -4.0, -4.0], -3.0)] {
        host.push([
            &[0.0; 3],
            &[1.0, 0.0, 0.0, 0.0],
            &scales,
            &[0.0],
            &[0.0; 3],
            &[0.0; 45],
            &[1.0; 3],
            &[rough],
            &[0.0],
        ]);
    }
    let (mut m, mut v) = (host.clone(), host.clone());
    assert_eq!(densify::propagate_scales(&mut host, &mut m, &mut v, 1.5, 0.3), 2);
    let g = 1.5f32.ln();
    assert_eq!(host.row(2, 0), [-3.0 + g, -5.0, -4.0 + g]);
    assert_eq!(host.row(2, 1), [-3.0, -5.0, -4.0], "a rough Gaussian is left alone");
    assert_eq!(host.row(2, 2), [-4.0, -4.0 + g, -4.0 + g], "ties: the first axis is the normal");
    assert_eq!(m.row(2, 0), [0.0, -5.0, 0.0]);
}

/// In a run, a raise step leaves every opacity at 0.9 or above, and the hold that follows keeps
/// them exactly (opacity learning rate 0) while the other parameters still train.
#[test]
fn a_run_raises_and_then_holds_the_opacities() {
    let data = dataset(4);
    let cfg = TrainConfig {
        opacity_raise_every: 5,
        opacity_raise_from: 0,
        opacity_raise_hold: 2,
        densify_from: 1000,
        trim_every: 0,
        ..config(20)
    };
    let mut t = Trainer::new(common::gpu(), data, cfg).unwrap();
    for _ in 0..5 {
        t.step().unwrap();
    }
    let raised = t.host_params().unwrap();
    let floor = (0.9f32 / 0.1).ln() - 1e-5;
    assert!(raised.groups[3].iter().all(|&l| l >= floor), "every opacity ≥ 0.9 after the raise");
    t.step().unwrap();
    t.step().unwrap();
    let held = t.host_params().unwrap();
    assert_eq!(held.groups[3], raised.groups[3], "held for 2 iterations");
    assert_ne!(held.groups[0], raised.groups[0], "the means still train");
    t.step().unwrap();
    assert_ne!(t.host_params().unwrap().groups[3], raised.groups[3], "free again after the hold");
}

/// The same criteria written out directly, one Gaussian at a time.
#[test]
fn densify_decisions_follow_the_criteria_and_the_budget() {
    let mut rng = gs2m_core::rng::SplitMix64::new(3);
    let n = 500;
    let mut host = HostParams::default();
    let mut stats = vec![];
    for _ in 0..n {
        let s = rng.uniform(-8.0, -2.0) as f32;
        host.push([
            &[0.0; 3],
            &[1.0, 0.0, 0.0, 0.0],
            &[s, s + 0.3, s - 1.0],
            &[rng.uniform(-7.0, 2.0) as f32],
            &[0.0; 3],
            &[0.0; 45],
            &[1.0; 3],
            &[1.0],
            &[0.0],
        ]);
        let views = rng.below(5) as f32;
        stats.extend([
            views * rng.uniform(0.0, 5e-4) as f32,
            views * rng.uniform(0.0, 2e-3) as f32,
            views,
            rng.uniform(0.0, 30.0) as f32,
        ]);
    }
    let mut cfg = TrainConfig::default();
    let extent = 2.0;
    let d = densify::decide(&host, &stats, &cfg, 4000, extent);
    for i in 0..n {
        let views = stats[4 * i + 2];
        let (g, ga) = if views > 0.0 { (stats[4 * i] / views, stats[4 * i + 1] / views) } else { (0.0, 0.0) };
        let smax = host.row(2, i).iter().cloned().fold(f32::MIN, f32::max).exp();
        let big = smax > cfg.percent_dense * extent;
        let opacity = 1.0 / (1.0 + (-host.row(3, i)[0]).exp());
        assert_eq!(d.clone[i], g >= cfg.densify_grad && !big, "clone {i}");
        assert_eq!(d.split[i], ga >= cfg.densify_grad_abs && big, "split {i}");
        let prune = d.split[i]
            || opacity < cfg.prune_opacity
            || stats[4 * i + 3] > cfg.prune_radius
            || smax > cfg.prune_scale * extent;
        assert_eq!(d.prune[i], prune, "prune {i}");
    }
    assert!(d.clone.iter().any(|&c| c) && d.split.iter().any(|&s| s), "the scene must exercise both");
    cfg.max_gaussians = n + 10;
    let d = densify::decide(&host, &stats, &cfg, 4000, extent);
    let added = d.clone.iter().filter(|&&c| c).count() + d.split.iter().filter(|&&s| s).count();
    assert_eq!(added, 10, "the budget allows exactly 10 more");
    let (mut p, mut m, mut v) = (host.clone(), host.clone(), host.clone());
    densify::apply(&mut p, &mut m, &mut v, &d, &mut rng);
    assert!(p.len() <= cfg.max_gaussians);
}

#[test]
fn the_geometry_stage_adds_depth_normal_and_multiview_terms() {
    // 16 views on the ring: neighbours 22.5° apart, within the nearest-view thresholds.
    let data = dataset(16);
    let cfg = TrainConfig { geometry_from_iter: 60, plane_from_iter: 60, ..config(100) };
    let mut t = Trainer::new(common::gpu(), data.clone(), cfg).unwrap();
    let mut reports = vec![];
    for _ in 0..100 {
        reports.push(t.step().unwrap());
    }
    assert!(
        reports[..60].iter().all(|r| r.plane == 0.0 && r.depth_normal == 0.0 && r.multiview == 0.0),
        "bootstrap: no L_plane / L_dn / L_mv"
    );
    assert!(reports[60..].iter().all(|r| r.plane > 0.0), "L_plane after the bootstrap");
    assert!(reports[60..].iter().all(|r| r.depth_normal > 0.0), "L_dn after the bootstrap");
    let with_mv = reports[60..].iter().filter(|r| r.multiview > 0.0).count();
    assert!(with_mv > 30, "L_mv after the bootstrap: only {with_mv} of 40 iterations");
    assert!(psnr(&t, &data) > 18.0);
}

#[test]
fn the_material_stage_shades_learns_the_light_and_resumes_bit_identically() {
    let data = dataset(16);
    let cfg = TrainConfig { geometry_from_iter: 30, material_from_iter: 30, envmap_resolution: 16, ..config(90) };
    let mut a = Trainer::new(common::gpu(), data.clone(), cfg.clone()).unwrap();
    let light_before = a.environment(32).unwrap().unwrap();
    let mut reports: Vec<_> = (0..30).map(|_| a.step().unwrap()).collect();
    let bootstrap = a.host_params().unwrap();
    reports.extend((0..30).map(|_| a.step().unwrap()));
    let dir = std::env::temp_dir().join(format!("gs2m-materials-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.ckpt");
    a.save_checkpoint(&path).unwrap();
    let mut b = Trainer::resume(common::gpu(), data.clone(), cfg, &path).unwrap();
    for _ in 0..30 {
        let (x, y) = (a.step().unwrap(), b.step().unwrap());
        assert_eq!(x, y, "a resumed material run must continue bit-identically");
        reports.push(x);
    }
    assert_eq!(a.checkpoint().unwrap(), b.checkpoint().unwrap());
    std::fs::remove_dir_all(&dir).unwrap();

    assert!(reports[..30].iter().all(|r| r.roughness == 0.0 && r.smoothness == 0.0), "bootstrap: no material terms");
    assert!(reports[30..].iter().all(|r| r.smoothness > 0.0 && r.loss.is_finite()), "L_tv / L_sm in the stage");
    let with_ro = reports[30..].iter().filter(|r| r.roughness != 0.0).count();
    assert!(with_ro > 50, "L_ro ran in only {with_ro} of 60 material iterations");
    let early: f32 = reports[30..40].iter().map(|r| r.l1).sum();
    let late: f32 = reports[80..].iter().map(|r| r.l1).sum();
    assert!(late < 0.8 * early, "the PBR image must fit the views: L1 {early} -> {late} (sum of 10)");
    assert_ne!(a.environment(32).unwrap().unwrap(), light_before, "the environment must learn");

    let (g, maps) = a.render(&data.views[0].camera, None, None).unwrap();
    let m = maps.expect("a material run renders material maps");
    let px = g.width * g.height;
    assert_eq!((m.albedo.len(), m.roughness.len(), m.pbr.len(), m.specular.len()), (3 * px, px, 3 * px, 3 * px));
    assert!(m.pbr.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(m
        .metallic
        .iter()
        .zip(&m.roughness)
        .zip(&g.alpha)
        .all(|((mt, r), al)| (mt - (1.0 - r).clamp(0.0, 1.0) * al).abs() < 1e-6));
    let hp = a.host_params().unwrap();
    assert!(hp.groups[7].iter().any(|&r| r != 1.0), "L_ro must move the roughness");
    // Albedo and roughness train only in the material stage, the SH colour only before it: every
    // Gaussian's SH is one of the bootstrap's (densification copies rows, Adam skips the groups).
    assert!(bootstrap.groups[6..8].iter().flatten().all(|&x| x == 1.0), "bootstrap: materials untouched");
    let sh_rows = |p: &HostParams| -> std::collections::HashSet<Vec<u32>> {
        let (dc, rest) = (&p.groups[4], &p.groups[5]);
        (0..p.len())
            .map(|i| [&dc[3 * i..3 * i + 3], &rest[45 * i..45 * i + 45]].concat().iter().map(|x| x.to_bits()).collect())
            .collect()
    };
    assert!(sh_rows(&hp).is_subset(&sh_rows(&bootstrap)), "the material stage must not move the SH colour");
}

#[test]
fn pbr_gradients_reach_the_normals_and_roughness_only_when_asked() {
    // Without L_ro (and L_sm off by default) the method leaves the roughness at its initial logit:
    // the shading detaches it. The two options let L_pbr reach it and the normals (rotations).
    let data = dataset(16);
    let base = TrainConfig {
        geometry_from_iter: 20,
        material_from_iter: 20,
        envmap_resolution: 16,
        lambda_ro: 0.0,
        ..config(40)
    };
    let run = |cfg: TrainConfig| {
        let mut t = Trainer::new(common::gpu(), data.clone(), cfg).unwrap();
        let reports: Vec<_> = (0..40).map(|_| t.step().unwrap()).collect();
        (reports, t.host_params().unwrap())
    };
    let (off_reports, off) = run(base.clone());
    let (normal_reports, normal) = run(TrainConfig { pbr_normal_grad: true, ..base.clone() });
    let (_, rough) = run(TrainConfig { pbr_roughness_grad: true, ..base });
    assert_eq!(off_reports[..20], normal_reports[..20], "the options change nothing before the material stage");
    assert!(off.groups[7].iter().all(|&r| r == 1.0), "detached: the roughness must not move");
    assert!(normal.groups[7].iter().all(|&r| r == 1.0), "pbr_normal_grad alone leaves the roughness");
    assert_ne!(off.groups[1], normal.groups[1], "pbr_normal_grad: L_pbr must move the rotations");
    assert!(rough.groups[7].iter().any(|&r| r != 1.0), "pbr_roughness_grad: L_pbr must move the roughness");
    assert!(normal_reports.iter().all(|r| r.loss.is_finite()));
}

#[test]
fn a_learned_metallic_trains_shades_and_resumes_bit_identically() {
    // The metallic is a fifth feature taught by L_pbr; GS-2M's rule (1 − R) leaves it untouched.
    let data = dataset(16);
    let rule = TrainConfig { geometry_from_iter: 20, material_from_iter: 20, envmap_resolution: 16, ..config(50) };
    let learned = TrainConfig { learn_metallic: true, ..rule.clone() };
    let run = |cfg: &TrainConfig, steps: usize| {
        let mut t = Trainer::new(common::gpu(), data.clone(), cfg.clone()).unwrap();
        let reports: Vec<_> = (0..steps).map(|_| t.step().unwrap()).collect();
        (t, reports)
    };
    let (r, rule_reports) = run(&rule, 40);
    let (mut a, reports) = run(&learned, 40);
    assert_eq!(rule_reports[..20], reports[..20], "nothing changes before the material stage");
    assert_ne!(rule_reports[20..], reports[20..], "the learned metallic shades differently");
    assert!(r.host_params().unwrap().groups[8].iter().all(|&m| m == 0.0), "the rule leaves the metallic");
    let hp = a.host_params().unwrap();
    assert!(hp.groups[8].iter().any(|&m| m != 0.0), "L_pbr must move a learned metallic");
    assert!(reports.iter().all(|r| r.loss.is_finite()));

    let (g, maps) = a.render(&data.views[0].camera, None, None).unwrap();
    let m = maps.expect("material maps");
    assert_eq!(g.features.len(), 5 * g.width * g.height, "albedo, roughness, metallic");
    for (px, (mt, f)) in m.metallic.iter().zip(g.features.chunks_exact(5)).enumerate() {
        assert_eq!(*mt, f[4].clamp(0.0, 1.0), "pixel {px}: the maps show the learned metallic");
    }

    let dir = std::env::temp_dir().join(format!("gs2m-metallic-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.ckpt");
    a.save_checkpoint(&path).unwrap();
    let mut b = Trainer::resume(common::gpu(), data.clone(), learned, &path).unwrap();
    for _ in 0..10 {
        assert_eq!(a.step().unwrap(), b.step().unwrap(), "a resumed run continues bit-identically");
    }
    assert_eq!(a.checkpoint().unwrap(), b.checkpoint().unwrap());
    let splats = dir.join("splats.ply");
    a.export_splats(&splats).unwrap();
    assert_eq!(read_splats(&splats).unwrap().groups[8], a.host_params().unwrap().groups[8]);
    std::fs::remove_dir_all(&dir).unwrap();

    let no_materials = TrainConfig { learn_metallic: true, materials: false, ..config(10) };
    let err = Trainer::new(common::gpu(), data, no_materials).err().expect("learn_metallic needs materials");
    assert!(err.to_string().contains("material stage"), "{err}");
}

#[test]
fn a_profiled_run_times_every_stage_and_trains_identically() {
    let data = dataset(16);
    let cfg =
        TrainConfig { geometry_from_iter: 10, plane_from_iter: 3, densify_from: 5, densify_every: 10, ..config(25) };
    let ctx = Arc::new(GpuContext::new_profiled(&AdapterChoice::resolve(None)).unwrap());
    let mut profiled = Trainer::new(ctx, data.clone(), cfg.clone()).unwrap();
    let mut plain = Trainer::new(common::gpu(), data, cfg.clone()).unwrap();
    assert!(plain.last_profile().is_empty());
    for it in 1..=25 {
        let start = Instant::now();
        let report = profiled.step().unwrap();
        let wall = start.elapsed().as_secs_f64() * 1e3;
        assert_eq!(report, plain.step().unwrap(), "timestamps must not change the run (iteration {it})");
        let p = profiled.last_profile();
        let has = |label: &str| p.iter().any(|(l, ms)| l == label && *ms > 0.0);
        for label in ["activate", "project", "sort_pairs", "rasterize", "rasterize_backward", "ssim_map", "adam_step"] {
            assert!(has(label), "iteration {it}: no positive '{label}' in {p:?}");
        }
        assert_eq!(has("dn_forward"), it > cfg.geometry_from_iter, "iteration {it}: L_dn passes");
        assert_eq!(has("plane_partials"), it > cfg.plane_from_iter, "iteration {it}: L_plane passes");
        assert_eq!(report.plane > 0.0, it > cfg.plane_from_iter, "iteration {it}: L_plane's value");
        assert_eq!(has(REFINE), cfg.densifies_at(it), "iteration {it}: the refinement's time");
        let sum: f64 = p.iter().map(|(_, ms)| ms).sum();
        assert!(p.iter().all(|(_, ms)| *ms >= 0.0) && sum <= wall, "iteration {it}: {sum} ms of passes in {wall} ms");
    }
}
