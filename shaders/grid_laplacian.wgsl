// Matrix-free q = c_q K^T W K p + c_m p on a masked grid, the squared-Laplacian energies:
// K is the 5-point graph Laplacian of the mask, (K u)_i = sum over 4-neighbours j in the domain of
// (u_j - u_i); W = I gives Q_L = K^T K / h^2 (`laplacian`, zero Neumann), W keeping only rows whose
// 4 neighbours are all in the domain gives Q_Ln (`laplacian-natural`).
// With c_q = alpha / h^2, c_m = (1 - alpha) h^2 this is (alpha Q + (1 - alpha) M) p, M = h^2 I.
// Fixed nodes enter as 0 and get identity rows, as in grid_hessian.wgsl.
//
// Same scheme as grid_hessian.wgsl: padded raster with 0 outside the domain (so the neighbour sum
// needs no mask: (K p)_i = sum of the 4 neighbours - deg_i p_i), one strip of 4 nodes per
// invocation sweeping `sweep` rows, no workgroup memory, no barrier. The code word of a strip and
// row holds per node of the columns 4j - 1 .. 4j + 4 a nibble (bits 0-2: deg, the in-domain
// 4-neighbours; bit 3: row of K kept, i.e. in the domain and, for `laplacian-natural`, deg = 4),
// then bits 24-27 "in the domain" and bits 28-31 "fixed" of the 4 strip nodes; then the per-strip
// row spans of grid_hessian.wgsl.
// The invocation's partial sum of p . q goes to `partials[gid]`.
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

// W K p on one row: at the 4 strip nodes and at the nodes left and right of the strip.
struct KRow {
    m: real4,
    l: real,
    r: real,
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

// deg of the 4 strip nodes (nibbles 1-4).
fn deg4(code: u32) -> real4 {
    let s = vec4<u32>(4u, 8u, 12u, 16u);
    return real4((vec4<u32>(code) >> s) & vec4<u32>(7u));
}

fn k_row(u: Row, m: Row, d: Row, code: u32) -> KRow {
    let sum = real4(m.a.w, m.b.xyz) + real4(m.b.yzw, m.c.x) + u.b + d.b;
    let km = sum - deg4(code) * m.b;
    let kl = m.a.z + m.b.x + u.a.w + d.a.w - real(code & 7u) * m.a.w;
    let kr = m.b.w + m.c.y + u.c.x + d.c.x - real((code >> 20u) & 7u) * m.c.x;
    let keep = ((vec4<u32>(code) >> vec4<u32>(7u, 11u, 15u, 19u)) & vec4<u32>(1u)) != vec4<u32>(0u);
    return KRow(
        select(real4(0.0), km, keep),
        select(0.0, kl, (code & 8u) != 0u),
        select(0.0, kr, (code & 0x800000u) != 0u),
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
    var o = rhs * (params.n_pad / 4u) + r0 * stride + j;
    var k = r0 * strips + j;
    let m0 = load_row(o);
    let m1 = load_row(o + stride);
    var cu = load_row(o + 2u * stride);
    var cd = load_row(o + 3u * stride);
    var ka = k_row(m0, m1, cu, codes[k]);
    var kb = k_row(m1, cu, cd, codes[k + strips]);
    var part: real = 0.0;
    for (var r = r0; r < r1; r = r + 1u) {
        let nx = load_row(o + 4u * stride);
        let code = codes[k + strips];
        let kc = k_row(cu, cd, nx, codes[k + 2u * strips]);
        let s = real4(kb.l, kb.m.xyz) + real4(kb.m.yzw, kb.r) + ka.m + kc.m - deg4(code) * kb.m;
        var pc = cu.b;
        var y = select(real4(0.0), cq * s + cm * pc, bits4(code, 24u));
        if FIXED {
            pc = p[o + 2u * stride + 1u];
            y = select(y, pc, bits4(code, 28u));
        }
        q[o + 2u * stride + 1u] = y;
        part = part + dot(pc, y);
        ka = kb;
        kb = kc;
        cu = cd;
        cd = nx;
        o = o + stride;
        k = k + strips;
    }
    partials[rhs * params.partial_stride + gid] = part;
}
