//! Adam on the GPU against the f64 reference (PyTorch's update) over several steps, across
//! workgroup and 2D-fold boundaries, for both ε of the method, and the fresh-element rule.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gs2m_core::gpu::GpuContext;
use gs2m_core::reference::adam as r;
use gs2m_core::reference::SplitMix64;
use gs2m_core::train::adam::{adam_step, AdamParams, ADAM_WORKGROUP};
use gs2m_core::Error;

/// Element counts around the 256-invocation workgroup and a multi-group grid.
const SIZES: [usize; 7] = [1, 5, 255, 256, 257, 1000, 70_001];
/// Steps run back to back (bias correction changes every step).
const STEPS: u32 = 6;
/// Parameter error after the steps, relative to lr + |param|: each step moves a parameter by
/// ≤ ~lr, computed in f32 (a few ulps of the step), and the f32 parameter itself rounds to an
/// ulp of |param| per step (measured below 1e-6).
const PARAM_TOL: f64 = 1e-5;
/// Moment error relative to its scale: v relative to itself (a sum of positive terms); m, a sum of
/// signed terms that may cancel, relative to the same average of |g| (measured below 1e-6).
const MOMENT_TOL: f64 = 1e-5;

/// Gradients of very different magnitudes, ~1 in 8 exactly 0 (in every step for `fresh`).
fn grads(rng: &mut SplitMix64, n: usize, fresh: &[bool]) -> Vec<f32> {
    (0..n)
        .map(|i| {
            if fresh[i] || rng.below(8) == 0 {
                0.0
            } else {
                (rng.normal() * 10f64.powf(rng.uniform(-6.0, 0.0))) as f32
            }
        })
        .collect()
}

struct Tensors {
    param: wgpu::Buffer,
    grad: wgpu::Buffer,
    m: wgpu::Buffer,
    v: wgpu::Buffer,
}

fn upload(ctx: &GpuContext, param: &[f32], m: &[f32], v: &[f32]) -> Tensors {
    Tensors {
        param: ctx.buffer_from("param", param).unwrap(),
        grad: ctx.buffer_zeroed::<f32>("grad", param.len()).unwrap(),
        m: ctx.buffer_from("m", m).unwrap(),
        v: ctx.buffer_from("v", v).unwrap(),
    }
}

fn step(ctx: &GpuContext, t: &Tensors, grad: &[f32], n: usize, p: &AdamParams) {
    ctx.queue.write_buffer(&t.grad, 0, bytemuck::cast_slice(grad));
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    adam_step(ctx, &mut enc, &t.param, &t.grad, &t.m, &t.v, n as u32, p).unwrap();
    ctx.queue.submit([enc.finish()]);
}

fn reference_params(p: &AdamParams) -> r::AdamParams {
    r::AdamParams {
        lr: f64::from(p.lr),
        beta1: f64::from(p.beta1),
        beta2: f64::from(p.beta2),
        eps: f64::from(p.eps),
        step: p.step,
    }
}

fn d(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

/// Runs `STEPS` steps on the GPU and in f64 from the same start; returns the worst errors.
fn compare(ctx: &GpuContext, n: usize, eps: f32, seed: u64) -> (f64, f64) {
    let mut rng = SplitMix64::new(seed);
    let fresh: Vec<bool> = (0..n).map(|_| rng.below(10) == 0).collect();
    let param: Vec<f32> = (0..n).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
    // Some elements start with moments from earlier steps, fresh ones with zeros.
    let m: Vec<f32> =
        (0..n).map(|i| if fresh[i] || rng.below(2) == 0 { 0.0 } else { (1e-3 * rng.normal()) as f32 }).collect();
    let v: Vec<f32> = m.iter().map(|&mi| if mi == 0.0 { 0.0 } else { (1e-6 * rng.next_f64()) as f32 }).collect();
    let t = upload(ctx, &param, &m, &v);
    let (mut rp, mut rm, mut rv) = (d(&param), d(&m), d(&v));
    let mut m_scale: Vec<f64> = rm.iter().map(|x| x.abs()).collect();
    let lr = 1e-2;
    for s in 1..=STEPS {
        let p = AdamParams { lr, beta1: 0.9, beta2: 0.999, eps, step: s };
        let g = grads(&mut rng, n, &fresh);
        step(ctx, &t, &g, n, &p);
        r::adam_step(&mut rp, &d(&g), &mut rm, &mut rv, &reference_params(&p));
        m_scale.iter_mut().zip(&g).for_each(|(a, gi)| *a = 0.9 * *a + 0.1 * f64::from(*gi).abs());
    }
    let gp: Vec<f32> = ctx.read(&t.param, n).unwrap();
    let gm: Vec<f32> = ctx.read(&t.m, n).unwrap();
    let gv: Vec<f32> = ctx.read(&t.v, n).unwrap();
    let (mut pe, mut me) = (0.0f64, 0.0f64);
    for i in 0..n {
        if fresh[i] {
            assert_eq!(gp[i].to_bits(), param[i].to_bits(), "n {n}: fresh element {i} moved");
            assert_eq!((gm[i], gv[i]), (0.0, 0.0), "n {n}: fresh element {i} got moments");
        }
        let e = (f64::from(gp[i]) - rp[i]).abs() / (f64::from(lr) + rp[i].abs());
        assert!(e <= PARAM_TOL, "n {n}, eps {eps}: param {i}: {} vs {} ({e:.2e})", gp[i], rp[i]);
        for (what, g, r, scale) in [("m", gm[i], rm[i], m_scale[i]), ("v", gv[i], rv[i], rv[i])] {
            let e = (f64::from(g) - r).abs() / (scale + 1e-30);
            assert!(e <= MOMENT_TOL, "n {n}: {what}[{i}]: {g} vs {r} ({e:.2e})");
            me = me.max(e);
        }
        pe = pe.max(e);
    }
    (pe, me)
}

#[test]
fn gpu_adam_matches_the_reference_over_several_steps() {
    let ctx = common::gpu();
    let (mut pe, mut me) = (0.0f64, 0.0f64);
    for (k, &n) in SIZES.iter().enumerate() {
        for eps in [1e-15, 1e-8] {
            let (p, m) = compare(&ctx, n, eps, 10 + k as u64);
            (pe, me) = (pe.max(p), me.max(m));
        }
    }
    eprintln!("adam vs reference after {STEPS} steps: param {pe:.2e} (of lr), moments {me:.2e} (relative)");
}

#[test]
fn gpu_adam_covers_a_grid_folded_into_2d() {
    // More than 65535 workgroups of 256: the dispatch folds into y and the kernel unfolds it.
    let ctx = common::gpu();
    let n = 65_535 * ADAM_WORKGROUP as usize + 3_000;
    let (pe, me) = compare_one_step(&ctx, n);
    eprintln!("adam at n = {n} (2D grid): param {pe:.2e}, moments {me:.2e}");
}

/// One step from zero moments: every element with g ≠ 0 moves by ≈ −lr·sign(g).
fn compare_one_step(ctx: &GpuContext, n: usize) -> (f64, f64) {
    let param: Vec<f32> = (0..n).map(|i| (i % 1000) as f32 * 1e-3).collect();
    let grad: Vec<f32> = (0..n).map(|i| if i % 7 == 3 { 0.0 } else { ((i % 13) as f32 - 6.5) * 0.01 }).collect();
    let zeros = vec![0.0f32; n];
    let t = upload(ctx, &param, &zeros, &zeros);
    let p = AdamParams { lr: 1e-3, ..Default::default() };
    step(ctx, &t, &grad, n, &p);
    let (mut rp, mut rm, mut rv) = (d(&param), vec![0.0; n], vec![0.0; n]);
    r::adam_step(&mut rp, &d(&grad), &mut rm, &mut rv, &reference_params(&p));
    let gp: Vec<f32> = ctx.read(&t.param, n).unwrap();
    let gm: Vec<f32> = ctx.read(&t.m, n).unwrap();
    let (mut pe, mut me) = (0.0f64, 0.0f64);
    for i in 0..n {
        let e = (f64::from(gp[i]) - rp[i]).abs() / (1e-3 + rp[i].abs());
        assert!(e <= PARAM_TOL, "param {i} of {n}: {} vs {}", gp[i], rp[i]);
        let em = (f64::from(gm[i]) - rm[i]).abs() / (rm[i].abs() + 1e-30);
        assert!(em <= MOMENT_TOL, "m {i} of {n}: {} vs {}", gm[i], rm[i]);
        (pe, me) = (pe.max(e), me.max(em));
    }
    (pe, me)
}

#[test]
fn fresh_elements_stay_untouched_and_momentum_carries_others() {
    let ctx = common::gpu();
    // 0: fresh (g = m = v = 0); 1: g = 0 but momentum; 2: g = 0, m = 0, v > 0; 3: first gradient.
    let param = [0.5f32, 0.5, 0.5, 0.5];
    let m = [0.0f32, 1e-3, 0.0, 0.0];
    let v = [0.0f32, 1e-6, 1e-6, 0.0];
    let grad = [0.0f32, 0.0, 0.0, -0.2];
    let t = upload(&ctx, &param, &m, &v);
    step(&ctx, &t, &grad, 4, &AdamParams { lr: 0.01, step: 3, ..Default::default() });
    let p: Vec<f32> = ctx.read(&t.param, 4).unwrap();
    let gm: Vec<f32> = ctx.read(&t.m, 4).unwrap();
    let gv: Vec<f32> = ctx.read(&t.v, 4).unwrap();
    assert_eq!((p[0].to_bits(), gm[0], gv[0]), (0.5f32.to_bits(), 0.0, 0.0), "the fresh element changed");
    assert!(
        p[1] < 0.5 && gm[1] < m[1] && gv[1] < v[1],
        "momentum must keep moving element 1: {} {} {}",
        p[1],
        gm[1],
        gv[1]
    );
    assert_eq!(p[2], 0.5, "m = 0 gives no step");
    assert!(gv[2] < v[2], "v decays even without a gradient");
    assert!(p[3] > 0.5, "a negative gradient moves the parameter up");
}

#[test]
fn adam_rejects_bad_parameters_and_buffers() {
    let ctx = common::gpu();
    let a = ctx.buffer_zeroed::<f32>("a", 64).unwrap();
    let b = ctx.buffer_zeroed::<f32>("b", 64).unwrap();
    let c = ctx.buffer_zeroed::<f32>("c", 64).unwrap();
    let small = ctx.buffer_zeroed::<f32>("small", 8).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let ok = AdamParams::default();
    let cases: [(&wgpu::Buffer, &wgpu::Buffer, AdamParams); 4] = [
        (&small, &c, ok),                          // m too small for n = 64
        (&b, &a, ok),                              // m aliases grad
        (&b, &c, AdamParams { step: 0, ..ok }),    // steps are 1-based
        (&b, &c, AdamParams { beta2: 1.0, ..ok }), // β2 outside [0, 1)
    ];
    for (m, v, p) in cases {
        let err =
            adam_step(&ctx, &mut enc, &ctx.buffer_zeroed::<f32>("param", 64).unwrap(), &a, m, v, 64, &p).unwrap_err();
        assert!(matches!(err, Error::BadInput { .. }), "{err}");
    }
}
