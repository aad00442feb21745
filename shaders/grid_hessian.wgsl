// Matrix-free q = c_q S^T I S p + c_m p on a masked grid, the Hessian energy of Appendix A:
// S = [Sxx; Syy; sqrt(2) Sxy] are the integer 3x3 stencils (H = S / h^2), I keeps the rows of S at
// Hessian-interior nodes (all 8 neighbours in the domain), so with c_q = alpha / h^2 and
// c_m = (1 - alpha) h^2 this is (alpha Q_H + (1 - alpha) M) p with Q_H = h^2 H^T H, M = h^2 I.
// Fixed (Dirichlet) nodes enter as 0 and their row is the identity (q = p), giving the SPD reduced
// interpolation system on the free nodes.
//
// Vectors live on the padded raster of `glatt_gpu::raster`: row s of the grid (s = -2 .. rows + 1)
// starts at vec4 (s + 2) * stride4, node (s, c) sits at element 4 + c of its row, every node outside
// the domain holds 0. One invocation owns a strip of 16 nodes along x (vec4 columns 4j + 1 ..
// 4j + 4) and sweeps `sweep` rows down: per row it loads p two rows below (4 vec4 and 2 + 2 halo
// scalars, columns 16j - 2 .. 16j + 17), forms S p on the 18 nodes 16j - 1 .. 16j + 16 of the row
// below, adds what that S row contributes to the two partial output rows it carries (`Contrib`)
// and writes q for the 16 nodes of the row that is complete. No workgroup memory, no barrier, no
// index indirection. Per strip and row one code word (`codes`, (rows + 2) x strips)
// says which of the 18 S nodes are Hessian-interior (bits 0-17); a second array of as many words
// follows, saying which of the 16 nodes are fixed (bits 0-15). After the codes, per strip the span
// [first, last + 1) of grid rows holding unknowns in its 16 columns: rows outside it are neither
// read nor written (q stays 0 there).
// The invocation's partial sum of p . q goes to `partials[gid]` (finished by pcg_alpha.wgsl).
// With FIXED the stencil reads `pm` = p with the fixed nodes zeroed (grid_mask.wgsl); otherwise
// `pm` is bound to p itself.
// #import params
// #import strip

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

// One raster row around a strip: nodes 16j - 2, 16j - 1 (l), 16j .. 16j + 15 (b0 .. b3), 16j + 16,
// 16j + 17 (r). Nothing derived from it is kept with it: the sweep carries two rows and two partial
// output rows, and on CPU adapters (one 256-bit register per component and 8 invocations) every
// further carried value spills; forming Sxy from the difference of the rows below and above
// (rather than from carried central differences) made the operator 10-20% faster at 1024^2.
struct Row {
    l: real2,
    b0: real4,
    b1: real4,
    b2: real4,
    b3: real4,
    r: real2,
}

// What one S row s contributes to q (before the factor c_q) at the 16 strip nodes of the rows
// above (up), at (mid) and below (down) it: with xx, yy, xy the S p of row s kept at the
// Hessian-interior nodes, Sxx^T xx lands on row s, Syy^T yy on rows s - 1, s, s + 1 with weights
// 1, -2, 1, and 2 Sxy^T (sqrt(2) factors included) on rows s - 1 and s + 1 as +e and -e, e the
// central x-differences of xy / 8 (Sxy = (d.d - u.d) / 4 on both sides). So each row of q is
// down(s - 1) + mid(s) + up(s + 1), and the sweep carries two partial rows instead of S rows.
struct Contrib {
    up0: real4,
    up1: real4,
    up2: real4,
    up3: real4,
    mid0: real4,
    mid1: real4,
    mid2: real4,
    mid3: real4,
    down0: real4,
    down1: real4,
    down2: real4,
    down3: real4,
}

// Second difference v(i - 1) - 2 v(i) + v(i + 1) at the 4 nodes of b, given the scalars left of
// b.x and right of b.w.
fn dd(l: real, b: real4, r: real) -> real4 {
    return real4(l, b.xyz) - 2.0 * b + real4(b.yzw, r);
}

// Sxx^T xx + (-2) yy at the 4 nodes of xx (neighbours l, r), the middle row's contribution.
fn mid(l: real, xx: real4, r: real, yy: real4) -> real4 {
    return (real4(l, xx.xyz) + real4(xx.yzw, r)) - 2.0 * (xx + yy);
}

// Central difference v(i + 1) - v(i - 1) at the 4 nodes of b.
fn dc(l: real, b: real4, r: real) -> real4 {
    return real4(b.yzw, r) - real4(l, b.xyz);
}

// Only the nodes 16j - 2 .. 16j + 17 are used: the halos are loaded as scalars (on CPU adapters
// every loaded component costs a per-lane memory access).
fn load_row(o: u32) -> Row {
    let e = 4u * o;
    let l = real2(pms[e + 2u], pms[e + 3u]);
    let b0 = pm[o + 1u];
    let b1 = pm[o + 2u];
    let b2 = pm[o + 3u];
    let b3 = pm[o + 4u];
    let r = real2(pms[e + 20u], pms[e + 21u]);
    return Row(l, b0, b1, b2, b3, r);
}

// The contributions of S p on row m (u above, d below), S kept only at the Hessian-interior
// nodes flagged in `code`.
fn s_row(u: Row, m: Row, d: Row, code: u32) -> Contrib {
    let z = real4(0.0);
    let k0 = bits4(code, 1u);
    let k1 = bits4(code, 5u);
    let k2 = bits4(code, 9u);
    let k3 = bits4(code, 13u);
    let kl = (code & 1u) != 0u;
    let kr = (code & 0x20000u) != 0u;
    let xx0 = select(z, dd(m.l.y, m.b0, m.b1.x), k0);
    let xx1 = select(z, dd(m.b0.w, m.b1, m.b2.x), k1);
    let xx2 = select(z, dd(m.b1.w, m.b2, m.b3.x), k2);
    let xx3 = select(z, dd(m.b2.w, m.b3, m.r.x), k3);
    let lxx = select(0.0, m.l.x - 2.0 * m.l.y + m.b0.x, kl);
    let rxx = select(0.0, m.b3.w - 2.0 * m.r.x + m.r.y, kr);
    let yy0 = select(z, u.b0 - 2.0 * m.b0 + d.b0, k0);
    let yy1 = select(z, u.b1 - 2.0 * m.b1 + d.b1, k1);
    let yy2 = select(z, u.b2 - 2.0 * m.b2 + d.b2, k2);
    let yy3 = select(z, u.b3 - 2.0 * m.b3 + d.b3, k3);
    // Sxy at the nodes: central x-differences of the row below minus the row above.
    let tl = d.l - u.l;
    let t0 = d.b0 - u.b0;
    let t1 = d.b1 - u.b1;
    let t2 = d.b2 - u.b2;
    let t3 = d.b3 - u.b3;
    let tr = d.r - u.r;
    let xy0 = select(z, dc(tl.y, t0, t1.x), k0);
    let xy1 = select(z, dc(t0.w, t1, t2.x), k1);
    let xy2 = select(z, dc(t1.w, t2, t3.x), k2);
    let xy3 = select(z, dc(t2.w, t3, tr.x), k3);
    let lxy = select(0.0, t0.x - tl.x, kl);
    let rxy = select(0.0, tr.y - t3.w, kr);
    let e0 = 0.125 * dc(lxy, xy0, xy1.x);
    let e1 = 0.125 * dc(xy0.w, xy1, xy2.x);
    let e2 = 0.125 * dc(xy1.w, xy2, xy3.x);
    let e3 = 0.125 * dc(xy2.w, xy3, rxy);
    return Contrib(
        yy0 + e0,
        yy1 + e1,
        yy2 + e2,
        yy3 + e3,
        mid(lxx, xx0, xx1.x, yy0),
        mid(xx0.w, xx1, xx2.x, yy1),
        mid(xx1.w, xx2, xx3.x, yy2),
        mid(xx2.w, xx3, rxx, yy3),
        yy0 - e0,
        yy1 - e1,
        yy2 - e2,
        yy3 - e3,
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
    let words = (params.rows + 2u) * strips;
    // Rows of this invocation's block that hold unknowns in strip j (span words after the codes).
    let span = 2u * words + 2u * j;
    let b0 = (gid / strips) * params.sweep;
    let r0 = max(b0, codes[span]);
    let r1 = min(min(b0 + params.sweep, params.rows), codes[span + 1u]);
    if r0 >= r1 {
        partials[rhs * params.partial_stride + gid] = 0.0;
        return;
    }
    let cq = coef[0];
    let cm = coef[1];
    // Vec4 index of (row r0 - 2, column 16j - 4), and the code of (row r0 - 1, strip j).
    var o = rhs * (params.n_pad / 4u) + r0 * stride + 4u * j;
    var k = r0 * strips + j;
    let m0 = load_row(o);
    let m1 = load_row(o + stride);
    var cu = load_row(o + 2u * stride);
    var cd = load_row(o + 3u * stride);
    // Partial rows r (a: from S rows r - 1, r) and r + 1 (b: from S row r), for r = r0.
    let s0 = s_row(m0, m1, cu, codes[k]);
    let s1 = s_row(m1, cu, cd, codes[k + strips]);
    var a0 = s0.down0 + s1.mid0;
    var a1 = s0.down1 + s1.mid1;
    var a2 = s0.down2 + s1.mid2;
    var a3 = s0.down3 + s1.mid3;
    var c0 = s1.down0;
    var c1 = s1.down1;
    var c2 = s1.down2;
    var c3 = s1.down3;
    var part = real4(0.0);
    for (var r = r0; r < r1; r = r + 1u) {
        let nx = load_row(o + 4u * stride);
        let s2 = s_row(cu, cd, nx, codes[k + 2u * strips]);
        var pc0 = cu.b0;
        var pc1 = cu.b1;
        var pc2 = cu.b2;
        var pc3 = cu.b3;
        var y0 = cq * (a0 + s2.up0) + cm * pc0;
        var y1 = cq * (a1 + s2.up1) + cm * pc1;
        var y2 = cq * (a2 + s2.up2) + cm * pc2;
        var y3 = cq * (a3 + s2.up3) + cm * pc3;
        let out = o + 2u * stride + 1u;
        if FIXED {
            let fixed = codes[words + k + strips];
            pc0 = p[out];
            pc1 = p[out + 1u];
            pc2 = p[out + 2u];
            pc3 = p[out + 3u];
            y0 = select(y0, pc0, bits4(fixed, 0u));
            y1 = select(y1, pc1, bits4(fixed, 4u));
            y2 = select(y2, pc2, bits4(fixed, 8u));
            y3 = select(y3, pc3, bits4(fixed, 12u));
        }
        q[out] = y0;
        q[out + 1u] = y1;
        q[out + 2u] = y2;
        q[out + 3u] = y3;
        part = part + pc0 * y0 + pc1 * y1 + pc2 * y2 + pc3 * y3;
        a0 = c0 + s2.mid0;
        a1 = c1 + s2.mid1;
        a2 = c2 + s2.mid2;
        a3 = c3 + s2.mid3;
        c0 = s2.down0;
        c1 = s2.down1;
        c2 = s2.down2;
        c3 = s2.down3;
        cu = cd;
        cd = nx;
        o = o + stride;
        k = k + strips;
    }
    partials[rhs * params.partial_stride + gid] = (part.x + part.y) + (part.z + part.w);
}
