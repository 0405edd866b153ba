//! Stable radix sort of u32 keys carrying u32 values.
//!
//! [`sort_pairs`] records a least-significant-digit radix sort by the low `bits` bits of the keys,
//! 4 bits per pass (`ceil(bits / 4)` passes), into the caller's encoder. Portable: core WGSL only,
//! no subgroups, within the WebGPU default limits (≤ 7 storage buffers and ≈ 10.3 KiB workgroup
//! memory per kernel, 256 invocations, workgroup grids folded into 2D past 65535).
//!
//! Each pass, over blocks of [`SORT_BLOCK`] pairs (one workgroup of 256 invocations × 4 pairs):
//! 1. `sort_count`: the 16 digit counts of every block, digit-major (`counts[digit · blocks + block]`);
//! 2. exclusive scan of the counts ([`super::scan`]): each (digit, block)'s first output slot;
//! 3. `sort_scatter`: every pair's rank among its block's pairs of the same digit, from a prefix sum
//!    of per-invocation digit counts (not from atomic order, so the pass is stable and
//!    deterministic), a reorder through workgroup memory, and the write to slot + rank.
//!
//! Scratch per call: a second key and value buffer (`8 · n` bytes, ping-pong), the counts and their
//! scan (`2 · 16 · ceil(n / 1024)` u32) and the scan's block sums (a few KiB).

use super::context::GpuContext;
use super::kernel::Kernel;
use super::registry::{gpu_struct, StructLayout};
use super::scan::{block_groups, ScanPlan};
use super::shaders::{KernelSpec, SORT};
use crate::error::{Error, Result};

/// Pairs one workgroup sorts per pass: 256 invocations × 4 consecutive pairs.
pub const SORT_BLOCK: u32 = 1024;

/// Key bits sorted per pass (16 buckets).
pub const BITS_PER_PASS: u32 = 4;

/// Buckets per pass.
const RADIX: u32 = 1 << BITS_PER_PASS;

gpu_struct! {
    /// Parameters of one pass; mirrors `SortParams` in sort.wgsl.
    struct SortParams {
        n: u32,
        shift: u32,
        mask: u32,
        num_blocks: u32,
    }
}

/// The layout of [`SortParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<SortParams>(KernelSpec::new(SORT, "sort_count"))
}

/// The sort's kernels.
pub fn kernel_specs() -> Vec<KernelSpec> {
    vec![KernelSpec::new(SORT, "sort_count"), KernelSpec::new(SORT, "sort_scatter")]
}

/// Where [`sort_pairs`] left the sorted pairs (clones of `wgpu::Buffer` are cheap handles).
#[derive(Clone, Debug)]
pub struct SortedPairs {
    /// The sorted keys (whole keys, including the bits above the sorted ones) in `0..n`.
    pub keys: wgpu::Buffer,
    /// The values, moved with their keys, in `0..n`.
    pub values: wgpu::Buffer,
}

/// Number of passes [`sort_pairs`] records for `bits` key bits: `ceil(bits / 4)`.
pub fn pass_count(bits: u32) -> u32 {
    bits.div_ceil(BITS_PER_PASS)
}

/// Records a stable sort of the first `n` (key, value) pairs by the low `bits` bits of the key
/// (`1..=32`), ascending, into `encoder` (one compute pass; nothing runs until the caller submits).
/// Bits of a key above `bits` do not influence the order; they travel with the key. Pairs of equal
/// sorted bits keep their input order. The same input always gives the same output bits.
///
/// Buffers: `keys` and `values` (two different storage buffers, each at least `n` u32) are used as
/// ping-pong storage and are overwritten; a second pair of buffers is allocated inside. The result
/// lies in the input buffers when the pass count `ceil(bits / 4)` is even (bits 5..=8, 13..=16,
/// 21..=24, 29..=32) and in the allocated pair when it is odd; [`SortedPairs`] names whichever
/// holds it. Elements past `n` of the returned buffers are unspecified.
///
/// `n = 0` records nothing and returns the inputs. Errors: `bits` outside `1..=32`, buffers that
/// are too small or the same, or scratch the device cannot allocate.
pub fn sort_pairs(
    ctx: &GpuContext,
    encoder: &mut wgpu::CommandEncoder,
    keys: &wgpu::Buffer,
    values: &wgpu::Buffer,
    n: u32,
    bits: u32,
) -> Result<SortedPairs> {
    if !(1..=32).contains(&bits) {
        return Err(Error::bad_input("sort_pairs bits", format!("is {bits}; sort by 1 to 32 low key bits")));
    }
    if n == 0 {
        return Ok(SortedPairs { keys: keys.clone(), values: values.clone() });
    }
    if keys == values {
        return Err(Error::bad_input("sort_pairs", "keys and values must be different buffers"));
    }
    for (what, buf) in [("sort_pairs keys", keys), ("sort_pairs values", values)] {
        if buf.size() / 4 < u64::from(n) {
            return Err(Error::bad_input(what, format!("holds {} u32, fewer than n = {n}", buf.size() / 4)));
        }
    }

    let num_blocks = n.div_ceil(SORT_BLOCK);
    let num_counts = num_blocks * RADIX; // ≤ 2^22 · 16: no overflow for n < 2^32
    let counts = ctx.buffer_zeroed::<u32>("sort digit counts", num_counts as usize)?;
    let offsets = ctx.buffer_zeroed::<u32>("sort digit offsets", num_counts as usize + 1)?;
    let scan = ScanPlan::new(ctx, num_counts)?;
    let spare_keys = ctx.buffer_zeroed::<u32>("sort keys (ping-pong)", n as usize)?;
    let spare_values = ctx.buffer_zeroed::<u32>("sort values (ping-pong)", n as usize)?;
    let count = Kernel::get(ctx, &KernelSpec::new(SORT, "sort_count"))?;
    let scatter = Kernel::get(ctx, &KernelSpec::new(SORT, "sort_scatter"))?;
    let count_groups = block_groups(&count, num_blocks)?;
    let scatter_groups = block_groups(&scatter, num_blocks)?;

    let mut src = SortedPairs { keys: keys.clone(), values: values.clone() };
    let mut dst = SortedPairs { keys: spare_keys, values: spare_values };
    let mut pass = ctx.begin_pass(encoder, "sort_pairs");
    for p in 0..pass_count(bits) {
        let shift = p * BITS_PER_PASS;
        let width = (bits - shift).min(BITS_PER_PASS);
        let params = ctx.params("sort params", &SortParams { n, shift, mask: (1 << width) - 1, num_blocks });
        count.dispatch(
            ctx,
            &mut pass,
            &[("sort_params", &params), ("keys_in", &src.keys), ("counts", &counts)],
            count_groups,
        )?;
        scan.record(ctx, &mut pass, &counts, &offsets)?;
        scatter.dispatch(
            ctx,
            &mut pass,
            &[
                ("sort_params", &params),
                ("keys_in", &src.keys),
                ("values_in", &src.values),
                ("offsets", &offsets),
                ("keys_out", &dst.keys),
                ("values_out", &dst.values),
            ],
            scatter_groups,
        )?;
        std::mem::swap(&mut src, &mut dst);
    }
    Ok(src)
}
