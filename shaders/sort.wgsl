// sort.wgsl — placeholder
