// smoothness.wgsl — edge-aware total variation of the G-buffer maps (composed after common.wgsl
// by gpu/shaders.rs; NUM_FEATURES ≥ 4 from the composer). Mirrored by loss::smoothness (Rust) and
// reference::shading::losses (f64). One invocation per pixel; each pixel computes the pairs it
// starts (down, right) for the loss and gathers the gradient of every pair it belongs to (no
// atomics); per-workgroup sums are reduced in a fixed order by sm_reduce.
//
// Edge weight of a pair (p, q): ε = exp(−mean_c |I(q) − I(p)|) (I = GT image). Means run over the
// (H − 1)·W vertical and H·(W − 1) horizontal pairs (× channels) separately, then add.
//  normal_tv (§2.6): Σ_c |N(q) − N(p)|·ε·(w(p) + w(q))/2 on the WORLD normal N = Rᵀ N_cam,
//      w = 0.5·tanh(8·((1 − R) − 0.5)) + 0.5 from the detached roughness R → terms[0].
//  brdf_tv (§2.7): (R(q) − R(p))²·ε on the roughness → terms[0] and Σ_c |A(q) − A(p)|·ε on the
//      albedo → terms[1]; gradients weighted by w_a (λ_sm) and w_b (the albedo weight, 0.01).
//      With a learned metallic (feature 4, `metallic` = 1): (M(q) − M(p))²·ε → terms[2], weight w_c.

const SM_WG: u32 = REDUCE_WG;

// Mirrored by loss::smoothness::SmParams.
struct SmParams {
    cam: PixelCamera,           // rotation and size (the intrinsics are not read)
    gb: MapView,
    img: MapView,
    vg: MapView,
    num_partials: u32,
    metallic: u32,              // 1: feature 4 is a learned metallic (brdf_tv smooths it too)
    inv_y: f32,                 // 1 / ((H − 1)·W), 0 when H = 1
    inv_x: f32,                 // 1 / (H·(W − 1)), 0 when W = 1
    w_a: f32,
    w_b: f32,
    w_c: f32,
    _p0: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<storage, read> smp: SmParams;
@group(0) @binding(1) var<storage, read> sm_gbuffer: array<f32>;
@group(0) @binding(2) var<storage, read> sm_image: array<f32>;
@group(0) @binding(3) var<storage, read_write> v_gbuffer: array<f32>;
@group(0) @binding(4) var<storage, read_write> sm_partials: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> sm_partials_in: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> sm_terms: array<f32>;

fn chan(p: u32, c: u32) -> f32 { return sm_gbuffer[p * smp.gb.stride + smp.gb.offset + c]; }

fn img(p: u32) -> vec3<f32> {
    let b = p * smp.img.stride + smp.img.offset;
    return vec3<f32>(sm_image[b], sm_image[b + 1u], sm_image[b + 2u]);
}

fn edge(p: u32, q: u32) -> f32 {
    let d = abs(img(q) - img(p));
    return exp(-(d.x + d.y + d.z) / 3.0);
}

fn world_normal(p: u32) -> vec3<f32> {
    let n = vec3<f32>(chan(p, 3u), chan(p, 4u), chan(p, 5u));
    return n.x * smp.cam.rot[0].xyz + n.y * smp.cam.rot[1].xyz + n.z * smp.cam.rot[2].xyz;
}

fn rough_weight(p: u32) -> f32 {
    return 0.5 * tanh(8.0 * ((1.0 - chan(p, GEOM_CHANNELS + 3u)) - 0.5)) + 0.5;
}

fn albedo(p: u32) -> vec3<f32> {
    return vec3<f32>(chan(p, GEOM_CHANNELS), chan(p, GEOM_CHANNELS + 1u), chan(p, GEOM_CHANNELS + 2u));
}

// The learned metallic (0 without one: its TV is then 0).
fn metallic(p: u32) -> f32 {
    return select(0.0, chan(p, GEOM_CHANNELS + 4u), smp.metallic != 0u);
}

// The up to four neighbours of p: (q, scale, p is the pair's first pixel).
struct Pair { q: u32, scale: f32, first: bool, ok: bool }

fn pair(p: u32, k: u32) -> Pair {
    let x = p % smp.cam.width;
    let y = p / smp.cam.width;
    var r: Pair;
    switch k {
        case 0u: { r = Pair(p + smp.cam.width, smp.inv_y, true, y + 1u < smp.cam.height); }
        case 1u: { r = Pair(p + 1u, smp.inv_x, true, x + 1u < smp.cam.width); }
        case 2u: { r = Pair(p - smp.cam.width, smp.inv_y, false, y > 0u); }
        default: { r = Pair(p - 1u, smp.inv_x, false, x > 0u); }
    }
    return r;
}

@compute @workgroup_size(256)
fn normal_tv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
             @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= smp.num_partials { return; }
    let p = linear_index(gid, nwg, SM_WG);
    var sums = vec4<f32>(0.0);
    if p < smp.cam.width * smp.cam.height {
        let np = world_normal(p);
        let wp = rough_weight(p);
        var g = vec3<f32>(0.0);
        for (var k = 0u; k < 4u; k++) {
            let pr = pair(p, k);
            if !pr.ok { continue; }
            let nq = world_normal(pr.q);
            let c = edge(p, pr.q) * (wp + rough_weight(pr.q)) * 0.5 * pr.scale / 3.0;
            // d = N(second) − N(first); p's gradient is −sign(d) as first, +sign(d) as second.
            if pr.first {
                let d = nq - np;
                sums.x += c * (abs(d.x) + abs(d.y) + abs(d.z));
                g -= c * sign(d);
            } else {
                g += c * sign(np - nq);
            }
        }
        let gc = smp.w_a * vec3<f32>(dot(smp.cam.rot[0].xyz, g), dot(smp.cam.rot[1].xyz, g), dot(smp.cam.rot[2].xyz, g));
        let o = p * smp.vg.stride + smp.vg.offset + 3u;
        v_gbuffer[o] += gc.x;
        v_gbuffer[o + 1u] += gc.y;
        v_gbuffer[o + 2u] += gc.z;
    }
    let total = workgroup_sum(lid, sums);
    if lid == 0u {
        sm_partials[group] = total;
    }
}

@compute @workgroup_size(256)
fn brdf_tv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
           @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= smp.num_partials { return; }
    let p = linear_index(gid, nwg, SM_WG);
    var sums = vec4<f32>(0.0);
    if p < smp.cam.width * smp.cam.height {
        let rp = chan(p, GEOM_CHANNELS + 3u);
        let ap = albedo(p);
        let mp = metallic(p);
        var gm = 0.0;
        var gr = 0.0;
        var ga = vec3<f32>(0.0);
        for (var k = 0u; k < 4u; k++) {
            let pr = pair(p, k);
            if !pr.ok { continue; }
            let e = edge(p, pr.q) * pr.scale;
            let rq = chan(pr.q, GEOM_CHANNELS + 3u);
            let aq = albedo(pr.q);
            let mq = metallic(pr.q);
            if pr.first {
                let d = rq - rp;
                let da = aq - ap;
                let dm = mq - mp;
                sums += vec4<f32>(e * d * d, e * (abs(da.x) + abs(da.y) + abs(da.z)) / 3.0, e * dm * dm, 0.0);
                gr -= 2.0 * e * d;
                ga -= e / 3.0 * sign(da);
                gm -= 2.0 * e * dm;
            } else {
                gr += 2.0 * e * (rp - rq);
                ga += e / 3.0 * sign(ap - aq);
                gm += 2.0 * e * (mp - mq);
            }
        }
        let o = p * smp.vg.stride + smp.vg.offset + GEOM_CHANNELS;
        v_gbuffer[o] += smp.w_b * ga.x;
        v_gbuffer[o + 1u] += smp.w_b * ga.y;
        v_gbuffer[o + 2u] += smp.w_b * ga.z;
        v_gbuffer[o + 3u] += smp.w_a * gr;
        if smp.metallic != 0u {
            v_gbuffer[o + 4u] += smp.w_c * gm;
        }
    }
    let total = workgroup_sum(lid, sums);
    if lid == 0u {
        sm_partials[group] = total;
    }
}

@compute @workgroup_size(256)
fn sm_reduce(@builtin(local_invocation_index) lid: u32) {
    var s = vec4<f32>(0.0);
    for (var i = lid; i < smp.num_partials; i += SM_WG) {
        s += sm_partials_in[i];
    }
    let total = workgroup_sum(lid, s);
    if lid == 0u {
        sm_terms[0] = total.x;
        sm_terms[1] = total.y;
        sm_terms[2] = total.z;
    }
}
