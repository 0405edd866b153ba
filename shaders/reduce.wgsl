// Fixed-order workgroup reductions, composed ahead of the families that sum per-pixel or
// per-Gaussian terms (loss_image, geometry, multiview, roughness, smoothness). All REDUCE_WG
// invocations of a workgroup must call in uniform control flow. The tree's order is fixed, so a
// sum is the same bits run to run (no float atomics); the trailing barrier lets a kernel reduce
// again. Sums of fewer lanes pass zeros in the rest, which leaves the used lanes' bits unchanged.

const REDUCE_WG: u32 = 256u;

var<workgroup> reduce_lds: array<vec4<f32>, REDUCE_WG>;

// The sum over the workgroup (x, y: min and max instead when `minmax`), valid in every invocation.
fn workgroup_reduce(lid: u32, value: vec4<f32>, minmax: bool) -> vec4<f32> {
    reduce_lds[lid] = value;
    workgroupBarrier();
    for (var s = REDUCE_WG / 2u; s > 0u; s = s >> 1u) {
        if lid < s {
            let a = reduce_lds[lid];
            let b = reduce_lds[lid + s];
            reduce_lds[lid] = select(a + b, vec4<f32>(min(a.x, b.x), max(a.y, b.y), 0.0, 0.0), minmax);
        }
        workgroupBarrier();
    }
    let total = reduce_lds[0];
    workgroupBarrier();
    return total;
}

fn workgroup_sum(lid: u32, value: vec4<f32>) -> vec4<f32> {
    return workgroup_reduce(lid, value, false);
}

fn workgroup_sum2(lid: u32, value: vec2<f32>) -> vec2<f32> {
    return workgroup_reduce(lid, vec4<f32>(value, 0.0, 0.0), false).xy;
}

// (min of x, max of y) over the workgroup.
fn workgroup_minmax(lid: u32, value: vec2<f32>) -> vec2<f32> {
    return workgroup_reduce(lid, vec4<f32>(value, 0.0, 0.0), true).xy;
}
