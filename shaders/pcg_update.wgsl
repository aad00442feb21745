// PCG update, per right-hand side j (vec4 loads):  x += alpha_j p,  r -= alpha_j q,
// then with the Jacobi preconditioner z = D^-1 r the partial sums of r . z and r . r (finished by
// pcg_beta.wgsl). With alpha = 0 this only computes the partial sums (start-up).
// Barrier-free: invocation i handles item i of the work list (`work[2i]` = first vec4,
// `work[2i + 1]` = count <= UPDATE_CHUNK; `glatt_gpu::raster::work_list`, which skips the raster
// positions outside the domain) and writes its own pair of partial sums, so no workgroup memory or
// barrier is needed (both are costly on CPU adapters); the fixed order keeps the sums
// deterministic. `params.vec_groups` is the number of items, i.e. of partial pairs.
// #import params

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> x: array<real4>;
@group(0) @binding(2) var<storage, read_write> r: array<real4>;
@group(0) @binding(3) var<storage, read> p: array<real4>;
@group(0) @binding(4) var<storage, read> q: array<real4>;
@group(0) @binding(5) var<storage, read> inv_diag: array<real4>;
@group(0) @binding(6) var<storage, read_write> partials: array<real>;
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
    let alpha = scalars[rhs * S_STRIDE + S_ALPHA];
    var part = real2(0.0, 0.0);
    let first = work[2u * inv];
    let last = first + work[2u * inv + 1u];
    for (var i = first; i < last; i = i + 1u) {
        let k = rhs * n4 + i;
        x[k] = x[k] + alpha * p[k];
        let rk = r[k] - alpha * q[k];
        r[k] = rk;
        let zk = inv_diag[i] * rk;
        part = part + real2(dot(rk, zk), dot(rk, rk));
    }
    let o = rhs * params.partial_stride + inv;
    partials[o] = part.x;
    partials[o + params.vec_groups] = part.y;
}
