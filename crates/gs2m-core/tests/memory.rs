//! Host memory stays flat over repeated losses: lavapipe (Mesa 22.3) recompiled (and leaked) a
//! kernel at every dispatch when uniform values steered its loops, 2.2 MiB a dispatch of ssim_map,
//! so a long training run grew by gigabytes; no kernel binds a uniform now (`kernel::reflect`).
//! Alone in this binary, so no other test moves the process's RSS.
#![allow(clippy::unwrap_used)]

mod common;

use gs2m_core::loss::{self, ImageView};

fn resident_mib() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    let pages: f64 = statm.split_whitespace().nth(1).and_then(|v| v.parse().ok()).unwrap_or(0.0);
    pages * 4096.0 / 1048576.0
}

#[test]
fn repeated_l1_dssim_calls_do_not_grow_host_memory() {
    let ctx = common::gpu();
    let (w, h) = (48u32, 40u32);
    let n = (3 * w * h) as usize;
    let pred = ctx.buffer_from("pred", &vec![0.5f32; n]).unwrap();
    let target = ctx.buffer_from("target", &vec![0.4f32; n]).unwrap();
    let grad = ctx.buffer_zeroed::<f32>("grad", n).unwrap();
    let terms = ctx.buffer_zeroed::<f32>("terms", 2).unwrap();
    let view = |b| ImageView { buffer: b, stride: 3, offset: 0 };
    let run = |calls: usize| {
        for _ in 0..calls {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            loss::l1_dssim(&ctx, &mut enc, view(&pred), view(&target), view(&grad), None, w, h, 0.2, 1.0, &terms)
                .unwrap();
            ctx.queue.submit([enc.finish()]);
        }
        let _: Vec<f32> = ctx.read(&terms, 2).unwrap();
    };
    run(20); // warm-up: pipelines, allocator pools
    let before = resident_mib();
    run(200);
    let grown = resident_mib() - before;
    // The leak grew 200 calls by about 700 MiB; allocator noise is a few MiB.
    assert!(grown < 40.0, "200 l1_dssim calls grew the resident memory by {grown:.1} MiB");
}
