// brdf_lut.wgsl — the split-sum DFG lookup table (method §4.3), generated at start-up (composed
// after common.wgsl by gpu/shaders.rs; LUT_SAMPLES from the composer). Mirrored by
// shading::brdf_lut (Rust) and reference::shading::brdf_lut_texel (f64, same Hammersley set).
//
// Layout [256 rows = roughness r][256 columns = NoV][2 = (A, B)], texel centres r = (i + 0.5)/256,
// NoV = (j + 0.5)/256. α = r², V = (√(1 − NoV²), 0, NoV), H from GGX importance sampling of the
// Hammersley point (s/N, radical_inverse(s)): φ = 2π s/N, cos θh = √((1 − u)/(1 + (α² − 1)u)).
// L = 2(V·H)H − V, samples with N·L ≤ 0 count as 0; Vis = height-correlated Smith,
// Gv = Vis·4·NoL·VoH/NoH, Fc = (1 − VoH)⁵, A = mean((1 − Fc)·Gv), B = mean(Fc·Gv).

const LUT_RES: u32 = 256u;
const LUT_WG: u32 = 256u;

@group(0) @binding(0) var<storage, read_write> lut_out: array<f32>;

fn radical_inverse(i: u32) -> f32 {
    return f32(reverseBits(i)) * 2.3283064365386963e-10;
}

@compute @workgroup_size(256)
fn brdf_lut(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = linear_index(gid, nwg, LUT_WG);
    if t >= LUT_RES * LUT_RES { return; }
    let r = (f32(t / LUT_RES) + 0.5) / f32(LUT_RES);
    let nov = (f32(t % LUT_RES) + 0.5) / f32(LUT_RES);
    let a = r * r;
    let a2 = a * a;
    let v = vec3<f32>(sqrt(1.0 - nov * nov), 0.0, nov);
    var sum = vec2<f32>(0.0);
    for (var s = 0u; s < LUT_SAMPLES; s++) {
        let phi = 6.283185307179586 * f32(s) / f32(LUT_SAMPLES);
        let u = radical_inverse(s);
        let cos_h = sqrt((1.0 - u) / (1.0 + (a2 - 1.0) * u));
        let sin_h = sqrt(max(1.0 - cos_h * cos_h, 0.0));
        let h = vec3<f32>(sin_h * cos(phi), sin_h * sin(phi), cos_h);
        let voh = dot(v, h);
        let l = 2.0 * voh * h - v;
        let nol = l.z;
        if nol > 0.0 {
            let vh = max(voh, 0.0);
            let vis = 0.5 / (nol * sqrt(nov * nov * (1.0 - a2) + a2) + nov * sqrt(nol * nol * (1.0 - a2) + a2));
            let gv = vis * 4.0 * nol * vh / cos_h;
            let fc = pow(1.0 - vh, 5.0);
            sum += vec2<f32>((1.0 - fc) * gv, fc * gv);
        }
    }
    let out = sum / f32(LUT_SAMPLES);
    lut_out[2u * t] = out.x;
    lut_out[2u * t + 1u] = out.y;
}
