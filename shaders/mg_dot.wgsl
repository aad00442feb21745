// Per-workgroup partial sums of u . v (fixed order, finished on the host) for the multigrid PCG.
// #import mg_params
// #import reduce

@group(0) @binding(0) var<uniform> params: MgParams;
@group(0) @binding(1) var<storage, read> u: array<real>;
@group(0) @binding(2) var<storage, read> v: array<real>;
@group(0) @binding(3) var<storage, read_write> partials: array<real>;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let i = wid.x * MG_WG + lid;
    var part: real = 0.0;
    if i < params.n {
        part = u[i] * v[i];
    }
    let total = wg_sum(lid, part);
    if lid == 0u {
        partials[wid.x] = total;
    }
}
