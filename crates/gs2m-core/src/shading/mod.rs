//! Physically based deferred shading (method §4): the learnable environment cubemap and its
//! prefiltered mip chain ([`envmap`]), the split-sum BRDF lookup table
//! ([`brdf_lut`](mod@brdf_lut)) and the Cook–Torrance shading of the G-buffer with its backward
//! ([`shade`](mod@shade)).
//!
//! Everything is recorded into the caller's encoder (except the one-off LUT and the export),
//! gradients are ADDED into the caller's buffers, and every reduction has a fixed order: results
//! are bit-identical run to run. The f64 twins are in `crate::reference::shading`.

pub mod brdf_lut;
pub mod envmap;
pub mod shade;

pub use brdf_lut::{brdf_lut, LUT_RES, LUT_SAMPLES};
pub use envmap::{build_mips, build_mips_backward, equirect, EnvMap, EnvMips};
pub use shade::{shade, shade_backward, Metallic, ShadeGrads};

pub(crate) use crate::loss::{check_distinct, check_floats, check_view};
