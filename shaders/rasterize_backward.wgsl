// rasterize_backward.wgsl — gradient of the G-buffer w.r.t. every splat, deterministically.
//
// 1. `rasterize_backward_prep` (per pixel) folds the depth gradient into the normal and distance
//    channels and precomputes G_total = Σ_ch g_ch·out_ch + g_alpha·alpha.
// 2. `rasterize_backward` (per tile) replays the forward front to back: thread t owns splat t of a
//    batch and visits the tile's pixels on a diagonal wavefront, SPAN pixels a step (block
//    step − t), so each pixel's state reaches splat t right after splat t−1 has updated it. In a
//    block, a cheap pass (power against `power_floor`, the replay count) marks the pixels the
//    splat may reach and only those run the update, in pixel order: the same sums as visiting
//    every pixel. Blocks cut the barriers from 256 + 31 to 256/SPAN + 31 a batch (on CPU drivers
//    each switches between the invocations' coroutines). The state is two scalars per pixel,
//    transmittance T and G_front = Σ_{j<i} α_j T_j (g·f_j + g_alpha), which is all dL/dα_i needs:
//      dL/dα_i = T_i w_i − (G_total − G_front − α_i T_i w_i)/(1 − α_i),  w_i = g·f_i + g_alpha.
//    Each thread writes ONE partial per (tile, splat) to the intersection's own slot.
// 3. `rasterize_backward_gather` (per Gaussian) sums its slots in order: no float atomics, same bits
//    every run.

const NUM_CH: u32 = GEOM_CHANNELS + NUM_FEATURES;
const GB_STRIDE: u32 = NUM_CH + 3u;
const VG_STRIDE: u32 = NUM_CH + 2u;          // upstream: channels, alpha, depth
const VP_STRIDE: u32 = NUM_CH + 3u;          // folded: channels, alpha, G_total, replay count
const PARTIAL_STRIDE: u32 = V_SPLAT_STRIDE + NUM_FEATURES;
const BATCH: u32 = 32u;
const SPAN: u32 = 32u;                       // pixels per wavefront step (≤ 32: a hit mask; 2 rows)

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

var<workgroup> pix_t: array<f32, TILE_PIXELS>;
var<workgroup> pix_front: array<f32, TILE_PIXELS>;
var<workgroup> pix_last: array<u32, TILE_PIXELS>;
var<workgroup> range_start: u32;
var<workgroup> range_end: u32;

fn channel(g: u32, c: u32) -> f32 {
    if c < GEOM_CHANNELS {
        return channels[GEOM_CHANNELS * g + c];
    }
    return features[NUM_FEATURES * g + c - GEOM_CHANNELS];
}

@compute @workgroup_size(32)
fn rasterize_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let tile = wid.x + wid.y * params.tile_count.x;
    let origin = wid.xy * TILE_SIZE;
    if lid == 0u {
        range_start = tile_ranges[2u * tile];
        range_end = tile_ranges[2u * tile + 1u];
    }
    for (var p = lid; p < TILE_PIXELS; p += BATCH) {
        pix_t[p] = 1.0;
        pix_front[p] = 0.0;
        // The replay count; 0 outside the image, so nothing there is visited.
        let pixel = origin + vec2<u32>(p % TILE_SIZE, p / TILE_SIZE);
        let inside = pixel.x < params.image_size.x && pixel.y < params.image_size.y;
        let vo = VP_STRIDE * (pixel.y * params.image_size.x + pixel.x);
        pix_last[p] = select(0u, bitcast<u32>(v_pixels_in[vo + NUM_CH + 2u]), inside);
    }
    let start = workgroupUniformLoad(&range_start);
    let end = workgroupUniformLoad(&range_end);
    for (var batch = start; batch < end; batch += BATCH) {
        let idx = batch + lid;
        let valid = idx < end;
        let rank = idx - start;
        var slot = 0u;
        var xy = vec2<f32>(0.0);
        var conic = vec4<f32>(0.0);
        var ch: array<f32, NUM_CH>;
        var v_ch: array<f32, NUM_CH>;
        for (var c = 0u; c < NUM_CH; c++) {
            ch[c] = 0.0;
            v_ch[c] = 0.0;
        }
        if valid {
            slot = sorted_slots[idx];
            let g = gid_from_slot[slot];
            let o = SPLAT_STRIDE * g;
            xy = vec2<f32>(splats[o], splats[o + 1u]);
            conic = vec4<f32>(splats[o + 2u], splats[o + 3u], splats[o + 4u], splats[o + 5u]);
            for (var c = 0u; c < NUM_CH; c++) {
                ch[c] = channel(g, c);
            }
        }
        var v_xy = vec2<f32>(0.0);
        var v_abs = vec2<f32>(0.0);
        var v_conic = vec3<f32>(0.0);
        var v_opacity = 0.0;
        let floor_ = power_floor(conic.w);
        for (var step = 0u; step < TILE_PIXELS / SPAN + BATCH - 1u; step++) {
            // Splat lid visits block `step − lid` after splat lid − 1 did (one barrier between):
            // a cheap pass marks the block's pixels it may hit, and only those run the update
            // (on SIMD CPU drivers only a loop's trip count skips work, not a branch).
            let first = (step - lid) * SPAN;
            var hits = 0u;
            if valid && step >= lid && first < TILE_PIXELS {
                for (var k = 0u; k < SPAN; k++) {
                    let p = first + k;
                    let d = vec2<f32>(origin + vec2<u32>(p % TILE_SIZE, p / TILE_SIZE)) + 0.5 - xy;
                    let power = splat_power(conic.xyz, d);
                    hits |= select(0u, 1u << k, rank < pix_last[p] && power <= 0.0 && power >= floor_);
                }
            }
            while hits != 0u {
                let p = first + firstTrailingBit(hits);
                hits &= hits - 1u;
                let pixel = origin + vec2<u32>(p % TILE_SIZE, p / TILE_SIZE);
                let vo = VP_STRIDE * (pixel.y * params.image_size.x + pixel.x);
                let d = vec2<f32>(pixel) + 0.5 - xy;
                let gauss = exp(splat_power(conic.xyz, d));
                let raw = conic.w * gauss;
                let alpha = min(ALPHA_MAX, raw);
                if alpha >= ALPHA_MIN {
                    let t = pix_t[p];
                    let front = pix_front[p];
                    var w = v_pixels_in[vo + NUM_CH];
                    let contrib = alpha * t;
                    for (var c = 0u; c < NUM_CH; c++) {
                        let g = v_pixels_in[vo + c];
                        w += g * ch[c];
                        v_ch[c] += g * contrib;
                    }
                    let rest = v_pixels_in[vo + NUM_CH + 1u] - front - contrib * w;
                    let v_alpha = t * w - rest / (1.0 - alpha);
                    pix_t[p] = t * (1.0 - alpha);
                    pix_front[p] = front + contrib * w;
                    if raw < ALPHA_MAX {
                        v_opacity += v_alpha * gauss;
                        let v_power = v_alpha * alpha;
                        let g_xy = v_power * vec2<f32>(conic.x * d.x + conic.y * d.y, conic.y * d.x + conic.z * d.y);
                        v_xy += g_xy;
                        v_abs += abs(g_xy);
                        v_conic += v_power * vec3<f32>(-0.5 * d.x * d.x, -d.x * d.y, -0.5 * d.y * d.y);
                    }
                }
            }
            workgroupBarrier();
        }
        if valid {
            let o = PARTIAL_STRIDE * slot;
            partials[o] = v_xy.x;
            partials[o + 1u] = v_xy.y;
            partials[o + 2u] = v_conic.x;
            partials[o + 3u] = v_conic.y;
            partials[o + 4u] = v_conic.z;
            partials[o + 5u] = v_opacity;
            partials[o + 6u] = v_abs.x;
            partials[o + 7u] = v_abs.y;
            for (var c = 0u; c < NUM_CH; c++) {
                partials[o + 8u + c] = v_ch[c];
            }
        }
    }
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
