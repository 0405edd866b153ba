//! Gaussian scenes: host-side arrays (checked) and their structure-of-arrays GPU buffers.

use super::params::MAX_FEATURES;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// Borrowed host arrays of a Gaussian scene (all row-major f32).
#[derive(Clone, Copy, Debug)]
pub struct Splats<'a> {
    /// `[N, 3]` centres.
    pub means: &'a [f32],
    /// `[N, 4]` rotations (w, x, y, z), any non-zero norm.
    pub quats: &'a [f32],
    /// `[N, 3]` linear scales.
    pub scales: &'a [f32],
    /// `[N]` opacities in [0, 1].
    pub opacities: &'a [f32],
    /// `[N, K, 3]`: RGB (K = 1) or SH coefficients.
    pub colors: &'a [f32],
    /// K, colour coefficients per Gaussian.
    pub num_coeffs: usize,
    /// `Some(d)` evaluates SH of degree d (0..=3) from `colors`; `None` uses RGB.
    pub sh_degree: Option<u32>,
    /// `[N, F]` extra channels blended into the G-buffer.
    pub features: &'a [f32],
    /// F (0..=8).
    pub num_features: usize,
}

fn check_len(what: &str, data: &[f32], n: usize, per: usize, shape: &str) -> Result<()> {
    if data.len() != n * per {
        return Err(Error::bad_input(
            what,
            format!("expected shape {shape} = {} values for N = {n}, got {}", n * per, data.len()),
        ));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(Error::bad_input(what, format!("value {i} is not finite ({})", data[i])));
    }
    Ok(())
}

impl Splats<'_> {
    /// N.
    pub fn len(&self) -> usize {
        self.opacities.len()
    }

    /// True when the scene has no Gaussian.
    pub fn is_empty(&self) -> bool {
        self.opacities.is_empty()
    }

    /// Checks shapes, finiteness and option ranges; errors name the argument.
    pub fn validate(&self) -> Result<()> {
        let n = self.len();
        if n == 0 {
            return Err(Error::bad_input("opacities", "the scene is empty (N = 0)"));
        }
        check_len("means", self.means, n, 3, "(N, 3)")?;
        check_len("quats", self.quats, n, 4, "(N, 4)")?;
        check_len("scales", self.scales, n, 3, "(N, 3)")?;
        check_len("opacities", self.opacities, n, 1, "(N,)")?;
        check_len("colors", self.colors, n, 3 * self.num_coeffs, "(N, K, 3)")?;
        if self.num_features > MAX_FEATURES {
            return Err(Error::bad_input(
                "features",
                format!("at most {MAX_FEATURES} feature channels, got {}", self.num_features),
            ));
        }
        check_len("features", self.features, n, self.num_features, "(N, F)")?;
        match self.sh_degree {
            Some(d) if d > 3 => return Err(Error::bad_input("sh_degree", format!("must be 0..3, got {d}"))),
            Some(d) if self.num_coeffs < ((d + 1) * (d + 1)) as usize => {
                return Err(Error::bad_input(
                    "colors",
                    format!(
                        "SH degree {d} needs {} coefficients per Gaussian, got {}",
                        (d + 1) * (d + 1),
                        self.num_coeffs
                    ),
                ))
            }
            None if self.num_coeffs != 1 => {
                return Err(Error::bad_input(
                    "colors",
                    "plain RGB colours must have shape (N, 3); pass sh_degree for SH coefficients",
                ))
            }
            _ => {}
        }
        if let Some(i) = self.scales.iter().position(|&s| s <= 0.0) {
            return Err(Error::bad_input(
                "scales",
                format!("scales are linear and must be > 0; value {i} is {}", self.scales[i]),
            ));
        }
        if let Some(i) = self.opacities.iter().position(|&o| !(0.0..=1.0).contains(&o)) {
            return Err(Error::bad_input(
                "opacities",
                format!("opacities must lie in [0, 1]; value {i} is {}", self.opacities[i]),
            ));
        }
        Ok(())
    }
}

/// A scene on the GPU, one buffer per attribute (clones share the buffers).
#[derive(Clone)]
pub struct GaussianBuffers {
    /// N.
    pub count: u32,
    /// K.
    pub num_coeffs: u32,
    /// SH degree or RGB.
    pub sh_degree: Option<u32>,
    /// F.
    pub num_features: u32,
    /// `[N, 3]`.
    pub means: wgpu::Buffer,
    /// `[N, 4]`.
    pub quats: wgpu::Buffer,
    /// `[N, 3]`.
    pub scales: wgpu::Buffer,
    /// `[N]`.
    pub opacities: wgpu::Buffer,
    /// `[N, K, 3]`.
    pub colors: wgpu::Buffer,
    /// `[N, F]` (a placeholder when F = 0).
    pub features: wgpu::Buffer,
}

impl GaussianBuffers {
    /// The bindings `project` and `project_backward` share: the parameters block and the scene.
    pub(crate) fn bindings<'a>(&'a self, params: &'a wgpu::Buffer) -> [(&'static str, &'a wgpu::Buffer); 6] {
        [
            ("params", params),
            ("means", &self.means),
            ("quats", &self.quats),
            ("scales", &self.scales),
            ("opacities", &self.opacities),
            ("colors", &self.colors),
        ]
    }

    /// Validates and uploads a scene.
    pub fn upload(ctx: &GpuContext, s: &Splats<'_>) -> Result<Self> {
        s.validate()?;
        Ok(Self {
            count: s.len() as u32,
            num_coeffs: s.num_coeffs as u32,
            sh_degree: s.sh_degree,
            num_features: s.num_features as u32,
            means: ctx.buffer_from("means", s.means)?,
            quats: ctx.buffer_from("quats", s.quats)?,
            scales: ctx.buffer_from("scales", s.scales)?,
            opacities: ctx.buffer_from("opacities", s.opacities)?,
            colors: ctx.buffer_from("colors", s.colors)?,
            features: ctx.buffer_from("features", s.features)?,
        })
    }
}
