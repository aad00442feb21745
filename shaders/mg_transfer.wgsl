// The grid transfers of a level pair in block form (glatt_gpu::block::TransferForm) on their
// regular blocks: y = c0 y + c1 T x with T = P (prolongation: x on the coarse level, y on the
// fine one) or T = P^T (restriction), both in the padded layouts of their levels
// (glatt_gpu::block::PaddedLevel). Away from the grid's edges P is the tensor product of the
// 1D cubic weights: a fine node whose index (shifted by the level's `shift`, even) is even takes
// its coarse node with weight 1, an odd one the four coarse nodes around it with
// (-1, 9, 9, -1) / 16, per axis; with `linear` (glatt_gpu::block::TransferWeights::Linear, the
// screened Poisson hierarchies) the two around it with (1, 1) / 2. One invocation works on four consecutive fine nodes of a grid
// row (prolongation; one list of blocks in rows of even index, one of odd: `mode` 0 and 1, so
// that a dispatch's loop is uniform) or four coarse nodes (restriction, `mode` 2), with aligned
// vec4 loads (two per coarse row, four per fine row) and the exact products of the weights.
// Each row is summed in the order of its CSR columns, row-major, so products equal those of
// the CSR matrices. The other rows run through mg_spmv.wgsl with MG_ROW_LIST.
// CPU twin: glatt_gpu::block::TransferForm::spmv.
// #import mg_params

struct MgTransfer {
    // Blocks listed in `blocks`.
    count: u32,
    // 0: prolongation, fine rows of even shifted index; 1: of odd index; 2: restriction.
    mode: u32,
    // Padded row widths of the fine and the coarse level, in vec4s.
    fine_width4: u32,
    coarse_width4: u32,
    // The fine level's shift: fine node (r, c) sits at (r + shift, c + shift) in the grid its
    // prolongation was built on (coarse node (R, C) at 2R, 2C).
    shift: u32,
    // 1: the linear weights (1, 1) / 2 instead of the cubic ones.
    linear: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> params: MgParams;
@group(0) @binding(1) var<uniform> tr: MgTransfer;
@group(0) @binding(2) var<storage, read> blocks: array<u32>;
@group(0) @binding(3) var<storage, read> x: array<vec4<real>>;
@group(0) @binding(4) var<storage, read_write> y: array<vec4<real>>;

// The cubic weights (-1, 9, 9, -1) / 16.
fn cubic(i: u32) -> real {
    if i == 0u || i == 3u {
        return real(-0.0625);
    }
    return real(0.5625);
}

// Component `j` (0 .. 7) of the pair (a, b).
fn pick(a: vec4<real>, b: vec4<real>, j: u32) -> real {
    if j < 4u {
        return a[j];
    }
    return b[j - 4u];
}

// P x for the four fine nodes of block `k`, from coarse row `row` (padded coarse position of
// its column C0 - 1 at `q`) with row weight `wr`: lanes 0 and 2 take coarse columns C0 and
// C0 + 1, lanes 1 and 3 the cubic ones around them.
fn prolong_row(s: ptr<function, vec4<real>>, q: u32, wr: real) {
    let base = q & ~3u;
    let a = x[base / 4u];
    let b = x[base / 4u + 1u];
    let o = q - base;
    let u0 = pick(a, b, o);
    let u1 = pick(a, b, o + 1u);
    let u2 = pick(a, b, o + 2u);
    let u3 = pick(a, b, o + 3u);
    let u4 = pick(a, b, o + 4u);
    var t = *s;
    t.x = t.x + wr * u1;
    t.z = t.z + wr * u2;
    if tr.linear != 0u {
        let h = wr * real(0.5);
        t.y = t.y + h * u1 + h * u2;
        t.w = t.w + h * u2 + h * u3;
    } else {
        t.y = t.y + (wr * cubic(0u)) * u0 + (wr * cubic(1u)) * u1 + (wr * cubic(2u)) * u2 + (wr * cubic(3u)) * u3;
        t.w = t.w + (wr * cubic(0u)) * u1 + (wr * cubic(1u)) * u2 + (wr * cubic(2u)) * u3 + (wr * cubic(3u)) * u4;
    }
    *s = t;
}

// Component `j` (0 .. 15) of the four vec4s `v0 .. v3`.
fn pick4(v0: vec4<real>, v1: vec4<real>, v2: vec4<real>, v3: vec4<real>, j: u32) -> real {
    if j < 4u {
        return v0[j];
    } else if j < 8u {
        return v1[j - 4u];
    } else if j < 12u {
        return v2[j - 8u];
    }
    return v3[j - 12u];
}

// One fine row's terms (row weight `wr`) of the restriction to coarse lane `l`, added to `acc`:
// the taps at components `o + 2 l + (0, 2, 3, 4, 6)` of `v0 .. v3` with the column weights
// (-1, 9, 16, 9, -1) / 16 (linear: the middle three, (1, 2, 1) / 2), columns ascending, as
// the loop in `main` adds them. Called with constant `o` and `l`, so that the components fold.
fn restrict_lane(acc: real, v0: vec4<real>, v1: vec4<real>, v2: vec4<real>, v3: vec4<real>, o: u32, l: u32, wr: real, lin: bool) -> real {
    let outer = select(real(0.5625), real(0.5), lin);
    let j = o + 2u * l;
    var a = acc;
    if !lin {
        a = a + (wr * real(-0.0625)) * pick4(v0, v1, v2, v3, j);
    }
    a = a + (wr * outer) * pick4(v0, v1, v2, v3, j + 2u);
    a = a + (wr * real(1.0)) * pick4(v0, v1, v2, v3, j + 3u);
    a = a + (wr * outer) * pick4(v0, v1, v2, v3, j + 4u);
    if !lin {
        a = a + (wr * real(-0.0625)) * pick4(v0, v1, v2, v3, j + 6u);
    }
    return a;
}

// The restriction of coarse block `rr`'s row from the fine rows (d = -3, -1, 0, 1, 3 around
// it; linear: the middle three), the first fine column at component `o` of its aligned vec4
// (called with a constant `o` where the shift allows, so that the components fold).
fn restrict_block(rr: u32, first: u32, fw: u32, o: u32, lin: bool) -> vec4<real> {
    let offsets = array<u32, 5>(0u, 2u, 3u, 4u, 6u);
    let first_tap = select(0u, 1u, lin);
    let last_tap = select(5u, 4u, lin);
    let outer = select(real(0.5625), real(0.5), lin);
    var s = vec4<real>(0.0);
    for (var d = first_tap; d < last_tap; d = d + 1u) {
        let wr = select(select(outer, real(1.0), d == 2u), real(-0.0625), d == 0u || d == 4u);
        let fr = 2u * rr + offsets[d] - 3u - tr.shift;
        let base = (fr * fw + first) & ~3u;
        let v0 = x[base / 4u];
        let v1 = x[base / 4u + 1u];
        let v2 = x[base / 4u + 2u];
        let v3 = x[base / 4u + 3u];
        s = vec4<real>(
            restrict_lane(s.x, v0, v1, v2, v3, o, 0u, wr, lin),
            restrict_lane(s.y, v0, v1, v2, v3, o, 1u, wr, lin),
            restrict_lane(s.z, v0, v1, v2, v3, o, 2u, wr, lin),
            restrict_lane(s.w, v0, v1, v2, v3, o, 3u, wr, lin),
        );
    }
    return s;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= tr.count {
        return;
    }
    let k = blocks[gid.x];
    var s = vec4<real>(0.0);
    if tr.mode < 2u {
        // Fine block k: grid row r, columns c0 .. c0 + 3 (c0 + shift even).
        let fw = 4u * tr.fine_width4;
        let r = (4u * k) / fw;
        let c0 = (4u * k) % fw - 4u;
        let cw = 4u * tr.coarse_width4;
        let col = (c0 + tr.shift) / 2u;
        if tr.mode == 0u {
            let row = (r + tr.shift) / 2u;
            prolong_row(&s, row * cw + col + 3u, real(1.0));
        } else if tr.linear != 0u {
            let row = (r + tr.shift - 1u) / 2u;
            for (var i = 0u; i < 2u; i = i + 1u) {
                prolong_row(&s, (row + i) * cw + col + 3u, real(0.5));
            }
        } else {
            let row = (r + tr.shift - 1u) / 2u;
            for (var i = 0u; i < 4u; i = i + 1u) {
                prolong_row(&s, (row + i - 1u) * cw + col + 3u, cubic(i));
            }
        }
    } else {
        // Coarse block k: grid row R, columns C0 .. C0 + 3; the fine rows 2R - shift + d for
        // d = -3, -1, 0, 1, 3 and, per coarse column C, the fine columns 2C - shift + e alike
        // (linear: d, e = -1, 0, 1, the middle three, with weights 1/2, 1, 1/2).
        let cw = 4u * tr.coarse_width4;
        let fw = 4u * tr.fine_width4;
        let rr = (4u * k) / cw;
        let cc0 = (4u * k) % cw - 4u;
        // Fine padded column of 2 C0 - shift - 3 (the first column any lane takes).
        let first = 2u * cc0 + 1u - tr.shift;
        let lin = tr.linear != 0u;
        // Its component in the aligned vec4: the same for every block of the dispatch (C0 is a
        // multiple of four), 1 or 3 for the even shifts, which get restrict_block with constant
        // components (any other gathers them one lane at a time).
        let o = first & 3u;
        if o == 1u {
            s = restrict_block(rr, first, fw, 1u, lin);
        } else if o == 3u {
            s = restrict_block(rr, first, fw, 3u, lin);
        } else {
            s = restrict_block(rr, first, fw, o, lin);
        }
    }
    var out = params.c1 * s;
    if params.c0 != 0.0 {
        out = out + params.c0 * y[k];
    }
    y[k] = out;
}
