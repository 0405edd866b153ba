// bin.wgsl — tile binning: depth keys, per-Gaussian tile counts, intersection emission, tile ranges.
// Count and emit walk the same `tile_rect` and keep the tiles `tile_hit` accepts, on the same
// stored values, so they agree by construction.

@group(0) @binding(0) var<storage, read> params: RenderParams;
@group(0) @binding(1) var<storage, read> splats: array<f32>;              // [N, SPLAT_STRIDE]
@group(0) @binding(2) var<storage, read_write> depth_keys: array<u32>;    // [N]
@group(0) @binding(3) var<storage, read_write> depth_values: array<u32>;  // [N] Gaussian ids
@group(0) @binding(4) var<storage, read> gid_from_rank: array<u32>;       // [N] depth order -> Gaussian
@group(0) @binding(5) var<storage, read_write> tile_counts: array<u32>;   // [N] per depth rank
@group(0) @binding(6) var<storage, read> offsets: array<u32>;             // [N + 1] exclusive scan of counts
@group(0) @binding(7) var<storage, read_write> tile_keys: array<u32>;     // [I]
@group(0) @binding(8) var<storage, read_write> isect_slots: array<u32>;   // [I] pre-sort position
@group(0) @binding(9) var<storage, read_write> gid_from_slot: array<u32>; // [I]
@group(0) @binding(10) var<storage, read> sorted_tile_keys: array<u32>;   // [I]
@group(0) @binding(11) var<storage, read_write> tile_ranges: array<u32>;  // [T, 2] start, end

fn rect_of(g: u32) -> vec4<u32> {
    let o = SPLAT_STRIDE * g;
    let radius = splats[o + 7u];
    if radius <= 0.0 {
        return vec4<u32>(0u);
    }
    return tile_rect(vec2<f32>(splats[o], splats[o + 1u]), radius, params.tile_count);
}

// Depth-sort keys: positive f32 depths order like their bit patterns; culled Gaussians sort last.
@compute @workgroup_size(128)
fn bin_keys(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= params.num_gaussians {
        return;
    }
    let o = SPLAT_STRIDE * i;
    depth_keys[i] = select(KEY_INVALID, bitcast<u32>(splats[o + 6u]), splats[o + 7u] > 0.0);
    depth_values[i] = i;
}

@compute @workgroup_size(128)
fn bin_count(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = linear_index(gid, nwg, 128u);
    if k >= params.num_gaussians {
        return;
    }
    let g = gid_from_rank[k];
    let r = rect_of(g);
    let o = SPLAT_STRIDE * g;
    let mean = vec2<f32>(splats[o], splats[o + 1u]);
    let conic = vec3<f32>(splats[o + 2u], splats[o + 3u], splats[o + 4u]);
    var count = 0u;
    for (var ty = r.y; ty < r.w; ty++) {
        for (var tx = r.x; tx < r.z; tx++) {
            count += u32(tile_hit(mean, conic, splats[o + 5u], vec2<u32>(tx, ty)));
        }
    }
    tile_counts[k] = count;
}

// Intersections of rank k occupy offsets[k]..offsets[k+1], in depth order across ranks.
@compute @workgroup_size(128)
fn bin_emit(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = linear_index(gid, nwg, 128u);
    if k >= params.num_gaussians {
        return;
    }
    let g = gid_from_rank[k];
    let r = rect_of(g);
    let o = SPLAT_STRIDE * g;
    let mean = vec2<f32>(splats[o], splats[o + 1u]);
    let conic = vec3<f32>(splats[o + 2u], splats[o + 3u], splats[o + 4u]);
    var slot = offsets[k];
    let end = offsets[k + 1u];
    for (var ty = r.y; ty < r.w; ty++) {
        for (var tx = r.x; tx < r.z; tx++) {
            if slot < end && tile_hit(mean, conic, splats[o + 5u], vec2<u32>(tx, ty)) {
                tile_keys[slot] = ty * params.tile_count.x + tx;
                isect_slots[slot] = slot;
                gid_from_slot[slot] = g;
                slot++;
            }
        }
    }
}

@compute @workgroup_size(128)
fn bin_ranges(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    let n = offsets[params.num_gaussians]; // the total of the exclusive scan
    if i >= n {
        return;
    }
    let t = sorted_tile_keys[i];
    if i == 0u || sorted_tile_keys[i - 1u] != t {
        tile_ranges[2u * t] = i;
    }
    if i + 1u == n || sorted_tile_keys[i + 1u] != t {
        tile_ranges[2u * t + 1u] = i + 1u;
    }
}
