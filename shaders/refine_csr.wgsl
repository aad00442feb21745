// Outer residual of the f32 + refinement path on a CSR system, in extended precision `dd` (f64,
// or emulated double-single where the adapter has no SHADER_F64): r = b - A x with the matrix
// values, x and b in `dd`, one row per invocation. Writes r (`dd`) to `rd` and per workgroup the
// f32 sum of (sb r)^2 to `part` (sb = 1 / ||b|| per right-hand side).
// CPU twin: `b - A x` in f64 (`CsrMatrix::mul_vec`).
alias real = f32;
alias real2 = vec2<f32>;
// #import dd
// #import refine
// #import reduce

@group(0) @binding(0) var<uniform> rp: Refine;
@group(0) @binding(1) var<storage, read> xd: array<dd>;
@group(0) @binding(2) var<storage, read> bd: array<dd>;
@group(0) @binding(3) var<storage, read_write> rd: array<dd>;
@group(0) @binding(4) var<storage, read_write> part: array<f32>;
@group(0) @binding(5) var<storage, read> rc: array<RhsCoef>;
@group(0) @binding(6) var<storage, read> row_ptr: array<u32>;
@group(0) @binding(7) var<storage, read> col_idx: array<u32>;
@group(0) @binding(8) var<storage, read> values: array<dd>;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let g = wid.x + wid.y * nwg.x;
    if g >= rp.groups {
        return;
    }
    dd_init(bitcast<f32>(rp.one_bits));
    let z = wid.z;
    let k = g * 256u + lid;
    let base = z * rp.n_pad;
    var v = 0.0;
    if k < rp.n {
        var acc = dd_zero();
        for (var e = row_ptr[k]; e < row_ptr[k + 1u]; e = e + 1u) {
            acc = dd_add(acc, dd_mul(values[e], xd[base + col_idx[e]]));
        }
        let res = dd_sub(bd[base + k], acc);
        rd[base + k] = res;
        v = dd_to_f32(dd_mul_f(res, rc[z].sb));
    }
    let total = wg_sum(lid, v * v);
    if lid == 0u {
        part[z * rp.groups + g] = total;
    }
}
