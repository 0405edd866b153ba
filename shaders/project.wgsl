// project.wgsl — per-Gaussian EWA projection (`project`) and its gradient (`project_backward`).
// Spec: crates/gs2m-core/src/reference/project.rs computes the same function in f64.

@group(0) @binding(0) var<storage, read> params: RenderParams;
@group(0) @binding(1) var<storage, read> means: array<f32>;      // [N, 3]
@group(0) @binding(2) var<storage, read> quats: array<f32>;      // [N, 4] w, x, y, z (any norm)
@group(0) @binding(3) var<storage, read> scales: array<f32>;     // [N, 3] linear
@group(0) @binding(4) var<storage, read> opacities: array<f32>;  // [N]
@group(0) @binding(5) var<storage, read> colors: array<f32>;     // [N, K, 3] RGB (K = 1) or SH
@group(0) @binding(6) var<storage, read_write> splats: array<f32>;    // [N, SPLAT_STRIDE]
@group(0) @binding(7) var<storage, read_write> channels: array<f32>;  // [N, GEOM_CHANNELS]
@group(0) @binding(8) var<storage, read> v_splats: array<f32>;        // [N, V_SPLAT_STRIDE]
@group(0) @binding(9) var<storage, read_write> v_geom: array<f32>;    // [N, 11] means, quats, scales, opacity
@group(0) @binding(10) var<storage, read_write> v_colors: array<f32>; // [N, K, 3]

const SH_C0: f32 = 0.28209479177387814;
const SH_C1: f32 = 0.4886025119029199;
const SH_C2 = array<f32, 5>(1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396);
const SH_C3 = array<f32, 7>(-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658, 1.445305721320277, -0.5900435899266435);

fn load3(i: u32, a: u32) -> vec3<f32> {
    switch a {
        case 0u: { return vec3<f32>(means[3u * i], means[3u * i + 1u], means[3u * i + 2u]); }
        default: { return vec3<f32>(scales[3u * i], scales[3u * i + 1u], scales[3u * i + 2u]); }
    }
}

fn quat_to_rotmat(q: vec4<f32>) -> mat3x3<f32> {
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    // Columns of R (WGSL matrices are column-major).
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

fn sh_basis(d: vec3<f32>, k: u32) -> f32 {
    let x = d.x; let y = d.y; let z = d.z;
    switch k {
        case 0u: { return SH_C0; }
        case 1u: { return -SH_C1 * y; }
        case 2u: { return SH_C1 * z; }
        case 3u: { return -SH_C1 * x; }
        case 4u: { return SH_C2[0] * x * y; }
        case 5u: { return SH_C2[1] * y * z; }
        case 6u: { return SH_C2[2] * (2.0 * z * z - x * x - y * y); }
        case 7u: { return SH_C2[3] * x * z; }
        case 8u: { return SH_C2[4] * (x * x - y * y); }
        case 9u: { return SH_C3[0] * y * (3.0 * x * x - y * y); }
        case 10u: { return SH_C3[1] * x * y * z; }
        case 11u: { return SH_C3[2] * y * (4.0 * z * z - x * x - y * y); }
        case 12u: { return SH_C3[3] * z * (2.0 * z * z - 3.0 * x * x - 3.0 * y * y); }
        case 13u: { return SH_C3[4] * x * (4.0 * z * z - x * x - y * y); }
        case 14u: { return SH_C3[5] * z * (x * x - y * y); }
        default: { return SH_C3[6] * x * (x * x - 3.0 * y * y); }
    }
}

// d Y_k / d dir, with dir treated as a free 3-vector.
fn sh_basis_grad(d: vec3<f32>, k: u32) -> vec3<f32> {
    let x = d.x; let y = d.y; let z = d.z;
    switch k {
        case 0u: { return vec3<f32>(0.0); }
        case 1u: { return vec3<f32>(0.0, -SH_C1, 0.0); }
        case 2u: { return vec3<f32>(0.0, 0.0, SH_C1); }
        case 3u: { return vec3<f32>(-SH_C1, 0.0, 0.0); }
        case 4u: { return SH_C2[0] * vec3<f32>(y, x, 0.0); }
        case 5u: { return SH_C2[1] * vec3<f32>(0.0, z, y); }
        case 6u: { return SH_C2[2] * vec3<f32>(-2.0 * x, -2.0 * y, 4.0 * z); }
        case 7u: { return SH_C2[3] * vec3<f32>(z, 0.0, x); }
        case 8u: { return SH_C2[4] * vec3<f32>(2.0 * x, -2.0 * y, 0.0); }
        case 9u: { return SH_C3[0] * vec3<f32>(6.0 * x * y, 3.0 * x * x - 3.0 * y * y, 0.0); }
        case 10u: { return SH_C3[1] * vec3<f32>(y * z, x * z, x * y); }
        case 11u: { return SH_C3[2] * vec3<f32>(-2.0 * x * y, 4.0 * z * z - x * x - 3.0 * y * y, 8.0 * y * z); }
        case 12u: { return SH_C3[3] * vec3<f32>(-6.0 * x * z, -6.0 * y * z, 6.0 * z * z - 3.0 * x * x - 3.0 * y * y); }
        case 13u: { return SH_C3[4] * vec3<f32>(4.0 * z * z - 3.0 * x * x - y * y, -2.0 * x * y, 8.0 * x * z); }
        case 14u: { return SH_C3[5] * vec3<f32>(2.0 * x * z, -2.0 * y * z, x * x - y * y); }
        default: { return SH_C3[6] * vec3<f32>(3.0 * x * x - 3.0 * y * y, -6.0 * x * y, 0.0); }
    }
}

fn color_coeff(i: u32, k: u32) -> vec3<f32> {
    let o = 3u * (i * params.num_coeffs + k);
    return vec3<f32>(colors[o], colors[o + 1u], colors[o + 2u]);
}

// Everything the forward computes for one Gaussian, recomputed by the backward.
struct Projection {
    visible: bool,
    p: vec3<f32>,            // camera-space mean
    rot: mat3x3<f32>,        // rotation of the normalised quaternion
    qn: vec4<f32>,           // normalised quaternion
    s: vec3<f32>,
    cov_cam: mat3x3<f32>,    // camera-space 3D covariance
    jac: mat3x2<f32>,        // 2x3 projection Jacobian (3 columns of vec2)
    clamped: vec2<bool>,     // u, v clamped in the Jacobian
    uv_c: vec2<f32>,         // clamped u, v
    cov2d: vec3<f32>,        // a, b, c (blur included)
    det: f32,
    mean2d: vec2<f32>,
    radius: f32,
    normal_sign: f32,
    axis: u32,               // index of the smallest scale
    cam_center: vec3<f32>,
}

fn view_rot() -> mat3x3<f32> {
    return mat3x3<f32>(params.viewmat[0].xyz, params.viewmat[1].xyz, params.viewmat[2].xyz);
}

fn camera_center() -> vec3<f32> {
    return -(transpose(view_rot()) * params.viewmat[3].xyz);
}

fn is_finite3(v: vec3<f32>) -> bool {
    // Written as range checks so NaN fails them even under fast-math folding of x == x.
    return all(abs(v) < vec3<f32>(3.0e38));
}

fn project_one(i: u32) -> Projection {
    var pr: Projection;
    pr.visible = false;
    let mean = load3(i, 0u);
    let w = view_rot();
    pr.p = w * mean + params.viewmat[3].xyz;
    let q = vec4<f32>(quats[4u * i], quats[4u * i + 1u], quats[4u * i + 2u], quats[4u * i + 3u]);
    let opacity = opacities[i];
    let qlen = length(q);
    // Positive guards, so NaN inputs are culled.
    if !(pr.p.z > params.near && pr.p.z < params.far && opacity >= ALPHA_MIN && qlen > 0.0 && is_finite3(mean)) {
        return pr;
    }
    pr.qn = q / qlen;
    pr.rot = quat_to_rotmat(pr.qn);
    pr.s = load3(i, 1u);
    let m = mat3x3<f32>(pr.rot[0] * pr.s.x, pr.rot[1] * pr.s.y, pr.rot[2] * pr.s.z);
    pr.cov_cam = w * (m * transpose(m)) * transpose(w);
    let f = params.focal;
    let c = params.principal;
    let size = vec2<f32>(params.image_size);
    let lim_pos = (size - c) / f + 0.3 * size / f;
    let lim_neg = c / f + 0.3 * size / f;
    let uv = pr.p.xy / pr.p.z;
    pr.uv_c = clamp(uv, -lim_neg, lim_pos);
    pr.clamped = (uv < -lim_neg) | (uv > lim_pos);
    let z = pr.p.z;
    pr.jac = mat3x2<f32>(vec2<f32>(f.x / z, 0.0), vec2<f32>(0.0, f.y / z), -f * pr.uv_c / z);
    let cov2 = pr.jac * pr.cov_cam * transpose(pr.jac);
    pr.cov2d = vec3<f32>(cov2[0][0] + COV_BLUR, cov2[0][1], cov2[1][1] + COV_BLUR);
    pr.det = pr.cov2d.x * pr.cov2d.z - pr.cov2d.y * pr.cov2d.y;
    if !(pr.det > 0.0) {
        return pr;
    }
    pr.mean2d = f * uv + c;
    let mid = 0.5 * (pr.cov2d.x + pr.cov2d.z);
    let lambda = mid + sqrt(max(0.1, mid * mid - pr.det));
    pr.radius = ceil(3.0 * sqrt(lambda));
    let rect = tile_rect(pr.mean2d, pr.radius, params.tile_count);
    if (rect.z - rect.x) * (rect.w - rect.y) == 0u || !(abs(pr.mean2d.x) < 1e30 && abs(pr.mean2d.y) < 1e30) {
        return pr;
    }
    pr.cam_center = camera_center();
    pr.axis = select(select(2u, 1u, pr.s.y <= pr.s.z), 0u, pr.s.x <= pr.s.y && pr.s.x <= pr.s.z);
    pr.normal_sign = select(1.0, -1.0, dot(pr.rot[pr.axis], pr.cam_center - mean) < 0.0);
    pr.visible = true;
    return pr;
}

@compute @workgroup_size(128)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= params.num_gaussians {
        return;
    }
    let pr = project_one(i);
    let o = SPLAT_STRIDE * i;
    if !pr.visible {
        for (var k = 0u; k < SPLAT_STRIDE; k++) {
            splats[o + k] = 0.0;
        }
        for (var k = 0u; k < GEOM_CHANNELS; k++) {
            channels[GEOM_CHANNELS * i + k] = 0.0;
        }
        return;
    }
    let inv = vec3<f32>(pr.cov2d.z, -pr.cov2d.y, pr.cov2d.x) / pr.det;
    splats[o] = pr.mean2d.x;
    splats[o + 1u] = pr.mean2d.y;
    splats[o + 2u] = inv.x;
    splats[o + 3u] = inv.y;
    splats[o + 4u] = inv.z;
    splats[o + 5u] = opacities[i];
    splats[o + 6u] = pr.p.z;
    splats[o + 7u] = pr.radius;

    let mean = load3(i, 0u);
    var col: vec3<f32>;
    if params.color_mode == 0u {
        col = color_coeff(i, 0u);
    } else {
        let dir = normalize(mean - pr.cam_center);
        col = vec3<f32>(0.5);
        let n = (params.sh_degree + 1u) * (params.sh_degree + 1u);
        for (var k = 0u; k < n; k++) {
            col += sh_basis(dir, k) * color_coeff(i, k);
        }
        col = max(col, vec3<f32>(0.0));
    }
    let normal = pr.normal_sign * pr.rot[pr.axis];
    let n_cam = view_rot() * normal;
    let distance = dot(normal, pr.cam_center - mean);
    let c = GEOM_CHANNELS * i;
    channels[c] = col.x;
    channels[c + 1u] = col.y;
    channels[c + 2u] = col.z;
    channels[c + 3u] = n_cam.x;
    channels[c + 4u] = n_cam.y;
    channels[c + 5u] = n_cam.z;
    channels[c + 6u] = distance;
}

// Gradient of L through R(q̂) = quat_to_rotmat(q̂): g is dL/dR (column-major like R).
fn rotmat_vjp(q: vec4<f32>, g: mat3x3<f32>) -> vec4<f32> {
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    // g[c][r] = dL/dR[r][c]
    let g00 = g[0][0]; let g01 = g[1][0]; let g02 = g[2][0];
    let g10 = g[0][1]; let g11 = g[1][1]; let g12 = g[2][1];
    let g20 = g[0][2]; let g21 = g[1][2]; let g22 = g[2][2];
    return 2.0 * vec4<f32>(
        -z * g01 + y * g02 + z * g10 - x * g12 - y * g20 + x * g21,
        y * g01 + z * g02 + y * g10 - 2.0 * x * g11 - w * g12 + z * g20 + w * g21 - 2.0 * x * g22,
        -2.0 * y * g00 + x * g01 + w * g02 + x * g10 + z * g12 - w * g20 + z * g21 - 2.0 * y * g22,
        -2.0 * z * g00 - w * g01 + x * g02 + w * g10 - 2.0 * z * g11 + y * g12 + x * g20 + y * g21,
    );
}

@compute @workgroup_size(128)
fn project_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, 128u);
    if i >= params.num_gaussians {
        return;
    }
    let pr = project_one(i);
    let go = 11u * i;
    let nco = 3u * params.num_coeffs * i;
    for (var k = 0u; k < 3u * params.num_coeffs; k++) {
        v_colors[nco + k] = 0.0;
    }
    if !pr.visible {
        for (var k = 0u; k < 11u; k++) {
            v_geom[go + k] = 0.0;
        }
        return;
    }
    let vo = V_SPLAT_STRIDE * i;
    let v_mean2d = vec2<f32>(v_splats[vo], v_splats[vo + 1u]);
    let v_conic = vec3<f32>(v_splats[vo + 2u], v_splats[vo + 3u], v_splats[vo + 4u]);
    let v_opacity = v_splats[vo + 5u];
    let v_col = vec3<f32>(v_splats[vo + 8u], v_splats[vo + 9u], v_splats[vo + 10u]);
    let v_ncam = vec3<f32>(v_splats[vo + 11u], v_splats[vo + 12u], v_splats[vo + 13u]);
    let v_dist = v_splats[vo + 14u];

    let mean = load3(i, 0u);
    let w = view_rot();
    var v_mean = vec3<f32>(0.0);
    var v_rot = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));

    // Colour.
    if params.color_mode == 0u {
        v_colors[nco] = v_col.x;
        v_colors[nco + 1u] = v_col.y;
        v_colors[nco + 2u] = v_col.z;
    } else {
        let delta = mean - pr.cam_center;
        let dir = normalize(delta);
        let n = (params.sh_degree + 1u) * (params.sh_degree + 1u);
        var raw = vec3<f32>(0.5);
        for (var k = 0u; k < n; k++) {
            raw += sh_basis(dir, k) * color_coeff(i, k);
        }
        let v_raw = select(v_col, vec3<f32>(0.0), raw < vec3<f32>(0.0));
        var v_dir = vec3<f32>(0.0);
        for (var k = 0u; k < n; k++) {
            let b = sh_basis(dir, k);
            let o = nco + 3u * k;
            v_colors[o] = b * v_raw.x;
            v_colors[o + 1u] = b * v_raw.y;
            v_colors[o + 2u] = b * v_raw.z;
            v_dir += dot(color_coeff(i, k), v_raw) * sh_basis_grad(dir, k);
        }
        v_mean += (v_dir - dir * dot(dir, v_dir)) / length(delta);
    }

    // Normal and plane distance: n = sign * R[:, axis], n_cam = W n, d = n . (C - mean).
    let normal = pr.normal_sign * pr.rot[pr.axis];
    let v_normal = transpose(w) * v_ncam + v_dist * (pr.cam_center - mean);
    v_mean -= v_dist * normal;
    v_rot[pr.axis] += pr.normal_sign * v_normal;

    // conic = inverse(cov2d): dL/dcov = -M G M with G the symmetric gradient of the conic matrix.
    let inv = mat2x2<f32>(vec2<f32>(pr.cov2d.z, -pr.cov2d.y), vec2<f32>(-pr.cov2d.y, pr.cov2d.x)) * (1.0 / pr.det);
    let g_conic = mat2x2<f32>(vec2<f32>(v_conic.x, 0.5 * v_conic.y), vec2<f32>(0.5 * v_conic.y, v_conic.z));
    let v_cov2 = (inv * g_conic * inv) * -1.0;
    // cov2 = J Σc Jᵀ (+ blur): dJ = 2 v_cov2 J Σc, dΣc = Jᵀ v_cov2 J.
    let v_jac = 2.0 * v_cov2 * pr.jac * pr.cov_cam;
    let v_covc = transpose(pr.jac) * v_cov2 * pr.jac;
    // Σc = W Σ3 Wᵀ, Σ3 = M Mᵀ with M = R S.
    let v_cov3 = transpose(w) * v_covc * w;
    let m = mat3x3<f32>(pr.rot[0] * pr.s.x, pr.rot[1] * pr.s.y, pr.rot[2] * pr.s.z);
    let v_m = 2.0 * v_cov3 * m;
    v_rot += mat3x3<f32>(v_m[0] * pr.s.x, v_m[1] * pr.s.y, v_m[2] * pr.s.z);
    let v_scale = vec3<f32>(dot(pr.rot[0], v_m[0]), dot(pr.rot[1], v_m[1]), dot(pr.rot[2], v_m[2]));

    // Camera-space mean: from mean2d and from J (J[c][r]: column c, row r).
    let f = params.focal;
    let z = pr.p.z;
    var v_p = vec3<f32>(v_mean2d * f / z, -dot(v_mean2d * f, pr.p.xy) / (z * z));
    v_p.z += -(v_jac[0][0] * f.x + v_jac[1][1] * f.y) / (z * z);
    // J[2] = -f * uv_c / z, where uv_c = p.xy / z unless clamped.
    for (var r = 0u; r < 2u; r++) {
        let g = v_jac[2][r];
        if pr.clamped[r] {
            v_p.z += g * f[r] * pr.uv_c[r] / (z * z);
        } else {
            v_p[r] += -g * f[r] / (z * z);
            v_p.z += 2.0 * g * f[r] * pr.p[r] / (z * z * z);
        }
    }
    v_mean += transpose(w) * v_p;

    // Through the quaternion normalisation.
    let v_qn = rotmat_vjp(pr.qn, v_rot);
    let qlen = length(vec4<f32>(quats[4u * i], quats[4u * i + 1u], quats[4u * i + 2u], quats[4u * i + 3u]));
    let v_q = (v_qn - pr.qn * dot(pr.qn, v_qn)) / qlen;

    v_geom[go] = v_mean.x;
    v_geom[go + 1u] = v_mean.y;
    v_geom[go + 2u] = v_mean.z;
    v_geom[go + 3u] = v_q.x;
    v_geom[go + 4u] = v_q.y;
    v_geom[go + 5u] = v_q.z;
    v_geom[go + 6u] = v_q.w;
    v_geom[go + 7u] = v_scale.x;
    v_geom[go + 8u] = v_scale.y;
    v_geom[go + 9u] = v_scale.z;
    v_geom[go + 10u] = v_opacity;
}
