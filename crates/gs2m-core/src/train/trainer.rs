//! One training run: per iteration, all on the GPU — activate → render → L1 + D-SSIM (+ BCE on
//! alpha with masks; the geometric terms after the bootstrap; in the material stage the PBR image
//! replaces the colour and L_ro, L_tv, L_sm join) → backward → gradient chain and statistics →
//! Adam — then, on schedule, densification, opacity reset and multi-view trim through one host
//! read-back. The step's stages are in [`stages`], the refinement in [`refine`].

mod refine;
mod stages;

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
use super::params::{
    composite_target, group_trains, material_features, Gather, HostParams, ParamBuffers, GROUPS, MAX_MATERIAL_FEATURES,
};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::loss::geometry::{depth_normal_loss, plane_loss};
use crate::loss::image::{bce, l1_dssim, ImageView};
use crate::loss::multiview::{self, multiview_loss, MultiViewWeights, MvSide};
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
const GRAD_CHANNELS: usize = GEOM_CHANNELS + MAX_MATERIAL_FEATURES as usize + 2;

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
        if config.learn_metallic && !config.materials {
            return Err(Error::bad_input(
                "learn_metallic",
                "a learned metallic needs the material stage; set materials=True or learn_metallic=False",
            ));
        }
        let views = dataset::upload(&ctx, &data)?;
        let materials = match (config.materials, env) {
            (false, _) => None,
            (true, None) => Some(Materials::new(&ctx, &config)?),
            (true, Some(e)) => {
                let map = EnvMap::from_texels(&ctx, e.resolution, &e.texels)?;
                ctx.queue.write_buffer(&map.adam_m, 0, bytemuck::cast_slice(&e.m));
                ctx.queue.write_buffer(&map.adam_v, 0, bytemuck::cast_slice(&e.v));
                Some(Materials::with_env(&ctx, map, &config)?)
            }
        };
        let params = ParamBuffers::upload(&ctx, host, moments, stats, material_features(config.learn_metallic))?;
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

    /// Renders the current scene from `camera`; with materials, also its material maps (the
    /// albedo, roughness, metallic, diffuse, specular and PBR images under the learned light).
    /// `first_surface`: the depth map's kind (`RenderOptions::first_surface`; None: the method's).
    pub fn render(
        &self,
        camera: &Camera,
        background: Option<[f32; 3]>,
        first_surface: Option<f32>,
    ) -> Result<(GBuffer, Option<MaterialMaps>)> {
        let ctx = &self.ctx;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.params.activate(ctx, &mut enc)?;
        ctx.queue.submit([enc.finish()]);
        let mut scene = self.params.render.clone();
        scene.num_features = if self.materials.is_some() { self.params.material_features } else { 0 };
        let state =
            render::render(ctx, &scene, camera, &RenderOptions { background, first_surface, ..Default::default() })?;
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

    /// The raw parameters of group `g` of [`GROUPS`] (`[N, width]` row-major), read back: the
    /// live viewer's snapshot, lighter than [`Self::host_params`] (it skips the 45 SH rest floats
    /// a Gaussian carries). A copy to a staging buffer: the run's state and bits are untouched.
    pub fn read_group(&self, g: usize) -> Result<Vec<f32>> {
        self.ctx.read(&self.params.params[g], self.num_gaussians() * GROUPS[g].1)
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
