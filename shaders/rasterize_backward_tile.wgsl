// rasterize_backward_tile.wgsl — the backward's tile kernel in core WGSL (composed after
// rasterize_backward.wgsl). Thread t owns splat t of a batch and visits the tile's pixels on a
// diagonal wavefront, SPAN pixels a step (block step − t), so each pixel's state reaches splat t
// right after splat t−1 has updated it. In a block, a cheap pass (power against `power_floor`, the
// replay count) marks the pixels the splat may reach and only those run the update, in pixel
// order: the same sums as visiting every pixel. Blocks cut the barriers from 256 + 31 to
// 256/SPAN + 31 a batch (on CPU drivers each switches between the invocations' coroutines).

const BATCH: u32 = 32u;
const SPAN: u32 = 32u;                       // pixels per wavefront step (≤ 32: a hit mask; 2 rows)

var<workgroup> pix_t: array<f32, TILE_PIXELS>;
var<workgroup> pix_front: array<f32, TILE_PIXELS>;
var<workgroup> pix_last: array<u32, TILE_PIXELS>;

@compute @workgroup_size(32)
fn rasterize_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let tile = wid.x + wid.y * params.tile_count.x;
    let origin = wid.xy * TILE_SIZE;
    if lid == 0u {
        range_start = tile_ranges[2u * tile];
        range_end = tile_ranges[2u * tile + 1u];
        atomicStore(&tile_replay, 0u);
    }
    workgroupBarrier();
    var longest = 0u;
    for (var p = lid; p < TILE_PIXELS; p += BATCH) {
        pix_t[p] = 1.0;
        pix_front[p] = 0.0;
        // The replay count; 0 outside the image, so nothing there is visited.
        let pixel = origin + vec2<u32>(p % TILE_SIZE, p / TILE_SIZE);
        let inside = pixel.x < params.image_size.x && pixel.y < params.image_size.y;
        let vo = VP_STRIDE * (pixel.y * params.image_size.x + pixel.x);
        pix_last[p] = select(0u, bitcast<u32>(v_pixels_in[vo + NUM_CH + 2u]), inside);
        longest = max(longest, pix_last[p]);
    }
    atomicMax(&tile_replay, longest);
    let end = replay_end(lid);
    let start = workgroupUniformLoad(&range_start);
    for (var batch = start; batch < end; batch += BATCH) {
        let idx = batch + lid;
        let valid = idx < end;
        let rank = idx - start;
        var slot = 0u;
        var xy = vec2<f32>(0.0);
        var conic = vec4<f32>(0.0);
        var ch: array<f32, NUM_CH>;
        var partial: Partial;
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
                var g: array<f32, NUM_CH>;
                for (var c = 0u; c < NUM_CH; c++) {
                    g[c] = v_pixels_in[vo + c];
                }
                let state = vec2<f32>(pix_t[p], pix_front[p]);
                let next = blend_backward(
                    d, conic.xyz, conic.w, &ch, &g, v_pixels_in[vo + NUM_CH], v_pixels_in[vo + NUM_CH + 1u], state, &partial
                );
                pix_t[p] = next.x;
                pix_front[p] = next.y;
            }
            workgroupBarrier();
        }
        if valid {
            for (var c = 0u; c < PARTIAL_STRIDE; c++) {
                partials[PARTIAL_STRIDE * slot + c] = partial[c];
            }
        }
    }
}
