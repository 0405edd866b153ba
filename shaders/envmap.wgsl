// envmap.wgsl — the environment cubemap's mip chain, GGX prefilter, irradiance map, their exact
// transposes, the texel clamp and the equirectangular export (composed after common.wgsl and
// cube.wgsl by gpu/shaders.rs). Mirrored by shading::envmap (Rust) and reference::shading (f64).
//
// Buffers: `pooled` [levels] the 2×2 average-pooled chain (level 0 = a copy of the base),
// `maps` [levels + irradiance] the prefiltered specular levels followed by the 16² irradiance map,
// `wsum` [texels of the levels] Σw of each prefiltered texel, `omega` [Σ R_k²] texel solid angles
// (the same on every face). One invocation per output texel; every sum has a fixed order (a loop
// over faces, rows, columns), so results are bit-identical run to run, and every backward is a
// gather (no atomics).
//
// Prefilter of level k (N = V = R): out(R) = Σ_L w(L, R)·in(L) / Σ_L w(L, R) over the texels L
// of its source level (lv[k].w: itself, or a coarser pooled level for a wide lobe) with
// L·R ≥ cos θ_cut, w = max(L·R, 0)·D_GGX(α², R·H)·Ω(L)/4, H = normalize(L + R). The cut is
// symmetric in (L, R), so the transpose gathers over the same cap, one invocation per source
// texel: in'(L) += Ω(L)/4 · Σ_R max(L·R, 0)·D(R·H)·out'(R)/W(R).
// Irradiance (from the coarsest pooled level): E(N) = Σ_L in(L)·clamp(N·L, 0, 0.999)·Ω(L)/π.

const PREFILTER_WG: u32 = 64u;
const ENV_WG: u32 = 256u;
// Directions of a face lie within acos(1/√3) of its axis.
const FACE_HALF_ANGLE: f32 = 0.9553166;
// Samples of the cap's bounding polygon; the host widens the cap radius by 1/cos(π/16) in tan.
const CAP_SAMPLES: u32 = 16u;
// Bounding radii past atan(3) ≈ 72° use whole faces.
const BOUND_TAN_MAX: f32 = 3.0;
const DIFFUSE_COS_MAX: f32 = 0.999;

@group(0) @binding(0) var<storage, read> ep: EnvParams;
@group(0) @binding(1) var<storage, read_write> pooled: array<f32>;
@group(0) @binding(2) var<storage, read> pooled_in: array<f32>;
@group(0) @binding(3) var<storage, read> omega: array<f32>;
@group(0) @binding(4) var<storage, read_write> maps: array<f32>;
@group(0) @binding(5) var<storage, read_write> wsum: array<f32>;
@group(0) @binding(6) var<storage, read> grad_maps: array<f32>;
@group(0) @binding(7) var<storage, read> wsum_in: array<f32>;
@group(0) @binding(8) var<storage, read_write> grad_pooled: array<f32>;
@group(0) @binding(9) var<storage, read_write> grad_base: array<f32>;
@group(0) @binding(10) var<storage, read_write> base: array<f32>;
@group(0) @binding(11) var<storage, read> base_in: array<f32>;
@group(0) @binding(12) var<storage, read_write> image: array<f32>;

fn rd3(t: u32) -> vec3<f32> { return vec3<f32>(pooled_in[3u * t], pooled_in[3u * t + 1u], pooled_in[3u * t + 2u]); }
fn gm3(t: u32) -> vec3<f32> { return vec3<f32>(grad_maps[3u * t], grad_maps[3u * t + 1u], grad_maps[3u * t + 2u]); }

// Texel rectangle [x0, y0, x1, y1] (inclusive; x1 < x0: none) of face f that holds every texel L
// with L·dir ≥ cos θ_cut: the bounding box of a geodesic 16-gon around the cap (its vertices at
// radius atan(tan_b) ≥ the cap's, so the polygon holds the cap, and the gnomonic projection maps
// it to a convex polygon), plus up to one texel of rounding margin.
fn cap_bounds(f: u32, dir: vec3<f32>, cos_cut: f32, tan_b: f32, res: u32) -> vec4<i32> {
    let axis = face_axis(f);
    let full = vec4<i32>(0, 0, i32(res) - 1, i32(res) - 1);
    let none = vec4<i32>(0, 0, -1, -1);
    let theta = acos(clamp(cos_cut, -1.0, 1.0));
    if acos(clamp(dot(dir, axis), -1.0, 1.0)) - theta > FACE_HALF_ANGLE + 1e-3 {
        return none;
    }
    if tan_b > BOUND_TAN_MAX {
        return full;
    }
    let helper = select(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), abs(dir.x) > 0.9);
    let e1 = normalize(cross(dir, helper));
    let e2 = cross(dir, e1);
    let cb = inverseSqrt(1.0 + tan_b * tan_b);
    let sb = tan_b * cb;
    let eu = face_eu(f);
    let ev = face_ev(f);
    var lo = vec2<f32>(1e30);
    var hi = vec2<f32>(-1e30);
    for (var j = 0u; j < CAP_SAMPLES; j++) {
        let phi = 2.0 * PI * f32(j) / f32(CAP_SAMPLES);
        let p = cb * dir + sb * (cos(phi) * e1 + sin(phi) * e2);
        let pa = dot(p, axis);
        if pa <= 1e-3 {
            return full;
        }
        let uv = vec2<f32>(dot(p, eu), dot(p, ev)) / pa;
        lo = min(lo, uv);
        hi = max(hi, uv);
    }
    let n = f32(res);
    let a = clamp(floor(((lo + 1.0) * n - 1.0) * 0.5), vec2<f32>(-1.0), vec2<f32>(n));
    let b = clamp(ceil(((hi + 1.0) * n - 1.0) * 0.5), vec2<f32>(-1.0), vec2<f32>(n));
    let r0 = max(vec2<i32>(a), vec2<i32>(0));
    let r1 = min(vec2<i32>(b), vec2<i32>(i32(res) - 1));
    return vec4<i32>(r0, r1);
}

@compute @workgroup_size(256)
fn env_pool(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = linear_index(gid, nwg, ENV_WG);
    let k = ep.level;
    let res = ep.lv[k].x;
    if t >= 6u * res * res { return; }
    let f = t / (res * res);
    let y = (t / res) % res;
    let x = t % res;
    let fine = ep.lv[k - 1u];
    let r2 = fine.x;
    let s = fine.y + f * r2 * r2 + 2u * y * r2 + 2u * x;
    let o = ep.lv[k].y + t;
    for (var c = 0u; c < 3u; c++) {
        let v = (pooled[3u * s + c] + pooled[3u * (s + 1u) + c]) + (pooled[3u * (s + r2) + c] + pooled[3u * (s + r2 + 1u) + c]);
        pooled[3u * o + c] = 0.25 * v;
    }
}

@compute @workgroup_size(64)
fn env_prefilter(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = linear_index(gid, nwg, PREFILTER_WG);
    let k = ep.level;
    let lv = ep.lv[k];
    let res = lv.x;
    if t >= 6u * res * res { return; }
    let lobe = ep.lobe[k];
    let src = ep.lv[lv.w];
    let sres = src.x;
    let r = texel_dir(t / (res * res), t % res, (t / res) % res, res);
    var col = vec3<f32>(0.0);
    var ws = 0.0;
    for (var f = 0u; f < 6u; f++) {
        let b = cap_bounds(f, r, lobe.x, lobe.z, sres);
        for (var y = b.y; y <= b.w; y++) {
            for (var x = b.x; x <= b.z; x++) {
                let l = texel_dir(f, u32(x), u32(y), sres);
                let lr = dot(l, r);
                if lr < lobe.x { continue; }
                let h = normalize(l + r);
                let w = max(lr, 0.0) * ndf_ggx(lobe.y, dot(r, h)) * omega[src.z + u32(y) * sres + u32(x)] * 0.25;
                col += w * rd3(src.y + f * sres * sres + u32(y) * sres + u32(x));
                ws += w;
            }
        }
    }
    let o = lv.y + t;
    let v = col / ws;
    maps[3u * o] = v.x;
    maps[3u * o + 1u] = v.y;
    maps[3u * o + 2u] = v.z;
    wsum[o] = ws;
}

@compute @workgroup_size(64)
fn env_prefilter_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = linear_index(gid, nwg, PREFILTER_WG);
    let k = ep.level;
    let lv = ep.lv[k];
    let res = lv.x;
    let src = ep.lv[lv.w];
    let sres = src.x;
    if t >= 6u * sres * sres { return; }
    let lobe = ep.lobe[k];
    let fl = t / (sres * sres);
    let xl = t % sres;
    let yl = (t / sres) % sres;
    let l = texel_dir(fl, xl, yl, sres);
    var acc = vec3<f32>(0.0);
    for (var f = 0u; f < 6u; f++) {
        let b = cap_bounds(f, l, lobe.x, lobe.z, res);
        for (var y = b.y; y <= b.w; y++) {
            for (var x = b.x; x <= b.z; x++) {
                let r = texel_dir(f, u32(x), u32(y), res);
                let lr = dot(l, r);
                if lr < lobe.x { continue; }
                let h = normalize(l + r);
                let o = lv.y + f * res * res + u32(y) * res + u32(x);
                acc += (max(lr, 0.0) * ndf_ggx(lobe.y, dot(r, h)) / wsum_in[o]) * gm3(o);
            }
        }
    }
    let g = acc * (omega[src.z + yl * sres + xl] * 0.25);
    let o = src.y + t;
    grad_pooled[3u * o] += g.x;
    grad_pooled[3u * o + 1u] += g.y;
    grad_pooled[3u * o + 2u] += g.z;
}

@compute @workgroup_size(64)
fn env_diffuse(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = linear_index(gid, nwg, PREFILTER_WG);
    let lv = ep.lv[ep.num_levels - 1u];
    let res = lv.x;
    if t >= 6u * res * res { return; }
    let n = texel_dir(t / (res * res), t % res, (t / res) % res, res);
    var col = vec3<f32>(0.0);
    // Nested loops in the order of s = (f·res + y)·res + x: no integer division per sample.
    var s = 0u;
    for (var f = 0u; f < 6u; f++) {
        for (var y = 0u; y < res; y++) {
            for (var x = 0u; x < res; x++) {
                let l = texel_dir(f, x, y, res);
                let w = clamp(dot(n, l), 0.0, DIFFUSE_COS_MAX) * omega[lv.z + y * res + x] / PI;
                col += w * rd3(lv.y + s);
                s++;
            }
        }
    }
    let o = ep.diffuse_offset + t;
    maps[3u * o] = col.x;
    maps[3u * o + 1u] = col.y;
    maps[3u * o + 2u] = col.z;
}

// ADDS the transpose of the irradiance map into the coarsest level of grad_pooled.
@compute @workgroup_size(64)
fn env_diffuse_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = linear_index(gid, nwg, PREFILTER_WG);
    let lv = ep.lv[ep.num_levels - 1u];
    let res = lv.x;
    if t >= 6u * res * res { return; }
    let l = texel_dir(t / (res * res), t % res, (t / res) % res, res);
    var acc = vec3<f32>(0.0);
    var s = 0u;
    for (var f = 0u; f < 6u; f++) {
        for (var y = 0u; y < res; y++) {
            for (var x = 0u; x < res; x++) {
                let n = texel_dir(f, x, y, res);
                acc += clamp(dot(n, l), 0.0, DIFFUSE_COS_MAX) * gm3(ep.diffuse_offset + s);
                s++;
            }
        }
    }
    let g = acc * (omega[lv.z + t % (res * res)] / PI);
    let o = lv.y + t;
    grad_pooled[3u * o] += g.x;
    grad_pooled[3u * o + 1u] += g.y;
    grad_pooled[3u * o + 2u] += g.z;
}

// The exact adjoint of the 2×2 average pool: every texel of level k − 1 ADDS a quarter of its
// parent's gradient in level k.
@compute @workgroup_size(256)
fn env_pool_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = linear_index(gid, nwg, ENV_WG);
    let k = ep.level;
    let fine = ep.lv[k - 1u];
    let r2 = fine.x;
    if t >= 6u * r2 * r2 { return; }
    let res = ep.lv[k].x;
    let f = t / (r2 * r2);
    let y = (t / r2) % r2;
    let x = t % r2;
    let p = ep.lv[k].y + f * res * res + (y / 2u) * res + x / 2u;
    let o = fine.y + t;
    for (var c = 0u; c < 3u; c++) {
        grad_pooled[3u * o + c] += 0.25 * grad_pooled[3u * p + c];
    }
}

// grad_base += level 0 of grad_pooled.
@compute @workgroup_size(256)
fn env_add_base(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, ENV_WG);
    let r = ep.base_res;
    if i >= 18u * r * r { return; }
    grad_base[i] += grad_pooled[i];
}

// Texels are radiances: clamp at 0 after each optimiser step (method §4.4).
@compute @workgroup_size(256)
fn env_clamp(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, ENV_WG);
    let r = ep.base_res;
    if i >= 18u * r * r { return; }
    base[i] = max(base[i], 0.0);
}

// Equirectangular image [H, W, 3] of the base level (bilinear within faces): pixel (x, y) looks
// along θ = π(y + 0.5)/H from +Y, φ = 2π(x + 0.5)/W − π: d = (sin θ sin φ, cos θ, −sin θ cos φ).
@compute @workgroup_size(256)
fn env_equirect(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, ENV_WG);
    if i >= ep.width * ep.height { return; }
    let theta = PI * (f32(i / ep.width) + 0.5) / f32(ep.height);
    let phi = 2.0 * PI * (f32(i % ep.width) + 0.5) / f32(ep.width) - PI;
    let d = vec3<f32>(sin(theta) * sin(phi), cos(theta), -sin(theta) * cos(phi));
    let fp = footprint(d, ep.base_res);
    var col = vec3<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let t = fp.idx[j];
        col += fp.w[j] * vec3<f32>(base_in[3u * t], base_in[3u * t + 1u], base_in[3u * t + 2u]);
    }
    image[3u * i] = col.x;
    image[3u * i + 1u] = col.y;
    image[3u * i + 2u] = col.z;
}
