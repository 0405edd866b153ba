// rasterize.wgsl — front-to-back alpha blending of the G-buffer, one 16×16 tile per workgroup.
// Constants from the composer: NUM_FEATURES (F), OBSERVE (1: count into `observe`, the only
// global atomics here; 0: leave it untouched). Channels blended: the 7 geometry channels from
// `project` (colour, camera normal, plane distance) followed by the F per-Gaussian features.
//
// G-buffer `gbuffer` [H, W, NUM_CH + 3]: channels (colour incl. background), alpha, unbiased depth,
// and the per-pixel count of list entries the backward must replay (as u32 bits).

const NUM_CH: u32 = GEOM_CHANNELS + NUM_FEATURES;
const GB_STRIDE: u32 = NUM_CH + 3u;
const FEAT_LEN: u32 = max(NUM_FEATURES, 1u);

@group(0) @binding(0) var<uniform> params: RenderParams;
@group(0) @binding(1) var<storage, read> tile_ranges: array<u32>;    // [T, 2]
@group(0) @binding(2) var<storage, read> sorted_slots: array<u32>;   // [I] per tile, depth order
@group(0) @binding(3) var<storage, read> gid_from_slot: array<u32>;  // [I]
@group(0) @binding(4) var<storage, read> splats: array<f32>;         // [N, SPLAT_STRIDE]
@group(0) @binding(5) var<storage, read> channels: array<f32>;       // [N, GEOM_CHANNELS]
@group(0) @binding(6) var<storage, read> features: array<f32>;       // [N, F]
@group(0) @binding(7) var<storage, read_write> gbuffer: array<f32>;  // [H, W, GB_STRIDE]
@group(0) @binding(8) var<storage, read_write> observe: array<atomic<u32>>; // [N]

var<workgroup> batch_gid: array<u32, TILE_PIXELS>;
var<workgroup> batch_xy: array<vec2<f32>, TILE_PIXELS>;
var<workgroup> batch_conic: array<vec4<f32>, TILE_PIXELS>; // A, B, C, opacity
var<workgroup> range_start: u32;
var<workgroup> range_end: u32;
var<workgroup> done_count: atomic<u32>;
var<workgroup> done_snapshot: u32;

@compute @workgroup_size(16, 16)
fn rasterize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let tile = wid.x + wid.y * params.tile_count.x;
    let pixel = wid.xy * TILE_SIZE + vec2<u32>(lid % TILE_SIZE, lid / TILE_SIZE);
    let inside = pixel.x < params.image_size.x && pixel.y < params.image_size.y;
    if lid == 0u {
        range_start = tile_ranges[2u * tile];
        range_end = tile_ranges[2u * tile + 1u];
        atomicStore(&done_count, 0u);
    }
    let start = workgroupUniformLoad(&range_start);
    let end = workgroupUniformLoad(&range_end);
    let centre = vec2<f32>(pixel) + 0.5;

    var col = vec3<f32>(0.0);
    var nrm = vec3<f32>(0.0);
    var dist = 0.0;
    var feat: array<f32, FEAT_LEN>;
    for (var c = 0u; c < NUM_FEATURES; c++) {
        feat[c] = 0.0;
    }
    var t = 1.0;
    var done = !inside;
    var last = end - start;
    if done {
        atomicAdd(&done_count, 1u);
    }
    for (var batch = start; batch < end; batch += TILE_PIXELS) {
        // Stop when every pixel of the tile is done.
        if lid == 0u {
            done_snapshot = atomicLoad(&done_count);
        }
        if workgroupUniformLoad(&done_snapshot) == TILE_PIXELS {
            break;
        }
        let idx = batch + lid;
        if idx < end {
            let g = gid_from_slot[sorted_slots[idx]];
            let o = SPLAT_STRIDE * g;
            batch_gid[lid] = g;
            batch_xy[lid] = vec2<f32>(splats[o], splats[o + 1u]);
            batch_conic[lid] = vec4<f32>(splats[o + 2u], splats[o + 3u], splats[o + 4u], splats[o + 5u]);
        }
        workgroupBarrier();
        let count = min(TILE_PIXELS, end - batch);
        for (var j = 0u; j < count && !done; j++) {
            let cn = batch_conic[j];
            let power = splat_power(cn.xyz, centre - batch_xy[j]);
            if power > 0.0 {
                continue;
            }
            let alpha = min(ALPHA_MAX, cn.w * exp(power));
            if alpha < ALPHA_MIN {
                continue;
            }
            let next_t = t * (1.0 - alpha);
            if next_t < T_MIN {
                done = true;
                last = batch + j - start;
                atomicAdd(&done_count, 1u);
                break;
            }
            let g = batch_gid[j];
            let w = alpha * t;
            let cb = GEOM_CHANNELS * g;
            col += w * vec3<f32>(channels[cb], channels[cb + 1u], channels[cb + 2u]);
            nrm += w * vec3<f32>(channels[cb + 3u], channels[cb + 4u], channels[cb + 5u]);
            dist += w * channels[cb + 6u];
            for (var c = 0u; c < NUM_FEATURES; c++) {
                feat[c] += features[NUM_FEATURES * g + c] * w;
            }
            if OBSERVE != 0u && t > 0.5 {
                atomicAdd(&observe[g], 1u);
            }
            t = next_t;
        }
        workgroupBarrier();
    }
    if !inside {
        return;
    }
    let o = GB_STRIDE * (pixel.y * params.image_size.x + pixel.x);
    let color = col + t * params.background;
    gbuffer[o] = color.x;
    gbuffer[o + 1u] = color.y;
    gbuffer[o + 2u] = color.z;
    gbuffer[o + 3u] = nrm.x;
    gbuffer[o + 4u] = nrm.y;
    gbuffer[o + 5u] = nrm.z;
    gbuffer[o + 6u] = dist;
    for (var c = 0u; c < NUM_FEATURES; c++) {
        gbuffer[o + GEOM_CHANNELS + c] = feat[c];
    }
    let den = -dot(nrm, pixel_ray(params, pixel));
    gbuffer[o + NUM_CH] = 1.0 - t;
    gbuffer[o + NUM_CH + 1u] = select(0.0, dist / den, den > DEPTH_DEN_MIN);
    gbuffer[o + NUM_CH + 2u] = bitcast<f32>(last);
}
