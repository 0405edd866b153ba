//! f64 reference of the multi-view loss L_mv (method §2.5): the twin of `loss::multiview`.
//!
//! Written from the definitions, per reference pixel, with pixel centres at +0.5 in both cameras
//! (the reference code's integer-pixel rays sit half a pixel off the rasterizer). Bilinear samples
//! are taken at index coordinates q − 0.5 (align_corners = True on the pixel-centre grid): border
//! padding for the neighbour's depth and normal, zero padding for the gray images.

use glam::{DMat3, DVec2, DVec3};

use super::Camera;
use crate::loss::multiview::{MultiViewWeights, MIN_NEIGHBOUR_Z, NCC_SAMPLE_CAP};

/// Weights and thresholds (f64 twin of `loss::multiview::MultiViewWeights`, plus the constants).
#[derive(Clone, Debug, PartialEq)]
pub struct MvWeights {
    /// Weight of L_g.
    pub geo: f64,
    /// Weight of L_ncc.
    pub ncc: f64,
    /// Occlusion threshold on X_n.z − D_n(q).
    pub occlusion: f64,
    /// Factor on θ.
    pub angle_factor: f64,
    /// pix_ok threshold (pixels).
    pub max_pixel_error: f64,
    /// ang_ok threshold (degrees).
    pub max_angle_deg: f64,
    /// w = exp(−decay·e).
    pub decay: f64,
    /// Patch half size.
    pub patch_half: usize,
    /// NCC mask threshold.
    pub ncc_max: f64,
    /// Smallest neighbour camera z.
    pub min_z: f64,
    /// NCC sample cap (regular stride ceil(H·W / cap) over row-major pixels).
    pub sample_cap: usize,
}

/// One render as L_mv sees it: its camera, maps (row-major; camera-space normals) and GT gray.
#[derive(Clone, Copy, Debug)]
pub struct MvView<'a> {
    /// The camera.
    pub cam: &'a Camera,
    /// Plane depth `[H, W]`.
    pub depth: &'a [f64],
    /// Blended camera normal `[H, W, 3]`.
    pub normal: &'a [f64],
    /// Blended plane distance `[H, W]`.
    pub distance: &'a [f64],
    /// GT gray `[s·H, s·W]` (`loss::Gray`).
    pub gray: &'a [f64],
    /// s: how much finer the gray image is than the camera.
    pub gray_scale: usize,
    /// Blended roughness `[H, W]`: when given (the reference view in GS-2M's material stage), the
    /// NCC weight is multiplied by clamp(R, 0, 1)².
    pub roughness: Option<&'a [f64]>,
}

/// What L_mv decided at one reference pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MvPixel {
    /// Projects inside the neighbour, in front of it, and passes the occlusion filter.
    pub valid: bool,
    /// valid & e < max_pixel_error.
    pub pix_ok: bool,
    /// valid & θ < max_angle.
    pub ang_ok: bool,
    /// Forward–backward reprojection error (pixels).
    pub e: f64,
    /// Angle between the world normals (radians).
    pub theta: f64,
    /// Confidence exp(−decay·e), 0 unless pix_ok.
    pub w: f64,
    /// The clamped NCC, where it was evaluated (sampled pix_ok pixels).
    pub ncc: Option<f64>,
}

/// Terms [L_pix, L_ang, L_ncc, valid fraction], the total geo·(L_pix + L_ang) + ncc·L_ncc, and the
/// per-pixel decisions.
#[derive(Clone, Debug)]
pub struct MvResult {
    /// The four terms, unweighted.
    pub terms: [f64; 4],
    /// The weighted total.
    pub total: f64,
    /// Per reference pixel.
    pub pixels: Vec<MvPixel>,
}

/// Y = 0.299 R + 0.587 G + 0.114 B of an `[H, W, 3]` image.
pub fn to_gray(rgb: &[f64]) -> Vec<f64> {
    rgb.chunks_exact(3).map(|c| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]).collect()
}

fn k_mat(c: &Camera) -> DMat3 {
    DMat3::from_cols(DVec3::new(c.fx(), 0.0, 0.0), DVec3::new(0.0, c.fy(), 0.0), DVec3::new(c.cx(), c.cy(), 1.0))
}

/// M = R_n R_rᵀ and t = t_n − M t_r: X_n = M X_r + t.
pub fn relative_pose(r: &Camera, n: &Camera) -> (DMat3, DVec3) {
    let m = n.rotation() * r.rotation().transpose();
    (m, n.translation() - m * r.translation())
}

/// The plane-induced homography H = K_n (M − t nᵀ/d) K_r⁻¹ of the plane nᵀX = −d (reference
/// camera space), mapping reference pixel coordinates to neighbour ones (both centre-at-+0.5).
pub fn homography(r: &Camera, nb: &Camera, n: [f64; 3], d: f64) -> DMat3 {
    let (m, t) = relative_pose(r, nb);
    let n = DVec3::from_array(n);
    let outer = DMat3::from_cols(t * n.x, t * n.y, t * n.z);
    k_mat(nb) * (m - outer * (1.0 / d)) * k_mat(r).inverse()
}

/// H·(u, 1), divided by z + 1e-10 (as the reference code).
pub fn warp(h: &DMat3, u: [f64; 2]) -> [f64; 2] {
    let v = *h * DVec3::new(u[0], u[1], 1.0);
    [v.x / (v.z + 1e-10), v.y / (v.z + 1e-10)]
}

/// Bilinear sample at index coordinates s of a `[H, W, C]` map; `border`: clamp s into the image
/// (else taps outside read 0).
fn bilinear(map: &[f64], c: usize, (w, h): (usize, usize), s: DVec2, border: bool) -> Vec<f64> {
    let s = if border { s.clamp(DVec2::ZERO, DVec2::new(w as f64 - 1.0, h as f64 - 1.0)) } else { s };
    let (x0, y0) = (s.x.floor(), s.y.floor());
    let (fx, fy) = (s.x - x0, s.y - y0);
    let mut out = vec![0.0; c];
    for (dx, dy, wt) in [
        (0.0, 0.0, (1.0 - fx) * (1.0 - fy)),
        (1.0, 0.0, fx * (1.0 - fy)),
        (0.0, 1.0, (1.0 - fx) * fy),
        (1.0, 1.0, fx * fy),
    ] {
        let (x, y) = (x0 + dx, y0 + dy);
        if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 || wt == 0.0 {
            continue;
        }
        let p = y as usize * w + x as usize;
        for (k, o) in out.iter_mut().enumerate() {
            *o += wt * map[p * c + k];
        }
    }
    out
}

fn project(c: &Camera, x: DVec3) -> DVec2 {
    DVec2::new(c.fx() * x.x / x.z + c.cx(), c.fy() * x.y / x.z + c.cy())
}

fn unit(v: DVec3) -> DVec3 {
    v / (v.length() + 1e-8)
}

/// The geometric decisions at reference pixel (x, y).
fn geometry_at(r: &MvView, nb: &MvView, wt: &MvWeights, x: usize, y: usize) -> MvPixel {
    let (rc, nc) = (r.cam, nb.cam);
    let p = y * rc.width + x;
    let u = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
    let ray = DVec3::new((u.x - rc.cx()) / rc.fx(), (u.y - rc.cy()) / rc.fy(), 1.0);
    let (m, t) = relative_pose(rc, nc);
    let xn = m * (ray * r.depth[p]) + t;
    let q = project(nc, xn);
    let size = (nc.width, nc.height);
    let mut out = MvPixel::default();
    if !(r.depth[p] > 0.0 && xn.z > wt.min_z && q.x > 0.0 && q.x < size.0 as f64 && q.y > 0.0 && q.y < size.1 as f64) {
        return out;
    }
    let s = q - DVec2::splat(0.5);
    let dn = bilinear(nb.depth, 1, size, s, true)[0];
    let visible = xn.z - dn <= wt.occlusion; // NaN fails it
    if !visible {
        return out;
    }
    let nn = bilinear(nb.normal, 3, size, s, true);
    let xpr = m.transpose() * (xn * (dn / xn.z) - t);
    out.valid = true;
    out.e = (project(rc, xpr) - u).length();
    let nrw = unit(rc.rotation().transpose() * DVec3::new(r.normal[3 * p], r.normal[3 * p + 1], r.normal[3 * p + 2]));
    let nnw = unit(nc.rotation().transpose() * DVec3::new(nn[0], nn[1], nn[2]));
    let lim = 1.0 - 1e-6;
    out.theta = nrw.dot(nnw).clamp(-lim, lim).acos();
    out.pix_ok = out.e < wt.max_pixel_error;
    out.ang_ok = out.theta < wt.max_angle_deg.to_radians();
    out.w = if out.pix_ok { (-wt.decay * out.e).exp() } else { 0.0 };
    out
}

/// 1 − cross²/(var_a·var_b + 1e-8), clamped to [0, 2], of two equally long sample lists.
pub fn ncc(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (sa, sb) = (a.iter().sum::<f64>(), b.iter().sum::<f64>());
    let saa: f64 = a.iter().map(|v| v * v).sum();
    let sbb: f64 = b.iter().map(|v| v * v).sum();
    let sab: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let cross = sab - sb / n * sa;
    let (va, vb) = (saa - sa / n * sa, sbb - sb / n * sb);
    (1.0 - cross * cross / (va * vb + 1e-8)).clamp(0.0, 2.0)
}

/// The NCC at reference pixel (x, y) through the homography of its plane.
fn ncc_at(r: &MvView, nb: &MvView, wt: &MvWeights, x: usize, y: usize) -> f64 {
    let (rc, nc) = (r.cam, nb.cam);
    let p = y * rc.width + x;
    let hm = homography(rc, nc, [r.normal[3 * p], r.normal[3 * p + 1], r.normal[3 * p + 2]], r.distance[p]);
    let h = wt.patch_half as i64;
    let s = r.gray_scale as i64;
    let sf = s as f64;
    let gr = (rc.width * r.gray_scale, rc.height * r.gray_scale);
    let gn = (nc.width * nb.gray_scale, nc.height * nb.gray_scale);
    let centre = [x as i64 * s + s / 2, y as i64 * s + s / 2];
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for oy in -h..=h {
        for ox in -h..=h {
            let t = [(centre[0] + ox) as f64, (centre[1] + oy) as f64];
            a.push(bilinear(r.gray, 1, gr, DVec2::new(t[0], t[1]), false)[0]);
            let q = warp(&hm, [(t[0] + 0.5) / sf, (t[1] + 0.5) / sf]);
            b.push(bilinear(nb.gray, 1, gn, DVec2::new(q[0] * sf - 0.5, q[1] * sf - 0.5), false)[0]);
        }
    }
    ncc(&a, &b)
}

/// L_mv between `r` (reference) and `nb` (neighbour), as `loss::multiview::multiview_loss`.
pub fn multiview(r: &MvView, nb: &MvView, wt: &MvWeights) -> MvResult {
    multiview_detached(r, nb, wt, None)
}

/// [`multiview`] with the confidences w taken from `frozen` (per reference pixel, where pix_ok)
/// instead of exp(−decay·e): the loss as a function of the maps with w detached, which is what
/// the GPU gradient differentiates (finite differences of [`multiview`] would also move w).
pub fn multiview_detached(r: &MvView, nb: &MvView, wt: &MvWeights, frozen: Option<&[f64]>) -> MvResult {
    let (w, h) = (r.cam.width, r.cam.height);
    let stride = (w * h).div_ceil(wt.sample_cap.max(1));
    let mut pixels = Vec::with_capacity(w * h);
    let (mut pix, mut ang, mut nc) = ((0.0, 0usize), (0.0, 0usize), (0.0, 0usize));
    let mut valid = 0usize;
    for y in 0..h {
        for x in 0..w {
            let mut px = geometry_at(r, nb, wt, x, y);
            let p = y * w + x;
            if let (Some(f), true) = (frozen, px.pix_ok) {
                px.w = f[p];
            }
            valid += usize::from(px.valid);
            if px.pix_ok {
                pix = (pix.0 + px.w * px.e, pix.1 + 1);
            }
            if px.ang_ok {
                ang = (ang.0 + px.w * wt.angle_factor * px.theta, ang.1 + 1);
            }
            if px.pix_ok && p % stride == 0 && r.distance[p] != 0.0 {
                let v = ncc_at(r, nb, wt, x, y);
                px.ncc = Some(v);
                if v < wt.ncc_max {
                    let rough = r.roughness.map_or(1.0, |m| m[p].clamp(0.0, 1.0).powi(2));
                    nc = (nc.0 + px.w * rough * v, nc.1 + 1);
                }
            }
            pixels.push(px);
        }
    }
    let mean = |(s, c): (f64, usize)| if c > 0 { s / c as f64 } else { 0.0 };
    let terms = [mean(pix), mean(ang), mean(nc), valid as f64 / (w * h) as f64];
    MvResult { terms, total: wt.geo * (terms[0] + terms[1]) + wt.ncc * terms[2], pixels }
}

/// The GPU loss's weights, widened (the tests' glue: the same settings on both sides).
impl From<&MultiViewWeights> for MvWeights {
    fn from(w: &MultiViewWeights) -> Self {
        let f = f64::from;
        Self {
            geo: f(w.geo),
            ncc: f(w.ncc),
            occlusion: f(w.occlusion),
            angle_factor: f(w.angle_factor),
            max_pixel_error: f(w.max_pixel_error),
            max_angle_deg: f(w.max_angle_deg),
            decay: f(w.decay),
            patch_half: w.patch_half as usize,
            ncc_max: f(w.ncc_max),
            min_z: f(MIN_NEIGHBOUR_Z),
            sample_cap: NCC_SAMPLE_CAP as usize,
        }
    }
}
