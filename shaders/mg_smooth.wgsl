// One step of a polynomial (Chebyshev or damped-Jacobi) smoother, one row per invocation (all
// rows, or the listed ones: MG_ROW_LIST), A in CSR or stencil form (mg_row.wgsl):
// out = c0 x + c1 xprev + c2 D (b - A x), D = diag(inv_diag) with flag MG_DIAG, else I.
// Terms with a zero coefficient are not read; flag MG_X_ZERO takes x = 0 (A x is skipped).
// `out` must differ from `x`, `xprev` and `b`. CPU twin: glatt_gpu::multigrid::VcyclePlan::apply.
// #import mg_params
// #import mg_row

@group(0) @binding(0) var<uniform> params: MgParams;
@group(0) @binding(1) var<storage, read> row_ptr: array<u32>;
@group(0) @binding(2) var<storage, read> col_idx: array<u32>;
@group(0) @binding(3) var<storage, read> values: array<real>;
@group(0) @binding(4) var<storage, read> inv_diag: array<real>;
@group(0) @binding(5) var<storage, read> b: array<real>;
@group(0) @binding(6) var<storage, read> x: array<real>;
@group(0) @binding(7) var<storage, read> xprev: array<real>;
@group(0) @binding(8) var<storage, read_write> out: array<real>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= params.n {
        return;
    }
    let i = row_of(gid.x);
    let x_zero = (params.flags & MG_X_ZERO) != 0u;
    var o: real = 0.0;
    if params.c0 != 0.0 && !x_zero {
        o = params.c0 * x[i];
    }
    if params.c1 != 0.0 {
        o = o + params.c1 * xprev[i];
    }
    if params.c2 != 0.0 {
        var s: real = 0.0;
        if !x_zero {
            s = a_row(i);
        }
        var res = b[i] - s;
        if (params.flags & MG_DIAG) != 0u {
            res = res * inv_diag[i];
        }
        o = o + params.c2 * res;
    }
    out[i] = o;
}
