//! f64 reference of the gs2m splat renderer: the test oracle for the WGSL kernels.
//!
//! Mirrors the normative specification `spec-render.md` ("the exact function"): §1 project,
//! §2 bin + sort ([`tile_lists`]), §3 rasterize, §4 backward. Everything here is plain,
//! single-threaded f64 written for legibility, not speed. The backward passes are analytic
//! (hand-derived) and take the same decisions as the forward: in [`Mode::Exact`] the same skips,
//! clamps and stops as the GPU kernels; in [`Mode::Smooth`] (reference only) the rasterizer has no
//! cut-offs at all, so that central finite differences of [`render()`] match [`render_backward`].
//!
//! Layout: [`project`](mod@project) (per-Gaussian projection and its backward), [`sh`]
//! (spherical harmonics), [`rasterize`](mod@rasterize) (tile lists, blending and its backward),
//! [`render`](mod@render) (both chained), [`rng`] and [`scene`] (seeded test scenes).

pub mod adam;
pub mod geometry;
pub mod loss;
mod math;
pub mod multiview;
pub mod project;
pub mod rasterize;
pub mod render;
pub use crate::rng;
pub mod scene;
pub mod sh;
pub mod shading;
pub mod tsdf;

use glam::{DMat3, DVec3};

pub use project::{project, project_backward};
pub use rasterize::{pixel_ray, rasterize, rasterize_backward, tile_lists};
pub use render::{render, render_backward};
pub use rng::SplitMix64;
pub use scene::{look_at_camera, random_grads, random_scene};

/// Tile edge in pixels (`TILE` in the spec).
pub const TILE: usize = 16;
/// Blur added to the diagonal of the 2D covariance, in px² (forward and backward).
pub const COV_BLUR: f64 = 0.3;
/// Smallest opacity / alpha that is drawn (1/255): lower opacities are culled in `project`,
/// lower per-pixel alphas are skipped in `rasterize` (Exact mode).
pub const ALPHA_MIN: f64 = 1.0 / 255.0;
/// Per-pixel alpha clamp (Exact mode): α = min(ALPHA_MAX, o·exp(σ)).
pub const ALPHA_MAX: f64 = 0.99;
/// Transmittance stop (Exact mode): a Gaussian that would take T below this is not blended.
pub const T_MIN: f64 = 1e-4;
/// A Gaussian is "observed" at a pixel where it is blended with T above this.
pub const OBSERVE_T: f64 = 0.5;
/// Depth is `distance / den` only where `den` exceeds this; 0 (and no gradient) elsewhere.
pub const DEN_MIN: f64 = 1e-8;
/// The Jacobian's view-frustum clamp reaches this fraction of the image size past each border.
pub const FRUSTUM_CLAMP: f64 = 0.3;
/// Floor under `mid² − det` in the radius' eigenvalue.
pub const EIG_FLOOR: f64 = 0.1;
/// Number of fixed channels before the features: colour (3), camera normal (3), distance (1).
pub const BASE_CHANNELS: usize = 7;

/// A pinhole camera in the OpenCV convention (x right, y down, z forward).
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// World-to-camera transform `[R | t; 0 0 0 1]`, row-major (`viewmat[row][col]`).
    pub viewmat: [[f64; 4]; 4],
    /// Intrinsics `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, row-major.
    pub k: [[f64; 3]; 3],
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
}

impl Camera {
    /// The rotation R (world to camera).
    pub fn rotation(&self) -> DMat3 {
        let v = &self.viewmat;
        math::mat3_from_rows([[v[0][0], v[0][1], v[0][2]], [v[1][0], v[1][1], v[1][2]], [v[2][0], v[2][1], v[2][2]]])
    }
    /// The translation t (world to camera).
    pub fn translation(&self) -> DVec3 {
        DVec3::new(self.viewmat[0][3], self.viewmat[1][3], self.viewmat[2][3])
    }
    /// The camera centre in world space, C = −Rᵀ t.
    pub fn centre(&self) -> DVec3 {
        -(self.rotation().transpose() * self.translation())
    }
    /// Focal length along x, in pixels.
    pub fn fx(&self) -> f64 {
        self.k[0][0]
    }
    /// Focal length along y, in pixels.
    pub fn fy(&self) -> f64 {
        self.k[1][1]
    }
    /// Principal point x, in pixels.
    pub fn cx(&self) -> f64 {
        self.k[0][2]
    }
    /// Principal point y, in pixels.
    pub fn cy(&self) -> f64 {
        self.k[1][2]
    }
    /// Number of tiles along x and y: (ceil(W/16), ceil(H/16)).
    pub fn tiles(&self) -> (usize, usize) {
        (self.width.div_ceil(TILE), self.height.div_ceil(TILE))
    }
}

/// The Gaussians to render (all arrays indexed by Gaussian).
#[derive(Clone, Debug, PartialEq)]
pub struct Gaussians {
    /// World-space means μ.
    pub means: Vec<[f64; 3]>,
    /// Rotations as quaternions (w, x, y, z), not necessarily unit (normalised in `project`).
    pub quats: Vec<[f64; 4]>,
    /// Linear scales s (> 0).
    pub scales: Vec<[f64; 3]>,
    /// Opacities o ∈ [0, 1].
    pub opacities: Vec<f64>,
    /// Colours, row-major `[N, num_coeffs, 3]`: plain RGB (`num_coeffs` = 1, `sh_degree` None)
    /// or SH coefficients (only the first (deg+1)² of each Gaussian's `num_coeffs` are used).
    pub colors: Vec<f64>,
    /// Coefficients per Gaussian in `colors` (K).
    pub num_coeffs: usize,
    /// SH degree 0..=3, or None for plain RGB.
    pub sh_degree: Option<u32>,
    /// Extra features, row-major `[N, num_features]`.
    pub features: Vec<f64>,
    /// Features per Gaussian (F, 0..=8).
    pub num_features: usize,
}

impl Gaussians {
    /// Number of Gaussians N.
    pub fn len(&self) -> usize {
        self.means.len()
    }
    /// Whether there are no Gaussians.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }
    /// Panics (programmer error) when the arrays disagree with N, K, F or the SH degree.
    pub fn check(&self) {
        let n = self.len();
        assert_eq!(self.quats.len(), n, "quats length");
        assert_eq!(self.scales.len(), n, "scales length");
        assert_eq!(self.opacities.len(), n, "opacities length");
        assert_eq!(self.colors.len(), n * self.num_coeffs * 3, "colors length");
        assert_eq!(self.features.len(), n * self.num_features, "features length");
        match self.sh_degree {
            None => assert_eq!(self.num_coeffs, 1, "RGB mode needs num_coeffs = 1"),
            Some(d) => {
                assert!(d <= 3, "SH degree {d} > 3");
                assert!(self.num_coeffs >= sh::num_sh_coeffs(d), "too few SH coefficients");
            }
        }
    }
}

/// Rasterizer variant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Mode {
    /// What the GPU computes: tiles, σ > 0 skip, 1/255 skip, 0.99 clamp, T stop.
    #[default]
    Exact,
    /// Reference only, for finite differences: every visible Gaussian at every pixel, no skips,
    /// no clamp, no stop (still depth-ordered).
    Smooth,
}

/// Render options.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Near plane: Gaussians with p.z ≤ near are culled.
    pub near: f64,
    /// Far plane: Gaussians with p.z ≥ far are culled.
    pub far: f64,
    /// Background colour (colour map only).
    pub background: [f64; 3],
    /// Rasterizer variant.
    pub mode: Mode,
    /// `Some(q)`: the depth map is the first surface at accumulated opacity q (see
    /// `render::RenderOptions::first_surface`).
    pub first_surface: Option<f64>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { near: 0.01, far: 1e10, background: [0.0; 3], mode: Mode::Exact, first_surface: None }
    }
}

/// One Gaussian after projection (what `rasterize` consumes).
#[derive(Clone, Debug, PartialEq)]
pub struct Projected {
    /// Projected mean m in pixels.
    pub mean2d: [f64; 2],
    /// Inverse 2D covariance (A, B, C): σ = −½(A·dx² + C·dy²) − B·dx·dy.
    pub conic: [f64; 3],
    /// Camera-space depth p.z (the sort key).
    pub depth: f64,
    /// Screen radius in pixels; 0 means culled (then nothing else matters and is zero).
    pub radius: u32,
    /// Touched tiles `[x0, y0, x1, y1]`, end exclusive.
    pub rect: [u32; 4],
    /// Opacity o.
    pub opacity: f64,
    /// Blended channels (7 + F): colour (3), camera-space normal (3), distance (1), features.
    pub channels: Vec<f64>,
}

/// The rendered maps, row-major (pixel index `py * width + px`).
#[derive(Clone, Debug, PartialEq)]
pub struct GBuffer {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Features per pixel (F).
    pub num_features: usize,
    /// Colour, H·W·3 (background included).
    pub color: Vec<f64>,
    /// Alpha = 1 − T, H·W.
    pub alpha: Vec<f64>,
    /// Plane depth = distance / den, H·W (0 where den ≤ 1e-8).
    pub depth: Vec<f64>,
    /// Blended camera-space normal (not normalised), H·W·3.
    pub normal: Vec<f64>,
    /// Blended plane distance, H·W.
    pub distance: Vec<f64>,
    /// Blended features, H·W·F.
    pub features: Vec<f64>,
    /// Per Gaussian: number of pixels where it is blended with T > 0.5.
    pub observe: Vec<u32>,
}

/// Upstream gradients dL/d(map), same layout as [`GBuffer`]'s maps; an empty Vec means zero.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GBufferGrads {
    /// dL/dcolor, H·W·3 or empty.
    pub color: Vec<f64>,
    /// dL/dalpha, H·W or empty.
    pub alpha: Vec<f64>,
    /// dL/ddepth, H·W or empty.
    pub depth: Vec<f64>,
    /// dL/dnormal, H·W·3 or empty.
    pub normal: Vec<f64>,
    /// dL/ddistance, H·W or empty.
    pub distance: Vec<f64>,
    /// dL/dfeatures, H·W·F or empty.
    pub features: Vec<f64>,
}

/// Gradients w.r.t. one [`Projected`] (zero for culled Gaussians).
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectedGrads {
    /// dL/dm (pixels).
    pub mean2d: [f64; 2],
    /// Σ over pixels of |∂L/∂m| per pixel contribution (AbsGS).
    pub mean2d_abs: [f64; 2],
    /// dL/d(A, B, C).
    pub conic: [f64; 3],
    /// dL/do.
    pub opacity: f64,
    /// dL/dchannels (7 + F).
    pub channels: Vec<f64>,
}

/// Gradients w.r.t. the [`Gaussians`] inputs (zero for culled Gaussians).
#[derive(Clone, Debug, PartialEq)]
pub struct GaussianGrads {
    /// dL/dμ.
    pub means: Vec<[f64; 3]>,
    /// dL/dq for the raw (unnormalised) quaternion (w, x, y, z).
    pub quats: Vec<[f64; 4]>,
    /// dL/ds (linear scales).
    pub scales: Vec<[f64; 3]>,
    /// dL/do.
    pub opacities: Vec<f64>,
    /// dL/dcolors, `[N, num_coeffs, 3]` (zero for unused SH coefficients).
    pub colors: Vec<f64>,
    /// dL/dfeatures, `[N, F]`.
    pub features: Vec<f64>,
    /// dL/dm per Gaussian (pixels).
    pub means2d: Vec<[f64; 2]>,
    /// AbsGS: per-pixel |∂L/∂m| summed, per Gaussian.
    pub means2d_abs: Vec<[f64; 2]>,
}
