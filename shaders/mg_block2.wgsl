// One smoothing step (mg_smooth.wgsl's out = c0 x + c1 xprev + c2 D (b - A x)) on the regular
// blocks of a grid level in block form, as mg_block.wgsl, with tiles of two grid rows per
// invocation (glatt_gpu::block::BlockForm::tiled): the list entries 2i and 2i + 1 are the runs
// `k | mask << 28` of invocation i in two padded rows, the second `width4` vec4s below the first
// (its mask possibly 0), the runs aligned to four blocks. Each padded row the two rows' stencils
// reach is loaded once for both: 2 radius + 2 rows of loads for eight blocks, where mg_block.wgsl
// takes 2 (2 radius + 1). For software adapters (lavapipe), whose kernels cost their loads; GPUs
// run mg_block.wgsl (twice the invocations). Every row sums in the order of its CSR columns, as
// mg_block.wgsl does (CPU twin: glatt_gpu::block::BlockForm::spmv).
//
// Specialised to one level's stencil (glatt_gpu::shaders::compose_specialised), the lines from
// `// #stencil` to `// #end stencil` give way to the statements of
// glatt_gpu::block::BlockForm::specialised_rows: per padded row `t` (0 .. 2 radius + 1) one load
// of the row as the two stencil rows it serves need (x_row with a constant mask), and per listed
// row and block one term `coef[11 d + e + 5] x` for each non-zero coefficient of stencil row
// `d`, in the order of the CSR columns (d, then e, ascending), so that the sums equal the loop's
// and the CPU twin's (which skips the zeros too). No branch on a mask is left, and a 13-point
// stencil adds 13 terms per row instead of the loop's 45 (five rows of nine).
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
        // #stencil
        let top = k0 - st.radius * st.width4;
        for (var t = 0u; t < st.rows + 1u; t = t + 1u) {
            // Padded row t is stencil row t of the first row, t - 1 of the second: their masks
            // (0 where the row has no listed block or lies beyond the stencil).
            var m0 = 0u;
            if r0 != 0u && t < st.rows {
                m0 = st.masks[t / 4u][t % 4u];
            }
            var m1 = 0u;
            if r1 != 0u && t >= 1u {
                m1 = st.masks[(t - 1u) / 4u][(t - 1u) % 4u];
            }
            if ((m0 | m1) & 16u) == 0u {
                continue;
            }
            let row = x_row(top + t * st.width4, m0 | m1);
            if (m0 & 16u) != 0u {
                if t == st.radius {
                    xc0 = row.q;
                }
                s0 = add_rows(s0, 11u * t, m0, row);
            }
            if (m1 & 16u) != 0u {
                if t - 1u == st.radius {
                    xc1 = row.q;
                }
                s1 = add_rows(s1, 11u * (t - 1u), m1, row);
            }
        }
        // #end stencil
    } else if params.c0 != 0.0 && !x_zero {
        xc0 = x_run(k0, r0);
        xc1 = x_run(k1, r1);
    }
    finish_run(k0, r0, xc0, s0, x_zero);
    finish_run(k1, r1, xc1, s1, x_zero);
}
