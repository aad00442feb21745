// Matrix-free q = c_q S^T S p + c_m p on a masked grid, the Hessian energy of Appendix A:
// S = [Sxx; Syy; sqrt(2) Sxy] are the integer 3x3 stencils (H = S / h^2), so with c_q = alpha / h^2
// and c_m = (1 - alpha) h^2 this is (alpha Q_H + (1 - alpha) M) p with Q_H = h^2 H^T H, M = h^2 I.
// Rows of S exist only at Hessian-interior nodes (all 8 neighbours in the domain).
// Fixed (Dirichlet) nodes are flagged in the index grid: their p enters as 0 and their row is the
// identity (q = p), giving the SPD reduced interpolation system on the free nodes.
// One 16x16 tile of output nodes per workgroup: p is read once with a 2-node halo into workgroup
// memory, S p is formed on the 18x18 inner region, then S^T (S p) on the 16x16 tile. Only the index
// grid and p are read; no matrix exists. Also writes the workgroup's partial sum of p . q.
// #import params
// #import reduce

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(3) var<storage, read> p: array<real>;
@group(0) @binding(4) var<storage, read_write> q: array<real>;
@group(0) @binding(6) var<storage, read_write> partials: array<real>;
@group(0) @binding(8) var<storage, read> status: array<u32>;
@group(0) @binding(9) var<storage, read> index_grid: array<u32>;
@group(0) @binding(12) var<storage, read> coef: array<real>;

const TILE: u32 = 16u;
const LOAD: u32 = 20u;  // TILE + 2 * 2
const MID: u32 = 18u;   // TILE + 2 * 1

var<workgroup> wg_active: u32;
var<workgroup> su: array<real, 400>;
var<workgroup> sin: array<u32, 400>;
var<workgroup> axx: array<real, 324>;
var<workgroup> ayy: array<real, 324>;
var<workgroup> axy: array<real, 324>;

@compute @workgroup_size(16, 16)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_id) lid3: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let rhs = wid.z;
    if lid == 0u {
        wg_active = status[rhs * T_STRIDE + T_ACTIVE];
    }
    if workgroupUniformLoad(&wg_active) == 0u {
        return;
    }
    let base = rhs * params.n_pad;
    let rows = i32(params.rows);
    let cols = i32(params.cols);
    let r0 = i32(wid.y * TILE) - 2;
    let c0 = i32(wid.x * TILE) - 2;

    // Stage 0: p over the tile and its 2-node halo; 0 outside the domain and at fixed nodes.
    for (var k = lid; k < LOAD * LOAD; k = k + WG) {
        let gr = r0 + i32(k / LOAD);
        let gc = c0 + i32(k % LOAD);
        var v: real = 0.0;
        var inside = 0u;
        if gr >= 0 && gr < rows && gc >= 0 && gc < cols {
            let id = index_grid[u32(gr) * params.cols + u32(gc)];
            if id != OUTSIDE {
                inside = 1u;
                if (id & FIXED_BIT) == 0u {
                    v = p[base + id];
                }
            }
        }
        su[k] = v;
        sin[k] = inside;
    }
    workgroupBarrier();

    // Stage 1: S p at the Hessian-interior nodes of the 18x18 region, 0 elsewhere.
    for (var k = lid; k < MID * MID; k = k + WG) {
        let c = (k / MID + 1u) * LOAD + (k % MID + 1u);
        var ok = 1u;
        for (var dr = 0u; dr < 3u; dr = dr + 1u) {
            for (var dc = 0u; dc < 3u; dc = dc + 1u) {
                ok = ok & sin[c + dr * LOAD + dc - LOAD - 1u];
            }
        }
        var xx: real = 0.0;
        var yy: real = 0.0;
        var xy: real = 0.0;
        if ok == 1u {
            let u0 = su[c];
            xx = su[c - 1u] - 2.0 * u0 + su[c + 1u];
            yy = su[c - LOAD] - 2.0 * u0 + su[c + LOAD];
            xy = 0.25 * (su[c + LOAD + 1u] + su[c - LOAD - 1u] - su[c + LOAD - 1u] - su[c - LOAD + 1u]);
        }
        axx[k] = xx;
        ayy[k] = yy;
        axy[k] = xy;
    }
    workgroupBarrier();

    // Stage 2: S^T (S p) on the tile.
    let gr = wid.y * TILE + lid3.y;
    let gc = wid.x * TILE + lid3.x;
    var part: real = 0.0;
    if gr < params.rows && gc < params.cols {
        let id = index_grid[gr * params.cols + gc];
        if id != OUTSIDE {
            let idx = id & ~FIXED_BIT;
            let pv = p[base + idx];
            var y = pv;
            if (id & FIXED_BIT) == 0u {
                let m = (lid3.y + 1u) * MID + lid3.x + 1u;
                let sxx = axx[m - 1u] - 2.0 * axx[m] + axx[m + 1u];
                let syy = ayy[m - MID] - 2.0 * ayy[m] + ayy[m + MID];
                let sxy = 0.5 * (axy[m + MID + 1u] + axy[m - MID - 1u] - axy[m + MID - 1u] - axy[m - MID + 1u]);
                y = coef[0] * (sxx + syy + sxy) + coef[1] * pv;
            }
            q[base + idx] = y;
            part = pv * y;
        }
    }
    let total = wg_sum(lid, part);
    if lid == 0u {
        partials[rhs * params.partial_stride + wid.x + wid.y * nwg.x] = total;
    }
}
