// shade.wgsl — deferred split-sum Cook–Torrance shading of the G-buffer (method §4.1–4.2), its
// backward, and the ordered reduction of the texel gradients (composed after common.wgsl and
// cube.wgsl by gpu/shaders.rs; NUM_FEATURES ≥ 4 from the composer: albedo = features 0..3,
// roughness = feature 3, a learned metallic = feature 4 where `metallic` says so). Mirrored by
// shading::shade (Rust) and reference::shading (f64).
//
// Per pixel (G-buffer view: colour 0..3, camera normal 3..6, distance 6, features 7.., alpha 7+F):
//   n = Rᵀ·normalize(N_cam), v = −normalize(Rᵀ·((x + 0.5 − cx)/fx, (y + 0.5 − cy)/fy, 1)),
//   NoV = clamp(n·v, 1e-4, 1), refl = 2·max(n·v, 0)·n − v, a = clamp(A, 0, 1),
//   r = 0.04 + 0.96·clamp(R, 0, 1), F0 = 0.04(1 − m) + a·m, specular = Pref(refl, mip(r))·(F0·LUT_A + LUT_B),
//   GS-2M's rule: m = clamp(1 − R, 0, 1)·alpha, diffuse = Irr(n)·a (no (1 − m) factor, as the reference);
//   a learned metallic M (blended like the albedo): m = clamp(M, 0, 1), diffuse = (1 − m)·Irr(n)·a, the
//   metallic-roughness model glTF's textures mean; pbr = clamp(diffuse + specular, 0, 1).
// Background (alpha ≤ 1e-4 or |N|² ≤ 1e-12): pbr = background, diffuse = specular = 0.
// Backward: gradients reach the albedo and the maps; the normal and the roughness (through the mip
// level, the LUT row and the rule's metallic) only where `grads` asks — the method detaches both
// (§4.1); a learned metallic always gets its gradient (L_pbr is what teaches it); alpha is always
// detached. Each pixel emits 12 (texel key, contribution) entries — 4 bilinear
// taps of the irradiance map, 2 × 4 trilinear taps of the specular levels — which are sorted by key
// (stable radix sort, pixel order kept) and summed run by run in `shade_gather`: deterministic.

const SHADE_WG: u32 = 256u;
const ENTRIES_PER_PIXEL: u32 = 12u;
const SHADE_ALPHA_MIN: f32 = 1e-4;
const NORMAL_MIN_SQ: f32 = 1e-12;
const LUT_N: u32 = 256u;

// Mirrored by shading::shade::ShadeParams.
struct ShadeParams {
    cam: PixelCamera,
    gb: MapView,
    vp: MapView,                      // dL/dpbr view
    vg: MapView,                      // v_gbuffer view (channel 0 of its layout)
    _p0: vec2<u32>,
    background: vec4<f32>,
    num_entries: u32,
    grads: u32,                       // bit 0: the normal's gradient, bit 1: the roughness's
    metallic: u32,                    // 1: feature 4 is a learned metallic; 0: the rule 1 − R
    _p1: u32,
}

const GRAD_NORMAL: u32 = 1u;
const GRAD_ROUGHNESS: u32 = 2u;

@group(0) @binding(0) var<storage, read> sp: ShadeParams;
@group(0) @binding(1) var<storage, read> ep: EnvParams;
@group(0) @binding(2) var<storage, read> gbuffer: array<f32>;
@group(0) @binding(3) var<storage, read> maps: array<f32>;
@group(0) @binding(4) var<storage, read> lut: array<f32>;
@group(0) @binding(5) var<storage, read_write> shade_out: array<f32>;
@group(0) @binding(6) var<storage, read> v_pbr: array<f32>;
@group(0) @binding(7) var<storage, read_write> v_gbuffer: array<f32>;
@group(0) @binding(8) var<storage, read_write> entry_keys: array<u32>;
@group(0) @binding(9) var<storage, read_write> entry_values: array<u32>;
@group(0) @binding(10) var<storage, read_write> entry_contrib: array<f32>;
@group(0) @binding(11) var<storage, read> sorted_keys: array<u32>;
@group(0) @binding(12) var<storage, read> sorted_values: array<u32>;
@group(0) @binding(13) var<storage, read> contrib_in: array<f32>;
@group(0) @binding(14) var<storage, read_write> grad_maps: array<f32>;

struct Shaded {
    fg: bool,
    raw_a: vec3<f32>,  // albedo before the clamp
    a: vec3<f32>,
    m: f32,
    alpha: f32,
    raw_r: f32,        // roughness feature before the clamp
    raw_m: f32,        // learned metallic feature before the clamp (0 under the rule)
    r: f32,            // perceptual roughness 0.04 + 0.96·clamp(R, 0, 1)
    n: vec3<f32>,
    n_len: f32,        // |Rᵀ·N_cam| before the normalisation
    v: vec3<f32>,
    nv: f32,
    refl: vec3<f32>,
    l0: u32,           // lower specular level
    fl: f32,           // weight of level l0 + 1
    irr: vec3<f32>,
    pref: vec3<f32>,
    lut: Lut,
    diff: vec3<f32>,
    spec: vec3<f32>,
}

fn to_world(d: vec3<f32>) -> vec3<f32> {
    return d.x * sp.cam.rot[0].xyz + d.y * sp.cam.rot[1].xyz + d.z * sp.cam.rot[2].xyz;
}

fn gb(b: u32, c: u32) -> f32 { return gbuffer[b + c]; }

fn map3(t: u32) -> vec3<f32> { return vec3<f32>(maps[3u * t], maps[3u * t + 1u], maps[3u * t + 2u]); }

fn sample_level(offset: u32, res: u32, d: vec3<f32>) -> vec3<f32> {
    let fp = footprint(d, res);
    var c = vec3<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        c += fp.w[j] * map3(offset + fp.idx[j]);
    }
    return c;
}

// dL/dd of Σ_c gc_c·(a level's bilinear lookup at direction d)_c.
fn sample_level_grad(offset: u32, res: u32, d: vec3<f32>, gc: vec3<f32>) -> vec3<f32> {
    let fp = footprint(d, res);
    let c = vec4<f32>(dot(gc, map3(offset + fp.idx.x)), dot(gc, map3(offset + fp.idx.y)),
                      dot(gc, map3(offset + fp.idx.z)), dot(gc, map3(offset + fp.idx.w)));
    let fr = vec2<f32>(fp.w.y + fp.w.w, fp.w.z + fp.w.w);
    let dx = (1.0 - fr.y) * (c.y - c.x) + fr.y * (c.w - c.z);
    let dy = (1.0 - fr.x) * (c.z - c.x) + fr.x * (c.w - c.y);
    return dx * fp.tu + dy * fp.tv;
}

// The split-sum LUT (A, B) at (n·v, r) and its derivatives (zero where the coordinate is clamped).
struct Lut {
    ab: vec2<f32>,
    d_nov: vec2<f32>,
    d_r: vec2<f32>,
}

// nvdiffrast-style bilinear lookup, texel coordinate = uv·256 − 0.5 clamped.
fn lut_sample(nov: f32, r: f32) -> Lut {
    let n = f32(LUT_N);
    let traw = vec2<f32>(nov, r) * n - 0.5;
    let t = clamp(traw, vec2<f32>(0.0), vec2<f32>(n - 1.0));
    let i0 = min(vec2<u32>(floor(t)), vec2<u32>(LUT_N - 2u));
    let f = t - vec2<f32>(i0);
    let b = i0.y * LUT_N + i0.x;
    let t00 = vec2<f32>(lut[2u * b], lut[2u * b + 1u]);
    let t10 = vec2<f32>(lut[2u * b + 2u], lut[2u * b + 3u]);
    let t01 = vec2<f32>(lut[2u * (b + LUT_N)], lut[2u * (b + LUT_N) + 1u]);
    let t11 = vec2<f32>(lut[2u * (b + LUT_N) + 2u], lut[2u * (b + LUT_N) + 3u]);
    let inside = (traw >= vec2<f32>(0.0)) & (traw <= vec2<f32>(n - 1.0));
    var o: Lut;
    o.ab = mix(mix(t00, t10, f.x), mix(t01, t11, f.x), f.y);
    o.d_nov = select(vec2<f32>(0.0), n * mix(t10 - t00, t11 - t01, f.y), inside.x);
    o.d_r = select(vec2<f32>(0.0), n * (mix(t01, t11, f.x) - mix(t00, t10, f.x)), inside.y);
    return o;
}

// d mip_level / dr (the clamps pass on the closed interval, as PyTorch's).
fn mip_level_grad(r: f32, num_levels: u32) -> f32 {
    if num_levels < 2u {
        return 0.0;
    }
    if r < 0.5 {
        return select(0.0, f32(num_levels - 2u) / 0.46, r >= 0.04);
    }
    return select(0.0, 2.0, r <= 1.0);
}

// The diffuse weight: 1 under GS-2M's rule, 1 − m with a learned metallic.
fn kd(s: Shaded) -> f32 {
    return select(1.0, 1.0 - s.m, sp.metallic != 0u);
}

fn shade_pixel(p: u32) -> Shaded {
    var s: Shaded;
    let b = p * sp.gb.stride + sp.gb.offset;
    let nc = vec3<f32>(gb(b, 3u), gb(b, 4u), gb(b, 5u));
    s.alpha = gb(b, GEOM_CHANNELS + NUM_FEATURES);
    s.fg = s.alpha > SHADE_ALPHA_MIN && dot(nc, nc) > NORMAL_MIN_SQ;
    if !s.fg { return s; }
    let u = to_world(nc);
    s.n_len = length(u);
    s.n = u / s.n_len;
    let px = vec2<f32>(f32(p % sp.cam.width), f32(p / sp.cam.width));
    let ray = vec3<f32>((px + 0.5 - sp.cam.principal) / sp.cam.focal, 1.0);
    s.v = -normalize(to_world(ray));
    s.nv = dot(s.n, s.v);
    s.refl = 2.0 * max(s.nv, 0.0) * s.n - s.v;
    s.raw_a = vec3<f32>(gb(b, 7u), gb(b, 8u), gb(b, 9u));
    s.a = clamp(s.raw_a, vec3<f32>(0.0), vec3<f32>(1.0));
    s.raw_r = gb(b, 10u);
    s.r = 0.04 + 0.96 * clamp(s.raw_r, 0.0, 1.0);
    if sp.metallic != 0u {
        s.raw_m = gb(b, 11u);
        s.m = clamp(s.raw_m, 0.0, 1.0);
    } else {
        s.m = clamp(1.0 - s.raw_r, 0.0, 1.0) * s.alpha;
    }
    s.irr = sample_level(ep.diffuse_offset, ep.lv[ep.num_levels - 1u].x, s.n);
    let mip = mip_level(s.r, ep.num_levels);
    let top = max(ep.num_levels, 2u) - 2u;
    s.l0 = min(u32(floor(mip)), top);
    s.fl = select(mip - f32(s.l0), 0.0, ep.num_levels < 2u);
    let lo = ep.lv[s.l0];
    s.pref = (1.0 - s.fl) * sample_level(lo.y, lo.x, s.refl);
    if ep.num_levels >= 2u {
        let hi = ep.lv[s.l0 + 1u];
        s.pref += s.fl * sample_level(hi.y, hi.x, s.refl);
    }
    s.lut = lut_sample(clamp(s.nv, 1e-4, 1.0), s.r);
    let f0 = 0.04 * (1.0 - s.m) + s.a * s.m;
    s.diff = s.irr * s.a * kd(s);
    s.spec = s.pref * (f0 * s.lut.ab.x + s.lut.ab.y);
    return s;
}

@compute @workgroup_size(256)
fn shade(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, SHADE_WG);
    if p >= sp.cam.width * sp.cam.height { return; }
    let s = shade_pixel(p);
    var pbr = sp.background.xyz;
    var diff = vec3<f32>(0.0);
    var spec = vec3<f32>(0.0);
    if s.fg {
        pbr = clamp(s.diff + s.spec, vec3<f32>(0.0), vec3<f32>(1.0));
        diff = s.diff;
        spec = s.spec;
    }
    let o = 9u * p;
    for (var c = 0u; c < 3u; c++) {
        shade_out[o + c] = pbr[c];
        shade_out[o + 3u + c] = diff[c];
        shade_out[o + 6u + c] = spec[c];
    }
}

fn emit(e: u32, key: u32, c: vec3<f32>) {
    entry_keys[e] = key;
    entry_values[e] = e;
    entry_contrib[3u * e] = c.x;
    entry_contrib[3u * e + 1u] = c.y;
    entry_contrib[3u * e + 2u] = c.z;
}

@compute @workgroup_size(256)
fn shade_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, SHADE_WG);
    if p >= sp.cam.width * sp.cam.height { return; }
    let e0 = ENTRIES_PER_PIXEL * p;
    let s = shade_pixel(p);
    if !s.fg {
        for (var j = 0u; j < ENTRIES_PER_PIXEL; j++) {
            emit(e0 + j, KEY_NONE, vec3<f32>(0.0));
        }
        return;
    }
    let vb = p * sp.vp.stride + sp.vp.offset;
    let rgb = s.diff + s.spec;
    let inside = (rgb >= vec3<f32>(0.0)) & (rgb <= vec3<f32>(1.0));
    let g = select(vec3<f32>(0.0), vec3<f32>(v_pbr[vb], v_pbr[vb + 1u], v_pbr[vb + 2u]), inside);
    // Albedo: through diffuse = kd·Irr·a and F0 = 0.04(1 − m) + a·m; the clamp passes [0, 1].
    let a_in = (s.raw_a >= vec3<f32>(0.0)) & (s.raw_a <= vec3<f32>(1.0));
    let da = select(vec3<f32>(0.0), g * (s.irr * kd(s) + s.pref * (s.lut.ab.x * s.m)), a_in);
    let gbo = p * sp.vg.stride + sp.vg.offset + GEOM_CHANNELS;
    v_gbuffer[gbo] += da.x;
    v_gbuffer[gbo + 1u] += da.y;
    v_gbuffer[gbo + 2u] += da.z;
    // The maps: dL/dIrr = g·a, dL/dPref = g·(F0·A + B), spread over the lookup taps.
    let d_irr = g * s.a * kd(s);
    let f0 = 0.04 * (1.0 - s.m) + s.a * s.m;
    let d_pref = g * (f0 * s.lut.ab.x + s.lut.ab.y);
    let d_ab = vec2<f32>(dot(g, s.pref * f0), dot(g, s.pref));
    let fd = footprint(s.n, ep.lv[ep.num_levels - 1u].x);
    for (var j = 0u; j < 4u; j++) {
        emit(e0 + j, ep.diffuse_offset + fd.idx[j], fd.w[j] * d_irr);
    }
    let lo = ep.lv[s.l0];
    let f_lo = footprint(s.refl, lo.x);
    for (var j = 0u; j < 4u; j++) {
        emit(e0 + 4u + j, lo.y + f_lo.idx[j], ((1.0 - s.fl) * f_lo.w[j]) * d_pref);
    }
    if ep.num_levels >= 2u {
        let hi = ep.lv[s.l0 + 1u];
        let f_hi = footprint(s.refl, hi.x);
        for (var j = 0u; j < 4u; j++) {
            emit(e0 + 8u + j, hi.y + f_hi.idx[j], (s.fl * f_hi.w[j]) * d_pref);
        }
    } else {
        for (var j = 0u; j < 4u; j++) {
            emit(e0 + 8u + j, KEY_NONE, vec3<f32>(0.0));
        }
    }
    // dL/dm: m mixes F0 = 0.04(1 − m) + a·m (and a learned one weighs the diffuse by 1 − m).
    let d_m = dot(g, s.pref * (s.a - 0.04)) * s.lut.ab.x;
    if sp.metallic != 0u && s.raw_m >= 0.0 && s.raw_m <= 1.0 {
        v_gbuffer[gbo + 4u] += d_m - dot(g, s.irr * s.a);
    }
    if (sp.grads & GRAD_ROUGHNESS) != 0u && s.raw_r >= 0.0 && s.raw_r <= 1.0 {
        // r = 0.04 + 0.96·R picks the mip blend and the LUT row; under the rule m = (1 − R)·alpha.
        var d_r = dot(d_ab, s.lut.d_r);
        if ep.num_levels >= 2u {
            let hi = ep.lv[s.l0 + 1u];
            let d_fl = dot(d_pref, sample_level(hi.y, hi.x, s.refl) - sample_level(lo.y, lo.x, s.refl));
            d_r += d_fl * mip_level_grad(s.r, ep.num_levels);
        }
        let d_rule = select(s.alpha * d_m, 0.0, sp.metallic != 0u);
        v_gbuffer[gbo + 3u] += 0.96 * d_r - d_rule;
    }
    if (sp.grads & GRAD_NORMAL) != 0u {
        // n reaches the irradiance lookup, refl = 2·max(n·v, 0)·n − v and the LUT column n·v.
        var d_n = sample_level_grad(ep.diffuse_offset, ep.lv[ep.num_levels - 1u].x, s.n, d_irr);
        var d_refl = (1.0 - s.fl) * sample_level_grad(lo.y, lo.x, s.refl, d_pref);
        if ep.num_levels >= 2u {
            let hi = ep.lv[s.l0 + 1u];
            d_refl += s.fl * sample_level_grad(hi.y, hi.x, s.refl, d_pref);
        }
        if s.nv > 0.0 {
            d_n += 2.0 * (dot(s.n, d_refl) * s.v + s.nv * d_refl);
        }
        if s.nv >= 1e-4 && s.nv <= 1.0 {
            d_n += dot(d_ab, s.lut.d_nov) * s.v;
        }
        // n = u/|u|, u = Rᵀ·N_cam: dL/dN_cam = R·(dL/dn − n(n·dL/dn))/|u|.
        let d_u = (d_n - s.n * dot(s.n, d_n)) / s.n_len;
        let gn = p * sp.vg.stride + sp.vg.offset + 3u;
        v_gbuffer[gn] += dot(sp.cam.rot[0].xyz, d_u);
        v_gbuffer[gn + 1u] += dot(sp.cam.rot[1].xyz, d_u);
        v_gbuffer[gn + 2u] += dot(sp.cam.rot[2].xyz, d_u);
    }
}

// One invocation per sorted entry; the first entry of each run of equal keys sums the run in
// sorted (= pixel, then tap) order and ADDS it into its texel.
@compute @workgroup_size(256)
fn shade_gather(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, SHADE_WG);
    let n = sp.num_entries;
    if i >= n { return; }
    let key = sorted_keys[i];
    if key == KEY_NONE || (i > 0u && sorted_keys[i - 1u] == key) { return; }
    var acc = vec3<f32>(0.0);
    for (var j = i; j < n && sorted_keys[j] == key; j++) {
        let e = sorted_values[j];
        acc += vec3<f32>(contrib_in[3u * e], contrib_in[3u * e + 1u], contrib_in[3u * e + 2u]);
    }
    grad_maps[3u * key] += acc.x;
    grad_maps[3u * key + 1u] += acc.y;
    grad_maps[3u * key + 2u] += acc.z;
}
