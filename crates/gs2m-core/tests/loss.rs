//! Image losses: the f64 reference against its own finite differences and an independent scipy
//! SSIM, then the GPU kernels (strided views, accumulation, pixel weights, terms) against the
//! reference at sizes smaller than and crossing the 11-tap window and the 256-pixel workgroup.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gs2m_core::gpu::GpuContext;
use gs2m_core::loss::{self, ImageView};
use gs2m_core::reference::loss as r;
use gs2m_core::reference::SplitMix64;
use gs2m_core::Error;

/// Sizes below the window (1×1, 7×5), crossing it, and crossing the 256-pixel workgroup and rows.
const SIZES: [(usize, usize); 5] = [(1, 1), (7, 5), (12, 11), (77, 53), (130, 97)];
/// D-SSIM weight and a loss weight ≠ 1 so that both are exercised.
const LAMBDA: f64 = 0.2;
const WEIGHT: f64 = 0.7;

/// GPU gradient vs the f64 reference, max |Δ| over max |reference|: f32 blurs of 121 products and
/// the cancellation in σ² = E[x²] − μ² (D ≥ C2 = 9e-4 amplifies it) cost ~1e-5 of the largest
/// gradient; measured 2.1e-6 on lavapipe.
const GRAD_TOL: f64 = 3e-5;
/// The same as a relative L2 norm over the whole image (measured 4.6e-7 on lavapipe).
const GRAD_NORM_TOL: f64 = 5e-6;
/// Mean L1 and mean SSIM from the GPU's f32 reduction vs f64 (measured 1.6e-7 absolute).
const TERMS_TOL: f64 = 5e-6;
/// BCE gradient per element, relative with a floor of the scale K: one f32 division (measured 2.1e-7).
const BCE_GRAD_TOL: f64 = 1e-5;
/// BCE mean: f32 logs (WGSL allows 2^-21 absolute error near 1) and sums (measured 7.2e-8).
const BCE_TERM_TOL: f64 = 1e-5;

fn d(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

/// A smooth pattern plus noise, in [0.02, 0.98], rounded to f32.
fn target_image(rng: &mut SplitMix64, w: usize, h: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let smooth = 0.5 + 0.3 * ((x as f64 * 0.21 + c as f64).sin() * (y as f64 * 0.17 - c as f64).cos());
                out.push((smooth + 0.1 * rng.normal()).clamp(0.02, 0.98) as f32);
            }
        }
    }
    out
}

/// The target plus noise: a few percent of values fall outside [0, 1] (clamped in the loss).
fn pred_image(rng: &mut SplitMix64, target: &[f32]) -> Vec<f32> {
    target.iter().map(|&t| (f64::from(t) + 0.15 * rng.normal()) as f32).collect()
}

fn weights_image(rng: &mut SplitMix64, w: usize, h: usize) -> Vec<f32> {
    (0..w * h).map(|_| if rng.next_f64() < 0.2 { 0.0 } else { rng.uniform(0.1, 2.0) as f32 }).collect()
}

/// `[H, W, stride]` with `values` (`channels` per pixel) at `offset` and seeded junk elsewhere.
fn pack(rng: &mut SplitMix64, values: &[f32], channels: usize, stride: usize, offset: usize) -> Vec<f32> {
    let pixels = values.len() / channels;
    let mut out: Vec<f32> = (0..pixels * stride).map(|_| rng.uniform(-3.0, 3.0) as f32).collect();
    for p in 0..pixels {
        out[p * stride + offset..p * stride + offset + channels]
            .copy_from_slice(&values[p * channels..(p + 1) * channels]);
    }
    out
}

fn unpack(packed: &[f32], channels: usize, stride: usize, offset: usize) -> Vec<f32> {
    packed.chunks(stride).flat_map(|px| px[offset..offset + channels].to_vec()).collect()
}

/// Strides and offsets (floats per pixel, first channel) of pred, target and grad.
type Layout = [(usize, usize); 3];
/// The renderer's G-buffer (colour at 0..3 of 5) and a gradient buffer with its own stride.
const GBUFFER_LAYOUT: Layout = [(5, 0), (4, 1), (4, 1)];
const DENSE_LAYOUT: Layout = [(3, 0), (3, 0), (3, 0)];

struct L1DssimRun {
    /// The whole gradient buffer after the call, and before it.
    grad_after: Vec<f32>,
    grad_before: Vec<f32>,
    terms: [f32; 2],
}

#[allow(clippy::too_many_arguments)]
fn gpu_l1_dssim(
    ctx: &GpuContext,
    seed: u64,
    pred: &[f32],
    target: &[f32],
    weights: Option<&[f32]>,
    (w, h): (usize, usize),
    layout: Layout,
    weight: f64,
) -> L1DssimRun {
    let mut rng = SplitMix64::new(seed);
    let [(ps, po), (ts, to), (gs, _)] = layout;
    let pred_buf = ctx.buffer_from("pred", &pack(&mut rng, pred, 3, ps, po)).unwrap();
    let target_buf = ctx.buffer_from("target", &pack(&mut rng, target, 3, ts, to)).unwrap();
    // Pre-filled gradient of the loss' own scale, so that the accumulation is visible.
    let k = weight / (3 * w * h) as f64;
    let grad_before: Vec<f32> = (0..w * h * gs).map(|_| (k * rng.uniform(-1.0, 1.0)) as f32).collect();
    let grad_buf = ctx.buffer_from("grad", &grad_before).unwrap();
    let weight_buf = weights.map(|pw| ctx.buffer_from("pixel weights", pw).unwrap());
    let terms = ctx.buffer_from("terms", &[-7.0f32; 4]).unwrap();
    let view =
        |buffer, (stride, offset): (usize, usize)| ImageView { buffer, stride: stride as u32, offset: offset as u32 };
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    loss::l1_dssim(
        ctx,
        &mut enc,
        view(&pred_buf, layout[0]),
        view(&target_buf, layout[1]),
        view(&grad_buf, layout[2]),
        weight_buf.as_ref(),
        w as u32,
        h as u32,
        LAMBDA as f32,
        weight as f32,
        &terms,
    )
    .unwrap();
    ctx.queue.submit([enc.finish()]);
    let grad_after = ctx.read(&grad_buf, w * h * gs).unwrap();
    let t: Vec<f32> = ctx.read(&terms, 4).unwrap();
    assert_eq!(&t[2..], &[-7.0, -7.0], "l1_dssim wrote past its two terms");
    L1DssimRun { grad_after, grad_before, terms: [t[0], t[1]] }
}

/// (max |a − b| / max |b|, ‖a − b‖ / ‖b‖).
fn grad_errors(gpu: &[f64], reference: &[f64]) -> (f64, f64) {
    assert_eq!(gpu.len(), reference.len());
    let max_ref = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(max_ref > 0.0, "the reference gradient is zero: the comparison would prove nothing");
    let max_err = gpu.iter().zip(reference).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    let diff: f64 = gpu.iter().zip(reference).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
    let norm: f64 = reference.iter().map(|b| b * b).sum::<f64>().sqrt();
    (max_err / max_ref, diff / norm)
}

/// The fixed 13×9 pair of the scipy cross-check: exact rationals, the same in numpy and here.
fn scipy_pair() -> (Vec<f64>, Vec<f64>) {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for py in 0..9 {
        for px in 0..13 {
            for c in 0..3 {
                x.push(((3 * px + 5 * py + 7 * c) % 17) as f64 / 16.0);
                y.push(((2 * px + 7 * py + 3 * c + 4) % 19) as f64 / 18.0);
            }
        }
    }
    (x, y)
}

#[test]
fn reference_ssim_map_matches_an_independent_scipy_computation() {
    // Computed once with scipy 1.17.1 / numpy 2.4.6, independently of this crate:
    //   blur = lambda a: scipy.ndimage.gaussian_filter(a, sigma=1.5, radius=5, mode='constant', cval=0.0)
    //   x[py, px] = ((3px + 5py + 7c) % 17) / 16, y[py, px] = ((2px + 7py + 3c + 4) % 19) / 18, W = 13, H = 9
    //   S = (2μxμy + C1)(2σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2)), σ from blur(x·x) − μx² etc.
    // (separable 1D filters vs this crate's direct 2D window sums.) Listed: (px, py, [S_c0, S_c1, S_c2]).
    const EXPECTED: [(usize, usize, [f64; 3]); 12] = [
        (0, 0, [0.7040387439144167, 0.8668953425007297, 0.4613315874360329]),
        (12, 0, [0.47139606872215556, 0.5694047014138764, 0.9705015625161193]),
        (0, 8, [0.43239939643143227, 0.5322771075432254, 0.7039662278929919]),
        (12, 8, [0.6392674968274593, 0.6634388998796751, 0.45504610530379197]),
        (6, 4, [0.5230650526683271, 0.14941359703818832, -0.3274895114057376]),
        (1, 1, [0.5099589507558638, 0.6894835577089272, 0.314755353555464]),
        (5, 0, [0.7042160574526708, 0.36677642547991335, 0.27096537764100787]),
        (0, 3, [0.37684637963300766, 0.7237699842883901, 0.6797402377569253]),
        (12, 5, [0.5265725444732743, 0.27050829126364934, 0.41291197792875717]),
        (3, 7, [0.0795177004236116, 0.34322486510586697, 0.7870792292237846]),
        (9, 2, [0.04320522764143176, -0.22440564350742886, 0.32187077226093824]),
        (7, 8, [0.4643028145876894, 0.8348075893843508, 0.5077063719413689]),
    ];
    const EXPECTED_MEAN: f64 = 0.3243748295125967;
    // Both sides are f64 with different summation orders: agreement to ~1e-15; allow 1e-12.
    const TOL: f64 = 1e-12;
    let (x, y) = scipy_pair();
    let s = r::ssim_map(&x, &y, 13, 9);
    for (px, py, want) in EXPECTED {
        for c in 0..3 {
            let got = s[(py * 13 + px) * 3 + c];
            assert!((got - want[c]).abs() < TOL, "S at ({px}, {py}) channel {c}: {got} vs scipy {}", want[c]);
        }
    }
    let mean = s.iter().sum::<f64>() / s.len() as f64;
    assert!((mean - EXPECTED_MEAN).abs() < TOL, "mean SSIM {mean} vs scipy {EXPECTED_MEAN}");
    let terms = r::l1_dssim_terms(&x, &y, 13, 9, None);
    assert!((terms[1] - EXPECTED_MEAN).abs() < TOL, "l1_dssim_terms SSIM {}", terms[1]);
}

#[test]
fn reference_gradient_matches_central_differences() {
    // f64 central differences with h = 1e-6: truncation O(h²) and round-off ~1e-16/h relative to
    // gradients of ~1/(3·W·H): 1e-6 of the largest gradient is ample. Coordinates within 1e-3 of a
    // kink (|x − y| = 0, pred = 0 or 1) are skipped; clamped ones must have gradient 0 both ways.
    const H_STEP: f64 = 1e-6;
    const FD_TOL: f64 = 1e-6;
    let (w, h) = (13, 9);
    let mut rng = SplitMix64::new(5);
    let target32 = target_image(&mut rng, w, h);
    let pred = d(&pred_image(&mut rng, &target32));
    let target = d(&target32);
    let pw = d(&weights_image(&mut rng, w, h));
    assert!(pred.iter().any(|&p| !(0.0..=1.0).contains(&p)), "the case must exercise the clamp");
    for weights in [None, Some(&pw[..])] {
        let (_, grad) = r::l1_dssim(&pred, &target, w, h, LAMBDA, WEIGHT, weights);
        let max = grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        let mut checked = 0;
        for i in 0..pred.len() {
            let near_kink = (pred[i] - target[i]).abs() < 1e-3 || pred[i].abs() < 1e-3 || (pred[i] - 1.0).abs() < 1e-3;
            if near_kink {
                continue;
            }
            let mut p = pred.clone();
            p[i] = pred[i] + H_STEP;
            let up = r::l1_dssim(&p, &target, w, h, LAMBDA, WEIGHT, weights).0;
            p[i] = pred[i] - H_STEP;
            let down = r::l1_dssim(&p, &target, w, h, LAMBDA, WEIGHT, weights).0;
            let fd = (up - down) / (2.0 * H_STEP);
            assert!(
                (fd - grad[i]).abs() <= FD_TOL * max,
                "element {i} (weights {}): analytic {} vs fd {fd}",
                weights.is_some(),
                grad[i]
            );
            if !(0.0..=1.0).contains(&pred[i]) {
                assert_eq!(grad[i], 0.0, "clamped element {i} must have no gradient");
            }
            checked += 1;
        }
        assert!(checked > pred.len() * 9 / 10, "too few elements checked ({checked})");
    }
}

#[test]
fn reference_ssim_of_an_image_with_itself_is_one_and_the_gradient_vanishes() {
    let (w, h) = (13, 9);
    let x = d(&target_image(&mut SplitMix64::new(8), w, h));
    let s = r::ssim_map(&x, &x, w, h);
    assert!(s.iter().all(|v| (v - 1.0).abs() < 1e-12), "SSIM(x, x) must be 1 everywhere");
    let (value, grad) = r::l1_dssim(&x, &x, w, h, LAMBDA, WEIGHT, None);
    assert!(value.abs() < 1e-12, "loss at the optimum {value}");
    // sign(0) = 0 for the L1 part; the SSIM part is stationary at its maximum.
    assert!(grad.iter().all(|g| g.abs() < 1e-12), "gradient at the optimum");
}

#[test]
fn gpu_l1_dssim_matches_the_reference_at_awkward_sizes() {
    let ctx = common::gpu();
    let (mut worst, mut worst_norm, mut worst_terms) = (0.0f64, 0.0f64, 0.0f64);
    for (k, &(w, h)) in SIZES.iter().enumerate() {
        for (j, layout) in [GBUFFER_LAYOUT, DENSE_LAYOUT].into_iter().enumerate() {
            for with_weights in [false, true] {
                let seed = 100 + 10 * k as u64 + 2 * j as u64 + u64::from(with_weights);
                let mut rng = SplitMix64::new(seed);
                let target = target_image(&mut rng, w, h);
                let pred = pred_image(&mut rng, &target);
                let pw = weights_image(&mut rng, w, h);
                let weights = with_weights.then_some(&pw[..]);
                let run = gpu_l1_dssim(&ctx, seed, &pred, &target, weights, (w, h), layout, WEIGHT);
                let pw64 = weights.map(d);
                let (value, grad) = r::l1_dssim(&d(&pred), &d(&target), w, h, LAMBDA, WEIGHT, pw64.as_deref());
                let terms = r::l1_dssim_terms(&d(&pred), &d(&target), w, h, pw64.as_deref());
                let what = format!("{w}×{h}, layout {j}, weights {with_weights}");

                // Channels outside the view are untouched; inside, the gradient was ADDED.
                let (gs, go) = layout[2];
                for (i, (a, b)) in run.grad_after.iter().zip(&run.grad_before).enumerate() {
                    if !(go..go + 3).contains(&(i % gs)) {
                        assert_eq!(a.to_bits(), b.to_bits(), "{what}: element {i} outside the grad view changed");
                    }
                }
                let after = d(&unpack(&run.grad_after, 3, gs, go));
                let before = d(&unpack(&run.grad_before, 3, gs, go));
                let added: Vec<f64> = after.iter().zip(&before).map(|(a, b)| a - b).collect();
                for (i, p) in pred.iter().enumerate() {
                    if !(0.0..=1.0).contains(p) {
                        assert_eq!(
                            after[i].to_bits(),
                            before[i].to_bits(),
                            "{what}: clamped element {i} got a gradient"
                        );
                    }
                }
                let (e, n) = grad_errors(&added, &grad);
                assert!(e <= GRAD_TOL && n <= GRAD_NORM_TOL, "{what}: gradient error {e:.2e} (max) {n:.2e} (norm)");
                let t = [f64::from(run.terms[0]), f64::from(run.terms[1])];
                let te = (t[0] - terms[0]).abs().max((t[1] - terms[1]).abs());
                assert!(te <= TERMS_TOL, "{what}: terms {t:?} vs reference {terms:?}");
                // The documented relation between the terms and the loss value.
                let mean_pw = pw64.as_ref().map_or(1.0, |p| p.iter().sum::<f64>() / p.len() as f64);
                let implied = WEIGHT * ((1.0 - LAMBDA) * t[0] + LAMBDA * (mean_pw - t[1]));
                assert!(
                    (implied - value).abs() <= 4.0 * TERMS_TOL * WEIGHT,
                    "{what}: value {value} vs from terms {implied}"
                );
                (worst, worst_norm, worst_terms) = (worst.max(e), worst_norm.max(n), worst_terms.max(te));
            }
        }
    }
    eprintln!("l1_dssim vs reference: gradient {worst:.2e} (max) {worst_norm:.2e} (norm), terms {worst_terms:.2e}");
}

#[test]
fn gpu_l1_dssim_of_an_image_with_itself() {
    let ctx = common::gpu();
    let (w, h) = (77, 53);
    let x = target_image(&mut SplitMix64::new(21), w, h);
    let run = gpu_l1_dssim(&ctx, 21, &x, &x, None, (w, h), GBUFFER_LAYOUT, 1.0);
    // SSIM = 1 up to f32 rounding of (A·B)/(C·D) with A = C, B = D.
    assert!((f64::from(run.terms[1]) - 1.0).abs() < 1e-6, "SSIM(x, x) = {}", run.terms[1]);
    assert_eq!(run.terms[0], 0.0, "L1(x, x)");
    // The gradient vanishes up to f32 rounding of terms that cancel exactly in real arithmetic
    // (S/D against A/(C·D)): bound it far below one L1 step K·(1 − λ), K = 1/(3·W·H).
    let k = 1.0 / (3 * w * h) as f64;
    let added: Vec<f64> =
        run.grad_after.iter().zip(&run.grad_before).map(|(a, b)| f64::from(*a) - f64::from(*b)).collect();
    let max = added.iter().fold(0.0f64, |m, g| m.max(g.abs()));
    eprintln!("l1_dssim(x, x): max |grad| = {:.2e} K", max / k);
    assert!(max <= 1e-3 * k, "gradient at the optimum {max:.3e} (K = {k:.3e})");
}

#[test]
fn gpu_losses_are_deterministic() {
    let ctx = common::gpu();
    let (w, h) = (130, 97);
    let mut rng = SplitMix64::new(31);
    let target = target_image(&mut rng, w, h);
    let pred = pred_image(&mut rng, &target);
    let pw = weights_image(&mut rng, w, h);
    let a = gpu_l1_dssim(&ctx, 31, &pred, &target, Some(&pw), (w, h), GBUFFER_LAYOUT, WEIGHT);
    let b = gpu_l1_dssim(&ctx, 31, &pred, &target, Some(&pw), (w, h), GBUFFER_LAYOUT, WEIGHT);
    assert!(
        a.grad_after.iter().zip(&b.grad_after).all(|(x, y)| x.to_bits() == y.to_bits()),
        "l1_dssim gradient bits differ"
    );
    assert_eq!(a.terms.map(f32::to_bits), b.terms.map(f32::to_bits), "l1_dssim terms differ");
    let case = BceCase::new(32, w, h);
    let (g1, t1) = case.run(&ctx);
    let (g2, t2) = case.run(&ctx);
    assert!(g1.iter().zip(&g2).all(|(x, y)| x.to_bits() == y.to_bits()), "bce gradient bits differ");
    assert_eq!(t1.to_bits(), t2.to_bits(), "bce term differs");
}

/// Alpha at channel 3 of a 5-float G-buffer, a dense mask, a 2-float gradient buffer (offset 1).
struct BceCase {
    w: usize,
    h: usize,
    alpha: Vec<f32>,
    mask: Vec<f32>,
    gbuffer: Vec<f32>,
    grad: Vec<f32>,
}

impl BceCase {
    fn new(seed: u64, w: usize, h: usize) -> Self {
        let mut rng = SplitMix64::new(seed);
        let n = w * h;
        // Mostly interior values, some exactly 0 and 1 (the −100 log clamp and the 1e-12 floor).
        let pick = |rng: &mut SplitMix64| match rng.below(12) {
            0 => 0.0,
            1 => 1.0,
            _ => rng.uniform(0.001, 0.999) as f32,
        };
        let alpha: Vec<f32> = (0..n).map(|_| pick(&mut rng)).collect();
        let mask: Vec<f32> = (0..n).map(|_| pick(&mut rng)).collect();
        let gbuffer = pack(&mut rng, &alpha, 1, 5, 3);
        // Pre-filled at the loss' own scale K, so that the accumulation is visible.
        let k = WEIGHT / n as f64;
        let grad = (0..2 * n).map(|_| (k * rng.uniform(-1.0, 1.0)) as f32).collect();
        Self { w, h, alpha, mask, gbuffer, grad }
    }

    fn run(&self, ctx: &GpuContext) -> (Vec<f32>, f32) {
        let pred = ctx.buffer_from("gbuffer", &self.gbuffer).unwrap();
        let mask = ctx.buffer_from("mask", &self.mask).unwrap();
        let grad = ctx.buffer_from("grad", &self.grad).unwrap();
        let terms = ctx.buffer_from("terms", &[-7.0f32; 4]).unwrap();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let (w, h) = (self.w as u32, self.h as u32);
        let view = |buffer, stride, offset| ImageView { buffer, stride, offset };
        loss::bce(ctx, &mut enc, view(&pred, 5, 3), view(&mask, 1, 0), view(&grad, 2, 1), w, h, WEIGHT as f32, &terms)
            .unwrap();
        ctx.queue.submit([enc.finish()]);
        let t: Vec<f32> = ctx.read(&terms, 4).unwrap();
        assert_eq!(&t[1..], &[-7.0; 3], "bce wrote past terms[0]");
        (ctx.read(&grad, 2 * self.w * self.h).unwrap(), t[0])
    }
}

#[test]
fn gpu_bce_matches_the_reference() {
    let ctx = common::gpu();
    let (mut worst_grad, mut worst_term) = (0.0f64, 0.0f64);
    for (k, &(w, h)) in SIZES.iter().enumerate() {
        let case = BceCase::new(200 + k as u64, w, h);
        let (grad, term) = case.run(&ctx);
        let (value, reference) = r::bce(&d(&case.alpha), &d(&case.mask), WEIGHT);
        let scale = WEIGHT / (w * h) as f64;
        for i in 0..w * h {
            assert_eq!(grad[2 * i].to_bits(), case.grad[2 * i].to_bits(), "{w}×{h}: channel 0 of pixel {i} changed");
            let added = f64::from(grad[2 * i + 1]) - f64::from(case.grad[2 * i + 1]);
            let e = (added - reference[i]).abs() / (reference[i].abs() + scale);
            assert!(
                e <= BCE_GRAD_TOL,
                "{w}×{h} pixel {i} (a {}, m {}): {added} vs {}",
                case.alpha[i],
                case.mask[i],
                reference[i]
            );
            worst_grad = worst_grad.max(e);
        }
        let mean = value / WEIGHT;
        let e = (f64::from(term) - mean).abs() / mean.max(1.0);
        assert!(e <= BCE_TERM_TOL, "{w}×{h}: term {term} vs {mean}");
        worst_term = worst_term.max(e);
    }
    eprintln!("bce vs reference: gradient {worst_grad:.2e} (relative), term {worst_term:.2e}");
}

#[test]
fn reference_bce_gradient_matches_central_differences() {
    let mut rng = SplitMix64::new(9);
    let alpha: Vec<f64> = (0..40).map(|_| rng.uniform(0.01, 0.99)).collect();
    let mask: Vec<f64> = (0..40).map(|_| rng.next_f64()).collect();
    let (_, grad) = r::bce(&alpha, &mask, WEIGHT);
    for i in 0..alpha.len() {
        let mut a = alpha.clone();
        a[i] += 1e-6;
        let up = r::bce(&a, &mask, WEIGHT).0;
        a[i] -= 2e-6;
        let down = r::bce(&a, &mask, WEIGHT).0;
        let fd = (up - down) / 2e-6;
        assert!((fd - grad[i]).abs() <= 1e-6 * grad[i].abs().max(1e-3), "element {i}: {} vs fd {fd}", grad[i]);
    }
    // PyTorch's clamp: ln 0 = −100.
    let (value, _) = r::bce(&[0.0, 1.0], &[1.0, 0.0], 1.0);
    assert_eq!(value, 100.0);
}

#[test]
fn losses_reject_bad_views() {
    let ctx = common::gpu();
    let small = ctx.buffer_zeroed::<f32>("small", 10).unwrap();
    let big = ctx.buffer_zeroed::<f32>("big", 4 * 16 * 16).unwrap();
    let other = ctx.buffer_zeroed::<f32>("other", 4 * 16 * 16).unwrap();
    let terms = ctx.buffer_zeroed::<f32>("terms", 2).unwrap();
    let v = |buffer, stride, offset| ImageView { buffer, stride, offset };
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let cases = [
        (v(&small, 3, 0), v(&big, 3, 0), v(&other, 3, 0), 16), // pred too small
        (v(&big, 3, 1), v(&big, 3, 0), v(&other, 3, 0), 16),   // offset + 3 > stride
        (v(&big, 4, 0), v(&other, 4, 0), v(&big, 4, 0), 16),   // grad aliases pred
        (v(&big, 4, 0), v(&other, 4, 0), v(&small, 4, 0), 0),  // empty image
    ];
    for (pred, target, grad, size) in cases {
        let err = loss::l1_dssim(&ctx, &mut enc, pred, target, grad, None, size, size, 0.2, 1.0, &terms).unwrap_err();
        assert!(matches!(err, Error::BadInput { .. }), "{err}");
    }
    let err = loss::bce(&ctx, &mut enc, v(&big, 1, 0), v(&big, 1, 0), v(&big, 1, 0), 16, 16, 1.0, &terms).unwrap_err();
    assert!(matches!(err, Error::BadInput { .. }), "{err}");
}
