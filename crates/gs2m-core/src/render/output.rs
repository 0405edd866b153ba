//! Host-side views of render results: the G-buffer maps, their upstream gradients, and the
//! per-Gaussian gradients, converted from the packed GPU layouts.

use super::params::{gbuffer_stride, GEOM_CHANNELS, V_SPLAT_STRIDE};
use super::{GaussianBuffers, GradBuffers, RenderState};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// The G-buffer maps of one render, row-major `[H, W, C]`.
#[derive(Clone, Debug, Default)]
pub struct GBuffer {
    /// W.
    pub width: usize,
    /// H.
    pub height: usize,
    /// `[H, W, 3]` colour, background composited.
    pub color: Vec<f32>,
    /// `[H, W]` accumulated opacity.
    pub alpha: Vec<f32>,
    /// `[H, W]` unbiased (plane) z-depth; 0 where undefined.
    pub depth: Vec<f32>,
    /// `[H, W, 3]` blended camera-space normal (not normalised).
    pub normal: Vec<f32>,
    /// `[H, W]` blended plane distance.
    pub distance: Vec<f32>,
    /// `[H, W, F]` blended features.
    pub features: Vec<f32>,
    /// `[N]` screen radius in pixels (0: culled).
    pub radii: Vec<u32>,
    /// `[N]` pixels each Gaussian was blended into while the transmittance was above 0.5.
    pub visible: Vec<u32>,
}

impl GBuffer {
    /// Reads a render back and splits the packed G-buffer into maps.
    pub fn read(ctx: &GpuContext, state: &RenderState) -> Result<Self> {
        let [w, h] = state.params.image_size.map(|v| v as usize);
        let f = state.num_features as usize;
        let num_ch = GEOM_CHANNELS + f;
        let stride = gbuffer_stride(state.num_features) as usize;
        let packed: Vec<f32> = ctx.read(&state.gbuffer, w * h * stride)?;
        let n = state.params.num_gaussians as usize;
        let splats: Vec<f32> = ctx.read(&state.splats, n * super::params::SPLAT_STRIDE)?;
        let mut out = Self {
            width: w,
            height: h,
            radii: splats.chunks_exact(super::params::SPLAT_STRIDE).map(|s| s[7] as u32).collect(),
            visible: ctx.read(&state.observe, n)?,
            ..Default::default()
        };
        for px in packed.chunks_exact(stride) {
            out.color.extend_from_slice(&px[0..3]);
            out.normal.extend_from_slice(&px[3..6]);
            out.distance.push(px[6]);
            out.features.extend_from_slice(&px[GEOM_CHANNELS..num_ch]);
            out.alpha.push(px[num_ch]);
            out.depth.push(px[num_ch + 1]);
        }
        Ok(out)
    }
}

/// Upstream gradients of a scalar loss w.r.t. the G-buffer maps; an empty map means zero.
#[derive(Clone, Debug, Default)]
pub struct GBufferGrads {
    /// `[H, W, 3]`.
    pub color: Vec<f32>,
    /// `[H, W]`.
    pub alpha: Vec<f32>,
    /// `[H, W]`.
    pub depth: Vec<f32>,
    /// `[H, W, 3]`.
    pub normal: Vec<f32>,
    /// `[H, W]`.
    pub distance: Vec<f32>,
    /// `[H, W, F]`.
    pub features: Vec<f32>,
}

impl GBufferGrads {
    /// The maps a gradient may be given for, by name, with their channels per pixel (`None`: the
    /// scene's feature count), in field order.
    pub const MAPS: [(&'static str, Option<usize>); 6] = [
        ("color", Some(3)),
        ("alpha", Some(1)),
        ("depth", Some(1)),
        ("normal", Some(3)),
        ("distance", Some(1)),
        ("features", None),
    ];

    /// The maps in [`Self::MAPS`] order.
    fn maps(&self) -> [&Vec<f32>; 6] {
        [&self.color, &self.alpha, &self.depth, &self.normal, &self.distance, &self.features]
    }

    /// The map called `name` (one of [`Self::MAPS`]), to fill, with its channels per pixel
    /// (`None`: one per feature).
    pub fn map_mut(&mut self, name: &str) -> Option<(&mut Vec<f32>, Option<usize>)> {
        let at = Self::MAPS.iter().position(|(n, _)| *n == name)?;
        let maps = [
            &mut self.color,
            &mut self.alpha,
            &mut self.depth,
            &mut self.normal,
            &mut self.distance,
            &mut self.features,
        ];
        maps.into_iter().nth(at).map(|map| (map, Self::MAPS[at].1))
    }

    /// Packs the maps into the `[H, W, 7 + F + 2]` layout the backward reads (channels, alpha, depth).
    pub fn pack(&self, pixels: usize, num_features: usize) -> Result<Vec<f32>> {
        for ((name, per), map) in Self::MAPS.iter().zip(self.maps()) {
            let per = per.unwrap_or(num_features);
            if !map.is_empty() && map.len() != pixels * per {
                return Err(Error::bad_input(
                    format!("grad_outputs['{name}']"),
                    format!("expected {} values, got {}", pixels * per, map.len()),
                ));
            }
        }
        let num_ch = GEOM_CHANNELS + num_features;
        let stride = num_ch + 2;
        let mut packed = vec![0.0; pixels * stride];
        let put = |packed: &mut Vec<f32>, map: &Vec<f32>, per: usize, at: usize| {
            if !map.is_empty() {
                for (p, chunk) in map.chunks_exact(per.max(1)).enumerate().take(pixels) {
                    packed[p * stride + at..p * stride + at + per].copy_from_slice(&chunk[..per]);
                }
            }
        };
        put(&mut packed, &self.color, 3, 0);
        put(&mut packed, &self.normal, 3, 3);
        put(&mut packed, &self.distance, 1, 6);
        if num_features > 0 {
            put(&mut packed, &self.features, num_features, GEOM_CHANNELS);
        }
        put(&mut packed, &self.alpha, 1, num_ch);
        put(&mut packed, &self.depth, 1, num_ch + 1);
        Ok(packed)
    }
}

/// Per-Gaussian gradients, host side.
#[derive(Clone, Debug, Default)]
pub struct SplatGrads {
    /// `[N, 3]`.
    pub means: Vec<f32>,
    /// `[N, 4]`.
    pub quats: Vec<f32>,
    /// `[N, 3]`.
    pub scales: Vec<f32>,
    /// `[N]`.
    pub opacities: Vec<f32>,
    /// `[N, K, 3]`.
    pub colors: Vec<f32>,
    /// `[N, F]`.
    pub features: Vec<f32>,
    /// `[N, 2]` dL/d(mean2d), pixels.
    pub means2d: Vec<f32>,
    /// `[N, 2]` per-pixel absolute mean2d gradients, summed (AbsGS).
    pub means2d_abs: Vec<f32>,
}

impl SplatGrads {
    /// Reads gradient buffers back and splits them per attribute.
    pub fn read(ctx: &GpuContext, scene: &GaussianBuffers, grads: &GradBuffers) -> Result<Self> {
        let n = scene.count as usize;
        let geom: Vec<f32> = ctx.read(&grads.v_geom, n * 11)?;
        let splats: Vec<f32> = ctx.read(&grads.v_splats, n * V_SPLAT_STRIDE)?;
        let mut out = Self {
            colors: ctx.read(&grads.v_colors, n * 3 * scene.num_coeffs as usize)?,
            features: ctx.read(&grads.v_features, n * scene.num_features as usize)?,
            ..Default::default()
        };
        for g in geom.chunks_exact(11) {
            out.means.extend_from_slice(&g[0..3]);
            out.quats.extend_from_slice(&g[3..7]);
            out.scales.extend_from_slice(&g[7..10]);
            out.opacities.push(g[10]);
        }
        for s in splats.chunks_exact(V_SPLAT_STRIDE) {
            out.means2d.extend_from_slice(&s[0..2]);
            out.means2d_abs.extend_from_slice(&s[6..8]);
        }
        Ok(out)
    }
}
