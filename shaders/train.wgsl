// train.wgsl — the trainer's elementwise kernels: parameter activations and the way back,
// densification statistics, and target compositing. One invocation per Gaussian (or pixel).
//
// Raw parameters (what Adam updates): means, quats, log_scales, logits (opacity), sh_dc [N, 3],
// sh_rest [N, REST, 3], albedo [N, 3], roughness [N], metallic [N]. The renderer reads linear
// scales, opacities in [0, 1], colors [N, K, 3] with K = REST + 1 (DC first) and features [N, F] =
// sigmoid(albedo), sigmoid(roughness) and, with F = 5 (a learned metallic), sigmoid(metallic).

struct TrainParams {
    num_gaussians: u32,
    num_rest: u32,        // SH coefficients beyond DC per Gaussian
    width: u32,
    height: u32,
    background: vec3<f32>,
    num_pixels: u32,
    num_features: u32,    // F of the material features: 4, or 5 with a learned metallic
    _p0: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<storage, read> tp: TrainParams;
@group(0) @binding(1) var<storage, read> log_scales: array<f32>;   // [N, 3]
@group(0) @binding(2) var<storage, read> logits: array<f32>;       // [N]
@group(0) @binding(3) var<storage, read> sh_dc: array<f32>;        // [N, 3]
@group(0) @binding(4) var<storage, read> sh_rest: array<f32>;      // [N, REST, 3]
@group(0) @binding(5) var<storage, read_write> scales: array<f32>;    // [N, 3]
@group(0) @binding(6) var<storage, read_write> opacities: array<f32>; // [N]
@group(0) @binding(7) var<storage, read_write> colors: array<f32>;    // [N, REST + 1, 3]

@group(0) @binding(8) var<storage, read> v_geom: array<f32>;          // [N, 11] from project_backward
@group(0) @binding(9) var<storage, read> scales_in: array<f32>;       // = scales
@group(0) @binding(10) var<storage, read> opacities_in: array<f32>;   // = opacities
@group(0) @binding(11) var<storage, read_write> g_means: array<f32>;
@group(0) @binding(12) var<storage, read_write> g_quats: array<f32>;
@group(0) @binding(13) var<storage, read_write> g_log_scales: array<f32>;
@group(0) @binding(14) var<storage, read_write> g_logits: array<f32>;

@group(0) @binding(15) var<storage, read> v_colors: array<f32>;       // [N, REST + 1, 3]
@group(0) @binding(16) var<storage, read_write> g_sh_dc: array<f32>;
@group(0) @binding(17) var<storage, read_write> g_sh_rest: array<f32>;

@group(0) @binding(18) var<storage, read> v_splats: array<f32>;       // [N, V_SPLAT_STRIDE]
@group(0) @binding(19) var<storage, read> splats: array<f32>;         // [N, SPLAT_STRIDE]
@group(0) @binding(20) var<storage, read_write> stats: array<f32>;    // [N, 4]

@group(0) @binding(21) var<storage, read> image: array<f32>;          // [P, 3] premultiplied by the mask
@group(0) @binding(22) var<storage, read> mask: array<f32>;           // [P]
@group(0) @binding(23) var<storage, read_write> target_image: array<f32>; // [P, 3]

@group(0) @binding(24) var<storage, read> albedo: array<f32>;          // [N, 3] logits
@group(0) @binding(25) var<storage, read> roughness: array<f32>;       // [N] logits
@group(0) @binding(26) var<storage, read_write> features: array<f32>;  // [N, F]
@group(0) @binding(27) var<storage, read> v_features: array<f32>;      // [N, F] from the rasterizer
@group(0) @binding(28) var<storage, read> features_in: array<f32>;     // = features
@group(0) @binding(29) var<storage, read_write> g_albedo: array<f32>;
@group(0) @binding(30) var<storage, read_write> g_roughness: array<f32>;
@group(0) @binding(31) var<storage, read> metallic: array<f32>;        // [N] logits
@group(0) @binding(32) var<storage, read_write> g_metallic: array<f32>;

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

@compute @workgroup_size(128)
fn activate(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= tp.num_gaussians {
        return;
    }
    for (var k = 0u; k < 3u; k++) {
        scales[3u * i + k] = exp(log_scales[3u * i + k]);
    }
    opacities[i] = sigmoid(logits[i]);
    let stride = 3u * (tp.num_rest + 1u);
    for (var c = 0u; c < 3u; c++) {
        colors[stride * i + c] = sh_dc[3u * i + c];
    }
    for (var k = 0u; k < 3u * tp.num_rest; k++) {
        colors[stride * i + 3u + k] = sh_rest[3u * tp.num_rest * i + k];
    }
}

@compute @workgroup_size(128)
fn activate_materials(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= tp.num_gaussians {
        return;
    }
    let f = tp.num_features;
    for (var c = 0u; c < 3u; c++) {
        features[f * i + c] = sigmoid(albedo[3u * i + c]);
    }
    features[f * i + 3u] = sigmoid(roughness[i]);
    if f > 4u {
        features[f * i + 4u] = sigmoid(metallic[i]);
    }
}

// Chains the renderer's gradients through the activations: d/dlog s = s·d/ds, d/dlogit = o(1−o)·d/do.
// Gradients ACCUMULATE (the trainer clears them once per iteration): a step may back-propagate
// several renders (the reference view and its multi-view neighbour).
@compute @workgroup_size(128)
fn split_geom_grads(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= tp.num_gaussians {
        return;
    }
    let g = 11u * i;
    for (var k = 0u; k < 3u; k++) {
        g_means[3u * i + k] += v_geom[g + k];
        g_log_scales[3u * i + k] += v_geom[g + 7u + k] * scales_in[3u * i + k];
    }
    for (var k = 0u; k < 4u; k++) {
        g_quats[4u * i + k] += v_geom[g + 3u + k];
    }
    let o = opacities_in[i];
    g_logits[i] += v_geom[g + 10u] * o * (1.0 - o);
}

@compute @workgroup_size(128)
fn split_color_grads(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= tp.num_gaussians {
        return;
    }
    let stride = 3u * (tp.num_rest + 1u);
    for (var c = 0u; c < 3u; c++) {
        g_sh_dc[3u * i + c] += v_colors[stride * i + c];
    }
    for (var k = 0u; k < 3u * tp.num_rest; k++) {
        g_sh_rest[3u * tp.num_rest * i + k] += v_colors[stride * i + 3u + k];
    }
}

// d/dlogit = f(1 − f)·d/df for the F material features.
@compute @workgroup_size(128)
fn split_material_grads(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= tp.num_gaussians {
        return;
    }
    let nf = tp.num_features;
    for (var c = 0u; c < nf; c++) {
        let f = features_in[nf * i + c];
        let g = v_features[nf * i + c] * f * (1.0 - f);
        if c < 3u {
            g_albedo[3u * i + c] += g;
        } else if c == 3u {
            g_roughness[i] += g;
        } else {
            g_metallic[i] += g;
        }
    }
}

// Densification statistics of one view (3DGS/AbsGS): the screen-space mean gradient in NDC units
// (pixels × size/2), its per-pixel absolute version, the visibility count and the max radius.
@compute @workgroup_size(128)
fn accumulate_stats(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= tp.num_gaussians {
        return;
    }
    let radius = splats[SPLAT_STRIDE * i + 7u];
    if radius <= 0.0 {
        return;
    }
    let half = 0.5 * vec2<f32>(f32(tp.width), f32(tp.height));
    let v = V_SPLAT_STRIDE * i;
    let grad = vec2<f32>(v_splats[v], v_splats[v + 1u]) * half;
    let grad_abs = vec2<f32>(v_splats[v + 6u], v_splats[v + 7u]) * half;
    stats[4u * i] += length(grad);
    stats[4u * i + 1u] += length(grad_abs);
    stats[4u * i + 2u] += 1.0;
    stats[4u * i + 3u] = max(stats[4u * i + 3u], radius);
}

// The training target under a background: image (premultiplied) + (1 − mask)·background.
@compute @workgroup_size(128)
fn composite_target(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_index(gid, nwg, 128u);
    if p >= tp.num_pixels {
        return;
    }
    let rest = 1.0 - mask[p];
    for (var c = 0u; c < 3u; c++) {
        target_image[3u * p + c] = image[3u * p + c] + rest * tp.background[c];
    }
}
