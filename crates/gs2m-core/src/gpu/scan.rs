//! Exclusive prefix sums over u32 buffers.
//!
//! [`exclusive_scan`] records `output[i] = Σ_{j<i} input[j]` for `i in 0..=n` into the caller's
//! encoder (so `output[n]` is the total; sums wrap modulo 2^32). Kernels are in `shaders/scan.wgsl`:
//! one workgroup (256 invocations × 4 elements) scans a block of [`SCAN_BLOCK`] elements. A scan of
//! more than one block is `scan_reduce` (one sum per block) → the block sums scanned the same way
//! (recursively, one level per factor of 1024) → `scan_add_blocks` (each block again, starting at
//! its scanned sum). Scratch per level: the block sums and their scan, `8 · blocks + 4` bytes.
//! Everything is integer arithmetic in a fixed order: the same input gives the same output bits.

use std::sync::Arc;

use super::context::GpuContext;
use super::kernel::Kernel;
use super::registry::{gpu_struct, StructLayout};
use super::shaders::{KernelSpec, SCAN};
use crate::error::{Error, Result};

/// Elements one workgroup scans: 256 invocations × 4 consecutive elements.
pub const SCAN_BLOCK: u32 = 1024;

gpu_struct! {
    /// Parameters of one scan level; mirrors `ScanParams` in scan.wgsl.
    struct ScanParams {
        n: u32,
        num_blocks: u32,
        _pad: [u32; 2],
    }
}

/// The layout of [`ScanParams`] and a kernel that declares its WGSL twin (checked by `tests/registry.rs`).
pub(crate) fn layout() -> StructLayout {
    StructLayout::of::<ScanParams>(KernelSpec::new(SCAN, "scan_reduce"))
}

/// The scan's kernels.
pub fn kernel_specs() -> Vec<KernelSpec> {
    ["scan_reduce", "scan_blocks", "scan_add_blocks"].into_iter().map(|entry| KernelSpec::new(SCAN, entry)).collect()
}

/// Workgroups for `blocks` workgroup-sized blocks of `kernel`, folded into y past 65535.
pub(crate) fn block_groups(kernel: &Kernel, blocks: u32) -> Result<[u32; 3]> {
    let threads = blocks.checked_mul(kernel.workgroup_size[0]).ok_or_else(|| {
        Error::bad_input(kernel.name.clone(), format!("{blocks} workgroups are more than one dispatch can address"))
    })?;
    Ok(kernel.groups_for(threads))
}

/// One level of a scan: its parameters and, when it has more than one block, the scratch that
/// holds the block sums and their exclusive scan (the input of the next level).
struct Level {
    params: wgpu::Buffer,
    num_blocks: u32,
    sums: Option<(wgpu::Buffer, wgpu::Buffer)>,
}

/// A scan of a fixed length with its scratch and kernels, recordable many times (the sort scans
/// its digit counts once per pass with one plan).
pub(crate) struct ScanPlan {
    levels: Vec<Level>,
    reduce: Arc<Kernel>,
    blocks: Arc<Kernel>,
    add_blocks: Arc<Kernel>,
}

impl ScanPlan {
    /// Builds the kernels, parameters and scratch for scans of `n` elements.
    pub(crate) fn new(ctx: &GpuContext, n: u32) -> Result<Self> {
        let mut levels = Vec::new();
        let mut len = n;
        loop {
            let outputs =
                len.checked_add(1).ok_or_else(|| Error::bad_input("exclusive_scan", "n must be below 2^32 - 1"))?;
            let num_blocks = outputs.div_ceil(SCAN_BLOCK);
            let params = ctx.params("scan params", &ScanParams { n: len, num_blocks, _pad: [0; 2] });
            if num_blocks == 1 {
                levels.push(Level { params, num_blocks, sums: None });
                break;
            }
            let sums = ctx.buffer_zeroed::<u32>("scan block sums", num_blocks as usize)?;
            let scanned = ctx.buffer_zeroed::<u32>("scan block offsets", num_blocks as usize + 1)?;
            levels.push(Level { params, num_blocks, sums: Some((sums, scanned)) });
            len = num_blocks;
        }
        Ok(Self {
            levels,
            reduce: Kernel::get(ctx, &KernelSpec::new(SCAN, "scan_reduce"))?,
            blocks: Kernel::get(ctx, &KernelSpec::new(SCAN, "scan_blocks"))?,
            add_blocks: Kernel::get(ctx, &KernelSpec::new(SCAN, "scan_add_blocks"))?,
        })
    }

    /// Records the scan of `input` (the plan's `n` elements) into `output` (`n + 1` elements).
    pub(crate) fn record(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        input: &wgpu::Buffer,
        output: &wgpu::Buffer,
    ) -> Result<()> {
        self.record_level(ctx, pass, 0, input, output)
    }

    fn record_level(
        &self,
        ctx: &GpuContext,
        pass: &mut wgpu::ComputePass<'_>,
        level: usize,
        input: &wgpu::Buffer,
        output: &wgpu::Buffer,
    ) -> Result<()> {
        let Some(lvl) = self.levels.get(level) else {
            return Err(Error::Shader {
                kernel: "exclusive_scan".into(),
                why: format!("scan plan has no level {level}"),
            });
        };
        let params = ("scan_params", &lvl.params);
        match &lvl.sums {
            None => {
                let groups = block_groups(&self.blocks, lvl.num_blocks)?;
                self.blocks.dispatch(ctx, pass, &[params, ("scan_in", input), ("scan_out", output)], groups)
            }
            Some((sums, scanned)) => {
                let groups = block_groups(&self.reduce, lvl.num_blocks)?;
                self.reduce.dispatch(ctx, pass, &[params, ("scan_in", input), ("scan_sums", sums)], groups)?;
                self.record_level(ctx, pass, level + 1, sums, scanned)?;
                let groups = block_groups(&self.add_blocks, lvl.num_blocks)?;
                self.add_blocks.dispatch(
                    ctx,
                    pass,
                    &[params, ("scan_in", input), ("scan_out", output), ("scan_offsets", scanned)],
                    groups,
                )
            }
        }
    }
}

/// Records an exclusive prefix sum: `output[i] = Σ_{j<i} input[j]` for `i in 0..=n` (so
/// `output[n]` = total; sums wrap modulo 2^32) into `encoder`, in one compute pass.
///
/// `input` must hold at least `n` u32 and `output` at least `n + 1` u32, as two different storage
/// buffers. Scratch buffers (about `8 · n / 1024` bytes) are allocated inside and released when
/// the recorded work is done. `n = 0` writes `output[0] = 0`. Nothing runs until the caller submits.
pub fn exclusive_scan(
    ctx: &GpuContext,
    encoder: &mut wgpu::CommandEncoder,
    input: &wgpu::Buffer,
    output: &wgpu::Buffer,
    n: u32,
) -> Result<()> {
    if input == output {
        return Err(Error::bad_input("exclusive_scan", "input and output must be different buffers"));
    }
    let words = |buf: &wgpu::Buffer| buf.size() / 4;
    if words(input) < u64::from(n) {
        return Err(Error::bad_input(
            "exclusive_scan input",
            format!("holds {} u32, the scan of n = {n} reads {n}", words(input)),
        ));
    }
    if words(output) < u64::from(n) + 1 {
        return Err(Error::bad_input(
            "exclusive_scan output",
            format!("holds {} u32, n = {n} needs n + 1 = {}", words(output), u64::from(n) + 1),
        ));
    }
    let plan = ScanPlan::new(ctx, n)?;
    let mut pass = ctx.begin_pass(encoder, "exclusive_scan");
    plan.record(ctx, &mut pass, input, output)
}
