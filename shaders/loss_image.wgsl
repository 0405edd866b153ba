// loss_image.wgsl — image losses on strided per-pixel views (composed after common.wgsl by
// gpu/shaders.rs): L1 + D-SSIM forward and backward, BCE, and the reduction of their terms.
// Mirrored by loss::image (Rust) and reference::loss (f64 oracle).
//
// One invocation per pixel, row-major p = y·W + x, 1D dispatch folded into 2D past 65535 groups.
// x = clamp(pred, 0, 1), y = target, per channel c; planes are [k, H·W] (plane k at k·H·W).
//  1. ssim_blur_h  horizontal 11-tap blur of x, y, x², y², xy                  → 15 planes
//  2. ssim_map     vertical blur → μx, μy, E[x²], E[y²], E[xy]; S and pw·∂S/∂(μx, E[x²], E[xy])
//                  → 9 planes; per-workgroup sums of pw·|x − y| and pw·S       → partials
//  3. ssim_back_h  horizontal blur of the 9 planes                             → 9 planes
//  4. ssim_grad    vertical blur; dL/dpred by the chain rule, ADDED into grad
//  loss_reduce     the partials in one fixed order → terms (one workgroup)
// "Same" zero padding: forward taps outside the image read 0; backward, dL/dx(q) sums over the
// image pixels p whose window holds q, which is the same zero-padded blur (the window is symmetric).
// Every sum has a fixed order: results are bit-identical run to run.

const LOSS_WG: u32 = REDUCE_WG;
const SSIM_RADIUS: i32 = 5;
const SSIM_C1: f32 = 0.0001; // 0.01²
const SSIM_C2: f32 = 0.0009; // 0.03²
const BCE_LOG_MIN: f32 = -100.0;
const BCE_EPS: f32 = 1e-12;

// Mirrored by loss::image::LossParams.
struct LossParams {
    width: u32, height: u32,
    pred_stride: u32, pred_offset: u32,     // floats per pixel of each view, index of its first channel
    target_stride: u32, target_offset: u32,
    grad_stride: u32, grad_offset: u32,
    has_weight: u32,                        // 1: loss_weight holds [H, W] pixel weights
    num_partials: u32,                      // ceil(H·W / LOSS_WG): workgroups that do work
    lambda: f32,                            // D-SSIM weight λ
    scale: f32,                             // weight / (channels · H · W)
    denominator: f32,                       // channels · H · W (terms are means)
    num_terms: u32,                         // 2 (l1_dssim) or 1 (bce)
    _pad0: u32, _pad1: u32,
    window: array<vec4<f32>, 3>,            // the normalised 1D Gaussian, taps 0..10
}

@group(0) @binding(0) var<storage, read> lp: LossParams;
@group(0) @binding(1) var<storage, read> loss_pred: array<f32>;
@group(0) @binding(2) var<storage, read> loss_target: array<f32>;
@group(0) @binding(3) var<storage, read> loss_weight: array<f32>;
@group(0) @binding(4) var<storage, read_write> loss_grad: array<f32>;
@group(0) @binding(5) var<storage, read> blur_in: array<f32>;
@group(0) @binding(6) var<storage, read_write> blur_out: array<f32>;
@group(0) @binding(7) var<storage, read> dmap_in: array<f32>;
@group(0) @binding(8) var<storage, read_write> dmap_out: array<f32>;
@group(0) @binding(9) var<storage, read_write> partials_out: array<vec2<f32>>;
@group(0) @binding(10) var<storage, read> partials_in: array<vec2<f32>>;
@group(0) @binding(11) var<storage, read_write> loss_terms: array<f32>;

// Window weight of tap offset t in -5..=5.
fn gauss(t: i32) -> f32 {
    let u = u32(t + SSIM_RADIUS);
    return lp.window[u >> 2u][u & 3u];
}

fn pixel_count() -> u32 { return lp.width * lp.height; }

fn pred_rgb(p: u32) -> vec3<f32> {
    let b = p * lp.pred_stride + lp.pred_offset;
    return vec3<f32>(loss_pred[b], loss_pred[b + 1u], loss_pred[b + 2u]);
}

fn target_rgb(p: u32) -> vec3<f32> {
    let b = p * lp.target_stride + lp.target_offset;
    return vec3<f32>(loss_target[b], loss_target[b + 1u], loss_target[b + 2u]);
}

fn pixel_weight(p: u32) -> f32 {
    if lp.has_weight != 0u {
        return loss_weight[p];
    }
    return 1.0;
}

fn store_dmap3(k: u32, n: u32, p: u32, v: vec3<f32>) {
    dmap_out[(3u * k) * n + p] = v.x;
    dmap_out[(3u * k + 1u) * n + p] = v.y;
    dmap_out[(3u * k + 2u) * n + p] = v.z;
}

// Vertical blur of plane k of blur_in at pixel (x, y).
fn vblur(k: u32, n: u32, x: u32, y: i32) -> f32 {
    var s = 0.0;
    for (var t = -SSIM_RADIUS; t <= SSIM_RADIUS; t++) {
        let yi = y + t;
        if yi >= 0 && yi < i32(lp.height) {
            s += gauss(t) * blur_in[k * n + u32(yi) * lp.width + x];
        }
    }
    return s;
}

// Vertical blur of quantity q (planes 3q, 3q+1, 3q+2: one per channel).
fn vblur3(q: u32, n: u32, x: u32, y: i32) -> vec3<f32> {
    return vec3<f32>(vblur(3u * q, n, x, y), vblur(3u * q + 1u, n, x, y), vblur(3u * q + 2u, n, x, y));
}

@compute @workgroup_size(256)
fn ssim_blur_h(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, LOSS_WG);
    let n = pixel_count();
    if p >= n { return; }
    let x = i32(p % lp.width);
    let row = p - u32(x);
    var acc = array<vec3<f32>, 5>(); // x, y, x², y², xy
    for (var t = -SSIM_RADIUS; t <= SSIM_RADIUS; t++) {
        let xi = x + t;
        if xi >= 0 && xi < i32(lp.width) {
            let q = row + u32(xi);
            let g = gauss(t);
            let a = clamp(pred_rgb(q), vec3<f32>(0.0), vec3<f32>(1.0));
            let b = target_rgb(q);
            acc = array<vec3<f32>, 5>(acc[0] + g * a, acc[1] + g * b, acc[2] + g * (a * a), acc[3] + g * (b * b), acc[4] + g * (a * b));
        }
    }
    for (var k = 0u; k < 5u; k++) {
        for (var c = 0u; c < 3u; c++) {
            blur_out[(3u * k + c) * n + p] = acc[k][c];
        }
    }
}

@compute @workgroup_size(256)
fn ssim_map(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
            @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= lp.num_partials { return; } // whole workgroups past the end of a folded grid
    let p = linear_index(gid, nwg, LOSS_WG);
    let n = pixel_count();
    var sums = vec2<f32>(0.0);
    if p < n {
        let x = p % lp.width;
        let y = i32(p / lp.width);
        let mx = vblur3(0u, n, x, y);
        let my = vblur3(1u, n, x, y);
        let exx = vblur3(2u, n, x, y);
        let eyy = vblur3(3u, n, x, y);
        let exy = vblur3(4u, n, x, y);
        let a = 2.0 * mx * my + SSIM_C1;
        let b = 2.0 * (exy - mx * my) + SSIM_C2;
        let c = mx * mx + my * my + SSIM_C1;
        let d = (exx - mx * mx) + (eyy - my * my) + SSIM_C2;
        let cd = c * d;
        let s = a * b / cd;
        let w = pixel_weight(p);
        // ∂S/∂μx = 2μy(B − A)/(CD) + 2μx·S·(C − D)/(CD); ∂S/∂E[x²] = −S/D; ∂S/∂E[xy] = 2A/(CD).
        let d_mx = 2.0 * (my * (b - a) + mx * s * (c - d)) / cd;
        let d_exx = -s / d;
        let d_exy = 2.0 * a / cd;
        store_dmap3(0u, n, p, w * d_mx);
        store_dmap3(1u, n, p, w * d_exx);
        store_dmap3(2u, n, p, w * d_exy);
        let l1 = abs(clamp(pred_rgb(p), vec3<f32>(0.0), vec3<f32>(1.0)) - target_rgb(p));
        sums = w * vec2<f32>(l1.x + l1.y + l1.z, s.x + s.y + s.z);
    }
    let total = workgroup_sum2(lid, sums);
    if lid == 0u {
        partials_out[group] = total;
    }
}

@compute @workgroup_size(256)
fn ssim_back_h(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, LOSS_WG);
    let n = pixel_count();
    if p >= n { return; }
    let x = i32(p % lp.width);
    let row = p - u32(x);
    for (var k = 0u; k < 9u; k++) {
        var s = 0.0;
        for (var t = -SSIM_RADIUS; t <= SSIM_RADIUS; t++) {
            let xi = x + t;
            if xi >= 0 && xi < i32(lp.width) {
                s += gauss(t) * dmap_in[k * n + row + u32(xi)];
            }
        }
        blur_out[k * n + p] = s;
    }
}

@compute @workgroup_size(256)
fn ssim_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, LOSS_WG);
    let n = pixel_count();
    if p >= n { return; }
    let x = p % lp.width;
    let y = i32(p / lp.width);
    let b_mx = vblur3(0u, n, x, y);
    let b_exx = vblur3(1u, n, x, y);
    let b_exy = vblur3(2u, n, x, y);
    let pred = pred_rgb(p);
    let xv = clamp(pred, vec3<f32>(0.0), vec3<f32>(1.0));
    let yv = target_rgb(p);
    let w = pixel_weight(p);
    let dssim = b_mx + 2.0 * xv * b_exx + yv * b_exy; // Σ_p pw(p)·∂S(p)/∂x(q)
    let g = lp.scale * ((1.0 - lp.lambda) * w * sign(xv - yv) - lp.lambda * dssim);
    // clamp passes the gradient on [0, 1] inclusive (PyTorch); NaN gets none.
    let inside = (pred >= vec3<f32>(0.0)) & (pred <= vec3<f32>(1.0));
    let gc = select(vec3<f32>(0.0), g, inside);
    let base = p * lp.grad_stride + lp.grad_offset;
    loss_grad[base] += gc.x;
    loss_grad[base + 1u] += gc.y;
    loss_grad[base + 2u] += gc.z;
}

// PyTorch's clamped log (also for v ≤ 0, where WGSL's log has no defined value).
fn clamped_log(v: f32) -> f32 {
    return select(max(log(v), BCE_LOG_MIN), BCE_LOG_MIN, v <= 0.0);
}

@compute @workgroup_size(256)
fn bce(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
       @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let group = linear_index(wid, nwg, 1u);
    if group >= lp.num_partials { return; }
    let p = linear_index(gid, nwg, LOSS_WG);
    var sums = vec2<f32>(0.0);
    if p < pixel_count() {
        let a = loss_pred[p * lp.pred_stride + lp.pred_offset];
        let m = loss_target[p * lp.target_stride + lp.target_offset];
        sums.x = -(m * clamped_log(a) + (1.0 - m) * clamped_log(1.0 - a));
        // PyTorch's backward: (a − m) / max(a·(1 − a), 1e-12).
        loss_grad[p * lp.grad_stride + lp.grad_offset] += lp.scale * ((a - m) / max((1.0 - a) * a, BCE_EPS));
    }
    let total = workgroup_sum2(lid, sums);
    if lid == 0u {
        partials_out[group] = total;
    }
}

@compute @workgroup_size(256)
fn loss_reduce(@builtin(local_invocation_index) lid: u32) {
    var s = vec2<f32>(0.0);
    for (var i = lid; i < lp.num_partials; i += LOSS_WG) {
        s += partials_in[i];
    }
    let total = workgroup_sum2(lid, s);
    if lid == 0u {
        loss_terms[0] = total.x / lp.denominator;
        if lp.num_terms > 1u {
            loss_terms[1] = total.y / lp.denominator;
        }
    }
}
