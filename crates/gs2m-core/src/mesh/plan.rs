//! What a depth fusion will do before it starts: the volume, the chunks worth integrating, and
//! the memory it takes ([`FusionPlan`]), from the views and the [`FusionOptions`].
//!
//! **Defaults.**
//! - *Depth cut-off*: twice the cameras' extent, `2 · 1.1 · max |centre − mean centre|` (GS-2M's
//!   `max_depth = 2E`, with 3DGS's camera extent E); no cut-off when there is one camera or all
//!   centres coincide. Depth beyond the cut-off counts as no depth.
//! - *Volume*: the bounding box of every back-projected valid depth pixel (unmasked, `> 0`, not
//!   beyond the cut-off), grown on every side by `1.5 · truncation + 2` voxels so the band behind
//!   the surface fits (1.5 covers the ray's slant at the image corners of a 90° view).
//! - *Voxel size* ([`default_voxel_size`]): the larger of one pixel's footprint at the median
//!   depth (finer voxels add faces and fusion time, not detail) and the longest side of the
//!   volume's box (the given bounds, or that ungrown box) / [`MAX_RESOLUTION`] (512).
//! - *Truncation*: [`DEFAULT_TRUNCATION_VOXELS`] (4) voxels, Open3D's and GS-2M's `sdf_trunc = 4v`.
//!
//! **Chunks worth integrating.** A chunk can only yield triangles if one of its voxels ends with a
//! negative TSDF, and a voxel only gets a negative observation from a pixel whose depth `d` puts it
//! between `d` and `d + truncation` along that pixel's cone. Every valid pixel therefore marks the
//! chunks that meet the box around that stretch of its ray, grown by the pixel's footprint at
//! `d + truncation` and half a voxel. This is done at the grain of [`BRICK`]³-voxel bricks, grown
//! by one more voxel (a crossing cell's other corners): only the voxels of marked bricks are
//! integrated and stored (the others read as unobserved, which changes no triangle: they are no
//! corner of a crossing cell), and marching cubes runs only over the chunks that meet a marked
//! brick.

use rayon::prelude::*;

use super::bricks::{BrickMask, Voxel, BRICK, BRICK_VOXELS};
use super::view::check_view;
use super::volume::DEFAULT_TRUNCATION_VOXELS;
use super::{invalid, ChunkRegion, DepthView, Integration, Keep, VolumeSpec};
use crate::error::{Error, Result};

/// Default chunk edge of marching cubes on the fused bricks, in voxels: small chunks skip more
/// empty space.
pub const GPU_CHUNK_SIZE: usize = 32;
/// Default budget of one batch of bricks on the device (tsdf, weight, colour, colour weight).
pub const DEFAULT_BATCH_BYTES: u64 = 192 << 20;
/// Bytes per voxel on the device: the [`Voxel`] read back and the colour weight.
pub const DEVICE_BYTES_PER_VOXEL: u64 = HOST_BYTES_PER_VOXEL + 4;
/// Bytes per fused voxel on the host: a [`Voxel`].
pub const HOST_BYTES_PER_VOXEL: u64 = std::mem::size_of::<Voxel>() as u64;
/// Bytes per pixel of the views on the device: depth `f32` and RGBA8 colour.
pub const DEVICE_BYTES_PER_PIXEL: u64 = 8;

/// Options of depth fusion; `Default` gives the documented defaults (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct FusionOptions {
    /// Voxel edge in world units; `None`: longest side of the volume / 512.
    pub voxel_size: Option<f64>,
    /// Truncation in world units; `None`: 4 voxels.
    pub truncation: Option<f64>,
    /// Depth cut-off; `None`: twice the cameras' extent; `Some(f32::INFINITY)` for none.
    pub depth_max: Option<f32>,
    /// Volume as `[min, max]` corners; `None`: the box of the back-projected depth.
    pub bounds: Option<[[f64; 3]; 2]>,
    /// Pixels without depth (masked out, 0, beyond the cut-off) observe free space up to the
    /// cut-off, instead of being skipped as Open3D does.
    pub free_space: bool,
    /// Which connected components to keep.
    pub keep: Keep,
    /// Chunk edge of marching cubes in voxels (≥ 2).
    pub chunk_size: usize,
    /// Device memory for one batch of bricks.
    pub batch_bytes: u64,
}

impl Default for FusionOptions {
    fn default() -> Self {
        Self {
            voxel_size: None,
            truncation: None,
            depth_max: None,
            bounds: None,
            free_space: false,
            keep: Keep::Largest,
            chunk_size: GPU_CHUNK_SIZE,
            batch_bytes: DEFAULT_BATCH_BYTES,
        }
    }
}

/// The volume, the chunks to integrate and the memory, decided before anything runs.
#[derive(Clone, Debug)]
pub struct FusionPlan {
    /// The voxel volume.
    pub spec: VolumeSpec,
    /// Where its voxel size comes from.
    pub voxel_rule: VoxelRule,
    /// The integration rule (cut-off, free space).
    pub rule: Integration,
    /// Chunk edge of marching cubes in voxels.
    pub chunk_size: usize,
    /// Chunks of the whole volume.
    pub total_chunks: usize,
    /// The chunks that meet a marked brick, in volume order: where marching cubes runs.
    pub chunks: Vec<ChunkRegion>,
    /// Pixels of every view together.
    pub pixels: u64,
    /// Valid depth pixels (unmasked, > 0, within the cut-off).
    pub valid_pixels: u64,
    /// The bricks worth integrating, the only ones stored; voxels elsewhere are unobserved.
    pub bricks: BrickMask,
    /// Bricks integrated per dispatch.
    pub bricks_per_batch: usize,
}

impl FusionPlan {
    /// Decides the volume and the chunks for `views` (see the module docs for every default).
    ///
    /// Errors on bad views or options, and with the empty-volume error when no valid depth pixel
    /// lies in the volume.
    pub fn new(views: &[DepthView<'_>], opts: &FusionOptions) -> Result<Self> {
        if views.is_empty() {
            return Err(Error::bad_input("views", "no view was given; fusion needs at least one depth map"));
        }
        for (i, v) in views.iter().enumerate() {
            check_view(v).map_err(|e| Error::bad_input(format!("view {i}"), e.to_string()))?;
            check_camera(v).map_err(|why| Error::bad_input(format!("view {i}"), why))?;
        }
        if opts.chunk_size < 2 {
            return Err(invalid(format!("chunk size must be at least 2 voxels, got {}", opts.chunk_size)));
        }
        for (name, value) in [("voxel size", opts.voxel_size), ("truncation", opts.truncation)] {
            if let Some(x) = value {
                if !(x.is_finite() && x > 0.0) {
                    return Err(invalid(format!("{name} must be positive and finite, got {x}")));
                }
            }
        }
        let max_depth = match opts.depth_max {
            Some(d) if d > 0.0 => d,
            Some(d) => return Err(invalid(format!("the depth cut-off must be positive, got {d}"))),
            None => default_depth_max(views),
        };
        let rule = Integration { max_depth, free_space: opts.free_space };
        let valid_pixels: u64 =
            views.par_iter().map(|v| (0..v.depth.len()).filter(|&p| valid(v, p, max_depth)).count() as u64).sum();
        let pixels = views.iter().map(|v| v.depth.len() as u64).sum();
        if valid_pixels == 0 {
            return Err(Error::empty_volume(format!(
                "none of the {pixels} depth pixels is valid (> 0, finite, unmasked and not beyond the \
                 depth cut-off {max_depth}): check that the depth maps are z-depth in world units, that \
                 the masks are true on the object, and the depth cut-off (depth_max)"
            )));
        }
        let (lo, hi) = match opts.bounds {
            Some(b) => (b[0], b[1]),
            None => depth_bounds(views, max_depth),
        };
        let longest = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
        let (v, voxel_rule) = match opts.voxel_size {
            Some(v) => (v, VoxelRule::Given),
            None => default_voxel_size(views, max_depth, longest),
        };
        let spec = match opts.bounds {
            Some(_) => VolumeSpec::from_bounds(lo, hi, v, opts.truncation)?,
            None => {
                let t = opts.truncation.unwrap_or(DEFAULT_TRUNCATION_VOXELS * v);
                let m = 1.5 * t + 2.0 * v;
                VolumeSpec::from_bounds(lo.map(|x| x - m), hi.map(|x| x + m), v, Some(t))?
            }
        };
        let c = opts.chunk_size;
        let counts = spec.dims.map(|d| if d <= c { 1 } else { (d - 1).div_ceil(c - 1) });
        let total_chunks = counts.iter().product::<usize>();
        if total_chunks > u32::MAX as usize / 2 {
            return Err(invalid(format!(
                "the volume {:?} at voxel size {} has {total_chunks} chunks; use a larger voxel size or tighter bounds",
                spec.dims, spec.voxel_size
            )));
        }
        let bricks = mark_bricks(views, &spec, &rule);
        let marks = mark_chunks(&bricks, &spec, c, counts);
        let chunks: Vec<ChunkRegion> = spec.chunks(c)?.zip(&marks).filter(|(_, &m)| m).map(|(r, _)| r).collect();
        if chunks.is_empty() {
            return Err(Error::empty_volume(format!(
                "{valid_pixels} depth pixels are valid but none lies in the volume {:?}..{:?}: check the \
                 bounds and that the cameras are world-to-camera (not camera-to-world) with OpenCV axes",
                spec.origin,
                std::array::from_fn::<f64, 3, _>(|a| spec.origin[a] + spec.dims[a] as f64 * spec.voxel_size)
            )));
        }
        let slot = BRICK_VOXELS as u64 * DEVICE_BYTES_PER_VOXEL;
        let bricks_per_batch = ((opts.batch_bytes / slot).max(1) as usize).min(bricks.count());
        Ok(Self {
            voxel_rule,
            spec,
            rule,
            chunk_size: c,
            total_chunks,
            chunks,
            pixels,
            valid_pixels,
            bricks,
            bricks_per_batch,
        })
    }

    /// Device bytes of one batch of bricks.
    pub fn batch_bytes(&self) -> u64 {
        (self.bricks_per_batch * BRICK_VOXELS) as u64 * DEVICE_BYTES_PER_VOXEL
    }

    /// Host bytes of the fused volume: the voxels of every marked brick.
    pub fn volume_bytes(&self) -> u64 {
        (self.bricks.count() * BRICK_VOXELS) as u64 * HOST_BYTES_PER_VOXEL
    }

    /// A statement of the volume and the memory fusion will take, to print before it starts.
    pub fn memory_report(&self) -> String {
        const MIB: f64 = 1024.0 * 1024.0;
        let s = &self.spec;
        let cut = if self.rule.max_depth.is_finite() { format!("{:.4}", self.rule.max_depth) } else { "none".into() };
        format!(
            "TSDF volume {}x{}x{} voxels of {:.5} ({}; truncation {:.5} = {:.1} voxels, depth cut-off {cut}, \
             free space {}), origin [{:.4}, {:.4}, {:.4}]: {} of {} bricks of {BRICK}³ may hold surface, \
             in {} of {} chunks of {}³; device memory {:.1} MiB for the views ({} pixels) + {:.1} MiB \
             for the brick list + {:.1} MiB per batch of {} bricks ({} batch(es)); host memory {:.1} MiB \
             for the fused bricks (the dense volume would take {:.1} MiB)",
            s.dims[0],
            s.dims[1],
            s.dims[2],
            s.voxel_size,
            self.voxel_rule.describe(),
            s.truncation,
            s.truncation / s.voxel_size,
            if self.rule.free_space { "on" } else { "off" },
            s.origin[0],
            s.origin[1],
            s.origin[2],
            self.bricks.count(),
            self.bricks.dims().iter().product::<usize>(),
            self.chunks.len(),
            self.total_chunks,
            self.chunk_size,
            (self.pixels * DEVICE_BYTES_PER_PIXEL) as f64 / MIB,
            self.pixels,
            (self.bricks.count() * 4) as f64 / MIB,
            self.batch_bytes() as f64 / MIB,
            self.bricks_per_batch,
            self.bricks.count().div_ceil(self.bricks_per_batch),
            self.volume_bytes() as f64 / MIB,
            (s.voxel_count() * HOST_BYTES_PER_VOXEL) as f64 / MIB,
        )
    }
}

fn check_camera(v: &DepthView<'_>) -> std::result::Result<(), String> {
    let cam = v.camera;
    if cam.k.iter().flatten().chain(cam.viewmat.iter().flatten()).any(|x| !x.is_finite()) {
        return Err("K and the world-to-camera matrix must be finite".into());
    }
    let k = cam.k_f64();
    let det = k[0][0] * k[1][1] - k[0][1] * k[1][0];
    if det.abs() < 1e-12 {
        return Err(format!("intrinsics K {:?} are singular (focal lengths 0?)", cam.k));
    }
    if cam.viewmat[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("the world-to-camera matrix's last row must be [0, 0, 0, 1], got {:?}", cam.viewmat[3]));
    }
    Ok(())
}

/// Voxels along the longest side of the volume at most, by default.
pub const MAX_RESOLUTION: usize = 512;

/// Where a fusion's voxel size comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VoxelRule {
    /// `FusionOptions::voxel_size`.
    Given,
    /// One pixel's footprint at the median depth.
    Pixel,
    /// The volume's longest side / [`MAX_RESOLUTION`].
    Volume,
}

impl VoxelRule {
    /// The rule in words, for logs.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Given => "given",
            Self::Pixel => "one pixel at the median depth",
            Self::Volume => "the volume's longest side / 512",
        }
    }
}

/// The default voxel edge: the larger of one pixel's footprint at the median depth (per view,
/// the median valid z over f_x, from about 2000 pixels; then the median over views) and the
/// box's `longest` side / [`MAX_RESOLUTION`].
pub fn default_voxel_size(views: &[DepthView<'_>], max_depth: f32, longest: f64) -> (f64, VoxelRule) {
    let mut footprints: Vec<f64> = views
        .par_iter()
        .filter_map(|v| {
            let valid: Vec<usize> = (0..v.depth.len()).filter(|&p| valid(v, p, max_depth)).collect();
            let step = (valid.len() / 2000).max(1);
            let z: Vec<f64> = valid.iter().step_by(step).map(|&p| f64::from(v.depth[p])).collect();
            median(z).map(|z| z / f64::from(v.camera.k[0][0]).abs())
        })
        .collect();
    let by_pixel = median(std::mem::take(&mut footprints)).unwrap_or(0.0);
    let by_volume = if longest > 0.0 { longest / MAX_RESOLUTION as f64 } else { 1e-3 };
    if by_pixel >= by_volume {
        (by_pixel, VoxelRule::Pixel)
    } else {
        (by_volume, VoxelRule::Volume)
    }
}

/// The median (the mean of the middle two for an even count), None when empty.
fn median(mut x: Vec<f64>) -> Option<f64> {
    if x.is_empty() {
        return None;
    }
    x.sort_by(f64::total_cmp);
    let n = x.len();
    Some(if n % 2 == 1 { x[n / 2] } else { 0.5 * (x[n / 2 - 1] + x[n / 2]) })
}

/// Whether pixel `p` of `v` carries depth the rule uses.
fn valid(v: &DepthView<'_>, p: usize, max_depth: f32) -> bool {
    let d = v.depth[p];
    d > 0.0 && d.is_finite() && d <= max_depth && v.mask.is_none_or(|m| m[p])
}

/// Camera centre `−Rᵀt` of a world-to-camera matrix.
fn centre(m: &[[f64; 4]; 4]) -> [f64; 3] {
    std::array::from_fn(|c| -(m[0][c] * m[0][3] + m[1][c] * m[1][3] + m[2][c] * m[2][3]))
}

/// `2 · 1.1 · max |centre − mean|`, or no cut-off when the centres do not spread.
pub fn default_depth_max(views: &[DepthView<'_>]) -> f32 {
    let centres: Vec<[f64; 3]> = views.iter().map(|v| centre(&v.camera.viewmat_f64())).collect();
    let n = centres.len() as f64;
    let mean: [f64; 3] = std::array::from_fn(|a| centres.iter().map(|c| c[a]).sum::<f64>() / n);
    let radius =
        centres.iter().map(|c| (0..3).map(|a| (c[a] - mean[a]).powi(2)).sum::<f64>().sqrt()).fold(0.0, f64::max);
    let cut = 2.0 * 1.1 * radius;
    if cut > 0.0 && cut.is_finite() {
        cut as f32
    } else {
        f32::INFINITY
    }
}

/// Back-projection of pixel `(px, py)` at z-depth `d`: the world point on the pixel centre's ray.
struct Unproject {
    kinv: [[f64; 2]; 2],
    k02: f64,
    k12: f64,
    r: [[f64; 4]; 4],
    focal: f64,
}

impl Unproject {
    fn new(v: &DepthView<'_>) -> Self {
        let k = v.camera.k_f64();
        let det = k[0][0] * k[1][1] - k[0][1] * k[1][0];
        Self {
            kinv: [[k[1][1] / det, -k[0][1] / det], [-k[1][0] / det, k[0][0] / det]],
            k02: k[0][2],
            k12: k[1][2],
            r: v.camera.viewmat_f64(),
            focal: k[0][0].abs().min(k[1][1].abs()),
        }
    }

    fn point(&self, px: usize, py: usize, d: f64) -> [f64; 3] {
        let (du, dv) = (px as f64 + 0.5 - self.k02, py as f64 + 0.5 - self.k12);
        let x = (self.kinv[0][0] * du + self.kinv[0][1] * dv) * d;
        let y = (self.kinv[1][0] * du + self.kinv[1][1] * dv) * d;
        let q = [x - self.r[0][3], y - self.r[1][3], d - self.r[2][3]];
        std::array::from_fn(|c| self.r[0][c] * q[0] + self.r[1][c] * q[1] + self.r[2][c] * q[2])
    }
}

/// Bounding box of every valid back-projected pixel.
fn depth_bounds(views: &[DepthView<'_>], max_depth: f32) -> ([f64; 3], [f64; 3]) {
    let empty = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let merge = |a: ([f64; 3], [f64; 3]), b: ([f64; 3], [f64; 3])| {
        (std::array::from_fn(|i| a.0[i].min(b.0[i])), std::array::from_fn(|i| a.1[i].max(b.1[i])))
    };
    views
        .par_iter()
        .map(|v| {
            let un = Unproject::new(v);
            let w = v.camera.width as usize;
            let mut acc = empty;
            for p in (0..v.depth.len()).filter(|&p| valid(v, p, max_depth)) {
                let q = un.point(p % w, p / w, f64::from(v.depth[p]));
                acc = merge(acc, (q, q));
            }
            acc
        })
        .reduce(|| empty, merge)
}

/// Marks the bricks within one voxel of a voxel a valid pixel may make negative.
fn mark_bricks(views: &[DepthView<'_>], spec: &VolumeSpec, rule: &Integration) -> BrickMask {
    let dims = spec.dims.map(|d| d.div_ceil(BRICK));
    let total = dims.iter().product::<usize>();
    let (vs, t) = (spec.voxel_size, spec.truncation);
    let marks = views
        .par_iter()
        .fold(
            || vec![false; total],
            |mut marks, v| {
                let un = Unproject::new(v);
                let w = v.camera.width as usize;
                for p in (0..v.depth.len()).filter(|&p| valid(v, p, rule.max_depth)) {
                    let d = f64::from(v.depth[p]);
                    let (a, b) = (un.point(p % w, p / w, d), un.point(p % w, p / w, d + t));
                    // Pieces of at most a voxel per axis: their boxes follow a slanted ray closely,
                    // where one box of the whole stretch would mark a band up to √3 times thicker.
                    let longest = (0..3).map(|ax| (b[ax] - a[ax]).abs()).fold(0.0, f64::max);
                    let pieces = (longest / vs).ceil().max(1.0) as usize;
                    for i in 0..pieces {
                        let (s, e) = (i as f64 / pieces as f64, (i + 1) as f64 / pieces as f64);
                        let grow = (d + e * t) * std::f64::consts::FRAC_1_SQRT_2 / un.focal + 0.5 * vs;
                        let bounds = std::array::from_fn(|ax| {
                            let (p, q) = (a[ax] + s * (b[ax] - a[ax]), a[ax] + e * (b[ax] - a[ax]));
                            [p.min(q) - grow, p.max(q) + grow]
                        });
                        mark_box(&mut marks, spec, dims, bounds);
                    }
                }
                marks
            },
        )
        .reduce(
            || vec![false; total],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x |= *y);
                a
            },
        );
    BrickMask::new(spec, |b| marks[b])
}

/// Marks the bricks of the voxels within one voxel of a voxel whose centre lies in the world box
/// `bounds` (`[min, max]` per axis).
fn mark_box(marks: &mut [bool], spec: &VolumeSpec, dims: [usize; 3], bounds: [[f64; 2]; 3]) {
    let mut range = [[0usize; 2]; 3];
    for ax in 0..3 {
        // Voxel i's centre is origin + (i + 0.5) · voxel size; one more voxel each side.
        let lo = ((bounds[ax][0] - spec.origin[ax]) / spec.voxel_size - 1.5).ceil().max(0.0);
        let hi = ((bounds[ax][1] - spec.origin[ax]) / spec.voxel_size + 0.5).floor().min((spec.dims[ax] - 1) as f64);
        if hi < lo {
            return;
        }
        range[ax] = [lo as usize / BRICK, hi as usize / BRICK];
    }
    for z in range[2][0]..=range[2][1] {
        for y in range[1][0]..=range[1][1] {
            let row = dims[0] * (y + dims[1] * z);
            marks[row + range[0][0]..=row + range[0][1]].fill(true);
        }
    }
}

/// Flags, in [`VolumeSpec::chunks`] order, of the chunks that meet a marked brick.
fn mark_chunks(bricks: &BrickMask, spec: &VolumeSpec, c: usize, counts: [usize; 3]) -> Vec<bool> {
    let step = c - 1;
    let mut marks = vec![false; counts.iter().product()];
    let span = |b: usize, ax: usize| {
        let (lo, hi) = (b * BRICK, (b * BRICK + BRICK - 1).min(spec.dims[ax] - 1));
        let first = if lo == 0 { 0 } else { (lo - 1) / step };
        first.min(counts[ax] - 1)..=(hi / step).min(counts[ax] - 1)
    };
    let dims = bricks.dims();
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                if !bricks.get(x, y, z) {
                    continue;
                }
                for cz in span(z, 2) {
                    for cy in span(y, 1) {
                        for cx in span(x, 0) {
                            marks[cx + counts[0] * (cy + counts[1] * cz)] = true;
                        }
                    }
                }
            }
        }
    }
    marks
}
