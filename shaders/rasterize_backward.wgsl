// rasterize_backward.wgsl — gradient of the G-buffer w.r.t. every splat, deterministically.
//
// 1. `rasterize_backward_prep` (per pixel) folds the depth gradient into the normal and distance
//    channels and precomputes G_total = Σ_ch g_ch·out_ch + g_alpha·alpha.
// 2. `rasterize_backward` (per tile) replays the forward front to back and writes ONE partial per
//    (tile, splat) to the intersection's own slot. Two variants, composed after this file:
//    rasterize_backward_tile.wgsl (core WGSL, a splat per invocation) and
//    rasterize_backward_subgroup.wgsl (pixels per invocation, subgroup sums). Both keep two
//    scalars of state per pixel, transmittance T and G_front = Σ_{j<i} α_j T_j (g·f_j + g_alpha),
//    which is all dL/dα_i needs:
//      dL/dα_i = T_i w_i − (G_total − G_front − α_i T_i w_i)/(1 − α_i),  w_i = g·f_i + g_alpha.
// 3. `rasterize_backward_gather` (per Gaussian) sums its slots in order: no float atomics, same bits
//    every run.

const NUM_CH: u32 = GEOM_CHANNELS + NUM_FEATURES;
const GB_STRIDE: u32 = NUM_CH + 3u;
const VG_STRIDE: u32 = NUM_CH + 2u;          // upstream: channels, alpha, depth
const VP_STRIDE: u32 = NUM_CH + 3u;          // folded: channels, alpha, G_total, replay count
const PARTIAL_STRIDE: u32 = V_SPLAT_STRIDE + NUM_FEATURES;

@group(0) @binding(0) var<storage, read> params: RenderParams;
@group(0) @binding(1) var<storage, read> gbuffer: array<f32>;        // [H, W, GB_STRIDE]
@group(0) @binding(2) var<storage, read> v_gbuffer: array<f32>;      // [H, W, VG_STRIDE]
@group(0) @binding(3) var<storage, read_write> v_pixels: array<f32>; // [H, W, VP_STRIDE]
@group(0) @binding(4) var<storage, read> tile_ranges: array<u32>;    // [T, 2]
@group(0) @binding(5) var<storage, read> sorted_slots: array<u32>;   // [I]
@group(0) @binding(6) var<storage, read> gid_from_slot: array<u32>;  // [I]
@group(0) @binding(7) var<storage, read> splats: array<f32>;         // [N, SPLAT_STRIDE]
@group(0) @binding(8) var<storage, read> channels: array<f32>;       // [N, GEOM_CHANNELS]
@group(0) @binding(9) var<storage, read> features: array<f32>;       // [N, F]
@group(0) @binding(10) var<storage, read> v_pixels_in: array<f32>;   // = v_pixels, read-only view
@group(0) @binding(11) var<storage, read_write> partials: array<f32>; // [I, PARTIAL_STRIDE]
@group(0) @binding(12) var<storage, read> gid_from_rank: array<u32>; // [N]
@group(0) @binding(13) var<storage, read> offsets: array<u32>;       // [N + 1]
@group(0) @binding(14) var<storage, read> partials_in: array<f32>;   // = partials, read-only view
@group(0) @binding(15) var<storage, read_write> v_splats: array<f32>; // [N, V_SPLAT_STRIDE]
@group(0) @binding(16) var<storage, read_write> v_features: array<f32>; // [N, F]

@compute @workgroup_size(128)
fn rasterize_backward_prep(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    let w = params.image_size.x;
    if i >= w * params.image_size.y {
        return;
    }
    let o = GB_STRIDE * i;
    let vo = VG_STRIDE * i;
    let po = VP_STRIDE * i;
    var total = 0.0;
    for (var c = 0u; c < NUM_CH; c++) {
        let g = v_gbuffer[vo + c];
        v_pixels[po + c] = g;
        total += g * gbuffer[o + c];
    }
    // depth = distance / den with den = −normal·ray: fold its gradient into normal and distance.
    let pixel = vec2<u32>(i % w, i / w);
    let ray = pixel_ray(params, pixel);
    let normal = vec3<f32>(gbuffer[o + 3u], gbuffer[o + 4u], gbuffer[o + 5u]);
    let distance = gbuffer[o + 6u];
    let den = -dot(normal, ray);
    let v_depth = v_gbuffer[vo + NUM_CH + 1u];
    if den > DEPTH_DEN_MIN {
        let g_n = v_depth * distance / (den * den) * ray;
        let g_d = v_depth / den;
        v_pixels[po + 3u] += g_n.x;
        v_pixels[po + 4u] += g_n.y;
        v_pixels[po + 5u] += g_n.z;
        v_pixels[po + 6u] += g_d;
        total += dot(g_n, normal) + g_d * distance;
    }
    let v_alpha = v_gbuffer[vo + NUM_CH];
    v_pixels[po + NUM_CH] = v_alpha;
    v_pixels[po + NUM_CH + 1u] = total + v_alpha * gbuffer[o + NUM_CH];
    v_pixels[po + NUM_CH + 2u] = gbuffer[o + NUM_CH + 2u];
}

var<workgroup> range_start: u32;
var<workgroup> range_end: u32;
var<workgroup> tile_replay: atomic<u32>; // the longest replay count of the tile's pixels

// The end of the tile's list the backward visits, once every invocation has put its pixels'
// replay counts into `tile_replay`: splats past all of them reach no pixel, so their partials
// stay zero (the buffer is created zeroed) and the dense, saturated tiles stop early.
fn replay_end(lid: u32) -> u32 {
    workgroupBarrier();
    if lid == 0u {
        range_end = min(range_end, range_start + atomicLoad(&tile_replay));
    }
    return workgroupUniformLoad(&range_end);
}

fn channel(g: u32, c: u32) -> f32 {
    if c < GEOM_CHANNELS {
        return channels[GEOM_CHANNELS * g + c];
    }
    return features[NUM_FEATURES * g + c - GEOM_CHANNELS];
}

// A splat's gradient sums in the partials' layout: mean2d (2), conic (3), opacity, |mean2d| (2),
// then the channels.
alias Partial = array<f32, PARTIAL_STRIDE>;

// The backward of one splat blended into one pixel, in the forward's order (both tile kernels).
// The pixel centre sits at offset d from the splat's mean; the splat has `conic`, `opacity` and channels
// `ch`; the pixel has state (T, G_front) = `state` and upstream `g` (channels), `g_alpha`,
// `g_total`. Adds the splat's gradient to `partial` and returns the pixel's next state, which is
// `state` where alpha < ALPHA_MIN (the forward did not blend it).
fn blend_backward(
    d: vec2<f32>,
    conic: vec3<f32>,
    opacity: f32,
    ch: ptr<function, array<f32, NUM_CH>>,
    g: ptr<function, array<f32, NUM_CH>>,
    g_alpha: f32,
    g_total: f32,
    state: vec2<f32>,
    partial: ptr<function, Partial>,
) -> vec2<f32> {
    let gauss = exp(splat_power(conic, d));
    let raw = opacity * gauss;
    let alpha = min(ALPHA_MAX, raw);
    if alpha < ALPHA_MIN {
        return state;
    }
    let t = state.x;
    var w = g_alpha;
    let contrib = alpha * t;
    for (var c = 0u; c < NUM_CH; c++) {
        w += (*g)[c] * (*ch)[c];
        (*partial)[8u + c] += (*g)[c] * contrib;
    }
    let rest = g_total - state.y - contrib * w;
    let v_alpha = t * w - rest / (1.0 - alpha);
    if raw < ALPHA_MAX {
        let v_power = v_alpha * alpha;
        let g_xy = v_power * vec2<f32>(conic.x * d.x + conic.y * d.y, conic.y * d.x + conic.z * d.y);
        (*partial)[0] += g_xy.x;
        (*partial)[1] += g_xy.y;
        (*partial)[2] += v_power * (-0.5 * d.x * d.x);
        (*partial)[3] += v_power * (-d.x * d.y);
        (*partial)[4] += v_power * (-0.5 * d.y * d.y);
        (*partial)[5] += v_alpha * gauss;
        (*partial)[6] += abs(g_xy.x);
        (*partial)[7] += abs(g_xy.y);
    }
    return vec2<f32>(t * (1.0 - alpha), state.y + contrib * w);
}

@compute @workgroup_size(128)
fn rasterize_backward_gather(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = linear_index(gid, nwg, 128u);
    if k >= params.num_gaussians {
        return;
    }
    let g = gid_from_rank[k];
    var sum: array<f32, PARTIAL_STRIDE>;
    for (var c = 0u; c < PARTIAL_STRIDE; c++) {
        sum[c] = 0.0;
    }
    for (var s = offsets[k]; s < offsets[k + 1u]; s++) {
        for (var c = 0u; c < PARTIAL_STRIDE; c++) {
            sum[c] += partials_in[PARTIAL_STRIDE * s + c];
        }
    }
    for (var c = 0u; c < V_SPLAT_STRIDE; c++) {
        v_splats[V_SPLAT_STRIDE * g + c] = sum[c];
    }
    for (var c = 0u; c < NUM_FEATURES; c++) {
        v_features[NUM_FEATURES * g + c] = sum[V_SPLAT_STRIDE + c];
    }
}
