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

// One raster row around a strip: nodes 8j - 2, 8j - 1 (l), 8j .. 8j + 7 (b0, b1), 8j + 8, 8j + 9 (r).
struct Row {
    l: real2,
    b0: real4,
    b1: real4,
    r: real2,
}

// S p on one row at the 8 strip nodes (xx, yy, xy in two vec4 each) and xx, xy at the nodes left
// (8j - 1) and right (8j + 8) of the strip (Syy is not needed there).
struct SRow {
    xx0: real4,
    xx1: real4,
    yy0: real4,
    yy1: real4,
    xy0: real4,
    xy1: real4,
    lxx: real,
    lxy: real,
    rxx: real,
    rxy: real,
}

// Only the nodes 8j - 2 .. 8j + 9 are used: the halos are loaded as scalars (on CPU adapters every
// loaded component costs a per-lane memory access).
fn load_row(o: u32) -> Row {
    let e = 4u * o;
    return Row(real2(pms[e + 2u], pms[e + 3u]), pm[o + 1u], pm[o + 2u], real2(pms[e + 12u], pms[e + 13u]));
}

fn bits4(code: u32, first: u32) -> vec4<bool> {
    let s = vec4<u32>(first, first + 1u, first + 2u, first + 3u);
    return ((vec4<u32>(code) >> s) & vec4<u32>(1u)) != vec4<u32>(0u);
}

// The 4 nodes left / right of each node of b, given the scalars left of b.x and right of b.w.
fn left(l: real, b: real4) -> real4 {
    return real4(l, b.xyz);
}

fn right(b: real4, r: real) -> real4 {
    return real4(b.yzw, r);
}

// S p on row m (u above, d below), kept only at the Hessian-interior nodes flagged in `code`.
fn s_row(u: Row, m: Row, d: Row, code: u32) -> SRow {
    let z = real4(0.0);
    let k0 = bits4(code, 1u);
    let k1 = bits4(code, 5u);
    let xx0 = left(m.l.y, m.b0) - 2.0 * m.b0 + right(m.b0, m.b1.x);
    let xx1 = left(m.b0.w, m.b1) - 2.0 * m.b1 + right(m.b1, m.r.x);
    let yy0 = u.b0 - 2.0 * m.b0 + d.b0;
    let yy1 = u.b1 - 2.0 * m.b1 + d.b1;
    let xy0 = 0.25 * (right(d.b0, d.b1.x) + left(u.l.y, u.b0) - left(d.l.y, d.b0) - right(u.b0, u.b1.x));
    let xy1 = 0.25 * (right(d.b1, d.r.x) + left(u.b0.w, u.b1) - left(d.b0.w, d.b1) - right(u.b1, u.r.x));
    let lxx = m.l.x - 2.0 * m.l.y + m.b0.x;
    let lxy = 0.25 * (d.b0.x + u.l.x - d.l.x - u.b0.x);
    let rxx = m.b1.w - 2.0 * m.r.x + m.r.y;
    let rxy = 0.25 * (d.r.y + u.b1.w - d.b1.w - u.r.y);
    let kl = (code & 1u) != 0u;
    let kr = (code & 0x200u) != 0u;
    return SRow(
        select(z, xx0, k0),
        select(z, xx1, k1),
        select(z, yy0, k0),
        select(z, yy1, k1),
        select(z, xy0, k0),
        select(z, xy1, k1),
        select(0.0, lxx, kl),
        select(0.0, lxy, kl),
        select(0.0, rxx, kr),
        select(0.0, rxy, kr),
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
        let yxy0 = 0.5 * (right(sc.xy0, sc.xy1.x) + left(sa.lxy, sa.xy0) - left(sc.lxy, sc.xy0)
            - right(sa.xy0, sa.xy1.x));
        let yxy1 = 0.5 * (right(sc.xy1, sc.rxy) + left(sa.xy0.w, sa.xy1) - left(sc.xy0.w, sc.xy1)
            - right(sa.xy1, sa.rxy));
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
