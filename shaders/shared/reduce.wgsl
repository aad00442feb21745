// Deterministic workgroup tree reductions (fixed order, no atomics): same result every run.
var<workgroup> red1: array<real, 256>;
var<workgroup> red2: array<real2, 256>;

// Sum of `v` over the 256 invocations of the workgroup; the result is returned to all of them.
// Must be called from uniform control flow.
fn wg_sum(lid: u32, v: real) -> real {
    red1[lid] = v;
    workgroupBarrier();
    for (var s = 128u; s > 0u; s = s >> 1u) {
        if lid < s {
            red1[lid] = red1[lid] + red1[lid + s];
        }
        workgroupBarrier();
    }
    let total = red1[0];
    workgroupBarrier();
    return total;
}

// Two sums at once (for r . z and r . r).
fn wg_sum2(lid: u32, v: real2) -> real2 {
    red2[lid] = v;
    workgroupBarrier();
    for (var s = 128u; s > 0u; s = s >> 1u) {
        if lid < s {
            red2[lid] = red2[lid] + red2[lid + s];
        }
        workgroupBarrier();
    }
    let total = red2[0];
    workgroupBarrier();
    return total;
}
