// rasterize.wgsl — placeholder
