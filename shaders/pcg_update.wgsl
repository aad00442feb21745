// PCG update, per right-hand side j (vec4 loads):  x += alpha_j p,  r -= alpha_j q,
// then with the Jacobi preconditioner z = D^-1 r the per-workgroup partial sums of r . z and r . r
// (finished by pcg_beta.wgsl). With alpha = 0 this only computes the partial sums (start-up).
// #import params
// #import reduce

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> x: array<real4>;
@group(0) @binding(2) var<storage, read_write> r: array<real4>;
@group(0) @binding(3) var<storage, read> p: array<real4>;
@group(0) @binding(4) var<storage, read> q: array<real4>;
@group(0) @binding(5) var<storage, read> inv_diag: array<real4>;
@group(0) @binding(6) var<storage, read_write> partials: array<real>;
@group(0) @binding(7) var<storage, read> scalars: array<real>;
@group(0) @binding(8) var<storage, read> status: array<u32>;

var<workgroup> wg_active: u32;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let rhs = wid.z;
    if lid == 0u {
        wg_active = status[rhs * T_STRIDE + T_ACTIVE];
    }
    if workgroupUniformLoad(&wg_active) == 0u {
        return;
    }
    let group = wid.x + wid.y * nwg.x;
    let i = group * WG + lid;
    let n4 = params.n_pad / 4u;
    var part = real2(0.0, 0.0);
    if i < n4 {
        let k = rhs * n4 + i;
        let alpha = scalars[rhs * S_STRIDE + S_ALPHA];
        x[k] = x[k] + alpha * p[k];
        let rk = r[k] - alpha * q[k];
        r[k] = rk;
        let zk = inv_diag[i] * rk;
        part = real2(dot(rk, zk), dot(rk, rk));
    }
    let total = wg_sum2(lid, part);
    if lid == 0u && group < params.vec_groups {
        let o = rhs * params.partial_stride + group;
        partials[o] = total.x;
        partials[o + params.vec_groups] = total.y;
    }
}
