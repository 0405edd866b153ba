// What the per-pixel kernels' parameter blocks share, composed ahead of their families
// (geometry, smoothness, roughness, multiview, shade): a view into an image buffer and a pinhole
// camera. Their Rust twins are `loss::MapView` and `loss::PixelCamera`.

// Pixel p's channel c of a `[H, W, stride]` buffer is at p · stride + offset + c.
struct MapView {
    stride: u32,
    offset: u32,
}

struct PixelCamera {
    rot: array<vec4<f32>, 3>,   // rows of R (world → camera), xyz
    focal: vec2<f32>,
    principal: vec2<f32>,       // pixel (0,0)'s centre is at (0.5, 0.5)
    width: u32,
    height: u32,
    _pad: vec2<u32>,
}
