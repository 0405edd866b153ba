//! The training engine: parameters ([`params`]), their initialisation ([`init`]), Adam ([`adam`]),
//! the schedule ([`config`]), densification ([`densify`]), checkpoints ([`checkpoint`]), the INRIA
//! splat format ([`splats_ply`]), the material stage ([`materials`]) and the loop that drives them
//! ([`trainer`]). The losses it takes
//! gradients from live in [`crate::loss`].

pub mod adam;
pub mod checkpoint;
pub mod config;
pub mod dataset;
pub mod densify;
pub mod init;
pub mod materials;
pub mod params;
pub mod splats_ply;
pub mod trainer;

pub use config::{Background, TrainConfig};
pub use dataset::{Dataset, View};
pub use materials::MaterialMaps;
pub use trainer::{StepReport, Trainer};
