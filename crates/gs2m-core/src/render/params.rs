//! The camera, the render options and the parameter block every render kernel reads.

use crate::gpu::registry::{gpu_struct, StructLayout};

/// A pinhole camera in OpenCV convention (x right, y down, z forward).
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// World-to-camera 4×4 matrix `[R | t; 0 0 0 1]`, row-major (`viewmat[row][col]`).
    pub viewmat: [[f32; 4]; 4],
    /// Intrinsics `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, row-major; pixel (0,0)'s centre is (0.5, 0.5).
    pub k: [[f32; 3]; 3],
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Camera {
    /// Checks the image size, the intrinsics and the pose; errors name what is wrong.
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |what: &str, why: String| Err(crate::Error::bad_input(what, why));
        if self.width == 0 || self.height == 0 {
            return bad("width/height", format!("the image must not be empty, got {}x{}", self.width, self.height));
        }
        let [fx, fy, cx, cy] = [self.k[0][0], self.k[1][1], self.k[0][2], self.k[1][2]];
        if !(fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite() && cx.is_finite() && cy.is_finite()) {
            return bad(
                "K",
                format!("focal lengths must be positive and finite, got fx={fx}, fy={fy}, cx={cx}, cy={cy}"),
            );
        }
        if self.viewmat.iter().flatten().any(|v| !v.is_finite()) {
            return bad("viewmat", "the world-to-camera matrix has non-finite entries".into());
        }
        Ok(())
    }

    /// `K` widened to f64 (host-side geometry: fusion planning, back-projection).
    pub fn k_f64(&self) -> [[f64; 3]; 3] {
        self.k.map(|row| row.map(f64::from))
    }

    /// The world-to-camera matrix widened to f64.
    pub fn viewmat_f64(&self) -> [[f64; 4]; 4] {
        self.viewmat.map(|row| row.map(f64::from))
    }

    /// Tiles per row and column (16×16 pixels each).
    pub fn tile_count(&self) -> [u32; 2] {
        [self.width.div_ceil(TILE_SIZE), self.height.div_ceil(TILE_SIZE)]
    }
}

/// Options of one render.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Gaussians with camera z at or below this are culled.
    pub near: f32,
    /// Gaussians with camera z at or beyond this are culled.
    pub far: f32,
    /// Composited into the colour channels only; `None` means none (black).
    pub background: Option<[f32; 3]>,
    /// Count, per Gaussian, the pixels it is blended into while T > 0.5 (`RenderState::observe`,
    /// `GBuffer::visible`). Off, the rasterizer skips its only global atomics (training renders
    /// do not read them).
    pub observe: bool,
    /// `Some(q)`, 0 < q < 1: the depth channel holds the *first surface* — the plane depth of the
    /// Gaussian whose blend takes the pixel's accumulated opacity to q (q = 0.5: 2DGS's median
    /// depth) — instead of the unbiased depth of the whole blend (PGSR/GS-2M, `None`, what
    /// training renders), which it keeps where the pixel never reaches q or that Gaussian's plane
    /// does not meet the ray in front of the camera (edge-on). For meshing: a mirror's reflections are fitted
    /// by opaque Gaussians behind its surface under a translucent skin on it, which the blend
    /// averages and the first surface does not. No gradient flows through it.
    pub first_surface: Option<f32>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { near: 0.01, far: 1e10, background: None, observe: true, first_surface: None }
    }
}

/// Mirrors of the method constants in `shaders/common.wgsl` (a test holds them together).
pub const TILE_SIZE: u32 = 16;
/// Alpha below this is skipped.
pub const ALPHA_MIN: f32 = 1.0 / 255.0;
/// Alpha is clamped to this.
pub const ALPHA_MAX: f32 = 0.99;
/// A pixel stops blending when its transmittance would fall below this.
pub const T_MIN: f32 = 1e-4;
/// Low-pass filter added to the 2D covariance (px²).
pub const COV_BLUR: f32 = 0.3;
/// Geometry channels produced by `project`: colour (3), camera normal (3), plane distance (1).
pub const GEOM_CHANNELS: usize = 7;

/// Floats per pixel of a G-buffer with `num_features` features: the geometry channels, the
/// features, alpha, depth and the replay count.
pub const fn gbuffer_stride(num_features: u32) -> u32 {
    GEOM_CHANNELS as u32 + num_features + 3
}
/// Floats per projected splat record.
pub const SPLAT_STRIDE: usize = 8;
/// Floats per per-Gaussian gradient record.
pub const V_SPLAT_STRIDE: usize = 15;
/// Extra feature channels a render may blend.
pub const MAX_FEATURES: usize = 8;

gpu_struct! {
    /// `RenderParams` of common.wgsl, byte for byte.
    pub struct RenderParams {
        /// World-to-camera, column-major as WGSL stores it.
        pub viewmat: [[f32; 4]; 4],
        /// fx, fy.
        pub focal: [f32; 2],
        /// cx, cy.
        pub principal: [f32; 2],
        /// W, H.
        pub image_size: [u32; 2],
        /// Tiles per row and column.
        pub tile_count: [u32; 2],
        /// Background colour (zero when none).
        pub background: [f32; 3],
        /// Near plane.
        pub near: f32,
        /// Far plane.
        pub far: f32,
        /// N.
        pub num_gaussians: u32,
        /// SH degree (when `color_mode` is 1).
        pub sh_degree: u32,
        /// Colour coefficients per Gaussian (1 for RGB).
        pub num_coeffs: u32,
        /// 0: RGB, 1: SH.
        pub color_mode: u32,
        /// 1 − [`RenderOptions::first_surface`], or 0 for the plane depth.
        pub surface_t: f32,
        /// Padding to 16 bytes.
        pub pad: [u32; 2],
    }
}

/// The layout of [`RenderParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<RenderParams>(super::kernel_specs().swap_remove(0))
}

impl RenderParams {
    /// The block for one camera, scene size and colour mode.
    pub fn new(
        camera: &Camera,
        opts: &RenderOptions,
        num_gaussians: u32,
        num_coeffs: u32,
        sh_degree: Option<u32>,
    ) -> Self {
        let m = camera.viewmat;
        let viewmat = std::array::from_fn(|c| std::array::from_fn(|r| m[r][c]));
        Self {
            viewmat,
            focal: [camera.k[0][0], camera.k[1][1]],
            principal: [camera.k[0][2], camera.k[1][2]],
            image_size: [camera.width, camera.height],
            tile_count: camera.tile_count(),
            background: opts.background.unwrap_or([0.0; 3]),
            near: opts.near,
            far: opts.far,
            num_gaussians,
            sh_degree: sh_degree.unwrap_or(0),
            num_coeffs,
            color_mode: u32::from(sh_degree.is_some()),
            surface_t: opts.first_surface.map_or(0.0, |q| 1.0 - q),
            pad: [0; 2],
        }
    }
}
