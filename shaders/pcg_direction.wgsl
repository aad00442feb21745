// PCG search direction, per right-hand side j (vec4 loads):  p = D^-1 r + beta_j p
// (Jacobi preconditioner D = diag(A), stored as its inverse), on the vec4s of the work list
// (see pcg_update.wgsl), one item per invocation.
// #import params

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(2) var<storage, read> r: array<real4>;
@group(0) @binding(3) var<storage, read_write> p: array<real4>;
@group(0) @binding(5) var<storage, read> inv_diag: array<real4>;
@group(0) @binding(7) var<storage, read> scalars: array<real>;
@group(0) @binding(8) var<storage, read> status: array<u32>;
@group(0) @binding(15) var<storage, read> work: array<u32>;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let rhs = wid.z;
    if status[rhs * T_STRIDE + T_ACTIVE] == 0u {
        return;
    }
    let inv = (wid.x + wid.y * nwg.x) * WG + lid;
    if inv >= params.vec_groups {
        return;
    }
    let n4 = params.n_pad / 4u;
    let beta = scalars[rhs * S_STRIDE + S_BETA];
    let first = work[2u * inv];
    let last = first + work[2u * inv + 1u];
    for (var i = first; i < last; i = i + 1u) {
        let k = rhs * n4 + i;
        p[k] = inv_diag[i] * r[k] + beta * p[k];
    }
}
