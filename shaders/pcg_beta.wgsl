// PCG convergence test and beta, one workgroup per right-hand side j: finishes the partial sums of
// pcg_update.wgsl into rz' = r . z and rr = r . r; stops j (active = 0) once rr <= target_j;
// otherwise beta_j = rz' / rz (0 on the first iteration, marked by rz = 0) and rz = rz'.
// Non-finite or non-positive rz' with rr > 0 marks a breakdown.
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
    var acc = real2(0.0, 0.0);
    for (var g = lid; g < params.vec_groups; g = g + WG) {
        acc = acc + real2(partials[o + g], partials[o + params.vec_groups + g]);
    }
    let total = wg_sum2(lid, acc);
    if lid == 0u {
        let s = rhs * S_STRIDE;
        let t = rhs * T_STRIDE;
        let rz_new = total.x;
        let rr = total.y;
        scalars[s + S_RR] = rr;
        if rr <= scalars[s + S_TARGET] {
            status[t + T_ACTIVE] = 0u;
        } else if !(rz_new > 0.0) || !(rr < 3.0e38) {
            // NaN, infinity (f32 range kept so both precisions test alike) or an indefinite preconditioner.
            status[t + T_ACTIVE] = 0u;
            status[t + T_BREAKDOWN] = 1u;
        } else {
            let rz = scalars[s + S_RZ];
            var beta: real = 0.0;
            if rz > 0.0 {
                beta = rz_new / rz;
            }
            scalars[s + S_BETA] = beta;
            scalars[s + S_RZ] = rz_new;
        }
    }
}
