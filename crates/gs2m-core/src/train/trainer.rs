//! One training run: per iteration, all on the GPU — activate → render → L1 + D-SSIM (+ BCE on
//! alpha with masks; the geometric terms after the bootstrap; in the material stage the PBR image
//! replaces the colour and L_ro, L_tv, L_sm join) → backward → gradient chain and statistics →
//! Adam — then, on schedule, densification, opacity reset and multi-view trim through one host
//! read-back.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use super::adam::{adam_step, AdamParams, BETA1, BETA2};
use super::checkpoint::{Checkpoint, EnvState};
use super::config::{Background, TrainConfig};
use super::dataset::{self, Dataset, GpuView};
use super::densify;
use super::init;
use super::materials::{MaterialInputs, MaterialMaps, MaterialTerms, Materials, MATERIAL_TERMS};
use super::params::{composite_target, group_trains, Gather, HostParams, ParamBuffers, GROUPS, MATERIAL_FEATURES};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::loss::geometry::{depth_normal_loss, plane_loss};
use crate::loss::image::{bce, l1_dssim, ImageView};
use crate::loss::multiview::{self, multiview_loss, MultiViewWeights};
use crate::render::params::{gbuffer_stride, GEOM_CHANNELS};
use crate::render::{self, Camera, GBuffer, GaussianBuffers, RenderOptions};
use crate::rng::SplitMix64;
use crate::shading::EnvMap;

/// Loss terms and scene size after one iteration.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepReport {
    /// The iteration just completed (1-based).
    pub iteration: u32,
    /// The total loss.
    pub loss: f32,
    /// Mean absolute colour error.
    pub l1: f32,
    /// Mean SSIM.
    pub ssim: f32,
    /// Alpha–mask cross-entropy (0 without masks).
    pub alpha_bce: f32,
    /// L_plane: mean smallest scale of the visible Gaussians (0 with geometry off).
    pub plane: f32,
    /// L_dn: depth–normal consistency (0 before the geometry stage).
    pub depth_normal: f32,
    /// L_mv: weighted multi-view geometric + photometric loss (0 before the geometry stage).
    pub multiview: f32,
    /// L_ro: multi-view roughness supervision, unweighted (0 outside the material stage).
    pub roughness: f32,
    /// L_tv + L_sm, weighted (0 outside the material stage).
    pub smoothness: f32,
    /// Gaussians after this iteration's densification.
    pub num_gaussians: usize,
}

/// The [`Trainer::last_profile`] label of a step's refinement (host wall time, its GPU work included).
pub const REFINE: &str = "refine";

/// Floats per pixel of an upstream G-buffer gradient, room for the material features.
const GRAD_CHANNELS: usize = GEOM_CHANNELS + MATERIAL_FEATURES as usize + 2;

/// Per-image-size scratch: the upstream-gradient buffer, the composited target, the loss terms.
#[derive(Clone)]
struct Scratch {
    v_gbuffer: wgpu::Buffer,
    /// The multi-view neighbour's upstream gradient.
    v_neighbour: wgpu::Buffer,
    target: wgpu::Buffer,
    /// [mean L1, mean SSIM].
    terms: wgpu::Buffer,
    /// [mean BCE].
    bce_terms: wgpu::Buffer,
    /// [L_plane], [L_dn], [L_mv pixel, angle, NCC, valid fraction].
    plane_terms: wgpu::Buffer,
    dn_terms: wgpu::Buffer,
    mv_terms: wgpu::Buffer,
    /// Every term of a step, copied together for one read-back (layout: [`Readback`]).
    readback: wgpu::Buffer,
}

/// Float offsets in `Scratch::readback`.
struct Readback;

impl Readback {
    const RGB: u64 = 0;
    const BCE: u64 = 2;
    const PLANE: u64 = 3;
    const DN: u64 = 4;
    const MV: u64 = 5;
    const MATERIAL: u64 = 8;
    const LEN: usize = Self::MATERIAL as usize + MATERIAL_TERMS;
}

/// What one iteration trains on: its view and background, the stages that are on, and the views
/// its multi-view terms compare with.
struct StepPlan {
    it: u32,
    view: usize,
    background: [f32; 3],
    /// L_dn and L_mv (after the bootstrap).
    geometry: bool,
    /// L_plane.
    plane: bool,
    /// L_pbr, L_ro, L_tv, L_sm; the material features are rendered.
    materials: bool,
    /// The L_mv neighbour (geometry stage).
    neighbour: Option<usize>,
    /// The L_ro view (material stage).
    nearby: Option<usize>,
    /// Material features blended into the reference G-buffer.
    features: u32,
}

/// A step's renders: the reference view with the scene it was rendered from, and geometry-only
/// renders of the neighbour and nearby views.
struct StepRenders {
    scene: GaussianBuffers,
    geometry_only: GaussianBuffers,
    reference: render::RenderState,
    neighbour: Option<(usize, render::RenderState)>,
    nearby: Option<(usize, render::RenderState)>,
}

/// A step's loss terms as read back (L_mv weighted, the rest unweighted).
struct StepTerms {
    material: MaterialTerms,
    alpha_bce: f32,
    plane: f32,
    depth_normal: f32,
    multiview: f32,
}

/// A Gaussian scene being optimised against a dataset.
pub struct Trainer {
    ctx: Arc<GpuContext>,
    /// The configuration of the run.
    pub config: TrainConfig,
    data: Dataset,
    views: Vec<GpuView>,
    extent: f32,
    params: ParamBuffers,
    iteration: u32,
    rng: SplitMix64,
    queue: Vec<u32>,
    scratch: HashMap<(u32, u32), Scratch>,
    /// Per view, the multi-view neighbours (GS-2M §5 "nearest").
    neighbours: Vec<Vec<usize>>,
    /// Per view, the views L_ro compares with (§5 "nearby").
    nearby: Vec<Vec<usize>>,
    /// The environment and the material losses (runs with materials).
    materials: Option<Materials>,
    /// The last step's pass timings (empty unless the context profiles).
    profile: Vec<(String, f64)>,
}

impl Trainer {
    /// Initialises a run: Gaussians from the sparse points, or random ones in the common view volume.
    pub fn new(ctx: Arc<GpuContext>, data: Dataset, config: TrainConfig) -> Result<Self> {
        data.validate()?;
        let mut rng = SplitMix64::new(config.seed);
        let (points, colors) = if data.points.is_empty() {
            init::random_in_view(&data, config.init_points.min(config.max_gaussians), &mut rng)?
        } else {
            (data.points.clone(), data.point_colors.clone())
        };
        let mut host = init::from_points(&points, &colors);
        if host.len() > config.max_gaussians {
            let keep: Vec<bool> = (0..host.len()).map(|i| i < config.max_gaussians).collect();
            host.retain(&keep);
        }
        Self::assemble(ctx, data, config, &host, None, None, 0, rng.state(), Vec::new(), None)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        ctx: Arc<GpuContext>,
        data: Dataset,
        config: TrainConfig,
        host: &HostParams,
        moments: Option<(&HostParams, &HostParams)>,
        stats: Option<&[f32]>,
        iteration: u32,
        rng_state: u64,
        queue: Vec<u32>,
        env: Option<&EnvState>,
    ) -> Result<Self> {
        let views = dataset::upload(&ctx, &data)?;
        let materials = match (config.materials, env) {
            (false, _) => None,
            (true, None) => Some(Materials::new(&ctx, &config)?),
            (true, Some(e)) => {
                let map = EnvMap::from_texels(&ctx, e.resolution, &e.texels)?;
                ctx.queue.write_buffer(&map.adam_m, 0, bytemuck::cast_slice(&e.m));
                ctx.queue.write_buffer(&map.adam_v, 0, bytemuck::cast_slice(&e.v));
                Some(Materials::with_env(&ctx, map)?)
            }
        };
        let params = ParamBuffers::upload(&ctx, host, moments, stats)?;
        let extent = data.extent();
        let cameras: Vec<Camera> = data.views.iter().map(|v| v.camera.clone()).collect();
        let neighbours = multiview::neighbours(&cameras, extent);
        let nearby = multiview::nearby(&cameras, extent);
        Ok(Self {
            ctx,
            config,
            data,
            views,
            extent,
            params,
            iteration,
            rng: SplitMix64::new(rng_state),
            queue,
            scratch: HashMap::new(),
            neighbours,
            nearby,
            materials,
            profile: Vec::new(),
        })
    }

    /// The last step's GPU time per compute pass, as (kernel label, ms) in recording order, and
    /// [`REFINE`] with the wall time of the densification / opacity reset / trim when one ran.
    /// Empty unless the context was opened with [`GpuContext::new_profiled`].
    pub fn last_profile(&self) -> &[(String, f64)] {
        &self.profile
    }

    /// Iterations completed.
    pub fn iteration(&self) -> u32 {
        self.iteration
    }

    /// Number of Gaussians now.
    pub fn num_gaussians(&self) -> usize {
        self.params.count as usize
    }

    /// The scene extent (camera-centre radius) that scales positions and thresholds.
    pub fn extent(&self) -> f32 {
        self.extent
    }

    /// The dataset being fitted.
    pub fn dataset(&self) -> &Dataset {
        &self.data
    }

    /// The next view of a seeded shuffle without replacement, refilled when empty.
    fn next_view(&mut self) -> usize {
        if self.queue.is_empty() {
            let mut order: Vec<u32> = (0..self.data.views.len() as u32).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, self.rng.below(i + 1));
            }
            order.reverse();
            self.queue = order;
        }
        self.queue.pop().map_or(0, |v| v as usize)
    }

    fn background(&mut self) -> [f32; 3] {
        match self.config.background {
            Background::Black => [0.0; 3],
            Background::White => [1.0; 3],
            Background::Random => [self.rng.next_f64() as f32, self.rng.next_f64() as f32, self.rng.next_f64() as f32],
        }
    }

    fn scratch(&mut self, w: u32, h: u32) -> Result<&Scratch> {
        let ctx = &self.ctx;
        let pixels = (w * h) as usize;
        match self.scratch.entry((w, h)) {
            std::collections::hash_map::Entry::Occupied(e) => Ok(e.into_mut()),
            std::collections::hash_map::Entry::Vacant(e) => Ok(e.insert(Scratch {
                v_gbuffer: ctx.buffer_zeroed::<f32>("v_gbuffer", pixels * GRAD_CHANNELS)?,
                v_neighbour: ctx.buffer_zeroed::<f32>("v_neighbour", pixels * GRAD_CHANNELS)?,
                target: ctx.buffer_zeroed::<f32>("target", pixels * 3)?,
                terms: ctx.buffer_zeroed::<f32>("loss terms", 4)?,
                bce_terms: ctx.buffer_zeroed::<f32>("bce term", 4)?,
                plane_terms: ctx.buffer_zeroed::<f32>("plane term", 4)?,
                dn_terms: ctx.buffer_zeroed::<f32>("depth-normal term", 4)?,
                mv_terms: ctx.buffer_zeroed::<f32>("multi-view terms", 4)?,
                readback: ctx.buffer_zeroed::<f32>("step terms", Readback::LEN)?,
            })),
        }
    }

    /// Runs one iteration and returns its loss terms: pick the views, render them, record the
    /// losses, back-propagate and gather per Gaussian, take the Adam steps, read the terms back,
    /// and refine on schedule.
    pub fn step(&mut self) -> Result<StepReport> {
        let plan = self.plan_step();
        let ctx = self.ctx.clone();
        if ctx.is_profiled() {
            ctx.take_timings()?; // passes recorded outside a step (set-up, renders) are not the step's
        }
        let renders = self.render_views(&plan)?;
        let camera = &self.data.views[plan.view].camera;
        let scratch = self.scratch(camera.width, camera.height)?.clone(); // handles: `self` is borrowed below
        self.record_losses(&plan, &renders, &scratch)?;
        let mut enc = self.backward_and_gather(&plan, &renders, &scratch)?;
        self.optimise(&plan, &mut enc)?;
        let terms = self.read_terms(&plan, &renders, &scratch, enc)?;
        self.iteration = plan.it;
        if ctx.is_profiled() {
            self.profile = ctx.take_timings()?;
        }
        let cfg = &self.config;
        if cfg.densifies_at(plan.it)
            || cfg.resets_opacity_at(plan.it)
            || cfg.raises_opacity_at(plan.it)
            || cfg.trims_at(plan.it)
        {
            let start = std::time::Instant::now();
            self.refine(plan.it)?;
            if ctx.is_profiled() {
                ctx.take_timings()?; // the trim's renders count in the refine's wall time
                self.profile.push((REFINE.into(), start.elapsed().as_secs_f64() * 1e3));
            }
        }
        self.report(plan.it, &terms)
    }

    /// The iteration's view (a seeded shuffle), background and stages, and the views its
    /// multi-view terms compare with: a neighbour for L_mv in the geometry stage, a nearby view
    /// for L_ro in the material stage (GS-2M §5).
    fn plan_step(&mut self) -> StepPlan {
        let it = self.iteration + 1;
        let view = self.next_view();
        let background = self.background();
        let cfg = &self.config;
        let geometry = cfg.geometry && it > cfg.geometry_from_iter;
        let plane = cfg.geometry && it > cfg.plane_from_iter;
        let materials = cfg.material_stage(it) && self.materials.is_some();
        // Neighbours are drawn from the seeded RNG only in their stage, so earlier draws do not
        // depend on whether a stage is on.
        let draw = |on: bool, list: &[usize], rng: &mut SplitMix64| match list {
            l if on && !l.is_empty() => Some(l[rng.below(l.len())]),
            _ => None,
        };
        let neighbour = draw(geometry, &self.neighbours[view], &mut self.rng);
        let nearby = draw(materials, &self.nearby[view], &mut self.rng);
        let features = if materials { MATERIAL_FEATURES } else { 0 };
        StepPlan { it, view, background, geometry, plane, materials, neighbour, nearby, features }
    }

    /// Activates the parameters and renders the reference view, and the neighbour and nearby
    /// views when the plan has them.
    fn render_views(&mut self, plan: &StepPlan) -> Result<StepRenders> {
        let ctx = self.ctx.clone();
        self.params.render.sh_degree = Some(self.config.sh_degree_at(plan.it));
        self.params.render.num_features = plan.features;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.params.activate(&ctx, &mut enc)?;
        ctx.queue.submit([enc.finish()]);
        // The step reads no visibility counts (the trim renders its own), so the atomics are skipped.
        let opts = RenderOptions { background: Some(plan.background), observe: false, ..Default::default() };
        // Colour is evaluated only where a loss reads it: in the reference view before the material
        // stage (L_pbr replaces L_rgb). Elsewhere the DC-only colour skips the SH work.
        let dc_colour =
            |num_features| GaussianBuffers { num_features, sh_degree: Some(0), ..self.params.render.clone() };
        let scene = if plan.materials { dc_colour(plan.features) } else { self.params.render.clone() };
        let reference = render::render(&ctx, &scene, &self.data.views[plan.view].camera, &opts)?;
        // L_mv reads only the neighbour's depth and normals, L_ro only the nearby view's depth: no
        // material channels to blend (nor to back-propagate).
        let geometry_only = dc_colour(0);
        let render_view = |n: Option<usize>| -> Result<Option<(usize, render::RenderState)>> {
            n.map(|n| Ok((n, render::render(&ctx, &geometry_only, &self.data.views[n].camera, &opts)?))).transpose()
        };
        let neighbour = render_view(plan.neighbour)?;
        let nearby = render_view(plan.nearby)?;
        Ok(StepRenders { scene, geometry_only, reference, neighbour, nearby })
    }

    /// Records every loss of the stage into the upstream G-buffer gradients (and their terms):
    /// L_rgb = L1 + D-SSIM, or in the material stage L_pbr, L_ro, L_tv and L_sm; the alpha BCE with
    /// masks; L_dn and L_mv in the geometry stage.
    fn record_losses(&mut self, plan: &StepPlan, renders: &StepRenders, s: &Scratch) -> Result<()> {
        let ctx = self.ctx.clone();
        let cfg = &self.config;
        let view = &self.views[plan.view];
        let camera = &self.data.views[plan.view].camera;
        let (w, h) = (camera.width, camera.height);
        let gray = view.gray();
        let stride = gbuffer_stride(plan.features);
        let grad_view = |b| ImageView { buffer: b, stride: stride - 1, offset: 0 };
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        enc.clear_buffer(&s.v_gbuffer, 0, None);
        composite_target(&ctx, &mut enc, &view.image, &view.mask, &s.target, w * h, plan.background)?;
        let pred = ImageView { buffer: &renders.reference.gbuffer, stride, offset: 0 };
        let target = ImageView { buffer: &s.target, stride: 3, offset: 0 };
        match self.materials.as_mut().filter(|_| plan.materials) {
            Some(m) => {
                let input = MaterialInputs {
                    state: &renders.reference,
                    camera,
                    target: &s.target,
                    gray,
                    nearby: renders
                        .nearby
                        .as_ref()
                        .map(|(n, st)| (st, self.views[*n].gray(), &self.data.views[*n].camera)),
                    background: plan.background,
                    v_gbuffer: &s.v_gbuffer,
                };
                m.record_losses(&ctx, &mut enc, &input, cfg)?;
            }
            None => l1_dssim(
                &ctx,
                &mut enc,
                pred,
                target,
                grad_view(&s.v_gbuffer),
                None,
                w,
                h,
                cfg.lambda_dssim,
                1.0,
                &s.terms,
            )?,
        }
        if self.data.has_masks() {
            let offset = GEOM_CHANNELS as u32 + plan.features;
            let alpha = ImageView { buffer: &renders.reference.gbuffer, stride, offset };
            let v_alpha = ImageView { buffer: &s.v_gbuffer, stride: stride - 1, offset };
            let m = ImageView { buffer: &view.mask, stride: 1, offset: 0 };
            bce(&ctx, &mut enc, alpha, m, v_alpha, w, h, cfg.lambda_alpha, &s.bce_terms)?;
        }
        if plan.geometry {
            let v = grad_view(&s.v_gbuffer);
            depth_normal_loss(&ctx, &mut enc, pred, target, v, camera, plan.features, cfg.lambda_dn, &s.dn_terms)?;
        }
        if let Some((n, nb)) = &renders.neighbour {
            enc.clear_buffer(&s.v_neighbour, 0, None);
            let weights = MultiViewWeights {
                geo: cfg.lambda_mv * cfg.mv_geo_weight,
                ncc: cfg.lambda_mv * cfg.mv_ncc_weight,
                roughness_weighted: plan.materials,
                ..Default::default()
            };
            let nb_stride = gbuffer_stride(nb.num_features);
            let nb_view = ImageView { buffer: &nb.gbuffer, stride: nb_stride, offset: 0 };
            let nb_grad = ImageView { buffer: &s.v_neighbour, stride: nb_stride - 1, offset: 0 };
            let nb_cam = &self.data.views[*n].camera;
            multiview_loss(
                &ctx,
                &mut enc,
                pred,
                gray,
                camera,
                nb_view,
                self.views[*n].gray(),
                nb_cam,
                [plan.features, nb.num_features],
                &weights,
                grad_view(&s.v_gbuffer),
                nb_grad,
                &s.mv_terms,
            )?;
        }
        ctx.queue.submit([enc.finish()]);
        Ok(())
    }

    /// The renderer's backward for the reference and the neighbour view, gathered per Gaussian
    /// (the neighbour's screen-space gradients do not feed densification, as in GS-2M), and
    /// L_plane's gradient on the scales. Returns the encoder the optimiser continues.
    fn backward_and_gather(
        &mut self,
        plan: &StepPlan,
        renders: &StepRenders,
        s: &Scratch,
    ) -> Result<wgpu::CommandEncoder> {
        let ctx = self.ctx.clone();
        let cfg = &self.config;
        let grads = render::render_backward(&ctx, &renders.scene, &renders.reference, &s.v_gbuffer)?;
        let nb_grads = match &renders.neighbour {
            Some((_, nb)) => Some((render::render_backward(&ctx, &renders.geometry_only, nb, &s.v_neighbour)?, nb)),
            None => None,
        };
        let camera = &self.data.views[plan.view].camera;
        let size = [camera.width, camera.height];
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.params.clear_grads(&mut enc);
        let take = Gather { colour: !plan.materials, stats: plan.it <= cfg.densify_until };
        self.params.gather_grads(&ctx, &mut enc, &grads, &renders.reference.splats, size, take)?;
        if let Some((g, nb)) = &nb_grads {
            self.params.gather_grads(&ctx, &mut enc, g, &nb.splats, size, Gather { colour: false, stats: false })?;
        }
        if plan.plane {
            let p = &self.params;
            plane_loss(
                &ctx,
                &mut enc,
                &p.params[2],
                &renders.reference.splats,
                p.count,
                cfg.lambda_plane,
                &p.grads[2],
                &s.plane_terms,
            )?;
        }
        Ok(enc)
    }

    /// One Adam step on each parameter group the stage trains, and on the environment cubemap in
    /// the material stage.
    fn optimise(&mut self, plan: &StepPlan, enc: &mut wgpu::CommandEncoder) -> Result<()> {
        let ctx = &self.ctx;
        let cfg = &self.config;
        let lrs = cfg.learning_rates(plan.it, self.extent);
        for (g, (_, width)) in GROUPS.iter().enumerate().filter(|(g, _)| group_trains(*g, plan.materials)) {
            let p = AdamParams { lr: lrs[g], beta1: BETA1, beta2: BETA2, eps: cfg.adam_eps, step: plan.it };
            let n = self.params.count * *width as u32;
            let q = &self.params;
            adam_step(ctx, enc, &q.params[g], &q.grads[g], &q.m[g], &q.v[g], n, &p)?;
        }
        if let Some(m) = self.materials.as_ref().filter(|_| plan.materials) {
            m.record_env_step(ctx, enc, cfg, plan.it - cfg.material_from_iter)?;
        }
        Ok(())
    }

    /// Submits `enc` with a copy of the terms of the losses that ran, side by side, and reads them
    /// back at once (the step's one read-back).
    fn read_terms(
        &self,
        plan: &StepPlan,
        renders: &StepRenders,
        s: &Scratch,
        mut enc: wgpu::CommandEncoder,
    ) -> Result<StepTerms> {
        let ctx = &self.ctx;
        let masked = self.data.has_masks();
        let materials = self.materials.as_ref().filter(|_| plan.materials);
        let mut copy = |src: &wgpu::Buffer, at: u64, floats: u64, on: bool| {
            if on {
                enc.copy_buffer_to_buffer(src, 0, &s.readback, 4 * at, Some(4 * floats));
            }
        };
        copy(&s.terms, Readback::RGB, 2, materials.is_none());
        copy(&s.bce_terms, Readback::BCE, 1, masked);
        copy(&s.plane_terms, Readback::PLANE, 1, plan.plane);
        copy(&s.dn_terms, Readback::DN, 1, plan.geometry);
        copy(&s.mv_terms, Readback::MV, 3, renders.neighbour.is_some());
        if let Some(m) = materials {
            m.copy_terms(&mut enc, &s.readback, Readback::MATERIAL);
        }
        ctx.queue.submit([enc.finish()]);
        let t: Vec<f32> = ctx.read(&s.readback, Readback::LEN)?;
        let at = |k: u64, on: bool| if on { t[k as usize] } else { 0.0 };
        let material = match materials {
            Some(_) => MaterialTerms::from_floats(&t[Readback::MATERIAL as usize..], renders.nearby.is_some()),
            None => MaterialTerms { l1: t[0], ssim: t[1], ..Default::default() },
        };
        let m = &t[Readback::MV as usize..];
        let multiview = match renders.neighbour {
            Some(_) => {
                self.config.lambda_mv * (self.config.mv_geo_weight * (m[0] + m[1]) + self.config.mv_ncc_weight * m[2])
            }
            None => 0.0,
        };
        Ok(StepTerms {
            material,
            alpha_bce: at(Readback::BCE, masked),
            plane: at(Readback::PLANE, plan.plane),
            depth_normal: at(Readback::DN, plan.geometry),
            multiview,
        })
    }

    /// The step's report: its terms and the weighted total (GS-2M's loss), refused when not finite.
    fn report(&self, it: u32, t: &StepTerms) -> Result<StepReport> {
        let cfg = &self.config;
        let mt = &t.material;
        let (l1, ssim) = (mt.l1, mt.ssim);
        let smoothness =
            cfg.lambda_normal_tv * mt.normal_tv + cfg.lambda_smooth * mt.rough_tv + cfg.lambda_albedo_tv * mt.albedo_tv;
        let loss = (1.0 - cfg.lambda_dssim) * l1
            + cfg.lambda_dssim * (1.0 - ssim)
            + cfg.lambda_alpha * t.alpha_bce
            + cfg.lambda_plane * t.plane
            + cfg.lambda_dn * t.depth_normal
            + t.multiview
            + cfg.lambda_ro * mt.ro
            + smoothness;
        if !loss.is_finite() {
            return Err(Error::bad_input(
                "training",
                format!("the loss became {loss} at iteration {it}; lower the learning rates or resume from the last checkpoint"),
            ));
        }
        Ok(StepReport {
            iteration: it,
            loss,
            l1,
            ssim,
            alpha_bce: t.alpha_bce,
            plane: t.plane,
            depth_normal: t.depth_normal,
            multiview: t.multiview,
            roughness: mt.ro,
            smoothness,
            num_gaussians: self.num_gaussians(),
        })
    }

    /// Reads everything back, applies densification / opacity reset / trim as scheduled, re-uploads.
    fn refine(&mut self, it: u32) -> Result<()> {
        let ctx = self.ctx.clone();
        let mut host = self.params.read_groups(&ctx, &self.params.params)?;
        let mut m = self.params.read_groups(&ctx, &self.params.m)?;
        let mut v = self.params.read_groups(&ctx, &self.params.v)?;
        let mut stats: Vec<f32> = ctx.read(&self.params.stats, 4 * host.len())?;
        let cfg = self.config.clone();
        if cfg.densifies_at(it) {
            let d = densify::decide(&host, &stats, &cfg, it, self.extent);
            densify::apply(&mut host, &mut m, &mut v, &d, &mut self.rng);
            stats = vec![0.0; 4 * host.len()];
        }
        if cfg.trims_at(it) {
            let seen = self.views_observing(&host)?;
            let keep: Vec<bool> = seen.iter().map(|&s| s >= cfg.trim_min_views).collect();
            for h in [&mut host, &mut m, &mut v] {
                h.retain(&keep);
            }
            stats =
                stats.chunks_exact(4).zip(&keep).filter(|(_, k)| **k).flat_map(|(s, _)| s.iter().copied()).collect();
        }
        if cfg.resets_opacity_at(it) {
            densify::reset_opacity(&mut host, &mut m, &mut v, cfg.opacity_reset_value);
        }
        if cfg.raises_opacity_at(it) {
            densify::raise_opacity(&mut host, &mut m, &mut v, cfg.opacity_raise_value);
        }
        if host.is_empty() {
            return Err(Error::bad_input(
                "training",
                format!(
                    "every Gaussian was pruned at iteration {it}; check the poses and images, or lower prune_opacity"
                ),
            ));
        }
        let sh = self.params.render.sh_degree;
        self.params = ParamBuffers::upload(&ctx, &host, Some((&m, &v)), Some(&stats))?;
        self.params.render.sh_degree = sh;
        Ok(())
    }

    /// For each Gaussian of `host`, the number of training views in which it is blended (T > 0.5).
    fn views_observing(&self, host: &HostParams) -> Result<Vec<u32>> {
        let ctx = &self.ctx;
        let p = ParamBuffers::upload(ctx, host, None, None)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        p.activate(ctx, &mut enc)?;
        ctx.queue.submit([enc.finish()]);
        let mut seen = vec![0u32; host.len()];
        let mut render_buffers = p.render;
        render_buffers.sh_degree = Some(0);
        for view in &self.data.views {
            let state = render::render(ctx, &render_buffers, &view.camera, &RenderOptions::default())?;
            let observe: Vec<u32> = ctx.read(&state.observe, host.len())?;
            for (s, o) in seen.iter_mut().zip(observe) {
                *s += u32::from(o > 0);
            }
        }
        Ok(seen)
    }

    /// Renders the current scene from `camera`; with materials, also its material maps (the
    /// albedo, roughness, metallic, diffuse, specular and PBR images under the learned light).
    pub fn render(&self, camera: &Camera, background: Option<[f32; 3]>) -> Result<(GBuffer, Option<MaterialMaps>)> {
        let ctx = &self.ctx;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.params.activate(ctx, &mut enc)?;
        ctx.queue.submit([enc.finish()]);
        let mut scene = self.params.render.clone();
        scene.num_features = if self.materials.is_some() { MATERIAL_FEATURES } else { 0 };
        let state = render::render(ctx, &scene, camera, &RenderOptions { background, ..Default::default() })?;
        let g = GBuffer::read(ctx, &state)?;
        let maps = match &self.materials {
            Some(m) => Some(m.maps(ctx, &state, &g, camera, background.unwrap_or([0.0; 3]))?),
            None => None,
        };
        Ok((g, maps))
    }

    /// The learned environment as an equirectangular `[width/2, width, 3]` image of linear
    /// radiance (+Y up at row 0), or None without materials.
    pub fn environment(&self, width: u32) -> Result<Option<Vec<f32>>> {
        self.materials.as_ref().map(|m| m.equirect(&self.ctx, width)).transpose()
    }

    /// The raw parameters, read back.
    pub fn host_params(&self) -> Result<HostParams> {
        self.params.read_groups(&self.ctx, &self.params.params)
    }

    /// Everything needed to continue this run bit-identically.
    pub fn checkpoint(&self) -> Result<Checkpoint> {
        let ctx = &self.ctx;
        Ok(Checkpoint {
            iteration: self.iteration,
            rng_state: self.rng.state(),
            queue: self.queue.clone(),
            params: self.host_params()?,
            m: self.params.read_groups(ctx, &self.params.m)?,
            v: self.params.read_groups(ctx, &self.params.v)?,
            stats: ctx.read(&self.params.stats, 4 * self.num_gaussians())?,
            env: match &self.materials {
                Some(m) => {
                    let n = m.env.num_floats() as usize;
                    Some(EnvState {
                        resolution: m.env.resolution,
                        texels: m.env.read(ctx)?,
                        m: ctx.read(&m.env.adam_m, n)?,
                        v: ctx.read(&m.env.adam_v, n)?,
                    })
                }
                None => None,
            },
        })
    }

    /// Writes a checkpoint atomically.
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        self.checkpoint()?.save(path)
    }

    /// Continues a run from a checkpoint of the same dataset and configuration.
    pub fn resume(ctx: Arc<GpuContext>, data: Dataset, config: TrainConfig, path: &Path) -> Result<Self> {
        data.validate()?;
        let c = Checkpoint::load(path)?;
        if c.queue.iter().any(|&q| q as usize >= data.views.len()) {
            return Err(Error::bad_input(
                path.display().to_string(),
                "the checkpoint refers to views this dataset does not have; resume with the dataset it was trained on",
            ));
        }
        let mut t = Self::assemble(
            ctx,
            data,
            config,
            &c.params,
            Some((&c.m, &c.v)),
            Some(&c.stats),
            c.iteration,
            c.rng_state,
            c.queue,
            c.env.as_ref(),
        )?;
        t.params.render.sh_degree = Some(t.config.sh_degree_at(c.iteration.max(1)));
        Ok(t)
    }

    /// Writes the scene in the INRIA 3DGS splat layout.
    pub fn export_splats(&self, path: &Path) -> Result<()> {
        super::splats_ply::write_splats(path, &self.host_params()?)
    }
}
