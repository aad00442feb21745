// q = A p for an assembled CSR matrix A (one invocation per row), for every right-hand side,
// and the per-workgroup partial sums of p . q (finished by pcg_alpha.wgsl).
// Bindings: see shared/params.wgsl and glatt_gpu::system.
// #import params
// #import reduce

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(3) var<storage, read> p: array<real>;
@group(0) @binding(4) var<storage, read_write> q: array<real>;
@group(0) @binding(6) var<storage, read_write> partials: array<real>;
@group(0) @binding(8) var<storage, read> status: array<u32>;
@group(0) @binding(9) var<storage, read> row_ptr: array<u32>;
@group(0) @binding(10) var<storage, read> col_idx: array<u32>;
@group(0) @binding(11) var<storage, read> values: array<real>;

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
    let row = group * WG + lid;
    let base = rhs * params.n_pad;
    var part: real = 0.0;
    if row < params.n {
        var s: real = 0.0;
        let end = row_ptr[row + 1u];
        for (var k = row_ptr[row]; k < end; k = k + 1u) {
            s = s + values[k] * p[base + col_idx[k]];
        }
        q[base + row] = s;
        part = p[base + row] * s;
    }
    let total = wg_sum(lid, part);
    if lid == 0u && group < params.op_groups {
        partials[rhs * params.partial_stride + group] = total;
    }
}
