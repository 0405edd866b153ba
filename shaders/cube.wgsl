// cube.wgsl — cubemap helpers shared by envmap.wgsl and shade.wgsl (gpu/shaders.rs prepends this
// file to both). Mirrored by reference::shading (f64 oracle).
//
// Layout: every map is a chain of levels, level k is [6, R_k, R_k, 3] f32 row-major (face, row y,
// column x, channel), starting at texel `lv[k].y` of its buffer. Face orientation (nvdiffrec's
// cube_to_dir = the OpenGL cube layout), u, v ∈ [−1, 1] at texel centres u = (2x + 1)/R − 1:
//   +X (1, −v, −u)  −X (−1, −v, u)  +Y (u, 1, v)  −Y (u, −1, −v)  +Z (u, −v, 1)  −Z (−u, −v, −1)
// i.e. dir = axis_f + u·eu_f + v·ev_f. Directions are in WORLD axes.

const MAX_LEVELS: u32 = 12u;
const PI: f32 = 3.14159265358979;
const KEY_NONE: u32 = 0xffffffffu;

// Mirrored by shading::envmap::EnvParams.
struct EnvParams {
    level: u32,          // the level a per-level kernel works on
    num_levels: u32,     // L specular levels (base down to 16²)
    base_res: u32,       // R_0
    diffuse_offset: u32, // first texel of the 16² irradiance map in `maps` (after the L levels)
    total_texels: u32,   // texels in `maps` (specular levels + irradiance)
    width: u32,          // equirect width (equirect kernel only)
    height: u32,
    _pad: u32,
    lv: array<vec4<u32>, MAX_LEVELS>,   // per level: R_k, first texel, first Ω entry, source level
    lobe: array<vec4<f32>, MAX_LEVELS>, // per level: cos θ_cut, α², tan of the bounding radius, roughness
}

fn face_axis(f: u32) -> vec3<f32> {
    switch f {
        case 0u: { return vec3<f32>(1.0, 0.0, 0.0); }
        case 1u: { return vec3<f32>(-1.0, 0.0, 0.0); }
        case 2u: { return vec3<f32>(0.0, 1.0, 0.0); }
        case 3u: { return vec3<f32>(0.0, -1.0, 0.0); }
        case 4u: { return vec3<f32>(0.0, 0.0, 1.0); }
        default: { return vec3<f32>(0.0, 0.0, -1.0); }
    }
}

fn face_eu(f: u32) -> vec3<f32> {
    switch f {
        case 0u: { return vec3<f32>(0.0, 0.0, -1.0); }
        case 1u: { return vec3<f32>(0.0, 0.0, 1.0); }
        case 5u: { return vec3<f32>(-1.0, 0.0, 0.0); }
        default: { return vec3<f32>(1.0, 0.0, 0.0); }
    }
}

fn face_ev(f: u32) -> vec3<f32> {
    switch f {
        case 2u: { return vec3<f32>(0.0, 0.0, 1.0); }
        case 3u: { return vec3<f32>(0.0, 0.0, -1.0); }
        default: { return vec3<f32>(0.0, -1.0, 0.0); }
    }
}

// Unit direction of texel (x, y) of face f at resolution res.
fn texel_dir(f: u32, x: u32, y: u32, res: u32) -> vec3<f32> {
    let u = (2.0 * f32(x) + 1.0) / f32(res) - 1.0;
    let v = (2.0 * f32(y) + 1.0) / f32(res) - 1.0;
    return normalize(face_axis(f) + u * face_eu(f) + v * face_ev(f));
}

// Face of a direction: the major axis (x before y before z on ties).
fn dir_face(d: vec3<f32>) -> u32 {
    let a = abs(d);
    if a.x >= a.y && a.x >= a.z {
        return select(1u, 0u, d.x >= 0.0);
    }
    if a.y >= a.z {
        return select(3u, 2u, d.y >= 0.0);
    }
    return select(5u, 4u, d.z >= 0.0);
}

// Bilinear footprint of a direction on one level (clamped to its face, no seam filtering):
// the four texel indices (relative to the level's first texel), their weights, and the
// derivatives of the continuous texel coordinate (t.x, t.y) by the direction (zero where clamped).
struct Footprint {
    idx: vec4<u32>,
    w: vec4<f32>,
    tu: vec3<f32>,
    tv: vec3<f32>,
}

fn footprint(d: vec3<f32>, res: u32) -> Footprint {
    let f = dir_face(d);
    let ax = face_axis(f);
    let pa = dot(d, ax);
    let uv = vec2<f32>(dot(d, face_eu(f)), dot(d, face_ev(f))) / pa;
    let n = f32(res);
    let traw = (uv + 1.0) * 0.5 * n - 0.5;
    let t = clamp(traw, vec2<f32>(0.0), vec2<f32>(n - 1.0));
    let i0 = min(vec2<u32>(floor(t)), vec2<u32>(res - 2u));
    let fr = t - vec2<f32>(i0);
    let base = f * res * res + i0.y * res + i0.x;
    var fp: Footprint;
    fp.idx = vec4<u32>(base, base + 1u, base + res, base + res + 1u);
    fp.w = vec4<f32>((1.0 - fr.x) * (1.0 - fr.y), fr.x * (1.0 - fr.y), (1.0 - fr.x) * fr.y, fr.x * fr.y);
    // uv = (d·eu, d·ev)/(d·ax): ∂u/∂d = (eu − u·ax)/pa; the clamp passes on the closed interval.
    let inside = (traw >= vec2<f32>(0.0)) & (traw <= vec2<f32>(n - 1.0));
    let k = 0.5 * n / pa;
    fp.tu = select(vec3<f32>(0.0), k * (face_eu(f) - uv.x * ax), inside.x);
    fp.tv = select(vec3<f32>(0.0), k * (face_ev(f) - uv.y * ax), inside.y);
    return fp;
}

// GGX normal distribution D = α² / (π ((n·h)²(α² − 1) + 1)²), n·h clamped to [0, 1].
fn ndf_ggx(alpha2: f32, cos_h: f32) -> f32 {
    let c = clamp(cos_h, 0.0, 1.0);
    let d = (c * alpha2 - c) * c + 1.0;
    return alpha2 / (d * d * PI);
}

// Specular mip level of a roughness r (method §4.4, generalised to L levels): r < 0.5 maps
// [0.04, 0.5] onto levels 0..L−2, r ≥ 0.5 maps [0.5, 1] onto L−2..L−1.
fn mip_level(r: f32, num_levels: u32) -> f32 {
    if num_levels < 2u {
        return 0.0;
    }
    let m = f32(num_levels - 2u);
    if r < 0.5 {
        return (clamp(r, 0.04, 0.5) - 0.04) / 0.46 * m;
    }
    return (clamp(r, 0.5, 1.0) - 0.5) / 0.5 + m;
}
