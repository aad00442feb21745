// One smoothing step (mg_smooth.wgsl's out = c0 x + c1 xprev + c2 D (b - A x)) on the regular
// blocks of a grid level in block form (glatt_gpu::block::BlockForm): blocks of four consecutive
// nodes of a grid row whose rows of A are all the level's interior stencil. One invocation
// works on a run of up to four consecutive blocks (the list entry `k | mask << 28`: blocks
// k .. k + 3, those with their bit in `mask`), so that each stencil row's vec4 loads of x serve
// four blocks. Vectors are in the level's padded layout (glatt_gpu::block::PaddedLevel: the node
// below a block lies width4 vec4s further), and the stencil's coefficients and inverse diagonal
// are uniform: a stencil row costs four to six aligned vec4 loads of x (eight for radius 5, the
// Galerkin levels below the first; rows without values left or right of the centre column load
// less), for sixteen rows.
// (A x)_(4k + l) = sum_d sum_(e = -5..5) coef[11 d + e + 5] x[4 (k + (d - radius) width4) + l + e],
// summed in the order of the rows' CSR columns (d, then e, ascending; the table's zeros add
// nothing). The other rows of the level run through mg_smooth.wgsl with MG_ROW_LIST.
// CPU twin: glatt_gpu::block::BlockForm::spmv.
// #import mg_params
// #import mg_block

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= st.count {
        return;
    }
    let entry = runs[gid.x];
    let k = entry & 0x0fffffffu;
    let run = entry >> 28u;
    let x_zero = (params.flags & MG_X_ZERO) != 0u;
    var xc: Quad;
    var s: Quad;
    if params.c2 != 0.0 && !x_zero {
        // A listed block lies at least `radius` grid rows and two vec4s from the layout's ends;
        // the loads for an unlisted block of the run are discarded.
        let top = k - st.radius * st.width4;
        for (var d = 0u; d < st.rows; d = d + 1u) {
            let mask = st.masks[d / 4u][d % 4u];
            if (mask & 16u) == 0u {
                continue;
            }
            let row = x_row(top + d * st.width4, mask);
            if d == st.radius {
                xc = row.q;
            }
            s = add_rows(s, 11u * d, mask, row);
        }
    } else if params.c0 != 0.0 && !x_zero {
        xc = x_run(k, run);
    }
    finish_run(k, run, xc, s, x_zero);
}
