//! Losses on the GPU, recorded into the caller's encoder: each ADDS its gradient into a gradient
//! buffer and writes its unweighted terms into a small buffer by a deterministic reduction.
//!
//! [`image`]: L1 + D-SSIM (method §2.1) and binary cross-entropy (§2.3) on strided views into
//! packed per-pixel buffers; [`geometry`]: L_plane and depth–normal consistency (§2.2, §2.4);
//! [`multiview`]: the multi-view geometric and NCC terms with the occlusion filter (§2.5);
//! [`roughness`]: L_ro (§2.8); [`smoothness`]: L_tv and L_sm (§2.6–2.7). The f64 twins are in
//! [`crate::reference`].

pub mod geometry;
pub mod image;
pub mod multiview;
pub mod roughness;
pub mod smoothness;

pub use image::{bce, l1_dssim, ImageView};
