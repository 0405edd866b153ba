// tsdf.wgsl — TSDF integration of a batch of chunks from a group of views (`tsdf_integrate`).
// Spec: crates/gs2m-core/src/mesh/tsdf_reference.rs (`integrate_with`): the same rule with the
// same f32 projection (P = K [R | t], one reciprocal of z), so both pick the same pixels; the
// running mean is kept as sums within a view group (one division per voxel at the end instead of
// one per view), which agrees with the reference's per-view mean to ~1e-6.
// One invocation per voxel; it loops over every view of the group in registers and writes the
// voxel once.

struct TsdfParams {
    origin: vec3<f32>,     // world position of the volume's minimum corner
    voxel_size: f32,
    truncation: f32,
    depth_max: f32,        // depth cut-off (f32::MAX for none)
    chunk_size: u32,       // C: chunk c's voxels live in slots [c·C³, c·C³ + its voxel count)
    num_chunks: u32,
    num_views: u32,
    first_group: u32,      // 1: start unobserved; 0: continue from the buffers (later view groups)
    free_space: u32,       // 1: pixels without depth observe free space up to the cut-off
    inv_truncation: f32,   // 1 / truncation, rounded to f32 on the host (as the reference)
    brick_dims: vec2<u32>, // bricks along x and y (BRICK³ voxels each)
}

const BRICK: u32 = 2u;

// Views per group: the group's cameras live in one uniform block (64 bytes each).
const MAX_VIEWS: u32 = 128u;

// One camera: the rows of P = K [R | t] (u·z, v·z, z), and width, height, first pixel in
// `depth`, has-colour.
struct TsdfView {
    p0: vec4<f32>,
    p1: vec4<f32>,
    p2: vec4<f32>,
    info: vec4<u32>,
}

@group(0) @binding(0) var<uniform> params: TsdfParams;
@group(0) @binding(1) var<uniform> views: array<TsdfView, MAX_VIEWS>;
@group(0) @binding(2) var<storage, read> chunk_info: array<vec4<u32>>;   // [chunks, 2]: offset, dims
@group(0) @binding(3) var<storage, read> depth: array<f32>;             // all views' pixels; 0 = none (masked out too)
@group(0) @binding(4) var<storage, read> colors: array<u32>;            // RGBA8 per pixel, as depth
@group(0) @binding(5) var<storage, read_write> tsdf: array<f32>;
@group(0) @binding(6) var<storage, read_write> weight: array<f32>;
@group(0) @binding(7) var<storage, read_write> color: array<f32>;       // 3 per voxel
@group(0) @binding(8) var<storage, read_write> color_weight: array<f32>;
@group(0) @binding(9) var<storage, read> bricks: array<u32>;          // 1 bit per brick: may hold surface

@compute @workgroup_size(256)
fn tsdf_integrate(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 256u);
    let slot = params.chunk_size * params.chunk_size * params.chunk_size;
    let c = i / slot;
    if c >= params.num_chunks {
        return;
    }
    let l = i - c * slot;
    let off = chunk_info[2u * c].xyz;
    let dims = chunk_info[2u * c + 1u].xyz;
    if l >= dims.x * dims.y * dims.z {
        return;
    }
    let x = l % dims.x;
    let y = (l / dims.x) % dims.y;
    let z = l / (dims.x * dims.y);
    let g = off + vec3<u32>(x, y, z);
    let b = g.x / BRICK + params.brick_dims.x * (g.y / BRICK + params.brick_dims.y * (g.z / BRICK));
    if ((bricks[b / 32u] >> (b % 32u)) & 1u) == 0u {
        // No corner of a crossing cell: unobserved, without looking at any view.
        if params.first_group != 0u {
            tsdf[i] = 1.0;
            weight[i] = 0.0;
            color[3u * i] = 0.0;
            color[3u * i + 1u] = 0.0;
            color[3u * i + 2u] = 0.0;
            color_weight[i] = 0.0;
        }
        return;
    }
    let vs = params.voxel_size;
    let trunc = params.truncation;
    let px = params.origin.x + (f32(off.x + x) + 0.5) * vs;
    let py = params.origin.y + (f32(off.y + y) + 0.5) * vs;
    let pz = params.origin.z + (f32(off.z + z) + 0.5) * vs;

    // The running mean of the reference, kept as sums within a group (one division at the end).
    var w = 0.0;
    var sum_t = 0.0;
    var cw = 0.0;
    var sum_rgb = vec3<f32>(0.0);
    var t = 1.0;
    var rgb = vec3<f32>(0.0);
    if params.first_group == 0u {
        t = tsdf[i];
        w = weight[i];
        rgb = vec3<f32>(color[3u * i], color[3u * i + 1u], color[3u * i + 2u]);
        cw = color_weight[i];
        sum_t = t * w;
        sum_rgb = rgb * cw;
    }
    let w0 = w;
    let cw0 = cw;
    for (var v = 0u; v < params.num_views; v++) {
        let view = views[v];
        let cz = view.p2.x * px + view.p2.y * py + view.p2.z * pz + view.p2.w;
        if !(cz > 0.0) {
            continue;
        }
        let iz = 1.0 / cz;
        let u = (view.p0.x * px + view.p0.y * py + view.p0.z * pz + view.p0.w) * iz;
        let vv = (view.p1.x * px + view.p1.y * py + view.p1.z * pz + view.p1.w) * iz;
        let width = view.info.x;
        let height = view.info.y;
        if !(u >= 0.0 && u < f32(width) && vv >= 0.0 && vv < f32(height)) {
            continue;
        }
        let pix = view.info.z + min(u32(floor(vv)), height - 1u) * width + min(u32(floor(u)), width - 1u);
        let d = depth[pix];
        var obs = 1.0;
        if d > 0.0 && d <= params.depth_max {
            let sdf = d - cz;
            if !(sdf >= -trunc) {
                continue;
            }
            obs = min(sdf * params.inv_truncation, 1.0);
            if view.info.w != 0u {
                sum_rgb += unpack4x8unorm(colors[pix]).xyz;
                cw += 1.0;
            }
        } else if !(params.free_space != 0u && cz <= params.depth_max) {
            continue;
        }
        sum_t += obs;
        w += 1.0;
    }
    if w > w0 {
        t = sum_t / w;
    }
    if cw > cw0 {
        rgb = sum_rgb / cw;
    }
    tsdf[i] = t;
    weight[i] = w;
    color[3u * i] = rgb.x;
    color[3u * i + 1u] = rgb.y;
    color[3u * i + 2u] = rgb.z;
    color_weight[i] = cw;
}
