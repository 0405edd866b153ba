//! The renderer on the GPU path users run, stage by stage, against the f64 reference.
//!
//! Each stage is fed the GPU's own output of the stage before (converted to f64), so a mismatch
//! points at one kernel: project vs `reference::project`, bin + sort vs `reference::tile_lists`
//! (exact integers), rasterize vs `reference::rasterize`, the backward vs the reference's
//! analytic backward (which `tests/reference.rs` checks against finite differences).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gs2m_core::gpu::{shaders, GpuContext};
use gs2m_core::reference as r;
use gs2m_core::render::params::{GEOM_CHANNELS, SPLAT_STRIDE, V_SPLAT_STRIDE};
use gs2m_core::render::{
    self, Camera, GBuffer, GBufferGrads, GaussianBuffers, RenderOptions, RenderState, SplatGrads, Splats,
};

/// Image sizes that are not multiples of the 16-pixel tile.
const SIZES: [(usize, usize); 2] = [(77, 53), (130, 97)];

/// A seeded scene, rounded to f32 so both sides start from identical inputs.
struct Case {
    cam: r::Camera,
    scene: r::Gaussians,
    opts: r::RenderOptions,
    means: Vec<f32>,
    quats: Vec<f32>,
    scales: Vec<f32>,
    opacities: Vec<f32>,
    colors: Vec<f32>,
    features: Vec<f32>,
}

fn f32s(v: impl IntoIterator<Item = f64>) -> Vec<f32> {
    v.into_iter().map(|x| x as f32).collect()
}

fn round(v: &mut [f64]) {
    v.iter_mut().for_each(|x| *x = *x as f32 as f64);
}

impl Case {
    fn new(
        seed: u64,
        (w, h): (usize, usize),
        n: usize,
        features: usize,
        sh: Option<u32>,
        background: Option<[f64; 3]>,
    ) -> Self {
        let mut cam = r::look_at_camera([0.3, -0.4, -4.0], [0.0, 0.0, 0.0], w, h, 0.9 * w as f64);
        cam.viewmat.iter_mut().for_each(|row| round(row));
        cam.k.iter_mut().for_each(|row| round(row));
        let mut scene = r::random_scene(seed, n, features, sh, &cam);
        scene.means.iter_mut().for_each(|m| round(m));
        scene.quats.iter_mut().for_each(|q| round(q));
        scene.scales.iter_mut().for_each(|s| round(s));
        round(&mut scene.opacities);
        round(&mut scene.colors);
        round(&mut scene.features);
        let opts = r::RenderOptions { background: background.unwrap_or([0.0; 3]), ..Default::default() };
        Self {
            means: f32s(scene.means.iter().flatten().copied()),
            quats: f32s(scene.quats.iter().flatten().copied()),
            scales: f32s(scene.scales.iter().flatten().copied()),
            opacities: f32s(scene.opacities.iter().copied()),
            colors: f32s(scene.colors.iter().copied()),
            features: f32s(scene.features.iter().copied()),
            cam,
            scene,
            opts,
        }
    }

    fn splats(&self) -> Splats<'_> {
        Splats {
            means: &self.means,
            quats: &self.quats,
            scales: &self.scales,
            opacities: &self.opacities,
            colors: &self.colors,
            num_coeffs: self.scene.num_coeffs,
            sh_degree: self.scene.sh_degree,
            features: &self.features,
            num_features: self.scene.num_features,
        }
    }

    fn camera(&self) -> Camera {
        Camera {
            viewmat: self.cam.viewmat.map(|row| row.map(|v| v as f32)),
            k: self.cam.k.map(|row| row.map(|v| v as f32)),
            width: self.cam.width as u32,
            height: self.cam.height as u32,
        }
    }

    fn options(&self) -> RenderOptions {
        let bg = self.opts.background;
        RenderOptions { background: (bg != [0.0; 3]).then(|| bg.map(|v| v as f32)), ..Default::default() }
    }

    fn render(&self, ctx: &GpuContext) -> (GaussianBuffers, RenderState) {
        let g = GaussianBuffers::upload(ctx, &self.splats()).unwrap();
        let state = render::render(ctx, &g, &self.camera(), &self.options()).unwrap();
        (g, state)
    }

    /// The GPU's projection, as reference `Projected` records.
    fn gpu_projected(&self, ctx: &GpuContext, state: &RenderState) -> Vec<r::Projected> {
        let n = self.scene.opacities.len();
        let f = self.scene.num_features;
        let splats: Vec<f32> = ctx.read(&state.splats, n * SPLAT_STRIDE).unwrap();
        let channels: Vec<f32> = ctx.read(&state.channels, n * GEOM_CHANNELS).unwrap();
        let [tx, ty] = [self.cam.width.div_ceil(16) as f64, self.cam.height.div_ceil(16) as f64];
        (0..n)
            .map(|i| {
                let s = &splats[i * SPLAT_STRIDE..(i + 1) * SPLAT_STRIDE];
                let radius = s[7] as u32;
                let m = [s[0] as f64, s[1] as f64];
                let rf = s[7] as f64;
                let rect = if radius == 0 {
                    [0; 4]
                } else {
                    let lo = |v: f64, t: f64| ((v - rf) / 16.0).floor().clamp(0.0, t) as u32;
                    let hi = |v: f64, t: f64| (((v + rf) / 16.0).floor() + 1.0).clamp(0.0, t) as u32;
                    [lo(m[0], tx), lo(m[1], ty), hi(m[0], tx), hi(m[1], ty)]
                };
                let mut ch: Vec<f64> =
                    channels[i * GEOM_CHANNELS..(i + 1) * GEOM_CHANNELS].iter().map(|&v| v as f64).collect();
                ch.extend(self.scene.features[i * f..(i + 1) * f].iter());
                r::Projected {
                    mean2d: m,
                    conic: [s[2] as f64, s[3] as f64, s[4] as f64],
                    depth: s[6] as f64,
                    radius,
                    rect,
                    opacity: s[5] as f64,
                    channels: ch,
                }
            })
            .collect()
    }
}

/// Largest |a − b| / (|b| + floor) over a slice, with its index.
fn worst(a: &[f64], b: &[f64], floor: f64) -> (f64, usize) {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).enumerate().fold((0.0, 0), |acc, (i, (x, y))| {
        let e = (x - y).abs() / (y.abs() + floor);
        if e > acc.0 {
            (e, i)
        } else {
            acc
        }
    })
}

fn assert_close(what: &str, gpu: &[f64], reference: &[f64], tol: f64, floor: f64) {
    let (e, i) = worst(gpu, reference, floor);
    assert!(e <= tol, "{what}: worst relative error {e:.3e} at {i}: gpu {} vs reference {}", gpu[i], reference[i]);
}

/// ‖a − b‖ / ‖b‖ over a whole gradient array: robust to the rare pixel where an f32 threshold
/// decision (1/255 skip, T stop) flips against the f64 reference.
fn assert_norm_close(what: &str, gpu: &[f64], reference: &[f64], tol: f64) {
    assert_eq!(gpu.len(), reference.len(), "{what}: length mismatch");
    let diff: f64 = gpu.iter().zip(reference).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
    let norm: f64 = reference.iter().map(|b| b * b).sum::<f64>().sqrt();
    assert!(norm > 0.0, "{what}: the reference gradient is zero, the test would prove nothing");
    assert!(diff <= tol * norm, "{what}: relative error {:.3e} (norm {norm:.3e})", diff / norm);
}

fn d(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

#[test]
fn method_constants_match_common_wgsl() {
    use gs2m_core::render::params::*;
    let find = |name: &str| -> f64 {
        let line = shaders::COMMON.lines().find(|l| l.starts_with(&format!("const {name}:"))).expect(name);
        line.split('=').nth(1).unwrap().split(';').next().unwrap().trim().trim_end_matches('u').parse().unwrap()
    };
    // WGSL literals are f32: compare at f32 precision.
    let f = |name: &str| find(name) as f32;
    assert_eq!(f("TILE_SIZE"), TILE_SIZE as f32);
    assert_eq!(f("ALPHA_MIN"), ALPHA_MIN);
    assert_eq!(f("ALPHA_MAX"), ALPHA_MAX);
    assert_eq!(f("T_MIN"), T_MIN);
    assert_eq!(f("COV_BLUR"), COV_BLUR);
    assert_eq!(f("SPLAT_STRIDE"), SPLAT_STRIDE as f32);
    assert_eq!(f("GEOM_CHANNELS"), GEOM_CHANNELS as f32);
    assert_eq!(f("V_SPLAT_STRIDE"), V_SPLAT_STRIDE as f32);
    assert_eq!(f("TILE_HIT_SLACK"), r::rasterize::TILE_HIT_SLACK as f32);
}

#[test]
fn project_matches_reference() {
    let ctx = common::gpu();
    for (k, size) in SIZES.into_iter().enumerate() {
        for sh in [None, Some(0), Some(1), Some(3)] {
            let case = Case::new(10 + k as u64, size, 60, 0, sh, None);
            let (_, state) = case.render(&ctx);
            let gpu = case.gpu_projected(&ctx, &state);
            let reference = r::project(&case.scene, &case.cam, &case.opts);
            let visible = reference.iter().filter(|p| p.radius > 0).count();
            assert!(visible > 30, "too few visible Gaussians ({visible}) for a meaningful test");
            for (i, (g, q)) in gpu.iter().zip(&reference).enumerate() {
                assert!(
                    (g.radius as i64 - q.radius as i64).abs() <= 1,
                    "Gaussian {i}: radius {} vs {}",
                    g.radius,
                    q.radius
                );
                if q.radius == 0 || g.radius == 0 {
                    continue;
                }
                let what = format!("Gaussian {i} ({size:?}, sh {sh:?})");
                assert_close(&format!("{what} mean2d"), &g.mean2d, &q.mean2d, 1e-4, 1.0);
                assert_close(&format!("{what} conic"), &g.conic, &q.conic, 2e-3, 1e-3);
                // Camera z of Gaussians near the near plane carries the f32 rounding of R·μ + t.
                assert_close(&format!("{what} depth"), &[g.depth], &[q.depth], 1e-5, 0.1);
                assert_close(&format!("{what} opacity"), &[g.opacity], &[q.opacity], 1e-6, 1e-3);
                assert_close(&format!("{what} channels"), &g.channels, &q.channels, 1e-4, 1e-2);
            }
        }
    }
}

fn gpu_tile_lists(ctx: &GpuContext, state: &RenderState, tiles: usize) -> Vec<Vec<u32>> {
    let n = state.num_intersections as usize;
    let ranges: Vec<u32> = ctx.read(&state.tile_ranges, 2 * tiles).unwrap();
    let slots: Vec<u32> = ctx.read(&state.sorted_slots, n).unwrap();
    let gid: Vec<u32> = ctx.read(&state.gid_from_slot, n).unwrap();
    (0..tiles).map(|t| (ranges[2 * t]..ranges[2 * t + 1]).map(|i| gid[slots[i as usize] as usize]).collect()).collect()
}

#[test]
fn bin_and_sort_give_the_reference_tile_lists_exactly() {
    let ctx = common::gpu();
    for (k, size) in SIZES.into_iter().enumerate() {
        let case = Case::new(20 + k as u64, size, 300, 0, None, None);
        let (_, state) = case.render(&ctx);
        let projected = case.gpu_projected(&ctx, &state);
        let expected = r::tile_lists(&projected, &case.cam);
        let total: usize = expected.iter().map(Vec::len).sum();
        let rects: usize = projected.iter().map(|p| ((p.rect[2] - p.rect[0]) * (p.rect[3] - p.rect[1])) as usize).sum();
        assert!(total > 300, "the scene must produce many intersections");
        assert!(total < rects, "the tile test must drop some of the {rects} rectangle tiles (kept {total})");
        let got = gpu_tile_lists(&ctx, &state, expected.len());
        assert_eq!(state.num_intersections as usize, got.iter().map(Vec::len).sum::<usize>(), "intersection count");
        // f32 and f64 may round apart only where the tile test's margin is ≈ 0 (no pixel of the
        // tile reaches ALPHA_MIN there either way); everything else must match exactly.
        let (tiles_x, _) = case.cam.tiles();
        for (t, (g, e)) in got.iter().zip(&expected).enumerate() {
            let firm = |l: &Vec<u32>| -> Vec<u32> {
                let m = |id: u32| r::rasterize::tile_hit_margin(&projected[id as usize], t % tiles_x, t / tiles_x);
                l.iter().copied().filter(|&id| m(id).abs() > 1e-3).collect()
            };
            assert_eq!(firm(g), firm(e), "tile {t}");
        }
    }
}

fn compare_gbuffer(what: &str, gpu: &GBuffer, reference: &r::GBuffer) {
    assert_close(&format!("{what} color"), &d(&gpu.color), &reference.color, 2e-4, 1e-2);
    assert_close(&format!("{what} alpha"), &d(&gpu.alpha), &reference.alpha, 2e-4, 1e-2);
    assert_close(&format!("{what} normal"), &d(&gpu.normal), &reference.normal, 2e-4, 1e-2);
    assert_close(&format!("{what} distance"), &d(&gpu.distance), &reference.distance, 2e-4, 1e-1);
    assert_close(&format!("{what} features"), &d(&gpu.features), &reference.features, 2e-4, 1e-2);
    // Depth divides by the blended normal's dot with the ray: compare where the pixel is covered.
    let covered: Vec<usize> = (0..reference.alpha.len()).filter(|&i| reference.alpha[i] > 0.2).collect();
    let pick = |v: &[f64]| covered.iter().map(|&i| v[i]).collect::<Vec<_>>();
    assert_close(&format!("{what} depth"), &pick(&d(&gpu.depth)), &pick(&reference.depth), 1e-3, 1e-1);
    let observe: Vec<f64> = reference.observe.iter().map(|&v| v as f64).collect();
    assert_close(
        &format!("{what} visible"),
        &d(&gpu.visible.iter().map(|&v| v as f32).collect::<Vec<_>>()),
        &observe,
        0.05,
        2.0,
    );
}

#[test]
fn rasterize_matches_reference() {
    let ctx = common::gpu();
    for (k, size) in SIZES.into_iter().enumerate() {
        for (features, bg) in [(0, None), (3, Some([0.2, 0.5, 0.9])), (8, None)] {
            let case = Case::new(30 + k as u64, size, 200, features, Some(2), bg);
            let (_, state) = case.render(&ctx);
            let gpu = GBuffer::read(&ctx, &state).unwrap();
            let reference = r::rasterize(&case.gpu_projected(&ctx, &state), &case.cam, &case.opts);
            assert!(reference.alpha.iter().filter(|&&a| a > 0.5).count() > 500, "the scene must cover the image");
            compare_gbuffer(&format!("{size:?} F={features}"), &gpu, &reference);
        }
    }
}

fn grads_of(
    ctx: &GpuContext,
    case: &Case,
    v: &r::GBufferGrads,
) -> (GaussianBuffers, RenderState, SplatGrads, Vec<f32>) {
    let (g, state) = case.render(ctx);
    let grads = GBufferGrads {
        color: f32s(v.color.iter().copied()),
        alpha: f32s(v.alpha.iter().copied()),
        depth: f32s(v.depth.iter().copied()),
        normal: f32s(v.normal.iter().copied()),
        distance: f32s(v.distance.iter().copied()),
        features: f32s(v.features.iter().copied()),
    };
    let packed = grads.pack(case.cam.width * case.cam.height, case.scene.num_features).unwrap();
    let v_gbuffer = ctx.buffer_from("v_gbuffer", &packed).unwrap();
    let out = render::render_backward(ctx, &g, &state, &v_gbuffer).unwrap();
    let v_splats: Vec<f32> = ctx.read(&out.v_splats, case.scene.opacities.len() * V_SPLAT_STRIDE).unwrap();
    let host = SplatGrads::read(ctx, &g, &out).unwrap();
    (g, state, host, v_splats)
}

/// Cotangents on every map, with depth's only where it is well defined (covered pixels).
fn cotangents(case: &Case, seed: u64) -> r::GBufferGrads {
    let reference = r::render(&case.scene, &case.cam, &case.opts);
    let mut v = r::random_grads(seed, &reference);
    for (i, a) in reference.alpha.iter().enumerate() {
        if *a < 0.2 {
            v.depth[i] = 0.0;
        }
    }
    v
}

/// Both tile kernels of the backward (the default device's, per pixel with subgroup sums where
/// the adapter has them, as lavapipe does; and the core-WGSL one) against the reference.
#[test]
fn rasterize_backward_matches_reference() {
    for ((k, size), (path, ctx)) in SIZES.into_iter().enumerate().flat_map(|s| common::both_paths().map(|p| (s, p))) {
        for features in [0, 4] {
            let case = Case::new(40 + k as u64, size, 120, features, None, Some([0.3, 0.1, 0.7]));
            let v = cotangents(&case, 7);
            let (_, state, host, v_splats) = grads_of(&ctx, &case, &v);
            let projected = case.gpu_projected(&ctx, &state);
            let expected = r::rasterize_backward(&projected, &case.cam, &case.opts, &v);
            let what = format!("{path} {size:?} F={features}");
            let col = |stride: usize, range: std::ops::Range<usize>| -> Vec<f64> {
                v_splats.chunks_exact(stride).flat_map(|c| c[range.clone()].iter().map(|&x| x as f64)).collect()
            };
            let exp =
                |f: &dyn Fn(&r::ProjectedGrads) -> Vec<f64>| -> Vec<f64> { expected.iter().flat_map(f).collect() };
            assert_norm_close(
                &format!("{what} v_mean2d"),
                &col(V_SPLAT_STRIDE, 0..2),
                &exp(&|g| g.mean2d.to_vec()),
                2e-3,
            );
            assert_norm_close(
                &format!("{what} v_conic"),
                &col(V_SPLAT_STRIDE, 2..5),
                &exp(&|g| g.conic.to_vec()),
                2e-3,
            );
            assert_norm_close(
                &format!("{what} v_opacity"),
                &col(V_SPLAT_STRIDE, 5..6),
                &exp(&|g| vec![g.opacity]),
                2e-3,
            );
            assert_norm_close(
                &format!("{what} v_mean2d_abs"),
                &col(V_SPLAT_STRIDE, 6..8),
                &exp(&|g| g.mean2d_abs.to_vec()),
                2e-3,
            );
            assert_norm_close(
                &format!("{what} v_channels"),
                &col(V_SPLAT_STRIDE, 8..15),
                &exp(&|g| g.channels[..7].to_vec()),
                2e-3,
            );
            if features > 0 {
                assert_norm_close(
                    &format!("{what} v_features"),
                    &d(&host.features),
                    &exp(&|g| g.channels[7..].to_vec()),
                    2e-3,
                );
            }
        }
    }
}

/// Opaque, overlapping Gaussians stop most pixels early (T < T_MIN): the rasterizer's per-pixel
/// stop, its tile-wide done count and the replay counts the backward reads must all agree with
/// the reference, whichever of an invocation's pixels stops first.
#[test]
fn opaque_scene_stops_blending_like_the_reference() {
    let ctx = common::gpu();
    let mut case = Case::new(50, (77, 53), 400, 4, None, None);
    case.scene.opacities.iter_mut().for_each(|o| *o = 0.95);
    case.opacities = f32s(case.scene.opacities.iter().copied());
    let (_, state) = case.render(&ctx);
    let reference = r::rasterize(&case.gpu_projected(&ctx, &state), &case.cam, &case.opts);
    // The replay count (last G-buffer channel) is below the tile's list length where a pixel stopped.
    let (w, h) = (case.cam.width, case.cam.height);
    let stride = GEOM_CHANNELS + 4 + 3;
    let raw: Vec<f32> = ctx.read(&state.gbuffer, w * h * stride).unwrap();
    let ranges: Vec<u32> = ctx.read_all(&state.tile_ranges).unwrap();
    let stopped = (0..w * h)
        .filter(|&i| {
            let tile = (i / w / 16) * w.div_ceil(16) + (i % w) / 16;
            raw[i * stride + stride - 1].to_bits() < ranges[2 * tile + 1] - ranges[2 * tile]
        })
        .count();
    assert!(stopped * 3 > w * h, "only {stopped} pixels stop early");
    compare_gbuffer("opaque", &GBuffer::read(&ctx, &state).unwrap(), &reference);
    let v = cotangents(&case, 9);
    // Both tile kernels stop where every pixel of a tile has (the tile's longest replay count).
    for (path, ctx) in common::both_paths() {
        let (_, state, host, v_splats) = grads_of(&ctx, &case, &v);
        let expected = r::rasterize_backward(&case.gpu_projected(&ctx, &state), &case.cam, &case.opts, &v);
        let col = |range: std::ops::Range<usize>| -> Vec<f64> {
            v_splats.chunks_exact(V_SPLAT_STRIDE).flat_map(|c| c[range.clone()].iter().map(|&x| x as f64)).collect()
        };
        let opacity: Vec<f64> = expected.iter().map(|g| g.opacity).collect();
        assert_norm_close(&format!("{path} opaque v_opacity"), &col(5..6), &opacity, 2e-3);
        let conic: Vec<f64> = expected.iter().flat_map(|g| g.conic).collect();
        assert_norm_close(&format!("{path} opaque v_conic"), &col(2..5), &conic, 2e-3);
        let features: Vec<f64> = expected.iter().flat_map(|g| g.channels[7..].to_vec()).collect();
        assert_norm_close(&format!("{path} opaque v_features"), &d(&host.features), &features, 2e-3);
    }
}

/// The subgroup backward sums a splat's pixels in another order than the core kernel: the two
/// agree to f32 rounding, and each gives the same bits run to run (for one subgroup size).
#[test]
fn the_subgroup_backward_agrees_with_the_core_one_and_repeats_its_bits() {
    let case = Case::new(61, SIZES[1], 300, 4, None, Some([0.2, 0.5, 0.1]));
    let v = cotangents(&case, 13);
    let [(_, default), (_, portable)] = common::both_paths();
    let run = |ctx: &GpuContext| grads_of(ctx, &case, &v).3;
    let (first, core) = (run(&default), run(&portable));
    assert_eq!(first, run(&default), "the default backward changed bits between two runs");
    assert_eq!(core, run(&portable), "the core backward changed bits between two runs");
    let err = first.iter().zip(&core).map(|(a, b)| f64::from(a - b).powi(2)).sum::<f64>().sqrt();
    let norm = core.iter().map(|b| f64::from(*b).powi(2)).sum::<f64>().sqrt();
    assert!(err <= 1e-5 * norm, "subgroup vs core: |Δ| {err:e} against |core| {norm:e}");
    if default.subgroup_min_size.is_some() {
        assert_ne!(first, core, "the default device ran the core kernel, not the subgroup one");
    }
}

#[test]
fn render_backward_matches_reference_for_every_input() {
    let ctx = common::gpu();
    for (k, sh) in [None, Some(1), Some(3)].into_iter().enumerate() {
        let size = SIZES[k % 2];
        let case = Case::new(50 + k as u64, size, 100, 2, sh, None);
        let v = cotangents(&case, 11);
        let (_, _, g, _) = grads_of(&ctx, &case, &v);
        let e = r::render_backward(&case.scene, &case.cam, &case.opts, &v);
        let what = format!("{size:?} sh {sh:?}");
        assert_norm_close(
            &format!("{what} means"),
            &d(&g.means),
            &e.means.iter().flatten().copied().collect::<Vec<_>>(),
            3e-3,
        );
        assert_norm_close(
            &format!("{what} quats"),
            &d(&g.quats),
            &e.quats.iter().flatten().copied().collect::<Vec<_>>(),
            3e-3,
        );
        assert_norm_close(
            &format!("{what} scales"),
            &d(&g.scales),
            &e.scales.iter().flatten().copied().collect::<Vec<_>>(),
            3e-3,
        );
        assert_norm_close(&format!("{what} opacities"), &d(&g.opacities), &e.opacities, 3e-3);
        assert_norm_close(&format!("{what} colors"), &d(&g.colors), &e.colors, 3e-3);
        assert_norm_close(&format!("{what} features"), &d(&g.features), &e.features, 3e-3);
        assert_norm_close(
            &format!("{what} means2d"),
            &d(&g.means2d),
            &e.means2d.iter().flatten().copied().collect::<Vec<_>>(),
            3e-3,
        );
    }
}

#[test]
fn render_and_backward_are_bit_deterministic() {
    let ctx = common::gpu();
    let case = Case::new(60, SIZES[1], 400, 3, Some(3), Some([0.1, 0.2, 0.3]));
    let v = cotangents(&case, 3);
    let (_, s1, g1, _) = grads_of(&ctx, &case, &v);
    let (_, s2, g2, _) = grads_of(&ctx, &case, &v);
    let b1 = GBuffer::read(&ctx, &s1).unwrap();
    let b2 = GBuffer::read(&ctx, &s2).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&b1.color), bits(&b2.color));
    assert_eq!(bits(&b1.depth), bits(&b2.depth));
    for (a, b) in [
        (&g1.means, &g2.means),
        (&g1.quats, &g2.quats),
        (&g1.scales, &g2.scales),
        (&g1.colors, &g2.colors),
        (&g1.opacities, &g2.opacities),
    ] {
        assert_eq!(bits(a), bits(b));
    }
}

#[test]
fn culled_gaussians_do_not_change_the_image() {
    let ctx = common::gpu();
    let case = Case::new(70, SIZES[0], 80, 0, None, None);
    let base = GBuffer::read(&ctx, &case.render(&ctx).1).unwrap();
    // The same scene with Gaussians behind the camera and beyond the far plane appended.
    let mut more = Case::new(70, SIZES[0], 80, 0, None, None);
    let v = more.cam.viewmat;
    let c = -glam::DVec3::new(
        v[0][0] * v[0][3] + v[1][0] * v[1][3] + v[2][0] * v[2][3],
        v[0][1] * v[0][3] + v[1][1] * v[1][3] + v[2][1] * v[2][3],
        v[0][2] * v[0][3] + v[1][2] * v[1][3] + v[2][2] * v[2][3],
    );
    for (k, p) in [c * 2.0, c * 1.5, c + glam::DVec3::splat(1e11)].into_iter().enumerate() {
        more.means.extend(p.to_array().map(|v| v as f32));
        more.quats.extend([1.0, 0.1 * k as f32, 0.0, 0.0]);
        more.scales.extend([0.5; 3]);
        more.opacities.push(0.9);
        more.colors.extend([1.0; 3]);
    }
    let out = GBuffer::read(&ctx, &more.render(&ctx).1).unwrap();
    assert_eq!(base.color, out.color);
    assert_eq!(&out.radii[80..], &[0, 0, 0]);
}

#[test]
fn skipping_the_visibility_counts_changes_nothing_else() {
    let ctx = common::gpu();
    let case = Case::new(71, SIZES[1], 300, 2, None, None);
    let (g, counted) = case.render(&ctx);
    let opts = RenderOptions { observe: false, ..case.options() };
    let skipped = render::render(&ctx, &g, &case.camera(), &opts).unwrap();
    let (a, b) = (GBuffer::read(&ctx, &counted).unwrap(), GBuffer::read(&ctx, &skipped).unwrap());
    assert!(a.visible.iter().any(|&v| v > 0), "the scene must have visible Gaussians");
    assert!(b.visible.iter().all(|&v| v == 0), "observe = false leaves the counts at zero");
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (x, y) in [(&a.color, &b.color), (&a.depth, &b.depth), (&a.alpha, &b.alpha), (&a.features, &b.features)] {
        assert_eq!(bits(x), bits(y));
    }
}

/// The first-surface depth against the reference's at two opacities, everything else the same
/// bits as the plane-depth render; it differs from the plane depth where the blend has layers.
#[test]
fn the_first_surface_depth_matches_the_reference() {
    let ctx = common::gpu();
    for (k, q) in [0.3f32, 0.5].into_iter().enumerate() {
        let case = Case::new(90 + k as u64, SIZES[k], 300, 3, Some(1), None);
        let (g, plane) = case.render(&ctx);
        let opts = RenderOptions { first_surface: Some(q), ..case.options() };
        let state = render::render(&ctx, &g, &case.camera(), &opts).unwrap();
        let (a, b) = (GBuffer::read(&ctx, &plane).unwrap(), GBuffer::read(&ctx, &state).unwrap());
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.color), bits(&b.color));
        assert_eq!(bits(&a.alpha), bits(&b.alpha));
        let ropts = r::RenderOptions { first_surface: Some(f64::from(q)), ..case.opts.clone() };
        let reference = r::rasterize(&case.gpu_projected(&ctx, &state), &case.cam, &ropts);
        // At most 1 in 200 pixels may differ: a splat whose blend lands within rounding of
        // T = 1 − q crosses in one and not the other.
        let surfaced: Vec<usize> = (0..reference.alpha.len()).filter(|&i| reference.alpha[i] > q.into()).collect();
        assert!(surfaced.len() > 300, "{} pixels reach opacity {q}", surfaced.len());
        let pick = |v: &[f64]| surfaced.iter().map(|&i| v[i]).collect::<Vec<_>>();
        let (gpu, want) = (pick(&d(&b.depth)), pick(&reference.depth));
        let off = gpu.iter().zip(&want).filter(|(x, y)| (*x - *y).abs() > 1e-3 * y.abs().max(0.1)).count();
        assert!(off * 200 <= surfaced.len(), "q = {q}: {off} of {} first-surface depths differ", surfaced.len());
        let moved = pick(&d(&a.depth)).iter().zip(&want).filter(|(x, y)| (*x - *y).abs() > 1e-2).count();
        assert!(moved * 10 > surfaced.len(), "q = {q}: the first surface is the plane depth at {moved} pixels only");
    }
    let case = Case::new(99, SIZES[0], 10, 0, None, None);
    let (g, _) = case.render(&ctx);
    for q in [0.0, 1.0, f32::NAN] {
        let opts = RenderOptions { first_surface: Some(q), ..case.options() };
        let Err(err) = render::render(&ctx, &g, &case.camera(), &opts) else { panic!("q = {q} was accepted") };
        assert!(err.to_string().contains("first_surface"), "{err}");
    }
}

#[test]
fn bad_inputs_are_errors_naming_the_argument() {
    let ctx = common::gpu();
    let case = Case::new(80, SIZES[0], 10, 0, None, None);
    let mut s = case.splats();
    let short = &case.means[..27];
    s.means = short;
    let err = render::render_host(&ctx, &s, &case.camera(), &case.options()).unwrap_err().to_string();
    assert!(err.contains("means") && err.contains("(N, 3)"), "{err}");
    let mut nan = case.opacities.clone();
    nan[3] = f32::NAN;
    let mut s = case.splats();
    s.opacities = &nan;
    let err = render::render_host(&ctx, &s, &case.camera(), &case.options()).unwrap_err().to_string();
    assert!(err.contains("opacities") && err.contains("not finite"), "{err}");
    let mut cam = case.camera();
    cam.k[0][0] = -1.0;
    let err = render::render_host(&ctx, &case.splats(), &cam, &case.options()).unwrap_err().to_string();
    assert!(err.contains('K'), "{err}");
}
