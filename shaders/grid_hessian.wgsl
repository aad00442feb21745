// Matrix-free q = c_q S^T I S p + c_m p on a masked grid, the Hessian energy of Appendix A:
// S = [Sxx; Syy; sqrt(2) Sxy] are the integer 3x3 stencils (H = S / h^2), I keeps the rows of S at
// Hessian-interior nodes (all 8 neighbours in the domain), so with c_q = alpha / h^2 and
// c_m = (1 - alpha) h^2 this is (alpha Q_H + (1 - alpha) M) p with Q_H = h^2 H^T H, M = h^2 I.
// Fixed (Dirichlet) nodes enter as 0 and their row is the identity (q = p), giving the SPD reduced
// interpolation system on the free nodes.
//
// Vectors live on the padded raster of `glatt_gpu::raster`: row s of the grid (s = -2 .. rows + 1)
// starts at vec4 (s + 2) * stride4, node (s, c) sits at element 4 + c of its row, every node outside
// the domain holds 0. One invocation owns a strip of 4 nodes along x (vec4 column j + 1) and sweeps
// `sweep` rows down: per row it loads the 3 vec4 of p two rows below (12 nodes, columns 4j - 4 ..
// 4j + 7), forms S p on the 6 nodes 4j - 1 .. 4j + 4 of the row below, and with the two S rows kept
// in registers writes q for its 4 nodes. No workgroup memory, no barrier, no index indirection.
// Per strip and row one code word (`codes`, (rows + 2) x strips) says which of the 6 S nodes are
// Hessian-interior (bits 0-5) and which of the 4 nodes are fixed (bits 6-9). After the codes, per
// strip the span [first, last + 1) of grid rows holding unknowns in its 4 columns: rows outside it
// are neither read nor written (q stays 0 there).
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

// 12 consecutive nodes of one raster row: columns 4j - 4 .. 4j + 7.
struct Row {
    a: real4,
    b: real4,
    c: real4,
}

// S p on one row: xx, yy, xy at the 4 strip nodes, xx and xy at the nodes left (4j - 1) and right
// (4j + 4) of the strip (Syy is not needed there).
struct SRow {
    xx: real4,
    yy: real4,
    xy: real4,
    lxx: real,
    lxy: real,
    rxx: real,
    rxy: real,
}

// Only the nodes 4j - 2 .. 4j + 5 are used: the halos are loaded as scalars (on CPU adapters every
// loaded component costs a per-lane memory access).
fn load_row(o: u32) -> Row {
    let e = 4u * o;
    return Row(real4(0.0, 0.0, pms[e + 2u], pms[e + 3u]), pm[o + 1u], real4(pms[e + 8u], pms[e + 9u], 0.0, 0.0));
}

fn bits4(code: u32, first: u32) -> vec4<bool> {
    let s = vec4<u32>(first, first + 1u, first + 2u, first + 3u);
    return ((vec4<u32>(code) >> s) & vec4<u32>(1u)) != vec4<u32>(0u);
}

// S p on row m (u above, d below), kept only at the Hessian-interior nodes flagged in `code`.
fn s_row(u: Row, m: Row, d: Row, code: u32) -> SRow {
    let ml = real4(m.a.w, m.b.xyz);
    let mr = real4(m.b.yzw, m.c.x);
    let dl = real4(d.a.w, d.b.xyz);
    let dr = real4(d.b.yzw, d.c.x);
    let ul = real4(u.a.w, u.b.xyz);
    let ur = real4(u.b.yzw, u.c.x);
    let xx = ml - 2.0 * m.b + mr;
    let yy = u.b - 2.0 * m.b + d.b;
    let xy = 0.25 * (dr + ul - dl - ur);
    let lxx = m.a.z - 2.0 * m.a.w + m.b.x;
    let lxy = 0.25 * (d.b.x + u.a.z - d.a.z - u.b.x);
    let rxx = m.b.w - 2.0 * m.c.x + m.c.y;
    let rxy = 0.25 * (d.c.y + u.b.w - d.b.w - u.c.y);
    let k = bits4(code, 1u);
    let z = real4(0.0);
    let kl = (code & 1u) != 0u;
    let kr = (code & 32u) != 0u;
    return SRow(
        select(z, xx, k),
        select(z, yy, k),
        select(z, xy, k),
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
    // Vec4 index of (row r0 - 2, column 4j - 4), and the code of (row r0 - 1, strip j).
    var o = rhs * (params.n_pad / 4u) + r0 * stride + j;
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
        let yxx = real4(sb.lxx, sb.xx.xyz) - 2.0 * sb.xx + real4(sb.xx.yzw, sb.rxx);
        let yyy = sa.yy - 2.0 * sb.yy + sc.yy;
        let yxy = 0.5 * (real4(sc.xy.yzw, sc.rxy) + real4(sa.lxy, sa.xy.xyz) - real4(sc.lxy, sc.xy.xyz)
            - real4(sa.xy.yzw, sa.rxy));
        var pc = cu.b;
        var y = cq * (yxx + yyy + yxy) + cm * pc;
        if FIXED {
            pc = p[o + 2u * stride + 1u];
            y = select(y, pc, bits4(code, 6u));
        }
        q[o + 2u * stride + 1u] = y;
        part = part + dot(pc, y);
        sa = sb;
        sb = sc;
        cu = cd;
        cd = nx;
        o = o + stride;
        k = k + strips;
    }
    partials[rhs * params.partial_stride + gid] = part;
}
