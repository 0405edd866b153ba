//! Compute kernels: composed WGSL, reflected bindings, and dispatch that binds buffers by name.
//!
//! Each kernel's bind-group layout is built from naga's reflection of the entry point (only the
//! globals it uses, read-only storage marked as such), so Rust never lists `@binding(N)` numbers:
//! a dispatch passes `("means", &buffer)` pairs, and a missing, extra or misnamed binding is an
//! error naming the kernel and the binding.
//!
//! Parameters are `var<storage, read>` blocks, never `var<uniform>`: lavapipe (Mesa 22.3) inlines
//! uniform values that steer a kernel's branches and loops, recompiles the kernel at every dispatch
//! and keeps every copy (20 ms and 2.2 MiB per dispatch of `ssim_map`; tests/memory.rs). A uniform
//! binding is therefore an error here.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::context::GpuContext;
use super::shaders::KernelSpec;
use crate::error::{Error, Result};

/// How a binding is used by the shader.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BindingKind {
    /// `var<storage, read>`.
    StorageRead,
    /// `var<storage, read_write>`.
    StorageReadWrite,
}

/// One reflected binding of a kernel.
#[derive(Clone, Debug)]
pub struct Binding {
    /// The WGSL variable name.
    pub name: String,
    /// Its `@binding` index in group 0.
    pub index: u32,
    /// How it is used.
    pub kind: BindingKind,
}

/// A compute pipeline with its reflected bindings.
pub struct Kernel {
    /// Entry point name (also the label of everything made for it).
    pub name: String,
    /// `@workgroup_size` of the entry point.
    pub workgroup_size: [u32; 3],
    /// The bindings the entry point uses.
    pub bindings: Vec<Binding>,
    layout: wgpu::BindGroupLayout,
    pipeline: wgpu::ComputePipeline,
}

/// Pipelines are built once per (entry point, constants) and shared.
pub(crate) type KernelCache = Mutex<HashMap<String, Arc<Kernel>>>;

/// Parses and validates composed WGSL with core capabilities only (the portable path), plus the
/// subgroup operations where the variant asks for them ([`KernelSpec::subgroups`]).
pub fn validate(name: &str, source: &str, subgroups: bool) -> Result<(naga::Module, naga::valid::ModuleInfo)> {
    let module = naga::front::wgsl::parse_str(source)
        .map_err(|e| Error::Shader { kernel: name.into(), why: e.emit_to_string(source) })?;
    let capabilities = match subgroups {
        true => naga::valid::Capabilities::SUBGROUP,
        false => naga::valid::Capabilities::empty(),
    };
    let info = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), capabilities)
        .validate(&module)
        .map_err(|e| Error::Shader { kernel: name.into(), why: e.emit_to_string(source) })?;
    Ok((module, info))
}

/// The bindings `entry` uses, in binding order, and its workgroup size.
pub fn reflect(
    name: &str,
    module: &naga::Module,
    info: &naga::valid::ModuleInfo,
    entry: &str,
) -> Result<(Vec<Binding>, [u32; 3])> {
    let index = module
        .entry_points
        .iter()
        .position(|e| e.name == entry)
        .ok_or_else(|| Error::Shader { kernel: name.into(), why: format!("no entry point '{entry}'") })?;
    let usage = info.get_entry_point(index);
    let mut bindings = Vec::new();
    for (handle, var) in module.global_variables.iter() {
        let (Some(res), false) = (&var.binding, usage[handle].is_empty()) else { continue };
        let kind = match var.space {
            naga::AddressSpace::Uniform => {
                return Err(Error::Shader {
                    kernel: name.into(),
                    why: format!(
                        "binds '{}' as var<uniform>; declare it var<storage, read>",
                        var.name.as_deref().unwrap_or("?")
                    ),
                })
            }
            naga::AddressSpace::Storage { access } if access.contains(naga::StorageAccess::STORE) => {
                BindingKind::StorageReadWrite
            }
            naga::AddressSpace::Storage { .. } => BindingKind::StorageRead,
            _ => continue,
        };
        if res.group != 0 {
            return Err(Error::Shader { kernel: name.into(), why: "all bindings must be in @group(0)".into() });
        }
        let var_name = var.name.clone().unwrap_or_default();
        bindings.push(Binding { name: var_name, index: res.binding, kind });
    }
    bindings.sort_by_key(|b| b.index);
    Ok((bindings, module.entry_points[index].workgroup_size))
}

impl Kernel {
    fn build(ctx: &GpuContext, spec: &KernelSpec) -> Result<Self> {
        let source = spec.compose();
        let name = spec.entry;
        if spec.subgroups && ctx.subgroup_min_size.is_none() {
            return Err(Error::Shader {
                kernel: name.into(),
                why: "uses subgroup operations, and the device was opened without the subgroup feature".into(),
            });
        }
        let (module, info) = validate(name, &source, spec.subgroups)?;
        let (bindings, workgroup_size) = reflect(name, &module, &info, name)?;
        let storage = bindings.len() as u32;
        if storage > ctx.limits.max_storage_buffers_per_shader_stage {
            return Err(Error::Shader {
                kernel: name.into(),
                why: format!(
                    "uses {storage} storage buffers, the device allows {}",
                    ctx.limits.max_storage_buffers_per_shader_stage
                ),
            });
        }
        let entries: Vec<_> = bindings
            .iter()
            .map(|b| wgpu::BindGroupLayoutEntry {
                binding: b.index,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage { read_only: b.kind == BindingKind::StorageRead },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let layout =
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(name), entries: &entries });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(name),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(name),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(name),
            layout: Some(&pipeline_layout),
            module: &shader,
            entry_point: Some(name),
            compilation_options: Default::default(),
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Shader { kernel: name.into(), why: e.to_string() });
        }
        Ok(Self { name: name.to_string(), workgroup_size, bindings, layout, pipeline })
    }

    /// The kernel for `spec` on `ctx`, built on first use.
    pub fn get(ctx: &GpuContext, spec: &KernelSpec) -> Result<Arc<Self>> {
        let key = spec.key();
        if let Some(k) = ctx.kernels.lock().ok().and_then(|m| m.get(&key).cloned()) {
            return Ok(k);
        }
        let kernel = Arc::new(Self::build(ctx, spec)?);
        if let Ok(mut map) = ctx.kernels.lock() {
            map.insert(key, kernel.clone());
        }
        Ok(kernel)
    }

    /// Records one dispatch of `groups` workgroups, binding buffers by their WGSL names.
    pub fn dispatch(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        buffers: &[(&str, &wgpu::Buffer)],
        groups: [u32; 3],
    ) -> Result<()> {
        if let Some((extra, _)) = buffers.iter().find(|(n, _)| !self.bindings.iter().any(|b| b.name == *n)) {
            return Err(Error::Shader {
                kernel: self.name.clone(),
                why: format!("was given '{extra}', which it does not bind"),
            });
        }
        let mut entries = Vec::with_capacity(self.bindings.len());
        for b in &self.bindings {
            let Some((_, buf)) = buffers.iter().find(|(n, _)| *n == b.name) else {
                return Err(Error::Shader {
                    kernel: self.name.clone(),
                    why: format!("binding '{}' was not given", b.name),
                });
            };
            entries.push(wgpu::BindGroupEntry { binding: b.index, resource: buf.as_entire_binding() });
        }
        let group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(&self.name),
            layout: &self.layout,
            entries: &entries,
        });
        if groups.contains(&0) {
            return Ok(());
        }
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &group, &[]);
        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
        Ok(())
    }

    /// Workgroup counts covering `threads` invocations along x, folded into y past the per-dimension
    /// limit (shaders recover the linear index with `linear_index` from common.wgsl).
    pub fn groups_for(&self, threads: u32) -> [u32; 3] {
        let n = threads.div_ceil(self.workgroup_size[0]);
        let max = 65535;
        if n <= max {
            [n, 1, 1]
        } else {
            [max, n.div_ceil(max), 1]
        }
    }
}

/// How much work a dispatch covers.
#[derive(Clone, Copy, Debug)]
pub enum Work {
    /// One invocation per item along x (folded into y past the per-dimension limit).
    Threads(u32),
    /// Explicit workgroup counts (e.g. one per tile).
    Groups([u32; 3]),
}

/// Records one kernel in its own compute pass (labelled with the kernel's name) on `encoder`.
pub fn record(
    ctx: &GpuContext,
    encoder: &mut wgpu::CommandEncoder,
    spec: &KernelSpec,
    buffers: &[(&str, &wgpu::Buffer)],
    work: Work,
) -> Result<()> {
    let kernel = Kernel::get(ctx, spec)?;
    let groups = match work {
        Work::Threads(n) => kernel.groups_for(n),
        Work::Groups(g) => g,
    };
    let mut pass = ctx.begin_pass(encoder, &kernel.name);
    kernel.dispatch(ctx, &mut pass, buffers, groups)
}
