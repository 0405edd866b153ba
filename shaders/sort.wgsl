// sort.wgsl — one pass of a stable LSD radix sort of u32 keys with u32 values, 4 bits per pass
// (composed after common.wgsl by gpu/shaders.rs).
//
// A pass over n pairs, in blocks of SORT_BLOCK = 1024 pairs (one workgroup of 256 invocations,
// 4 consecutive pairs each):
//   sort_count:   per block, how many keys have each digit → counts[digit * num_blocks + block]
//                 (digit-major, so an exclusive scan of `counts` gives every (digit, block) its
//                 first output slot: all smaller digits, then this digit in earlier blocks);
//   (host)        exclusive scan of counts → offsets (scan.wgsl);
//   sort_scatter: per block, a stable rank of every key among the keys of its digit — from a
//                 deterministic prefix sum of per-invocation digit counts, never from atomic
//                 order —, a local reorder in workgroup memory so that neighbouring invocations
//                 write neighbouring slots, then offsets[digit * num_blocks + block] + rank.
// The digit is (key >> shift) & mask; bits above the sorted ones never influence the order.
// Core WGSL only; workgroup memory: 64 B (count), about 10.3 KiB (scatter).

const SORT_WG: u32 = 256u;
const SORT_BLOCK: u32 = 1024u;
const SORT_RADIX: u32 = 16u;
// The per-invocation digit counts are packed two digits per u32 (16-bit halves: a count within a
// block is at most 1024), so 8 rows of 256 invocations; rows are padded to 257 words so that the
// column scans below do not hit the same memory bank.
const HIST_ROWS: u32 = 8u;
const HIST_STRIDE: u32 = 257u;
// Each row is scanned as 32 segments of 8 invocations.
const SEGMENTS: u32 = 32u;
const SEGMENT_LEN: u32 = 8u;

struct SortParams {
    // Pairs to sort.
    n: u32,
    // Lowest key bit of this pass's digit.
    shift: u32,
    // Digit mask after the shift: 0xf, or fewer bits in the last pass.
    mask: u32,
    // ceil(n / SORT_BLOCK).
    num_blocks: u32,
}

@group(0) @binding(0) var<storage, read> sort_params: SortParams;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> values_in: array<u32>;
@group(0) @binding(3) var<storage, read_write> counts: array<u32>;
@group(0) @binding(4) var<storage, read> offsets: array<u32>;
@group(0) @binding(5) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(6) var<storage, read_write> values_out: array<u32>;

var<workgroup> count_hist: array<atomic<u32>, SORT_RADIX>;
// Packed per-invocation histograms (rows × padded columns); later the block's keys [0, 1024)
// and values [1024, 2048) in locally sorted order.
var<workgroup> sort_lds: array<u32, 2056>; // HIST_ROWS * HIST_STRIDE
var<workgroup> segment_sum: array<u32, 256>; // HIST_ROWS * SEGMENTS
var<workgroup> segment_prefix: array<u32, 256>;
var<workgroup> row_total: array<u32, HIST_ROWS>;
var<workgroup> digit_start: array<u32, SORT_RADIX>;

fn sort_digit(key: u32) -> u32 {
    return (key >> sort_params.shift) & sort_params.mask;
}

// The 16-bit count of `digit` in a packed pair of counts.
fn unpack_count(packed: u32, digit: u32) -> u32 {
    return (packed >> ((digit & 1u) * 16u)) & 0xffffu;
}

@compute @workgroup_size(256)
fn sort_count(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let block = linear_index(wid, nwg, 1u);
    let num_blocks = sort_params.num_blocks;
    if block >= num_blocks {
        return;
    }
    if lid < SORT_RADIX {
        atomicStore(&count_hist[lid], 0u);
    }
    workgroupBarrier();
    let base = block * SORT_BLOCK;
    for (var k = 0u; k < SORT_BLOCK / SORT_WG; k++) {
        let i = base + lid + k * SORT_WG;
        if i < sort_params.n {
            atomicAdd(&count_hist[sort_digit(keys_in[i])], 1u); // an integer count: order-free
        }
    }
    workgroupBarrier();
    if lid < SORT_RADIX {
        counts[lid * num_blocks + block] = atomicLoad(&count_hist[lid]);
    }
}

@compute @workgroup_size(256)
fn sort_scatter(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let block = linear_index(wid, nwg, 1u);
    let num_blocks = sort_params.num_blocks;
    if block >= num_blocks {
        return;
    }
    let n = sort_params.n;
    let base = block * SORT_BLOCK;
    let first = base + lid * 4u;

    // 1. This invocation's 4 consecutive pairs and its packed digit counts (column `lid`).
    for (var row = 0u; row < HIST_ROWS; row++) {
        sort_lds[row * HIST_STRIDE + lid] = 0u;
    }
    var key: array<u32, 4>;
    var value: array<u32, 4>;
    var digit: array<u32, 4>;
    for (var j = 0u; j < 4u; j++) {
        let i = first + j;
        if i < n {
            key[j] = keys_in[i];
            value[j] = values_in[i];
            let d = sort_digit(key[j]);
            digit[j] = d;
            let at = (d >> 1u) * HIST_STRIDE + lid;
            sort_lds[at] = sort_lds[at] + (1u << ((d & 1u) * 16u));
        }
    }
    workgroupBarrier();

    // 2. Exclusive scan along each row, in segments of 8 columns (in place), with segment sums.
    //    Packed halves never carry: every partial sum of one digit is at most 1024.
    let row = lid % HIST_ROWS;
    let segment = lid / HIST_ROWS;
    {
        var acc = 0u;
        for (var c = 0u; c < SEGMENT_LEN; c++) {
            let at = row * HIST_STRIDE + segment * SEGMENT_LEN + c;
            let x = sort_lds[at];
            sort_lds[at] = acc;
            acc += x;
        }
        segment_sum[row * SEGMENTS + segment] = acc;
    }
    workgroupBarrier();

    // 3. Exclusive scan of the segment sums of each row; the row totals.
    {
        var acc = 0u;
        for (var s = 0u; s < segment; s++) {
            acc += segment_sum[row * SEGMENTS + s];
        }
        segment_prefix[row * SEGMENTS + segment] = acc;
        if segment == SEGMENTS - 1u {
            row_total[row] = acc + segment_sum[row * SEGMENTS + segment];
        }
    }
    workgroupBarrier();

    // 4. Rank of each pair among the block's pairs of its digit (stable: invocation order, then
    //    pair order within the invocation), and where each digit starts in the block.
    var rank: array<u32, 4>;
    for (var j = 0u; j < 4u; j++) {
        if first + j < n {
            let d = digit[j];
            let r = d >> 1u;
            let packed = sort_lds[r * HIST_STRIDE + lid] + segment_prefix[r * SEGMENTS + lid / SEGMENT_LEN];
            var rk = unpack_count(packed, d);
            for (var i = 0u; i < j; i++) {
                rk += select(0u, 1u, digit[i] == d);
            }
            rank[j] = rk;
        }
    }
    if lid < SORT_RADIX {
        var acc = 0u;
        for (var d = 0u; d < lid; d++) {
            acc += unpack_count(row_total[d >> 1u], d);
        }
        digit_start[lid] = acc;
    }
    workgroupBarrier();

    // 5. The block in locally sorted order (sort_lds is free again).
    for (var j = 0u; j < 4u; j++) {
        if first + j < n {
            let at = digit_start[digit[j]] + rank[j];
            sort_lds[at] = key[j];
            sort_lds[SORT_BLOCK + at] = value[j];
        }
    }
    workgroupBarrier();

    // 6. Strided write-out: neighbouring invocations write neighbouring slots of a digit's run.
    let count = min(n - base, SORT_BLOCK);
    for (var k = 0u; k < SORT_BLOCK / SORT_WG; k++) {
        let i = lid + k * SORT_WG;
        if i < count {
            let kv = sort_lds[i];
            let d = sort_digit(kv);
            let dst = offsets[d * num_blocks + block] + (i - digit_start[d]);
            keys_out[dst] = kv;
            values_out[dst] = sort_lds[SORT_BLOCK + i];
        }
    }
}
