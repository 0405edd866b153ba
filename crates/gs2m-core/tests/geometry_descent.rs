//! End to end through the renderer: a gradient step on L_dn alone, or on L_mv alone, moves a
//! perturbed surface TOWARDS the true one (render → loss → render_backward → dL/dmeans). The kernel
//! tests compare each loss with its f64 twin in G-buffer space; this one checks the conventions
//! between them and the renderer (normal facing, depth/distance channels, which G-buffer channel a
//! gradient lands in, homography direction): any sign or channel error there makes the step go the
//! wrong way. Small images, one step: fast.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gs2m_core::gpu::GpuContext;
use gs2m_core::loss::geometry::depth_normal_loss;
use gs2m_core::loss::multiview::{multiview_loss, MultiViewWeights, MvSide};
use gs2m_core::loss::{Gray, ImageView};
use gs2m_core::render::params::GEOM_CHANNELS;
use gs2m_core::render::{self, Camera, GBuffer, GaussianBuffers, RenderOptions, Splats};

const SIZE: u32 = 40;
const PLANE_Z: f32 = 3.0;
const GRID: usize = 36;

/// Looks down +z from (cx, 0, 0): identity rotation, so camera z-depth = world z.
fn camera(cx: f32) -> Camera {
    let mut viewmat = [[0.0; 4]; 4];
    for (i, row) in viewmat.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    viewmat[0][3] = -cx;
    let f = 1.6 * SIZE as f32;
    let c = SIZE as f32 / 2.0;
    Camera { viewmat, k: [[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]], width: SIZE, height: SIZE }
}

fn texture(x: f32, y: f32) -> f32 {
    0.5 + 0.22 * (7.0 * x).sin() * (5.0 * y + 1.0).cos() + 0.2 * (11.0 * x + 13.0 * y).sin()
}

/// Flat Gaussians (thin along z) tiling the plane z = PLANE_Z + offset(i).
struct Scene {
    means: Vec<f32>,
    quats: Vec<f32>,
    scales: Vec<f32>,
    opacities: Vec<f32>,
    colors: Vec<f32>,
}

impl Scene {
    fn new(offset: impl Fn(usize) -> f32) -> Self {
        let mut s = Scene { means: vec![], quats: vec![], scales: vec![], opacities: vec![], colors: vec![] };
        let step = 2.4 / GRID as f32;
        for j in 0..GRID {
            for i in 0..GRID {
                let (x, y) = (-1.2 + (i as f32 + 0.5) * step, -1.2 + (j as f32 + 0.5) * step);
                s.means.extend([x, y, PLANE_Z + offset(j * GRID + i)]);
                s.quats.extend([1.0, 0.0, 0.0, 0.0]);
                s.scales.extend([0.7 * step, 0.7 * step, 0.004]);
                s.opacities.push(0.95);
                let t = texture(x, y);
                s.colors.extend([t, t, t]);
            }
        }
        s
    }

    fn upload(&self, ctx: &GpuContext) -> GaussianBuffers {
        let splats = Splats {
            means: &self.means,
            quats: &self.quats,
            scales: &self.scales,
            opacities: &self.opacities,
            colors: &self.colors,
            num_coeffs: 1,
            sh_degree: None,
            features: &[],
            num_features: 0,
        };
        GaussianBuffers::upload(ctx, &splats).unwrap()
    }

    fn len(&self) -> usize {
        self.opacities.len()
    }
}

/// Mean |depth − PLANE_Z| over the well-covered pixels of a render.
fn depth_error(ctx: &GpuContext, scene: &Scene, cam: &Camera) -> f64 {
    let g = scene.upload(ctx);
    let out = GBuffer::read(ctx, &render::render(ctx, &g, cam, &RenderOptions::default()).unwrap()).unwrap();
    let (mut sum, mut n) = (0.0, 0usize);
    for (d, a) in out.depth.iter().zip(&out.alpha) {
        if *a > 0.9 {
            sum += f64::from((d - PLANE_Z).abs());
            n += 1;
        }
    }
    assert!(n as u32 > SIZE * SIZE * 3 / 4, "the plane must cover the image ({n} pixels)");
    sum / n as f64
}

/// `means − η·g/max|g|` (only the z components move: the test is about depth).
fn step(scene: &Scene, g: &[f32], eta: f32) -> Scene {
    let max = (0..scene.len()).map(|i| g[11 * i + 2].abs()).fold(0.0f32, f32::max);
    assert!(max > 0.0, "the loss must reach the means");
    let mut s = Scene { means: scene.means.clone(), ..Scene::new(|_| 0.0) };
    for i in 0..scene.len() {
        s.means[3 * i + 2] -= eta * g[11 * i + 2] / max;
    }
    s
}

fn v_buffer(ctx: &GpuContext) -> wgpu::Buffer {
    ctx.buffer_zeroed::<f32>("v_gbuffer", (SIZE * SIZE) as usize * (GEOM_CHANNELS + 2)).unwrap()
}

fn gray(ctx: &GpuContext, scene: &Scene, cam: &Camera) -> wgpu::Buffer {
    let g = scene.upload(ctx);
    let out = GBuffer::read(ctx, &render::render(ctx, &g, cam, &RenderOptions::default()).unwrap()).unwrap();
    let y: Vec<f32> = out.color.chunks_exact(3).map(|c| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]).collect();
    ctx.buffer_from("gray", &y).unwrap()
}

const STRIDE: u32 = GEOM_CHANNELS as u32 + 3;

fn grad_view(b: &wgpu::Buffer) -> ImageView<'_> {
    ImageView { buffer: b, stride: STRIDE - 1, offset: 0 }
}

#[test]
fn a_depth_normal_step_flattens_a_bumpy_plane() {
    let ctx = common::gpu();
    let cam = camera(0.0);
    let mut rng = gs2m_core::rng::SplitMix64::new(3);
    let bumps: Vec<f32> = (0..GRID * GRID).map(|_| rng.uniform(-0.05, 0.05) as f32).collect();
    let scene = Scene::new(|i| bumps[i]);
    let before = depth_error(&ctx, &scene, &cam);
    assert!(before > 0.01, "the perturbation must show in the depth ({before})");

    let g = scene.upload(&ctx);
    let state = render::render(&ctx, &g, &cam, &RenderOptions::default()).unwrap();
    // The GT image: a constant one, so the edge weight is 1 everywhere inside.
    let image = ctx.buffer_from("image", &vec![0.5f32; (SIZE * SIZE * 3) as usize]).unwrap();
    let (v, terms) = (v_buffer(&ctx), ctx.buffer_zeroed::<f32>("terms", 4).unwrap());
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let pred = ImageView { buffer: &state.gbuffer, stride: STRIDE, offset: 0 };
    let img = ImageView { buffer: &image, stride: 3, offset: 0 };
    depth_normal_loss(&ctx, &mut enc, pred, img, grad_view(&v), &cam, 0, 1.0, &terms).unwrap();
    ctx.queue.submit([enc.finish()]);
    let grads = render::render_backward(&ctx, &g, &state, &v).unwrap();
    let v_geom: Vec<f32> = ctx.read(&grads.v_geom, 11 * scene.len()).unwrap();

    let after = depth_error(&ctx, &step(&scene, &v_geom, 0.01), &cam);
    assert!(after < 0.97 * before, "a step on L_dn must move the depth towards the plane: {before} → {after}");
}

#[test]
fn a_multiview_step_pulls_a_shifted_plane_back() {
    let ctx = common::gpu();
    let (rc, nc) = (camera(0.0), camera(0.6));
    let truth = Scene::new(|_| 0.0);
    let (ref_gray, nb_gray) = (gray(&ctx, &truth, &rc), gray(&ctx, &truth, &nc));
    // The whole surface 0.15 too far in both views: consistent between them, so only the NCC
    // (the GT images through the plane homography) can tell, and it must pull it back.
    for shift in [0.15f32, -0.15] {
        let scene = Scene::new(|_| shift);
        let before = depth_error(&ctx, &scene, &rc);
        let g = scene.upload(&ctx);
        let rs = render::render(&ctx, &g, &rc, &RenderOptions::default()).unwrap();
        let ns = render::render(&ctx, &g, &nc, &RenderOptions::default()).unwrap();
        let (vr, vn, terms) = (v_buffer(&ctx), v_buffer(&ctx), ctx.buffer_zeroed::<f32>("terms", 4).unwrap());
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let side = |gbuffer, gray, camera, grad| MvSide {
            gbuffer: ImageView { buffer: gbuffer, stride: STRIDE, offset: 0 },
            gray: Gray { buffer: gray, scale: 1 },
            camera,
            features: 0,
            grad,
        };
        let (reference, neighbour) =
            (side(&rs.gbuffer, &ref_gray, &rc, grad_view(&vr)), side(&ns.gbuffer, &nb_gray, &nc, grad_view(&vn)));
        multiview_loss(&ctx, &mut enc, &reference, &neighbour, &MultiViewWeights::default(), &terms).unwrap();
        ctx.queue.submit([enc.finish()]);
        let t: Vec<f32> = ctx.read(&terms, 4).unwrap();
        assert!(t[3] > 0.5 && t[2] > 0.0, "shift {shift}: too few valid pixels or no NCC: {t:?}");
        let gr = render::render_backward(&ctx, &g, &rs, &vr).unwrap();
        let gn = render::render_backward(&ctx, &g, &ns, &vn).unwrap();
        // Parallel cameras and one plane: many round trips are exact (e = 0), where the pixel
        // term's gradient used to be 0·(0/0) = NaN and poisoned every Gaussian on that pixel.
        for (what, b) in [("v_ref", &vr), ("v_nb", &vn)] {
            let v: Vec<f32> = ctx.read(b, (SIZE * SIZE) as usize * (GEOM_CHANNELS + 2)).unwrap();
            let bad = v.iter().position(|x| !x.is_finite());
            assert_eq!(bad, None, "shift {shift}: non-finite L_mv gradient in {what} (index {bad:?})");
        }
        let a: Vec<f32> = ctx.read(&gr.v_geom, 11 * scene.len()).unwrap();
        let b: Vec<f32> = ctx.read(&gn.v_geom, 11 * scene.len()).unwrap();
        let sum: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x + y).collect();
        let after = depth_error(&ctx, &step(&scene, &sum, 0.02), &rc);
        assert!(after < 0.99 * before, "shift {shift}: a step on L_mv must move the plane back: {before} → {after}");
    }
}
