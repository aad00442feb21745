// The regular blocks' stencil uniform, bindings and per-row helpers of the block kernels
// (mg_block.wgsl: one grid row of blocks per invocation; mg_block2.wgsl: two).

struct MgBlock {
    // Invocations: runs listed in `runs` (mg_block2.wgsl: pairs of them).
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
@group(0) @binding(2) var<storage, read> runs: array<u32>;
@group(0) @binding(3) var<storage, read> b: array<vec4<real>>;
@group(0) @binding(4) var<storage, read> x: array<vec4<real>>;
@group(0) @binding(5) var<storage, read> xprev: array<vec4<real>>;
@group(0) @binding(6) var<storage, read_write> out: array<vec4<real>>;

// Stencil row `c / 11`'s terms for the block `q` (its neighbours: `a` two before, `p` one
// before, `n` one after, `z` two after) added to `s0`, columns ascending.
fn add_row(s0: vec4<real>, c: u32, mask: u32, a: vec4<real>, p: vec4<real>, q: vec4<real>, n: vec4<real>, z: vec4<real>) -> vec4<real> {
    var s = s0;
    if (mask & 1u) != 0u {
        if (mask & 4u) != 0u {
            s = s + st.coef[c] * vec4<real>(a.w, p.x, p.y, p.z);
        }
        s = s + st.coef[c + 1u] * p;
        s = s + st.coef[c + 2u] * vec4<real>(p.y, p.z, p.w, q.x);
        s = s + st.coef[c + 3u] * vec4<real>(p.z, p.w, q.x, q.y);
        s = s + st.coef[c + 4u] * vec4<real>(p.w, q.x, q.y, q.z);
    }
    s = s + st.coef[c + 5u] * q;
    if (mask & 2u) != 0u {
        s = s + st.coef[c + 6u] * vec4<real>(q.y, q.z, q.w, n.x);
        s = s + st.coef[c + 7u] * vec4<real>(q.z, q.w, n.x, n.y);
        s = s + st.coef[c + 8u] * vec4<real>(q.w, n.x, n.y, n.z);
        s = s + st.coef[c + 9u] * n;
        if (mask & 8u) != 0u {
            s = s + st.coef[c + 10u] * vec4<real>(n.y, n.z, n.w, z.x);
        }
    }
    return s;
}

// Four consecutive blocks' vec4s (a run's x or A x).
struct Quad {
    v0: vec4<real>,
    v1: vec4<real>,
    v2: vec4<real>,
    v3: vec4<real>,
}

// A padded row of x around a run of four blocks: `q` the run, `a` and `p` the vec4s two and
// one before it, `n` and `z` one and two after (zero where the mask has no bit for them).
struct XRow {
    a: vec4<real>,
    p: vec4<real>,
    q: Quad,
    n: vec4<real>,
    z: vec4<real>,
}

// x[i], clamped into the buffer: the loads for the blocks of a run that are not listed (whose
// results are discarded) may reach past the layout's ends (mg_block2.wgsl's aligned runs).
fn ld(i: u32) -> vec4<real> {
    return x[min(i, arrayLength(&x) - 1u)];
}

// The padded row of x at the run starting at vec4 `m`, loaded as `mask` (a stencil row's, or
// the union of several) says.
fn x_row(m: u32, mask: u32) -> XRow {
    var r: XRow;
    r.q = Quad(ld(m), ld(m + 1u), ld(m + 2u), ld(m + 3u));
    if (mask & 1u) != 0u {
        r.p = ld(m - 1u);
        if (mask & 4u) != 0u {
            r.a = ld(m - 2u);
        }
    }
    if (mask & 2u) != 0u {
        r.n = ld(m + 4u);
        if (mask & 8u) != 0u {
            r.z = ld(m + 5u);
        }
    }
    return r;
}

// Stencil row `c / 11`'s terms (load mask `mask`) for the run's four blocks from the padded row
// `r`, added to their sums `s`.
fn add_rows(s: Quad, c: u32, mask: u32, r: XRow) -> Quad {
    return Quad(
        add_row(s.v0, c, mask, r.a, r.p, r.q.v0, r.q.v1, r.q.v2),
        add_row(s.v1, c, mask, r.p, r.q.v0, r.q.v1, r.q.v2, r.q.v3),
        add_row(s.v2, c, mask, r.q.v0, r.q.v1, r.q.v2, r.q.v3, r.n),
        add_row(s.v3, c, mask, r.q.v1, r.q.v2, r.q.v3, r.n, r.z),
    );
}

// The run's x where only c0 needs it (no A x): its listed blocks' vec4s.
fn x_run(k: u32, run: u32) -> Quad {
    var q: Quad;
    if (run & 1u) != 0u {
        q.v0 = x[k];
    }
    if (run & 2u) != 0u {
        q.v1 = x[k + 1u];
    }
    if (run & 4u) != 0u {
        q.v2 = x[k + 2u];
    }
    if (run & 8u) != 0u {
        q.v3 = x[k + 3u];
    }
    return q;
}

// The outputs of the run's listed blocks (`run`'s bits) from their x (`xc`) and A x (`s`).
fn finish_run(k: u32, run: u32, xc: Quad, s: Quad, x_zero: bool) {
    if (run & 1u) != 0u {
        finish(k, xc.v0, s.v0, x_zero);
    }
    if (run & 2u) != 0u {
        finish(k + 1u, xc.v1, s.v1, x_zero);
    }
    if (run & 4u) != 0u {
        finish(k + 2u, xc.v2, s.v2, x_zero);
    }
    if (run & 8u) != 0u {
        finish(k + 3u, xc.v3, s.v3, x_zero);
    }
}

// Block `k`'s output from its x (`xc`) and A x (`s`).
fn finish(k: u32, xc: vec4<real>, s: vec4<real>, x_zero: bool) {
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
