// mg_block2.wgsl specialised to one level's stencil: the same smoothing step (out = c0 x +
// c1 xprev + c2 D (b - A x)) on the same tiles of two grid rows of runs, with the loop over the
// padded rows, the stencil's masks and its zero coefficients resolved when the pipeline is
// made. glatt_gpu::block::BlockForm::specialised_rows writes the statements that replace the
// `// #stencil` line below: per padded row `t` (0 .. 2 radius + 1) one load of the row as the two
// stencil rows it serves need (x_row with a constant mask), and per listed row (`u0`, `u1`) and
// block one term `coef[11 d + e + 5] x` for each non-zero coefficient of stencil row `d`, in the
// order of the CSR columns (d, then e, ascending), so that the sums equal mg_block2.wgsl's and
// the CPU twin's (glatt_gpu::block::BlockForm::spmv, which skips the zeros too). No branch on a
// mask is left, and a 13-point stencil adds 13 terms per row instead of the 45 (five rows of
// nine) the generic kernel adds. For software adapters (lavapipe); the text itself, with no
// statements, is the kernel for a stencil without values and is validated as such.
// #import mg_params
// #import mg_block

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= st.count {
        return;
    }
    let x_zero = (params.flags & MG_X_ZERO) != 0u;
    let e0 = runs[2u * gid.x];
    let e1 = runs[2u * gid.x + 1u];
    let k0 = e0 & 0x0fffffffu;
    let k1 = e1 & 0x0fffffffu;
    let r0 = e0 >> 28u;
    let r1 = e1 >> 28u;
    // Per row (0: the first, 1: the one below) its blocks' x and A x.
    var xc0: Quad;
    var s0: Quad;
    var xc1: Quad;
    var s1: Quad;
    if params.c2 != 0.0 && !x_zero {
        let u0 = r0 != 0u;
        let u1 = r1 != 0u;
        // #stencil
    } else if params.c0 != 0.0 && !x_zero {
        xc0 = x_run(k0, r0);
        xc1 = x_run(k1, r1);
    }
    finish_run(k0, r0, xc0, s0, x_zero);
    finish_run(k1, r1, xc1, s1, x_zero);
}
