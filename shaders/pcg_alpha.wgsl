// PCG step length, one workgroup per right-hand side j: finishes the partial sums of the operator
// kernel into pq = p . A p and sets alpha_j = rz / pq, counting the iteration. pq <= 0 or non-finite
// (A not positive definite along p) stops j with a breakdown flag and alpha = 0.
// #import params
// #import reduce

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(6) var<storage, read> partials: array<real>;
@group(0) @binding(7) var<storage, read_write> scalars: array<real>;
@group(0) @binding(8) var<storage, read_write> status: array<u32>;

var<workgroup> wg_active: u32;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let rhs = wid.z;
    if lid == 0u {
        wg_active = status[rhs * T_STRIDE + T_ACTIVE];
    }
    if workgroupUniformLoad(&wg_active) == 0u {
        return;
    }
    let o = rhs * params.partial_stride;
    var acc: real = 0.0;
    for (var g = lid; g < params.op_groups; g = g + WG) {
        acc = acc + partials[o + g];
    }
    let pq = wg_sum(lid, acc);
    if lid == 0u {
        let s = rhs * S_STRIDE;
        let t = rhs * T_STRIDE;
        scalars[s + S_PQ] = pq;
        if pq > 0.0 && pq < 3.0e38 {
            scalars[s + S_ALPHA] = scalars[s + S_RZ] / pq;
            status[t + T_ITERS] = status[t + T_ITERS] + 1u;
        } else {
            scalars[s + S_ALPHA] = 0.0;
            status[t + T_ACTIVE] = 0u;
            status[t + T_BREAKDOWN] = 1u;
        }
    }
}
