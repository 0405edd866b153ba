//! Adaptive density control on the host (a read-back every few hundred iterations): clone small
//! Gaussians with large screen gradients, split large ones with large absolute gradients (AbsGS),
//! prune transparent, huge and under-observed ones, reset opacities, all within a hard budget.

use super::config::TrainConfig;
use super::params::{HostParams, GROUPS, NUM_GROUPS};
use crate::rng::SplitMix64;

/// What densification decides for each Gaussian.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Decisions {
    /// Duplicated in place (small, large mean gradient).
    pub clone: Vec<bool>,
    /// Replaced by two smaller children (large, large absolute gradient).
    pub split: Vec<bool>,
    /// Removed (transparent, too large, or a split parent).
    pub prune: Vec<bool>,
}

fn max_scale(log_scales: &[f32]) -> f32 {
    log_scales.iter().fold(f32::MIN, |a, &b| a.max(b)).exp()
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The decisions for one densification step. `stats` is `[N, 4]`: Σ‖∇2D‖, Σ‖∇2D abs‖, views,
/// max radius. Candidates beyond the budget are dropped, lowest gradient first.
pub fn decide(host: &HostParams, stats: &[f32], cfg: &TrainConfig, iteration: u32, extent: f32) -> Decisions {
    let n = host.len();
    let mean = |i: usize, k: usize| if stats[4 * i + 2] > 0.0 { stats[4 * i + k] / stats[4 * i + 2] } else { 0.0 };
    let big = |i: usize| max_scale(host.row(2, i)) > cfg.percent_dense * extent;
    let mut clone: Vec<bool> = (0..n).map(|i| mean(i, 0) >= cfg.densify_grad && !big(i)).collect();
    let mut split: Vec<bool> = (0..n).map(|i| mean(i, 1) >= cfg.densify_grad_abs && big(i)).collect();
    // Budget: a clone adds one Gaussian, a split adds one net (two children replace the parent).
    let room = cfg.max_gaussians.saturating_sub(n);
    let mut wanted: Vec<(f32, usize, bool)> = (0..n)
        .filter_map(|i| {
            if clone[i] {
                Some((mean(i, 0) / cfg.densify_grad, i, true))
            } else if split[i] {
                Some((mean(i, 1) / cfg.densify_grad_abs, i, false))
            } else {
                None
            }
        })
        .collect();
    if wanted.len() > room {
        wanted.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for &(_, i, is_clone) in &wanted[room..] {
            if is_clone {
                clone[i] = false;
            } else {
                split[i] = false;
            }
        }
    }
    let prune = (0..n)
        .map(|i| {
            let transparent = sigmoid(host.row(3, i)[0]) < cfg.prune_opacity;
            let huge = iteration > cfg.prune_big_from
                && (stats[4 * i + 3] > cfg.prune_radius || max_scale(host.row(2, i)) > cfg.prune_scale * extent);
            split[i] || transparent || huge
        })
        .collect();
    Decisions { clone, split, prune }
}

/// A quaternion's rotation matrix (rows), normalising it first.
fn rotation(q: &[f32]) -> [[f32; 3]; 3] {
    let len = (q.iter().map(|v| v * v).sum::<f32>()).sqrt().max(1e-12);
    let [w, x, y, z] = [q[0] / len, q[1] / len, q[2] / len, q[3] / len];
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Applies `d` to the parameters and both Adam moments: survivors keep their rows (and moments),
/// clones and split children are appended with zero moments. Split children sit at
/// μ + R·(s ⊙ ε), ε ~ N(0, I), with scales s/1.6.
pub fn apply(params: &mut HostParams, m: &mut HostParams, v: &mut HostParams, d: &Decisions, rng: &mut SplitMix64) {
    let n = params.len();
    let mut new = HostParams::default();
    for i in 0..n {
        if d.clone[i] {
            let rows: [&[f32]; NUM_GROUPS] = std::array::from_fn(|g| params.row(g, i));
            new.push(rows);
        }
        if d.split[i] {
            let s: Vec<f32> = params.row(2, i).iter().map(|l| l.exp()).collect();
            let r = rotation(params.row(1, i));
            let child_scale: Vec<f32> = params.row(2, i).iter().map(|l| l - 1.6f32.ln()).collect();
            for _ in 0..2 {
                let e: Vec<f32> = (0..3).map(|k| s[k] * rng.normal() as f32).collect();
                let mu = params.row(0, i);
                let pos: Vec<f32> = (0..3).map(|a| mu[a] + (0..3).map(|b| r[a][b] * e[b]).sum::<f32>()).collect();
                new.push(std::array::from_fn(|g| match g {
                    0 => &pos,
                    2 => &child_scale,
                    _ => params.row(g, i),
                }));
            }
        }
    }
    let keep: Vec<bool> = d.prune.iter().map(|p| !p).collect();
    for h in [&mut *params, &mut *m, &mut *v] {
        h.retain(&keep);
    }
    let added = new.len();
    for (g, (_, w)) in GROUPS.iter().enumerate() {
        params.groups[g].extend_from_slice(&new.groups[g]);
        m.groups[g].extend(std::iter::repeat_n(0.0, added * w));
        v.groups[g].extend(std::iter::repeat_n(0.0, added * w));
    }
}

/// Opacity reset: opacity ← min(opacity, value); the opacity moments restart from zero.
pub fn reset_opacity(params: &mut HostParams, m: &mut HostParams, v: &mut HostParams, value: f32) {
    bound_opacity(params, m, v, value, f32::min);
}

/// Opacity raise: opacity ← max(opacity, value) for the Gaussians whose roughness is below
/// `max_roughness` (all at 1); the opacity moments restart from zero.
pub fn raise_opacity(params: &mut HostParams, m: &mut HostParams, v: &mut HostParams, value: f32, max_roughness: f32) {
    if max_roughness >= 1.0 {
        bound_opacity(params, m, v, value, f32::max);
        return;
    }
    let (limit, rough) = ((value / (1.0 - value)).ln(), (max_roughness / (1.0 - max_roughness)).ln());
    for i in 0..params.len() {
        if params.groups[7][i] < rough {
            params.groups[3][i] = params.groups[3][i].max(limit);
            m.groups[3][i] = 0.0;
            v.groups[3][i] = 0.0;
        }
    }
}

/// Applies `bound(logit, logit(value))` to every opacity logit and zeroes its Adam moments.
fn bound_opacity(
    params: &mut HostParams,
    m: &mut HostParams,
    v: &mut HostParams,
    value: f32,
    bound: fn(f32, f32) -> f32,
) {
    let limit = (value / (1.0 - value)).ln();
    for l in params.groups[3].iter_mut() {
        *l = bound(*l, limit);
    }
    m.groups[3].iter_mut().for_each(|x| *x = 0.0);
    v.groups[3].iter_mut().for_each(|x| *x = 0.0);
}

/// Normal propagation (3DGS-DR): the two larger log-scales of every Gaussian whose roughness is
/// below `max_roughness` grow by ln `factor` (the smallest, its normal axis, is kept); their Adam
/// moments restart. Returns how many grew.
pub fn propagate_scales(
    params: &mut HostParams,
    m: &mut HostParams,
    v: &mut HostParams,
    factor: f32,
    max_roughness: f32,
) -> usize {
    let grow = factor.ln();
    let limit = (max_roughness / (1.0 - max_roughness)).ln(); // the roughness logit
    let mut grown = 0;
    for i in 0..params.len() {
        if params.groups[7][i] >= limit {
            continue;
        }
        let s = &mut params.groups[2][3 * i..3 * i + 3];
        let smallest = (0..3).fold(0, |a, k| if s[k] < s[a] { k } else { a });
        for k in (0..3).filter(|&k| k != smallest) {
            s[k] += grow;
            m.groups[2][3 * i + k] = 0.0;
            v.groups[2][3 * i + k] = 0.0;
        }
        grown += 1;
    }
    grown
}
