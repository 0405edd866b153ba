//! gs2m-core: the GS-2M engine — a differentiable Gaussian splat renderer in WGSL driven through
//! wgpu, its optimiser, and mesh extraction. See `DESIGN.md` of the project for the rooms.

pub mod error;
pub mod gpu;
pub mod io;
pub mod loss;
pub mod mesh;
/// The f64 oracle of every kernel (feature `reference`, on by default; the wheel leaves it out).
#[cfg(feature = "reference")]
pub mod reference;
pub mod render;
pub mod rng;
pub mod shading;
pub mod train;

pub use error::{Error, Result};
