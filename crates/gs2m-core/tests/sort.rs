//! The exclusive scan and the stable radix sort against CPU references, at sizes that cross every
//! block and scan-level boundary; stability, ignored high key bits, determinism, n = 0, errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gs2m_core::gpu::scan::exclusive_scan;
use gs2m_core::gpu::sort::{pass_count, sort_pairs};
use gs2m_core::gpu::GpuContext;
use gs2m_core::Error;

/// splitmix64: a small deterministic generator (the tests need no crate for it).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn u32(&mut self) -> u32 {
        (self.next() >> 32) as u32
    }
}

fn mix(x: u32) -> u32 {
    let mut r = Rng(u64::from(x) ^ 0x5eed);
    r.u32()
}

fn gpu_scan(ctx: &GpuContext, input: &[u32]) -> Vec<u32> {
    let n = input.len();
    let inp = ctx.buffer_from("scan in", input).unwrap();
    let out = ctx.buffer_zeroed::<u32>("scan out", n + 1).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    exclusive_scan(ctx, &mut enc, &inp, &out, n as u32).unwrap();
    ctx.queue.submit([enc.finish()]);
    let result = ctx.read::<u32>(&out, n + 1).unwrap();
    ctx.check("scan").unwrap();
    result
}

fn cpu_scan(input: &[u32]) -> Vec<u32> {
    let mut out = Vec::with_capacity(input.len() + 1);
    let mut acc = 0u32;
    out.push(0);
    for &x in input {
        acc = acc.wrapping_add(x);
        out.push(acc);
    }
    out
}

#[test]
fn exclusive_scan_matches_the_cpu_across_block_and_level_boundaries() {
    let ctx = common::gpu();
    let mut rng = Rng(1);
    for n in [0usize, 1, 2, 255, 256, 257, 1023, 1024, 1025, 4095, 262_145, 1_048_576 + 17] {
        // Random, mostly non-zero values whose total still fits a u32.
        let max = (u32::MAX as usize / n.max(1)).min(1 << 20) as u32;
        let input: Vec<u32> = (0..n).map(|_| rng.u32() % max).collect();
        let want = cpu_scan(&input);
        assert!(n == 0 || want[n] > want[n / 2], "test values must not be all zero");
        let got = gpu_scan(&ctx, &input);
        if let Some(i) = (0..=n).find(|&i| got[i] != want[i]) {
            panic!("scan n = {n}: first mismatch at {i}: got {} want {}", got[i], want[i]);
        }
    }
}

#[test]
fn exclusive_scan_rejects_small_or_shared_buffers() {
    let ctx = common::gpu();
    let a = ctx.buffer_zeroed::<u32>("a", 100).unwrap();
    let b = ctx.buffer_zeroed::<u32>("b", 100).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let small = exclusive_scan(&ctx, &mut enc, &a, &b, 100).unwrap_err();
    assert!(matches!(small, Error::BadInput { .. }) && small.to_string().contains("n + 1"), "{small}");
    let same = exclusive_scan(&ctx, &mut enc, &a, &a, 10).unwrap_err();
    assert!(matches!(same, Error::BadInput { .. }), "{same}");
}

/// Runs the GPU sort and reads back (keys, values).
fn gpu_sort(ctx: &GpuContext, keys: &[u32], values: &[u32], bits: u32) -> (Vec<u32>, Vec<u32>) {
    let n = keys.len();
    let k = ctx.buffer_from("keys", keys).unwrap();
    let v = ctx.buffer_from("values", values).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let sorted = sort_pairs(ctx, &mut enc, &k, &v, n as u32, bits).unwrap();
    ctx.queue.submit([enc.finish()]);
    // Where the result lies is documented: the inputs after an even number of passes.
    assert_eq!(sorted.keys == k, pass_count(bits) % 2 == 0, "result buffer for bits = {bits}");
    let out = (ctx.read::<u32>(&sorted.keys, n).unwrap(), ctx.read::<u32>(&sorted.values, n).unwrap());
    ctx.check("sort").unwrap();
    out
}

/// Keys with many duplicates in their low `bits` bits, random bits above them (to be ignored),
/// and a few extremes; values are the original indices.
fn test_pairs(n: usize, bits: u32, seed: u64) -> (Vec<u32>, Vec<u32>) {
    let mut rng = Rng(seed);
    let mask = if bits == 32 { u32::MAX } else { (1u32 << bits) - 1 };
    let distinct = (n as u32 / 8).max(3);
    let keys = (0..n)
        .map(|i| {
            let low = match i % 97 {
                0 => 0,
                1 => mask,
                _ => mix(rng.u32() % distinct) & mask,
            };
            let high = if bits == 32 { 0 } else { rng.u32() << bits };
            if i % 101 == 5 {
                u32::MAX // the KEY_INVALID sentinel
            } else {
                low | high
            }
        })
        .collect();
    (keys, (0..n as u32).collect())
}

fn check_sort(ctx: &GpuContext, n: usize, bits: u32, seed: u64) {
    let (keys, values) = test_pairs(n, bits, seed);
    let mask = if bits == 32 { u32::MAX } else { (1u32 << bits) - 1 };
    let mut want: Vec<(u32, u32)> = keys.iter().copied().zip(values.iter().copied()).collect();
    want.sort_by_key(|&(k, _)| k & mask); // stable
    let (gk, gv) = gpu_sort(ctx, &keys, &values, bits);
    if let Some(i) = (0..n).find(|&i| (gk[i], gv[i]) != want[i]) {
        panic!(
            "sort n = {n} bits = {bits}: first mismatch at {i}: got ({:#x}, {}) want ({:#x}, {})",
            gk[i], gv[i], want[i].0, want[i].1
        );
    }
}

#[test]
fn sort_pairs_is_a_stable_sort_by_the_low_bits() {
    let ctx = common::gpu();
    for (i, n) in [1usize, 15, 256, 1023, 1024, 1025, 4097, 65_537, 1_000_003].into_iter().enumerate() {
        for bits in [4, 7, 13, 32] {
            check_sort(&ctx, n, bits, 100 + i as u64 * 7 + u64::from(bits));
        }
    }
}

#[test]
fn sort_pairs_past_4m_pairs_and_4096_blocks() {
    let ctx = common::gpu();
    // 4M + 1: 4097 blocks, 65,552 digit counts (a two-level scan per pass).
    check_sort(&ctx, (1 << 22) + 1, 13, 9);
}

#[test]
fn sort_pairs_is_deterministic_and_n_zero_is_a_no_op() {
    let ctx = common::gpu();
    let (keys, values) = test_pairs(300_007, 32, 5);
    assert_eq!(gpu_sort(&ctx, &keys, &values, 32), gpu_sort(&ctx, &keys, &values, 32));

    let k = ctx.buffer_from("keys", &[3u32, 1, 2]).unwrap();
    let v = ctx.buffer_from("values", &[0u32, 1, 2]).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let sorted = sort_pairs(&ctx, &mut enc, &k, &v, 0, 32).unwrap();
    assert!(sorted.keys == k && sorted.values == v);
    ctx.queue.submit([enc.finish()]);
    assert_eq!(ctx.read::<u32>(&k, 3).unwrap(), [3, 1, 2]);
    ctx.check("n = 0").unwrap();
}

#[test]
fn sort_pairs_rejects_bad_bits_and_small_buffers() {
    let ctx = common::gpu();
    let k = ctx.buffer_zeroed::<u32>("keys", 64).unwrap();
    let v = ctx.buffer_zeroed::<u32>("values", 64).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    for bits in [0, 33] {
        let err = sort_pairs(&ctx, &mut enc, &k, &v, 64, bits).unwrap_err();
        assert!(matches!(err, Error::BadInput { .. }) && err.to_string().contains("bits"), "{err}");
    }
    let err = sort_pairs(&ctx, &mut enc, &k, &v, 65, 8).unwrap_err();
    assert!(matches!(err, Error::BadInput { .. }), "{err}");
    let err = sort_pairs(&ctx, &mut enc, &k, &k, 64, 8).unwrap_err();
    assert!(matches!(err, Error::BadInput { .. }), "{err}");
}
