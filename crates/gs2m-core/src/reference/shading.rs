//! f64 reference of the PBR shading (method §4): cubemap layout and lookups, the mip chain with its
//! GGX prefilter and irradiance (brute force over every texel, no bounding boxes) and their
//! transposes, the split-sum LUT (the same Hammersley set, plus an independent midpoint
//! quadrature of the DFG integral), and the deferred shading with its backward.
//!
//! Layouts are the GPU's (see `crate::shading`): maps `[texels, 3]` with the levels then the
//! irradiance map; G-buffer `[H, W, stride]` with channel 0 at `offset`. The material losses'
//! twins are in [`losses`].

pub mod losses;

use glam::DVec3;

use super::Camera;
// The method's settings are shared; every function of the chain is written again below.
use crate::shading::envmap::{
    CUTOFF_SAMPLES, LIGHT_MIN_RES, LOBE_CUTOFF, MAX_LEVELS, MAX_ROUGHNESS, MIN_CAP_TEXELS, MIN_ROUGHNESS,
};
use crate::shading::{Metallic, ShadeGrads};

/// Cut-off of the irradiance cosine (as nvdiffrec).
pub const DIFFUSE_COS_MAX: f64 = 0.999;
/// Pixels at or below this alpha are background.
pub const SHADE_ALPHA_MIN: f64 = 1e-4;
/// LUT side.
pub const LUT_RES: usize = 256;

fn face_axis(f: usize) -> DVec3 {
    [DVec3::X, -DVec3::X, DVec3::Y, -DVec3::Y, DVec3::Z, -DVec3::Z][f]
}
fn face_eu(f: usize) -> DVec3 {
    [-DVec3::Z, DVec3::Z, DVec3::X, DVec3::X, DVec3::X, -DVec3::X][f]
}
fn face_ev(f: usize) -> DVec3 {
    [-DVec3::Y, -DVec3::Y, DVec3::Z, -DVec3::Z, -DVec3::Y, -DVec3::Y][f]
}

/// Unit direction of texel (x, y) of face f at resolution `res` (nvdiffrec `cube_to_dir`).
pub fn texel_dir(f: usize, x: usize, y: usize, res: usize) -> DVec3 {
    let u = (2.0 * x as f64 + 1.0) / res as f64 - 1.0;
    let v = (2.0 * y as f64 + 1.0) / res as f64 - 1.0;
    (face_axis(f) + u * face_eu(f) + v * face_ev(f)).normalize()
}

/// The face of a direction (major axis, x before y before z on ties).
pub fn dir_face(d: DVec3) -> usize {
    let a = d.abs();
    if a.x >= a.y && a.x >= a.z {
        usize::from(d.x < 0.0)
    } else if a.y >= a.z {
        2 + usize::from(d.y < 0.0)
    } else {
        4 + usize::from(d.z < 0.0)
    }
}

/// A direction's face f, d·axis_f and face coordinates (u, v) ∈ [−1, 1].
fn face_coords(d: DVec3) -> (usize, f64, f64, f64) {
    let f = dir_face(d);
    let pa = d.dot(face_axis(f));
    (f, pa, d.dot(face_eu(f)) / pa, d.dot(face_ev(f)) / pa)
}

/// The continuous texel coordinate of face coordinate c ∈ [−1, 1] on a face n texels wide
/// (texel centres at integers), before clamping.
fn texel_coord(c: f64, n: f64) -> f64 {
    (c + 1.0) * 0.5 * n - 0.5
}

/// Bilinear taps of a direction on one level (clamped inside the face): (texel index, weight).
pub fn footprint(d: DVec3, res: usize) -> [(usize, f64); 4] {
    let (f, _, u, v) = face_coords(d);
    let n = res as f64;
    let tx = texel_coord(u, n).clamp(0.0, n - 1.0);
    let ty = texel_coord(v, n).clamp(0.0, n - 1.0);
    let (x0, y0) = ((tx.floor() as usize).min(res - 2), (ty.floor() as usize).min(res - 2));
    let (fx, fy) = (tx - x0 as f64, ty - y0 as f64);
    let b = f * res * res + y0 * res + x0;
    [(b, (1.0 - fx) * (1.0 - fy)), (b + 1, fx * (1.0 - fy)), (b + res, (1.0 - fx) * fy), (b + res + 1, fx * fy)]
}

/// The derivatives of [`footprint`]'s continuous texel coordinates (t.x, t.y) by the direction
/// (zero where the coordinate is clamped; closed interval).
pub fn footprint_dt(d: DVec3, res: usize) -> (DVec3, DVec3) {
    let (f, pa, u, v) = face_coords(d);
    let (ax, eu, ev) = (face_axis(f), face_eu(f), face_ev(f));
    let n = res as f64;
    let k = 0.5 * n / pa;
    let inside = |c: f64| (0.0..=n - 1.0).contains(&texel_coord(c, n));
    let tu = if inside(u) { k * (eu - u * ax) } else { DVec3::ZERO };
    let tv = if inside(v) { k * (ev - v * ax) } else { DVec3::ZERO };
    (tu, tv)
}

/// Specular mip level of roughness r for `num_levels` levels.
pub fn mip_level(r: f64, num_levels: usize) -> f64 {
    if num_levels < 2 {
        return 0.0;
    }
    let m = (num_levels - 2) as f64;
    if r < 0.5 {
        (r.clamp(0.04, 0.5) - 0.04) / 0.46 * m
    } else {
        (r.clamp(0.5, 1.0) - 0.5) / 0.5 + m
    }
}

/// d [`mip_level`] / dr (clamps pass on the closed interval).
pub fn mip_level_grad(r: f64, num_levels: usize) -> f64 {
    if num_levels < 2 {
        0.0
    } else if r < 0.5 {
        if r >= 0.04 {
            (num_levels - 2) as f64 / 0.46
        } else {
            0.0
        }
    } else if r <= 1.0 {
        2.0
    } else {
        0.0
    }
}

/// The face resolutions of the chain: R, R/2, … down to `LIGHT_MIN_RES` (at most `MAX_LEVELS` + 1).
fn level_resolutions(resolution: u32) -> Vec<usize> {
    let mut levels = vec![resolution.max(1) as usize];
    let mut r = levels[0];
    while r > LIGHT_MIN_RES as usize && levels.len() <= MAX_LEVELS {
        r /= 2;
        levels.push(r);
    }
    levels
}

/// Roughness per level: linear from MIN to MAX over levels 0..L−2, 1 for the last.
fn level_roughness(count: usize) -> Vec<f64> {
    let step = if count > 2 { (MAX_ROUGHNESS - MIN_ROUGHNESS) / (count - 2) as f64 } else { 0.0 };
    (0..count).map(|k| if k == count - 1 { 1.0 } else { MIN_ROUGHNESS + step * k as f64 }).collect()
}

/// GGX normal distribution D(cos θh) for α² (cos clamped to [0, 1]).
pub fn ndf_ggx(alpha2: f64, cos_h: f64) -> f64 {
    let c2 = cos_h.clamp(0.0, 1.0).powi(2);
    let denom = c2 * (alpha2 - 1.0) + 1.0;
    alpha2 / (std::f64::consts::PI * denom * denom)
}

/// cos θ of the first θ (of `CUTOFF_SAMPLES` evenly from 0 to π/2) where the running sum of D
/// reaches `LOBE_CUTOFF` of the total (nvdiffrec's `__ndfBounds`).
fn lobe_cutoff(roughness: f64) -> f64 {
    let alpha2 = roughness.powi(4);
    let theta = |i: usize| std::f64::consts::FRAC_PI_2 * i as f64 / (CUTOFF_SAMPLES - 1) as f64;
    let cosines: Vec<f64> = (0..CUTOFF_SAMPLES).map(|i| theta(i).cos()).collect();
    let d: Vec<f64> = cosines.iter().map(|&c| ndf_ggx(alpha2, c)).collect();
    let total: f64 = d.iter().sum();
    let mut running = 0.0;
    d.iter()
        .zip(&cosines)
        .find(|(v, _)| {
            running += **v;
            running >= LOBE_CUTOFF * total
        })
        .map_or(0.0, |(_, c)| *c)
}

/// The level each level is prefiltered from: the coarsest s ≥ k that still has `MIN_CAP_TEXELS`
/// texel widths (π/2 / resolution) across the lobe's radius.
fn source_levels(levels: &[usize], cos_cut: &[f64]) -> Vec<usize> {
    let widths =
        |s: usize, k: usize| cos_cut[k].clamp(-1.0, 1.0).acos() / (std::f64::consts::FRAC_PI_2 / levels[s] as f64);
    (0..levels.len())
        .map(|k| (k..levels.len()).take_while(|&s| s == k || widths(s, k) >= MIN_CAP_TEXELS).last().unwrap_or(k))
        .collect()
}

/// Solid angle of texel (x, y) of a face of `res`², by the closed form of a cube-face rectangle.
pub fn texel_solid_angle(x: u32, y: u32, res: u32) -> f64 {
    let corner = |i: u32, j: u32| {
        let (u, v) = (2.0 * f64::from(i) / f64::from(res) - 1.0, 2.0 * f64::from(j) / f64::from(res) - 1.0);
        (u * v / (1.0 + u * u + v * v).sqrt()).atan()
    };
    corner(x + 1, y + 1) - corner(x, y + 1) - corner(x + 1, y) + corner(x, y)
}

/// The chain's layout: resolutions, first texels, lobes.
#[derive(Clone, Debug)]
pub struct Chain {
    /// Resolution per level.
    pub levels: Vec<usize>,
    /// First texel per level.
    pub offsets: Vec<usize>,
    /// Roughness per level.
    pub roughness: Vec<f64>,
    /// cos θ_cut per level.
    pub cos_cut: Vec<f64>,
    /// The pooled level each level is prefiltered from.
    pub source: Vec<usize>,
    /// First texel of the irradiance map.
    pub diffuse_offset: usize,
    /// Texels of the maps (levels + irradiance).
    pub total_texels: usize,
}

impl Chain {
    /// The layout for face resolution `resolution`.
    pub fn new(resolution: u32) -> Self {
        let levels = level_resolutions(resolution);
        let roughness = level_roughness(levels.len());
        let cos_cut: Vec<f64> = roughness.iter().map(|&r| lobe_cutoff(r)).collect();
        let source = source_levels(&levels, &cos_cut);
        let mut offsets = Vec::new();
        let mut t = 0;
        for &r in &levels {
            offsets.push(t);
            t += 6 * r * r;
        }
        let ld = LIGHT_MIN_RES as usize;
        Self { levels, offsets, roughness, cos_cut, source, diffuse_offset: t, total_texels: t + 6 * ld * ld }
    }
}

/// What the reference `build_mips` produces.
#[derive(Clone, Debug)]
pub struct Mips {
    /// The layout.
    pub chain: Chain,
    /// Pooled chain `[levels texels, 3]`.
    pub pooled: Vec<f64>,
    /// Prefiltered levels + irradiance `[total_texels, 3]`.
    pub maps: Vec<f64>,
    /// Σw per prefiltered texel.
    pub wsum: Vec<f64>,
}

/// Prefilter weight of input texel direction l for output direction r with α² (0 outside the cut).
pub fn prefilter_weight(l: DVec3, r: DVec3, alpha2: f64, cos_cut: f64, omega: f64) -> f64 {
    let lr = l.dot(r);
    if lr < cos_cut {
        return 0.0;
    }
    let h = (l + r).normalize();
    lr.max(0.0) * ndf_ggx(alpha2, r.dot(h)) * omega * 0.25
}

/// One prefiltered texel t of level k from the pooled chain (its source level): (value, Σw).
pub fn prefilter_texel(chain: &Chain, pooled: &[f64], k: usize, t: usize) -> ([f64; 3], f64) {
    let res = chain.levels[k];
    let (src, sres) = (chain.source[k], chain.levels[chain.source[k]]);
    let a2 = chain.roughness[k].powi(4);
    let r = texel_dir(t / (res * res), t % res, (t / res) % res, res);
    let (mut col, mut ws) = ([0.0; 3], 0.0);
    for s in 0..6 * sres * sres {
        let (x, y) = (s % sres, (s / sres) % sres);
        let w = prefilter_weight(
            texel_dir(s / (sres * sres), x, y, sres),
            r,
            a2,
            chain.cos_cut[k],
            texel_solid_angle(x as u32, y as u32, sres as u32),
        );
        if w != 0.0 {
            let o = chain.offsets[src] + s;
            (0..3).for_each(|c| col[c] += w * pooled[3 * o + c]);
            ws += w;
        }
    }
    (col.map(|v| v / ws), ws)
}

/// One irradiance texel t from the coarsest pooled level.
pub fn diffuse_texel(chain: &Chain, pooled: &[f64], t: usize) -> [f64; 3] {
    let k = chain.levels.len() - 1;
    let res = chain.levels[k];
    let n = texel_dir(t / (res * res), t % res, (t / res) % res, res);
    let mut col = [0.0; 3];
    for s in 0..6 * res * res {
        let (x, y) = (s % res, (s / res) % res);
        let w = n.dot(texel_dir(s / (res * res), x, y, res)).clamp(0.0, DIFFUSE_COS_MAX)
            * texel_solid_angle(x as u32, y as u32, res as u32)
            / std::f64::consts::PI;
        (0..3).for_each(|c| col[c] += w * pooled[3 * (chain.offsets[k] + s) + c]);
    }
    col
}

/// The pooled chain of a base `[6, R, R, 3]`.
pub fn pool_chain(chain: &Chain, base: &[f64]) -> Vec<f64> {
    let mut pooled = vec![0.0; 3 * chain.diffuse_offset];
    pooled[..base.len()].copy_from_slice(base);
    for k in 1..chain.levels.len() {
        let (res, fine) = (chain.levels[k], chain.levels[k - 1]);
        for t in 0..6 * res * res {
            let (f, y, x) = (t / (res * res), (t / res) % res, t % res);
            let s = chain.offsets[k - 1] + f * fine * fine + 2 * y * fine + 2 * x;
            for c in 0..3 {
                let v = pooled[3 * s + c]
                    + pooled[3 * (s + 1) + c]
                    + pooled[3 * (s + fine) + c]
                    + pooled[3 * (s + fine + 1) + c];
                pooled[3 * (chain.offsets[k] + t) + c] = 0.25 * v;
            }
        }
    }
    pooled
}

/// Texel directions `[6·res²]` and solid angles `[res²]` of one level.
pub fn level_tables(res: usize) -> (Vec<DVec3>, Vec<f64>) {
    let dirs = (0..6 * res * res).map(|s| texel_dir(s / (res * res), s % res, (s / res) % res, res)).collect();
    let omega = (0..res * res).map(|s| texel_solid_angle((s % res) as u32, (s / res) as u32, res as u32)).collect();
    (dirs, omega)
}

/// The reference `build_mips` (brute force over every texel pair; fine for R ≤ 32).
pub fn build_mips(resolution: u32, base: &[f64]) -> Mips {
    let chain = Chain::new(resolution);
    let pooled = pool_chain(&chain, base);
    let mut maps = vec![0.0; 3 * chain.total_texels];
    let mut wsum = vec![0.0; chain.diffuse_offset];
    for k in 0..chain.levels.len() {
        let (dirs, _) = level_tables(chain.levels[k]);
        let (src, sres) = (chain.source[k], chain.levels[chain.source[k]]);
        let (sdirs, omega) = level_tables(sres);
        let a2 = chain.roughness[k].powi(4);
        for (t, &r) in dirs.iter().enumerate() {
            let (mut col, mut ws) = ([0.0; 3], 0.0);
            for (s, &l) in sdirs.iter().enumerate() {
                let w = prefilter_weight(l, r, a2, chain.cos_cut[k], omega[s % (sres * sres)]);
                if w != 0.0 {
                    let o = chain.offsets[src] + s;
                    (0..3).for_each(|c| col[c] += w * pooled[3 * o + c]);
                    ws += w;
                }
            }
            let o = chain.offsets[k] + t;
            (0..3).for_each(|c| maps[3 * o + c] = col[c] / ws);
            wsum[o] = ws;
        }
    }
    let ld = LIGHT_MIN_RES as usize;
    for t in 0..6 * ld * ld {
        let v = diffuse_texel(&chain, &pooled, t);
        let o = chain.diffuse_offset + t;
        maps[3 * o..3 * o + 3].copy_from_slice(&v);
    }
    Mips { chain, pooled, maps, wsum }
}

/// The transpose of [`build_mips`]: dL/dmaps → dL/dbase `[6, R, R, 3]` (exact pooling adjoint).
pub fn build_mips_backward(mips: &Mips, grad_maps: &[f64]) -> Vec<f64> {
    let ch = &mips.chain;
    let mut gp = vec![0.0; 3 * ch.diffuse_offset];
    for k in 0..ch.levels.len() {
        let (dirs, _) = level_tables(ch.levels[k]);
        let (src, sres) = (ch.source[k], ch.levels[ch.source[k]]);
        let (sdirs, omega) = level_tables(sres);
        let a2 = ch.roughness[k].powi(4);
        for (t, &r) in dirs.iter().enumerate() {
            let o = ch.offsets[k] + t;
            for (s, &l) in sdirs.iter().enumerate() {
                let w = prefilter_weight(l, r, a2, ch.cos_cut[k], omega[s % (sres * sres)]);
                if w != 0.0 {
                    (0..3).for_each(|c| gp[3 * (ch.offsets[src] + s) + c] += w / mips.wsum[o] * grad_maps[3 * o + c]);
                }
            }
        }
    }
    let k = ch.levels.len() - 1;
    let res = ch.levels[k];
    let (dirs, omega) = level_tables(res);
    for (t, &n) in dirs.iter().enumerate() {
        for (s, &l) in dirs.iter().enumerate() {
            let w = n.dot(l).clamp(0.0, DIFFUSE_COS_MAX) * omega[s % (res * res)] / std::f64::consts::PI;
            (0..3).for_each(|c| gp[3 * (ch.offsets[k] + s) + c] += w * grad_maps[3 * (ch.diffuse_offset + t) + c]);
        }
    }
    for k in (1..ch.levels.len()).rev() {
        let (res, fine) = (ch.levels[k], ch.levels[k - 1]);
        for t in 0..6 * fine * fine {
            let (f, y, x) = (t / (fine * fine), (t / fine) % fine, t % fine);
            let p = ch.offsets[k] + f * res * res + (y / 2) * res + x / 2;
            (0..3).for_each(|c| gp[3 * (ch.offsets[k - 1] + t) + c] += 0.25 * gp[3 * p + c]);
        }
    }
    let r0 = ch.levels[0];
    gp.truncate(18 * r0 * r0);
    gp
}

fn radical_inverse(i: u32) -> f64 {
    f64::from(i.reverse_bits()) * 2.328_306_436_538_696_3e-10
}

/// The DFG integrand at one GGX-distributed half vector (cos θh, φ): ((1 − Fc)·Gv, Fc·Gv), 0 if
/// N·L ≤ 0.
pub fn dfg_sample(r: f64, nov: f64, cos_h: f64, phi: f64) -> (f64, f64) {
    let a2 = (r * r).powi(2);
    let v = DVec3::new((1.0 - nov * nov).sqrt(), 0.0, nov);
    let sin_h = (1.0 - cos_h * cos_h).max(0.0).sqrt();
    let h = DVec3::new(sin_h * phi.cos(), sin_h * phi.sin(), cos_h);
    let voh = v.dot(h);
    let l = 2.0 * voh * h - v;
    let nol = l.z;
    if nol <= 0.0 {
        return (0.0, 0.0);
    }
    let vh = voh.max(0.0);
    let vis = 0.5 / (nol * (nov * nov * (1.0 - a2) + a2).sqrt() + nov * (nol * nol * (1.0 - a2) + a2).sqrt());
    let gv = vis * 4.0 * nol * vh / cos_h;
    let fc = (1.0 - vh).powi(5);
    ((1.0 - fc) * gv, fc * gv)
}

/// GGX importance sampling: cos θh of a uniform u.
pub fn ggx_cos(r: f64, u: f64) -> f64 {
    let a2 = (r * r).powi(2);
    ((1.0 - u) / (1.0 + (a2 - 1.0) * u)).sqrt()
}

/// LUT texel (row i = roughness, column j = NoV) with the GPU's Hammersley set of `samples`.
pub fn brdf_lut_texel(i: usize, j: usize, samples: u32) -> (f64, f64) {
    let r = (i as f64 + 0.5) / LUT_RES as f64;
    let nov = (j as f64 + 0.5) / LUT_RES as f64;
    let (mut a, mut b) = (0.0, 0.0);
    for s in 0..samples {
        let phi = std::f64::consts::TAU * f64::from(s) / f64::from(samples);
        let (da, db) = dfg_sample(r, nov, ggx_cos(r, radical_inverse(s)), phi);
        a += da;
        b += db;
    }
    (a / f64::from(samples), b / f64::from(samples))
}

/// The DFG integral by an n×n midpoint rule in the GGX-sampling variables (u, φ/2π): an
/// independent numerical integration of what the LUT estimates.
pub fn dfg_quadrature(r: f64, nov: f64, n: usize) -> (f64, f64) {
    let (mut a, mut b) = (0.0, 0.0);
    for iu in 0..n {
        let cos_h = ggx_cos(r, (iu as f64 + 0.5) / n as f64);
        for ip in 0..n {
            let (da, db) = dfg_sample(r, nov, cos_h, std::f64::consts::TAU * (ip as f64 + 0.5) / n as f64);
            a += da;
            b += db;
        }
    }
    let m = (n * n) as f64;
    (a / m, b / m)
}

/// Bilinear LUT lookup (texel coordinate uv·256 − 0.5, clamped) → (A, B) and the taps' weights.
pub fn lut_sample(lut: &[f64], nov: f64, r: f64) -> (f64, f64) {
    let n = LUT_RES as f64;
    let tx = (nov * n - 0.5).clamp(0.0, n - 1.0);
    let ty = (r * n - 0.5).clamp(0.0, n - 1.0);
    let (x0, y0) = ((tx.floor() as usize).min(LUT_RES - 2), (ty.floor() as usize).min(LUT_RES - 2));
    let (fx, fy) = (tx - x0 as f64, ty - y0 as f64);
    let at = |y: usize, x: usize, c: usize| lut[2 * (y * LUT_RES + x) + c];
    let lerp = |c| {
        let a = at(y0, x0, c) * (1.0 - fx) + at(y0, x0 + 1, c) * fx;
        let b = at(y0 + 1, x0, c) * (1.0 - fx) + at(y0 + 1, x0 + 1, c) * fx;
        a * (1.0 - fy) + b * fy
    };
    (lerp(0), lerp(1))
}

/// The derivatives of [`lut_sample`] by n·v and by r: ((dA, dB)/dnov, (dA, dB)/dr), zero where
/// the coordinate is clamped (closed interval).
pub fn lut_grad(lut: &[f64], nov: f64, r: f64) -> ((f64, f64), (f64, f64)) {
    let n = LUT_RES as f64;
    let (rx, ry) = (nov * n - 0.5, r * n - 0.5);
    let (tx, ty) = (rx.clamp(0.0, n - 1.0), ry.clamp(0.0, n - 1.0));
    let (x0, y0) = ((tx.floor() as usize).min(LUT_RES - 2), (ty.floor() as usize).min(LUT_RES - 2));
    let (fx, fy) = (tx - x0 as f64, ty - y0 as f64);
    let at = |y: usize, x: usize, c: usize| lut[2 * (y * LUT_RES + x) + c];
    let inside = |t: f64| if (0.0..=n - 1.0).contains(&t) { n } else { 0.0 };
    let dx = |c| {
        inside(rx)
            * ((at(y0, x0 + 1, c) - at(y0, x0, c)) * (1.0 - fy) + (at(y0 + 1, x0 + 1, c) - at(y0 + 1, x0, c)) * fy)
    };
    let dy = |c| {
        inside(ry)
            * ((at(y0 + 1, x0, c) - at(y0, x0, c)) * (1.0 - fx) + (at(y0 + 1, x0 + 1, c) - at(y0, x0 + 1, c)) * fx)
    };
    ((dx(0), dx(1)), (dy(0), dy(1)))
}

/// Everything the shading of one pixel computes.
#[derive(Clone, Debug, Default)]
pub struct Shaded {
    /// Foreground pixel.
    pub fg: bool,
    /// Albedo before / after the clamp.
    pub raw_a: [f64; 3],
    /// Clamped albedo.
    pub a: [f64; 3],
    /// Metallic.
    pub m: f64,
    /// The diffuse weight: 1 under GS-2M's rule, 1 − m with a learned metallic.
    pub kd: f64,
    /// Alpha (the shading detaches it).
    pub alpha: f64,
    /// The roughness feature before the clamp.
    pub raw_r: f64,
    /// The learned metallic feature before the clamp (0 under the rule).
    pub raw_m: f64,
    /// r = 0.04 + 0.96·clamp(R, 0, 1).
    pub r: f64,
    /// World normal.
    pub n: DVec3,
    /// |Rᵀ·N_cam| before the normalisation.
    pub n_len: f64,
    /// Unit direction to the camera.
    pub v: DVec3,
    /// n·v.
    pub nv: f64,
    /// Reflection direction.
    pub refl: DVec3,
    /// Lower level and weight of the upper one.
    pub l0: usize,
    /// Weight of level l0 + 1.
    pub fl: f64,
    /// Irradiance, prefiltered radiance, LUT (A, B).
    pub irr: [f64; 3],
    /// Prefiltered radiance.
    pub pref: [f64; 3],
    /// LUT (A, B).
    pub ab: (f64, f64),
    /// Diffuse and specular terms.
    pub diff: [f64; 3],
    /// Specular term.
    pub spec: [f64; 3],
}

fn sample(maps: &[f64], offset: usize, res: usize, d: DVec3) -> [f64; 3] {
    let mut c = [0.0; 3];
    for (t, w) in footprint(d, res) {
        (0..3).for_each(|k| c[k] += w * maps[3 * (offset + t) + k]);
    }
    c
}

/// dL/dd of Σ_c gc_c·sample(d)_c: the bilinear weights' derivatives through [`footprint_dt`].
fn sample_grad(maps: &[f64], offset: usize, res: usize, d: DVec3, gc: [f64; 3]) -> DVec3 {
    let taps = footprint(d, res);
    let c: [f64; 4] = std::array::from_fn(|j| (0..3).map(|k| gc[k] * maps[3 * (offset + taps[j].0) + k]).sum());
    let (fx, fy) = (taps[1].1 + taps[3].1, taps[2].1 + taps[3].1);
    let (tu, tv) = footprint_dt(d, res);
    ((1.0 - fy) * (c[1] - c[0]) + fy * (c[3] - c[2])) * tu + ((1.0 - fx) * (c[2] - c[0]) + fx * (c[3] - c[1])) * tv
}

/// The G-buffer's material layout: F features, and where the metallic comes from.
#[derive(Clone, Copy, Debug)]
pub struct Features {
    /// F.
    pub count: usize,
    /// The metallic's source.
    pub metallic: Metallic,
}

/// Shades pixel p of a G-buffer (`gb` = that pixel's channels from channel 0 of the layout).
pub fn shade_pixel(
    gb: &[f64],
    f: Features,
    cam: &Camera,
    chain: &Chain,
    maps: &[f64],
    lut: &[f64],
    p: usize,
) -> Shaded {
    let (metallic, f) = (f.metallic, f.count);
    let mut s = Shaded::default();
    let nc = DVec3::new(gb[3], gb[4], gb[5]);
    s.alpha = gb[7 + f];
    s.fg = s.alpha > SHADE_ALPHA_MIN && nc.length_squared() > 1e-12;
    if !s.fg {
        return s;
    }
    let rt = cam.rotation().transpose();
    s.n_len = (rt * nc).length();
    s.n = rt * nc / s.n_len;
    let (x, y) = ((p % cam.width) as f64, (p / cam.width) as f64);
    let ray = DVec3::new((x + 0.5 - cam.cx()) / cam.fx(), (y + 0.5 - cam.cy()) / cam.fy(), 1.0);
    s.v = -(rt * ray).normalize();
    s.nv = s.n.dot(s.v);
    let nov = s.nv.clamp(1e-4, 1.0);
    s.refl = 2.0 * s.nv.max(0.0) * s.n - s.v;
    s.raw_a = [gb[7], gb[8], gb[9]];
    s.a = s.raw_a.map(|v| v.clamp(0.0, 1.0));
    s.raw_r = gb[10];
    s.r = 0.04 + 0.96 * s.raw_r.clamp(0.0, 1.0);
    s.m = match metallic {
        Metallic::Rule => (1.0 - s.raw_r).clamp(0.0, 1.0) * s.alpha,
        Metallic::Learned => {
            s.raw_m = gb[11];
            s.raw_m.clamp(0.0, 1.0)
        }
    };
    let l = chain.levels.len();
    s.irr = sample(maps, chain.diffuse_offset, LIGHT_MIN_RES as usize, s.n);
    let mip = mip_level(s.r, l);
    s.l0 = (mip.floor() as usize).min(l.max(2) - 2);
    s.fl = if l < 2 { 0.0 } else { mip - s.l0 as f64 };
    let lo = sample(maps, chain.offsets[s.l0], chain.levels[s.l0], s.refl);
    let hi = if l >= 2 { sample(maps, chain.offsets[s.l0 + 1], chain.levels[s.l0 + 1], s.refl) } else { [0.0; 3] };
    s.pref = std::array::from_fn(|c| (1.0 - s.fl) * lo[c] + s.fl * hi[c]);
    s.ab = lut_sample(lut, nov, s.r);
    s.kd = if metallic == Metallic::Learned { 1.0 - s.m } else { 1.0 };
    for c in 0..3 {
        let f0 = 0.04 * (1.0 - s.m) + s.a[c] * s.m;
        s.diff[c] = s.kd * s.irr[c] * s.a[c];
        s.spec[c] = s.pref[c] * (f0 * s.ab.0 + s.ab.1);
    }
    s
}

/// The reference `shade`: `[P, 9]` (pbr, diffuse, specular) of a G-buffer `[P, stride]` whose
/// channel 0 is at `offset`.
#[allow(clippy::too_many_arguments)]
pub fn shade(
    gbuffer: &[f64],
    stride: usize,
    offset: usize,
    f: Features,
    cam: &Camera,
    mips: &Mips,
    lut: &[f64],
    bg: [f64; 3],
) -> Vec<f64> {
    let n = cam.width * cam.height;
    let mut out = vec![0.0; 9 * n];
    for p in 0..n {
        let s = shade_pixel(&gbuffer[p * stride + offset..], f, cam, &mips.chain, &mips.maps, lut, p);
        for c in 0..3 {
            if s.fg {
                out[9 * p + c] = (s.diff[c] + s.spec[c]).clamp(0.0, 1.0);
                out[9 * p + 3 + c] = s.diff[c];
                out[9 * p + 6 + c] = s.spec[c];
            } else {
                out[9 * p + c] = bg[c];
            }
        }
    }
    out
}

/// The reference `shade_backward` for dL/dpbr `v_pbr` `[P, 3]`: (dL/dgbuffer `[P, 7 + F + 2]`
/// — the albedo slots, the normal and roughness slots where `grads` asks, a learned metallic's
/// slot —, dL/dmaps
/// `[total_texels, 3]`).
#[allow(clippy::too_many_arguments)]
pub fn shade_backward(
    gbuffer: &[f64],
    stride: usize,
    offset: usize,
    f: Features,
    cam: &Camera,
    mips: &Mips,
    lut: &[f64],
    v_pbr: &[f64],
    grads: ShadeGrads,
) -> (Vec<f64>, Vec<f64>) {
    let n = cam.width * cam.height;
    let vs = 7 + f.count + 2;
    let learned = f.metallic == Metallic::Learned;
    let ch = &mips.chain;
    let mut vg = vec![0.0; vs * n];
    let mut gm = vec![0.0; 3 * ch.total_texels];
    for p in 0..n {
        let s = shade_pixel(&gbuffer[p * stride + offset..], f, cam, ch, &mips.maps, lut, p);
        if !s.fg {
            continue;
        }
        let mut d_irr = [0.0; 3];
        let mut d_pref = [0.0; 3];
        let (mut d_ab, mut d_m) = ((0.0, 0.0), 0.0);
        for c in 0..3 {
            let rgb = s.diff[c] + s.spec[c];
            let g = if (0.0..=1.0).contains(&rgb) { v_pbr[3 * p + c] } else { 0.0 };
            if (0.0..=1.0).contains(&s.raw_a[c]) {
                vg[vs * p + 7 + c] += g * (s.kd * s.irr[c] + s.pref[c] * s.ab.0 * s.m);
            }
            let f0 = 0.04 * (1.0 - s.m) + s.a[c] * s.m;
            d_irr[c] = g * s.kd * s.a[c];
            d_pref[c] = g * (f0 * s.ab.0 + s.ab.1);
            d_ab.0 += g * s.pref[c] * f0;
            d_ab.1 += g * s.pref[c];
            d_m += g * s.pref[c] * (s.a[c] - 0.04) * s.ab.0;
            if learned {
                d_m -= g * s.irr[c] * s.a[c];
            }
        }
        let nov = s.nv.clamp(1e-4, 1.0);
        let (lut_nov, lut_r) = lut_grad(lut, nov, s.r);
        let levels = ch.levels.len();
        let (lo, hi) = (s.l0, (s.l0 + 1).min(levels - 1));
        if learned && (0.0..=1.0).contains(&s.raw_m) {
            vg[vs * p + 11] += d_m;
        }
        if grads.roughness && (0.0..=1.0).contains(&s.raw_r) {
            let mut d_r = d_ab.0 * lut_r.0 + d_ab.1 * lut_r.1;
            if levels >= 2 {
                let (a, b) = (
                    sample(&mips.maps, ch.offsets[lo], ch.levels[lo], s.refl),
                    sample(&mips.maps, ch.offsets[hi], ch.levels[hi], s.refl),
                );
                d_r += (0..3).map(|c| d_pref[c] * (b[c] - a[c])).sum::<f64>() * mip_level_grad(s.r, levels);
            }
            let d_rule = if learned { 0.0 } else { s.alpha * d_m };
            vg[vs * p + 10] += 0.96 * d_r - d_rule;
        }
        if grads.normal {
            let mut d_n = sample_grad(&mips.maps, ch.diffuse_offset, LIGHT_MIN_RES as usize, s.n, d_irr);
            let mut d_refl = (1.0 - s.fl) * sample_grad(&mips.maps, ch.offsets[lo], ch.levels[lo], s.refl, d_pref);
            if levels >= 2 {
                d_refl += s.fl * sample_grad(&mips.maps, ch.offsets[hi], ch.levels[hi], s.refl, d_pref);
            }
            if s.nv > 0.0 {
                d_n += 2.0 * (s.n.dot(d_refl) * s.v + s.nv * d_refl);
            }
            if (1e-4..=1.0).contains(&s.nv) {
                d_n += (d_ab.0 * lut_nov.0 + d_ab.1 * lut_nov.1) * s.v;
            }
            let d_nc = cam.rotation() * ((d_n - s.n * s.n.dot(d_n)) / s.n_len);
            (0..3).for_each(|k| vg[vs * p + 3 + k] += d_nc[k]);
        }
        let mut add = |offset: usize, taps: [(usize, f64); 4], scale: f64, d: [f64; 3]| {
            for (t, w) in taps {
                (0..3).for_each(|c| gm[3 * (offset + t) + c] += scale * w * d[c]);
            }
        };
        add(ch.diffuse_offset, footprint(s.n, LIGHT_MIN_RES as usize), 1.0, d_irr);
        add(ch.offsets[s.l0], footprint(s.refl, ch.levels[s.l0]), 1.0 - s.fl, d_pref);
        if ch.levels.len() >= 2 {
            add(ch.offsets[s.l0 + 1], footprint(s.refl, ch.levels[s.l0 + 1]), s.fl, d_pref);
        }
    }
    (vg, gm)
}
