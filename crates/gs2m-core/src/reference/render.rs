//! The whole renderer, forward and backward: spec §1 → §2 → §3, and §4 in reverse.

use super::{
    project, project_backward, rasterize, rasterize_backward, Camera, GBuffer, GBufferGrads, GaussianGrads, Gaussians,
    RenderOptions,
};

/// Projects and rasterizes `g` seen by `cam`.
pub fn render(g: &Gaussians, cam: &Camera, opts: &RenderOptions) -> GBuffer {
    rasterize(&project(g, cam, opts), cam, opts)
}

/// dL/d(inputs) for the upstream map gradients `v` of [`render`] (analytic, both stages chained).
pub fn render_backward(g: &Gaussians, cam: &Camera, opts: &RenderOptions, v: &GBufferGrads) -> GaussianGrads {
    let p = project(g, cam, opts);
    let vp = rasterize_backward(&p, cam, opts, v);
    project_backward(g, cam, opts, &p, &vp)
}
