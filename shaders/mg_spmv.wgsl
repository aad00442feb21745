// y = c0 y + c1 A x for a matrix A in CSR or stencil form (mg_row.wgsl; one row per invocation,
// all rows or the listed ones: MG_ROW_LIST); y is not read when c0 = 0.
// Restriction (A = P^T), prolongation (A = P) and the coarsest solve (A = dense inverse, stored
// as CSR) of the multigrid V-cycle, and q = A p of its PCG. CPU twin: glatt_gpu::multigrid::VcyclePlan::apply.
// #import mg_params
// #import mg_row

@group(0) @binding(0) var<uniform> params: MgParams;
@group(0) @binding(1) var<storage, read> row_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> col_idx: array<u32>;
@group(0) @binding(3) var<storage, read> values: array<real>;
@group(0) @binding(4) var<storage, read> x: array<real>;
@group(0) @binding(5) var<storage, read_write> y: array<real>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= params.n {
        return;
    }
    let i = row_of(gid.x);
    var o = params.c1 * a_row(i);
    if params.c0 != 0.0 {
        o = o + params.c0 * y[i];
    }
    y[i] = o;
}
