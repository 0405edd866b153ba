//! Every kernel and parameter block of gs2m, checked without a GPU (`gpu::registry`): each kernel
//! variant validates on core WGSL and translates with naga's SPIR-V (Vulkan), MSL (Metal: Apple)
//! and HLSL (DX12: Windows, AMD, Intel) back ends, within the binding limits wgpu guarantees; each
//! `#[repr(C)]` struct shared with WGSL (parameter blocks, view records, voxels) has the size and
//! field offsets of its WGSL twin.
//!
//! Translating is evidence that the shaders reach Metal and DX12 through naga, not proof that they
//! run there: the driver's own compiler (Metal's, DXC) still comes after it.

use gs2m_core::gpu::registry::{kernels, struct_layouts};
use gs2m_core::gpu::{kernel, KernelSpec, STORAGE_BUFFERS_PER_STAGE};

/// What WebGPU guarantees without asking for more (`wgpu::Limits::default()`): gs2m's kernels
/// that need more say so below, and the adapter is asked for them at start-up.
const WEBGPU_STORAGE_BUFFERS: u32 = 8;
const WEBGPU_WORKGROUP_STORAGE: u32 = 16384;
const WEBGPU_INVOCATIONS: u32 = 256;

struct Checked {
    key: String,
    storage_buffers: u32,
    workgroup_bytes: u32,
}

fn check(spec: &KernelSpec) -> Result<Checked, String> {
    let key = spec.key();
    let src = spec.compose();
    let (module, info) = kernel::validate(spec.entry, &src, spec.subgroups).map_err(|e| format!("{key}: {e}"))?;
    let (bindings, workgroup) = kernel::reflect(spec.entry, &module, &info, spec.entry).map_err(|e| e.to_string())?;
    let entry = module.entry_points.iter().position(|e| e.name == spec.entry).ok_or(format!("{key}: no entry"))?;
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).map_err(|e| format!("{key}: {e}"))?;
    let workgroup_bytes = module
        .global_variables
        .iter()
        .filter(|(h, v)| v.space == naga::AddressSpace::WorkGroup && !info.get_entry_point(entry)[*h].is_empty())
        .map(|(_, v)| layouter[v.ty].size)
        .sum();
    if workgroup.iter().product::<u32>() > WEBGPU_INVOCATIONS {
        return Err(format!("{key}: workgroup {workgroup:?} is over {WEBGPU_INVOCATIONS} invocations"));
    }
    let stage = naga::ShaderStage::Compute;
    let spv = naga::back::spv::PipelineOptions { shader_stage: stage, entry_point: spec.entry.into() };
    naga::back::spv::write_vec(&module, &info, &naga::back::spv::Options::default(), Some(&spv))
        .map_err(|e| format!("{key}: SPIR-V: {e}"))?;
    let msl = naga::back::msl::PipelineOptions { entry_point: Some((stage, spec.entry.into())), ..Default::default() };
    let msl_options = naga::back::msl::Options { lang_version: (2, 1), ..Default::default() };
    naga::back::msl::write_string(&module, &info, &msl_options, &msl).map_err(|e| format!("{key}: MSL: {e}"))?;
    let hlsl = naga::back::hlsl::PipelineOptions { entry_point: Some((stage, spec.entry.into())) };
    let hlsl_options =
        naga::back::hlsl::Options { shader_model: naga::back::hlsl::ShaderModel::V6_0, ..Default::default() };
    let mut text = String::new();
    naga::back::hlsl::Writer::new(&mut text, &hlsl_options, &hlsl)
        .write(&module, &info, None)
        .map_err(|e| format!("{key}: HLSL: {e}"))?;
    Ok(Checked { key, storage_buffers: bindings.len() as u32, workgroup_bytes })
}

#[test]
fn every_kernel_validates_and_translates_to_spirv_msl_and_hlsl_within_the_limits() {
    let specs = kernels();
    assert!(specs.len() > 60, "the registry lists {} kernel variants", specs.len());
    let mut failures = Vec::new();
    let mut beyond_webgpu = Vec::new();
    for spec in &specs {
        match check(spec) {
            Err(why) => failures.push(why),
            Ok(c) => {
                if c.storage_buffers > STORAGE_BUFFERS_PER_STAGE || c.workgroup_bytes > WEBGPU_WORKGROUP_STORAGE {
                    failures.push(format!(
                        "{}: {} storage buffers, {} B workgroup",
                        c.key, c.storage_buffers, c.workgroup_bytes
                    ));
                }
                if c.storage_buffers > WEBGPU_STORAGE_BUFFERS {
                    beyond_webgpu.push(format!("{} ({} storage buffers)", c.key, c.storage_buffers));
                }
            }
        }
    }
    eprintln!(
        "{} kernel variants checked; {} need more than WebGPU's {WEBGPU_STORAGE_BUFFERS} storage buffers per stage \
         (gs2m asks for {STORAGE_BUFFERS_PER_STAGE}): {}",
        specs.len(),
        beyond_webgpu.len(),
        beyond_webgpu.join(", ")
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_entry_point_of_every_shader_is_registered() {
    let specs = kernels();
    let mut seen: Vec<&str> = Vec::new();
    for spec in &specs {
        if seen.contains(&spec.source) {
            continue;
        }
        seen.push(spec.source);
        let (module, _) =
            kernel::validate(spec.entry, &spec.compose(), spec.subgroups).unwrap_or_else(|e| panic!("{e}"));
        for entry in &module.entry_points {
            assert!(specs.iter().any(|s| s.entry == entry.name), "entry point {} is not in the registry", entry.name);
        }
    }
}

#[test]
fn every_struct_shared_with_wgsl_has_its_twins_layout() {
    let layouts = struct_layouts();
    assert!(layouts.len() >= 15, "{} structs", layouts.len());
    let mut failures = Vec::new();
    for layout in &layouts {
        let src = layout.kernel.compose();
        let (module, _) =
            kernel::validate(layout.name, &src, layout.kernel.subgroups).unwrap_or_else(|e| panic!("{e}"));
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap_or_else(|e| panic!("{e}"));
        let Some((handle, ty)) = module.types.iter().find(|(_, t)| t.name.as_deref() == Some(layout.name)) else {
            failures.push(format!("{}: no WGSL struct of that name in {}", layout.name, layout.kernel.entry));
            continue;
        };
        let naga::TypeInner::Struct { members, .. } = &ty.inner else { panic!("{} is not a struct", layout.name) };
        let wgsl: Vec<(String, usize)> =
            members.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize)).collect();
        // A Rust array may stand for several WGSL scalars (`pad: [u32; 3]` for `_p0, _p1, _p2`,
        // `color: [f32; 3]` for `r, g, b`), so every Rust field must start where a WGSL member
        // does, and the sizes must agree: a field added, dropped or moved on one side only fails.
        // A field whose name both sides use must sit at the same offset (two fields swapped).
        let size = layouter[handle].size as usize;
        let starts = layout.fields.iter().all(|(_, offset)| wgsl.iter().any(|m| m.1 == *offset));
        let named = layout.fields.iter().all(|(name, offset)| wgsl.iter().all(|m| m.0 != *name || m.1 == *offset));
        if size != layout.size || !starts || !named {
            failures.push(format!(
                "{}: Rust {} B {:?}\n   WGSL {size} B {wgsl:?}",
                layout.name, layout.size, layout.fields
            ));
        }
    }
    assert!(failures.is_empty(), "structs differ from their WGSL twins:\n{}", failures.join("\n"));
}
