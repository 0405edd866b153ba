// rasterize_backward_subgroup.wgsl — the backward's tile kernel per pixel, with subgroup sums
// (composed after rasterize_backward.wgsl on devices opened with the `subgroup` feature; the
// composer sets MIN_SUBGROUP, the adapter's smallest subgroup, which sizes the workgroup memory).
//
// Where rasterize_backward_tile.wgsl gives each invocation a splat and walks the tile's pixels
// past it on a diagonal wavefront, here each invocation owns PIX pixels of one column (a subgroup
// of 8 covers an 8×4 block) and replays the forward front to back with the pixels' state in
// registers: the upstream gradients are loaded once per pixel instead of once per hit, and there
// are no wavefront barriers. A splat's partial is the sum over the tile's pixels: over an
// invocation's PIX pixels in row order, across the subgroup (`subgroup_sum`), then over the subgroups
// in index order through workgroup memory. The per-pixel arithmetic is the core kernel's; the
// order of the sums differs, so the partials match it to rounding, and are the same bits run to run
// for one subgroup size. Subgroups are taken to be runs of consecutive `local_invocation_index`
// (what Vulkan, Metal and D3D12 drivers do for a one-dimensional workgroup).

const SG_THREADS: u32 = 64u;
const SG_PIX: u32 = 4u;
const SG_CHUNK: u32 = 16u;                          // splats per pass: bits of a hit mask
const MAX_SUBGROUPS: u32 = SG_THREADS / MIN_SUBGROUP;
// A partial's components padded to a power of two for `subgroup_sum`, and how many of them each
// lane holds after its three halving exchanges.
const SUM_WIDTH: u32 = select(16u, 32u, PARTIAL_STRIDE > 16u);
const SUM_LANE: u32 = SUM_WIDTH / 8u;
const_assert PARTIAL_STRIDE <= 32u;

var<workgroup> chunk_rec: array<vec4<f32>, 2u * SG_CHUNK>;     // (mean2d, A, B), (C, opacity, floor, -)
var<workgroup> chunk_ch: array<f32, SG_CHUNK * NUM_CH>;
var<workgroup> chunk_slot: array<u32, SG_CHUNK>;
var<workgroup> sg_sums: array<f32, MAX_SUBGROUPS * SG_CHUNK * PARTIAL_STRIDE>;
var<workgroup> chunk_near: array<atomic<u32>, 8>;             // per block: bit i, splat i may reach it
var<workgroup> chunk_visitors: array<atomic<u32>, SG_CHUNK>;  // per splat: bit s, subgroup s summed it

// The first component of a partial whose subgroup sums `subgroup_sum` leaves in a lane.
fn sum_first(lane: u32) -> u32 {
    return (lane & 1u) * (SUM_WIDTH / 2u) + ((lane >> 1u) & 1u) * (SUM_WIDTH / 4u) + ((lane >> 2u) & 1u) * SUM_LANE;
}

// The sums over the subgroup of every lane's `partial`, transposed: over lane bits 0–2 each exchange
// sends half of the components still held and adds the partner's half of the same components
// (SUM_WIDTH/2 + /4 + /8 shuffles, where a subgroupAdd per component costs log2(size) each), so
// that every lane holds SUM_LANE components from `sum_first(lane)` summed over the 8 lanes that
// share its higher bits; plain exchanges then add those up over the higher bits. A fixed order for
// one subgroup size.
fn subgroup_sum(partial: ptr<function, Partial>, lane: u32, sg_size: u32) -> array<f32, SUM_LANE> {
    var v: array<f32, SUM_WIDTH>;
    for (var c = 0u; c < SUM_WIDTH; c++) {
        v[c] = select(0.0, (*partial)[min(c, PARTIAL_STRIDE - 1u)], c < PARTIAL_STRIDE);
    }
    var half = SUM_WIDTH / 2u;
    for (var b = 0u; b < 3u; b++) {
        let upper = ((lane >> b) & 1u) != 0u;
        for (var j = 0u; j < half; j++) {
            let keep = select(v[j], v[j + half], upper);
            let give = select(v[j + half], v[j], upper);
            v[j] = keep + subgroupShuffleXor(give, 1u << b);
        }
        half /= 2u;
    }
    var out: array<f32, SUM_LANE>;
    for (var j = 0u; j < SUM_LANE; j++) {
        out[j] = v[j];
    }
    for (var mask = 8u; mask < sg_size; mask *= 2u) {
        for (var j = 0u; j < SUM_LANE; j++) {
            out[j] += subgroupShuffleXor(out[j], mask);
        }
    }
    return out;
}

@compute @workgroup_size(SG_THREADS)
fn rasterize_backward(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
    @builtin(subgroup_size) sg_size: u32,
    @builtin(subgroup_invocation_id) sg_lane: u32,
) {
    let tile = wid.x + wid.y * params.tile_count.x;
    if lid == 0u {
        range_start = tile_ranges[2u * tile];
        range_end = tile_ranges[2u * tile + 1u];
        atomicStore(&tile_replay, 0u);
    }
    workgroupBarrier();
    let sg = lid / sg_size;
    let origin = wid.xy * TILE_SIZE;
    let column = origin.x + lid % TILE_SIZE;
    let row0 = origin.y + (lid / TILE_SIZE) * SG_PIX;
    let block = block_of(lid); // the 8×4 block of the invocation's pixels (common.wgsl)

    // Pixel state. Arrays are indexed by constant-trip loops only, so they stay in registers.
    var centre: array<vec2<f32>, SG_PIX>;
    var last: array<u32, SG_PIX>;
    var t: array<f32, SG_PIX>;
    var front: array<f32, SG_PIX>;
    var g_alpha: array<f32, SG_PIX>;
    var g_total: array<f32, SG_PIX>;
    var g: array<array<f32, NUM_CH>, SG_PIX>;
    var longest = 0u;
    for (var k = 0u; k < SG_PIX; k++) {
        let pixel = vec2<u32>(column, row0 + k);
        let inside = pixel.x < params.image_size.x && pixel.y < params.image_size.y;
        let vo = VP_STRIDE * (min(pixel.y, params.image_size.y - 1u) * params.image_size.x
            + min(pixel.x, params.image_size.x - 1u));
        centre[k] = vec2<f32>(pixel) + 0.5;
        last[k] = select(0u, bitcast<u32>(v_pixels_in[vo + NUM_CH + 2u]), inside);
        longest = max(longest, last[k]);
        t[k] = 1.0;
        front[k] = 0.0;
        g_alpha[k] = v_pixels_in[vo + NUM_CH];
        g_total[k] = v_pixels_in[vo + NUM_CH + 1u];
        for (var c = 0u; c < NUM_CH; c++) {
            g[k][c] = v_pixels_in[vo + c];
        }
    }
    atomicMax(&tile_replay, longest);
    if lid < 8u {
        atomicStore(&chunk_near[lid], 0u);
    }
    let start = workgroupUniformLoad(&range_start);
    let end = replay_end(lid);

    for (var base = start; base < end; base += SG_CHUNK) {
        let count = min(SG_CHUNK, end - base);
        if lid < SG_CHUNK {
            atomicStore(&chunk_visitors[lid], 0u);
        }
        if lid < count {
            let slot = sorted_slots[base + lid];
            let gi = gid_from_slot[slot];
            let o = SPLAT_STRIDE * gi;
            let opacity = splats[o + 5u];
            chunk_slot[lid] = slot;
            chunk_rec[2u * lid] = vec4<f32>(splats[o], splats[o + 1u], splats[o + 2u], splats[o + 3u]);
            chunk_rec[2u * lid + 1u] = vec4<f32>(splats[o + 4u], opacity, power_floor(opacity), 0.0);
            for (var c = 0u; c < NUM_CH; c++) {
                chunk_ch[NUM_CH * lid + c] = channel(gi, c);
            }
            let xy = vec2<f32>(splats[o], splats[o + 1u]);
            let conic = vec3<f32>(splats[o + 2u], splats[o + 3u], splats[o + 4u]);
            var blocks = block_mask(origin, xy, conic, opacity);
            while blocks != 0u {
                atomicOr(&chunk_near[firstTrailingBit(blocks)], 1u << lid);
                blocks &= blocks - 1u;
            }
        }
        workgroupBarrier();
        // The splats that may reach the subgroup's blocks (a loop trip count the subgroup shares,
        // which SIMD drivers skip), then each pixel's candidates (the core kernel's test) and
        // their union over the subgroup.
        var near = subgroupOr(atomicLoad(&chunk_near[block]));
        var bits: array<u32, SG_PIX>;
        for (var k = 0u; k < SG_PIX; k++) {
            bits[k] = 0u;
        }
        while near != 0u {
            let i = firstTrailingBit(near);
            near &= near - 1u;
            let r0 = chunk_rec[2u * i];
            let r1 = chunk_rec[2u * i + 1u];
            for (var k = 0u; k < SG_PIX; k++) {
                let power = splat_power(vec3<f32>(r0.z, r0.w, r1.x), centre[k] - r0.xy);
                let hit = base + i - start < last[k] && power <= 0.0 && power >= r1.z;
                bits[k] |= select(0u, 1u << i, hit);
            }
        }
        var mine = 0u;
        for (var k = 0u; k < SG_PIX; k++) {
            mine |= bits[k];
        }
        var pending = subgroupOr(mine);
        while pending != 0u {
            let i = firstTrailingBit(pending);
            pending &= pending - 1u;
            let r0 = chunk_rec[2u * i];
            let r1 = chunk_rec[2u * i + 1u];
            var ch: array<f32, NUM_CH>;
            for (var c = 0u; c < NUM_CH; c++) {
                ch[c] = chunk_ch[NUM_CH * i + c];
            }
            var partial: Partial;
            for (var k = 0u; k < SG_PIX; k++) {
                if ((bits[k] >> i) & 1u) != 0u {
                    // A copy, not `&g[k]`: naga 30's SPIR-V writer fails on that pointer.
                    var gk = g[k];
                    let state = vec2<f32>(t[k], front[k]);
                    let next = blend_backward(
                        centre[k] - r0.xy, vec3<f32>(r0.z, r0.w, r1.x), r1.y, &ch, &gk, g_alpha[k], g_total[k], state, &partial
                    );
                    t[k] = next.x;
                    front[k] = next.y;
                }
            }
            let sums = subgroup_sum(&partial, sg_lane, sg_size);
            if sg_lane < 8u {
                let first = sum_first(sg_lane);
                for (var j = 0u; j < SUM_LANE; j++) {
                    if first + j < PARTIAL_STRIDE {
                        sg_sums[PARTIAL_STRIDE * (SG_CHUNK * sg + i) + first + j] = sums[j];
                    }
                }
            }
            if sg_lane == 0u {
                atomicOr(&chunk_visitors[i], 1u << sg);
            }
        }
        workgroupBarrier();
        // One partial per (tile, splat): the sums of the subgroups that visited it, in subgroup
        // order. A splat no subgroup visited keeps its zero partial (the buffer is created zeroed).
        if lid < 8u {
            atomicStore(&chunk_near[lid], 0u); // read above, next set after the barrier below
        }
        for (var e = lid; e < count * PARTIAL_STRIDE; e += SG_THREADS) {
            let i = e / PARTIAL_STRIDE;
            var visitors = atomicLoad(&chunk_visitors[i]);
            if visitors == 0u {
                continue;
            }
            var total = 0.0;
            while visitors != 0u {
                let sub = firstTrailingBit(visitors);
                visitors &= visitors - 1u;
                total += sg_sums[PARTIAL_STRIDE * (SG_CHUNK * sub + i) + e % PARTIAL_STRIDE];
            }
            partials[PARTIAL_STRIDE * chunk_slot[i] + e % PARTIAL_STRIDE] = total;
        }
        workgroupBarrier();
    }
}
