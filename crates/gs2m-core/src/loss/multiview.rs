//! The multi-view loss L_mv (method §2.5) between a reference and a neighbour render, the gray
//! conversion of the GT images it compares, and the neighbour lists (§5).
//!
//! Kernels (shaders/multiview.wgsl), recorded by [`multiview_loss`] in this order:
//! 1. `mv_geometry` (per reference pixel): forward–backward reprojection through the neighbour's
//!    depth, occlusion filter, normal angle; the confidence w; per-workgroup sums;
//! 2. `mv_ncc` (per sampled pixel): 7×7 NCC through the plane homography and its gradient w.r.t.
//!    the reference normal and distance;
//! 3. `mv_reduce`: the four terms and the gradient scales (weights / mask counts), fixed order;
//! 4. `mv_ref_grad` (per reference pixel): ADDS the reference gradient (depth, normal, distance) and
//!    writes each pixel's neighbour contribution — dL/dD_n(q), dL/dN_n(q) and the bilinear
//!    fractions — keyed by the top-left bilinear tap;
//! 5. a stable radix sort of those keys ([`crate::gpu::sort`]), `mv_ranges`, and `mv_nb_grad`
//!    (per neighbour pixel): gathers the records of the four top-left taps that can reach it.
//!
//! The neighbour gradient is thus a gather, not a scatter: every neighbour pixel sums its own
//! contributions in one fixed order (tap corner, then ascending reference pixel, which the stable
//! sort preserves), with no float atomics; the whole loss is bit-identical run to run.
//!
//! NCC sampling: the reference code samples ≤ 102400 pix_ok pixels at random. Here every pixel
//! whose row-major index is a multiple of `ceil(H·W / NCC_SAMPLE_CAP)` is a candidate (all pixels
//! up to the cap): a deterministic, regular subsample with no RNG and no host read-back.

use bytemuck::Zeroable;
use glam::DVec3;

use super::image::ImageView;
use super::{check_floats, check_grays, check_view, rotation_rows, Gray, MapView};
use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, sort, GpuContext, KernelSpec, Work};
use crate::render::Camera;

/// Invocations per workgroup of every multi-view kernel.
pub const MV_WORKGROUP: u32 = 256;
/// At most about this many reference pixels enter the NCC (the reference's `multi_view_sample_num`).
pub const NCC_SAMPLE_CAP: u32 = 102_400;
/// Neighbour points closer than this (camera z, scene units) are invalid (reference: 0.1).
pub const MIN_NEIGHBOUR_Z: f32 = 0.1;
/// Largest `patch_half` accepted (15×15 patches).
pub const MAX_PATCH_HALF: u32 = 7;

/// Weights and thresholds of L_mv (defaults: GS-2M's, method §2.5).
#[derive(Clone, Debug, PartialEq)]
pub struct MultiViewWeights {
    /// Weight of the geometric term L_g (pixel + angle parts).
    pub geo: f32,
    /// Weight of the photometric NCC term.
    pub ncc: f32,
    /// Occlusion filter: valid only where X_n.z − D_n(q) ≤ this (scene units).
    pub occlusion: f32,
    /// Factor on the normal angle θ (radians) in L_g.
    pub angle_factor: f32,
    /// pix_ok: forward–backward error below this (pixels).
    pub max_pixel_error: f32,
    /// ang_ok: θ below this (degrees).
    pub max_angle_deg: f32,
    /// Confidence w = exp(−decay · e_pix).
    pub decay: f32,
    /// Patch half size: (2h + 1)² samples.
    pub patch_half: u32,
    /// NCC terms at or above this are dropped.
    pub ncc_max: f32,
    /// Multiply the NCC weight by clamp(R, 0, 1)², R the reference render's roughness (feature 3;
    /// needs F ≥ 4): GS-2M's material stage, where smooth surfaces are view-dependent.
    pub roughness_weighted: bool,
}

/// GS-2M's weight of L_mv's geometric part (`multi_view_geo_weight`; PGSR: 0.03).
pub const GEO_WEIGHT: f32 = 2e-3;
/// GS-2M's weight of L_mv's photometric (NCC) part (`multi_view_ncc_weight`).
pub const NCC_WEIGHT: f32 = 0.15;

impl Default for MultiViewWeights {
    fn default() -> Self {
        Self {
            geo: GEO_WEIGHT,
            ncc: NCC_WEIGHT,
            occlusion: 5e-4,
            angle_factor: 2.0,
            max_pixel_error: 1.0,
            max_angle_deg: 30.0,
            decay: 3.0,
            patch_half: 3,
            ncc_max: 0.9,
            roughness_weighted: false,
        }
    }
}

gpu_struct! {
    /// Parameter block of the multi-view kernels; mirrors `MvParams` in multiview.wgsl.
    pub struct MvParams {
        rel: [[f32; 4]; 3],
        ref_rot: [[f32; 4]; 3],
        nb_rot: [[f32; 4]; 3],
        ref_k: [f32; 4],
        nb_k: [f32; 4],
        ref_size: [u32; 2],
        nb_size: [u32; 2],
        ref_gb: MapView,
        nb_gb: MapView,
        v_ref: MapView,
        v_nb: MapView,
        num_features: u32,
        sample_stride: u32,
        num_partials: u32,
        patch_half: u32,
        geo: f32,
        ncc: f32,
        occlusion: f32,
        angle_factor: f32,
        max_pixel_error: f32,
        max_angle: f32,
        decay: f32,
        ncc_max: f32,
        min_z: f32,
        nb_pixels: u32,
        gray_stride: u32,
        gray_offset: u32,
        rough_weight: u32,
        gray_scale: u32,
        nb_features: u32,
        pad: u32,
    }
}

/// The layout of [`MvParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<MvParams>(kernel_specs().swap_remove(0))
}

/// The kernel variants of this module (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    ["mv_geometry", "mv_ncc", "mv_reduce", "mv_ref_grad", "mv_ranges", "mv_nb_grad", "to_gray"]
        .into_iter()
        .map(spec)
        .collect()
}

fn spec(entry: &'static str) -> KernelSpec {
    KernelSpec::new(shaders::MULTIVIEW, entry)
}

fn k4(c: &Camera) -> [f32; 4] {
    [c.k[0][0], c.k[1][1], c.k[0][2], c.k[1][2]]
}

fn rt(c: &Camera) -> ([[f64; 3]; 3], [f64; 3]) {
    let m = c.viewmat;
    (std::array::from_fn(|r| std::array::from_fn(|k| f64::from(m[r][k]))), std::array::from_fn(|r| f64::from(m[r][3])))
}

/// Rows of M = R_n R_rᵀ with t_rel = t_n − M t_r in the w components (computed in f64).
fn relative(ref_cam: &Camera, nb_cam: &Camera) -> [[f32; 4]; 3] {
    let (rr, tr) = rt(ref_cam);
    let (rn, tn) = rt(nb_cam);
    let m: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| rn[i][k] * rr[j][k]).sum()));
    std::array::from_fn(|i| {
        let t = tn[i] - (0..3).map(|k| m[i][k] * tr[k]).sum::<f64>();
        [m[i][0] as f32, m[i][1] as f32, m[i][2] as f32, t as f32]
    })
}

fn pixel_count(what: &str, c: &Camera) -> Result<u32> {
    c.validate()?;
    let n = u64::from(c.width) * u64::from(c.height);
    if c.width < 2 || c.height < 2 || n * 6 > u64::from(u32::MAX) {
        return Err(Error::bad_input(
            what,
            format!("{}×{}: needs at least 2×2 pixels and fewer than 2^32 / 6", c.width, c.height),
        ));
    }
    Ok(n as u32)
}

/// Records the grayscale conversion Y = 0.299 R + 0.587 G + 0.114 B of an RGB view (3 channels
/// at `image.offset`) into `gray` `[H, W]`. Nothing runs until the caller submits `enc`.
pub fn to_gray(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    image: ImageView,
    width: u32,
    height: u32,
    gray: &wgpu::Buffer,
) -> Result<()> {
    let pixels = u64::from(width) * u64::from(height);
    if pixels == 0 || pixels > u64::from(u32::MAX) {
        return Err(Error::bad_input("to_gray size", format!("{width}×{height}")));
    }
    check_view("to_gray image", &image, 3, pixels as u32)?;
    check_floats("to_gray gray", gray, pixels)?;
    if gray == image.buffer {
        return Err(Error::bad_input("to_gray gray", "must not be the image's buffer"));
    }
    let mut p = MvParams::zeroed();
    (p.ref_size, p.gray_stride, p.gray_offset) = ([width, height], image.stride, image.offset);
    let mp = ctx.params("to_gray params", &p);
    record(
        ctx,
        enc,
        &spec("to_gray"),
        &[("mp", &mp), ("gray_rgb", image.buffer), ("gray_out", gray)],
        Work::Threads(pixels as u32),
    )
}

/// Records L_mv = geo·(L_pix + L_ang) + ncc·L_ncc between a reference render and a neighbour render
/// (method §2.5), with pixel centres at +0.5 in both cameras (unlike the reference code).
///
/// Per reference pixel p: X_r = D_r(p)·ray(p) → neighbour camera X_n → q; valid if D_r > 0,
/// X_n.z > [`MIN_NEIGHBOUR_Z`], 0 < q < (W_n, H_n) and X_n.z − D_n(q) ≤ `occlusion` (D_n, N_n
/// sampled bilinearly with border padding at index q − 0.5); X' = X_n·D_n(q)/X_n.z back to the
/// reference pixel p', e = |p' − p|; θ = acos(clamp(n̂_r·n̂_n, ±(1 − 1e-6))) of the world normals
/// (n/(|n| + 1e-8)). pix_ok = valid & e < max_pixel_error, ang_ok = valid & θ < max_angle,
/// w = exp(−decay·e) (detached; 0 unless pix_ok). L_pix = mean_pix_ok(w·e), L_ang =
/// mean_ang_ok(w·angle_factor·θ). NCC on the sampled pix_ok pixels: 1 − cross²/(var_a·var_b + 1e-8)
/// clamped to [0, 2] between the (2h+1)² reference gray samples around p and the neighbour gray
/// samples at H·(p + o) (zero padding), H = K_n (M − t_rel nᵀ/d) K_r⁻¹ from the reference camera
/// normal n and distance d; kept where < ncc_max; L_ncc = mean_kept(w·ncc).
///
/// `num_features` = [F_r, F_n]: each render's features (the neighbour's are never read, so the
/// trainer renders it without them). Gradients (ADDED): into `v_ref` depth (8 + F_r), normal (3..6)
/// and distance (6); into `v_nb` depth (8 + F_n) and normal at the bilinear taps. `terms` (4 f32) =
/// [L_pix, L_ang (with angle_factor), L_ncc, valid fraction of the reference pixels], unweighted.
/// The gray images ([`Gray`], both at one scale s; [`to_gray`] makes them at s = 1) may be finer
/// than the renders: the NCC taps are then gray pixels around s·p + ⌊s/2⌋, each warped from its own
/// centre, with the plane of p.
/// Nothing runs until the caller submits `enc`.
pub fn multiview_loss(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    reference: &MvSide<'_>,
    neighbour: &MvSide<'_>,
    w: &MultiViewWeights,
    terms: &wgpu::Buffer,
) -> Result<()> {
    let p = mv_params(reference, neighbour, w, terms)?;
    let (n, nb, groups) = (p.ref_size[0] * p.ref_size[1], p.nb_pixels, p.num_partials);
    let (ref_gray, nb_gray) = (reference.gray.buffer, neighbour.gray.buffer);
    let (v_ref, v_nb) = (&reference.grad, &neighbour.grad);
    let mp = ctx.params("multiview_loss params", &p);
    let nu = n as usize;
    let geo = ctx.buffer_zeroed::<f32>("mv confidence", nu)?;
    let geo_partials = ctx.buffer_zeroed::<[f32; 8]>("mv geometric partial sums", groups as usize)?;
    let ncc = ctx.buffer_zeroed::<[f32; 4]>("mv ncc gradients", nu)?;
    let ncc_partials = ctx.buffer_zeroed::<[f32; 4]>("mv ncc partial sums", groups as usize)?;
    let stats = ctx.buffer_zeroed::<f32>("mv gradient scales", 4)?;
    let rec = ctx.buffer_zeroed::<f32>("mv neighbour records", 6 * nu)?;
    let keys = ctx.buffer_zeroed::<u32>("mv neighbour keys", nu)?;
    let vals = ctx.buffer_zeroed::<u32>("mv neighbour values", nu)?;
    let ranges = ctx.buffer_zeroed::<u32>("mv neighbour ranges", 2 * nb as usize)?;
    let threads = Work::Threads(n);
    let (rg, ng) = (reference.gbuffer.buffer, neighbour.gbuffer.buffer);
    record(
        ctx,
        enc,
        &spec("mv_geometry"),
        &[("mp", &mp), ("ref_gbuf", rg), ("nb_gbuf", ng), ("geo_out", &geo), ("partials_out", &geo_partials)],
        threads,
    )?;
    let b = [
        ("mp", &mp),
        ("ref_gbuf", rg),
        ("ref_gray", ref_gray),
        ("nb_gray", nb_gray),
        ("geo_in", &geo),
        ("ncc_out", &ncc),
        ("partials_out", &ncc_partials),
    ];
    record(ctx, enc, &spec("mv_ncc"), &b, threads)?;
    let b = [
        ("mp", &mp),
        ("partials_in", &geo_partials),
        ("ncc_partials_in", &ncc_partials),
        ("mv_terms", terms),
        ("mv_stats", &stats),
    ];
    record(ctx, enc, &spec("mv_reduce"), &b, Work::Groups([1, 1, 1]))?;
    let b = [
        ("mp", &mp),
        ("ref_gbuf", rg),
        ("nb_gbuf", ng),
        ("stats_in", &stats),
        ("ncc_in", &ncc),
        ("v_ref", v_ref.buffer),
        ("nb_rec", &rec),
        ("nb_keys", &keys),
        ("nb_vals", &vals),
    ];
    record(ctx, enc, &spec("mv_ref_grad"), &b, threads)?;
    // Keys are 0..nb (nb = no contribution): 32 − lz(nb) bits hold them all.
    let sorted = sort::sort_pairs(ctx, enc, &keys, &vals, n, 32 - nb.leading_zeros())?;
    record(
        ctx,
        enc,
        &spec("mv_ranges"),
        &[("mp", &mp), ("sorted_keys", &sorted.keys), ("nb_ranges", &ranges)],
        threads,
    )?;
    let b = [
        ("mp", &mp),
        ("ranges_in", &ranges),
        ("sorted_vals", &sorted.values),
        ("nb_rec_in", &rec),
        ("v_nb", v_nb.buffer),
    ];
    record(ctx, enc, &spec("mv_nb_grad"), &b, Work::Threads(nb))
}

/// One side of L_mv: a render's G-buffer, its gray image and camera, its feature count, and the
/// gradient map L_mv adds into.
#[derive(Clone, Copy, Debug)]
pub struct MvSide<'a> {
    /// The G-buffer (`9 + features` channels a pixel).
    pub gbuffer: ImageView<'a>,
    /// The NCC gray image.
    pub gray: Gray<'a>,
    /// The camera of the render.
    pub camera: &'a Camera,
    /// Features of the render (the neighbour's are never read).
    pub features: u32,
    /// Where the gradients are added (a buffer of its own).
    pub grad: ImageView<'a>,
}

/// Checks both sides and the weights, and fills the kernels' parameter block.
fn mv_params(r: &MvSide<'_>, nbs: &MvSide<'_>, w: &MultiViewWeights, terms: &wgpu::Buffer) -> Result<MvParams> {
    let (ref_gbuffer, ref_gray, ref_cam, num_features, v_ref) = (r.gbuffer, r.gray, r.camera, r.features, r.grad);
    let (nb_gbuffer, nb_gray, nb_cam, nb_features, v_nb) = (nbs.gbuffer, nbs.gray, nbs.camera, nbs.features, nbs.grad);
    let n = pixel_count("multiview_loss ref_cam", ref_cam)?;
    let nb = pixel_count("multiview_loss nb_cam", nb_cam)?;
    let (ch, nb_ch) = (9 + num_features, 9 + nb_features);
    if w.roughness_weighted && num_features < 4 {
        return Err(Error::bad_input(
            "multiview_loss roughness_weighted",
            format!("needs the roughness (feature 3), but the G-buffer has {num_features} features"),
        ));
    }
    check_view("multiview_loss ref_gbuffer", &ref_gbuffer, ch, n)?;
    check_view("multiview_loss nb_gbuffer", &nb_gbuffer, nb_ch, nb)?;
    check_view("multiview_loss v_ref", &v_ref, ch, n)?;
    check_view("multiview_loss v_nb", &v_nb, nb_ch, nb)?;
    let gray_scale = check_grays("multiview_loss", (&ref_gray, ref_cam), (&nb_gray, nb_cam))?;
    let (ref_gray, nb_gray) = (ref_gray.buffer, nb_gray.buffer);
    check_floats("multiview_loss terms", terms, 4)?;
    let inputs = [ref_gbuffer.buffer, nb_gbuffer.buffer, ref_gray, nb_gray, terms];
    if v_ref.buffer == v_nb.buffer || inputs.iter().any(|b| *b == v_ref.buffer || *b == v_nb.buffer) {
        return Err(Error::bad_input(
            "multiview_loss v_ref/v_nb",
            "need buffers of their own, apart from each other and from every input",
        ));
    }
    let finite = [w.geo, w.ncc, w.occlusion, w.angle_factor, w.max_pixel_error, w.max_angle_deg, w.decay, w.ncc_max];
    if finite.iter().any(|v| !v.is_finite()) || w.patch_half > MAX_PATCH_HALF {
        return Err(Error::bad_input(
            "multiview_loss weights",
            format!("must be finite with patch_half ≤ {MAX_PATCH_HALF}, got {w:?}"),
        ));
    }
    let groups = n.div_ceil(MV_WORKGROUP);
    Ok(MvParams {
        rel: relative(ref_cam, nb_cam),
        ref_rot: rotation_rows(ref_cam),
        nb_rot: rotation_rows(nb_cam),
        ref_k: k4(ref_cam),
        nb_k: k4(nb_cam),
        ref_size: [ref_cam.width, ref_cam.height],
        nb_size: [nb_cam.width, nb_cam.height],
        ref_gb: ref_gbuffer.into(),
        nb_gb: nb_gbuffer.into(),
        v_ref: v_ref.into(),
        v_nb: v_nb.into(),
        num_features,
        sample_stride: n.div_ceil(NCC_SAMPLE_CAP),
        num_partials: groups,
        patch_half: w.patch_half,
        geo: w.geo,
        ncc: w.ncc,
        occlusion: w.occlusion,
        angle_factor: w.angle_factor,
        max_pixel_error: w.max_pixel_error,
        max_angle: w.max_angle_deg.to_radians(),
        decay: w.decay,
        ncc_max: w.ncc_max,
        min_z: MIN_NEIGHBOUR_Z,
        nb_pixels: nb,
        gray_stride: 0,
        gray_offset: 0,
        rough_weight: u32::from(w.roughness_weighted),
        gray_scale,
        nb_features,
        pad: 0,
    })
}

/// Distances below this × extent do not count as a neighbour (the reference's 0.01 at E = 2.5).
pub const NEAREST_MIN_DIST_FACTOR: f32 = 0.004;
/// Distances at or above this × extent do not count (the reference's 1.5 at E = 2.5).
pub const NEAREST_MAX_DIST_FACTOR: f32 = 0.6;
/// Largest angle between the viewing directions, degrees (inclusive).
pub const NEAREST_MAX_ANGLE_DEG: f64 = 30.0;
/// Neighbours kept per view.
pub const NEAREST_COUNT: usize = 8;

/// The "nearest" neighbour list of every view (method §5): the other views with the angle between
/// forward axes ≤ 30° and `0.004·extent < distance < 0.6·extent` between camera centres, sorted by
/// distance then angle, the first 8. The reference uses the absolute 0.01 < d < 1.5; the factors
/// reproduce those at extent E = 2.5, about the camera extent of the normalised DTU rigs it was
/// tuned on (an estimate: E = 1.1 × the largest centre distance from the mean centre). Pure Rust.
pub fn neighbours(cameras: &[Camera], extent: f32) -> Vec<Vec<usize>> {
    let (lo, hi) = (f64::from(NEAREST_MIN_DIST_FACTOR * extent), f64::from(NEAREST_MAX_DIST_FACTOR * extent));
    sorted_candidates(cameras, |d, a| a <= NEAREST_MAX_ANGLE_DEG && d > lo && d < hi)
        .into_iter()
        .map(|c| c.into_iter().take(NEAREST_COUNT).collect())
        .collect()
}

/// Distances below this × extent are not "nearby" (the reference's 0.05 at E = 2.5).
pub const NEARBY_MIN_DIST_FACTOR: f32 = 0.02;
/// Distances above this × extent are not "nearby" (the reference's 2.5 at E = 2.5).
pub const NEARBY_MAX_DIST_FACTOR: f32 = 1.0;
/// Angles between the viewing directions of "nearby" views, degrees (inclusive).
pub const NEARBY_ANGLE_DEG: [f64; 2] = [10.0, 60.0];
/// "Nearby" views kept per view.
pub const NEARBY_COUNT: usize = 16;

/// The "nearby" list of every view, for L_ro (method §5): the other views with 10° ≤ angle ≤ 60°
/// and `0.02·extent ≤ distance ≤ extent`, sorted by distance then angle, and of those k = min(16, n)
/// spread evenly over the sorted list (indices round(linspace(0, n − 1, k))), so L_ro sees both
/// close and wide baselines. Extent scaling as in [`neighbours`].
pub fn nearby(cameras: &[Camera], extent: f32) -> Vec<Vec<usize>> {
    let (lo, hi) = (f64::from(NEARBY_MIN_DIST_FACTOR * extent), f64::from(NEARBY_MAX_DIST_FACTOR * extent));
    let [a_lo, a_hi] = NEARBY_ANGLE_DEG;
    sorted_candidates(cameras, |d, a| a >= a_lo && a <= a_hi && d >= lo && d <= hi)
        .into_iter()
        .map(|c| {
            let (n, k) = (c.len(), c.len().min(NEARBY_COUNT));
            let at = |i: usize| if k > 1 { (i as f64 * (n - 1) as f64 / (k - 1) as f64).round() as usize } else { 0 };
            (0..k).map(|i| c[at(i)]).collect()
        })
        .collect()
}

/// Per view, the other views `keep(distance, angle in degrees)` accepts, sorted by distance, then
/// angle, then index.
fn sorted_candidates(cameras: &[Camera], keep: impl Fn(f64, f64) -> bool) -> Vec<Vec<usize>> {
    let pose = |c: &Camera| {
        let (r, t) = rt(c);
        let col = |k: usize| DVec3::new(r[0][k], r[1][k], r[2][k]);
        let centre = -(col(0) * t[0] + col(1) * t[1] + col(2) * t[2]);
        (centre, DVec3::new(r[2][0], r[2][1], r[2][2]))
    };
    let poses: Vec<_> = cameras.iter().map(pose).collect();
    poses
        .iter()
        .enumerate()
        .map(|(i, (ci, fi))| {
            let mut cands: Vec<(f64, f64, usize)> = poses
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(j, (cj, fj))| (ci.distance(*cj), fi.dot(*fj).clamp(-1.0, 1.0).acos().to_degrees(), j))
                .filter(|&(d, a, _)| keep(d, a))
                .collect();
            cands.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
            cands.into_iter().map(|c| c.2).collect()
        })
        .collect()
}
