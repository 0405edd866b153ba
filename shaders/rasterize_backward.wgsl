// rasterize_backward.wgsl — placeholder
