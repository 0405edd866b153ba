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

impl Background {
    /// The background called `name` ("black", "white" or "random").
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "black" => Some(Self::Black),
            "white" => Some(Self::White),
            "random" => Some(Self::Random),
            _ => None,
        }
    }

    /// Its name, as `from_name` reads it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Black => "black",
            Self::White => "white",
            Self::Random => "random",
        }
    }
}

/// Declares `TrainConfig` once: each field's doc, type and default. From this come the struct,
/// `Default`, the field names and access by name, which the Python binding uses to fill a config
/// from a dict and to hand its defaults to `gs2m.TrainConfig` (one source of fields and defaults).
macro_rules! train_config {
    ($(#[$meta:meta])* $name:ident { $( $(#[doc = $doc:expr])* $field:ident : $ty:ty = $default:expr, )* }) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq)]
        pub struct $name {
            $( $(#[doc = $doc])* pub $field: $ty, )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }

        impl $name {
            /// Every field with its name, in declaration order.
            pub fn fields_mut(&mut self) -> Vec<(&'static str, Field<'_>)> {
                vec![$( (stringify!($field), Field::from(&mut self.$field)) ),*]
            }

            /// The field called `name`, to read or set (None: no such field).
            pub fn field_mut(&mut self, name: &str) -> Option<Field<'_>> {
                match name {
                    $( stringify!($field) => Some(Field::from(&mut self.$field)), )*
                    _ => None,
                }
            }
        }
    };
}

/// One `TrainConfig` field by reference, typed (see `TrainConfig::field_mut`).
#[derive(Debug)]
pub enum Field<'a> {
    /// An iteration, count or resolution.
    U32(&'a mut u32),
    /// The seed.
    U64(&'a mut u64),
    /// A count of Gaussians or points.
    Usize(&'a mut usize),
    /// A weight, rate or threshold.
    F32(&'a mut f32),
    /// A switch.
    Bool(&'a mut bool),
    /// The background.
    Background(&'a mut Background),
}

macro_rules! field_from {
    ($($ty:ty => $variant:ident),*) => {
        $(impl<'a> From<&'a mut $ty> for Field<'a> {
            fn from(v: &'a mut $ty) -> Self {
                Field::$variant(v)
            }
        })*
    };
}
field_from!(u32 => U32, u64 => U64, usize => Usize, f32 => F32, bool => Bool, Background => Background);

train_config! {
    /// Every tunable of a training run. Schedule iterations are 1-based, as in the reference.
    TrainConfig {
        /// Iterations of a full run.
        iterations: u32 = 30_000,
        /// Seed of the view shuffle, the initialisation and the densification draws.
        seed: u64 = 0,
        /// Hard budget: densification never grows the scene past this.
        max_gaussians: usize = 2_000_000,
        /// Random initial points when the dataset has no sparse points.
        init_points: usize = 100_000,
        /// Position learning rate at the start, × scene extent.
        lr_means: f32 = 1.6e-4,
        /// Position learning rate at `lr_means_steps`, × scene extent (exponential decay between).
        lr_means_final: f32 = 1.6e-6,
        /// Iterations over which the position learning rate decays.
        lr_means_steps: u32 = 30_000,
        /// SH DC learning rate.
        lr_sh_dc: f32 = 2.5e-3,
        /// Learning rate of the higher SH coefficients.
        lr_sh_rest: f32 = 1.25e-4,
        /// Opacity (logit) learning rate.
        lr_opacity: f32 = 0.05,
        /// Log-scale learning rate.
        lr_scales: f32 = 5e-3,
        /// Quaternion learning rate.
        lr_quats: f32 = 1e-3,
        /// Adam ε (1e-15 in 3DGS/GS-2M).
        adam_eps: f32 = 1e-15,
        /// Weight of D-SSIM in the photometric loss.
        lambda_dssim: f32 = 0.2,
        /// Weight of the alpha–mask binary cross-entropy (only with masks).
        lambda_alpha: f32 = 0.2,
        /// Final SH degree.
        sh_degree: u32 = 3,
        /// The SH degree rises by one every this many iterations.
        sh_up_every: u32 = 1000,
        /// Densification runs for iterations in (densify_from, densify_until] ...
        densify_from: u32 = 500,
        /// ... (see `densify_from`).
        densify_until: u32 = 15_000,
        /// ... every this many iterations.
        densify_every: u32 = 100,
        /// Clone threshold on the mean screen-space gradient (NDC units).
        densify_grad: f32 = 2e-4,
        /// Split threshold on the mean absolute screen-space gradient (AbsGS).
        densify_grad_abs: f32 = 8e-4,
        /// Clone/split boundary on the largest scale, × extent.
        percent_dense: f32 = 0.001,
        /// Gaussians below this opacity are pruned.
        prune_opacity: f32 = 0.005,
        /// From this iteration on, also prune screen-large and world-large Gaussians.
        prune_big_from: u32 = 3000,
        /// Screen radius (px) above which a Gaussian is pruned.
        prune_radius: f32 = 20.0,
        /// World scale (× extent) above which a Gaussian is pruned.
        prune_scale: f32 = 0.1,
        /// Opacities are reset every this many iterations (while densifying; 0 = never).
        opacity_reset_every: u32 = 3000,
        /// The opacity they are reset to (at most).
        opacity_reset_value: f32 = 0.01,
        /// Opacities are raised every this many iterations after `opacity_raise_from`, while
        /// densifying and not on a reset (0 = never, GS-2M). 3DGS-DR's normal propagation (1000):
        /// an opaque first surface occludes what was fitted behind it (a mirror's virtual image),
        /// which then gets no gradient and is pruned at the next reset.
        opacity_raise_every: u32 = 0,
        /// Raises start after this iteration (3DGS-DR: 3000, with its reflections).
        opacity_raise_from: u32 = 5000,
        /// The opacity they are raised to (at least; 3DGS-DR: 0.9).
        opacity_raise_value: f32 = 0.9,
        /// At each opacity raise, the two larger scales of the Gaussians smoother than
        /// `propagate_max_roughness` grow by this factor (1 = off; 3DGS-DR's normal propagation:
        /// 1.5), so that their reflections' gradients reach their neighbours' normals.
        propagate_scale: f32 = 1.0,
        /// The roughness below which a Gaussian counts as reflective for `propagate_scale`
        /// (Ref-Gaussian: 0.01 on its own roughness scale; GS-2M's metallic is 1 − R).
        propagate_max_roughness: f32 = 0.3,
        /// Raise only the Gaussians smoother than this (1 = all, 3DGS-DR). Measured at 128²: raising
        /// all costs 1–4 dB of PSNR on every object and the background, not only on the mirror.
        /// Below 1 it needs the material stage (the roughness trains there).
        opacity_raise_max_roughness: f32 = 1.0,
        /// For this many iterations after a raise the opacities are held (learning rate 0), so
        /// the shading adapts before opacity can fall back (3DGS-DR's `opac_lr0_interval`).
        opacity_raise_hold: u32 = 200,
        /// While raises run (after `opacity_raise_from`), densify every this many iterations instead
        /// of `densify_every` (0 = `densify_every`; 3DGS-DR: 500 against 100). Measured at 128²:
        /// 5× slower densification keeps the model at 62k Gaussians (159k) and the PSNR (25.6 dB
        /// against 22.8), but the mirror sphere falls back behind its surface: the raise builds
        /// the first surface from the Gaussians it densifies.
        opacity_raise_densify_every: u32 = 0,
        /// Multi-view trim every this many iterations (while densifying; 0 = never).
        trim_every: u32 = 1000,
        /// A Gaussian must be observed in at least this many training views to survive a trim.
        trim_min_views: u32 = 2,
        /// Background behind the scene.
        background: Background = Background::Black,
        /// The geometric terms of GS-2M (L_plane, L_dn and L_mv after the bootstrap); false gives
        /// the RGB-only ablation.
        geometry: bool = true,
        /// Bootstrap stage: L_dn and L_mv start after this iteration.
        geometry_from_iter: u32 = 5000,
        /// L_plane starts after this iteration. The reference flattens from iteration 0, but its
        /// isotropic initial Gaussians tie on every axis, so they all flatten along their first
        /// (world x) axis before the photometric loss has shaped them, and their normals lock there
        /// (measured: 48° median normal error against 18° when L_plane waits for the geometry stage).
        plane_from_iter: u32 = 5000,
        /// Weight of L_plane (mean smallest scale).
        lambda_plane: f32 = 100.0,
        /// Weight of the depth–normal consistency (0.015 for DTU-like data).
        lambda_dn: f32 = 0.03,
        /// Weight of L_mv (a factor on `mv_geo_weight` and `mv_ncc_weight`).
        lambda_mv: f32 = 1.0,
        /// Weight of L_mv's geometric part, the forward–backward reprojection error
        /// (GS-2M's `multi_view_geo_weight`; PGSR: 0.03).
        mv_geo_weight: f32 = crate::loss::multiview::GEO_WEIGHT,
        /// Weight of L_mv's photometric part, the homography patch NCC (`multi_view_ncc_weight`).
        mv_ncc_weight: f32 = crate::loss::multiview::NCC_WEIGHT,
        /// GS-2M's materials: per-Gaussian albedo and roughness, a learnable environment, deferred
        /// PBR shading, L_ro, L_tv and L_sm after `material_from_iter`; false gives "w/o BRDF".
        materials: bool = true,
        /// The material stage (L_pbr replaces L_rgb) starts after this iteration.
        material_from_iter: u32 = 5000,
        /// λ_ref of L_ro: the NCC error above which a surface counts as view-dependent (0.9–1.1
        /// mirror-like, 0.6–0.9 semi-glossy; ≥ 1 treats everything as diffuse).
        lambda_ref: f32 = 0.9,
        /// Weight of L_ro.
        lambda_ro: f32 = 1e-4,
        /// Let L_pbr's gradient reach the rendered normals (the method detaches them, §4.1).
        pbr_normal_grad: bool = false,
        /// Let L_pbr's gradient reach the roughness (the method detaches it: L_ro and L_sm alone
        /// train it, §4.1).
        pbr_roughness_grad: bool = false,
        /// Weight λ_n of the roughness-weighted normal TV.
        lambda_normal_tv: f32 = 0.1,
        /// Weight λ_sm of the roughness TV².
        lambda_smooth: f32 = 0.0,
        /// Weight of the albedo TV.
        lambda_albedo_tv: f32 = 0.01,
        /// Learn a per-Gaussian metallic (the paper's future work) instead of GS-2M's rule
        /// m = 1 − R: a fifth material feature, shaded in the metallic-roughness model (diffuse
        /// (1 − m)·Irr·a) and taught by L_pbr, with its own edge-aware TV² (`lambda_metallic_tv`).
        /// The reference's `--metallic` detaches it from L_pbr, so only L_sm would move it.
        /// Needs `materials`.
        learn_metallic: bool = false,
        /// Weight of the learned metallic's TV² (as the roughness's L_sm, with its own weight).
        lambda_metallic_tv: f32 = 0.01,
        /// Albedo (logit) learning rate.
        lr_albedo: f32 = 0.05,
        /// Roughness (logit) learning rate.
        lr_roughness: f32 = 0.05,
        /// Metallic (logit) learning rate (with `learn_metallic`).
        lr_metallic: f32 = 0.05,
        /// Learning rate of the environment cubemap texels (its own Adam, ε = 1e-8).
        lr_envmap: f32 = 0.05,
        /// Face resolution of the environment cubemap (16·2ᵏ). The paper uses 512; 32 keeps the
        /// per-iteration rebuild of the prefiltered maps and its transpose cheap on a CPU adapter
        /// (measured on lavapipe: 0.23 s at 32, 0.64 s at 64, 1.4–2 s at 128), with mirror-level texels
        /// of 2.8°, enough for images of a few hundred pixels. Raise it on a GPU for large photos.
        envmap_resolution: u32 = 32,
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
            if self.holds_opacity_at(it) { 0.0 } else { self.lr_opacity },
            self.lr_sh_dc,
            self.lr_sh_rest,
            self.lr_albedo,
            self.lr_roughness,
            self.lr_metallic,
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
        let raising =
            self.opacity_raise_every > 0 && self.opacity_raise_densify_every > 0 && it > self.opacity_raise_from;
        let every = if raising { self.opacity_raise_densify_every } else { self.densify_every };
        it > self.densify_from && it <= self.densify_until && every > 0 && it % every == 0
    }

    /// Whether opacities are reset after iteration `it`.
    pub fn resets_opacity_at(&self, it: u32) -> bool {
        self.opacity_reset_every > 0 && it <= self.densify_until && it % self.opacity_reset_every == 0
    }

    /// Whether opacities are raised after iteration `it` (never on a reset).
    pub fn raises_opacity_at(&self, it: u32) -> bool {
        self.opacity_raise_every > 0
            && it > self.opacity_raise_from
            && it <= self.densify_until
            && it % self.opacity_raise_every == 0
            && !self.resets_opacity_at(it)
    }

    /// Whether opacities are held at `it`: within `opacity_raise_hold` iterations after a raise.
    pub fn holds_opacity_at(&self, it: u32) -> bool {
        let every = self.opacity_raise_every;
        every > 0 && it > every && {
            let raised = (it - 1) / every * every;
            it - raised <= self.opacity_raise_hold && self.raises_opacity_at(raised)
        }
    }

    /// Whether the multi-view trim runs after iteration `it`.
    pub fn trims_at(&self, it: u32) -> bool {
        self.trim_every > 0 && it < self.densify_until && it % self.trim_every == 0
    }
}
