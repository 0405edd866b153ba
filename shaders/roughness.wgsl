// roughness.wgsl — multi-view roughness supervision L_ro (method §2.8; composed after common.wgsl
// by gpu/shaders.rs; NUM_FEATURES (≥ 4, roughness = feature 3) and PATCH_RADIUS h from the
// composer). Mirrored by loss::roughness (Rust) and reference::shading::losses (f64).
//
// Per reference pixel p (pixel centres at +0.5 everywhere):
//  1. X_r = D(p)·((x + 0.5 − cx)/fx, (y + 0.5 − cy)/fy, 1), X_n = R_rel X_r + t_rel; valid if
//     D > 0, d > 0, X_n.z > 0.1, q = K_n X_n inside the neighbour's pixel-centre grid and
//     X_n.z − D_n(q) ≤ 5e-4 (bilinear neighbour depth, border clamp): the occlusion test.
//  2. (2h+1)² GT gray taps around p (zero outside) and their warps by the plane homography
//     H = K_n (R_rel − t_rel nᵀ/d) K_r⁻¹ (n, d: the blended camera normal and distance at p),
//     sampled bilinearly with zero padding. The gray images are s = gray_scale times finer than
//     the renders: the taps are gray pixels around s·p + ⌊s/2⌋, each warped from its own centre.
//  3. NCC error L = clamp(1 − cross²/(var_a·var_b + 1e-8), 0, 2) (sums over the taps); where the
//     reference patch is textureless (√var_a < 0.01, var_a the unnormalised sum) the same on the
//     Sobel magnitudes √(gx² + gy² + 1e-6) of both patches (3×3 Sobel, zero padded in the patch).
//  4. e = tanh(k_ro·(L − λ_ref)) (detached); kept where (e < 0 & r ≤ 0.8) | (e > 0 & r > 0.08).
// ro_error writes e (0 where not kept) and per-workgroup sums; ro_reduce sums them in a fixed
// order: terms = [L_ro = Σ e·r / kept, kept, valid, mean L over valid]; ro_grad ADDS
// weight·e/kept into the roughness slot of v_gbuffer.

const RO_WG: u32 = REDUCE_WG;
const PATCH_W: i32 = 2 * i32(PATCH_RADIUS) + 1;
const PATCH_N: u32 = u32(PATCH_W * PATCH_W);
const RO_NEAR: f32 = 0.1;
const RO_OCCLUSION: f32 = 5e-4;
const NCC_EPS: f32 = 1e-8;
const TEXTURELESS_SIGMA: f32 = 0.01;
const SOBEL_EPS: f32 = 1e-6;

// Mirrored by loss::roughness::RoParams.
struct RoParams {
    rel: array<vec4<f32>, 3>,   // rows of R_rel = R_n R_rᵀ
    t_rel: vec4<f32>,           // t_n − R_rel t_r
    ref_focal: vec2<f32>, ref_principal: vec2<f32>,
    nb_focal: vec2<f32>, nb_principal: vec2<f32>,
    ref_w: u32, ref_h: u32, nb_w: u32, nb_h: u32,
    gb: MapView, nb: MapView,
    vg: MapView, num_partials: u32, gray_scale: u32,
    lambda_ref: f32, k_ro: f32, weight: f32, _p1: f32,
}

@group(0) @binding(0) var<storage, read> rp: RoParams;
@group(0) @binding(1) var<storage, read> ro_gbuffer: array<f32>;
@group(0) @binding(2) var<storage, read> ref_gray: array<f32>;
@group(0) @binding(3) var<storage, read> nb_gbuffer: array<f32>;
@group(0) @binding(4) var<storage, read> nb_gray: array<f32>;
@group(0) @binding(5) var<storage, read_write> e_map: array<f32>;
@group(0) @binding(6) var<storage, read_write> ro_partials: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> ro_partials_in: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> ro_terms: array<f32>;
@group(0) @binding(9) var<storage, read> e_map_in: array<f32>;
@group(0) @binding(10) var<storage, read> ro_terms_in: array<f32>;
@group(0) @binding(11) var<storage, read_write> v_gbuffer: array<f32>;

fn rel(x: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(rp.rel[0].xyz, x), dot(rp.rel[1].xyz, x), dot(rp.rel[2].xyz, x)) + rp.t_rel.xyz;
}

// Bilinear neighbour depth at index coordinates s (border clamp).
fn nb_depth(s: vec2<f32>) -> f32 {
    let c = clamp(s, vec2<f32>(0.0), vec2<f32>(f32(rp.nb_w - 1u), f32(rp.nb_h - 1u)));
    let i0 = vec2<u32>(floor(c));
    let i1 = min(i0 + 1u, vec2<u32>(rp.nb_w - 1u, rp.nb_h - 1u));
    let f = c - vec2<f32>(i0);
    let ch = rp.nb.offset; // the depth channel: the nearby render's feature count is its own
    let d00 = nb_gbuffer[(i0.y * rp.nb_w + i0.x) * rp.nb.stride + ch];
    let d10 = nb_gbuffer[(i0.y * rp.nb_w + i1.x) * rp.nb.stride + ch];
    let d01 = nb_gbuffer[(i1.y * rp.nb_w + i0.x) * rp.nb.stride + ch];
    let d11 = nb_gbuffer[(i1.y * rp.nb_w + i1.x) * rp.nb.stride + ch];
    return mix(mix(d00, d10, f.x), mix(d01, d11, f.x), f.y);
}

// Bilinear neighbour gray at gray index coordinates s, zero outside the image (per tap).
fn nb_sample(s: vec2<f32>) -> f32 {
    let gw = rp.nb_w * rp.gray_scale;
    let gh = rp.nb_h * rp.gray_scale;
    let i0 = floor(s);
    let f = s - i0;
    var v = 0.0;
    for (var j = 0; j < 4; j++) {
        let t = i0 + vec2<f32>(f32(j & 1), f32(j >> 1u));
        let w = select(1.0 - f.x, f.x, (j & 1) == 1) * select(1.0 - f.y, f.y, (j >> 1u) == 1);
        if t.x >= 0.0 && t.y >= 0.0 && t.x <= f32(gw - 1u) && t.y <= f32(gh - 1u) {
            v += w * nb_gray[u32(t.y) * gw + u32(t.x)];
        }
    }
    return v;
}

fn ncc(a: ptr<function, array<f32, PATCH_N>>, b: ptr<function, array<f32, PATCH_N>>) -> vec2<f32> {
    var s = vec4<f32>(0.0); // Σa, Σb, Σa², Σb²
    var sab = 0.0;
    for (var i = 0u; i < PATCH_N; i++) {
        let x = (*a)[i];
        let y = (*b)[i];
        s += vec4<f32>(x, y, x * x, y * y);
        sab += x * y;
    }
    let n = f32(PATCH_N);
    let cross = sab - s.y / n * s.x;
    let var_a = s.z - s.x / n * s.x;
    let var_b = s.w - s.y / n * s.y;
    return vec2<f32>(clamp(1.0 - cross * cross / (var_a * var_b + NCC_EPS), 0.0, 2.0), var_a);
}

fn sobel(p: ptr<function, array<f32, PATCH_N>>) -> array<f32, PATCH_N> {
    var g: array<f32, PATCH_N>;
    for (var j = 0; j < PATCH_W; j++) {
        for (var i = 0; i < PATCH_W; i++) {
            var gx = 0.0;
            var gy = 0.0;
            for (var dj = -1; dj <= 1; dj++) {
                for (var di = -1; di <= 1; di++) {
                    let x = i + di;
                    let y = j + dj;
                    if x < 0 || y < 0 || x >= PATCH_W || y >= PATCH_W { continue; }
                    let v = (*p)[u32(y * PATCH_W + x)];
                    let side = select(1.0, 2.0, dj == 0);
                    let top = select(1.0, 2.0, di == 0);
                    gx += f32(di) * side * v;
                    gy += f32(dj) * top * v;
                }
            }
            g[u32(j * PATCH_W + i)] = sqrt(gx * gx + gy * gy + SOBEL_EPS);
        }
    }
    return g;
}

@compute @workgroup_size(256)
fn ro_error(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
            @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= rp.num_partials { return; }
    let p = linear_index(gid, nwg, RO_WG);
    var sums = vec4<f32>(0.0);
    if p < rp.ref_w * rp.ref_h {
        e_map[p] = 0.0;
        let b = p * rp.gb.stride + rp.gb.offset;
        let depth = ro_gbuffer[b + GEOM_CHANNELS + NUM_FEATURES + 1u];
        let n = vec3<f32>(ro_gbuffer[b + 3u], ro_gbuffer[b + 4u], ro_gbuffer[b + 5u]);
        let dist = ro_gbuffer[b + 6u];
        let xy = vec2<i32>(i32(p % rp.ref_w), i32(p / rp.ref_w));
        let ray = vec3<f32>((vec2<f32>(xy) + 0.5 - rp.ref_principal) / rp.ref_focal, 1.0);
        let xn = rel(depth * ray);
        let q = rp.nb_focal * xn.xy / xn.z + rp.nb_principal - 0.5;
        var valid = depth > 0.0 && dist > 0.0 && xn.z > RO_NEAR
            && q.x >= 0.0 && q.y >= 0.0 && q.x <= f32(rp.nb_w - 1u) && q.y <= f32(rp.nb_h - 1u);
        if valid {
            valid = xn.z - nb_depth(q) <= RO_OCCLUSION;
        }
        if valid {
            let nd = n / dist;
            var pa: array<f32, PATCH_N>;
            var pb: array<f32, PATCH_N>;
            let h = i32(PATCH_RADIUS);
            let s = i32(rp.gray_scale);
            let gs = vec2<i32>(i32(rp.ref_w), i32(rp.ref_h)) * s;
            let centre = xy * s + s / 2;
            for (var j = -h; j <= h; j++) {
                for (var i = -h; i <= h; i++) {
                    let k = u32((j + h) * PATCH_W + (i + h));
                    let t = centre + vec2<i32>(i, j);
                    var a = 0.0;
                    if t.x >= 0 && t.y >= 0 && t.x < gs.x && t.y < gs.y {
                        a = ref_gray[u32(t.y * gs.x + t.x)];
                    }
                    pa[k] = a;
                    let u = (vec2<f32>(t) + 0.5) / f32(s);
                    let x = vec3<f32>((u - rp.ref_principal) / rp.ref_focal, 1.0);
                    // (R_rel − t_rel nᵀ/d)·x, then K_n, divided by z + 1e-10.
                    let y = vec3<f32>(dot(rp.rel[0].xyz, x), dot(rp.rel[1].xyz, x), dot(rp.rel[2].xyz, x)) - rp.t_rel.xyz * dot(nd, x);
                    let qh = vec2<f32>(rp.nb_focal * y.xy + rp.nb_principal * y.z) / (y.z + 1e-10);
                    pb[k] = nb_sample(qh * f32(s) - 0.5);
                }
            }
            var l = ncc(&pa, &pb);
            if sqrt(max(l.y, 0.0)) < TEXTURELESS_SIGMA {
                var ga = sobel(&pa);
                var gb = sobel(&pb);
                l = ncc(&ga, &gb);
            }
            let e = tanh(rp.k_ro * (l.x - rp.lambda_ref));
            let r = ro_gbuffer[b + GEOM_CHANNELS + 3u];
            let keep = (e < 0.0 && r <= 0.8) || (e > 0.0 && r > 0.08);
            if keep {
                e_map[p] = e;
            }
            sums = vec4<f32>(select(0.0, e * r, keep), select(0.0, 1.0, keep), 1.0, l.x);
        }
    }
    let total = workgroup_sum(lid, sums);
    if lid == 0u {
        ro_partials[group] = total;
    }
}

@compute @workgroup_size(256)
fn ro_reduce(@builtin(local_invocation_index) lid: u32) {
    var s = vec4<f32>(0.0);
    for (var i = lid; i < rp.num_partials; i += RO_WG) {
        s += ro_partials_in[i];
    }
    let total = workgroup_sum(lid, s);
    if lid == 0u {
        ro_terms[0] = total.x / max(total.y, 1.0);
        ro_terms[1] = total.y;
        ro_terms[2] = total.z;
        ro_terms[3] = total.w / max(total.z, 1.0);
    }
}

@compute @workgroup_size(256)
fn ro_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, RO_WG);
    if p >= rp.ref_w * rp.ref_h { return; }
    let e = e_map_in[p];
    if e == 0.0 { return; }
    v_gbuffer[p * rp.vg.stride + rp.vg.offset + GEOM_CHANNELS + 3u] += rp.weight * e / max(ro_terms_in[1], 1.0);
}
