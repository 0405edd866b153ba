//! Per-Gaussian projection (spec §1) and its analytic backward (spec §4, from the projected
//! quantities back to μ, q, s, o, colours/SH and features). Mirrors the GPU's project kernels.

use glam::{DMat3, DVec3};

use super::math::{normalize_quat, normalize_quat_backward, outer, quat_to_rotmat, quat_to_rotmat_backward};
use super::sh::{eval_sh, eval_sh_backward};
use super::{
    Camera, GaussianGrads, Gaussians, Projected, ProjectedGrads, RenderOptions, ALPHA_MIN, BASE_CHANNELS, COV_BLUR,
    EIG_FLOOR, FRUSTUM_CLAMP, TILE,
};

/// Colour intermediates of one visible Gaussian.
enum ColorState {
    Rgb,
    Sh {
        degree: u32,
        /// normalize(μ − C).
        dir: DVec3,
        /// |μ − C|.
        dist: f64,
        /// Σ sh·Y + 0.5 before the clamp at 0.
        raw: [f64; 3],
    },
}

/// Everything the forward computes for one visible Gaussian (recomputed by the backward).
struct Forward {
    mu: DVec3,
    /// Camera-space mean p = R μ + t.
    p: DVec3,
    qhat: [f64; 4],
    qlen: f64,
    rq: DMat3,
    s: DVec3,
    sigma_c: DMat3,
    /// u (resp. v) is clamped to the frustum limits: no gradient through uc (resp. vc).
    u_clamped: bool,
    v_clamped: bool,
    uc: f64,
    vc: f64,
    /// The two rows of the Jacobian J.
    j0: DVec3,
    j1: DVec3,
    /// Σ2 = [[a, b], [b, c]] (blur included) and its determinant.
    cov2: [f64; 3],
    det: f64,
    conic: [f64; 3],
    mean2d: [f64; 2],
    radius: u32,
    rect: [u32; 4],
    color: ColorState,
    col: [f64; 3],
    /// Index of the smallest scale (the normal's column of Rq) and the fixed sign ±1.
    axis: usize,
    sign: f64,
    /// World normal n (signed), camera normal R n, plane distance n·(C − μ).
    n: DVec3,
    nc: DVec3,
    dist: f64,
}

fn dvec3(a: [f64; 3]) -> DVec3 {
    DVec3::new(a[0], a[1], a[2])
}

/// The spec's frustum limits (lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos).
fn frustum_limits(cam: &Camera) -> [f64; 4] {
    let (w, h) = (cam.width as f64, cam.height as f64);
    let (fx, fy, cx, cy) = (cam.fx(), cam.fy(), cam.cx(), cam.cy());
    [
        cx / fx + FRUSTUM_CLAMP * w / fx,
        (w - cx) / fx + FRUSTUM_CLAMP * w / fx,
        cy / fy + FRUSTUM_CLAMP * h / fy,
        (h - cy) / fy + FRUSTUM_CLAMP * h / fy,
    ]
}

/// Tile index range [lo, hi) of the interval [m − r, m + r] (spec §1 step 7).
fn tile_range(m: f64, r: f64, tiles: usize) -> (u32, u32) {
    let t = TILE as f64;
    let n = tiles as f64;
    let lo = ((m - r) / t).floor().clamp(0.0, n);
    let hi = (((m + r) / t).floor() + 1.0).clamp(0.0, n);
    (lo as u32, hi as u32)
}

/// Projects Gaussian `i`; None when culled.
fn forward_one(g: &Gaussians, i: usize, cam: &Camera, opts: &RenderOptions) -> Option<Forward> {
    let rot = cam.rotation();
    let mu = dvec3(g.means[i]);
    let p = rot * mu + cam.translation();
    // Positive phrasing: a NaN depth or opacity fails the test and is culled.
    let visible = p.z > opts.near && p.z < opts.far && g.opacities[i] >= ALPHA_MIN;
    if !visible {
        return None;
    }
    let (qhat, qlen) = normalize_quat(g.quats[i]);
    let rq = quat_to_rotmat(qhat);
    let s = dvec3(g.scales[i]);
    let m3 = rq * DMat3::from_diagonal(s);
    let sigma_c = rot * (m3 * m3.transpose()) * rot.transpose();

    let (fx, fy, cx, cy) = (cam.fx(), cam.fy(), cam.cx(), cam.cy());
    let [lxn, lxp, lyn, lyp] = frustum_limits(cam);
    let (u, v) = (p.x / p.z, p.y / p.z);
    let u_clamped = u < -lxn || u > lxp;
    let v_clamped = v < -lyn || v > lyp;
    let uc = u.clamp(-lxn, lxp);
    let vc = v.clamp(-lyn, lyp);
    let j0 = DVec3::new(fx / p.z, 0.0, -fx * uc / p.z);
    let j1 = DVec3::new(0.0, fy / p.z, -fy * vc / p.z);
    let a = j0.dot(sigma_c * j0) + COV_BLUR;
    let b = j0.dot(sigma_c * j1);
    let c = j1.dot(sigma_c * j1) + COV_BLUR;
    let det = a * c - b * b;
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    let conic = [c / det, -b / det, a / det];
    let mean2d = [fx * u + cx, fy * v + cy];

    let mid = 0.5 * (a + c);
    let lambda1 = mid + (mid * mid - det).max(EIG_FLOOR).sqrt();
    let r = (3.0 * lambda1.sqrt()).ceil();
    let (tiles_x, tiles_y) = cam.tiles();
    let (x0, x1) = tile_range(mean2d[0], r, tiles_x);
    let (y0, y1) = tile_range(mean2d[1], r, tiles_y);
    if x1 <= x0 || y1 <= y0 {
        return None;
    }

    let centre = cam.centre();
    let k = g.num_coeffs;
    let coeffs = &g.colors[i * k * 3..(i + 1) * k * 3];
    let (color, col) = match g.sh_degree {
        None => (ColorState::Rgb, [coeffs[0], coeffs[1], coeffs[2]]),
        Some(degree) => {
            let to = mu - centre;
            let dist = to.length();
            let dir = to / dist;
            let sh = eval_sh(degree, coeffs, dir.to_array());
            let raw = sh.map(|x| x + 0.5);
            (ColorState::Sh { degree, dir, dist, raw }, raw.map(|x| x.max(0.0)))
        }
    };

    // Smallest scale, ties to the lowest index.
    let mut axis = 0;
    for j in 1..3 {
        if s[j] < s[axis] {
            axis = j;
        }
    }
    let col_k = rq.col(axis);
    let sign = if col_k.dot(centre - mu) < 0.0 { -1.0 } else { 1.0 };
    let n = col_k * sign;
    let nc = rot * n;
    let dist = n.dot(centre - mu);

    Some(Forward {
        mu,
        p,
        qhat,
        qlen,
        rq,
        s,
        sigma_c,
        u_clamped,
        v_clamped,
        uc,
        vc,
        j0,
        j1,
        cov2: [a, b, c],
        det,
        conic,
        mean2d,
        radius: r as u32,
        rect: [x0, y0, x1, y1],
        color,
        col,
        axis,
        sign,
        n,
        nc,
        dist,
    })
}

/// A culled Gaussian's projection: radius 0 and everything zero.
fn culled(num_channels: usize) -> Projected {
    Projected {
        mean2d: [0.0; 2],
        conic: [0.0; 3],
        depth: 0.0,
        radius: 0,
        rect: [0; 4],
        opacity: 0.0,
        channels: vec![0.0; num_channels],
    }
}

/// Spec §1: projects every Gaussian (one [`Projected`] per Gaussian; culled ones have radius 0).
pub fn project(g: &Gaussians, cam: &Camera, opts: &RenderOptions) -> Vec<Projected> {
    g.check();
    let nf = g.num_features;
    (0..g.len())
        .map(|i| match forward_one(g, i, cam, opts) {
            None => culled(BASE_CHANNELS + nf),
            Some(f) => {
                let mut channels = Vec::with_capacity(BASE_CHANNELS + nf);
                channels.extend_from_slice(&f.col);
                channels.extend_from_slice(&f.nc.to_array());
                channels.push(f.dist);
                channels.extend_from_slice(&g.features[i * nf..(i + 1) * nf]);
                Projected {
                    mean2d: f.mean2d,
                    conic: f.conic,
                    depth: f.p.z,
                    radius: f.radius,
                    rect: f.rect,
                    opacity: g.opacities[i],
                    channels,
                }
            }
        })
        .collect()
}

/// All-zero [`GaussianGrads`] shaped like `g`.
fn zero_grads(g: &Gaussians) -> GaussianGrads {
    let n = g.len();
    GaussianGrads {
        means: vec![[0.0; 3]; n],
        quats: vec![[0.0; 4]; n],
        scales: vec![[0.0; 3]; n],
        opacities: vec![0.0; n],
        colors: vec![0.0; g.colors.len()],
        features: vec![0.0; g.features.len()],
        means2d: vec![[0.0; 2]; n],
        means2d_abs: vec![[0.0; 2]; n],
    }
}

/// Backward of conic = inverse of Σ2 = [[a, b], [b, c]]: dL/d(a, b, c) from dL/d(A, B, C).
fn conic_backward(cov2: [f64; 3], det: f64, dconic: [f64; 3]) -> [f64; 3] {
    let [a, b, c] = cov2;
    let [da_, db_, dc_] = dconic; // dL/dA, dL/dB, dL/dC
    let d2 = det * det;
    // A = c/det, B = −b/det, C = a/det, det = ac − b².
    let ga = da_ * (-c * c / d2) + db_ * (b * c / d2) + dc_ * (1.0 / det - a * c / d2);
    let gb = da_ * (2.0 * b * c / d2) + db_ * (-1.0 / det - 2.0 * b * b / d2) + dc_ * (2.0 * a * b / d2);
    let gc = da_ * (1.0 / det - a * c / d2) + db_ * (a * b / d2) + dc_ * (-a * a / d2);
    [ga, gb, gc]
}

/// Spec §4 from the projections back to the inputs: chains `v` (one [`ProjectedGrads`] per
/// Gaussian, e.g. from [`rasterize_backward`](super::rasterize_backward)) through §1. `p` decides
/// which Gaussians are visible (radius > 0); the intermediates are recomputed from `g`.
pub fn project_backward(
    g: &Gaussians,
    cam: &Camera,
    opts: &RenderOptions,
    p: &[Projected],
    v: &[ProjectedGrads],
) -> GaussianGrads {
    g.check();
    assert_eq!(p.len(), g.len(), "one projection per Gaussian");
    assert_eq!(v.len(), g.len(), "one gradient per Gaussian");
    let mut out = zero_grads(g);
    let rot = cam.rotation();
    let centre = cam.centre();
    let (fx, fy) = (cam.fx(), cam.fy());
    let nf = g.num_features;
    let k = g.num_coeffs;
    for i in 0..g.len() {
        if p[i].radius == 0 {
            continue;
        }
        let Some(f) = forward_one(g, i, cam, opts) else {
            continue;
        };
        let vi = &v[i];
        assert_eq!(vi.channels.len(), BASE_CHANNELS + nf, "channel gradient length");
        out.opacities[i] = vi.opacity;
        out.means2d[i] = vi.mean2d;
        out.means2d_abs[i] = vi.mean2d_abs;
        out.features[i * nf..(i + 1) * nf].copy_from_slice(&vi.channels[BASE_CHANNELS..]);

        let mut dmu = DVec3::ZERO;
        let mut dp = DVec3::ZERO;
        let mut drq = DMat3::ZERO;
        let mut ds = DVec3::ZERO;
        let z = f.p.z;

        // mean2d = (fx·x/z + cx, fy·y/z + cy).
        let [dmx, dmy] = vi.mean2d;
        dp.x += dmx * fx / z;
        dp.y += dmy * fy / z;
        dp.z += -(dmx * fx * f.p.x + dmy * fy * f.p.y) / (z * z);

        // conic → Σ2 → (Σc, J).
        let [ga, gb, gc] = conic_backward(f.cov2, f.det, vi.conic);
        // a = j0ᵀΣc j0, b = j0ᵀΣc j1, c = j1ᵀΣc j1 (the blur is constant).
        let dsigma_c = outer(f.j0, f.j0) * ga + outer(f.j0, f.j1) * gb + outer(f.j1, f.j1) * gc;
        let sj0 = f.sigma_c * f.j0;
        let sj1 = f.sigma_c * f.j1;
        let dj0 = sj0 * (2.0 * ga) + sj1 * gb;
        let dj1 = sj0 * gb + sj1 * (2.0 * gc);
        // J = [[fx/z, 0, −fx·uc/z], [0, fy/z, −fy·vc/z]], uc = x/z unless clamped.
        dp.z += -dj0.x * fx / (z * z) + dj0.z * fx * f.uc / (z * z);
        dp.z += -dj1.y * fy / (z * z) + dj1.z * fy * f.vc / (z * z);
        let duc = -dj0.z * fx / z;
        let dvc = -dj1.z * fy / z;
        if !f.u_clamped {
            dp.x += duc / z;
            dp.z += -duc * f.p.x / (z * z);
        }
        if !f.v_clamped {
            dp.y += dvc / z;
            dp.z += -dvc * f.p.y / (z * z);
        }
        // Σc = R Σ3 Rᵀ, Σ3 = M Mᵀ, M = Rq diag(s).
        let dsigma3 = rot.transpose() * dsigma_c * rot;
        let m3 = f.rq * DMat3::from_diagonal(f.s);
        let dm3 = (dsigma3 + dsigma3.transpose()) * m3;
        drq += dm3 * DMat3::from_diagonal(f.s);
        for j in 0..3 {
            ds[j] += f.rq.col(j).dot(dm3.col(j));
        }

        // Colour.
        let dcol = [vi.channels[0], vi.channels[1], vi.channels[2]];
        let base = i * k * 3;
        match &f.color {
            ColorState::Rgb => out.colors[base..base + 3].copy_from_slice(&dcol),
            ColorState::Sh { degree, dir, dist, raw } => {
                let masked = [0, 1, 2].map(|c| if raw[c] < 0.0 { 0.0 } else { dcol[c] });
                let coeffs = &g.colors[base..base + k * 3];
                let (dcoeffs, ddir) = eval_sh_backward(*degree, coeffs, dir.to_array(), masked);
                out.colors[base..base + k * 3].copy_from_slice(&dcoeffs);
                // dir = (μ − C)/|μ − C|.
                let ddir = DVec3::from_array(ddir);
                dmu += (ddir - *dir * dir.dot(ddir)) / *dist;
            }
        }

        // Normal and distance: n_c = R n, d = n·(C − μ), n = sign·Rq[:, axis].
        let dnc = DVec3::new(vi.channels[3], vi.channels[4], vi.channels[5]);
        let dd = vi.channels[6];
        let dn = rot.transpose() * dnc + (centre - f.mu) * dd;
        dmu += -f.n * dd;
        let mut cols = [drq.x_axis, drq.y_axis, drq.z_axis];
        cols[f.axis] += dn * f.sign;
        drq = DMat3::from_cols(cols[0], cols[1], cols[2]);

        // Rq → q̂ → q; p → μ.
        let dqhat = quat_to_rotmat_backward(f.qhat, &drq);
        out.quats[i] = normalize_quat_backward(f.qhat, f.qlen, dqhat);
        out.scales[i] = ds.to_array();
        dmu += rot.transpose() * dp;
        out.means[i] = dmu.to_array();
    }
    out
}
