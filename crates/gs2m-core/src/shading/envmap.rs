//! The learnable environment cubemap and its prefiltered maps (method §4.4).
//!
//! [`EnvMap`]: `[6, R, R, 3]` texels in WORLD axes (nvdiffrec / OpenGL face layout, see
//! shaders/cube.wgsl), initialised `U(0,1)·0.5 + 0.25`, with its gradient and Adam moments.
//! [`EnvMips`]: what [`build_mips`] rebuilds from the base every iteration, all linear in the
//! texels: the 2×2 average-pooled chain R, R/2, …, 16 (L levels), each level k prefiltered with
//! the GGX lobe of roughness `r_k = k/(L−2)·(0.5 − 0.04) + 0.04` for k < L − 1 and 1.0 for the
//! 16² level (for R = 512: 0.04, 0.155, 0.27, 0.385, 0.5, 1.0 as in the reference), and the 16²
//! cosine-convolved irradiance map (from the pooled 16² level before its filtering, as the code).
//!
//! Kernels (shaders/envmap.wgsl), in [`build_mips`] order: `env_pool` per level, `env_prefilter`
//! per level, `env_diffuse`; [`build_mips_backward`] records their exact transposes as gathers:
//! `env_prefilter_backward` per level, `env_diffuse_backward`, `env_pool_backward` from the
//! coarsest level up (the exact adjoint of the average pool: every fine texel receives ¼ of its
//! parent's gradient — not the reference's bilinear resampling), `env_add_base`.
//!
//! Choices (documented deviations): the texel solid angle Ω is the exact one of the texel's
//! square (atan2 formula) instead of nvdiffrec's atan-difference product (which is off by one
//! texel on half of each face), so the irradiance of a constant environment is that constant; the
//! prefilter's lobe cut-off is the reference's (99 % of ∫D dθ over [0, π/2], 10⁶ samples), applied
//! to L·R, and its texel bounds are a conservative analytic box per face (a geodesic polygon
//! around the cap), not pre-computed tables. Bilinear lookups clamp inside a face (no seam
//! filtering). A level whose lobe is wide reads a coarser pooled level instead of its own (the
//! coarsest whose texels still put [`MIN_CAP_TEXELS`] across the cap's radius, see
//! [`source_levels`]): the cost of a level is its texels × the cap's texels, so the wide lobes of
//! the rough levels dominated (0.34 s of a 0.43 s rebuild at R = 64 on lavapipe) while a lobe tens
//! of degrees wide gains nothing from finer input texels. The reference filters every level from
//! itself.

use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};
use crate::rng::SplitMix64;
use crate::train::adam::{adam_step, AdamParams};
use bytemuck::Zeroable;

/// The coarsest level of the chain (`LIGHT_MIN_RES`), also the irradiance map's resolution.
pub const LIGHT_MIN_RES: u32 = 16;
/// Most levels a chain may have (R ≤ 16·2¹¹).
pub const MAX_LEVELS: usize = 12;
/// Roughness of level 0.
pub const MIN_ROUGHNESS: f64 = 0.04;
/// Roughness of level L − 2.
pub const MAX_ROUGHNESS: f64 = 0.5;
/// Fraction of ∫D dθ the prefilter lobe keeps.
pub const LOBE_CUTOFF: f64 = 0.99;
/// Samples of θ ∈ [0, π/2] for the cut-off (as the reference).
pub const CUTOFF_SAMPLES: usize = 1_000_000;
/// Vertices of the geodesic polygon bounding a lobe (mirrors `CAP_SAMPLES` in envmap.wgsl).
pub const CAP_SAMPLES: u32 = 16;
/// A level is prefiltered from the coarsest pooled level with at least this many texel widths
/// (π/2 / resolution) across its lobe's cut-off radius.
pub const MIN_CAP_TEXELS: f64 = 6.0;

gpu_struct! {
    /// `EnvParams` of cube.wgsl, byte for byte.
    pub(crate) struct EnvParams {
        pub level: u32,
        pub num_levels: u32,
        pub base_res: u32,
        pub diffuse_offset: u32,
        pub total_texels: u32,
        pub width: u32,
        pub height: u32,
        pub pad: u32,
        /// Per level: R_k, first texel, first Ω entry, source level.
        pub lv: [[u32; 4]; MAX_LEVELS],
        /// Per level: cos θ_cut, α², tan of the bounding radius, roughness.
        pub lobe: [[f32; 4]; MAX_LEVELS],
    }
}

/// The layout of [`EnvParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<EnvParams>(kernel_specs().swap_remove(0))
}

/// Checks a cubemap resolution: 16·2ᵏ with at most [`MAX_LEVELS`] levels.
pub fn check_resolution(resolution: u32) -> Result<()> {
    let ok = resolution >= LIGHT_MIN_RES
        && resolution % LIGHT_MIN_RES == 0
        && (resolution / LIGHT_MIN_RES).is_power_of_two()
        && level_resolutions(resolution).len() <= MAX_LEVELS;
    if !ok {
        return Err(Error::bad_input(
            "cubemap resolution",
            format!("is {resolution}; it must be 16·2^k (16, 32, …, 512, …) with at most {MAX_LEVELS} mip levels"),
        ));
    }
    Ok(())
}

/// The chain's resolutions R, R/2, …, 16.
pub fn level_resolutions(resolution: u32) -> Vec<u32> {
    let mut v = vec![resolution.max(1)];
    while let Some(&last) = v.last() {
        if last <= LIGHT_MIN_RES || v.len() > MAX_LEVELS {
            break;
        }
        v.push(last / 2);
    }
    v
}

/// The pooled level each prefiltered level reads: itself, or the coarsest level s ≥ k whose texels
/// still put [`MIN_CAP_TEXELS`] across the lobe's radius acos(`cos_cut[k]`).
pub fn source_levels(levels: &[u32], cos_cut: &[f64]) -> Vec<usize> {
    (0..levels.len())
        .map(|k| {
            let theta = cos_cut[k].clamp(-1.0, 1.0).acos();
            let mut s = k;
            while s + 1 < levels.len()
                && theta * f64::from(levels[s + 1]) / std::f64::consts::FRAC_PI_2 >= MIN_CAP_TEXELS
            {
                s += 1;
            }
            s
        })
        .collect()
}

/// GGX roughness of each of `num_levels` prefiltered levels.
pub fn level_roughness(num_levels: usize) -> Vec<f64> {
    (0..num_levels)
        .map(|k| {
            if k + 1 == num_levels {
                1.0
            } else if num_levels <= 2 {
                MIN_ROUGHNESS
            } else {
                k as f64 / (num_levels - 2) as f64 * (MAX_ROUGHNESS - MIN_ROUGHNESS) + MIN_ROUGHNESS
            }
        })
        .collect()
}

/// GGX D(α², cos θh) = α² / (π((cos θh)²(α² − 1) + 1)²), cos clamped to [0, 1].
pub fn ndf_ggx(alpha2: f64, cos_h: f64) -> f64 {
    let c = cos_h.clamp(0.0, 1.0);
    let d = (c * alpha2 - c) * c + 1.0;
    alpha2 / (d * d * std::f64::consts::PI)
}

/// cos θ_cut of a roughness r: the first of [`CUTOFF_SAMPLES`] θ ∈ [0, π/2] (linspace) where the
/// running sum of D(r⁴, cos θ) reaches [`LOBE_CUTOFF`] of the total (nvdiffrec `__ndfBounds`).
pub fn lobe_cutoff(roughness: f64) -> f64 {
    let alpha2 = roughness.powi(4);
    let n = CUTOFF_SAMPLES;
    let theta = |i: usize| std::f64::consts::FRAC_PI_2 * i as f64 / (n - 1) as f64;
    let total: f64 = (0..n).map(|i| ndf_ggx(alpha2, theta(i).cos())).sum();
    let mut acc = 0.0;
    for i in 0..n {
        acc += ndf_ggx(alpha2, theta(i).cos());
        if acc >= total * LOBE_CUTOFF {
            return theta(i).cos();
        }
    }
    0.0
}

/// Exact solid angle of texel (x, y) of a face at resolution `res` (same on every face).
pub fn texel_solid_angle(x: u32, y: u32, res: u32) -> f64 {
    let n = f64::from(res);
    let (u0, u1) = (2.0 * f64::from(x) / n - 1.0, 2.0 * f64::from(x + 1) / n - 1.0);
    let (v0, v1) = (2.0 * f64::from(y) / n - 1.0, 2.0 * f64::from(y + 1) / n - 1.0);
    let a = |u: f64, v: f64| (u * v).atan2((u * u + v * v + 1.0).sqrt());
    a(u1, v1) - a(u0, v1) - a(u1, v0) + a(u0, v0)
}

/// The learnable environment: `[6, R, R, 3]` texels with their gradient and Adam moments.
pub struct EnvMap {
    /// Face resolution R.
    pub resolution: u32,
    /// `[6, R, R, 3]` learnable texels (radiance, clamped ≥ 0 after each step).
    pub base: wgpu::Buffer,
    /// `[6, R, R, 3]` dL/dtexel; [`build_mips_backward`] ADDS into whichever buffer it is given.
    pub grad: wgpu::Buffer,
    /// Adam first moments.
    pub adam_m: wgpu::Buffer,
    /// Adam second moments.
    pub adam_v: wgpu::Buffer,
}

impl EnvMap {
    /// A cubemap of face resolution `resolution` (16·2ᵏ) initialised `U(0,1)·0.5 + 0.25`
    /// (SplitMix64 from `seed`).
    pub fn new(ctx: &GpuContext, resolution: u32, seed: u64) -> Result<Self> {
        check_resolution(resolution)?;
        let mut rng = SplitMix64::new(seed);
        let n = 18 * (resolution as usize).pow(2);
        let texels: Vec<f32> = (0..n).map(|_| (rng.next_f64() * 0.5 + 0.25) as f32).collect();
        Self::from_texels(ctx, resolution, &texels)
    }

    /// A cubemap holding `texels` (`[6, R, R, 3]`).
    pub fn from_texels(ctx: &GpuContext, resolution: u32, texels: &[f32]) -> Result<Self> {
        check_resolution(resolution)?;
        let n = 18 * (resolution as usize).pow(2);
        if texels.len() != n {
            return Err(Error::bad_input(
                "cubemap texels",
                format!("has {} floats, [6, {resolution}, {resolution}, 3] needs {n}", texels.len()),
            ));
        }
        Ok(Self {
            resolution,
            base: ctx.buffer_from("envmap base", texels)?,
            grad: ctx.buffer_zeroed::<f32>("envmap grad", n)?,
            adam_m: ctx.buffer_zeroed::<f32>("envmap adam m", n)?,
            adam_v: ctx.buffer_zeroed::<f32>("envmap adam v", n)?,
        })
    }

    /// Floats in the base: 6·R²·3.
    pub fn num_floats(&self) -> u32 {
        18 * self.resolution * self.resolution
    }

    /// Reads the texels back.
    pub fn read(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
        ctx.read(&self.base, self.num_floats() as usize)
    }

    /// Records a clear of [`EnvMap::grad`].
    pub fn zero_grad(&self, enc: &mut wgpu::CommandEncoder) {
        enc.clear_buffer(&self.grad, 0, None);
    }

    /// Records one Adam step of the texels from [`EnvMap::grad`] (`adam_step`; the reference uses
    /// lr 0.05, betas (0.9, 0.999) and ε = 1e-8 for the cubemap, method §1.2), then clamps the texels at 0.
    pub fn step(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, params: &AdamParams) -> Result<()> {
        adam_step(ctx, enc, &self.base, &self.grad, &self.adam_m, &self.adam_v, self.num_floats(), params)?;
        let mut p = EnvParams::zeroed();
        p.base_res = self.resolution;
        let ep = ctx.params("env clamp params", &p);
        record(ctx, enc, &spec("env_clamp"), &[("ep", &ep), ("base", &self.base)], Work::Threads(self.num_floats()))
    }
}

/// The maps [`build_mips`] derives from an [`EnvMap`], their gradients, and the fixed tables.
pub struct EnvMips {
    /// Face resolution R of the base.
    pub resolution: u32,
    /// Resolution of each level, R down to 16.
    pub levels: Vec<u32>,
    /// First texel of each level in `pooled`, `maps`, `wsum` (a texel is 3 floats, 1 in `wsum`).
    pub offsets: Vec<u32>,
    /// GGX roughness of each prefiltered level.
    pub roughness: Vec<f64>,
    /// cos θ_cut of each level's lobe.
    pub cos_cut: Vec<f64>,
    /// The pooled level each prefiltered level reads ([`source_levels`]).
    pub source: Vec<usize>,
    /// First texel of the irradiance map in `maps` (after the levels).
    pub diffuse_offset: u32,
    /// Texels in `maps`: every level plus the 6·16² irradiance map.
    pub total_texels: u32,
    /// The average-pooled chain, level 0 = a copy of the base.
    pub pooled: wgpu::Buffer,
    /// The prefiltered specular levels followed by the irradiance map, `[total_texels, 3]`.
    pub maps: wgpu::Buffer,
    /// dL/dmaps, same layout; `shade_backward` ADDS into it, [`build_mips_backward`] reads it.
    pub grad_maps: wgpu::Buffer,
    /// Scratch of [`build_mips_backward`]: dL/dpooled.
    pub grad_pooled: wgpu::Buffer,
    /// Σw of each prefiltered texel (the backward divides by it).
    pub wsum: wgpu::Buffer,
    /// Texel solid angles, R_k² per level (the same on every face).
    pub omega: wgpu::Buffer,
    params: Vec<wgpu::Buffer>,
}

impl EnvMips {
    /// Allocates the maps of a cubemap of face resolution `resolution` and fills the tables.
    pub fn new(ctx: &GpuContext, resolution: u32) -> Result<Self> {
        check_resolution(resolution)?;
        let levels = level_resolutions(resolution);
        let l = levels.len();
        let roughness = level_roughness(l);
        let cos_cut: Vec<f64> = roughness.iter().map(|&r| lobe_cutoff(r)).collect();
        let source = source_levels(&levels, &cos_cut);
        let mut p = EnvParams::zeroed();
        let (mut texel, mut om) = (0u32, 0u32);
        let mut offsets = Vec::with_capacity(l);
        let mut omega = Vec::new();
        let widen = (std::f64::consts::PI / f64::from(CAP_SAMPLES)).cos();
        for (k, &res) in levels.iter().enumerate() {
            offsets.push(texel);
            p.lv[k] = [res, texel, om, source[k] as u32];
            let c = cos_cut[k];
            let tan_b = if c > 1e-6 { (1.0 - c * c).max(0.0).sqrt() / c / widen } else { 1e30 };
            p.lobe[k] = [c as f32, roughness[k].powi(4) as f32, tan_b as f32, roughness[k] as f32];
            texel += 6 * res * res;
            om += res * res;
            for y in 0..res {
                for x in 0..res {
                    omega.push(texel_solid_angle(x, y, res) as f32);
                }
            }
        }
        let diffuse_offset = texel;
        let total_texels = texel + 6 * LIGHT_MIN_RES * LIGHT_MIN_RES;
        p.num_levels = l as u32;
        p.base_res = resolution;
        p.diffuse_offset = diffuse_offset;
        p.total_texels = total_texels;
        let params = (0..l)
            .map(|k| {
                let mut q = p;
                q.level = k as u32;
                ctx.params("env params", &q)
            })
            .collect();
        let floats = 3 * total_texels as usize;
        Ok(Self {
            resolution,
            offsets,
            roughness,
            cos_cut,
            source,
            diffuse_offset,
            total_texels,
            pooled: ctx.buffer_zeroed::<f32>("env pooled", 3 * diffuse_offset as usize)?,
            maps: ctx.buffer_zeroed::<f32>("env maps", floats)?,
            grad_maps: ctx.buffer_zeroed::<f32>("env grad maps", floats)?,
            grad_pooled: ctx.buffer_zeroed::<f32>("env grad pooled", 3 * diffuse_offset as usize)?,
            wsum: ctx.buffer_zeroed::<f32>("env weight sums", diffuse_offset as usize)?,
            omega: ctx.buffer_from("env solid angles", &omega)?,
            levels,
            params,
        })
    }

    /// Number of specular levels L.
    pub fn num_levels(&self) -> usize {
        self.levels.len()
    }

    /// Records a clear of [`EnvMips::grad_maps`] (before the iteration's `shade_backward` calls).
    pub fn zero_grads(&self, enc: &mut wgpu::CommandEncoder) {
        enc.clear_buffer(&self.grad_maps, 0, None);
    }

    /// The parameter block of level k.
    pub(crate) fn params(&self, k: usize) -> Result<&wgpu::Buffer> {
        self.params
            .get(k)
            .ok_or_else(|| Error::bad_input("env level", format!("{k} is past the {} levels", self.levels.len())))
    }
}

fn spec(entry: &'static str) -> KernelSpec {
    KernelSpec::new(shaders::ENVMAP, entry)
}

/// Every kernel variant of this module (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    [
        "env_pool",
        "env_prefilter",
        "env_prefilter_backward",
        "env_diffuse",
        "env_diffuse_backward",
        "env_pool_backward",
        "env_add_base",
        "env_clamp",
        "env_equirect",
    ]
    .into_iter()
    .map(spec)
    .collect()
}

fn check_pair(env: &EnvMap, mips: &EnvMips) -> Result<()> {
    if env.resolution != mips.resolution {
        return Err(Error::bad_input(
            "EnvMips",
            format!("were made for R = {}, the cubemap has R = {}", mips.resolution, env.resolution),
        ));
    }
    Ok(())
}

fn texels(res: u32) -> u32 {
    6 * res * res
}

/// Records the rebuild of `out` from `env.base`: pooled chain, prefiltered levels, irradiance.
pub fn build_mips(ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, env: &EnvMap, out: &EnvMips) -> Result<()> {
    check_pair(env, out)?;
    enc.copy_buffer_to_buffer(&env.base, 0, &out.pooled, 0, Some(4 * u64::from(env.num_floats())));
    for k in 1..out.levels.len() {
        record(
            ctx,
            enc,
            &spec("env_pool"),
            &[("ep", out.params(k)?), ("pooled", &out.pooled)],
            Work::Threads(texels(out.levels[k])),
        )?;
    }
    for k in 0..out.levels.len() {
        let b = [
            ("ep", out.params(k)?),
            ("pooled_in", &out.pooled),
            ("omega", &out.omega),
            ("maps", &out.maps),
            ("wsum", &out.wsum),
        ];
        record(ctx, enc, &spec("env_prefilter"), &b, Work::Threads(texels(out.levels[k])))?;
    }
    let last = out.params(out.levels.len() - 1)?;
    let b = [("ep", last), ("pooled_in", &out.pooled), ("omega", &out.omega), ("maps", &out.maps)];
    record(ctx, enc, &spec("env_diffuse"), &b, Work::Threads(texels(LIGHT_MIN_RES)))
}

/// Records the transpose of [`build_mips`]: `mips.grad_maps` (dL/d prefiltered levels and
/// irradiance, as left by `shade_backward`) → ADDED into `grad_base` (`[6, R, R, 3]`). Uses the
/// `wsum` of the last [`build_mips`] (the weights do not depend on the texels) and overwrites
/// `mips.grad_pooled` (every level's transpose adds into its source level, the irradiance's into
/// the coarsest). The pooling's adjoint is exact (¼ of the parent's gradient per texel).
pub fn build_mips_backward(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    env: &EnvMap,
    mips: &EnvMips,
    grad_base: &wgpu::Buffer,
) -> Result<()> {
    check_pair(env, mips)?;
    super::check_floats("build_mips_backward grad_base", grad_base, u64::from(env.num_floats()))?;
    super::check_distinct(
        "build_mips_backward grad_base",
        grad_base,
        &[&env.base, &mips.grad_maps, &mips.grad_pooled],
    )?;
    let l = mips.levels.len();
    enc.clear_buffer(&mips.grad_pooled, 0, None);
    for k in 0..l {
        let b = [
            ("ep", mips.params(k)?),
            ("grad_maps", &mips.grad_maps),
            ("wsum_in", &mips.wsum),
            ("omega", &mips.omega),
            ("grad_pooled", &mips.grad_pooled),
        ];
        let src = mips.levels[mips.source[k]];
        record(ctx, enc, &spec("env_prefilter_backward"), &b, Work::Threads(texels(src)))?;
    }
    let b = [
        ("ep", mips.params(l - 1)?),
        ("grad_maps", &mips.grad_maps),
        ("omega", &mips.omega),
        ("grad_pooled", &mips.grad_pooled),
    ];
    record(ctx, enc, &spec("env_diffuse_backward"), &b, Work::Threads(texels(LIGHT_MIN_RES)))?;
    for k in (1..l).rev() {
        record(
            ctx,
            enc,
            &spec("env_pool_backward"),
            &[("ep", mips.params(k)?), ("grad_pooled", &mips.grad_pooled)],
            Work::Threads(texels(mips.levels[k - 1])),
        )?;
    }
    let b = [("ep", mips.params(0)?), ("grad_base", grad_base), ("grad_pooled", &mips.grad_pooled)];
    record(ctx, enc, &spec("env_add_base"), &b, Work::Threads(env.num_floats()))
}

/// The base level as an equirectangular image `[width/2, width, 3]` (row-major, +Y up at row 0,
/// φ = −π at column 0; see `env_equirect`), for export. Submits and waits.
pub fn equirect(ctx: &GpuContext, env: &EnvMap, width: u32) -> Result<Vec<f32>> {
    if width < 2 || width % 2 != 0 {
        return Err(Error::bad_input("equirect width", format!("is {width}; it must be even and at least 2")));
    }
    let height = width / 2;
    let mut p = EnvParams::zeroed();
    p.base_res = env.resolution;
    p.width = width;
    p.height = height;
    let ep = ctx.params("equirect params", &p);
    let n = (width * height) as usize;
    let image = ctx.buffer_zeroed::<f32>("equirect", 3 * n)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    record(
        ctx,
        &mut enc,
        &spec("env_equirect"),
        &[("ep", &ep), ("base_in", &env.base), ("image", &image)],
        Work::Threads(width * height),
    )?;
    ctx.queue.submit([enc.finish()]);
    ctx.read(&image, 3 * n)
}
