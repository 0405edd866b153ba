// common.wgsl — constants and helpers shared by every gs2m kernel (composed in by gpu/shaders.rs).
// Method constants live here once; `render::constants` mirrors them and a test compares the two.

const TILE_SIZE: u32 = 16u;
const TILE_PIXELS: u32 = 256u;
// Alpha below this is skipped; above ALPHA_MAX it is clamped (3DGS).
const ALPHA_MIN: f32 = 0.003921569; // 1/255
const ALPHA_MAX: f32 = 0.99;
// Transmittance below which a pixel stops blending.
const T_MIN: f32 = 0.0001;
// Low-pass filter added to every 2D covariance, in px² (forward and backward alike).
const COV_BLUR: f32 = 0.3;
// Unbiased depth is only defined where the blended normal faces the ray by this much.
const DEPTH_DEN_MIN: f32 = 1e-8;
// Sort key of invisible Gaussians and padding: sorts after every finite positive depth.
const KEY_INVALID: u32 = 0xffffffffu;

// Linear invocation index of a 1D dispatch folded into 2D past 65535 workgroups.
fn linear_index(gid: vec3<u32>, nwg: vec3<u32>, wg_size: u32) -> u32 {
    return gid.x + gid.y * nwg.x * wg_size;
}

// ---- rendering -------------------------------------------------------------------------------

// Camera and frame parameters shared by every render kernel. Mirrored by render::params::RenderParams.
struct RenderParams {
    viewmat: mat4x4<f32>,        // world -> camera (OpenCV axes)
    focal: vec2<f32>,            // fx, fy (px)
    principal: vec2<f32>,        // cx, cy (px); pixel (0,0)'s centre is at (0.5, 0.5)
    image_size: vec2<u32>,       // W, H
    tile_count: vec2<u32>,       // ceil(W/16), ceil(H/16)
    background: vec3<f32>,       // composited into colour only (zero when none)
    near: f32,
    far: f32,
    num_gaussians: u32,
    sh_degree: u32,              // 0..3 when color_mode == 1
    num_coeffs: u32,             // coefficients per Gaussian in `colors` (1 for RGB)
    color_mode: u32,             // 0: plain RGB, 1: spherical harmonics
    surface_t: f32,              // > 0: the depth channel is the first surface's, where T falls to it
    _pad1: u32,
    _pad2: u32,
}

// Per-Gaussian projected record `splats` [N, 8]: mean2d.xy, conic (A, B, C), opacity, z, radius bits.
const SPLAT_STRIDE: u32 = 8u;
// Geometry channels computed by `project` [N, 7]: colour (3), camera normal (3), plane distance (1).
const GEOM_CHANNELS: u32 = 7u;

// The exponent of a splat at a pixel centre offset d = pixel - mean2d.
fn splat_power(conic: vec3<f32>, d: vec2<f32>) -> f32 {
    return -0.5 * (conic.x * d.x * d.x + conic.z * d.y * d.y) - conic.y * d.x * d.y;
}

// Below this power alpha = opacity·exp(power) < ALPHA_MIN for sure (the slack absorbs the f32
// rounding of exp and log): the rasterizers' cheap hit test, before the exact one.
fn power_floor(opacity: f32) -> f32 {
    return log(ALPHA_MIN / opacity) - 1e-3;
}

// Tile rectangle [x0, y0, x1, y1) touched by a splat: shared by counting and emission, so both
// agree by construction (same function, same stored inputs).
fn tile_rect(mean2d: vec2<f32>, radius: f32, tiles: vec2<u32>) -> vec4<u32> {
    let t = f32(TILE_SIZE);
    let lo = clamp(floor((mean2d - vec2<f32>(radius)) / t), vec2<f32>(0.0), vec2<f32>(tiles));
    let hi = clamp(floor((mean2d + vec2<f32>(radius)) / t) + 1.0, vec2<f32>(0.0), vec2<f32>(tiles));
    return vec4<u32>(u32(lo.x), u32(lo.y), u32(hi.x), u32(hi.y));
}

// Camera ray through a pixel centre, z = 1 (unbiased depth divides by its dot with the normal).
// Slack on the tile test below (in the conic's quadratic form, ≈ 0.5 % of alpha): a tile it
// keeps although no pixel reaches ALPHA_MIN costs an idle intersection; one it dropped would
// change the image, so rounding must only ever keep.
const TILE_HIT_SLACK: f32 = 0.01;

// Whether a splat reaches alpha ≥ ALPHA_MIN at some pixel centre of tile (tx, ty): the minimum of
// q(d) = A·dx² + 2B·dx·dy + C·dy² over the rectangle of the tile's pixel centres (the mean, when
// inside; otherwise the best point of the nearest edge) against 2·ln(opacity / ALPHA_MIN). Count
// and emission call it on the same stored inputs, so they agree by construction.
fn tile_hit(mean2d: vec2<f32>, conic: vec3<f32>, opacity: f32, tile: vec2<u32>) -> bool {
    let lo = vec2<f32>(tile * TILE_SIZE) + 0.5 - mean2d;
    return rect_hit(lo, lo + f32(TILE_SIZE - 1u), conic, opacity);
}

// The same test over the pixel centres in [lo, hi] (offsets from the splat's mean).
fn rect_hit(lo: vec2<f32>, hi: vec2<f32>, conic: vec3<f32>, opacity: f32) -> bool {
    let thr = 2.0 * log(opacity / ALPHA_MIN) + TILE_HIT_SLACK;
    if all(lo <= vec2<f32>(0.0)) && all(hi >= vec2<f32>(0.0)) {
        return thr >= 0.0;
    }
    var q = 1e30;
    for (var e = 0u; e < 2u; e++) {
        let x = select(lo.x, hi.x, e == 1u);
        let y = clamp(-conic.y * x / conic.z, lo.y, hi.y);
        q = min(q, conic.x * x * x + 2.0 * conic.y * x * y + conic.z * y * y);
        let y2 = select(lo.y, hi.y, e == 1u);
        let x2 = clamp(-conic.y * y2 / conic.x, lo.x, hi.x);
        q = min(q, conic.x * x2 * x2 + 2.0 * conic.y * x2 * y2 + conic.z * y2 * y2);
    }
    return q <= thr;
}

// The tile's 8 blocks of 8×4 pixels (two across, four down) a splat may reach, as bits
// (`rect_hit`): both rasterizers test a block's pixels only against the splats whose bit it has.
fn block_mask(origin: vec2<u32>, mean2d: vec2<f32>, conic: vec3<f32>, opacity: f32) -> u32 {
    var blocks = 0u;
    for (var b = 0u; b < 8u; b++) {
        let lo = vec2<f32>(origin + vec2<u32>(8u * (b % 2u), 4u * (b / 2u))) + 0.5 - mean2d;
        blocks |= select(0u, 1u << b, rect_hit(lo, lo + vec2<f32>(7.0, 3.0), conic, opacity));
    }
    return blocks;
}

// The block (above) of an invocation that owns 4 consecutive rows of column lid % 16 from row
// 4·(lid / 16) of its tile: invocations 8j..8j+7 share block j.
fn block_of(lid: u32) -> u32 {
    return (lid % TILE_SIZE) / 8u + 2u * (lid / TILE_SIZE);
}

fn pixel_ray(params: RenderParams, pixel: vec2<u32>) -> vec3<f32> {
    let p = (vec2<f32>(pixel) + 0.5 - params.principal) / params.focal;
    return vec3<f32>(p, 1.0);
}
// Per-Gaussian gradient record `v_splats` [N, 15]: mean2d (2), conic (3), opacity, |mean2d| sums (2),
// geometry channels (7). Per-intersection partials use the same layout followed by the features.
const V_SPLAT_STRIDE: u32 = 15u;
