// (A x)_i of the kernel's matrix (bindings row_ptr, col_idx, values) and input x.
// CSR: row_ptr, col_idx, values as usual. With flag MG_STENCIL the matrix is in stencil form
// (glatt_gpu::stencil::StencilForm): row_ptr holds the pattern [S, t, q, 0 | row codes | stencil
// table at t: per stencil [D, position of its D run widths, index of its first value] | irregular
// row pointers at q | widths | row blocks]. A regular row's code is the position of its block
// [stencil s, c_0, ..., c_(D-1)] and (A x)_i = sum_d sum_j values[k] x[c_d + j] (k counting the
// stencil's values in order); an irregular row's code is MG_IRREGULAR | e and its entries lie at
// row_ptr[q + e] .. row_ptr[q + e + 1] of col_idx and values.
// CPU twin: StencilForm::spmv (and CsrMatrix's product for CSR).
// The row of invocation t: t, or with flag MG_ROW_LIST the t-th listed row.
fn row_of(t: u32) -> u32 {
    if (params.flags & MG_ROW_LIST) != 0u {
        return row_ptr[params.list + t];
    }
    return t;
}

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
            let e = row_ptr[1] + 3u * row_ptr[code];
            let d_n = row_ptr[e];
            let w0 = row_ptr[e + 1u];
            var k = row_ptr[e + 2u];
            for (var d = 0u; d < d_n; d = d + 1u) {
                let base = row_ptr[code + 1u + d];
                let w = row_ptr[w0 + d];
                for (var j = 0u; j < w; j = j + 1u) {
                    s = s + values[k] * x[base + j];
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
