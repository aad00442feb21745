// One smoothing step (mg_smooth.wgsl's out = c0 x + c1 xprev + c2 D (b - A x)) on the regular
// blocks of a grid level in block form (glatt_gpu::block::BlockForm): four consecutive nodes of
// a grid row per invocation, whose rows of A are all the level's interior stencil. Vectors are
// in the level's padded layout (glatt_gpu::block::PaddedLevel: grid row r starts at r * 4 width4,
// so the node below a block is width4 vec4s further), and the stencil's coefficients and inverse
// diagonal are uniform, so that each stencil row costs at most three aligned vec4 loads of x
// (five for radius 5, the Galerkin levels below the first; rows without values left or right
// of the centre column load less).
// (A x)_(4k + l) = sum_d sum_(e = -5..5) coef[11 d + e + 5] x[4 (k + (d - radius) width4) + l + e],
// summed in the order of the rows' CSR columns (d, then e, ascending; the table's zeros add
// nothing). The other rows of the level run through mg_smooth.wgsl with MG_ROW_LIST.
// CPU twin: glatt_gpu::block::BlockForm::spmv.
// #import mg_params

struct MgBlock {
    // Regular blocks listed in `blocks`.
    count: u32,
    // Width of the padded grid rows in vec4s.
    width4: u32,
    // Stencil rows 2 radius + 1.
    rows: u32,
    // Stencil radius in grid rows and columns (at most 5).
    radius: u32,
    // Per stencil row d (masks[d / 4][d % 4]): bit 0 a value left of the centre column (load the
    // vec4 before), bit 1 right of it (the vec4 after), bit 2 five columns left (the second vec4
    // before), bit 3 five right, bit 4 any value (else the row is skipped).
    masks: array<vec4<u32>, 3>,
    // The inverse diagonal of the stencil's rows, in every component.
    dinv: vec4<real>,
    // coef[11 d + e + 5]: the coefficient of the node d - radius rows below and e columns right,
    // in every component.
    coef: array<vec4<real>, 121>,
}

@group(0) @binding(0) var<uniform> params: MgParams;
@group(0) @binding(1) var<uniform> st: MgBlock;
@group(0) @binding(2) var<storage, read> blocks: array<u32>;
@group(0) @binding(3) var<storage, read> b: array<vec4<real>>;
@group(0) @binding(4) var<storage, read> x: array<vec4<real>>;
@group(0) @binding(5) var<storage, read> xprev: array<vec4<real>>;
@group(0) @binding(6) var<storage, read_write> out: array<vec4<real>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= st.count {
        return;
    }
    let k = blocks[gid.x];
    let x_zero = (params.flags & MG_X_ZERO) != 0u;
    // x at the block (the centre row's middle vec4) and A x.
    var xc = vec4<real>(0.0);
    var s = vec4<real>(0.0);
    if params.c2 != 0.0 && !x_zero {
        // Regular blocks lie at least `radius` grid rows and two vec4s from the layout's ends.
        let top = k - st.radius * st.width4;
        for (var d = 0u; d < st.rows; d = d + 1u) {
            let mask = st.masks[d / 4u][d % 4u];
            if (mask & 16u) == 0u {
                continue;
            }
            let m = top + d * st.width4;
            let c = 11u * d;
            let q = x[m];
            if d == st.radius {
                xc = q;
            }
            // Columns -5 .. 5 in ascending order (the CSR order of the rows).
            if (mask & 1u) != 0u {
                let p = x[m - 1u];
                if (mask & 4u) != 0u {
                    let p2 = x[m - 2u];
                    s = s + st.coef[c] * vec4<real>(p2.w, p.x, p.y, p.z);
                }
                s = s + st.coef[c + 1u] * p;
                s = s + st.coef[c + 2u] * vec4<real>(p.y, p.z, p.w, q.x);
                s = s + st.coef[c + 3u] * vec4<real>(p.z, p.w, q.x, q.y);
                s = s + st.coef[c + 4u] * vec4<real>(p.w, q.x, q.y, q.z);
            }
            s = s + st.coef[c + 5u] * q;
            if (mask & 2u) != 0u {
                let n = x[m + 1u];
                s = s + st.coef[c + 6u] * vec4<real>(q.y, q.z, q.w, n.x);
                s = s + st.coef[c + 7u] * vec4<real>(q.z, q.w, n.x, n.y);
                s = s + st.coef[c + 8u] * vec4<real>(q.w, n.x, n.y, n.z);
                s = s + st.coef[c + 9u] * n;
                if (mask & 8u) != 0u {
                    let n2 = x[m + 2u];
                    s = s + st.coef[c + 10u] * vec4<real>(n.y, n.z, n.w, n2.x);
                }
            }
        }
    } else if params.c0 != 0.0 && !x_zero {
        xc = x[k];
    }
    var o = vec4<real>(0.0);
    if params.c0 != 0.0 && !x_zero {
        o = params.c0 * xc;
    }
    if params.c1 != 0.0 {
        o = o + params.c1 * xprev[k];
    }
    if params.c2 != 0.0 {
        var res = b[k] - s;
        if (params.flags & MG_DIAG) != 0u {
            res = res * st.dinv;
        }
        o = o + params.c2 * res;
    }
    out[k] = o;
}
