// adam.wgsl — one bias-corrected Adam step in place (composed after common.wgsl by gpu/shaders.rs).
// Mirrored by train::adam (Rust) and reference::adam (f64 oracle). PyTorch's single-tensor Adam,
// no weight decay, no amsgrad:
//   m ← m + (1 − β1)·(g − m)            (torch.lerp)
//   v ← β2·v + (1 − β2)·g²
//   param ← param − step_size · m / (√v / √(1 − β2ᵗ) + ε),   step_size = lr / (1 − β1ᵗ)
// An element whose g, m and v are all exactly 0 (a fresh Gaussian that got no gradient) is left
// untouched. One invocation per element, 1D dispatch folded into 2D past 65535 workgroups.

const ADAM_WG: u32 = 256u;

// Mirrored by train::adam::AdamBlock; bias corrections are computed on the host in f64.
struct AdamBlock {
    n: u32,
    step_size: f32,          // lr / (1 − β1ᵗ)
    bias_correction2_sqrt: f32, // √(1 − β2ᵗ)
    eps: f32,
    beta2: f32,
    one_minus_beta1: f32,
    one_minus_beta2: f32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> adam: AdamBlock;
@group(0) @binding(1) var<storage, read_write> adam_param: array<f32>;
@group(0) @binding(2) var<storage, read> adam_grad: array<f32>;
@group(0) @binding(3) var<storage, read_write> adam_m: array<f32>;
@group(0) @binding(4) var<storage, read_write> adam_v: array<f32>;

@compute @workgroup_size(256)
fn adam_step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_index(gid, nwg, ADAM_WG);
    if i >= adam.n {
        return;
    }
    let g = adam_grad[i];
    var m = adam_m[i];
    var v = adam_v[i];
    if g == 0.0 && m == 0.0 && v == 0.0 {
        return;
    }
    m = m + adam.one_minus_beta1 * (g - m);
    v = adam.beta2 * v + adam.one_minus_beta2 * (g * g);
    adam_m[i] = m;
    adam_v[i] = v;
    let denom = sqrt(v) / adam.bias_correction2_sqrt + adam.eps;
    adam_param[i] = adam_param[i] - adam.step_size * (m / denom);
}
