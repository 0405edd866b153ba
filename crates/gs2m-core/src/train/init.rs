//! Initial Gaussians: one per sparse point (k-NN scale, identity rotation, opacity 0.1, SH DC from
//! the point colour), or random points in the volume every camera sees when there are none.

use std::collections::HashMap;

use super::dataset::{camera_centre, Dataset};
use super::params::{HostParams, MATERIAL_INIT_LOGIT, METALLIC_INIT_LOGIT, NUM_REST};
use crate::error::{Error, Result};
use crate::rng::SplitMix64;

/// SH band-0 constant: colour = C0·dc + 0.5.
pub const SH_C0: f32 = 0.282_094_8;

/// Mean squared distance of every point to its 3 nearest neighbours (a uniform grid search).
pub fn knn3_mean_sq(points: &[[f32; 3]]) -> Vec<f32> {
    let n = points.len();
    if n < 2 {
        return vec![1e-2; n];
    }
    let (lo, hi) = points.iter().fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), p| {
        (std::array::from_fn(|k| lo[k].min(p[k])), std::array::from_fn(|k| hi[k].max(p[k])))
    });
    let volume: f32 = (0..3).map(|k| (hi[k] - lo[k]).max(1e-6)).product();
    // About two points per cell.
    let cell = (2.0 * volume / n as f32).cbrt().max(1e-6);
    let key = |p: &[f32; 3]| -> [i64; 3] { std::array::from_fn(|k| ((p[k] - lo[k]) / cell).floor() as i64) };
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i as u32);
    }
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let c = key(p);
            let mut ring = 1i64;
            loop {
                let mut best = [f32::MAX; 3];
                for dz in -ring..=ring {
                    for dy in -ring..=ring {
                        for dx in -ring..=ring {
                            for &j in grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]).into_iter().flatten() {
                                if j as usize == i {
                                    continue;
                                }
                                let q = points[j as usize];
                                let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                                if d < best[2] {
                                    best[2] = d;
                                    best.sort_by(f32::total_cmp);
                                }
                            }
                        }
                    }
                }
                // The 3 found are exact once the ring's inner radius exceeds the third distance.
                let found = best.iter().filter(|d| **d < f32::MAX).count();
                let want = 3.min(n - 1);
                if found == want && (want < 3 || best[2].sqrt() <= ring as f32 * cell) {
                    let k = found.max(1) as f32;
                    return (best.iter().filter(|d| **d < f32::MAX).sum::<f32>() / k).max(1e-7);
                }
                ring *= 2;
            }
        })
        .collect()
}

/// Parameters for the given points and colours.
pub fn from_points(points: &[[f32; 3]], colors: &[[f32; 3]]) -> HostParams {
    let d2 = knn3_mean_sq(points);
    let mut h = HostParams::default();
    let logit = (0.1f32 / 0.9).ln();
    for ((p, c), d) in points.iter().zip(colors).zip(d2) {
        let s = d.sqrt().ln();
        let dc = c.map(|v| (v - 0.5) / SH_C0);
        h.push([
            p,
            &[1.0, 0.0, 0.0, 0.0],
            &[s, s, s],
            &[logit],
            &dc,
            &[0.0; 3 * NUM_REST],
            &[MATERIAL_INIT_LOGIT; 3],
            &[MATERIAL_INIT_LOGIT],
            &[METALLIC_INIT_LOGIT],
        ]);
    }
    h
}

/// Points and their colours, `[P, 3]` each.
pub type Points = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// `count` random points (random colours) inside the region every camera sees: a cube around the
/// point nearest to all optical axes, keeping points that project into at least half the views.
pub fn random_in_view(data: &Dataset, count: usize, rng: &mut SplitMix64) -> Result<Points> {
    let centres: Vec<[f32; 3]> = data.views.iter().map(|v| camera_centre(&v.camera)).collect();
    let axes: Vec<[f32; 3]> =
        data.views.iter().map(|v| [v.camera.viewmat[2][0], v.camera.viewmat[2][1], v.camera.viewmat[2][2]]).collect();
    // Least-squares point closest to every optical axis: Σ (I − a aᵀ) x = Σ (I − a aᵀ) c.
    let mut m = [[0.0f64; 3]; 3];
    let mut b = [0.0f64; 3];
    for (c, a) in centres.iter().zip(&axes) {
        for i in 0..3 {
            for j in 0..3 {
                let p = if i == j { 1.0 } else { 0.0 } - (a[i] * a[j]) as f64;
                m[i][j] += p;
                b[i] += p * c[j] as f64;
            }
        }
    }
    let focus = solve3(m, b).unwrap_or_else(|| {
        let n = centres.len() as f64;
        std::array::from_fn(|k| centres.iter().map(|c| c[k] as f64).sum::<f64>() / n)
    });
    let half = data.extent() as f64 * 0.5;
    let visible = |p: [f64; 3]| {
        data.views
            .iter()
            .filter(|v| {
                let m = v.camera.viewmat;
                let x: [f64; 3] =
                    std::array::from_fn(|r| (0..3).map(|c| m[r][c] as f64 * p[c]).sum::<f64>() + m[r][3] as f64);
                let k = v.camera.k;
                x[2] > 1e-3 && {
                    let u = k[0][0] as f64 * x[0] / x[2] + k[0][2] as f64;
                    let w = k[1][1] as f64 * x[1] / x[2] + k[1][2] as f64;
                    (0.0..v.camera.width as f64).contains(&u) && (0.0..v.camera.height as f64).contains(&w)
                }
            })
            .count()
    };
    let need = data.views.len().div_ceil(2);
    let (mut points, mut colors) = (Vec::with_capacity(count), Vec::with_capacity(count));
    let mut tries = 0usize;
    while points.len() < count && tries < 50 * count {
        tries += 1;
        let p: [f64; 3] = std::array::from_fn(|k| focus[k] + rng.uniform(-half, half));
        if visible(p) >= need {
            points.push(p.map(|v| v as f32));
            colors.push([rng.next_f64() as f32, rng.next_f64() as f32, rng.next_f64() as f32]);
        }
    }
    if points.is_empty() {
        return Err(Error::bad_input("cameras", "the cameras share no common view volume (no random point is seen by half of them); check that the poses are world-to-camera in OpenCV axes"));
    }
    Ok((points, colors))
}

fn solve3(m: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(m);
    if d.abs() < 1e-9 {
        return None;
    }
    Some(std::array::from_fn(|k| {
        let mut mk = m;
        for r in 0..3 {
            mk[r][k] = b[r];
        }
        det(mk) / d
    }))
}
