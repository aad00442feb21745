// Matrix-free q = c_q S^T I S p + c_m p on a masked grid, the Hessian energy of Appendix A:
// S = [Sxx; Syy; sqrt(2) Sxy] are the integer 3x3 stencils (H = S / h^2), I keeps the rows of S at
// Hessian-interior nodes (all 8 neighbours in the domain), so with c_q = alpha / h^2 and
// c_m = (1 - alpha) h^2 this is (alpha Q_H + (1 - alpha) M) p with Q_H = h^2 H^T H, M = h^2 I.
// Fixed (Dirichlet) nodes enter as 0 and their row is the identity (q = p), giving the SPD reduced
// interpolation system on the free nodes.
//
// Vectors live on the padded raster of `glatt_gpu::raster`: row s of the grid (s = -2 .. rows + 1)
// starts at vec4 (s + 2) * stride4, node (s, c) sits at element 4 + c of its row, every node outside
// the domain holds 0. One invocation owns a strip of 8 nodes along x (vec4 columns 2j + 1, 2j + 2)
// and sweeps `sweep` rows down: per row it loads p two rows below (2 vec4 and 2 + 2 halo scalars,
// columns 8j - 2 .. 8j + 9), forms S p on the 10 nodes 8j - 1 .. 8j + 8 of the row below, and with
// the two S rows kept in registers writes q for its 8 nodes. No workgroup memory, no barrier, no
// index indirection. Per strip and row one code word (`codes`, (rows + 2) x strips) says which of
// the 10 S nodes are Hessian-interior (bits 0-9) and which of the 8 nodes are fixed (bits 10-17).
// After the codes, per strip the span [first, last + 1) of grid rows holding unknowns in its 8
// columns: rows outside it are neither read nor written (q stays 0 there).
// The invocation's partial sum of p . q goes to `partials[gid]` (finished by pcg_alpha.wgsl).
// With FIXED the stencil reads `pm` = p with the fixed nodes zeroed (grid_mask.wgsl); otherwise
// `pm` is bound to p itself.
// #import params

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(3) var<storage, read> p: array<real4>;
@group(0) @binding(4) var<storage, read_write> q: array<real4>;
@group(0) @binding(6) var<storage, read_write> partials: array<real>;
@group(0) @binding(8) var<storage, read> status: array<u32>;
@group(0) @binding(9) var<storage, read> codes: array<u32>;
@group(0) @binding(12) var<storage, read> coef: array<real>;
@group(0) @binding(13) var<storage, read> pm: array<real4>;
// The same buffer as pm, read by element for the 2-node halos left and right of a strip.
@group(0) @binding(14) var<storage, read> pms: array<real>;

// Whether the system has fixed nodes (set at pipeline creation).
override FIXED: bool = false;

// One raster row around a strip: nodes 8j - 2, 8j - 1 (l), 8j .. 8j + 7 (b0, b1), 8j + 8, 8j + 9 (r),
// and its central differences along x, v(i + 1) - v(i - 1), at the nodes 8j - 1 (dl), 8j .. 8j + 7
// (d0, d1) and 8j + 8 (dr): each row takes part in three S rows, whose Sxy all need them.
struct Row {
    l: real2,
    b0: real4,
    b1: real4,
    r: real2,
    dl: real,
    d0: real4,
    d1: real4,
    dr: real,
}

// S p on one row at the 8 strip nodes and Sxx at the nodes left (8j - 1) and right (8j + 8) of
// the strip; instead of 4 Sxy itself, its central differences along x at the 8 strip nodes (e0,
// e1), which is all that S^T needs of it.
struct SRow {
    xx0: real4,
    xx1: real4,
    yy0: real4,
    yy1: real4,
    e0: real4,
    e1: real4,
    lxx: real,
    rxx: real,
}

// The 4 nodes left / right of each node of b, given the scalars left of b.x and right of b.w.
fn left(l: real, b: real4) -> real4 {
    return real4(l, b.xyz);
}

fn right(b: real4, r: real) -> real4 {
    return real4(b.yzw, r);
}

// Only the nodes 8j - 2 .. 8j + 9 are used: the halos are loaded as scalars (on CPU adapters every
// loaded component costs a per-lane memory access).
fn load_row(o: u32) -> Row {
    let e = 4u * o;
    let l = real2(pms[e + 2u], pms[e + 3u]);
    let b0 = pm[o + 1u];
    let b1 = pm[o + 2u];
    let r = real2(pms[e + 12u], pms[e + 13u]);
    let d0 = right(b0, b1.x) - left(l.y, b0);
    let d1 = right(b1, r.x) - left(b0.w, b1);
    return Row(l, b0, b1, r, b0.x - l.x, d0, d1, r.y - b1.w);
}

// Bits first .. first + 3 of `code`.
fn bits4(code: u32, first: u32) -> vec4<bool> {
    return (vec4<u32>(code) & (vec4<u32>(1u, 2u, 4u, 8u) << vec4<u32>(first))) != vec4<u32>(0u);
}

// S p on row m (u above, d below), kept only at the Hessian-interior nodes flagged in `code`
// (4 Sxy is d.d - u.d).
fn s_row(u: Row, m: Row, d: Row, code: u32) -> SRow {
    let z = real4(0.0);
    let k0 = bits4(code, 1u);
    let k1 = bits4(code, 5u);
    let kl = (code & 1u) != 0u;
    let kr = (code & 0x200u) != 0u;
    let xx0 = left(m.l.y, m.b0) - 2.0 * m.b0 + right(m.b0, m.b1.x);
    let xx1 = left(m.b0.w, m.b1) - 2.0 * m.b1 + right(m.b1, m.r.x);
    let yy0 = u.b0 - 2.0 * m.b0 + d.b0;
    let yy1 = u.b1 - 2.0 * m.b1 + d.b1;
    let xy0 = select(z, d.d0 - u.d0, k0);
    let xy1 = select(z, d.d1 - u.d1, k1);
    let lxy = select(0.0, d.dl - u.dl, kl);
    let rxy = select(0.0, d.dr - u.dr, kr);
    return SRow(
        select(z, xx0, k0),
        select(z, xx1, k1),
        select(z, yy0, k0),
        select(z, yy1, k1),
        right(xy0, xy1.x) - left(lxy, xy0),
        right(xy1, rxy) - left(xy0.w, xy1),
        select(0.0, m.l.x - 2.0 * m.l.y + m.b0.x, kl),
        select(0.0, m.b1.w - 2.0 * m.r.x + m.r.y, kr),
    );
}

@compute @workgroup_size(64)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let rhs = wid.z;
    if status[rhs * T_STRIDE + T_ACTIVE] == 0u {
        return;
    }
    let gid = (wid.x + wid.y * nwg.x) * 64u + lid;
    if gid >= params.op_groups {
        return;
    }
    let strips = params.strips;
    let stride = params.stride4;
    let j = gid % strips;
    // Rows of this invocation's block that hold unknowns in strip j (span words after the codes).
    let span = (params.rows + 2u) * strips + 2u * j;
    let b0 = (gid / strips) * params.sweep;
    let r0 = max(b0, codes[span]);
    let r1 = min(min(b0 + params.sweep, params.rows), codes[span + 1u]);
    if r0 >= r1 {
        partials[rhs * params.partial_stride + gid] = 0.0;
        return;
    }
    let cq = coef[0];
    let cm = coef[1];
    // Vec4 index of (row r0 - 2, column 8j - 4), and the code of (row r0 - 1, strip j).
    var o = rhs * (params.n_pad / 4u) + r0 * stride + 2u * j;
    var k = r0 * strips + j;
    let m0 = load_row(o);
    let m1 = load_row(o + stride);
    var cu = load_row(o + 2u * stride);
    var cd = load_row(o + 3u * stride);
    var sa = s_row(m0, m1, cu, codes[k]);
    var sb = s_row(m1, cu, cd, codes[k + strips]);
    var part: real = 0.0;
    for (var r = r0; r < r1; r = r + 1u) {
        let nx = load_row(o + 4u * stride);
        let code = codes[k + strips];
        let sc = s_row(cu, cd, nx, codes[k + 2u * strips]);
        let yxx0 = left(sb.lxx, sb.xx0) - 2.0 * sb.xx0 + right(sb.xx0, sb.xx1.x);
        let yxx1 = left(sb.xx0.w, sb.xx1) - 2.0 * sb.xx1 + right(sb.xx1, sb.rxx);
        let yyy0 = sa.yy0 - 2.0 * sb.yy0 + sc.yy0;
        let yyy1 = sa.yy1 - 2.0 * sb.yy1 + sc.yy1;
        // 2 Sxy^T (Sxy p) with Sxy = (d.d - u.d) / 4 on both sides.
        let yxy0 = 0.125 * (sc.e0 - sa.e0);
        let yxy1 = 0.125 * (sc.e1 - sa.e1);
        var pc0 = cu.b0;
        var pc1 = cu.b1;
        var y0 = cq * (yxx0 + yyy0 + yxy0) + cm * pc0;
        var y1 = cq * (yxx1 + yyy1 + yxy1) + cm * pc1;
        let out = o + 2u * stride + 1u;
        if FIXED {
            pc0 = p[out];
            pc1 = p[out + 1u];
            y0 = select(y0, pc0, bits4(code, 10u));
            y1 = select(y1, pc1, bits4(code, 14u));
        }
        q[out] = y0;
        q[out + 1u] = y1;
        part = part + dot(pc0, y0) + dot(pc1, y1);
        sa = sb;
        sb = sc;
        cu = cd;
        cd = nx;
        o = o + stride;
        k = k + strips;
    }
    partials[rhs * params.partial_stride + gid] = part;
}
