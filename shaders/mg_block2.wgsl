// One smoothing step (mg_smooth.wgsl's out = c0 x + c1 xprev + c2 D (b - A x)) on the regular
// blocks of a grid level in block form, as mg_block.wgsl, with tiles of two grid rows per
// invocation (glatt_gpu::block::BlockForm::tiled): the list entries 2i and 2i + 1 are the runs
// `k | mask << 28` of invocation i in two padded rows, the second `width4` vec4s below the first
// (its mask possibly 0), the runs aligned to four blocks. Each padded row the two rows' stencils
// reach is loaded once for both: 2 radius + 2 rows of loads for eight blocks, where mg_block.wgsl
// takes 2 (2 radius + 1). For software adapters (lavapipe), whose kernels cost their loads; GPUs
// run mg_block.wgsl (twice the invocations). Every row sums in the order of its CSR columns, as
// mg_block.wgsl does (CPU twin: glatt_gpu::block::BlockForm::spmv).
// #import mg_params
// #import mg_block

// x[i], clamped into the buffer: the loads for blocks of a tile that are not listed (whose
// results are discarded) may reach past the layout's ends.
fn ld(i: u32) -> vec4<real> {
    return x[min(i, arrayLength(&x) - 1u)];
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= st.count {
        return;
    }
    let rows = st.rows;
    let x_zero = (params.flags & MG_X_ZERO) != 0u;
    let e0 = runs[2u * gid.x];
    let k0 = e0 & 0x0fffffffu;
    let r0 = e0 >> 28u;
    // Block j of row h: x{h}{j} its x, s{h}{j} its A x.
    var x00 = vec4<real>(0.0);
    var s00 = vec4<real>(0.0);
    var x01 = vec4<real>(0.0);
    var s01 = vec4<real>(0.0);
    var x02 = vec4<real>(0.0);
    var s02 = vec4<real>(0.0);
    var x03 = vec4<real>(0.0);
    var s03 = vec4<real>(0.0);
    let e1 = runs[2u * gid.x + 1u];
    let k1 = e1 & 0x0fffffffu;
    let r1 = e1 >> 28u;
    var x10 = vec4<real>(0.0);
    var s10 = vec4<real>(0.0);
    var x11 = vec4<real>(0.0);
    var s11 = vec4<real>(0.0);
    var x12 = vec4<real>(0.0);
    var s12 = vec4<real>(0.0);
    var x13 = vec4<real>(0.0);
    var s13 = vec4<real>(0.0);
    if params.c2 != 0.0 && !x_zero {
        let top = k0 - st.radius * st.width4;
        for (var t = 0u; t < rows + 1u; t = t + 1u) {
            // Padded row t is stencil row t of the first row, t - 1 of the second: their masks
            // (0 where the row has no listed block or lies beyond the stencil).
            var m0 = 0u;
            if r0 != 0u && t < rows {
                m0 = st.masks[t / 4u][t % 4u];
            }
            var m1 = 0u;
            if r1 != 0u && t >= 1u {
                m1 = st.masks[(t - 1u) / 4u][(t - 1u) % 4u];
            }
            let need = m0 | m1;
            if (need & 16u) == 0u {
                continue;
            }
            let m = top + t * st.width4;
            let q0 = ld(m);
            let q1 = ld(m + 1u);
            let q2 = ld(m + 2u);
            let q3 = ld(m + 3u);
            var a = vec4<real>(0.0);
            var p = vec4<real>(0.0);
            var n = vec4<real>(0.0);
            var z = vec4<real>(0.0);
            if (need & 1u) != 0u {
                p = ld(m - 1u);
                if (need & 4u) != 0u {
                    a = ld(m - 2u);
                }
            }
            if (need & 2u) != 0u {
                n = ld(m + 4u);
                if (need & 8u) != 0u {
                    z = ld(m + 5u);
                }
            }
            if (m0 & 16u) != 0u {
                let c = 11u * t;
                if t == st.radius {
                    x00 = q0;
                    x01 = q1;
                    x02 = q2;
                    x03 = q3;
                }
                s00 = add_row(s00, c, m0, a, p, q0, q1, q2);
                s01 = add_row(s01, c, m0, p, q0, q1, q2, q3);
                s02 = add_row(s02, c, m0, q0, q1, q2, q3, n);
                s03 = add_row(s03, c, m0, q1, q2, q3, n, z);
            }
            if (m1 & 16u) != 0u {
                let c = 11u * (t - 1u);
                if t - 1u == st.radius {
                    x10 = q0;
                    x11 = q1;
                    x12 = q2;
                    x13 = q3;
                }
                s10 = add_row(s10, c, m1, a, p, q0, q1, q2);
                s11 = add_row(s11, c, m1, p, q0, q1, q2, q3);
                s12 = add_row(s12, c, m1, q0, q1, q2, q3, n);
                s13 = add_row(s13, c, m1, q1, q2, q3, n, z);
            }
        }
    } else if params.c0 != 0.0 && !x_zero {
        if (r0 & 1u) != 0u {
            x00 = x[k0 + 0u];
        }
        if (r0 & 2u) != 0u {
            x01 = x[k0 + 1u];
        }
        if (r0 & 4u) != 0u {
            x02 = x[k0 + 2u];
        }
        if (r0 & 8u) != 0u {
            x03 = x[k0 + 3u];
        }
        if (r1 & 1u) != 0u {
            x10 = x[k1 + 0u];
        }
        if (r1 & 2u) != 0u {
            x11 = x[k1 + 1u];
        }
        if (r1 & 4u) != 0u {
            x12 = x[k1 + 2u];
        }
        if (r1 & 8u) != 0u {
            x13 = x[k1 + 3u];
        }
    }
    if (r0 & 1u) != 0u {
        finish(k0 + 0u, x00, s00, x_zero);
    }
    if (r0 & 2u) != 0u {
        finish(k0 + 1u, x01, s01, x_zero);
    }
    if (r0 & 4u) != 0u {
        finish(k0 + 2u, x02, s02, x_zero);
    }
    if (r0 & 8u) != 0u {
        finish(k0 + 3u, x03, s03, x_zero);
    }
    if (r1 & 1u) != 0u {
        finish(k1 + 0u, x10, s10, x_zero);
    }
    if (r1 & 2u) != 0u {
        finish(k1 + 1u, x11, s11, x_zero);
    }
    if (r1 & 4u) != 0u {
        finish(k1 + 2u, x12, s12, x_zero);
    }
    if (r1 & 8u) != 0u {
        finish(k1 + 3u, x13, s13, x_zero);
    }
}
