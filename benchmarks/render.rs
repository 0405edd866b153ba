//! Renderer benchmark: per-kernel GPU times (timestamp queries) of the forward and backward at
//! 128², 256², 512² with 10k and 100k Gaussians, splat·pixel throughput and the backward/forward
//! ratio, then the radix sort alone at a render's sizes. Run: `cargo bench -p gs2m-core --bench
//! render` (GS2M_ADAPTER picks the adapter).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::collections::BTreeMap;
use std::time::Instant;

use gs2m_core::gpu::{AdapterChoice, GpuContext};
use gs2m_core::reference::SplitMix64;
use gs2m_core::render::{self, Camera, GBufferGrads, GaussianBuffers, RenderOptions, Splats};

const REPEATS: usize = 3;

struct Scene {
    means: Vec<f32>,
    quats: Vec<f32>,
    scales: Vec<f32>,
    opacities: Vec<f32>,
    colors: Vec<f32>,
}

/// N Gaussians in a unit cube 4 units in front of the camera, a few pixels wide at 256².
fn scene(n: usize, seed: u64) -> Scene {
    let mut rng = SplitMix64::new(seed);
    let mut s = Scene { means: vec![], quats: vec![], scales: vec![], opacities: vec![], colors: vec![] };
    for _ in 0..n {
        s.means.extend([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(3.0, 5.0)].map(|v| v as f32));
        s.quats.extend([rng.normal(), rng.normal(), rng.normal(), rng.normal()].map(|v| v as f32));
        let base = (rng.uniform(-5.3, -3.9)).exp();
        s.scales.extend([base, base * rng.uniform(0.5, 1.0), base * 0.1].map(|v| v as f32));
        s.opacities.push(rng.uniform(0.2, 0.9) as f32);
        s.colors.extend([rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)].map(|v| v as f32));
    }
    s
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let choice = AdapterChoice::resolve(None);
    let ctx = GpuContext::new_profiled(&choice).expect("a device with timestamp queries");
    let commit = std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    println!(
        "gs2m render benchmark — adapter: {} ({}, {}), features {:?}, commit {commit}",
        ctx.report.name, ctx.report.backend, ctx.report.device_type, ctx.report.features_enabled
    );
    println!(
        "{:>7} {:>9} {:>9} | {:>8} {:>8} {:>8} {:>8} | {:>8} {:>8} {:>8} | {:>9} {:>6} {:>6}",
        "N",
        "image",
        "isects",
        "project",
        "sort+bin",
        "raster",
        "fwd ms",
        "bwd rast",
        "bwd rest",
        "bwd ms",
        "Mspl·px/s",
        "b/f",
        "B/R"
    );
    for n in [10_000, 100_000] {
        let s = scene(n, 7);
        let splats = Splats {
            means: &s.means,
            quats: &s.quats,
            scales: &s.scales,
            opacities: &s.opacities,
            colors: &s.colors,
            num_coeffs: 1,
            sh_degree: None,
            features: &[],
            num_features: 0,
        };
        let g = GaussianBuffers::upload(&ctx, &splats).unwrap();
        for size in [128u32, 256, 512] {
            let f = size as f32;
            let camera = Camera {
                viewmat: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
                k: [[1.6 * f, 0.0, f / 2.0], [0.0, 1.6 * f, f / 2.0], [0.0, 0.0, 1.0]],
                width: size,
                height: size,
            };
            let opts = RenderOptions { observe: false, ..Default::default() }; // as training renders
            let pixels = (size * size) as usize;
            let grads = GBufferGrads { color: vec![1e-3; pixels * 3], depth: vec![1e-4; pixels], ..Default::default() };
            let v = ctx.buffer_from("v", &grads.pack(pixels, 0).unwrap()).unwrap();
            let mut per_kernel: BTreeMap<String, Vec<f64>> = BTreeMap::new();
            let mut isects = 0;
            let mut wall = (vec![], vec![]);
            for rep in 0..=REPEATS {
                let t0 = Instant::now();
                let state = render::render(&ctx, &g, &camera, &opts).unwrap();
                ctx.finish("forward").unwrap();
                let t1 = Instant::now();
                render::render_backward(&ctx, &g, &state, &v).unwrap();
                ctx.finish("backward").unwrap();
                let t2 = Instant::now();
                isects = state.num_intersections;
                let timings = ctx.take_timings().unwrap();
                if rep == 0 {
                    continue; // warm-up: pipelines are created on first use
                }
                wall.0.push((t1 - t0).as_secs_f64() * 1e3);
                wall.1.push((t2 - t1).as_secs_f64() * 1e3);
                let mut sums: BTreeMap<String, f64> = BTreeMap::new();
                for (label, ms) in timings {
                    *sums.entry(label).or_default() += ms;
                }
                for (k, ms) in sums {
                    per_kernel.entry(k).or_default().push(ms);
                }
            }
            let t = |k: &str| per_kernel.get(k).map(|v| median(v.clone())).unwrap_or(0.0);
            let project = t("project");
            let sort_bin = t("bin_keys")
                + t("sort_pairs")
                + t("bin_count")
                + t("exclusive_scan")
                + t("bin_emit")
                + t("bin_ranges");
            let raster = t("rasterize");
            let fwd = project + sort_bin + raster;
            let bwd_raster = t("rasterize_backward");
            let bwd_splat = bwd_raster + t("rasterize_backward_prep") + t("rasterize_backward_gather");
            let bwd_rest = bwd_splat - bwd_raster + t("project_backward");
            let bwd = bwd_raster + bwd_rest;
            let evals = isects as f64 * 256.0;
            println!("{n:>7} {:>9} {isects:>9} | {project:>8.2} {sort_bin:>8.2} {raster:>8.2} {fwd:>8.2} | {bwd_raster:>8.2} {bwd_rest:>8.2} {bwd:>8.2} | {:>9.1} {:>6.2} {:>6.2}",
                format!("{size}x{size}"), evals / (raster * 1e-3) / 1e6, bwd / fwd, bwd_splat / raster);
            // The visibility counts (trim renders, `GBuffer::visible`): the same render with the
            // rasterizer's atomics on, interleaved with it off so that load drift cancels.
            let (mut on, mut off) = (vec![], vec![]);
            for _ in 0..REPEATS {
                for (observe, out) in [(true, &mut on), (false, &mut off)] {
                    render::render(&ctx, &g, &camera, &RenderOptions { observe, ..Default::default() }).unwrap();
                    ctx.finish("forward").unwrap();
                    let r: f64 =
                        ctx.take_timings().unwrap().iter().filter(|(l, _)| l == "rasterize").map(|x| x.1).sum();
                    out.push(r);
                }
            }
            println!(
                "{:>29} wall-clock incl. host: forward {:.1} ms, backward {:.1} ms; rasterize with visibility counts {:.2}× without",
                "",
                median(wall.0),
                median(wall.1),
                median(on) / median(off)
            );
        }
    }
    println!(
        "Mspl·px/s = intersections × 256 pixels / rasterize time (every tile pixel tests every splat of its list).\n\
         b/f = backward ms / forward ms; B/R = the rasterizer's backward (prep + tile kernel + gather) / `rasterize`."
    );
    sort_alone(&ctx);
}

/// `sort_pairs` alone (count, scan and scatter of every pass) at the sizes a render sorts: the
/// depth keys of 100k and 1M Gaussians (32 bits) and the tile keys of 250k and 1M intersections
/// (8 bits: 256 tiles, a 256² image).
fn sort_alone(ctx: &GpuContext) {
    println!("{:>9} {:>5} {:>7} {:>9}", "pairs", "bits", "passes", "sort ms");
    let mut rng = SplitMix64::new(3);
    for (n, bits) in [(100_000u32, 32u32), (1_000_000, 32), (250_000, 8), (1_000_000, 8)] {
        let keys: Vec<u32> = (0..n).map(|_| (rng.uniform(0.0, 1.0) * 4.294_967e9) as u32).collect();
        let values: Vec<u32> = (0..n).collect();
        let mut times = vec![];
        for rep in 0..=REPEATS {
            let (k, v) = (ctx.buffer_from("keys", &keys).unwrap(), ctx.buffer_from("values", &values).unwrap());
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            gs2m_core::gpu::sort::sort_pairs(ctx, &mut enc, &k, &v, n, bits).unwrap();
            ctx.queue.submit([enc.finish()]);
            ctx.finish("sort").unwrap();
            let ms: f64 = ctx.take_timings().unwrap().iter().filter(|(l, _)| l == "sort_pairs").map(|x| x.1).sum();
            if rep > 0 {
                times.push(ms);
            }
        }
        println!("{n:>9} {bits:>5} {:>7} {:>9.2}", gs2m_core::gpu::sort::pass_count(bits), median(times));
    }
}
