// Deterministic workgroup reductions (fixed order, no atomics): same result every run.
// One barrier, then invocation 0 adds the 256 values in index order. On lavapipe (and other CPU
// adapters) barriers dominate, so this beats an 8-level tree; the order is fixed either way.
var<workgroup> red1: array<real, 256>;
var<workgroup> red2: array<real2, 256>;
var<workgroup> red_out1: real;
var<workgroup> red_out2: real2;

// Sum of `v` over the 256 invocations of the workgroup; the result is returned to all of them.
// Must be called from uniform control flow.
fn wg_sum(lid: u32, v: real) -> real {
    red1[lid] = v;
    workgroupBarrier();
    if lid == 0u {
        var s: real = 0.0;
        for (var i = 0u; i < 256u; i = i + 1u) {
            s = s + red1[i];
        }
        red_out1 = s;
    }
    return workgroupUniformLoad(&red_out1);
}

// Two sums at once (for r . z and r . r).
fn wg_sum2(lid: u32, v: real2) -> real2 {
    red2[lid] = v;
    workgroupBarrier();
    if lid == 0u {
        var s = real2(0.0, 0.0);
        for (var i = 0u; i < 256u; i = i + 1u) {
            s = s + red2[i];
        }
        red_out2 = s;
    }
    return workgroupUniformLoad(&red_out2);
}
