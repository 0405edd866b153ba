//! f64 reference of the image losses (method §2.1, §2.3): L1 + D-SSIM and binary cross-entropy.
//!
//! Written from the definitions, for legibility: the SSIM statistics are direct 2D sums over the
//! 11×11 window (not separable blurs), and the gradient is the chain rule through those sums.
//! Images are row-major `[H, W, 3]` (pixel `py · W + px`, channel last); masks and pixel weights
//! are `[H, W]`.
//!
//! SSIM (fused-ssim / the 3DGS `ssim`): x = clamp(pred, 0, 1), y = target, per channel and pixel p
//! μx = Σ g·x, μy = Σ g·y, E\[x²\] = Σ g·x², E\[y²\] = Σ g·y², E\[xy\] = Σ g·x·y over the window
//! centred on p (weights g = the 2D Gaussian, zero outside the image: "same" padding), σx² =
//! E\[x²\] − μx², σy² = E\[y²\] − μy², σxy = E\[xy\] − μx·μy and
//! S = (2μxμy + C1)(2σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2)).

/// Window radius: the window is 2·5 + 1 = 11 pixels wide.
pub const SSIM_RADIUS: usize = 5;
/// Window width.
pub const SSIM_WINDOW: usize = 2 * SSIM_RADIUS + 1;
/// Standard deviation of the Gaussian window, in pixels.
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM stabiliser of the means, (0.01 · L)² with dynamic range L = 1.
pub const SSIM_C1: f64 = 0.01 * 0.01;
/// SSIM stabiliser of the variances, (0.03 · L)².
pub const SSIM_C2: f64 = 0.03 * 0.03;
/// Default D-SSIM weight λ in L = (1 − λ)·L1 + λ·(1 − SSIM).
pub const LAMBDA_DSSIM: f64 = 0.2;
/// PyTorch's `binary_cross_entropy` clamps each log at this value.
pub const BCE_LOG_MIN: f64 = -100.0;
/// PyTorch's BCE backward divides by max(a·(1 − a), this).
pub const BCE_EPS: f64 = 1e-12;

/// The 1D Gaussian window, normalised to sum 1 (the 2D window is its outer product).
pub fn gaussian_window() -> [f64; SSIM_WINDOW] {
    let mut g = [0.0; SSIM_WINDOW];
    for (k, v) in g.iter_mut().enumerate() {
        let d = k as f64 - SSIM_RADIUS as f64;
        *v = (-d * d / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let sum: f64 = g.iter().sum();
    g.map(|v| v / sum)
}

/// Window statistics of one channel at one pixel.
#[derive(Clone, Copy, Debug)]
struct Stats {
    mx: f64,
    my: f64,
    exx: f64,
    eyy: f64,
    exy: f64,
}

/// SSIM at one pixel and its partials with respect to μx, E\[x²\] and E\[xy\].
#[derive(Clone, Copy, Debug)]
struct Local {
    s: f64,
    d_mx: f64,
    d_exx: f64,
    d_exy: f64,
}

/// Calls `f(qx, qy, weight)` for every image pixel in the window centred on (px, py).
fn for_window(w: usize, h: usize, px: usize, py: usize, mut f: impl FnMut(usize, usize, f64)) {
    let g = gaussian_window();
    for (j, gy) in g.iter().enumerate() {
        let Some(qy) = (py + j).checked_sub(SSIM_RADIUS).filter(|&q| q < h) else { continue };
        for (i, gx) in g.iter().enumerate() {
            let Some(qx) = (px + i).checked_sub(SSIM_RADIUS).filter(|&q| q < w) else { continue };
            f(qx, qy, gy * gx);
        }
    }
}

fn stats(x: &[f64], y: &[f64], w: usize, h: usize, px: usize, py: usize, c: usize) -> Stats {
    let mut s = Stats { mx: 0.0, my: 0.0, exx: 0.0, eyy: 0.0, exy: 0.0 };
    for_window(w, h, px, py, |qx, qy, g| {
        let (a, b) = (x[(qy * w + qx) * 3 + c], y[(qy * w + qx) * 3 + c]);
        s.mx += g * a;
        s.my += g * b;
        s.exx += g * a * a;
        s.eyy += g * b * b;
        s.exy += g * a * b;
    });
    s
}

fn local(st: Stats) -> Local {
    let Stats { mx, my, exx, eyy, exy } = st;
    let a = 2.0 * mx * my + SSIM_C1;
    let b = 2.0 * (exy - mx * my) + SSIM_C2;
    let c = mx * mx + my * my + SSIM_C1;
    let d = (exx - mx * mx) + (eyy - my * my) + SSIM_C2;
    let s = a * b / (c * d);
    // ∂A/∂μx = 2μy, ∂B/∂μx = −2μy, ∂C/∂μx = 2μx, ∂D/∂μx = −2μx; ∂D/∂E[x²] = 1; ∂B/∂E[xy] = 2.
    Local {
        s,
        d_mx: (2.0 * my * b - 2.0 * my * a) / (c * d) - s * (2.0 * mx / c - 2.0 * mx / d),
        d_exx: -s / d,
        d_exy: 2.0 * a / (c * d),
    }
}

fn check_image(what: &str, v: &[f64], w: usize, h: usize, channels: usize) {
    assert_eq!(v.len(), w * h * channels, "{what}: expected {w}×{h}×{channels} values");
}

/// The SSIM map `[H, W, 3]` of two images as given (clamp `x` first to match the loss).
pub fn ssim_map(x: &[f64], y: &[f64], w: usize, h: usize) -> Vec<f64> {
    check_image("ssim_map x", x, w, h, 3);
    check_image("ssim_map y", y, w, h, 3);
    let mut out = vec![0.0; w * h * 3];
    for py in 0..h {
        for px in 0..w {
            for c in 0..3 {
                out[(py * w + px) * 3 + c] = local(stats(x, y, w, h, px, py, c)).s;
            }
        }
    }
    out
}

fn clamp01(v: &[f64]) -> Vec<f64> {
    v.iter().map(|p| p.clamp(0.0, 1.0)).collect()
}

fn weights(pixel_weight: Option<&[f64]>, w: usize, h: usize) -> Vec<f64> {
    match pixel_weight {
        Some(pw) => {
            check_image("pixel_weight", pw, w, h, 1);
            pw.to_vec()
        }
        None => vec![1.0; w * h],
    }
}

/// The two unweighted terms of [`l1_dssim`]: [mean of pw·|clamp(pred) − target|, mean of pw·S]
/// over pixels × 3 channels (pw = 1 without pixel weights).
pub fn l1_dssim_terms(pred: &[f64], target: &[f64], w: usize, h: usize, pixel_weight: Option<&[f64]>) -> [f64; 2] {
    let x = clamp01(pred);
    let s = ssim_map(&x, target, w, h);
    let pw = weights(pixel_weight, w, h);
    let n = (w * h * 3) as f64;
    let mut terms = [0.0; 2];
    for i in 0..w * h * 3 {
        terms[0] += pw[i / 3] * (x[i] - target[i]).abs();
        terms[1] += pw[i / 3] * s[i];
    }
    terms.map(|t| t / n)
}

/// L = weight · mean over pixels × 3 of pw · [(1 − λ)·|x − y| + λ·(1 − S)], x = clamp(pred, 0, 1),
/// and dL/dpred (zero where pred is outside [0, 1]; sign(0) = 0 for the L1 part, as PyTorch).
pub fn l1_dssim(
    pred: &[f64],
    target: &[f64],
    w: usize,
    h: usize,
    lambda: f64,
    weight: f64,
    pixel_weight: Option<&[f64]>,
) -> (f64, Vec<f64>) {
    check_image("l1_dssim pred", pred, w, h, 3);
    check_image("l1_dssim target", target, w, h, 3);
    let x = clamp01(pred);
    let y = target;
    let pw = weights(pixel_weight, w, h);
    let k = weight / (w * h * 3) as f64;
    let mut locals = Vec::with_capacity(w * h * 3);
    for py in 0..h {
        for px in 0..w {
            for c in 0..3 {
                locals.push(local(stats(&x, y, w, h, px, py, c)));
            }
        }
    }
    let mut value = 0.0;
    for i in 0..w * h * 3 {
        value += pw[i / 3] * ((1.0 - lambda) * (x[i] - y[i]).abs() + lambda * (1.0 - locals[i].s));
    }
    let mut grad = vec![0.0; w * h * 3];
    for qy in 0..h {
        for qx in 0..w {
            for c in 0..3 {
                let q = (qy * w + qx) * 3 + c;
                if !(0.0..=1.0).contains(&pred[q]) {
                    continue;
                }
                // Every pixel p whose window holds q: ∂S(p)/∂x(q) = g(p − q)·(∂S/∂μx + 2x·∂S/∂E[x²] + y·∂S/∂E[xy]).
                let mut ds = 0.0;
                for_window(w, h, qx, qy, |px, py, g| {
                    let p = py * w + px;
                    let l = locals[p * 3 + c];
                    ds += pw[p] * g * (l.d_mx + 2.0 * x[q] * l.d_exx + y[q] * l.d_exy);
                });
                let sign = (x[q] - y[q]).signum() * f64::from(u8::from(x[q] != y[q]));
                grad[q] = k * ((1.0 - lambda) * pw[q / 3] * sign - lambda * ds);
            }
        }
    }
    (k * value, grad)
}

/// PyTorch's clamped log: ln v, at least [`BCE_LOG_MIN`] (also for v ≤ 0).
fn clamped_ln(v: f64) -> f64 {
    if v <= 0.0 {
        BCE_LOG_MIN
    } else {
        v.ln().max(BCE_LOG_MIN)
    }
}

/// Binary cross-entropy L = weight · mean(−(m·ln a + (1 − m)·ln(1 − a))) with the logs clamped at
/// −100, and PyTorch's gradient weight/N · (a − m) / max(a·(1 − a), 1e-12) (the exact derivative
/// wherever a·(1 − a) > 1e-12).
pub fn bce(alpha: &[f64], mask: &[f64], weight: f64) -> (f64, Vec<f64>) {
    assert_eq!(alpha.len(), mask.len(), "bce: alpha and mask lengths differ");
    let k = weight / alpha.len() as f64;
    let value: f64 =
        alpha.iter().zip(mask).map(|(&a, &m)| -(m * clamped_ln(a) + (1.0 - m) * clamped_ln(1.0 - a))).sum();
    let grad = alpha.iter().zip(mask).map(|(&a, &m)| k * (a - m) / ((1.0 - a) * a).max(BCE_EPS)).collect();
    (k * value, grad)
}
