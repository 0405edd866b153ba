//! The material stage of a run (GS-2M §3.2; method §2.6–2.8, §4): the learnable environment with
//! its derived maps and the split-sum LUT, and per iteration L_pbr through the deferred shading,
//! L_ro against a nearby view, L_tv on the normals and L_sm on the BRDF maps — all recorded into
//! the trainer's encoder, gradients ADDED into its G-buffer gradient.
//!
//! L_pbr replaces L_rgb (the reference drops the SH loss in this stage). The shading detaches the
//! normal, roughness and metallic, so the roughness learns only from L_ro and L_sm (method §4.1),
//! unless `pbr_normal_grad` / `pbr_roughness_grad` let L_pbr reach them. With `learn_metallic`
//! the metallic is a fifth feature, which L_pbr trains and its own TV² smooths.

use std::collections::HashMap;

use super::adam::{AdamParams, BETA1, BETA2};
use super::config::TrainConfig;
use super::params::material_features;
use crate::error::Result;
use crate::gpu::GpuContext;
use crate::loss::image::l1_dssim;
use crate::loss::roughness::{roughness_loss, RO_PATCH_RADIUS, RO_TERMS};
use crate::loss::smoothness::{brdf_smoothness, normal_tv, SM_TERMS};
use crate::loss::{Gray, ImageView};
use crate::render::params::gbuffer_stride;
use crate::render::{Camera, GBuffer, RenderState};
use crate::shading::shade::SHADE_STRIDE;
use crate::shading::{
    brdf_lut, build_mips, build_mips_backward, equirect, shade, shade_backward, EnvMap, EnvMips, Metallic, ShadeGrads,
};

/// k_ro of L_ro (hard-coded in the reference).
pub const K_RO: f32 = 8.0;
/// Adam ε of the environment (PyTorch's default, which the reference keeps for the light).
pub const ENV_ADAM_EPS: f32 = 1e-8;

/// Mixed into the run's seed for the environment's initial texels.
const ENV_SEED: u64 = 0x5eed_0e17;

/// Floats [`Materials::copy_terms`] writes.
pub const MATERIAL_TERMS: usize = 7;

/// The unweighted material-stage terms of one iteration.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MaterialTerms {
    /// Mean |PBR − target|.
    pub l1: f32,
    /// Mean SSIM of the PBR image.
    pub ssim: f32,
    /// L_ro (0 without a nearby view).
    pub ro: f32,
    /// TV¹ of the roughness-weighted normals.
    pub normal_tv: f32,
    /// TV² of the roughness.
    pub rough_tv: f32,
    /// TV¹ of the albedo.
    pub albedo_tv: f32,
    /// TV² of a learned metallic (0 without one).
    pub metallic_tv: f32,
}

impl MaterialTerms {
    /// The terms from what [`Materials::copy_terms`] copied; L_ro only when a nearby view ran.
    pub fn from_floats(t: &[f32], with_nearby: bool) -> Self {
        let ro = if with_nearby { t[2] } else { 0.0 };
        Self { l1: t[0], ssim: t[1], ro, normal_tv: t[3], rough_tv: t[4], albedo_tv: t[5], metallic_tv: t[6] }
    }
}

/// Per-pixel maps of the material model for one view, row-major.
#[derive(Clone, Debug, Default)]
pub struct MaterialMaps {
    /// `[H, W, 3]` blended albedo.
    pub albedo: Vec<f32>,
    /// `[H, W]` blended roughness.
    pub roughness: Vec<f32>,
    /// `[H, W]` metallic: clamp(1 − roughness, 0, 1)·alpha (the reference's rule) or the learned
    /// one, clamp(M, 0, 1), as the shading uses it.
    pub metallic: Vec<f32>,
    /// `[H, W, 3]` diffuse radiance.
    pub diffuse: Vec<f32>,
    /// `[H, W, 3]` specular radiance.
    pub specular: Vec<f32>,
    /// `[H, W, 3]` the shaded image, clamped to [0, 1], background composited.
    pub pbr: Vec<f32>,
}

/// What the material losses of one iteration read.
pub struct MaterialInputs<'a> {
    /// The reference render (F = [`Materials::features`]).
    pub state: &'a RenderState,
    /// Its camera.
    pub camera: &'a Camera,
    /// The composited training target, `[H, W, 3]`.
    pub target: &'a wgpu::Buffer,
    /// The reference view's gray image.
    pub gray: Gray<'a>,
    /// A nearby view for L_ro: its render (only its depth is read, so it needs no features),
    /// gray image and camera.
    pub nearby: Option<(&'a RenderState, Gray<'a>, &'a Camera)>,
    /// The background the PBR image shows where nothing is rendered.
    pub background: [f32; 3],
    /// The reference render's upstream gradient (`[H, W, 7 + F + 2]`), ADDED into.
    pub v_gbuffer: &'a wgpu::Buffer,
}

/// The environment, its derived maps and the per-image-size scratch of the material stage.
pub struct Materials {
    /// The learnable cubemap with its gradient and Adam moments.
    pub env: EnvMap,
    mips: EnvMips,
    lut: wgpu::Buffer,
    /// [PBR L1, SSIM], [L_ro terms], [normal TV, 0, 0], [TV² R, TV¹ A, TV² M].
    terms: [wgpu::Buffer; 4],
    /// Where the metallic comes from.
    metallic: Metallic,
    /// Per image size: the shaded `[H, W, 9]` and dL/dpbr `[H, W, 3]`.
    scratch: HashMap<(u32, u32), (wgpu::Buffer, wgpu::Buffer)>,
}

/// The depth channel of a render with any number of features (`[channels, features, alpha,
/// depth, …]`).
fn depth(state: &RenderState) -> ImageView<'_> {
    let stride = gbuffer_stride(state.num_features);
    ImageView { buffer: &state.gbuffer, stride, offset: stride - 2 }
}

impl Materials {
    /// A fresh environment (`U(0,1)·0.5 + 0.25`, seeded) of `config.envmap_resolution`, its maps
    /// and the BRDF LUT (generated by a kernel).
    pub fn new(ctx: &GpuContext, config: &TrainConfig) -> Result<Self> {
        Self::with_env(ctx, EnvMap::new(ctx, config.envmap_resolution, config.seed ^ ENV_SEED)?, config)
    }

    /// The stage around an existing environment (a resumed run).
    pub fn with_env(ctx: &GpuContext, env: EnvMap, config: &TrainConfig) -> Result<Self> {
        let terms = [
            ctx.buffer_zeroed::<f32>("pbr terms", 2)?,
            ctx.buffer_zeroed::<f32>("ro terms", RO_TERMS as usize)?,
            ctx.buffer_zeroed::<f32>("normal tv terms", SM_TERMS as usize)?,
            ctx.buffer_zeroed::<f32>("brdf tv terms", SM_TERMS as usize)?,
        ];
        let metallic = if config.learn_metallic { Metallic::Learned } else { Metallic::Rule };
        Ok(Self {
            mips: EnvMips::new(ctx, env.resolution)?,
            env,
            lut: brdf_lut(ctx)?,
            terms,
            metallic,
            scratch: HashMap::new(),
        })
    }

    /// The material features F of the renders this stage reads.
    pub fn features(&self) -> u32 {
        material_features(self.metallic == Metallic::Learned)
    }

    fn gb<'a>(&self, buffer: &'a wgpu::Buffer) -> ImageView<'a> {
        ImageView { buffer, stride: gbuffer_stride(self.features()), offset: 0 }
    }

    fn grad<'a>(&self, buffer: &'a wgpu::Buffer) -> ImageView<'a> {
        ImageView { buffer, stride: gbuffer_stride(self.features()) - 1, offset: 0 }
    }

    fn scratch(&mut self, ctx: &GpuContext, w: u32, h: u32) -> Result<(wgpu::Buffer, wgpu::Buffer)> {
        let pixels = (w * h) as usize;
        if let std::collections::hash_map::Entry::Vacant(e) = self.scratch.entry((w, h)) {
            e.insert((
                ctx.buffer_zeroed::<f32>("shaded", SHADE_STRIDE as usize * pixels)?,
                ctx.buffer_zeroed::<f32>("v_pbr", 3 * pixels)?,
            ));
        }
        Ok(self.scratch[&(w, h)].clone())
    }

    /// Records the iteration's material losses and their gradients: the mip rebuild, the shading,
    /// L_pbr = L1 + D-SSIM of the PBR image (into the albedo and the maps' gradients), L_ro, L_tv
    /// and L_sm (into the G-buffer gradient).
    pub fn record_losses(
        &mut self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        input: &MaterialInputs,
        cfg: &TrainConfig,
    ) -> Result<()> {
        let cam = input.camera;
        let (w, h) = (cam.width, cam.height);
        let (shaded, v_pbr) = self.scratch(ctx, w, h)?;
        let (f, metallic) = (self.features(), self.metallic);
        let (gbuffer, v_gbuffer) = (self.gb(&input.state.gbuffer), self.grad(input.v_gbuffer));
        let target = ImageView { buffer: input.target, stride: 3, offset: 0 };
        build_mips(ctx, enc, &self.env, &self.mips)?;
        shade(ctx, enc, gbuffer, f, metallic, cam, &self.mips, &self.lut, input.background, &shaded)?;
        enc.clear_buffer(&v_pbr, 0, None);
        self.mips.zero_grads(enc);
        let pbr = ImageView { buffer: &shaded, stride: SHADE_STRIDE, offset: 0 };
        let v_pbr_view = ImageView { buffer: &v_pbr, stride: 3, offset: 0 };
        l1_dssim(ctx, enc, pbr, target, v_pbr_view, None, w, h, cfg.lambda_dssim, 1.0, &self.terms[0])?;
        let grads = ShadeGrads { normal: cfg.pbr_normal_grad, roughness: cfg.pbr_roughness_grad };
        shade_backward(ctx, enc, gbuffer, f, metallic, cam, &self.mips, &self.lut, v_pbr_view, v_gbuffer, grads)?;
        if let Some((nb, nb_gray, nb_cam)) = input.nearby {
            roughness_loss(
                ctx,
                enc,
                gbuffer,
                input.gray,
                cam,
                depth(nb),
                nb_gray,
                nb_cam,
                f,
                cfg.lambda_ref,
                K_RO,
                cfg.lambda_ro,
                v_gbuffer,
                &self.terms[1],
                RO_PATCH_RADIUS,
            )?;
        }
        normal_tv(ctx, enc, gbuffer, target, cam, f, cfg.lambda_normal_tv, v_gbuffer, &self.terms[2])?;
        brdf_smoothness(
            ctx,
            enc,
            gbuffer,
            target,
            cam,
            f,
            cfg.lambda_smooth,
            cfg.lambda_albedo_tv,
            (metallic == Metallic::Learned).then_some(cfg.lambda_metallic_tv),
            v_gbuffer,
            &self.terms[3],
        )
    }

    /// Records the environment's update: the gradient of the maps back to the texels, then Adam
    /// (step `step` ≥ 1 of the material stage) and the clamp at 0.
    pub fn record_env_step(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        cfg: &TrainConfig,
        step: u32,
    ) -> Result<()> {
        self.env.zero_grad(enc);
        build_mips_backward(ctx, enc, &self.env, &self.mips, &self.env.grad)?;
        let p = AdamParams { lr: cfg.lr_envmap, beta1: BETA1, beta2: BETA2, eps: ENV_ADAM_EPS, step };
        self.env.step(ctx, enc, &p)
    }

    /// Records a copy of the terms of [`Materials::record_losses`] into `dst` from float `at` on:
    /// [`MATERIAL_TERMS`] floats that [`MaterialTerms::from_floats`] reads (the trainer reads
    /// every term of a step back at once).
    pub fn copy_terms(&self, enc: &mut wgpu::CommandEncoder, dst: &wgpu::Buffer, at: u64) {
        let mut at = 4 * at;
        for (buffer, floats) in self.terms.iter().zip([2u64, 1, 1, 3]) {
            enc.copy_buffer_to_buffer(buffer, 0, dst, at, Some(4 * floats));
            at += 4 * floats;
        }
    }

    /// Shades a material render (F = [`Materials::features`]) already read back into `g`, for output.
    pub fn maps(
        &self,
        ctx: &GpuContext,
        state: &RenderState,
        g: &GBuffer,
        camera: &Camera,
        background: [f32; 3],
    ) -> Result<MaterialMaps> {
        let shaded = ctx.buffer_zeroed::<f32>("shaded", SHADE_STRIDE as usize * g.alpha.len())?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        build_mips(ctx, &mut enc, &self.env, &self.mips)?;
        shade(
            ctx,
            &mut enc,
            self.gb(&state.gbuffer),
            self.features(),
            self.metallic,
            camera,
            &self.mips,
            &self.lut,
            background,
            &shaded,
        )?;
        ctx.queue.submit([enc.finish()]);
        let s: Vec<f32> = ctx.read(&shaded, SHADE_STRIDE as usize * g.alpha.len())?;
        let mut m = MaterialMaps::default();
        for (f, a) in g.features.chunks_exact(self.features() as usize).zip(&g.alpha) {
            m.albedo.extend_from_slice(&f[0..3]);
            m.roughness.push(f[3]);
            m.metallic.push(match self.metallic {
                Metallic::Rule => (1.0 - f[3]).clamp(0.0, 1.0) * a,
                Metallic::Learned => f[4].clamp(0.0, 1.0),
            });
        }
        for px in s.chunks_exact(SHADE_STRIDE as usize) {
            m.pbr.extend_from_slice(&px[0..3]);
            m.diffuse.extend_from_slice(&px[3..6]);
            m.specular.extend_from_slice(&px[6..9]);
        }
        Ok(m)
    }

    /// The environment as an equirectangular `[width/2, width, 3]` image (linear radiance).
    pub fn equirect(&self, ctx: &GpuContext, width: u32) -> Result<Vec<f32>> {
        equirect(ctx, &self.env, width)
    }
}
