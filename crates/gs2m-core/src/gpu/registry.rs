//! Every kernel gs2m dispatches and every parameter block it uploads, declared once, so that one
//! GPU-free test (`tests/registry.rs`) can check them all: naga validation on core WGSL, the
//! translation to SPIR-V, MSL and HLSL, the binding counts against the backends' limits, and each
//! `#[repr(C)]` block's layout against its WGSL twin.
//!
//! A parameter block is declared with [`gpu_struct!`], which writes the struct and its
//! [`GpuStruct`] description from one list of fields, so the check cannot miss a field.

use super::shaders::KernelSpec;
use super::{scan, sort};
use crate::{loss, mesh, render, shading, train};

/// A `#[repr(C)]` block uploaded as `var<storage, read>` parameters, mirrored by a WGSL struct of
/// the same name.
pub trait GpuStruct {
    /// The struct's name, in Rust and in WGSL.
    const NAME: &'static str;
    /// Each field's name and byte offset, in declaration order.
    fn fields() -> Vec<(&'static str, usize)>;
}

/// Declares a parameter block: the `#[repr(C)]`, `Pod` struct and its [`GpuStruct`] description.
macro_rules! gpu_struct {
    ($(#[$attr:meta])* $vis:vis struct $name:ident {
        $($(#[$field_attr:meta])* $field_vis:vis $field:ident : $ty:ty),* $(,)?
    }) => {
        $(#[$attr])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
        $vis struct $name {
            $($(#[$field_attr])* $field_vis $field: $ty),*
        }

        impl $crate::gpu::registry::GpuStruct for $name {
            const NAME: &'static str = stringify!($name);
            fn fields() -> Vec<(&'static str, usize)> {
                vec![$((stringify!($field), std::mem::offset_of!($name, $field))),*]
            }
        }
    };
}
pub(crate) use gpu_struct;

/// A parameter block's Rust layout and a kernel whose WGSL declares its twin.
#[derive(Clone, Debug)]
pub struct StructLayout {
    /// The struct's name.
    pub name: &'static str,
    /// `size_of` the Rust struct.
    pub size: usize,
    /// Field names and byte offsets, in order.
    pub fields: Vec<(&'static str, usize)>,
    /// A kernel variant whose composed WGSL holds the struct.
    pub kernel: KernelSpec,
}

impl StructLayout {
    /// The layout of `T`, checked against the WGSL of `kernel`.
    pub fn of<T: GpuStruct>(kernel: KernelSpec) -> Self {
        Self { name: T::NAME, size: std::mem::size_of::<T>(), fields: T::fields(), kernel }
    }
}

/// Every kernel variant gs2m can dispatch (training, rendering, sort and scan, shading, fusion).
pub fn kernels() -> Vec<KernelSpec> {
    [
        render::kernel_specs(),
        sort::kernel_specs(),
        scan::kernel_specs(),
        train::params::kernel_specs(),
        train::adam::kernel_specs(),
        loss::image::kernel_specs(),
        loss::geometry::kernel_specs(),
        loss::multiview::kernel_specs(),
        loss::roughness::kernel_specs(),
        loss::smoothness::kernel_specs(),
        shading::envmap::kernel_specs(),
        shading::shade::kernel_specs(),
        vec![shading::brdf_lut::kernel_spec(shading::brdf_lut::LUT_SAMPLES), mesh::fusion::kernel_spec()],
    ]
    .concat()
}

/// Every parameter block gs2m uploads, each with a kernel that declares its WGSL twin.
pub fn struct_layouts() -> Vec<StructLayout> {
    let mut all = vec![
        render::params::layout(),
        sort::layout(),
        scan::layout(),
        train::params::layout(),
        train::adam::layout(),
        loss::image::layout(),
        loss::geometry::layout(),
        loss::multiview::layout(),
        loss::roughness::layout(),
        loss::smoothness::layout(),
        shading::envmap::layout(),
        shading::shade::layout(),
    ];
    all.extend(mesh::fusion::layouts());
    all.extend(loss::frame_layouts());
    all
}
