//! Losses on the GPU, recorded into the caller's encoder: each ADDS its gradient into a gradient
//! buffer and writes its unweighted terms into a small buffer by a deterministic reduction.
//!
//! [`image`]: L1 + D-SSIM (method §2.1) and binary cross-entropy (§2.3) on strided views into
//! packed per-pixel buffers. The f64 twins are in [`crate::reference::loss`].

pub mod geometry;
pub mod image;
pub mod multiview;

pub use image::{bce, l1_dssim, ImageView};
