// Fixed-node masking for the grid operators of interpolation systems, per right-hand side j
// (vec4 loads, one work-list item per invocation, see pcg_update.wgsl): pm = free * p on the padded raster, `free` = 1 at free nodes in the domain and 0 at
// fixed nodes and outside. grid_hessian.wgsl / grid_laplacian.wgsl then read the stencil values
// from pm, so fixed nodes enter as 0 without per-neighbour flags.
// #import params

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(3) var<storage, read> p: array<real4>;
@group(0) @binding(8) var<storage, read> status: array<u32>;
@group(0) @binding(10) var<storage, read> free: array<real4>;
@group(0) @binding(13) var<storage, read_write> pm: array<real4>;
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
    let first = work[2u * inv];
    let last = first + work[2u * inv + 1u];
    for (var i = first; i < last; i = i + 1u) {
        let k = rhs * n4 + i;
        pm[k] = free[i] * p[k];
    }
}
