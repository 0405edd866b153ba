//! The one place tests get their device: the adapter `GS2M_ADAPTER` names (CI: `cpu`, lavapipe),
//! reported once so a failing log names the machine.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Arc, Once};

use gs2m_core::gpu::{AdapterChoice, GpuContext};

/// The shared test device.
pub fn gpu() -> Arc<GpuContext> {
    static REPORT: Once = Once::new();
    let ctx = GpuContext::shared(&AdapterChoice::resolve(None)).expect("no GPU adapter for the tests");
    REPORT.call_once(|| eprintln!("gs2m tests on {:?}", ctx.report));
    ctx
}

/// The test adapter opened on the portable path (core WGSL, no optional feature), for the kernels
/// that have a variant with optional features: both paths run against the same oracle.
pub fn portable_gpu() -> Arc<GpuContext> {
    static CTX: std::sync::OnceLock<Arc<GpuContext>> = std::sync::OnceLock::new();
    CTX.get_or_init(|| {
        Arc::new(GpuContext::portable(&AdapterChoice::resolve(None)).expect("no GPU adapter for the tests"))
    })
    .clone()
}

/// The shared test device and the portable one, each with a name for messages.
pub fn both_paths() -> [(&'static str, Arc<GpuContext>); 2] {
    [("default", gpu()), ("portable", portable_gpu())]
}

/// The f32 camera of a reference camera.
pub fn f32_camera(c: &gs2m_core::reference::Camera) -> gs2m_core::render::Camera {
    gs2m_core::render::Camera {
        viewmat: c.viewmat.map(|row| row.map(|v| v as f32)),
        k: c.k.map(|row| row.map(|v| v as f32)),
        width: c.width as u32,
        height: c.height as u32,
    }
}

/// The f32 camera of an f64 `K`, world-to-camera matrix and size (synthetic depth maps are cast
/// in f64 against the camera's widened entries, `k_f64` / `viewmat_f64`).
pub fn camera(k: [[f64; 3]; 3], world_to_camera: [[f64; 4]; 4], w: usize, h: usize) -> gs2m_core::render::Camera {
    gs2m_core::render::Camera {
        viewmat: world_to_camera.map(|row| row.map(|v| v as f32)),
        k: k.map(|row| row.map(|v| v as f32)),
        width: w as u32,
        height: h as u32,
    }
}

/// A look-at camera with focal `focal_factor × width` whose entries are exactly f32 values (so the
/// f64 reference and the GPU see the same camera).
pub fn exact_camera(
    eye: [f64; 3],
    target: [f64; 3],
    w: usize,
    h: usize,
    focal_factor: f64,
) -> gs2m_core::reference::Camera {
    let mut c = gs2m_core::reference::look_at_camera(eye, target, w, h, focal_factor * w as f64);
    c.viewmat.iter_mut().flatten().for_each(|v| *v = *v as f32 as f64);
    c.k.iter_mut().flatten().for_each(|v| *v = *v as f32 as f64);
    c
}
