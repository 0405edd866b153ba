//! Bin + sort (spec §2), per-pixel blending (spec §3) and its analytic backward (spec §4, the
//! front-to-back replay form). Mirrors the GPU's intersect/sort and rasterize kernels.
//!
//! Forward and backward share one per-pixel replay (`trace_pixel`), so the backward takes exactly
//! the forward's decisions (which Gaussians are skipped, clamped, or stop the pixel).

use super::{
    Camera, GBuffer, GBufferGrads, Mode, Projected, ProjectedGrads, RenderOptions, ALPHA_MAX, ALPHA_MIN, BASE_CHANNELS,
    DEN_MIN, OBSERVE_T, TILE, T_MIN,
};

/// One Gaussian blended at one pixel.
struct Blend {
    id: usize,
    /// α as blended.
    alpha: f64,
    /// Transmittance in front of it.
    t: f64,
    /// exp(σ).
    vis: f64,
    /// α was clamped at 0.99 (no gradient to o and σ).
    clamped: bool,
    /// Pixel centre minus mean2d.
    dx: f64,
    dy: f64,
}

/// A pixel's replay: who was blended, and the final transmittance.
struct Trace {
    blends: Vec<Blend>,
    t_final: f64,
}

/// Visible Gaussians (radius > 0) ordered by depth ascending, ties by lower index.
fn depth_order(p: &[Projected]) -> Vec<u32> {
    let mut ids: Vec<u32> = (0..p.len() as u32).filter(|&i| p[i as usize].radius > 0).collect();
    ids.sort_by(|&a, &b| p[a as usize].depth.total_cmp(&p[b as usize].depth).then(a.cmp(&b)));
    ids
}

/// Slack of [`tile_hit_margin`] in the quadratic form (mirrors `TILE_HIT_SLACK` in common.wgsl).
pub const TILE_HIT_SLACK: f64 = 0.01;

/// The min over the pixel centres of tile (tx, ty) of q(d) = A·dx² + 2B·dx·dy + C·dy² (d = pixel
/// centre − mean2d; 0 when the mean lies among them), minus 2·ln(o / ALPHA_MIN) + slack: the
/// Gaussian can reach α ≥ ALPHA_MIN in the tile iff the margin is ≤ 0. A convex quadratic's
/// minimum over a rectangle that does not hold its centre lies on an edge.
pub fn tile_hit_margin(p: &Projected, tx: usize, ty: usize) -> f64 {
    let [a, b, c] = p.conic;
    let lo = [(tx * TILE) as f64 + 0.5 - p.mean2d[0], (ty * TILE) as f64 + 0.5 - p.mean2d[1]];
    let hi = [lo[0] + (TILE - 1) as f64, lo[1] + (TILE - 1) as f64];
    let thr = 2.0 * (p.opacity / ALPHA_MIN).ln() + TILE_HIT_SLACK;
    let qf = |x: f64, y: f64| a * x * x + 2.0 * b * x * y + c * y * y;
    let q = if lo[0] <= 0.0 && lo[1] <= 0.0 && hi[0] >= 0.0 && hi[1] >= 0.0 {
        0.0
    } else {
        [lo[0], hi[0]]
            .into_iter()
            .map(|x| qf(x, (-b * x / c).clamp(lo[1], hi[1])))
            .chain([lo[1], hi[1]].into_iter().map(|y| qf((-b * y / a).clamp(lo[0], hi[0]), y)))
            .fold(f64::INFINITY, f64::min)
    };
    q - thr
}

/// Spec §2: per tile (row-major, `ty * tiles_x + tx`), the ids of the Gaussians whose rect contains
/// it and which can reach α ≥ ALPHA_MIN at one of its pixels ([`tile_hit_margin`] ≤ 0), ordered by
/// depth ascending and then by index. The GPU bin + sort must reproduce this (up to rounding at
/// margin ≈ 0, where no pixel reaches ALPHA_MIN either way).
pub fn tile_lists(p: &[Projected], cam: &Camera) -> Vec<Vec<u32>> {
    let (tiles_x, tiles_y) = cam.tiles();
    let mut lists = vec![Vec::new(); tiles_x * tiles_y];
    for id in depth_order(p) {
        let [x0, y0, x1, y1] = p[id as usize].rect;
        for ty in y0 as usize..(y1 as usize).min(tiles_y) {
            for tx in x0 as usize..(x1 as usize).min(tiles_x) {
                if tile_hit_margin(&p[id as usize], tx, ty) <= 0.0 {
                    lists[ty * tiles_x + tx].push(id);
                }
            }
        }
    }
    lists
}

/// The viewing ray through the centre of pixel (px, py), with z = 1:
/// ((px + 0.5 − cx)/fx, (py + 0.5 − cy)/fy, 1).
pub fn pixel_ray(cam: &Camera, px: usize, py: usize) -> [f64; 3] {
    [(px as f64 + 0.5 - cam.cx()) / cam.fx(), (py as f64 + 0.5 - cam.cy()) / cam.fy(), 1.0]
}

/// Replays the blending loop of spec §3 at pixel (px, py) over `list`.
fn trace_pixel(p: &[Projected], list: &[u32], px: usize, py: usize, mode: Mode) -> Trace {
    let mut t = 1.0;
    let mut blends = Vec::new();
    for &id in list {
        let g = &p[id as usize];
        let dx = px as f64 + 0.5 - g.mean2d[0];
        let dy = py as f64 + 0.5 - g.mean2d[1];
        let [a, b, c] = g.conic;
        let sigma = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
        let vis = sigma.exp();
        let raw = g.opacity * vis;
        let (alpha, clamped) = match mode {
            Mode::Smooth => (raw, false),
            Mode::Exact => {
                if sigma > 0.0 {
                    continue;
                }
                let (alpha, clamped) = if raw > ALPHA_MAX { (ALPHA_MAX, true) } else { (raw, false) };
                if alpha < ALPHA_MIN {
                    continue;
                }
                if t * (1.0 - alpha) < T_MIN {
                    break;
                }
                (alpha, clamped)
            }
        };
        blends.push(Blend { id: id as usize, alpha, t, vis, clamped, dx, dy });
        t *= 1.0 - alpha;
    }
    Trace { blends, t_final: t }
}

/// Σ channel·α·T over the blended Gaussians.
fn accumulate(p: &[Projected], trace: &Trace, num_channels: usize) -> Vec<f64> {
    let mut acc = vec![0.0; num_channels];
    for bl in &trace.blends {
        let w = bl.alpha * bl.t;
        for (a, ch) in acc.iter_mut().zip(&p[bl.id].channels) {
            *a += ch * w;
        }
    }
    acc
}

/// den = −(normal · ray).
fn depth_den(acc: &[f64], ray: [f64; 3]) -> f64 {
    -(acc[3] * ray[0] + acc[4] * ray[1] + acc[5] * ray[2])
}

/// The plane depth distance / (−normal · ray) of blended channels, 0 where the plane is edge-on.
fn plane_depth(acc: &[f64], ray: [f64; 3]) -> f64 {
    let den = depth_den(acc, ray);
    if den > DEN_MIN {
        acc[6] / den
    } else {
        0.0
    }
}

/// The plane depth of the Gaussian whose blend takes the transmittance from above `t_cut` to at
/// or below it (the first surface), where it is in front of the camera; None if there is none.
fn first_surface(p: &[Projected], trace: &Trace, t_cut: f64, ray: [f64; 3]) -> Option<f64> {
    trace
        .blends
        .iter()
        .find(|bl| bl.t > t_cut && bl.t * (1.0 - bl.alpha) <= t_cut)
        .map(|bl| plane_depth(&p[bl.id].channels, ray))
        .filter(|&d| d > 0.0)
}

/// Channel count 7 + F, checked to agree over all projections.
fn num_channels(p: &[Projected]) -> usize {
    let kch = p.first().map_or(BASE_CHANNELS, |g| g.channels.len());
    assert!(kch >= BASE_CHANNELS, "a projection has fewer than 7 channels");
    assert!(p.iter().all(|g| g.channels.len() == kch), "projections disagree on channels");
    kch
}

/// The Gaussian list each pixel walks: its tile's list (Exact) or all visible ones (Smooth).
struct PixelLists {
    tiles: Vec<Vec<u32>>,
    all: Vec<u32>,
    tiles_x: usize,
    mode: Mode,
}

impl PixelLists {
    fn new(p: &[Projected], cam: &Camera, mode: Mode) -> Self {
        let (tiles_x, _) = cam.tiles();
        match mode {
            Mode::Exact => Self { tiles: tile_lists(p, cam), all: Vec::new(), tiles_x, mode },
            Mode::Smooth => Self { tiles: Vec::new(), all: depth_order(p), tiles_x, mode },
        }
    }
    fn get(&self, px: usize, py: usize) -> &[u32] {
        match self.mode {
            Mode::Exact => &self.tiles[(py / TILE) * self.tiles_x + px / TILE],
            Mode::Smooth => &self.all,
        }
    }
}

/// Spec §3: blends the projections into the G-buffer (colour, alpha, depth, normal, distance,
/// features) and counts per Gaussian the pixels where it is blended with T > 0.5.
pub fn rasterize(p: &[Projected], cam: &Camera, opts: &RenderOptions) -> GBuffer {
    let kch = num_channels(p);
    let nf = kch - BASE_CHANNELS;
    let (w, h) = (cam.width, cam.height);
    let lists = PixelLists::new(p, cam, opts.mode);
    let mut gb = GBuffer {
        width: w,
        height: h,
        num_features: nf,
        color: vec![0.0; w * h * 3],
        alpha: vec![0.0; w * h],
        depth: vec![0.0; w * h],
        normal: vec![0.0; w * h * 3],
        distance: vec![0.0; w * h],
        features: vec![0.0; w * h * nf],
        observe: vec![0; p.len()],
    };
    for py in 0..h {
        for px in 0..w {
            let pix = py * w + px;
            let trace = trace_pixel(p, lists.get(px, py), px, py, opts.mode);
            for bl in &trace.blends {
                if bl.t > OBSERVE_T {
                    gb.observe[bl.id] += 1;
                }
            }
            let acc = accumulate(p, &trace, kch);
            for c in 0..3 {
                gb.color[pix * 3 + c] = acc[c] + trace.t_final * opts.background[c];
                gb.normal[pix * 3 + c] = acc[3 + c];
            }
            gb.alpha[pix] = 1.0 - trace.t_final;
            gb.distance[pix] = acc[6];
            gb.features[pix * nf..(pix + 1) * nf].copy_from_slice(&acc[BASE_CHANNELS..]);
            let ray = pixel_ray(cam, px, py);
            gb.depth[pix] = match opts.first_surface {
                None => plane_depth(&acc, ray),
                Some(q) => first_surface(p, &trace, 1.0 - q, ray).unwrap_or_else(|| plane_depth(&acc, ray)),
            };
        }
    }
    gb
}

/// Entry `idx` of an upstream gradient map, an empty map reading as zero.
fn read(map: &[f64], idx: usize) -> f64 {
    if map.is_empty() {
        0.0
    } else {
        map[idx]
    }
}

/// Panics (programmer error) unless `map` is empty or has `len` entries.
fn check_len(map: &[f64], len: usize, name: &str) {
    assert!(map.is_empty() || map.len() == len, "{name} gradient has {} entries, not {len}", map.len());
}

/// Spec §4 for the rasterizer: dL/d(mean2d, conic, opacity, channels) per Gaussian, plus the AbsGS
/// sum of per-pixel |∂L/∂mean2d|, from the upstream map gradients `v`. Replays the forward's
/// decisions (Exact: tiles, skips, clamp, stop; Smooth: none).
pub fn rasterize_backward(
    p: &[Projected],
    cam: &Camera,
    opts: &RenderOptions,
    v: &GBufferGrads,
) -> Vec<ProjectedGrads> {
    let kch = num_channels(p);
    let nf = kch - BASE_CHANNELS;
    let (w, h) = (cam.width, cam.height);
    let npix = w * h;
    check_len(&v.color, npix * 3, "color");
    check_len(&v.alpha, npix, "alpha");
    check_len(&v.depth, npix, "depth");
    check_len(&v.normal, npix * 3, "normal");
    check_len(&v.distance, npix, "distance");
    check_len(&v.features, npix * nf, "features");
    let lists = PixelLists::new(p, cam, opts.mode);
    let mut out: Vec<ProjectedGrads> = p
        .iter()
        .map(|_| ProjectedGrads {
            mean2d: [0.0; 2],
            mean2d_abs: [0.0; 2],
            conic: [0.0; 3],
            opacity: 0.0,
            channels: vec![0.0; kch],
        })
        .collect();
    let bg = opts.background;
    for py in 0..h {
        for px in 0..w {
            let pix = py * w + px;
            let trace = trace_pixel(p, lists.get(px, py), px, py, opts.mode);
            if trace.blends.is_empty() {
                continue;
            }
            // g over the channels: colour, normal, distance, features.
            let mut g = vec![0.0; kch];
            for c in 0..3 {
                g[c] = read(&v.color, pix * 3 + c);
                g[3 + c] = read(&v.normal, pix * 3 + c);
            }
            g[6] = read(&v.distance, pix);
            for f in 0..nf {
                g[BASE_CHANNELS + f] = read(&v.features, pix * nf + f);
            }
            // Depth's share: depth = distance/den, den = −(normal·r).
            let gdepth = read(&v.depth, pix);
            if gdepth != 0.0 {
                let acc = accumulate(p, &trace, kch);
                let ray = pixel_ray(cam, px, py);
                let den = depth_den(&acc, ray);
                if den > DEN_MIN {
                    g[6] += gdepth / den;
                    for c in 0..3 {
                        g[3 + c] += gdepth * acc[6] * ray[c] / (den * den);
                    }
                }
            }
            // T_final enters alpha (1 − T) and colour (+ T·b).
            let gt_final = read(&v.alpha, pix) - (0..3).map(|c| bg[c] * read(&v.color, pix * 3 + c)).sum::<f64>();

            // Back to front: `behind` = Σ over later blends of channel·α·T.
            let mut behind = vec![0.0; kch];
            for bl in trace.blends.iter().rev() {
                let ch = &p[bl.id].channels;
                let gr = &mut out[bl.id];
                let w_i = bl.alpha * bl.t;
                let one_minus = 1.0 - bl.alpha;
                let mut dalpha = gt_final * trace.t_final / one_minus;
                for k in 0..kch {
                    gr.channels[k] += g[k] * w_i;
                    dalpha += g[k] * (ch[k] * bl.t - behind[k] / one_minus);
                    behind[k] += ch[k] * w_i;
                }
                if bl.clamped {
                    continue;
                }
                // α = o·exp(σ).
                gr.opacity += dalpha * bl.vis;
                let dsigma = dalpha * bl.alpha;
                let [a, b, c] = p[bl.id].conic;
                // σ = −½(A dx² + C dy²) − B dx dy, dx = px + ½ − m.x.
                let dmx = dsigma * (a * bl.dx + b * bl.dy);
                let dmy = dsigma * (c * bl.dy + b * bl.dx);
                gr.mean2d[0] += dmx;
                gr.mean2d[1] += dmy;
                gr.mean2d_abs[0] += dmx.abs();
                gr.mean2d_abs[1] += dmy.abs();
                gr.conic[0] += dsigma * (-0.5 * bl.dx * bl.dx);
                gr.conic[1] += dsigma * (-bl.dx * bl.dy);
                gr.conic[2] += dsigma * (-0.5 * bl.dy * bl.dy);
            }
        }
    }
    out
}
