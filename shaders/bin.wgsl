// bin.wgsl — placeholder
