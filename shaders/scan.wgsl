// scan.wgsl — exclusive prefix sums over u32 (composed after common.wgsl by gpu/shaders.rs).
//
// The scanned sequence is scan_in[0..n] followed by one zero, so the n + 1 outputs are
// scan_out[i] = Σ_{j<i} scan_in[j] for i in 0..=n (scan_out[n] = total). Sums wrap modulo 2^32.
//
// One workgroup scans a block of SCAN_BLOCK = 1024 elements (256 invocations × 4 consecutive
// elements; a 256-wide Hillis–Steele scan in workgroup memory combines the invocations).
// More than one block: `scan_reduce` writes one sum per block, the sums are scanned by the same
// kernels (recursively, on the host), and `scan_add_blocks` scans each block again starting at its
// scanned block sum. One block: `scan_blocks` alone. Core WGSL only; 1 KiB workgroup memory.

const SCAN_WG: u32 = 256u;
const SCAN_BLOCK: u32 = 1024u;

struct ScanParams {
    // Input elements; there are n + 1 outputs.
    n: u32,
    // ceil((n + 1) / SCAN_BLOCK): workgroups that do work (the rest of a folded 2D grid return).
    num_blocks: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> scan_params: ScanParams;
@group(0) @binding(1) var<storage, read> scan_in: array<u32>;
@group(0) @binding(2) var<storage, read_write> scan_out: array<u32>;
@group(0) @binding(3) var<storage, read_write> scan_sums: array<u32>;
@group(0) @binding(4) var<storage, read> scan_offsets: array<u32>;

var<workgroup> scan_lds: array<u32, SCAN_WG>;

// Element i of the scanned sequence (zero past the input).
fn scan_load(i: u32) -> u32 {
    if i < scan_params.n {
        return scan_in[i];
    }
    return 0u;
}

// Exclusive scan of one value per invocation across the workgroup: (exclusive prefix, total).
// Must be called in uniform control flow by all 256 invocations.
fn scan_workgroup(lid: u32, value: u32) -> vec2<u32> {
    scan_lds[lid] = value;
    workgroupBarrier();
    var acc = value;
    for (var offset = 1u; offset < SCAN_WG; offset = offset << 1u) {
        var add = 0u;
        if lid >= offset {
            add = scan_lds[lid - offset];
        }
        workgroupBarrier();
        acc += add;
        scan_lds[lid] = acc;
        workgroupBarrier();
    }
    let total = scan_lds[SCAN_WG - 1u];
    workgroupBarrier(); // scan_lds may be reused by the caller
    return vec2<u32>(acc - value, total);
}

// One sum per block of the scanned sequence.
@compute @workgroup_size(256)
fn scan_reduce(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let block = linear_index(wid, nwg, 1u);
    if block >= scan_params.num_blocks {
        return;
    }
    // Strided loads (coalesced); the order of a sum does not matter for integers.
    let base = block * SCAN_BLOCK + lid;
    let sum = scan_load(base) + scan_load(base + SCAN_WG) + scan_load(base + 2u * SCAN_WG) + scan_load(base + 3u * SCAN_WG);
    let total = scan_workgroup(lid, sum).y;
    if lid == 0u {
        scan_sums[block] = total;
    }
}

// Exclusive scan of one block, starting at `start`.
fn scan_one_block(lid: u32, block: u32, start: u32) {
    let base = block * SCAN_BLOCK + lid * 4u;
    let a = scan_load(base);
    let b = scan_load(base + 1u);
    let c = scan_load(base + 2u);
    let d = scan_load(base + 3u);
    let prefix = scan_workgroup(lid, a + b + c + d).x;
    let outputs = scan_params.n + 1u;
    var acc = start + prefix;
    if base < outputs {
        scan_out[base] = acc;
    }
    acc += a;
    if base + 1u < outputs {
        scan_out[base + 1u] = acc;
    }
    acc += b;
    if base + 2u < outputs {
        scan_out[base + 2u] = acc;
    }
    acc += c;
    if base + 3u < outputs {
        scan_out[base + 3u] = acc;
    }
}

// The whole scan when it fits one block (num_blocks = 1).
@compute @workgroup_size(256)
fn scan_blocks(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let block = linear_index(wid, nwg, 1u);
    if block >= scan_params.num_blocks {
        return;
    }
    scan_one_block(lid, block, 0u);
}

// Every block, each starting at its entry of the scanned block sums.
@compute @workgroup_size(256)
fn scan_add_blocks(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let block = linear_index(wid, nwg, 1u);
    if block >= scan_params.num_blocks {
        return;
    }
    scan_one_block(lid, block, scan_offsets[block]);
}
