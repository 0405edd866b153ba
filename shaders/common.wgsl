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
