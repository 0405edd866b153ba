//! Posed images for training: host views (checked) and their GPU copies, uploaded once.

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::loss::{Gray, MAX_GRAY_SCALE};
use crate::render::Camera;

/// One training view.
#[derive(Clone, Debug)]
pub struct View {
    /// Its camera.
    pub camera: Camera,
    /// Name (file stem) for reports and errors.
    pub name: String,
    /// `[H, W, 3]` sRGB values in [0, 1].
    pub image: Vec<f32>,
    /// `[H, W]` object mask in [0, 1], if any.
    pub mask: Option<Vec<f32>>,
    /// `[s·H, s·W]` gray image of the NCC terms at s = [`Dataset::ncc_scale`] (luma of the masked
    /// image, from the finer original); `None` at s = 1 computes it from `image`.
    pub gray: Option<Vec<f32>>,
}

/// Posed images, optional sparse points and the scene extent.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// Training views.
    pub views: Vec<View>,
    /// `[P, 3]` sparse points (SfM), possibly empty.
    pub points: Vec<[f32; 3]>,
    /// `[P, 3]` their colours in [0, 1].
    pub point_colors: Vec<[f32; 3]>,
    /// How much finer the views' gray images are than their images (1..=[`MAX_GRAY_SCALE`]): the
    /// reference samples NCC patches at the original resolution of its downscaled runs.
    pub ncc_scale: u32,
}

impl Default for Dataset {
    fn default() -> Self {
        Self { views: vec![], points: vec![], point_colors: vec![], ncc_scale: 1 }
    }
}

impl Dataset {
    /// Checks sizes and values; errors name the view.
    pub fn validate(&self) -> Result<()> {
        if self.views.is_empty() {
            return Err(Error::bad_input("dataset", "no training views"));
        }
        if !(1..=MAX_GRAY_SCALE).contains(&self.ncc_scale) {
            return Err(Error::bad_input("ncc_scale", format!("is {}; use 1..={MAX_GRAY_SCALE}", self.ncc_scale)));
        }
        for v in &self.views {
            v.camera.validate().map_err(|e| Error::bad_input(format!("view '{}'", v.name), e.to_string()))?;
            let pixels = (v.camera.width * v.camera.height) as usize;
            if v.image.len() != 3 * pixels {
                return Err(Error::bad_input(
                    format!("view '{}'", v.name),
                    format!("image has {} values, expected {}x{}x3", v.image.len(), v.camera.height, v.camera.width),
                ));
            }
            if v.image.iter().any(|x| !x.is_finite()) {
                return Err(Error::bad_input(format!("view '{}'", v.name), "image has non-finite values"));
            }
            if let Some(m) = &v.mask {
                if m.len() != pixels {
                    return Err(Error::bad_input(
                        format!("view '{}'", v.name),
                        format!("mask has {} values, expected {pixels}", m.len()),
                    ));
                }
            }
            let s = self.ncc_scale as usize;
            match &v.gray {
                None if s > 1 => {
                    return Err(Error::bad_input(
                        format!("view '{}'", v.name),
                        format!("has no gray image, which ncc_scale {s} needs"),
                    ))
                }
                Some(g) if g.len() != s * s * pixels || g.iter().any(|x| !x.is_finite()) => {
                    return Err(Error::bad_input(
                        format!("view '{}'", v.name),
                        format!(
                            "gray image has {} values, expected {}x{} finite ones (ncc_scale {s})",
                            g.len(),
                            s * v.camera.height as usize,
                            s * v.camera.width as usize
                        ),
                    ))
                }
                _ => {}
            }
        }
        if self.points.len() != self.point_colors.len() {
            return Err(Error::bad_input("points", "points and point colours differ in length"));
        }
        Ok(())
    }

    /// True when any view has a mask (the alpha loss applies).
    pub fn has_masks(&self) -> bool {
        self.views.iter().any(|v| v.mask.is_some())
    }

    /// 3DGS's scene extent: 1.1 × the largest distance of a camera centre from their mean.
    pub fn extent(&self) -> f32 {
        let centres: Vec<[f32; 3]> = self.views.iter().map(|v| camera_centre(&v.camera)).collect();
        let n = centres.len().max(1) as f32;
        let mean = centres.iter().fold([0.0; 3], |a, c| [a[0] + c[0] / n, a[1] + c[1] / n, a[2] + c[2] / n]);
        let radius = centres
            .iter()
            .map(|c| ((c[0] - mean[0]).powi(2) + (c[1] - mean[1]).powi(2) + (c[2] - mean[2]).powi(2)).sqrt())
            .fold(0.0, f32::max);
        1.1 * radius.max(1e-6)
    }
}

/// Camera centre C = −Rᵀ t.
pub fn camera_centre(c: &Camera) -> [f32; 3] {
    let v = c.viewmat;
    std::array::from_fn(|j| -(0..3).map(|i| v[i][j] * v[i][3]).sum::<f32>())
}

/// A view's target on the GPU: the image premultiplied by its mask, and the mask (ones without).
#[derive(Clone)]
pub struct GpuView {
    /// `[H, W, 3]`.
    pub image: wgpu::Buffer,
    /// `[H, W]`.
    pub mask: wgpu::Buffer,
    /// The gray image of the NCC terms, `[s·H, s·W]` (Y = 0.299 R + 0.587 G + 0.114 B).
    pub gray: wgpu::Buffer,
    /// Its scale s.
    pub gray_scale: u32,
}

impl GpuView {
    /// The gray image as the NCC terms take it.
    pub fn gray(&self) -> Gray<'_> {
        Gray { buffer: &self.gray, scale: self.gray_scale }
    }
}

/// Uploads every view once.
pub fn upload(ctx: &GpuContext, data: &Dataset) -> Result<Vec<GpuView>> {
    data.views
        .iter()
        .map(|v| {
            let pixels = v.image.len() / 3;
            let mask = v.mask.clone().unwrap_or_else(|| vec![1.0; pixels]);
            let image: Vec<f32> = v.image.iter().enumerate().map(|(i, x)| x * mask[i / 3]).collect();
            let image = ctx.buffer_from("image", &image)?;
            let gray = match &v.gray {
                Some(g) => ctx.buffer_from("gray", g)?,
                None => {
                    let gray = ctx.buffer_zeroed::<f32>("gray", pixels)?;
                    let mut enc = ctx.device.create_command_encoder(&Default::default());
                    let view = crate::loss::ImageView { buffer: &image, stride: 3, offset: 0 };
                    crate::loss::multiview::to_gray(ctx, &mut enc, view, v.camera.width, v.camera.height, &gray)?;
                    ctx.queue.submit([enc.finish()]);
                    gray
                }
            };
            Ok(GpuView { image, mask: ctx.buffer_from("mask", &mask)?, gray, gray_scale: data.ncc_scale })
        })
        .collect()
}
