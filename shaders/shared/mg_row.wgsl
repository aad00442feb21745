// (A x)_i of the kernel's matrix (bindings row_ptr, col_idx, values) and input x.
// CSR: row_ptr, col_idx, values as usual. With flag MG_STENCIL the matrix is in stencil form
// (glatt_gpu::stencil::StencilForm): row_ptr holds the pattern [D, o, q, K | row codes | D run
// widths at o | irregular row pointers at q | run offsets]; a regular row's code is the
// position of its D run offsets delta_d and (A x)_i = sum_d sum_t values[k] x[i + delta_d + t]
// (k counting the stencil's entries in order); an irregular row's code is MG_IRREGULAR | e and
// its entries lie at row_ptr[q + e] .. row_ptr[q + e + 1] of col_idx and values.
// CPU twin: StencilForm::spmv (and CsrMatrix's product for CSR).
fn a_row(i: u32) -> real {
    var s: real = 0.0;
    var start: u32;
    var end: u32;
    if (params.flags & MG_STENCIL) == 0u {
        start = row_ptr[i];
        end = row_ptr[i + 1u];
    } else {
        let code = row_ptr[4u + i];
        if (code & MG_IRREGULAR) == 0u {
            let d_n = row_ptr[0];
            let o = row_ptr[1];
            var k = 0u;
            for (var d = 0u; d < d_n; d = d + 1u) {
                let base = u32(i32(i) + bitcast<i32>(row_ptr[code + d]));
                let w = row_ptr[o + d];
                for (var t = 0u; t < w; t = t + 1u) {
                    s = s + values[k] * x[base + t];
                    k = k + 1u;
                }
            }
            return s;
        }
        let q = row_ptr[2] + (code & ~MG_IRREGULAR);
        start = row_ptr[q];
        end = row_ptr[q + 1u];
    }
    for (var k = start; k < end; k = k + 1u) {
        s = s + values[k] * x[col_idx[k]];
    }
    return s;
}
