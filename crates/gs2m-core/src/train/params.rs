//! The optimised parameters: raw (pre-activation) structure-of-arrays buffers on the GPU, their
//! Adam moments, and a host copy used by densification, checkpoints and export.

use crate::error::Result;
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};
use crate::render::GaussianBuffers;

/// SH coefficients per Gaussian beyond DC (degree 3).
pub const NUM_REST: usize = 15;

/// Parameter groups.
pub const NUM_GROUPS: usize = 9;

/// A parameter group: its name, floats per Gaussian. Albedo and roughness are sigmoid logits
/// (GS-2M §3.2), blended by the renderer as its features 0..3 and 3; so is the metallic, feature 4
/// where it is learned (`TrainConfig::learn_metallic`; otherwise it stays at its initial value).
pub const GROUPS: [(&str, usize); NUM_GROUPS] = [
    ("means", 3),
    ("quats", 4),
    ("log_scales", 3),
    ("logits", 1),
    ("sh_dc", 3),
    ("sh_rest", 3 * NUM_REST),
    ("albedo", 3),
    ("roughness", 1),
    ("metallic", 1),
];

/// Whether Adam steps group `g` (of [`GROUPS`]) in a step of the material stage
/// (`material_stage`) or of the stages before it. L_pbr replaces L_rgb in the material stage, so
/// the SH colour is frozen there (the reference lets Adam's momentum drift it); albedo and
/// roughness have gradients only there, the metallic only where it is learned.
pub fn group_trains(g: usize, material_stage: bool, learn_metallic: bool) -> bool {
    match GROUPS[g].0 {
        "sh_dc" | "sh_rest" => !material_stage,
        "albedo" | "roughness" => material_stage,
        "metallic" => material_stage && learn_metallic,
        _ => true,
    }
}

/// What [`ParamBuffers::gather_grads`] takes from one render's gradients besides the geometry's.
#[derive(Clone, Copy, Debug)]
pub struct Gather {
    /// The SH colour's: false where no loss read that render's colour (its gradient is zero).
    pub colour: bool,
    /// This view's densification statistics.
    pub stats: bool,
}

/// Renderer features of the material stage: albedo (3), roughness (1) and, where it is learned,
/// metallic (1).
pub const fn material_features(learn_metallic: bool) -> u32 {
    if learn_metallic {
        5
    } else {
        4
    }
}

/// The most material features a render blends.
pub const MAX_MATERIAL_FEATURES: u32 = material_features(true);

/// The raw albedo and roughness a new Gaussian starts with (sigmoid(1) ≈ 0.73, as the reference).
pub const MATERIAL_INIT_LOGIT: f32 = 1.0;

/// The raw metallic a new Gaussian starts with: 0.5, no lean to metal or dielectric.
pub const METALLIC_INIT_LOGIT: f32 = 0.0;

/// Host copy of every group, row-major `[N, width]` each, in [`GROUPS`] order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HostParams {
    /// One vector per group.
    pub groups: [Vec<f32>; NUM_GROUPS],
}

impl HostParams {
    /// N.
    pub fn len(&self) -> usize {
        self.groups[3].len()
    }

    /// True when there is no Gaussian.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Row `i` of group `g`.
    pub fn row(&self, g: usize, i: usize) -> &[f32] {
        let w = GROUPS[g].1;
        &self.groups[g][i * w..(i + 1) * w]
    }

    /// Keeps the rows for which `keep` is true, in order.
    pub fn retain(&mut self, keep: &[bool]) {
        for (g, (_, w)) in GROUPS.iter().enumerate() {
            let old = std::mem::take(&mut self.groups[g]);
            self.groups[g] =
                old.chunks_exact(*w).zip(keep).filter(|(_, k)| **k).flat_map(|(r, _)| r.iter().copied()).collect();
        }
    }

    /// Appends one row per group.
    pub fn push(&mut self, rows: [&[f32]; NUM_GROUPS]) {
        for (g, r) in rows.iter().enumerate() {
            self.groups[g].extend_from_slice(r);
        }
    }
}

gpu_struct! {
    /// `TrainParams` of train.wgsl.
    pub struct TrainParams {
        /// N.
        pub num_gaussians: u32,
        /// SH coefficients beyond DC.
        pub num_rest: u32,
        /// Image width (densification statistics, compositing).
        pub width: u32,
        /// Image height.
        pub height: u32,
        /// Background of the target.
        pub background: [f32; 3],
        /// Pixels of the target.
        pub num_pixels: u32,
        /// Material features F (4, or 5 with a learned metallic).
        pub num_features: u32,
        /// Padding.
        pub pad: [u32; 3],
    }
}

/// The layout of [`TrainParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<TrainParams>(kernel_specs().swap_remove(0))
}

/// Raw parameters, moments, gradients and activated render inputs on the GPU.
pub struct ParamBuffers {
    /// N.
    pub count: u32,
    /// Raw parameters per group.
    pub params: Vec<wgpu::Buffer>,
    /// Adam first moments per group.
    pub m: Vec<wgpu::Buffer>,
    /// Adam second moments per group.
    pub v: Vec<wgpu::Buffer>,
    /// Gradients per group (written every step).
    pub grads: Vec<wgpu::Buffer>,
    /// Densification statistics `[N, 4]`: Σ‖∇2D‖, Σ‖∇2D abs‖, views, max radius.
    pub stats: wgpu::Buffer,
    /// Material features F the activation writes and the material stage renders.
    pub material_features: u32,
    /// What the renderer reads (means and quats are the raw buffers themselves).
    pub render: GaussianBuffers,
}

fn train_spec(entry: &'static str) -> KernelSpec {
    KernelSpec::new(shaders::TRAIN, entry)
}

/// Every trainer kernel (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    [
        "activate",
        "activate_materials",
        "split_geom_grads",
        "split_color_grads",
        "split_material_grads",
        "accumulate_stats",
        "composite_target",
    ]
    .into_iter()
    .map(train_spec)
    .collect()
}

impl ParamBuffers {
    /// Uploads parameters and moments (`moments = None`: zeros), for `material_features` F.
    pub fn upload(
        ctx: &GpuContext,
        host: &HostParams,
        moments: Option<(&HostParams, &HostParams)>,
        stats: Option<&[f32]>,
        material_features: u32,
    ) -> Result<Self> {
        let n = host.len();
        let mut params = Vec::new();
        let mut ms = Vec::new();
        let mut vs = Vec::new();
        let mut grads = Vec::new();
        for (g, (name, w)) in GROUPS.iter().enumerate() {
            params.push(ctx.buffer_from(name, &host.groups[g])?);
            match moments {
                Some((m, v)) => {
                    ms.push(ctx.buffer_from("adam m", &m.groups[g])?);
                    vs.push(ctx.buffer_from("adam v", &v.groups[g])?);
                }
                None => {
                    ms.push(ctx.buffer_zeroed::<f32>("adam m", n * w)?);
                    vs.push(ctx.buffer_zeroed::<f32>("adam v", n * w)?);
                }
            }
            grads.push(ctx.buffer_zeroed::<f32>("grad", n * w)?);
        }
        let stats = match stats {
            Some(s) => ctx.buffer_from("stats", s)?,
            None => ctx.buffer_zeroed::<f32>("stats", 4 * n)?,
        };
        let render = GaussianBuffers {
            count: n as u32,
            num_coeffs: 1 + NUM_REST as u32,
            sh_degree: Some(0),
            num_features: 0,
            means: params[0].clone(),
            quats: params[1].clone(),
            scales: ctx.buffer_zeroed::<f32>("scales", 3 * n)?,
            opacities: ctx.buffer_zeroed::<f32>("opacities", n)?,
            colors: ctx.buffer_zeroed::<f32>("colors", 3 * (1 + NUM_REST) * n)?,
            features: ctx.buffer_zeroed::<f32>("features", material_features as usize * n)?,
        };
        Ok(Self { count: n as u32, params, m: ms, v: vs, grads, stats, material_features, render })
    }

    /// Reads one set of group buffers back.
    pub fn read_groups(&self, ctx: &GpuContext, which: &[wgpu::Buffer]) -> Result<HostParams> {
        let n = self.count as usize;
        let mut host = HostParams::default();
        for (g, (_, w)) in GROUPS.iter().enumerate() {
            host.groups[g] = ctx.read(&which[g], n * w)?;
        }
        Ok(host)
    }

    fn uniform(&self, ctx: &GpuContext, width: u32, height: u32) -> wgpu::Buffer {
        let tp = TrainParams {
            num_gaussians: self.count,
            num_rest: NUM_REST as u32,
            width,
            height,
            background: [0.0; 3],
            num_pixels: 0,
            num_features: self.material_features,
            pad: [0; 3],
        };
        ctx.params("train params", &tp)
    }

    /// Records the activations for the renderer: linear scales, opacities, packed SH colours and the
    /// material features (sigmoid albedo, roughness and a learned metallic, `[N, F]`).
    pub fn activate(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder) -> Result<()> {
        let u = self.uniform(ctx, 0, 0);
        let p = &self.params;
        record(
            ctx,
            enc,
            &train_spec("activate"),
            &[
                ("tp", &u),
                ("log_scales", &p[2]),
                ("logits", &p[3]),
                ("sh_dc", &p[4]),
                ("sh_rest", &p[5]),
                ("scales", &self.render.scales),
                ("opacities", &self.render.opacities),
                ("colors", &self.render.colors),
            ],
            Work::Threads(self.count),
        )?;
        record(
            ctx,
            enc,
            &train_spec("activate_materials"),
            &[
                ("tp", &u),
                ("albedo", &p[6]),
                ("roughness", &p[7]),
                ("metallic", &p[8]),
                ("features", &self.render.features),
            ],
            Work::Threads(self.count),
        )
    }

    /// Records clearing every parameter gradient (once per iteration, before the renders' chains).
    pub fn clear_grads(&self, enc: &mut wgpu::CommandEncoder) {
        for g in &self.grads {
            enc.clear_buffer(g, 0, None);
        }
    }

    /// Records the chain from the renderer's gradients to the raw-parameter gradients (added to
    /// what is there; the material groups too when that render blended the material features, the
    /// SH groups when `take.colour`), and (when `take.stats`) the densification statistics.
    pub fn gather_grads(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        grads: &crate::render::GradBuffers,
        splats: &wgpu::Buffer,
        size: [u32; 2],
        take: Gather,
    ) -> Result<()> {
        let u = self.uniform(ctx, size[0], size[1]);
        let g = &self.grads;
        record(
            ctx,
            enc,
            &train_spec("split_geom_grads"),
            &[
                ("tp", &u),
                ("v_geom", &grads.v_geom),
                ("scales_in", &self.render.scales),
                ("opacities_in", &self.render.opacities),
                ("g_means", &g[0]),
                ("g_quats", &g[1]),
                ("g_log_scales", &g[2]),
                ("g_logits", &g[3]),
            ],
            Work::Threads(self.count),
        )?;
        if take.colour {
            record(
                ctx,
                enc,
                &train_spec("split_color_grads"),
                &[("tp", &u), ("v_colors", &grads.v_colors), ("g_sh_dc", &g[4]), ("g_sh_rest", &g[5])],
                Work::Threads(self.count),
            )?;
        }
        if grads.num_features == self.material_features {
            record(
                ctx,
                enc,
                &train_spec("split_material_grads"),
                &[
                    ("tp", &u),
                    ("v_features", &grads.v_features),
                    ("features_in", &self.render.features),
                    ("g_albedo", &g[6]),
                    ("g_roughness", &g[7]),
                    ("g_metallic", &g[8]),
                ],
                Work::Threads(self.count),
            )?;
        }
        if take.stats {
            record(
                ctx,
                enc,
                &train_spec("accumulate_stats"),
                &[("tp", &u), ("v_splats", &grads.v_splats), ("splats", splats), ("stats", &self.stats)],
                Work::Threads(self.count),
            )?;
        }
        Ok(())
    }
}

/// Records `target = image + (1 − mask)·background` for `pixels` pixels.
pub fn composite_target(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    image: &wgpu::Buffer,
    mask: &wgpu::Buffer,
    out: &wgpu::Buffer,
    pixels: u32,
    background: [f32; 3],
) -> Result<()> {
    let tp = TrainParams {
        num_gaussians: 0,
        num_rest: 0,
        width: 0,
        height: 0,
        background,
        num_pixels: pixels,
        num_features: 0,
        pad: [0; 3],
    };
    let u = ctx.params("train params", &tp);
    record(
        ctx,
        enc,
        &train_spec("composite_target"),
        &[("tp", &u), ("image", image), ("mask", mask), ("target_image", out)],
        Work::Threads(pixels),
    )
}
