// geometry.wgsl — single-view geometric losses (composed after common.wgsl by gpu/shaders.rs):
// L_plane (method §2.2) and L_dn, the depth–normal consistency (§2.4). Mirrored by loss::geometry
// (Rust) and reference::geometry (f64 oracle).
//
//  plane_partials  per Gaussian: min_k exp(log_scale_k) of the visible ones (radius > 0);
//                  per-workgroup (sum, count)                                   → partials
//  geo_reduce      one workgroup: the partials in one fixed order → terms[0] = sum / denominator
//                  (the count, or the fixed denominator), stats = (sum, count)
//  plane_grad      per Gaussian: ADDS weight/count · exp(s_k) at the smallest axis k (ties: first)
//  dn_image_grad   per pixel: g = max over x, y of mean_c |I(+1) − I(−1)| on interior pixels;
//                  per-workgroup (min, max)                                     → partials
//  dn_image_range  one workgroup: min and max over the partials                 → stats
//  dn_forward      per pixel: w·Σ_c |α·Rᵀn_d − Rᵀn| (world space), ADDS its gradient w.r.t. the
//                  normal and alpha, stores dL/da, dL/db of the two difference vectors
//  dn_depth_grad   per pixel: ADDS dL/ddepth gathered from the four neighbours' dL/da, dL/db
// n_d = normalize(a × b), a = X(x+1) − X(x−1), b = X(y−1) − X(y+1), X = depth · ray at the pixel
// centre (+0.5; the reference code's integer-pixel rays sit half a pixel off the rasterizer).
// Rotations preserve cross products, so the world-space n_d is Rᵀ times the camera-space one.
// w = clamp(1 − (g − min)/(max − min), 0, 1)² with g = 1 on the border (w = 0 there), detached.
// Every sum has a fixed order: results are bit-identical run to run.

const GEO_WG: u32 = REDUCE_WG;
const NORMALIZE_EPS: f32 = 1e-12; // F.normalize's floor under the length
const BIG: f32 = 3.0e38;

// Mirrored by loss::geometry::GeoParams.
struct GeoParams {
    cam: PixelCamera,
    count: u32,                 // Gaussians (plane) or pixels (depth–normal)
    num_partials: u32,          // ceil(count / GEO_WG)
    gb: MapView,
    img: MapView,
    vg: MapView,
    num_features: u32,
    fixed_denominator: u32,     // 1: terms[0] = sum / denominator; 0: sum / count
    weight: f32,
    denominator: f32,
}

@group(0) @binding(0) var<storage, read> gp: GeoParams;
@group(0) @binding(1) var<storage, read> log_scales: array<f32>;            // [N, 3]
@group(0) @binding(2) var<storage, read> plane_splats: array<f32>;          // [N, 8]
@group(0) @binding(3) var<storage, read_write> grad_log_scales: array<f32>; // [N, 3]
@group(0) @binding(4) var<storage, read_write> partials_out: array<vec2<f32>>;
@group(0) @binding(5) var<storage, read> partials_in: array<vec2<f32>>;
@group(0) @binding(6) var<storage, read_write> geo_terms: array<f32>;
@group(0) @binding(7) var<storage, read_write> geo_stats: array<f32>;
@group(0) @binding(8) var<storage, read> stats_in: array<f32>;
@group(0) @binding(9) var<storage, read> dn_gbuffer: array<f32>;            // [H, W, gb_stride]
@group(0) @binding(10) var<storage, read> dn_image: array<f32>;             // [H, W, img_stride]
@group(0) @binding(11) var<storage, read_write> dn_vgrad: array<f32>;       // [H, W, vg_stride]
@group(0) @binding(12) var<storage, read_write> dn_gmap: array<f32>;        // [H, W]
@group(0) @binding(13) var<storage, read> dn_gmap_in: array<f32>;
@group(0) @binding(14) var<storage, read_write> dn_diff: array<f32>;        // [H, W, 6]
@group(0) @binding(15) var<storage, read> dn_diff_in: array<f32>;

// Index of the smallest log-scale of Gaussian i (first on ties, as project.wgsl's axis).
fn plane_axis(i: u32) -> u32 {
    let s = vec3<f32>(log_scales[3u * i], log_scales[3u * i + 1u], log_scales[3u * i + 2u]);
    return select(select(2u, 1u, s.y <= s.z), 0u, s.x <= s.y && s.x <= s.z);
}

@compute @workgroup_size(256)
fn plane_partials(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
                  @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= gp.num_partials { return; }
    let i = linear_index(gid, nwg, GEO_WG);
    var v = vec2<f32>(0.0);
    if i < gp.count && plane_splats[8u * i + 7u] > 0.0 {
        v = vec2<f32>(exp(log_scales[3u * i + plane_axis(i)]), 1.0);
    }
    let total = workgroup_sum2(lid, v);
    if lid == 0u { partials_out[group] = total; }
}

@compute @workgroup_size(256)
fn geo_reduce(@builtin(local_invocation_index) lid: u32) {
    var s = vec2<f32>(0.0);
    for (var i = lid; i < gp.num_partials; i += GEO_WG) {
        s += partials_in[i];
    }
    let total = workgroup_sum2(lid, s);
    if lid == 0u {
        let den = select(total.y, gp.denominator, gp.fixed_denominator != 0u);
        geo_terms[0] = select(0.0, total.x / den, den > 0.0);
        geo_stats[0] = total.x;
        geo_stats[1] = total.y;
    }
}

@compute @workgroup_size(256)
fn plane_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, GEO_WG);
    let count = stats_in[1];
    if i >= gp.count || !(plane_splats[8u * i + 7u] > 0.0) || !(count > 0.0) { return; }
    let k = 3u * i + plane_axis(i);
    grad_log_scales[k] += gp.weight / count * exp(log_scales[k]);
}

fn gt_rgb(x: u32, y: u32) -> vec3<f32> {
    let b = (y * gp.cam.width + x) * gp.img.stride + gp.img.offset;
    return vec3<f32>(dn_image[b], dn_image[b + 1u], dn_image[b + 2u]);
}

fn interior(x: u32, y: u32) -> bool {
    return x >= 1u && y >= 1u && x + 1u < gp.cam.width && y + 1u < gp.cam.height;
}

@compute @workgroup_size(256)
fn dn_image_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
                 @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= gp.num_partials { return; }
    let p = linear_index(gid, nwg, GEO_WG);
    var mm = vec2<f32>(BIG, -BIG);
    if p < gp.count {
        let x = p % gp.cam.width;
        let y = p / gp.cam.width;
        var g = 1.0; // the border: weight 0
        if interior(x, y) {
            let dx = abs(gt_rgb(x + 1u, y) - gt_rgb(x - 1u, y));
            let dy = abs(gt_rgb(x, y - 1u) - gt_rgb(x, y + 1u));
            g = max((dx.x + dx.y + dx.z) / 3.0, (dy.x + dy.y + dy.z) / 3.0);
            mm = vec2<f32>(g, g);
        }
        dn_gmap[p] = g;
    }
    let r = workgroup_minmax(lid, mm);
    if lid == 0u { partials_out[group] = r; }
}

@compute @workgroup_size(256)
fn dn_image_range(@builtin(local_invocation_index) lid: u32) {
    var mm = vec2<f32>(BIG, -BIG);
    for (var i = lid; i < gp.num_partials; i += GEO_WG) {
        let v = partials_in[i];
        mm = vec2<f32>(min(mm.x, v.x), max(mm.y, v.y));
    }
    let r = workgroup_minmax(lid, mm);
    if lid == 0u {
        geo_stats[0] = r.x;
        geo_stats[1] = r.y;
    }
}

fn rot_mul(v: vec3<f32>) -> vec3<f32> {  // R v
    return vec3<f32>(dot(gp.cam.rot[0].xyz, v), dot(gp.cam.rot[1].xyz, v), dot(gp.cam.rot[2].xyz, v));
}

fn rot_t_mul(v: vec3<f32>) -> vec3<f32> { // Rᵀ v
    return gp.cam.rot[0].xyz * v.x + gp.cam.rot[1].xyz * v.y + gp.cam.rot[2].xyz * v.z;
}

fn ray_at(x: u32, y: u32) -> vec3<f32> {
    return vec3<f32>((vec2<f32>(f32(x), f32(y)) + 0.5 - gp.cam.principal) / gp.cam.focal, 1.0);
}

fn gb_base(x: u32, y: u32) -> u32 {
    return (y * gp.cam.width + x) * gp.gb.stride + gp.gb.offset;
}

// Camera-space back-projected point of a pixel.
fn point_at(x: u32, y: u32) -> vec3<f32> {
    return dn_gbuffer[gb_base(x, y) + 8u + gp.num_features] * ray_at(x, y);
}

@compute @workgroup_size(256)
fn dn_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
              @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= gp.num_partials { return; }
    let p = linear_index(gid, nwg, GEO_WG);
    var sums = vec2<f32>(0.0);
    if p < gp.count {
        let x = p % gp.cam.width;
        let y = p / gp.cam.width;
        var ga = vec3<f32>(0.0);
        var gb = vec3<f32>(0.0);
        let range = stats_in[1] - stats_in[0];
        let gn = select(0.0, (dn_gmap_in[p] - stats_in[0]) / range, range > 0.0);
        let w = clamp(1.0 - gn, 0.0, 1.0) * clamp(1.0 - gn, 0.0, 1.0);
        if interior(x, y) && w > 0.0 {
            let a = point_at(x + 1u, y) - point_at(x - 1u, y);
            let b = point_at(x, y - 1u) - point_at(x, y + 1u);
            let c = cross(a, b);
            let len = max(length(c), NORMALIZE_EPS);
            let nd = c / len;
            let o = gb_base(x, y);
            let alpha = dn_gbuffer[o + 7u + gp.num_features];
            let nw = rot_t_mul(vec3<f32>(dn_gbuffer[o + 3u], dn_gbuffer[o + 4u], dn_gbuffer[o + 5u]));
            let ndw = rot_t_mul(nd);
            let diff = alpha * ndw - nw;
            let l1 = abs(diff);
            sums.x = w * (l1.x + l1.y + l1.z);
            // Backward (scale = weight / (H·W)).
            let g_dep = gp.weight / gp.denominator * w * sign(diff);
            let g_n = rot_mul(-g_dep);
            let vo = p * gp.vg.stride + gp.vg.offset;
            dn_vgrad[vo + 3u] += g_n.x;
            dn_vgrad[vo + 4u] += g_n.y;
            dn_vgrad[vo + 5u] += g_n.z;
            dn_vgrad[vo + 7u + gp.num_features] += dot(ndw, g_dep);
            let g_nd = rot_mul(alpha * g_dep);
            // normalize: exact below the floor too (c / eps is linear).
            let g_c = select(g_nd, g_nd - nd * dot(nd, g_nd), length(c) > NORMALIZE_EPS) / len;
            ga = cross(b, g_c);
            gb = cross(g_c, a);
        }
        let d = 6u * p;
        dn_diff[d] = ga.x;
        dn_diff[d + 1u] = ga.y;
        dn_diff[d + 2u] = ga.z;
        dn_diff[d + 3u] = gb.x;
        dn_diff[d + 4u] = gb.y;
        dn_diff[d + 5u] = gb.z;
    }
    let total = workgroup_sum2(lid, sums);
    if lid == 0u { partials_out[group] = total; }
}

fn diff_a(x: u32, y: u32) -> vec3<f32> {
    let d = 6u * (y * gp.cam.width + x);
    return vec3<f32>(dn_diff_in[d], dn_diff_in[d + 1u], dn_diff_in[d + 2u]);
}

fn diff_b(x: u32, y: u32) -> vec3<f32> {
    let d = 6u * (y * gp.cam.width + x) + 3u;
    return vec3<f32>(dn_diff_in[d], dn_diff_in[d + 1u], dn_diff_in[d + 2u]);
}

@compute @workgroup_size(256)
fn dn_depth_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, GEO_WG);
    if p >= gp.count { return; }
    let x = p % gp.cam.width;
    let y = p / gp.cam.width;
    // X(x, y) is X(x'+1) of the pixel to its left, X(x'−1) of the one to its right, X(y'−1) of the
    // one below and X(y'+1) of the one above (border pixels stored zeros).
    var g = vec3<f32>(0.0);
    if x >= 1u { g += diff_a(x - 1u, y); }
    if x + 1u < gp.cam.width { g -= diff_a(x + 1u, y); }
    if y + 1u < gp.cam.height { g += diff_b(x, y + 1u); }
    if y >= 1u { g -= diff_b(x, y - 1u); }
    dn_vgrad[p * gp.vg.stride + gp.vg.offset + 8u + gp.num_features] += dot(ray_at(x, y), g);
}
