// scan.wgsl — placeholder
