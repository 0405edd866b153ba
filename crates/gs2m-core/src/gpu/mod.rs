//! The GPU runtime: adapter choice and device ([`context`]), shader composition ([`shaders`]),
//! kernels bound by name ([`kernel`]), buffers ([`buffer`]), the sort/scan primitives and the
//! registry of every kernel and parameter block ([`registry`]).

pub mod buffer;
pub mod context;
pub mod kernel;
pub mod profile;
pub mod registry;
pub mod scan;
pub mod shaders;
pub mod sort;

pub use context::{
    list_adapters, AdapterChoice, AdapterReport, GpuContext, MIN_SUBGROUP_SIZE, PORTABLE_ENV, STORAGE_BUFFERS_PER_STAGE,
};
pub use kernel::{record, Kernel, Work};
pub use shaders::KernelSpec;
