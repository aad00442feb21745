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
    var x0 = vec4<real>(0.0);
    var x1 = vec4<real>(0.0);
    var x2 = vec4<real>(0.0);
    var x3 = vec4<real>(0.0);
    var s0 = vec4<real>(0.0);
    var s1 = vec4<real>(0.0);
    var s2 = vec4<real>(0.0);
    var s3 = vec4<real>(0.0);
    if params.c2 != 0.0 && !x_zero {
        // A listed block lies at least `radius` grid rows and two vec4s from the layout's ends;
        // the loads for an unlisted block of the run are discarded.
        let top = k - st.radius * st.width4;
        for (var d = 0u; d < st.rows; d = d + 1u) {
            let mask = st.masks[d / 4u][d % 4u];
            if (mask & 16u) == 0u {
                continue;
            }
            let m = top + d * st.width4;
            let c = 11u * d;
            let q0 = x[m];
            let q1 = x[m + 1u];
            let q2 = x[m + 2u];
            let q3 = x[m + 3u];
            var a = vec4<real>(0.0);
            var p = vec4<real>(0.0);
            var n = vec4<real>(0.0);
            var z = vec4<real>(0.0);
            if (mask & 1u) != 0u {
                p = x[m - 1u];
                if (mask & 4u) != 0u {
                    a = x[m - 2u];
                }
            }
            if (mask & 2u) != 0u {
                n = x[m + 4u];
                if (mask & 8u) != 0u {
                    z = x[m + 5u];
                }
            }
            if d == st.radius {
                x0 = q0;
                x1 = q1;
                x2 = q2;
                x3 = q3;
            }
            s0 = add_row(s0, c, mask, a, p, q0, q1, q2);
            s1 = add_row(s1, c, mask, p, q0, q1, q2, q3);
            s2 = add_row(s2, c, mask, q0, q1, q2, q3, n);
            s3 = add_row(s3, c, mask, q1, q2, q3, n, z);
        }
    } else if params.c0 != 0.0 && !x_zero {
        x0 = x[k];
        if (run & 2u) != 0u {
            x1 = x[k + 1u];
        }
        if (run & 4u) != 0u {
            x2 = x[k + 2u];
        }
        if (run & 8u) != 0u {
            x3 = x[k + 3u];
        }
    }
    if (run & 1u) != 0u {
        finish(k, x0, s0, x_zero);
    }
    if (run & 2u) != 0u {
        finish(k + 1u, x1, s1, x_zero);
    }
    if (run & 4u) != 0u {
        finish(k + 2u, x2, s2, x_zero);
    }
    if (run & 8u) != 0u {
        finish(k + 3u, x3, s3, x_zero);
    }
}
