// project.wgsl — placeholder
