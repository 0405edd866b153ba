//! f64 reference of the material losses: L_ro (method §2.8) and the edge-aware TVs (§2.6, §2.7),
//! with the GPU's conventions (see `crate::loss::roughness`, `crate::loss::smoothness`).
//! G-buffers are `[P, stride]` with channel 0 at `offset`; gradients `[P, 7 + F + 2]`.

use glam::{DMat3, DVec3};

use crate::reference::Camera;

/// What L_ro computes: the loss terms and dL/dR per pixel (unweighted: weight 1).
#[derive(Clone, Debug)]
pub struct RoOut {
    /// [L_ro, kept, valid, mean L_NCC over valid].
    pub terms: [f64; 4],
    /// e per pixel (0 where not kept).
    pub e: Vec<f64>,
    /// L_NCC per pixel (NaN where not valid).
    pub ncc: Vec<f64>,
}

fn ncc(a: &[f64], b: &[f64]) -> (f64, f64) {
    let n = a.len() as f64;
    let (sa, sb) = (a.iter().sum::<f64>(), b.iter().sum::<f64>());
    let saa: f64 = a.iter().map(|x| x * x).sum();
    let sbb: f64 = b.iter().map(|x| x * x).sum();
    let sab: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let cross = sab - sb / n * sa;
    let var_a = saa - sa / n * sa;
    let var_b = sbb - sb / n * sb;
    ((1.0 - cross * cross / (var_a * var_b + 1e-8)).clamp(0.0, 2.0), var_a)
}

fn sobel(p: &[f64], w: usize) -> Vec<f64> {
    let mut g = vec![0.0; p.len()];
    for j in 0..w as i64 {
        for i in 0..w as i64 {
            let (mut gx, mut gy) = (0.0, 0.0);
            for dj in -1..=1i64 {
                for di in -1..=1i64 {
                    let (x, y) = (i + di, j + dj);
                    if x < 0 || y < 0 || x >= w as i64 || y >= w as i64 {
                        continue;
                    }
                    let v = p[(y * w as i64 + x) as usize];
                    gx += di as f64 * if dj == 0 { 2.0 } else { 1.0 } * v;
                    gy += dj as f64 * if di == 0 { 2.0 } else { 1.0 } * v;
                }
            }
            g[(j * w as i64 + i) as usize] = (gx * gx + gy * gy + 1e-6).sqrt();
        }
    }
    g
}

fn bilinear(img: &dyn Fn(usize, usize) -> f64, w: usize, h: usize, s: [f64; 2], zero_pad: bool) -> f64 {
    let (sx, sy) =
        if zero_pad { (s[0], s[1]) } else { (s[0].clamp(0.0, (w - 1) as f64), s[1].clamp(0.0, (h - 1) as f64)) };
    let (x0, y0) = (sx.floor(), sy.floor());
    let (fx, fy) = (sx - x0, sy - y0);
    let mut v = 0.0;
    for (dx, dy, wt) in [
        (0.0, 0.0, (1.0 - fx) * (1.0 - fy)),
        (1.0, 0.0, fx * (1.0 - fy)),
        (0.0, 1.0, (1.0 - fx) * fy),
        (1.0, 1.0, fx * fy),
    ] {
        let (x, y) = (x0 + dx, y0 + dy);
        let (x, y) = if zero_pad { (x, y) } else { (x.min((w - 1) as f64), y.min((h - 1) as f64)) };
        if x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64 {
            v += wt * img(x as usize, y as usize);
        }
    }
    v
}

/// The reference L_ro with patch half-size `radius`; `gray` and `nb_gray` are `gray_scale` times
/// finer than the cameras (`loss::Gray`).
#[allow(clippy::too_many_arguments)]
pub fn roughness_loss(
    gb: &[f64],
    (stride, offset): (usize, usize),
    gray: &[f64],
    cam: &Camera,
    nb_gb: &[f64],
    (nb_stride, nb_offset): (usize, usize),
    nb_gray: &[f64],
    nb_cam: &Camera,
    f: usize,
    lambda_ref: f64,
    k_ro: f64,
    radius: usize,
    gray_scale: usize,
) -> RoOut {
    let rel: DMat3 = nb_cam.rotation() * cam.rotation().transpose();
    let t_rel = nb_cam.translation() - rel * cam.translation();
    let (w, h) = (cam.width, cam.height);
    let (nw, nh) = (nb_cam.width, nb_cam.height);
    let pw = 2 * radius + 1;
    let mut out = RoOut { terms: [0.0; 4], e: vec![0.0; w * h], ncc: vec![f64::NAN; w * h] };
    let (mut er, mut kept, mut valid, mut nsum) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let nb_depth = |x: usize, y: usize| nb_gb[(y * nw + x) * nb_stride + nb_offset + 8 + f];
    let sc = gray_scale as i64;
    let (gw, gh, ngw, ngh) = (w * gray_scale, h * gray_scale, nw * gray_scale, nh * gray_scale);
    let nb_g = |x: usize, y: usize| nb_gray[y * ngw + x];
    for p in 0..w * h {
        let b = p * stride + offset;
        let depth = gb[b + 8 + f];
        let n = DVec3::new(gb[b + 3], gb[b + 4], gb[b + 5]);
        let dist = gb[b + 6];
        let (x, y) = ((p % w) as f64, (p / w) as f64);
        let ray = DVec3::new((x + 0.5 - cam.cx()) / cam.fx(), (y + 0.5 - cam.cy()) / cam.fy(), 1.0);
        let xn = rel * (depth * ray) + t_rel;
        let q = [nb_cam.fx() * xn.x / xn.z + nb_cam.cx() - 0.5, nb_cam.fy() * xn.y / xn.z + nb_cam.cy() - 0.5];
        let inside = q[0] >= 0.0 && q[1] >= 0.0 && q[0] <= (nw - 1) as f64 && q[1] <= (nh - 1) as f64;
        if !(depth > 0.0 && dist > 0.0 && xn.z > 0.1 && inside) || xn.z - bilinear(&nb_depth, nw, nh, q, false) > 5e-4 {
            continue;
        }
        let nd = n / dist;
        let (mut pa, mut pb) = (vec![0.0; pw * pw], vec![0.0; pw * pw]);
        let r = radius as i64;
        for j in -r..=r {
            for i in -r..=r {
                let k = ((j + r) * pw as i64 + (i + r)) as usize;
                let (tx, ty) = ((p % w) as i64 * sc + sc / 2 + i, (p / w) as i64 * sc + sc / 2 + j);
                if tx >= 0 && ty >= 0 && tx < gw as i64 && ty < gh as i64 {
                    pa[k] = gray[ty as usize * gw + tx as usize];
                }
                let (ux, uy) = ((tx as f64 + 0.5) / sc as f64, (ty as f64 + 0.5) / sc as f64);
                let xr = DVec3::new((ux - cam.cx()) / cam.fx(), (uy - cam.cy()) / cam.fy(), 1.0);
                let yv = rel * xr - t_rel * nd.dot(xr);
                let qh = [
                    (nb_cam.fx() * yv.x + nb_cam.cx() * yv.z) / (yv.z + 1e-10) * sc as f64 - 0.5,
                    (nb_cam.fy() * yv.y + nb_cam.cy() * yv.z) / (yv.z + 1e-10) * sc as f64 - 0.5,
                ];
                pb[k] = bilinear(&nb_g, ngw, ngh, qh, true);
            }
        }
        let (mut l, var_a) = ncc(&pa, &pb);
        if var_a.max(0.0).sqrt() < 0.01 {
            l = ncc(&sobel(&pa, pw), &sobel(&pb, pw)).0;
        }
        let e = (k_ro * (l - lambda_ref)).tanh();
        let rough = gb[b + 7 + 3];
        valid += 1.0;
        nsum += l;
        out.ncc[p] = l;
        if (e < 0.0 && rough <= 0.8) || (e > 0.0 && rough > 0.08) {
            out.e[p] = e;
            er += e * rough;
            kept += 1.0;
        }
    }
    out.terms = [er / kept.max(1.0), kept, valid, nsum / valid.max(1.0)];
    out
}

/// Edge weight exp(−mean_c |I(q) − I(p)|) of an image `[P, 3]`.
fn edge(img: &[f64], p: usize, q: usize) -> f64 {
    (-(0..3).map(|c| (img[3 * q + c] - img[3 * p + c]).abs()).sum::<f64>() / 3.0).exp()
}

/// Calls `f(p, q, scale)` for every vertical then horizontal pair (p first), with the mean's scale.
fn pairs(w: usize, h: usize, mut f: impl FnMut(usize, usize, f64)) {
    let sy = if h > 1 { 1.0 / ((h - 1) * w) as f64 } else { 0.0 };
    let sx = if w > 1 { 1.0 / (h * (w - 1)) as f64 } else { 0.0 };
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            if y + 1 < h {
                f(p, p + w, sy);
            }
            if x + 1 < w {
                f(p, p + 1, sx);
            }
        }
    }
}

fn sgn(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The reference L_tv on world normals: (TV value, dTV/dgbuffer `[P, 7 + F + 2]`).
pub fn normal_tv(gb: &[f64], (stride, offset): (usize, usize), img: &[f64], cam: &Camera, f: usize) -> (f64, Vec<f64>) {
    let (w, h) = (cam.width, cam.height);
    let rot = cam.rotation();
    let vs = 7 + f + 2;
    let nw = |p: usize| {
        rot.transpose()
            * DVec3::new(gb[p * stride + offset + 3], gb[p * stride + offset + 4], gb[p * stride + offset + 5])
    };
    let rw = |p: usize| 0.5 * (8.0 * ((1.0 - gb[p * stride + offset + 10]) - 0.5)).tanh() + 0.5;
    let mut grad_w = vec![DVec3::ZERO; w * h];
    let mut tv = 0.0;
    pairs(w, h, |p, q, s| {
        let c = edge(img, p, q) * (rw(p) + rw(q)) * 0.5 * s / 3.0;
        let d = nw(q) - nw(p);
        tv += c * (d.x.abs() + d.y.abs() + d.z.abs());
        let g = c * DVec3::new(sgn(d.x), sgn(d.y), sgn(d.z));
        grad_w[q] += g;
        grad_w[p] -= g;
    });
    let mut grad = vec![0.0; vs * w * h];
    for (p, g) in grad_w.iter().enumerate() {
        let gc = rot * *g;
        grad[vs * p + 3..vs * p + 6].copy_from_slice(&gc.to_array());
    }
    (tv, grad)
}

/// The reference L_sm: ([TV²(R), TV¹(A), TV²(M)], dTV²(R)/dgbuffer, dTV¹(A)/dgbuffer,
/// dTV²(M)/dgbuffer); the metallic's (feature 4) only where `metallic`, else 0.
pub fn brdf_tv(
    gb: &[f64],
    (stride, offset): (usize, usize),
    img: &[f64],
    cam: &Camera,
    f: usize,
    metallic: bool,
) -> ([f64; 3], Vec<f64>, Vec<f64>, Vec<f64>) {
    let (w, h) = (cam.width, cam.height);
    let vs = 7 + f + 2;
    let ch = |p: usize, c: usize| gb[p * stride + offset + c];
    let (mut gr, mut ga, mut gm) = (vec![0.0; vs * w * h], vec![0.0; vs * w * h], vec![0.0; vs * w * h]);
    let mut terms = [0.0; 3];
    pairs(w, h, |p, q, s| {
        let e = edge(img, p, q) * s;
        let d = ch(q, 10) - ch(p, 10);
        terms[0] += e * d * d;
        gr[vs * q + 10] += 2.0 * e * d;
        gr[vs * p + 10] -= 2.0 * e * d;
        if metallic {
            let dm = ch(q, 11) - ch(p, 11);
            terms[2] += e * dm * dm;
            gm[vs * q + 11] += 2.0 * e * dm;
            gm[vs * p + 11] -= 2.0 * e * dm;
        }
        for c in 0..3 {
            let da = ch(q, 7 + c) - ch(p, 7 + c);
            terms[1] += e * da.abs() / 3.0;
            ga[vs * q + 7 + c] += e / 3.0 * sgn(da);
            ga[vs * p + 7 + c] -= e / 3.0 * sgn(da);
        }
    });
    (terms, gr, ga, gm)
}
