// rasterize.wgsl — front-to-back alpha blending of the G-buffer, one 16×16 tile per workgroup.
// Constants from the composer: NUM_FEATURES (F), OBSERVE (1: count into `observe`, the only
// global atomics here; 0: leave it untouched). Channels blended: the 7 geometry channels from
// `project` (colour, camera normal, plane distance) followed by the F per-Gaussian features.
//
// G-buffer `gbuffer` [H, W, NUM_CH + 3]: channels (colour incl. background), alpha, unbiased depth
// (or, with `params.surface_t` > 0, the plane depth of the splat whose blend takes T to it: the
// first surface, where that plane meets the ray in front of the camera), and the per-pixel count
// of list entries the backward must replay (as u32 bits).
//
// Cost structure (measured on lavapipe, which runs 8 invocations per SIMD vector, executes both
// sides of every `if` under a mask and turns each workgroup-memory load into a per-lane loop):
// - each invocation blends PIX pixels of one column, so one load of a splat serves PIX pixels;
// - a batch stores each splat's whole record (mean, conic, opacity, channels, features) in
//   workgroup memory, read as vec4s: no global reads in the splat loop;
// - a batch also marks, per chunk of 32 and 8×4-pixel block of the tile, the splats that may
//   reach the block, and an invocation tests its pixels only against those of its block;
// - per chunk of 32 splats, a cheap pass (no exp: the power against a per-splat floor) marks
//   candidates in a bitmask and a second loop visits only those, applying the exact test (a loop's
//   trip count is what every backend can skip; a masked `if` is not).
// The blending decisions and arithmetic are those of the per-pixel loop the backward replays.

const NUM_CH: u32 = GEOM_CHANNELS + NUM_FEATURES;
const GB_STRIDE: u32 = NUM_CH + 3u;
// Pixels per invocation (consecutive rows of a column): 4 keeps the accumulators in registers up
// to F = 8, and 8 invocations cover one of the tile's 8×4-pixel blocks.
const PIX: u32 = 4u;
const THREADS: u32 = TILE_PIXELS / PIX;
// Splat record in vec4s: (mean2d, A, B), (C, opacity, power floor, -), then the channels padded
// to vec4s (power floor: common.wgsl's `power_floor`).
const CH_VEC: u32 = (NUM_CH + 3u) / 4u;
const REC: u32 = 2u + CH_VEC;
// Splats per batch: 128 records of up to 6 vec4s (F = 8) fit WebGPU's 16 KiB of workgroup memory.
const BATCH: u32 = 128u;
const CHUNK: u32 = 32u; // bits of a hit mask

@group(0) @binding(0) var<storage, read> params: RenderParams;
@group(0) @binding(1) var<storage, read> tile_ranges: array<u32>;    // [T, 2]
@group(0) @binding(2) var<storage, read> sorted_slots: array<u32>;   // [I] per tile, depth order
@group(0) @binding(3) var<storage, read> gid_from_slot: array<u32>;  // [I]
@group(0) @binding(4) var<storage, read> splats: array<f32>;         // [N, SPLAT_STRIDE]
@group(0) @binding(5) var<storage, read> channels: array<f32>;       // [N, GEOM_CHANNELS]
@group(0) @binding(6) var<storage, read> features: array<f32>;       // [N, F]
@group(0) @binding(7) var<storage, read_write> gbuffer: array<f32>;  // [H, W, GB_STRIDE]
@group(0) @binding(8) var<storage, read_write> observe: array<atomic<u32>>; // [N]

var<workgroup> batch_rec: array<vec4<f32>, BATCH * REC>;
var<workgroup> batch_gid: array<u32, BATCH>;
// Per chunk and block of the tile, bit i: splat i of the chunk may reach the block (`block_mask`);
// two batches' worth, so one batch's can be cleared while the other's is read.
const NEAR: u32 = 8u * BATCH / CHUNK;
var<workgroup> batch_near: array<atomic<u32>, 2u * NEAR>;
var<workgroup> range_start: u32;
var<workgroup> range_end: u32;
var<workgroup> done_count: atomic<u32>;
var<workgroup> done_snapshot: u32;

// The depth along `ray` (z = 1) of the plane with `normal` and `distance` (blended, or one
// splat's), 0 where the plane is edge-on to the ray.
fn plane_depth(normal: vec3<f32>, distance: f32, ray: vec3<f32>) -> f32 {
    let den = -dot(normal, ray);
    return select(0.0, distance / den, den > DEPTH_DEN_MIN);
}

// Channel c of Gaussian g: geometry, then features, then zero padding.
fn channel(g: u32, c: u32) -> f32 {
    if c < GEOM_CHANNELS {
        return channels[GEOM_CHANNELS * g + c];
    }
    if c < NUM_CH {
        return features[NUM_FEATURES * g + c - GEOM_CHANNELS];
    }
    return 0.0;
}

fn alpha_at(r0: vec4<f32>, r1: vec4<f32>, centre: vec2<f32>) -> vec2<f32> {
    let power = splat_power(vec3<f32>(r0.z, r0.w, r1.x), centre - r0.xy);
    return vec2<f32>(power, min(ALPHA_MAX, r1.y * exp(power)));
}

@compute @workgroup_size(THREADS)
fn rasterize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let tile = wid.x + wid.y * params.tile_count.x;
    let origin = wid.xy * TILE_SIZE;
    let base = origin + vec2<u32>(lid % TILE_SIZE, (lid / TILE_SIZE) * PIX);
    let block = block_of(lid); // the 8×4 block of the invocation's pixels (common.wgsl)
    if lid == 0u {
        range_start = tile_ranges[2u * tile];
        range_end = tile_ranges[2u * tile + 1u];
        atomicStore(&done_count, 0u);
    }
    for (var q = lid; q < 2u * NEAR; q += THREADS) {
        atomicStore(&batch_near[q], 0u);
    }
    let start = workgroupUniformLoad(&range_start);
    let end = workgroupUniformLoad(&range_end);

    // Indexed only by unrolled loops: a dynamic index would move `acc` out of registers (lavapipe:
    // 2x slower at F = 8 when the G-buffer loop below also ran over the colour channels).
    var acc: array<vec4<f32>, PIX * CH_VEC>;
    for (var q = 0u; q < PIX * CH_VEC; q++) {
        acc[q] = vec4<f32>(0.0);
    }
    var t: array<f32, PIX>;
    var done: array<bool, PIX>;
    var last: array<u32, PIX>;
    var surface: array<f32, PIX>;
    var centre: array<vec2<f32>, PIX>;
    var live = 0u; // pixels of this invocation still blending
    for (var k = 0u; k < PIX; k++) {
        let pixel = base + vec2<u32>(0u, k);
        centre[k] = vec2<f32>(pixel) + 0.5;
        t[k] = 1.0;
        done[k] = !(pixel.x < params.image_size.x && pixel.y < params.image_size.y);
        last[k] = end - start;
        live += u32(!done[k]);
    }
    var counted = live == 0u;
    if counted {
        atomicAdd(&done_count, 1u);
    }
    for (var batch = start; batch < end; batch += BATCH) {
        // Stop when every invocation of the tile is done.
        if lid == 0u {
            done_snapshot = atomicLoad(&done_count);
        }
        if workgroupUniformLoad(&done_snapshot) == THREADS {
            break;
        }
        // This batch's masks are in half `near0`; the other half was read by the previous batch
        // (before the barrier below) and is cleared for the next one.
        let near0 = NEAR * (((batch - start) / BATCH) % 2u);
        for (var q = lid; q < NEAR; q += THREADS) {
            atomicStore(&batch_near[NEAR - near0 + q], 0u);
        }
        for (var s = lid; s < BATCH && batch + s < end; s += THREADS) {
            let g = gid_from_slot[sorted_slots[batch + s]];
            let o = SPLAT_STRIDE * g;
            batch_gid[s] = g;
            batch_rec[REC * s] = vec4<f32>(splats[o], splats[o + 1u], splats[o + 2u], splats[o + 3u]);
            let opacity = splats[o + 5u];
            let xy = vec2<f32>(splats[o], splats[o + 1u]);
            let conic = vec3<f32>(splats[o + 2u], splats[o + 3u], splats[o + 4u]);
            batch_rec[REC * s + 1u] = vec4<f32>(conic.z, opacity, power_floor(opacity), 0.0);
            var blocks = block_mask(origin, xy, conic, opacity);
            while blocks != 0u {
                atomicOr(&batch_near[near0 + 8u * (s / CHUNK) + firstTrailingBit(blocks)], 1u << (s % CHUNK));
                blocks &= blocks - 1u;
            }
            for (var q = 0u; q < CH_VEC; q++) {
                let c = 4u * q;
                batch_rec[REC * s + 2u + q] =
                    vec4<f32>(channel(g, c), channel(g, c + 1u), channel(g, c + 2u), channel(g, c + 3u));
            }
        }
        workgroupBarrier();
        let count = min(BATCH, end - batch);
        for (var c0 = 0u; c0 < count && live > 0u; c0 += CHUNK) {
            // Candidates of each pixel, without exp: a superset of the splats it blends, among
            // those that may reach the invocation's block (the same set for the 8 invocations of
            // a block: a loop trip count that SIMD drivers skip).
            var near = atomicLoad(&batch_near[near0 + 8u * (c0 / CHUNK) + block]);
            var bits: array<u32, PIX>;
            for (var k = 0u; k < PIX; k++) {
                bits[k] = 0u;
            }
            while near != 0u {
                let i = firstTrailingBit(near);
                near &= near - 1u;
                let r0 = batch_rec[REC * (c0 + i)];
                let r1 = batch_rec[REC * (c0 + i) + 1u];
                for (var k = 0u; k < PIX; k++) {
                    let power = splat_power(vec3<f32>(r0.z, r0.w, r1.x), centre[k] - r0.xy);
                    let hit = !done[k] && power <= 0.0 && power >= r1.z;
                    bits[k] |= select(0u, 1u << i, hit);
                }
            }
            var pending = 0u;
            for (var k = 0u; k < PIX; k++) {
                pending |= bits[k];
            }
            // Blend the candidates that pass the exact test (the backward's), in depth order.
            while pending != 0u {
                let i = firstTrailingBit(pending);
                pending &= pending - 1u;
                let j = c0 + i;
                let r0 = batch_rec[REC * j];
                let r1 = batch_rec[REC * j + 1u];
                var ch: array<vec4<f32>, CH_VEC>;
                for (var q = 0u; q < CH_VEC; q++) {
                    ch[q] = batch_rec[REC * j + 2u + q];
                }
                for (var k = 0u; k < PIX; k++) {
                    if done[k] || ((bits[k] >> i) & 1u) == 0u {
                        continue;
                    }
                    let pa = alpha_at(r0, r1, centre[k]);
                    if pa.x > 0.0 || pa.y < ALPHA_MIN {
                        continue;
                    }
                    let alpha = pa.y;
                    let next_t = t[k] * (1.0 - alpha);
                    if next_t < T_MIN {
                        done[k] = true;
                        last[k] = batch + j - start;
                        live -= 1u;
                        continue;
                    }
                    let w = alpha * t[k];
                    for (var q = 0u; q < CH_VEC; q++) {
                        acc[k * CH_VEC + q] += w * ch[q];
                    }
                    if OBSERVE != 0u && t[k] > 0.5 {
                        atomicAdd(&observe[batch_gid[j]], 1u);
                    }
                    if t[k] > params.surface_t && next_t <= params.surface_t {
                        let ray = pixel_ray(params, base + vec2<u32>(0u, k));
                        surface[k] = plane_depth(vec3<f32>(ch[0].w, ch[1].xy), ch[1].z, ray);
                    }
                    t[k] = next_t;
                }
            }
        }
        if live == 0u && !counted {
            counted = true;
            atomicAdd(&done_count, 1u);
        }
        workgroupBarrier();
    }
    for (var k = 0u; k < PIX; k++) {
        let pixel = base + vec2<u32>(0u, k);
        if pixel.x >= params.image_size.x || pixel.y >= params.image_size.y {
            continue;
        }
        let a = k * CH_VEC;
        let o = GB_STRIDE * (pixel.y * params.image_size.x + pixel.x);
        let color = acc[a].xyz + t[k] * params.background;
        let nrm = vec3<f32>(acc[a].w, acc[a + 1u].xy);
        let dist = acc[a + 1u].z;
        gbuffer[o] = color.x;
        gbuffer[o + 1u] = color.y;
        gbuffer[o + 2u] = color.z;
        gbuffer[o + 3u] = nrm.x;
        gbuffer[o + 4u] = nrm.y;
        gbuffer[o + 5u] = nrm.z;
        gbuffer[o + 6u] = dist;
        for (var c = GEOM_CHANNELS; c < NUM_CH; c++) {
            gbuffer[o + c] = acc[a + c / 4u][c % 4u];
        }
        gbuffer[o + NUM_CH] = 1.0 - t[k];
        let depth = plane_depth(nrm, dist, pixel_ray(params, pixel));
        gbuffer[o + NUM_CH + 1u] = select(depth, surface[k], params.surface_t > 0.0 && surface[k] > 0.0);
        gbuffer[o + NUM_CH + 2u] = bitcast<f32>(last[k]);
    }
}
