// One smoothing step (mg_smooth.wgsl's out = c0 x + c1 xprev + c2 D (b - A x)) on the window
// blocks of a grid level in block form (glatt_gpu::block::BlockForm::windows): the blocks of
// four consecutive padded positions that are not regular but whose nodes' rows all lie within
// the 11 x 11 window around them (the boundary band). One invocation per block: per window row
// the block's x and up to two vec4s either side, each column's four rows' coefficients as one
// vec4 (coef[(11 d + e + 5) count + block], glatt_gpu::block::BlockForm::window_coefficients:
// neighbouring invocations load neighbouring vec4s), the inverse diagonal per position (dinv,
// the level's padded D^-1). As in mg_block.wgsl, each row is summed in the
// order of its CSR columns (the window's zeros add nothing), and positions without a node
// (`lanes`) are written as zero.
// CPU twin: glatt_gpu::block::BlockForm::spmv.
// #import mg_params

struct MgWindow {
    // Window blocks listed in `list`.
    count: u32,
    // Width of the padded grid rows in vec4s.
    width4: u32,
    // Window rows 2 radius + 1.
    rows: u32,
    // Window radius in grid rows (at most 5).
    radius: u32,
    // Length of the padded vectors in vec4s.
    len4: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
    // Per window row d (masks[d / 4][d % 4]), as MgBlock's: bit 0 a value left of the centre
    // column, bit 1 right of it, bit 2 five columns left, bit 3 five right, bit 4 any value.
    masks: array<vec4<u32>, 3>,
}

@group(0) @binding(0) var<uniform> params: MgParams;
@group(0) @binding(1) var<uniform> win: MgWindow;
@group(0) @binding(2) var<storage, read> list: array<u32>;
@group(0) @binding(3) var<storage, read> coef: array<vec4<real>>;
@group(0) @binding(4) var<storage, read> dinv: array<vec4<real>>;
@group(0) @binding(5) var<storage, read> b: array<vec4<real>>;
@group(0) @binding(6) var<storage, read> x: array<vec4<real>>;
@group(0) @binding(7) var<storage, read> xprev: array<vec4<real>>;
@group(0) @binding(8) var<storage, read_write> out: array<vec4<real>>;

// x's vec4 `i`, zero outside the layout (the first and last grid rows' windows reach past it,
// where every coefficient is zero).
fn load_x(i: i32) -> vec4<real> {
    if i < 0 || i >= i32(win.len4) {
        return vec4<real>(0.0);
    }
    return x[i];
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= win.count {
        return;
    }
    let entry = list[gid.x];
    let k = entry & 0x0fffffffu;
    let lanes = entry >> 28u;
    let x_zero = (params.flags & MG_X_ZERO) != 0u;
    var s = vec4<real>(0.0);
    if params.c2 != 0.0 && !x_zero {
        for (var d = 0u; d < win.rows; d = d + 1u) {
            let mask = win.masks[d / 4u][d % 4u];
            if (mask & 16u) == 0u {
                continue;
            }
            let m = i32(k) + (i32(d) - i32(win.radius)) * i32(win.width4);
            let c = 11u * d;
            let q = load_x(m);
            if (mask & 1u) != 0u {
                let p = load_x(m - 1);
                if (mask & 4u) != 0u {
                    let a = load_x(m - 2);
                    s = s + coef[c * win.count + gid.x] * vec4<real>(a.w, p.x, p.y, p.z);
                }
                s = s + coef[(c + 1u) * win.count + gid.x] * p;
                s = s + coef[(c + 2u) * win.count + gid.x] * vec4<real>(p.y, p.z, p.w, q.x);
                s = s + coef[(c + 3u) * win.count + gid.x] * vec4<real>(p.z, p.w, q.x, q.y);
                s = s + coef[(c + 4u) * win.count + gid.x] * vec4<real>(p.w, q.x, q.y, q.z);
            }
            s = s + coef[(c + 5u) * win.count + gid.x] * q;
            if (mask & 2u) != 0u {
                let n = load_x(m + 1);
                s = s + coef[(c + 6u) * win.count + gid.x] * vec4<real>(q.y, q.z, q.w, n.x);
                s = s + coef[(c + 7u) * win.count + gid.x] * vec4<real>(q.z, q.w, n.x, n.y);
                s = s + coef[(c + 8u) * win.count + gid.x] * vec4<real>(q.w, n.x, n.y, n.z);
                s = s + coef[(c + 9u) * win.count + gid.x] * n;
                if (mask & 8u) != 0u {
                    let z = load_x(m + 2);
                    s = s + coef[(c + 10u) * win.count + gid.x] * vec4<real>(n.y, n.z, n.w, z.x);
                }
            }
        }
    }
    var o = vec4<real>(0.0);
    if params.c0 != 0.0 && !x_zero {
        o = params.c0 * x[k];
    }
    if params.c1 != 0.0 {
        o = o + params.c1 * xprev[k];
    }
    if params.c2 != 0.0 {
        var res = b[k] - s;
        if (params.flags & MG_DIAG) != 0u {
            res = res * dinv[k];
        }
        o = o + params.c2 * res;
    }
    let keep = vec4<bool>((lanes & 1u) != 0u, (lanes & 2u) != 0u, (lanes & 4u) != 0u, (lanes & 8u) != 0u);
    out[k] = select(vec4<real>(0.0), o, keep);
}
