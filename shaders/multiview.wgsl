// multiview.wgsl — L_mv between a reference and a neighbour render (method §2.5), composed after
// common.wgsl. Mirrored by loss::multiview (Rust) and reference::multiview (f64 oracle).
//
//  mv_geometry  per ref pixel: X_r = D·ray → neighbour camera → q; D_n(q), N_n(q) bilinear (border);
//               occlusion filter; back through D_n(q) → p', e = |p' − p|; θ between the world normals.
//               Stores w = exp(−decay·e) (0 unless pix_ok); per-workgroup sums     → partials
//  mv_ncc       per sampled pix_ok pixel: 7×7 GT gray patches, the neighbour's through the plane
//               homography H = K_n (M − t nᵀ/d) K_r⁻¹; 1 − ncc², mask < ncc_max; stores the gradient
//               of w·ncc w.r.t. (n, d); per-workgroup sums                          → ncc partials
//  mv_reduce    one workgroup, fixed order: terms and the gradient scales (weight / count)
//  mv_ref_grad  per ref pixel: replays mv_geometry and ADDS dL/d(depth, normal, distance) into
//               v_ref; writes its neighbour contribution (dL/dD_n(q), dL/dN_n(q), bilinear
//               fractions) keyed by the top-left tap (invalid: key = neighbour pixel count)
//  (stable radix sort of the keys, gpu::sort)
//  mv_ranges    [start, end) of each key in the sorted list
//  mv_nb_grad   per neighbour pixel: gathers the records of its four possible top-left taps in a
//               fixed order (stable sort → ascending ref pixel) and ADDS them into v_nb
//  to_gray      Y = 0.299 R + 0.587 G + 0.114 B
// Pixel centres are at +0.5 in both cameras (the reference code's integer-pixel rays sit half a
// pixel off the rasterizer); q is sampled at index q − 0.5. No float atomics: same bits every run.

const MV_WG: u32 = REDUCE_WG;
const NORMAL_EPS: f32 = 1e-8;
const COS_LIMIT: f32 = 0.999999;     // acos argument clamp, 1 − 1e-6
const NCC_EPS: f32 = 1e-8;
const WARP_EPS: f32 = 1e-10;

// Mirrored by loss::multiview::MvParams.
struct MvParams {
    rel: array<vec4<f32>, 3>,      // rows of M = R_n R_rᵀ; w: t_rel = t_n − M t_r
    ref_rot: array<vec4<f32>, 3>,  // rows of R_r
    nb_rot: array<vec4<f32>, 3>,   // rows of R_n
    ref_k: vec4<f32>,              // fx, fy, cx, cy
    nb_k: vec4<f32>,
    ref_size: vec2<u32>, nb_size: vec2<u32>,
    ref_gb: MapView, nb_gb: MapView,       // the G-buffer views
    v_ref: MapView, v_nb: MapView,         // the gradient views
    num_features: u32, sample_stride: u32, num_partials: u32, patch_half: u32, // features: the reference's
    geo: f32, ncc: f32, occlusion: f32, angle_factor: f32,
    max_pixel_error: f32, max_angle: f32, decay: f32, ncc_max: f32,
    min_z: f32, nb_pixels: u32, gray_stride: u32, gray_offset: u32,
    rough_weight: u32,  // 1: NCC weight × clamp(R, 0, 1)², R = feature 3
    gray_scale: u32,    // s: the gray images are [s·H, s·W]
    nb_features: u32,   // the neighbour render's features (its depth is channel 8 + this)
    _p2: u32,
}

@group(0) @binding(0) var<storage, read> mp: MvParams;
@group(0) @binding(1) var<storage, read> ref_gbuf: array<f32>;
@group(0) @binding(2) var<storage, read> nb_gbuf: array<f32>;
@group(0) @binding(3) var<storage, read_write> geo_out: array<f32>;          // [H·W] w
@group(0) @binding(4) var<storage, read> geo_in: array<f32>;
@group(0) @binding(5) var<storage, read_write> partials_out: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> partials_in: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> ref_gray: array<f32>;               // [s·H, s·W]
@group(0) @binding(8) var<storage, read> nb_gray: array<f32>;                // [s·H_n, s·W_n]
@group(0) @binding(9) var<storage, read_write> ncc_out: array<vec4<f32>>;    // [H·W] d(w·ncc)/d(n, d)
@group(0) @binding(10) var<storage, read> ncc_in: array<vec4<f32>>;
@group(0) @binding(11) var<storage, read> ncc_partials_in: array<vec4<f32>>;
@group(0) @binding(12) var<storage, read_write> mv_terms: array<f32>;
@group(0) @binding(13) var<storage, read_write> mv_stats: array<f32>;
@group(0) @binding(14) var<storage, read> stats_in: array<f32>;
@group(0) @binding(15) var<storage, read_write> v_ref: array<f32>;
@group(0) @binding(16) var<storage, read_write> nb_rec: array<f32>;           // [H·W, 6]
@group(0) @binding(17) var<storage, read_write> nb_keys: array<u32>;
@group(0) @binding(18) var<storage, read_write> nb_vals: array<u32>;
@group(0) @binding(19) var<storage, read> sorted_keys: array<u32>;
@group(0) @binding(20) var<storage, read_write> nb_ranges: array<u32>;        // [H_n·W_n, 2]
@group(0) @binding(21) var<storage, read> ranges_in: array<u32>;
@group(0) @binding(22) var<storage, read> sorted_vals: array<u32>;
@group(0) @binding(23) var<storage, read> nb_rec_in: array<f32>;
@group(0) @binding(24) var<storage, read_write> v_nb: array<f32>;
@group(0) @binding(25) var<storage, read> gray_rgb: array<f32>;
@group(0) @binding(26) var<storage, read_write> gray_out: array<f32>;

fn rows_mul(r: array<vec4<f32>, 3>, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(r[0].xyz, v), dot(r[1].xyz, v), dot(r[2].xyz, v));
}

fn rows_t_mul(r: array<vec4<f32>, 3>, v: vec3<f32>) -> vec3<f32> {
    return r[0].xyz * v.x + r[1].xyz * v.y + r[2].xyz * v.z;
}

fn t_rel() -> vec3<f32> { return vec3<f32>(mp.rel[0].w, mp.rel[1].w, mp.rel[2].w); }

// Projection through K and its vector–Jacobian product.
fn project_k(k: vec4<f32>, x: vec3<f32>) -> vec2<f32> { return k.xy * x.xy / x.z + k.zw; }

fn project_k_vjp(k: vec4<f32>, x: vec3<f32>, g: vec2<f32>) -> vec3<f32> {
    let gk = k.xy * g / x.z;
    return vec3<f32>(gk, -(gk.x * x.x + gk.y * x.y) / x.z);
}

fn normalize_vjp(v: vec3<f32>, g: vec3<f32>) -> vec3<f32> {
    let len = length(v);
    let s = len + NORMAL_EPS;
    return g / s - v * (dot(v, g) / (s * s * max(len, 1e-30)));
}

fn ref_base(i: u32) -> u32 { return i * mp.ref_gb.stride + mp.ref_gb.offset; }

// Neighbour depth and camera normal at a pixel.
fn nb_tap(x: u32, y: u32) -> vec4<f32> {
    let o = (y * mp.nb_size.x + x) * mp.nb_gb.stride + mp.nb_gb.offset;
    return vec4<f32>(nb_gbuf[o + 8u + mp.nb_features], nb_gbuf[o + 3u], nb_gbuf[o + 4u], nb_gbuf[o + 5u]);
}

struct Geo {
    valid: bool, pix_ok: bool, ang_ok: bool,
    e: f32, w: f32, theta: f32,
    u: vec2<f32>, ray: vec3<f32>, xn: vec3<f32>, xpr: vec3<f32>, pp: vec2<f32>,
    clamped: vec2<bool>, base: vec2<u32>, f: vec2<f32>,
    t00: vec4<f32>, t10: vec4<f32>, t01: vec4<f32>, t11: vec4<f32>, smp: vec4<f32>,
    nrw: vec3<f32>, nnw: vec3<f32>, cos_raw: f32, c: f32,
}

fn mv_eval(i: u32) -> Geo {
    var g: Geo;
    g.valid = false;
    g.pix_ok = false;
    g.ang_ok = false;
    g.w = 0.0;
    let x = i % mp.ref_size.x;
    let y = i / mp.ref_size.x;
    g.u = vec2<f32>(f32(x), f32(y)) + 0.5;
    g.ray = vec3<f32>((g.u - mp.ref_k.zw) / mp.ref_k.xy, 1.0);
    let o = ref_base(i);
    let depth = ref_gbuf[o + 8u + mp.num_features];
    g.xn = rows_mul(mp.rel, depth * g.ray) + t_rel();
    let q = project_k(mp.nb_k, g.xn);
    let size = vec2<f32>(mp.nb_size);
    if !(depth > 0.0 && g.xn.z > mp.min_z && q.x > 0.0 && q.x < size.x && q.y > 0.0 && q.y < size.y) {
        return g;
    }
    let s_raw = q - 0.5;
    let s = clamp(s_raw, vec2<f32>(0.0), size - 1.0);
    g.clamped = s != s_raw; // per axis, as border padding
    g.base = min(vec2<u32>(floor(s)), mp.nb_size - 2u);
    g.f = s - vec2<f32>(g.base);
    g.t00 = nb_tap(g.base.x, g.base.y);
    g.t10 = nb_tap(g.base.x + 1u, g.base.y);
    g.t01 = nb_tap(g.base.x, g.base.y + 1u);
    g.t11 = nb_tap(g.base.x + 1u, g.base.y + 1u);
    g.smp = mix(mix(g.t00, g.t10, g.f.x), mix(g.t01, g.t11, g.f.x), g.f.y);
    let dn = g.smp.x;
    if !(g.xn.z - dn <= mp.occlusion) {
        return g;
    }
    g.valid = true;
    let xp = g.xn * (dn / g.xn.z);
    g.xpr = rows_t_mul(mp.rel, xp - t_rel());
    g.pp = project_k(mp.ref_k, g.xpr);
    g.e = length(g.pp - g.u);
    g.nrw = rows_t_mul(mp.ref_rot, vec3<f32>(ref_gbuf[o + 3u], ref_gbuf[o + 4u], ref_gbuf[o + 5u]));
    g.nnw = rows_t_mul(mp.nb_rot, g.smp.yzw);
    g.cos_raw = dot(g.nrw / (length(g.nrw) + NORMAL_EPS), g.nnw / (length(g.nnw) + NORMAL_EPS));
    g.c = clamp(g.cos_raw, -COS_LIMIT, COS_LIMIT);
    g.theta = acos(g.c);
    g.pix_ok = g.e < mp.max_pixel_error;
    g.ang_ok = g.theta < mp.max_angle;
    g.w = select(0.0, exp(-mp.decay * g.e), g.pix_ok);
    return g;
}

@compute @workgroup_size(256)
fn mv_geometry(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
               @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= mp.num_partials { return; }
    let i = linear_index(gid, nwg, MV_WG);
    var a = vec4<f32>(0.0);
    var b = vec4<f32>(0.0);
    if i < mp.ref_size.x * mp.ref_size.y {
        let g = mv_eval(i);
        geo_out[i] = g.w;
        a = vec4<f32>(g.w * g.e, f32(g.pix_ok), g.w * mp.angle_factor * g.theta, f32(g.ang_ok));
        a = select(vec4<f32>(0.0), a, g.valid);
        b.x = f32(g.valid);
    }
    let sa = workgroup_sum(lid, a);
    let sb = workgroup_sum(lid, b);
    if lid == 0u {
        partials_out[2u * group] = sa;
        partials_out[2u * group + 1u] = sb;
    }
}

// Zero-padded bilinear sample of the neighbour gray image at gray index coordinates s, and d/ds.
fn nb_gray_sample(s: vec2<f32>) -> vec3<f32> {
    let width = mp.nb_size.x * mp.gray_scale;
    let size = vec2<f32>(mp.nb_size * mp.gray_scale);
    if !(s.x > -1.0 && s.y > -1.0 && s.x < size.x && s.y < size.y) { return vec3<f32>(0.0); }
    let b = floor(s);
    let f = s - b;
    var v = array<f32, 4>(0.0, 0.0, 0.0, 0.0);
    for (var k = 0u; k < 4u; k++) {
        let t = b + vec2<f32>(f32(k & 1u), f32(k >> 1u));
        if t.x >= 0.0 && t.y >= 0.0 && t.x < size.x && t.y < size.y {
            v[k] = nb_gray[u32(t.y) * width + u32(t.x)];
        }
    }
    let val = mix(mix(v[0], v[1], f.x), mix(v[2], v[3], f.x), f.y);
    return vec3<f32>(val, mix(v[1] - v[0], v[3] - v[2], f.y), mix(v[2] - v[0], v[3] - v[1], f.x));
}

fn ref_gray_at(t: vec2<i32>) -> f32 {
    let size = vec2<i32>(mp.ref_size * mp.gray_scale);
    if t.x < 0 || t.y < 0 || t.x >= size.x || t.y >= size.y { return 0.0; }
    return ref_gray[u32(t.y * size.x + t.x)];
}

@compute @workgroup_size(256)
fn mv_ncc(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
          @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= mp.num_partials { return; }
    let i = linear_index(gid, nwg, MV_WG);
    var sums = vec4<f32>(0.0);
    if i < mp.ref_size.x * mp.ref_size.y {
        var grad = vec4<f32>(0.0);
        let w_geo = geo_in[i];
        let o = ref_base(i);
        let n = vec3<f32>(ref_gbuf[o + 3u], ref_gbuf[o + 4u], ref_gbuf[o + 5u]);
        let d = ref_gbuf[o + 6u];
        // GS-2M's material stage trusts the photometric term less on smooth (view-dependent)
        // surfaces; the pixel still counts in the mean.
        let rough = clamp(ref_gbuf[o + GEOM_CHANNELS + 3u], 0.0, 1.0);
        let w = select(w_geo, w_geo * rough * rough, mp.rough_weight != 0u);
        if i % mp.sample_stride == 0u && w_geo > 0.0 && d != 0.0 {
            let sc = i32(mp.gray_scale);
            let centre = vec2<i32>(i32(i % mp.ref_size.x), i32(i / mp.ref_size.x)) * sc + sc / 2;
            let h = i32(mp.patch_half);
            let count = f32((2 * h + 1) * (2 * h + 1));
            var s = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0); // Σa, Σb, Σa², Σb², Σab
            for (var stage = 0u; stage < 2u; stage++) {
                // Stage 0: the sums; stage 1: the gradient, from the finished sums.
                let cross_ = s[4] - s[1] / count * s[0];
                let va = s[2] - s[0] / count * s[0];
                let vb = s[3] - s[1] / count * s[1];
                let den = va * vb + NCC_EPS;
                let raw = 1.0 - cross_ * cross_ / den;
                if stage == 1u {
                    let ncc = clamp(raw, 0.0, 2.0);
                    if !(ncc < mp.ncc_max) { break; }
                    sums = vec4<f32>(w * ncc, 1.0, 0.0, 0.0);
                    if raw < 0.0 || raw > 2.0 { break; }
                }
                for (var oy = -h; oy <= h; oy++) {
                    for (var ox = -h; ox <= h; ox++) {
                        // Each tap is a gray pixel, its ray through that pixel's centre.
                        let t = centre + vec2<i32>(ox, oy);
                        let a = ref_gray_at(t);
                        let u = (vec2<f32>(t) + 0.5) / f32(sc);
                        let m = vec3<f32>((u - mp.ref_k.zw) / mp.ref_k.xy, 1.0);
                        let alpha = dot(n, m) / d;
                        let v = rows_mul(mp.rel, m) - t_rel() * alpha;
                        let ht = vec3<f32>(mp.nb_k.xy * v.xy + mp.nb_k.zw * v.z, v.z);
                        let hz = ht.z + WARP_EPS;
                        let hw = ht.xy / hz;
                        let b = nb_gray_sample(hw * f32(sc) - 0.5);
                        if stage == 0u {
                            s = array<f32, 5>(s[0] + a, s[1] + b.x, s[2] + a * a, s[3] + b.x * b.x, s[4] + a * b.x);
                        } else {
                            let d_cross = a - s[0] / count;
                            let d_vb = 2.0 * (b.x - s[1] / count);
                            let g_b = -w * (2.0 * cross_ * d_cross / den - cross_ * cross_ * va * d_vb / (den * den));
                            let g_h = g_b * b.yz * f32(sc);
                            let g_ht = vec3<f32>(g_h / hz, -dot(g_h, hw) / hz);
                            let g_v = vec3<f32>(mp.nb_k.xy * g_ht.xy, dot(mp.nb_k.zw, g_ht.xy) + g_ht.z);
                            let g_alpha = -dot(t_rel(), g_v);
                            grad += vec4<f32>(g_alpha * m / d, -g_alpha * alpha / d);
                        }
                    }
                }
            }
        }
        ncc_out[i] = grad;
    }
    let total = workgroup_sum(lid, sums);
    if lid == 0u { partials_out[group] = total; }
}

@compute @workgroup_size(256)
fn mv_reduce(@builtin(local_invocation_index) lid: u32) {
    var a = vec4<f32>(0.0);
    var b = vec4<f32>(0.0);
    var c = vec4<f32>(0.0);
    for (var k = lid; k < mp.num_partials; k += MV_WG) {
        a += partials_in[2u * k];
        b += partials_in[2u * k + 1u];
        c += ncc_partials_in[k];
    }
    let sa = workgroup_sum(lid, a);
    let sb = workgroup_sum(lid, b);
    let sc = workgroup_sum(lid, c);
    if lid == 0u {
        mv_terms[0] = select(0.0, sa.x / sa.y, sa.y > 0.0);
        mv_terms[1] = select(0.0, sa.z / sa.w, sa.w > 0.0);
        mv_terms[2] = select(0.0, sc.x / sc.y, sc.y > 0.0);
        mv_terms[3] = sb.x / f32(mp.ref_size.x * mp.ref_size.y);
        mv_stats[0] = select(0.0, mp.geo / sa.y, sa.y > 0.0);
        mv_stats[1] = select(0.0, mp.geo * mp.angle_factor / sa.w, sa.w > 0.0);
        mv_stats[2] = select(0.0, mp.ncc / sc.y, sc.y > 0.0);
    }
}

@compute @workgroup_size(256)
fn mv_ref_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, MV_WG);
    if i >= mp.ref_size.x * mp.ref_size.y { return; }
    let g = mv_eval(i);
    let ge = select(0.0, stats_in[0] * g.w, g.pix_ok && g.e > 0.0);
    let gt = select(0.0, stats_in[1] * g.w, g.ang_ok);
    var g_depth = 0.0;
    var g_n = vec3<f32>(0.0);
    var g_smp = vec4<f32>(0.0);
    if g.valid && (ge != 0.0 || gt != 0.0) {
        // θ = acos(c), c = n̂_r · n̂_n (no gradient where the clamp is active).
        let gc = select(0.0, -gt / sqrt(1.0 - g.c * g.c), g.c == g.cos_raw);
        let nr_hat = g.nrw / (length(g.nrw) + NORMAL_EPS);
        let nn_hat = g.nnw / (length(g.nnw) + NORMAL_EPS);
        g_n = rows_mul(mp.ref_rot, normalize_vjp(g.nrw, gc * nn_hat));
        let g_nn = rows_mul(mp.nb_rot, normalize_vjp(g.nnw, gc * nr_hat));
        // e = |p' − u|, p' = K_r X'_r, X'_r = Mᵀ(X' − t), X' = X_n · D_n / z.
        // ge = 0 where e = 0 (an exact round trip), but 0·(0/0) is NaN: guard the direction.
        let dir = select(vec2<f32>(0.0), (g.pp - g.u) / g.e, g.e > 0.0);
        let g_xp = rows_mul(mp.rel, project_k_vjp(mp.ref_k, g.xpr, ge * dir));
        let z = g.xn.z;
        let dn = g.smp.x;
        let gk = dot(g.xn, g_xp);
        var g_xn = g_xp * (dn / z);
        g_xn.z -= gk * dn / (z * z);
        g_smp = vec4<f32>(gk / z, g_nn);
        // Bilinear sample at s = q − 0.5 (border padding: no gradient along an axis where s is clamped).
        let dfx = mix(g.t10 - g.t00, g.t11 - g.t01, g.f.y);
        let dfy = mix(g.t01 - g.t00, g.t11 - g.t10, g.f.x);
        let g_q = select(vec2<f32>(dot(g_smp, dfx), dot(g_smp, dfy)), vec2<f32>(0.0), g.clamped);
        g_xn += project_k_vjp(mp.nb_k, g.xn, g_q);
        g_depth = dot(g.ray, rows_t_mul(mp.rel, g_xn));
    }
    let nc = stats_in[2] * ncc_in[i];
    let vo = i * mp.v_ref.stride + mp.v_ref.offset;
    v_ref[vo + 3u] += g_n.x + nc.x;
    v_ref[vo + 4u] += g_n.y + nc.y;
    v_ref[vo + 5u] += g_n.z + nc.z;
    v_ref[vo + 6u] += nc.w;
    v_ref[vo + 8u + mp.num_features] += g_depth;
    let live = g.valid && (ge != 0.0 || gt != 0.0);
    nb_keys[i] = select(mp.nb_pixels, g.base.y * mp.nb_size.x + g.base.x, live);
    nb_vals[i] = i;
    for (var k = 0u; k < 4u; k++) { nb_rec[6u * i + k] = g_smp[k]; }
    nb_rec[6u * i + 4u] = g.f.x;
    nb_rec[6u * i + 5u] = g.f.y;
}

@compute @workgroup_size(256)
fn mv_ranges(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, MV_WG);
    let n = mp.ref_size.x * mp.ref_size.y;
    if i >= n { return; }
    let k = sorted_keys[i];
    if k >= mp.nb_pixels { return; }
    if i == 0u || sorted_keys[i - 1u] != k { nb_ranges[2u * k] = i; }
    if i + 1u == n || sorted_keys[i + 1u] != k { nb_ranges[2u * k + 1u] = i + 1u; }
}

@compute @workgroup_size(256)
fn mv_nb_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = linear_index(gid, nwg, MV_WG);
    if j >= mp.nb_pixels { return; }
    let jx = j % mp.nb_size.x;
    let jy = j / mp.nb_size.x;
    var acc = vec4<f32>(0.0);
    for (var k = 0u; k < 4u; k++) {
        let dx = k & 1u;
        let dy = k >> 1u;
        if jx < dx || jy < dy || jx - dx + 1u >= mp.nb_size.x || jy - dy + 1u >= mp.nb_size.y { continue; }
        let key = (jy - dy) * mp.nb_size.x + (jx - dx);
        for (var r = ranges_in[2u * key]; r < ranges_in[2u * key + 1u]; r++) {
            let o = 6u * sorted_vals[r];
            let fx = nb_rec_in[o + 4u];
            let fy = nb_rec_in[o + 5u];
            let wgt = select(1.0 - fx, fx, dx == 1u) * select(1.0 - fy, fy, dy == 1u);
            acc += wgt * vec4<f32>(nb_rec_in[o], nb_rec_in[o + 1u], nb_rec_in[o + 2u], nb_rec_in[o + 3u]);
        }
    }
    let vo = j * mp.v_nb.stride + mp.v_nb.offset;
    v_nb[vo + 8u + mp.nb_features] += acc.x;
    v_nb[vo + 3u] += acc.y;
    v_nb[vo + 4u] += acc.z;
    v_nb[vo + 5u] += acc.w;
}

@compute @workgroup_size(256)
fn to_gray(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, MV_WG);
    if p >= mp.ref_size.x * mp.ref_size.y { return; }
    let b = p * mp.gray_stride + mp.gray_offset;
    gray_out[p] = 0.299 * gray_rgb[b] + 0.587 * gray_rgb[b + 1u] + 0.114 * gray_rgb[b + 2u];
}
