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
