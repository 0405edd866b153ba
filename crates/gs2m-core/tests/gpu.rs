//! The GPU runtime: adapter choice, errors, kernels bound by name.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gs2m_core::gpu::{list_adapters, AdapterChoice, GpuContext, Kernel, KernelSpec};
use gs2m_core::Error;

const ADD_ONE: &str = "
@group(0) @binding(0) var<storage, read> src: array<u32>;
@group(0) @binding(1) var<storage, read_write> dst: array<u32>;
@compute @workgroup_size(64)
fn add_one(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 64u);
    if i < arrayLength(&src) { dst[i] = src[i] + BIAS; }
}";

#[test]
fn adapters_are_listed_and_the_cpu_one_is_found() {
    let all = list_adapters();
    assert!(!all.is_empty(), "no adapter listed");
    assert!(all.iter().all(|a| a.backend != "Gl"), "a GL adapter was listed: {all:?}");
    let cpu = GpuContext::new(&AdapterChoice::Cpu).expect("the CPU adapter (lavapipe) must be installed for the tests");
    assert_eq!(cpu.report.device_type, "Cpu");
    // lavapipe has subgroups of 8: the default device uses them, the portable one nothing.
    if std::env::var(gs2m_core::gpu::PORTABLE_ENV).is_err() {
        assert_eq!(cpu.report.features_enabled, ["subgroup"], "{:?}", cpu.report);
        assert_eq!(cpu.subgroup_min_size, Some(8));
    }
    let portable = GpuContext::portable(&AdapterChoice::Cpu).unwrap();
    assert!(portable.report.features_enabled.is_empty(), "the portable path enables no optional feature");
    assert_eq!(portable.subgroup_min_size, None);
}

#[test]
fn unknown_adapter_name_lists_the_available_ones() {
    let err = GpuContext::new(&AdapterChoice::Name("no-such-gpu-xyz".into())).err().expect("must fail");
    let text = err.to_string();
    assert!(matches!(err, Error::AdapterNotFound { .. }), "{text}");
    assert!(text.contains("no-such-gpu-xyz") && text.contains("available"), "{text}");
}

#[test]
fn a_kernel_binds_by_name_and_runs_past_65535_workgroups() {
    let ctx = common::gpu();
    let spec = KernelSpec::new(ADD_ONE, "add_one").with("BIAS", 7);
    let kernel = Kernel::get(&ctx, &spec).unwrap();
    assert_eq!(kernel.bindings.iter().map(|b| b.name.as_str()).collect::<Vec<_>>(), ["src", "dst"]);
    let n = 65535 * 64 + 1000; // needs a second row of workgroups
    let src: Vec<u32> = (0..n as u32).collect();
    let a = ctx.buffer_from("src", &src).unwrap();
    let b = ctx.buffer_zeroed::<u32>("dst", n).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        kernel.dispatch(&ctx, &mut pass, &[("src", &a), ("dst", &b)], kernel.groups_for(n as u32)).unwrap();
    }
    ctx.queue.submit([enc.finish()]);
    let out: Vec<u32> = ctx.read(&b, n).unwrap();
    assert!(out.iter().enumerate().all(|(i, &v)| v == i as u32 + 7));
}

#[test]
fn a_missing_or_extra_binding_is_an_error_naming_it() {
    let ctx = common::gpu();
    let kernel = Kernel::get(&ctx, &KernelSpec::new(ADD_ONE, "add_one").with("BIAS", 1)).unwrap();
    let a = ctx.buffer_zeroed::<u32>("a", 4).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let mut pass = enc.begin_compute_pass(&Default::default());
    let missing = kernel.dispatch(&ctx, &mut pass, &[("src", &a)], [1, 1, 1]).unwrap_err().to_string();
    assert!(missing.contains("'dst'"), "{missing}");
    let extra =
        kernel.dispatch(&ctx, &mut pass, &[("src", &a), ("dst", &a), ("oops", &a)], [1, 1, 1]).unwrap_err().to_string();
    assert!(extra.contains("'oops'"), "{extra}");
}

#[test]
fn a_uniform_binding_is_rejected_and_the_device_binds_the_kernels_storage() {
    let ctx = common::gpu();
    let src = ADD_ONE
        .replace("var<storage, read> src: array<u32>;", "var<uniform> src: vec4<u32>;")
        .replace("if i < arrayLength(&src) { dst[i] = src[i] + BIAS; }", "dst[i] = src.x + BIAS;");
    let spec = KernelSpec::new(Box::leak(src.into_boxed_str()), "add_one").with("BIAS", 2);
    let why = Kernel::get(&ctx, &spec).err().expect("a uniform binding must be refused").to_string();
    assert!(why.contains("'src'") && why.contains("var<storage, read>"), "{why}");
    assert_eq!(ctx.limits.max_storage_buffers_per_shader_stage, gs2m_core::gpu::STORAGE_BUFFERS_PER_STAGE);
}

#[test]
fn an_allocation_over_the_limit_names_its_size() {
    let ctx = common::gpu();
    let huge = (ctx.limits.max_storage_buffer_binding_size / 4 + 1) as usize;
    let err = ctx.buffer_zeroed::<u32>("too-big", huge).unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(err, Error::OutOfMemory { .. })
            && text.contains("too-big")
            && text.contains(&((huge * 4) as u64).to_string()),
        "{text}"
    );
}
