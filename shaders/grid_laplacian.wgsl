// Matrix-free q = c_q K^T W K p + c_m p on a masked grid, the squared-Laplacian energies:
// K is the 5-point graph Laplacian of the mask, (K u)_i = sum over 4-neighbours j in the domain of
// (u_j - u_i); W = I gives Q_L = K^T K / h^2 (`laplacian`, zero Neumann), W keeping only rows whose
// 4 neighbours are all in the domain gives Q_Ln (`laplacian-natural`).
// With c_q = alpha / h^2, c_m = (1 - alpha) h^2 this is (alpha Q + (1 - alpha) M) p, M = h^2 I.
// Fixed nodes enter as 0 and get identity rows, as in grid_hessian.wgsl.
//
// Same scheme as grid_hessian.wgsl: padded raster with 0 outside the domain (so the neighbour sum
// needs no mask: (K p)_i = sum of the 4 neighbours - deg_i p_i), no workgroup memory, no barrier.
// The code words describe strips of 4 nodes: per node of the columns 4j - 1 .. 4j + 4 a nibble
// (bits 0-2: deg, the in-domain 4-neighbours; bit 3: row of K kept, i.e. in the domain and, for
// `laplacian-natural`, deg = 4), then bits 24-27 "in the domain" and bits 28-31 "fixed" of the 4
// strip nodes; then the per-strip row spans of grid_hessian.wgsl. One invocation sweeps 4
// adjacent strips (16 nodes, strips 4J .. 4J + 3; `strips` is a multiple of 4) down `sweep` rows:
// per row it loads 4 vec4 and 2 + 2 halo scalars (columns 16J - 2 .. 16J + 17) and the 4 code
// words, forms W K p on the 18 nodes 16J - 1 .. 16J + 16 of the row below, and writes q for the
// 16 nodes of its row from the K rows above, at and below it. Like the Hessian kernel it carries
// two rows and two partial output rows (K row r - 1 plus the middle term of K row r, and K row r),
// the fewest live values (each one is a 256-bit register per component on CPU adapters).
// The invocation's partial sum of p . q goes to `partials[gid]`.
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

// One raster row around the 16 nodes: columns 16J - 2, 16J - 1 (l), 16J .. 16J + 15 (b0 .. b3),
// 16J + 16, 16J + 17 (r).
struct Row {
    l: real2,
    b0: real4,
    b1: real4,
    b2: real4,
    b3: real4,
    r: real2,
}

// W K p on one row: at the 16 nodes and at the nodes left (16J - 1) and right (16J + 16).
struct KRow {
    m0: real4,
    m1: real4,
    m2: real4,
    m3: real4,
    l: real,
    r: real,
}

// Only the nodes 16J - 2 .. 16J + 17 are used: the halos are loaded as scalars (on CPU adapters
// every loaded component costs a per-lane memory access).
fn load_row(o: u32) -> Row {
    let e = 4u * o;
    return Row(
        real2(pms[e + 2u], pms[e + 3u]),
        pm[o + 1u],
        pm[o + 2u],
        pm[o + 3u],
        pm[o + 4u],
        real2(pms[e + 20u], pms[e + 21u]),
    );
}

// deg of the 4 strip nodes of a code word (nibbles 1-4).
fn deg4(code: u32) -> real4 {
    return real4((vec4<u32>(code) >> vec4<u32>(4u, 8u, 12u, 16u)) & vec4<u32>(7u));
}

// Rows of K kept at the 4 strip nodes of a code word (bit 3 of nibbles 1-4).
fn keep4(code: u32) -> vec4<bool> {
    return (vec4<u32>(code) & vec4<u32>(0x80u, 0x800u, 0x8000u, 0x80000u)) != vec4<u32>(0u);
}

// W K p at 4 nodes of row m (u above, d below; l, r the nodes beside them; code: their strip).
fn k4(l: real, mb: real4, r: real, ub: real4, db: real4, code: u32) -> real4 {
    let k = left(l, mb) + right(mb, r) + ub + db - deg4(code) * mb;
    return select(real4(0.0), k, keep4(code));
}

// W K p on row m from the code words c of its 4 strips.
fn k_row(u: Row, m: Row, d: Row, c: vec4<u32>) -> KRow {
    let kl = m.l.x + m.b0.x + u.l.y + d.l.y - real(c.x & 7u) * m.l.y;
    let kr = m.b3.w + m.r.y + u.r.x + d.r.x - real((c.w >> 20u) & 7u) * m.r.x;
    return KRow(
        k4(m.l.y, m.b0, m.b1.x, u.b0, d.b0, c.x),
        k4(m.b0.w, m.b1, m.b2.x, u.b1, d.b1, c.y),
        k4(m.b1.w, m.b2, m.b3.x, u.b2, d.b2, c.z),
        k4(m.b2.w, m.b3, m.r.x, u.b3, d.b3, c.w),
        select(0.0, kl, (c.x & 8u) != 0u),
        select(0.0, kr, (c.w & 0x800000u) != 0u),
    );
}

fn code4(k: u32) -> vec4<u32> {
    return vec4<u32>(codes[k], codes[k + 1u], codes[k + 2u], codes[k + 3u]);
}

// What K row b (with neighbours bl, br; code: its strip) sends to its own row of q: K^T W K p with
// K symmetric is, per row r, K_{r-1} + (left + right - deg) K_r + K_{r+1}.
fn mid4(bl: real, bm: real4, br: real, code: u32) -> real4 {
    return left(bl, bm) + right(bm, br) - deg4(code) * bm;
}

// q at the 4 nodes of one strip from the partial row a (K row above plus the middle term) and the
// K row below, masked to the domain nodes of `code`, plus the mass term.
fn out4(a: real4, c: real4, code: u32, pc: real4, cq: real, cmass: real) -> real4 {
    return select(real4(0.0), cq * (a + c) + cmass * pc, bits4(code, 24u));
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
    let jj = gid % (strips / 4u);
    let j = 4u * jj;
    // Rows of this invocation's block that hold unknowns in its 4 strips (the union of their
    // spans, stored after the codes; an empty span is 0, 0).
    let span = (params.rows + 2u) * strips + 2u * j;
    var lo = params.rows;
    var hi = 0u;
    for (var g = 0u; g < 4u; g = g + 1u) {
        let a = codes[span + 2u * g];
        let b = codes[span + 2u * g + 1u];
        if a < b {
            lo = min(lo, a);
            hi = max(hi, b);
        }
    }
    let b0 = (gid / (strips / 4u)) * params.sweep;
    let r0 = max(b0, lo);
    let r1 = min(min(b0 + params.sweep, params.rows), hi);
    if r0 >= r1 {
        partials[rhs * params.partial_stride + gid] = 0.0;
        return;
    }
    let cq = coef[0];
    let cm = coef[1];
    // Vec4 index of (row r0 - 2, column 16J - 4), and the codes of (row r0 - 1, strips j ..).
    var o = rhs * (params.n_pad / 4u) + r0 * stride + j;
    var k = r0 * strips + j;
    let m0 = load_row(o);
    let m1 = load_row(o + stride);
    var cu = load_row(o + 2u * stride);
    var cd = load_row(o + 3u * stride);
    let ka = k_row(m0, m1, cu, code4(k));
    var cb = code4(k + strips);
    let kb = k_row(m1, cu, cd, cb);
    // Partial output row r (K row r - 1 and the middle term of K row r) and K row r.
    var a0 = ka.m0 + mid4(kb.l, kb.m0, kb.m1.x, cb.x);
    var a1 = ka.m1 + mid4(kb.m0.w, kb.m1, kb.m2.x, cb.y);
    var a2 = ka.m2 + mid4(kb.m1.w, kb.m2, kb.m3.x, cb.z);
    var a3 = ka.m3 + mid4(kb.m2.w, kb.m3, kb.r, cb.w);
    var c0 = kb.m0;
    var c1 = kb.m1;
    var c2 = kb.m2;
    var c3 = kb.m3;
    var part = real4(0.0);
    for (var r = r0; r < r1; r = r + 1u) {
        let nx = load_row(o + 4u * stride);
        let cc = code4(k + 2u * strips);
        let kc = k_row(cu, cd, nx, cc);
        var pc0 = cu.b0;
        var pc1 = cu.b1;
        var pc2 = cu.b2;
        var pc3 = cu.b3;
        var y0 = out4(a0, kc.m0, cb.x, pc0, cq, cm);
        var y1 = out4(a1, kc.m1, cb.y, pc1, cq, cm);
        var y2 = out4(a2, kc.m2, cb.z, pc2, cq, cm);
        var y3 = out4(a3, kc.m3, cb.w, pc3, cq, cm);
        let out = o + 2u * stride + 1u;
        if FIXED {
            pc0 = p[out];
            pc1 = p[out + 1u];
            pc2 = p[out + 2u];
            pc3 = p[out + 3u];
            y0 = select(y0, pc0, bits4(cb.x, 28u));
            y1 = select(y1, pc1, bits4(cb.y, 28u));
            y2 = select(y2, pc2, bits4(cb.z, 28u));
            y3 = select(y3, pc3, bits4(cb.w, 28u));
        }
        q[out] = y0;
        q[out + 1u] = y1;
        q[out + 2u] = y2;
        q[out + 3u] = y3;
        part = part + pc0 * y0 + pc1 * y1 + pc2 * y2 + pc3 * y3;
        a0 = c0 + mid4(kc.l, kc.m0, kc.m1.x, cc.x);
        a1 = c1 + mid4(kc.m0.w, kc.m1, kc.m2.x, cc.y);
        a2 = c2 + mid4(kc.m1.w, kc.m2, kc.m3.x, cc.z);
        a3 = c3 + mid4(kc.m2.w, kc.m3, kc.r, cc.w);
        c0 = kc.m0;
        c1 = kc.m1;
        c2 = kc.m2;
        c3 = kc.m3;
        cb = cc;
        cu = cd;
        cd = nx;
        o = o + stride;
        k = k + strips;
    }
    partials[rhs * params.partial_stride + gid] = (part.x + part.y) + (part.z + part.w);
}
