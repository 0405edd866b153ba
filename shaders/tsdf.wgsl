// tsdf.wgsl — TSDF integration of a batch of the plan's bricks from a group of views (`tsdf_integrate`).
// Spec: crates/gs2m-core/src/mesh/tsdf_reference.rs (`integrate_with`): the same rule with the
// same f32 projection (P = K [R | t], one reciprocal of z), so both pick the same pixels; the
// running mean is kept as sums within a view group (one division per voxel at the end instead of
// one per view), which agrees with the reference's per-view mean to ~1e-6.
// One invocation per voxel of a listed brick (BRICK³ consecutive invocations per brick, x
// fastest, as the host's SparseVolume stores them); it loops over every view of the group in
// registers and writes the voxel once. BRICK is a constant composed in by the host.

struct TsdfParams {
    origin: vec3<f32>,     // world position of the volume's minimum corner
    voxel_size: f32,
    dims: vec3<u32>,       // voxels of the volume (bricks on its far faces reach past it)
    truncation: f32,
    brick_dims: vec2<u32>, // bricks along x and y
    first_brick: u32,      // this batch's first entry of `brick_ids`
    num_voxels: u32,       // BRICK³ × bricks of the batch
    depth_max: f32,        // depth cut-off (f32::MAX for none)
    inv_truncation: f32,   // 1 / truncation, rounded to f32 on the host (as the reference)
    num_views: u32,
    flags: u32,            // bit 0: first view group (start unobserved, else continue from the
                           // buffers); bit 1: pixels without depth observe free space up to the cut-off
}

// Views per group: the group's cameras live in one parameter block (64 bytes each).
const MAX_VIEWS: u32 = 128u;

// One camera: the rows of P = K [R | t] (u·z, v·z, z), and width, height, first pixel in
// `depth`, has-colour.
struct TsdfView {
    p0: vec4<f32>,
    p1: vec4<f32>,
    p2: vec4<f32>,
    info: vec4<u32>,
}

// A fused voxel as the host reads it back (mesh::bricks::Voxel).
struct Voxel {
    tsdf: f32,
    weight: f32,
    r: f32,
    g: f32,
    b: f32,
}

@group(0) @binding(0) var<storage, read> params: TsdfParams;
@group(0) @binding(1) var<storage, read> views: array<TsdfView, MAX_VIEWS>;
@group(0) @binding(2) var<storage, read> brick_ids: array<u32>;         // linear index of each marked brick
@group(0) @binding(3) var<storage, read> depth: array<f32>;             // all views' pixels; 0 = none (masked out too)
@group(0) @binding(4) var<storage, read> colors: array<u32>;            // RGBA8 per pixel, as depth
@group(0) @binding(5) var<storage, read_write> voxels: array<Voxel>;
@group(0) @binding(6) var<storage, read_write> color_weight: array<f32>; // stays on the device

@compute @workgroup_size(256)
fn tsdf_integrate(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 256u);
    if i >= params.num_voxels {
        return;
    }
    let cells = BRICK * BRICK * BRICK;
    let brick = brick_ids[params.first_brick + i / cells];
    let l = i % cells;
    let bx = brick % params.brick_dims.x;
    let by = (brick / params.brick_dims.x) % params.brick_dims.y;
    let bz = brick / (params.brick_dims.x * params.brick_dims.y);
    let g = vec3<u32>(bx, by, bz) * BRICK + vec3<u32>(l % BRICK, (l / BRICK) % BRICK, l / (BRICK * BRICK));
    let first = (params.flags & 1u) != 0u;
    if any(g >= params.dims) {
        // Past the volume's far face: never observed.
        if first {
            voxels[i] = Voxel(1.0, 0.0, 0.0, 0.0, 0.0);
            color_weight[i] = 0.0;
        }
        return;
    }
    let free_space = (params.flags & 2u) != 0u;
    let vs = params.voxel_size;
    let trunc = params.truncation;
    let px = params.origin.x + (f32(g.x) + 0.5) * vs;
    let py = params.origin.y + (f32(g.y) + 0.5) * vs;
    let pz = params.origin.z + (f32(g.z) + 0.5) * vs;

    // The running mean of the reference, kept as sums within a group (one division at the end).
    var w = 0.0;
    var sum_t = 0.0;
    var cw = 0.0;
    var sum_rgb = vec3<f32>(0.0);
    var t = 1.0;
    var rgb = vec3<f32>(0.0);
    if !first {
        let old = voxels[i];
        t = old.tsdf;
        w = old.weight;
        rgb = vec3<f32>(old.r, old.g, old.b);
        cw = color_weight[i];
        sum_t = t * w;
        sum_rgb = rgb * cw;
    }
    let w0 = w;
    let cw0 = cw;
    // Branches instead of the reference's `continue`s: the same decisions, ~5% faster on lavapipe.
    for (var v = 0u; v < params.num_views; v++) {
        let view = views[v];
        let cz = view.p2.x * px + view.p2.y * py + view.p2.z * pz + view.p2.w;
        let iz = 1.0 / cz;
        let u = (view.p0.x * px + view.p0.y * py + view.p0.z * pz + view.p0.w) * iz;
        let vv = (view.p1.x * px + view.p1.y * py + view.p1.z * pz + view.p1.w) * iz;
        let width = view.info.x;
        let height = view.info.y;
        if cz > 0.0 && u >= 0.0 && u < f32(width) && vv >= 0.0 && vv < f32(height) {
            let pix = view.info.z + min(u32(floor(vv)), height - 1u) * width + min(u32(floor(u)), width - 1u);
            let d = depth[pix];
            let has_depth = d > 0.0 && d <= params.depth_max;
            let sdf = d - cz;
            // Observed: depth with the voxel at most a truncation behind it, or free space.
            if select(free_space && cz <= params.depth_max, sdf >= -trunc, has_depth) {
                sum_t += select(1.0, min(sdf * params.inv_truncation, 1.0), has_depth);
                w += 1.0;
                if has_depth && view.info.w != 0u {
                    sum_rgb += unpack4x8unorm(colors[pix]).xyz;
                    cw += 1.0;
                }
            }
        }
    }
    if w > w0 {
        t = sum_t / w;
    }
    if cw > cw0 {
        rgb = sum_rgb / cw;
    }
    voxels[i] = Voxel(t, w, rgb.x, rgb.y, rgb.z);
    color_weight[i] = cw;
}
