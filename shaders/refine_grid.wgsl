// Outer residual of the f32 + refinement path on a grid system, in extended precision `dd` (f64,
// or emulated double-single where the adapter has no SHADER_F64): r = b - A x for the matrix-free
// operator of grid_hessian.wgsl / grid_laplacian.wgsl, read from the same code words, with x and b
// in `dd` on the padded raster. One invocation per unknown (`slots`: raster position, bit 31 =
// fixed node) evaluates the stencil rows it needs directly (no strips: this runs once per
// refinement step). Writes r (`dd`) to `rd` at the unknown's raster position, and per workgroup
// the f32 sum of (sb r)^2 to `part` (sb = 1 / ||b|| per right-hand side).
// CPU twin: `b - A x` with the f64 stencil operator (`GridOperator`).
alias real = f32;
alias real2 = vec2<f32>;
// #import dd
// #import refine
// #import reduce

@group(0) @binding(0) var<uniform> rp: Refine;
@group(0) @binding(1) var<storage, read> xd: array<dd>;
@group(0) @binding(2) var<storage, read> bd: array<dd>;
@group(0) @binding(3) var<storage, read_write> rd: array<dd>;
@group(0) @binding(4) var<storage, read_write> part: array<f32>;
@group(0) @binding(5) var<storage, read> rc: array<RhsCoef>;
@group(0) @binding(6) var<storage, read> slots: array<u32>;
@group(0) @binding(7) var<storage, read> codes: array<u32>;
// The free mask of grid_mask.wgsl (1 at free unknowns), read only with FIXED.
@group(0) @binding(8) var<storage, read> free: array<f32>;
// c_q, c_m.
@group(0) @binding(9) var<storage, read> gcoef: array<dd>;

// Whether the system has fixed nodes (stencils read x with them zeroed; their rows are identity).
override FIXED: bool = false;
// 0: Hessian (strips of 16 nodes, interior bits), 1: Laplacian or natural (strips of 4, nibbles).
override ENERGY: u32 = 0u;

var<private> base: u32;
var<private> w: u32;

// x at raster position p, with fixed nodes zeroed.
fn xm(p: u32) -> dd {
    let v = xd[base + p];
    if FIXED {
        return select(dd_zero(), v, free[p] != 0.0);
    }
    return v;
}

fn keep(v: dd, code: u32, bit: u32) -> dd {
    return select(dd_zero(), v, ((code >> bit) & 1u) != 0u);
}

fn sxx(p: u32) -> dd {
    return dd_add(dd_sub(xm(p - 1u), dd_pow2(xm(p), 2.0)), xm(p + 1u));
}

fn syy(p: u32) -> dd {
    return dd_add(dd_sub(xm(p - w), dd_pow2(xm(p), 2.0)), xm(p + w));
}

fn sxy(p: u32) -> dd {
    let s = dd_sub(dd_add(xm(p + w + 1u), xm(p - w - 1u)), dd_add(xm(p + w - 1u), xm(p - w + 1u)));
    return dd_pow2(s, 0.25);
}

// S^T I S x at p (code words ku, kc, kd of the rows above, at, below; t = bit of the node).
fn hessian(p: u32, ku: u32, kc: u32, kd: u32, t: u32) -> dd {
    let yxx = dd_add(dd_sub(keep(sxx(p - 1u), kc, t - 1u), dd_pow2(keep(sxx(p), kc, t), 2.0)), keep(sxx(p + 1u), kc, t + 1u));
    let yyy = dd_add(dd_sub(keep(syy(p - w), ku, t), dd_pow2(keep(syy(p), kc, t), 2.0)), keep(syy(p + w), kd, t));
    let a = dd_add(keep(sxy(p + w + 1u), kd, t + 1u), keep(sxy(p - w - 1u), ku, t - 1u));
    let b = dd_add(keep(sxy(p + w - 1u), kd, t - 1u), keep(sxy(p - w + 1u), ku, t + 1u));
    return dd_add(dd_add(yxx, yyy), dd_pow2(dd_sub(a, b), 0.5));
}

// Row of K at p where the nibble (degree, bit 3 = row kept) says so.
fn krow(p: u32, nib: u32) -> dd {
    if (nib & 8u) == 0u {
        return dd_zero();
    }
    let s = dd_add(dd_add(xm(p - 1u), xm(p + 1u)), dd_add(xm(p - w), xm(p + w)));
    return dd_sub(s, dd_mul_f(xm(p), f32(nib & 7u)));
}

fn nibble(code: u32, t: u32) -> u32 {
    return (code >> (4u * t)) & 15u;
}

// K^T W K x at p.
fn laplacian(p: u32, ku: u32, kc: u32, kd: u32, t: u32) -> dd {
    let s = dd_add(dd_add(krow(p - 1u, nibble(kc, t - 1u)), krow(p + 1u, nibble(kc, t + 1u))),
        dd_add(krow(p - w, nibble(ku, t)), krow(p + w, nibble(kd, t))));
    return dd_sub(s, dd_mul_f(krow(p, nibble(kc, t)), f32(nibble(kc, t) & 7u)));
}

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let g = wid.x + wid.y * nwg.x;
    if g >= rp.groups {
        return;
    }
    dd_init(bitcast<f32>(rp.one_bits));
    let z = wid.z;
    let k = g * 256u + lid;
    base = z * rp.n_pad;
    w = 4u * rp.stride4;
    var v = 0.0;
    if k < rp.n {
        let slot = slots[k];
        let p = slot & 0x7fffffffu;
        let row = p / w - 2u;
        let col = p % w - 4u;
        let width = select(4u, 16u, ENERGY == 0u);
        let j = col / width;
        let t = col - width * j + 1u;
        let ku = codes[row * rp.strips + j];
        let kc = codes[(row + 1u) * rp.strips + j];
        let kd = codes[(row + 2u) * rp.strips + j];
        var s: dd;
        if ENERGY == 0u {
            s = hessian(p, ku, kc, kd, t);
        } else {
            s = laplacian(p, ku, kc, kd, t);
        }
        var y = dd_add(dd_mul(gcoef[0], s), dd_mul(gcoef[1], xm(p)));
        if (slot >> 31u) != 0u {
            y = xd[base + p];
        }
        let res = dd_sub(bd[base + p], y);
        rd[base + p] = res;
        v = dd_to_f32(dd_mul_f(res, rc[z].sb));
    }
    let total = wg_sum(lid, v * v);
    if lid == 0u {
        part[z * rp.groups + g] = total;
    }
}
