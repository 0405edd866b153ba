//! Adam on the GPU (method §1.2): PyTorch's `torch.optim.Adam` (no weight decay, no amsgrad) over
//! one f32 buffer in place, with gs2m's rule that fresh elements stay untouched.
//!
//! Kernel `adam_step` (shaders/adam.wgsl): one invocation per element, workgroups of
//! [`ADAM_WORKGROUP`], folded into 2D past 65535 workgroups. Bias corrections are computed on the
//! host in f64 and rounded once. The f64 twin is `crate::reference::adam`.

use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};

/// Invocations per workgroup of `adam_step` (one element each).
pub const ADAM_WORKGROUP: u32 = 256;

/// Hyper-parameters of one Adam update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay β1 in [0, 1) (0.9).
    pub beta1: f32,
    /// Second-moment decay β2 in [0, 1) (0.999).
    pub beta2: f32,
    /// Denominator floor ε (1e-15 for the Gaussians, 1e-8 for the cubemap).
    pub eps: f32,
    /// Step number t of this update, 1-based (bias correction uses β1ᵗ, β2ᵗ).
    pub step: u32,
}

/// Adam's first-moment decay for the Gaussians and the cubemap (3DGS's and GS-2M's, torch's default).
pub const BETA1: f32 = 0.9;
/// Adam's second-moment decay (as [`BETA1`]).
pub const BETA2: f32 = 0.999;

impl Default for AdamParams {
    /// lr 1e-3, betas ([`BETA1`], [`BETA2`]), ε = 1e-15 (the Gaussians' optimiser), step 1.
    fn default() -> Self {
        Self { lr: 1e-3, beta1: BETA1, beta2: BETA2, eps: 1e-15, step: 1 }
    }
}

gpu_struct! {
    /// Parameter block of `adam_step`; mirrors `AdamBlock` in adam.wgsl.
    struct AdamBlock {
        n: u32,
        step_size: f32,
        bias_correction2_sqrt: f32,
        eps: f32,
        beta2: f32,
        one_minus_beta1: f32,
        one_minus_beta2: f32,
        _pad: u32,
    }
}

/// The layout of [`AdamBlock`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<AdamBlock>(kernel_specs().swap_remove(0))
}

impl AdamBlock {
    fn new(n: u32, p: &AdamParams) -> Self {
        let t = f64::from(p.step);
        let (b1, b2) = (f64::from(p.beta1), f64::from(p.beta2));
        Self {
            n,
            step_size: (f64::from(p.lr) / (1.0 - b1.powf(t))) as f32,
            bias_correction2_sqrt: (1.0 - b2.powf(t)).sqrt() as f32,
            eps: p.eps,
            beta2: p.beta2,
            one_minus_beta1: (1.0 - b1) as f32,
            one_minus_beta2: (1.0 - b2) as f32,
            _pad: 0,
        }
    }
}

/// The kernel variants of this module (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    vec![KernelSpec::new(shaders::ADAM, "adam_step")]
}

fn check_params(p: &AdamParams) -> Result<()> {
    if p.step == 0 {
        return Err(Error::bad_input("adam_step step", "is 0; steps are 1-based (the first update is step 1)"));
    }
    for (what, b) in [("adam_step beta1", p.beta1), ("adam_step beta2", p.beta2)] {
        if !(0.0..1.0).contains(&b) {
            return Err(Error::bad_input(what, format!("is {b}; it must lie in [0, 1)")));
        }
    }
    if !p.lr.is_finite() || !p.eps.is_finite() || p.eps < 0.0 {
        return Err(Error::bad_input("adam_step", format!("lr {} and eps {} must be finite, eps ≥ 0", p.lr, p.eps)));
    }
    Ok(())
}

/// Records one bias-corrected Adam update of the first `n` elements of `param` in place, with
/// its moments `m` and `v` (all four buffers f32, at least `n` elements, all different):
/// m ← m + (1 − β1)(g − m), v ← β2·v + (1 − β2)·g², param ← param − lr/(1 − β1ᵗ) · m / (√v/√(1 − β2ᵗ) + ε).
/// Elements whose `grad` is exactly 0 and whose m and v are 0 stay untouched (fresh Gaussians);
/// everything else is standard PyTorch Adam. Nothing runs until the caller submits `enc`.
///
/// `n = 0` records nothing. Errors: step 0, betas outside [0, 1), non-finite lr or eps, buffers
/// that are too small or shared.
#[allow(clippy::too_many_arguments)]
pub fn adam_step(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    param: &wgpu::Buffer,
    grad: &wgpu::Buffer,
    m: &wgpu::Buffer,
    v: &wgpu::Buffer,
    n: u32,
    p: &AdamParams,
) -> Result<()> {
    check_params(p)?;
    if n == 0 {
        return Ok(());
    }
    let buffers = [("adam_param", param), ("adam_grad", grad), ("adam_m", m), ("adam_v", v)];
    for (i, (what, buf)) in buffers.iter().enumerate() {
        if buf.size() / 4 < u64::from(n) {
            return Err(Error::bad_input(*what, format!("holds {} f32, fewer than n = {n}", buf.size() / 4)));
        }
        if let Some((other, _)) = buffers[..i].iter().find(|(_, b)| b == buf) {
            return Err(Error::bad_input(
                *what,
                format!("is the same buffer as {other}; Adam needs four different buffers"),
            ));
        }
    }
    let block = ctx.params("adam params", &AdamBlock::new(n, p));
    let mut bindings = vec![("adam", &block)];
    bindings.extend(buffers);
    record(ctx, enc, &KernelSpec::new(shaders::ADAM, "adam_step"), &bindings, Work::Threads(n))
}
