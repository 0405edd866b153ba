//! Training hyper-parameters and the schedule, with GS-2M's defaults (reference §1–2).

/// The colour composited behind the scene, in the render and in the target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Background {
    /// Black (the GS-2M default).
    Black,
    /// White.
    White,
    /// A new uniform random colour every iteration (discourages baking the background in).
    Random,
}

/// Every tunable of a training run. Schedule iterations are 1-based, as in the reference.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Iterations of a full run.
    pub iterations: u32,
    /// Seed of the view shuffle, the initialisation and the densification draws.
    pub seed: u64,
    /// Hard budget: densification never grows the scene past this.
    pub max_gaussians: usize,
    /// Random initial points when the dataset has no sparse points.
    pub init_points: usize,
    /// Position learning rate at the start, × scene extent.
    pub lr_means: f32,
    /// Position learning rate at `lr_means_steps`, × scene extent (exponential decay between).
    pub lr_means_final: f32,
    /// Iterations over which the position learning rate decays.
    pub lr_means_steps: u32,
    /// SH DC learning rate.
    pub lr_sh_dc: f32,
    /// Learning rate of the higher SH coefficients.
    pub lr_sh_rest: f32,
    /// Opacity (logit) learning rate.
    pub lr_opacity: f32,
    /// Log-scale learning rate.
    pub lr_scales: f32,
    /// Quaternion learning rate.
    pub lr_quats: f32,
    /// Adam ε (1e-15 in 3DGS/GS-2M).
    pub adam_eps: f32,
    /// Weight of D-SSIM in the photometric loss.
    pub lambda_dssim: f32,
    /// Weight of the alpha–mask binary cross-entropy (only with masks).
    pub lambda_alpha: f32,
    /// Final SH degree.
    pub sh_degree: u32,
    /// The SH degree rises by one every this many iterations.
    pub sh_up_every: u32,
    /// Densification runs for iterations in (densify_from, densify_until] ...
    pub densify_from: u32,
    /// ... (see `densify_from`).
    pub densify_until: u32,
    /// ... every this many iterations.
    pub densify_every: u32,
    /// Clone threshold on the mean screen-space gradient (NDC units).
    pub densify_grad: f32,
    /// Split threshold on the mean absolute screen-space gradient (AbsGS).
    pub densify_grad_abs: f32,
    /// Clone/split boundary on the largest scale, × extent.
    pub percent_dense: f32,
    /// Gaussians below this opacity are pruned.
    pub prune_opacity: f32,
    /// From this iteration on, also prune screen-large and world-large Gaussians.
    pub prune_big_from: u32,
    /// Screen radius (px) above which a Gaussian is pruned.
    pub prune_radius: f32,
    /// World scale (× extent) above which a Gaussian is pruned.
    pub prune_scale: f32,
    /// Opacities are reset every this many iterations (while densifying; 0 = never).
    pub opacity_reset_every: u32,
    /// The opacity they are reset to (at most).
    pub opacity_reset_value: f32,
    /// Multi-view trim every this many iterations (while densifying; 0 = never).
    pub trim_every: u32,
    /// A Gaussian must be observed in at least this many training views to survive a trim.
    pub trim_min_views: u32,
    /// Background behind the scene.
    pub background: Background,
    /// The geometric terms of GS-2M (L_plane, L_dn and L_mv after the bootstrap); false gives
    /// the RGB-only ablation.
    pub geometry: bool,
    /// Bootstrap stage: L_dn and L_mv start after this iteration.
    pub geometry_from_iter: u32,
    /// L_plane starts after this iteration. The reference flattens from iteration 0, but its
    /// isotropic initial Gaussians tie on every axis, so they all flatten along their first
    /// (world x) axis before the photometric loss has shaped them, and their normals lock there
    /// (measured: 48° median normal error against 18° when L_plane waits for the geometry stage).
    pub plane_from_iter: u32,
    /// Weight of L_plane (mean smallest scale).
    pub lambda_plane: f32,
    /// Weight of the depth–normal consistency (0.015 for DTU-like data).
    pub lambda_dn: f32,
    /// Weight of L_mv (its geometric and NCC parts carry 2e-3 and 0.15 inside).
    pub lambda_mv: f32,
    /// GS-2M's materials: per-Gaussian albedo and roughness, a learnable environment, deferred
    /// PBR shading, L_ro, L_tv and L_sm after `material_from_iter`; false gives "w/o BRDF".
    pub materials: bool,
    /// The material stage (L_pbr replaces L_rgb) starts after this iteration.
    pub material_from_iter: u32,
    /// λ_ref of L_ro: the NCC error above which a surface counts as view-dependent (0.9–1.1
    /// mirror-like, 0.6–0.9 semi-glossy; ≥ 1 treats everything as diffuse).
    pub lambda_ref: f32,
    /// Weight of L_ro.
    pub lambda_ro: f32,
    /// Let L_pbr's gradient reach the rendered normals (the method detaches them, §4.1).
    pub pbr_normal_grad: bool,
    /// Let L_pbr's gradient reach the roughness (the method detaches it: L_ro and L_sm alone
    /// train it, §4.1).
    pub pbr_roughness_grad: bool,
    /// Weight λ_n of the roughness-weighted normal TV.
    pub lambda_normal_tv: f32,
    /// Weight λ_sm of the roughness TV².
    pub lambda_smooth: f32,
    /// Weight of the albedo TV.
    pub lambda_albedo_tv: f32,
    /// Albedo (logit) learning rate.
    pub lr_albedo: f32,
    /// Roughness (logit) learning rate.
    pub lr_roughness: f32,
    /// Learning rate of the environment cubemap texels (its own Adam, ε = 1e-8).
    pub lr_envmap: f32,
    /// Face resolution of the environment cubemap (16·2ᵏ). The paper uses 512; 32 keeps the
    /// per-iteration rebuild of the prefiltered maps and its transpose cheap on a CPU adapter
    /// (measured on lavapipe: 0.23 s at 32, 0.64 s at 64, 1.4–2 s at 128), with mirror-level texels
    /// of 2.8°, enough for images of a few hundred pixels. Raise it on a GPU for large photos.
    pub envmap_resolution: u32,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 30_000,
            seed: 0,
            max_gaussians: 2_000_000,
            init_points: 100_000,
            lr_means: 1.6e-4,
            lr_means_final: 1.6e-6,
            lr_means_steps: 30_000,
            lr_sh_dc: 2.5e-3,
            lr_sh_rest: 2.5e-3 / 20.0,
            lr_opacity: 0.05,
            lr_scales: 5e-3,
            lr_quats: 1e-3,
            adam_eps: 1e-15,
            lambda_dssim: 0.2,
            lambda_alpha: 0.2,
            sh_degree: 3,
            sh_up_every: 1000,
            densify_from: 500,
            densify_until: 15_000,
            densify_every: 100,
            densify_grad: 2e-4,
            densify_grad_abs: 8e-4,
            percent_dense: 0.001,
            prune_opacity: 0.005,
            prune_big_from: 3000,
            prune_radius: 20.0,
            prune_scale: 0.1,
            opacity_reset_every: 3000,
            opacity_reset_value: 0.01,
            trim_every: 1000,
            trim_min_views: 2,
            background: Background::Black,
            geometry: true,
            geometry_from_iter: 5000,
            plane_from_iter: 5000,
            lambda_plane: 100.0,
            lambda_dn: 0.03,
            lambda_mv: 1.0,
            materials: true,
            material_from_iter: 5000,
            lambda_ref: 0.9,
            lambda_ro: 1e-4,
            pbr_normal_grad: false,
            pbr_roughness_grad: false,
            lambda_normal_tv: 0.1,
            lambda_smooth: 0.0,
            lambda_albedo_tv: 0.01,
            lr_albedo: 0.05,
            lr_roughness: 0.05,
            lr_envmap: 0.05,
            envmap_resolution: 32,
        }
    }
}

impl TrainConfig {
    /// The position learning rate at 1-based iteration `it` (exponential interpolation), × extent.
    pub fn lr_means_at(&self, it: u32, extent: f32) -> f32 {
        let t = (it as f32 / self.lr_means_steps.max(1) as f32).clamp(0.0, 1.0);
        ((1.0 - t) * self.lr_means.ln() + t * self.lr_means_final.ln()).exp() * extent
    }

    /// The learning rate of each parameter group at `it`, in `params::GROUPS` order.
    pub fn learning_rates(&self, it: u32, extent: f32) -> [f32; super::params::NUM_GROUPS] {
        [
            self.lr_means_at(it, extent),
            self.lr_quats,
            self.lr_scales,
            self.lr_opacity,
            self.lr_sh_dc,
            self.lr_sh_rest,
            self.lr_albedo,
            self.lr_roughness,
        ]
    }

    /// Whether iteration `it` is in the material stage.
    pub fn material_stage(&self, it: u32) -> bool {
        self.materials && it > self.material_from_iter
    }

    /// The SH degree in use at `it`.
    pub fn sh_degree_at(&self, it: u32) -> u32 {
        (it / self.sh_up_every.max(1)).min(self.sh_degree)
    }

    /// Whether densification (clone/split/prune) runs after iteration `it`.
    pub fn densifies_at(&self, it: u32) -> bool {
        it > self.densify_from && it <= self.densify_until && self.densify_every > 0 && it % self.densify_every == 0
    }

    /// Whether opacities are reset after iteration `it`.
    pub fn resets_opacity_at(&self, it: u32) -> bool {
        self.opacity_reset_every > 0 && it <= self.densify_until && it % self.opacity_reset_every == 0
    }

    /// Whether the multi-view trim runs after iteration `it`.
    pub fn trims_at(&self, it: u32) -> bool {
        self.trim_every > 0 && it < self.densify_until && it % self.trim_every == 0
    }
}
