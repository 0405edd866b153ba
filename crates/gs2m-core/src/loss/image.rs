//! Image losses on strided views: L1 + D-SSIM (method §2.1) and BCE of the alpha map (§2.3).
//!
//! Kernels (shaders/loss_image.wgsl), one invocation per pixel in workgroups of
//! [`LOSS_WORKGROUP`], recorded in this order by [`l1_dssim`]:
//! 1. `ssim_blur_h`: horizontal 11-tap Gaussian blur of x, y, x², y², x·y (x = clamp(pred, 0, 1),
//!    y = target) into 15 scratch planes;
//! 2. `ssim_map`: the vertical blur gives μx, μy, E\[x²\], E\[y²\], E\[xy\] per pixel and channel, then
//!    SSIM S and pw·∂S/∂(μx, E\[x²\], E\[xy\]) (9 planes), and per-workgroup sums of pw·|x − y|, pw·S;
//! 3. `ssim_back_h` and 4. `ssim_grad`: the same separable blur of the 9 partial planes (the
//!    window is symmetric and zero padding makes the adjoint of the blur the blur itself), chained
//!    with ∂(x, x², xy)/∂x and the L1 part, masked where pred was clamped, ADDED into `grad`;
//! 5. `loss_reduce`: one workgroup sums the per-workgroup partials in a fixed order → `terms`.
//!
//! [`bce`] records `bce` (per-pixel loss and gradient, per-workgroup sums) then `loss_reduce`.
//! Every reduction has a fixed order (no float atomics): results are bit-identical run to run.
//! Scratch per [`l1_dssim`] call: 24 floats per pixel plus 2 per 256 pixels.

use super::{check_floats, check_view};
use crate::error::{Error, Result};
use crate::gpu::registry::{gpu_struct, StructLayout};
use crate::gpu::{record, shaders, GpuContext, KernelSpec, Work};

/// Invocations (pixels) per workgroup of every loss kernel; one partial sum per workgroup.
pub const LOSS_WORKGROUP: u32 = 256;

/// A strided view into a packed per-pixel f32 buffer `[H, W, stride]`: pixel p's channel c is at
/// `p · stride + offset + c`.
#[derive(Clone, Copy, Debug)]
pub struct ImageView<'a> {
    /// The buffer.
    pub buffer: &'a wgpu::Buffer,
    /// Floats per pixel.
    pub stride: u32,
    /// Index of the first channel used.
    pub offset: u32,
}

gpu_struct! {
    /// Parameter block of every loss kernel; mirrors `LossParams` in loss_image.wgsl.
    struct LossParams {
        width: u32,
        height: u32,
        pred_stride: u32,
        pred_offset: u32,
        target_stride: u32,
        target_offset: u32,
        grad_stride: u32,
        grad_offset: u32,
        has_weight: u32,
        num_partials: u32,
        lambda: f32,
        scale: f32,
        denominator: f32,
        num_terms: u32,
        _pad: [u32; 2],
        window: [[f32; 4]; 3],
    }
}

/// The layout of [`LossParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<LossParams>(kernel_specs().swap_remove(0))
}

/// What one loss call binds, checked.
struct Setup {
    params: LossParams,
    pixels: u32,
}

/// The kernel variants of this module (for validation tests).
pub fn kernel_specs() -> Vec<KernelSpec> {
    ["ssim_blur_h", "ssim_map", "ssim_back_h", "ssim_grad", "bce", "loss_reduce"]
        .into_iter()
        .map(|entry| KernelSpec::new(shaders::LOSS_IMAGE, entry))
        .collect()
}

/// The normalised 11-tap Gaussian (σ = 1.5) of 3DGS's SSIM. The reference computes its own
/// (checked against scipy), so a wrong window here fails the GPU-vs-reference test.
fn ssim_window() -> [f64; 11] {
    let g: [f64; 11] = std::array::from_fn(|k| {
        let d = k as f64 - 5.0;
        (-d * d / (2.0 * 1.5 * 1.5)).exp()
    });
    let sum: f64 = g.iter().sum();
    g.map(|v| v / sum)
}

/// Checks sizes, views and aliasing, and fills the parameter block.
#[allow(clippy::too_many_arguments)]
fn setup(
    name: &str,
    [pred, target, grad]: [&ImageView; 3],
    channels: u32,
    pixel_weight: Option<&wgpu::Buffer>,
    (width, height): (u32, u32),
    lambda: f32,
    weight: f32,
    terms: (&wgpu::Buffer, u32),
) -> Result<Setup> {
    let pixels = u64::from(width) * u64::from(height);
    if pixels == 0 || pixels > u64::from(u32::MAX) {
        return Err(Error::bad_input(
            format!("{name} size"),
            format!("{width}×{height}: needs at least one pixel and fewer than 2^32"),
        ));
    }
    let pixels = pixels as u32;
    check_view(&format!("{name} pred"), pred, channels, pixels)?;
    check_view(&format!("{name} target"), target, channels, pixels)?;
    check_view(&format!("{name} grad"), grad, channels, pixels)?;
    if let Some(w) = pixel_weight {
        check_floats(&format!("{name} pixel_weight"), w, u64::from(pixels))?;
    }
    check_floats(&format!("{name} terms"), terms.0, u64::from(terms.1))?;
    let read_only = [Some(pred.buffer), Some(target.buffer), pixel_weight];
    if read_only.iter().flatten().any(|b| *b == grad.buffer) {
        return Err(Error::bad_input(
            format!("{name} grad"),
            "shares its buffer with an input; the gradient needs a buffer of its own",
        ));
    }
    if !lambda.is_finite() || !weight.is_finite() {
        return Err(Error::bad_input(name, format!("lambda {lambda} and weight {weight} must be finite")));
    }
    let denominator = f64::from(channels) * f64::from(pixels);
    let mut window = [[0.0f32; 4]; 3];
    for (k, v) in ssim_window().iter().enumerate() {
        window[k / 4][k % 4] = *v as f32;
    }
    let params = LossParams {
        width,
        height,
        pred_stride: pred.stride,
        pred_offset: pred.offset,
        target_stride: target.stride,
        target_offset: target.offset,
        grad_stride: grad.stride,
        grad_offset: grad.offset,
        has_weight: u32::from(pixel_weight.is_some()),
        num_partials: pixels.div_ceil(LOSS_WORKGROUP),
        lambda,
        scale: (f64::from(weight) / denominator) as f32,
        denominator: denominator as f32,
        num_terms: terms.1,
        _pad: [0; 2],
        window,
    };
    Ok(Setup { params, pixels })
}

fn spec(entry: &'static str) -> KernelSpec {
    KernelSpec::new(shaders::LOSS_IMAGE, entry)
}

/// Records the final fixed-order sum of the per-workgroup partials into `terms`.
fn reduce(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    lp: &wgpu::Buffer,
    partials: &wgpu::Buffer,
    terms: &wgpu::Buffer,
) -> Result<()> {
    let bindings = [("lp", lp), ("partials_in", partials), ("loss_terms", terms)];
    record(ctx, enc, &spec("loss_reduce"), &bindings, Work::Groups([1, 1, 1]))
}

/// Records L = weight · mean over pixels × 3 of pw · [(1 − λ)·|clamp(pred, 0, 1) − target| +
/// λ·(1 − SSIM(clamp(pred, 0, 1), target))], λ = `lambda_dssim` (default 0.2), SSIM with the
/// 11×11 Gaussian window (σ = 1.5), C1 = 0.01², C2 = 0.03² and zero padding outside the image.
///
/// ADDS dL/dpred into `grad` (channels offset..offset+3 of each pixel; zero where pred is outside
/// [0, 1], as PyTorch's clamp), and writes the two unweighted terms [mean of pw·|x − y|, mean of
/// pw·S] (means over pixels × 3, no `weight`, no λ) into `terms` (2 f32) by a deterministic
/// reduction; without pixel weights (pw = 1) these are the plain mean L1 and mean SSIM. In general
/// L = weight · ((1 − λ)·terms\[0\] + λ·(mean(pw) − terms\[1\])).
///
/// `pixel_weight`: optional `[H, W]` f32 weights multiplying each pixel's contribution (masks);
/// None = 1. Views: 3 channels each; `grad` must not share a buffer with an input. Scratch
/// (24 floats per pixel) is allocated per call. Nothing runs until the caller submits `enc`.
#[allow(clippy::too_many_arguments)]
pub fn l1_dssim(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    pred: ImageView,
    target: ImageView,
    grad: ImageView,
    pixel_weight: Option<&wgpu::Buffer>,
    width: u32,
    height: u32,
    lambda_dssim: f32,
    weight: f32,
    terms: &wgpu::Buffer,
) -> Result<()> {
    let s =
        setup("l1_dssim", [&pred, &target, &grad], 3, pixel_weight, (width, height), lambda_dssim, weight, (terms, 2))?;
    let n = s.pixels as usize;
    let lp = ctx.params("l1_dssim params", &s.params);
    let blur = ctx.buffer_zeroed::<f32>("ssim blurred planes", 15 * n)?;
    let dmap = ctx.buffer_zeroed::<f32>("ssim partial planes", 9 * n)?;
    let partials = ctx.buffer_zeroed::<[f32; 2]>("loss partial sums", s.params.num_partials as usize)?;
    let none = ctx.buffer_zeroed::<f32>("no pixel weights", 1)?;
    let weights = pixel_weight.unwrap_or(&none);
    let (p, t, threads) = (pred.buffer, target.buffer, Work::Threads(s.pixels));
    record(
        ctx,
        enc,
        &spec("ssim_blur_h"),
        &[("lp", &lp), ("loss_pred", p), ("loss_target", t), ("blur_out", &blur)],
        threads,
    )?;
    let map = [
        ("lp", &lp),
        ("blur_in", &blur),
        ("loss_pred", p),
        ("loss_target", t),
        ("loss_weight", weights),
        ("dmap_out", &dmap),
        ("partials_out", &partials),
    ];
    record(ctx, enc, &spec("ssim_map"), &map, threads)?;
    record(ctx, enc, &spec("ssim_back_h"), &[("lp", &lp), ("dmap_in", &dmap), ("blur_out", &blur)], threads)?;
    let back = [
        ("lp", &lp),
        ("blur_in", &blur),
        ("loss_pred", p),
        ("loss_target", t),
        ("loss_weight", weights),
        ("loss_grad", grad.buffer),
    ];
    record(ctx, enc, &spec("ssim_grad"), &back, threads)?;
    reduce(ctx, enc, &lp, &partials, terms)
}

/// Records the binary cross-entropy of a rendered alpha (1 channel at `pred.offset`) against a
/// mask in [0, 1]: L = weight · mean(−(m·ln a + (1 − m)·ln(1 − a))), each log clamped at −100 as
/// PyTorch does. ADDS PyTorch's dL/da = weight/(H·W) · (a − m) / max(a·(1 − a), 1e-12) into
/// `grad` (1 channel) and writes the unweighted mean into `terms[0]` (terms\[1\] is left alone).
/// Alpha must lie in [0, 1]. Nothing runs until the caller submits `enc`.
#[allow(clippy::too_many_arguments)]
pub fn bce(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    pred: ImageView,
    mask: ImageView,
    grad: ImageView,
    width: u32,
    height: u32,
    weight: f32,
    terms: &wgpu::Buffer,
) -> Result<()> {
    let s = setup("bce", [&pred, &mask, &grad], 1, None, (width, height), 0.0, weight, (terms, 1))?;
    let lp = ctx.params("bce params", &s.params);
    let partials = ctx.buffer_zeroed::<[f32; 2]>("loss partial sums", s.params.num_partials as usize)?;
    let bindings = [
        ("lp", &lp),
        ("loss_pred", pred.buffer),
        ("loss_target", mask.buffer),
        ("loss_grad", grad.buffer),
        ("partials_out", &partials),
    ];
    record(ctx, enc, &spec("bce"), &bindings, Work::Threads(s.pixels))?;
    reduce(ctx, enc, &lp, &partials, terms)
}
