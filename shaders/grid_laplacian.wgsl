// Matrix-free q = c_q K^T W K p + c_m p on a masked grid, the squared-Laplacian energies:
// K is the 5-point graph Laplacian of the mask, (K u)_i = sum over 4-neighbours j in the domain of
// (u_j - u_i); W = I gives Q_L = K^T K / h^2 (`laplacian`, zero Neumann), W keeping only rows whose
// 4 neighbours are all in the domain (params.flags bit 0) gives Q_Ln (`laplacian-natural`).
// With c_q = alpha / h^2, c_m = (1 - alpha) h^2 this is (alpha Q + (1 - alpha) M) p, M = h^2 I.
// Fixed nodes (index-grid FIXED_BIT) enter as 0 and get identity rows, as in grid_hessian.wgsl.
// 16x16 output tile per workgroup with a 2-node halo in workgroup memory; reads only the index grid
// and p. Also writes the workgroup's partial sum of p . q.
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
const LOAD: u32 = 20u;
const MID: u32 = 18u;

var<workgroup> wg_active: u32;
var<workgroup> su: array<real, 400>;
var<workgroup> sin: array<u32, 400>;
var<workgroup> ka: array<real, 324>;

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
    let natural = (params.flags & 1u) != 0u;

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

    // Stage 1: (W K p) on the 18x18 region (0 outside the domain and on dropped rows).
    for (var k = lid; k < MID * MID; k = k + WG) {
        let c = (k / MID + 1u) * LOAD + (k % MID + 1u);
        var a: real = 0.0;
        if sin[c] == 1u {
            let nw = sin[c - 1u];
            let ne = sin[c + 1u];
            let nn = sin[c - LOAD];
            let ns = sin[c + LOAD];
            if !natural || (nw & ne & nn & ns) == 1u {
                let u0 = su[c];
                a = real(nw) * (su[c - 1u] - u0) + real(ne) * (su[c + 1u] - u0)
                    + real(nn) * (su[c - LOAD] - u0) + real(ns) * (su[c + LOAD] - u0);
            }
        }
        ka[k] = a;
    }
    workgroupBarrier();

    // Stage 2: K^T a = K a (K is symmetric) on the tile.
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
                let c = (lid3.y + 2u) * LOAD + lid3.x + 2u;
                let a0 = ka[m];
                let s = real(sin[c - 1u]) * (ka[m - 1u] - a0) + real(sin[c + 1u]) * (ka[m + 1u] - a0)
                    + real(sin[c - LOAD]) * (ka[m - MID] - a0) + real(sin[c + LOAD]) * (ka[m + MID] - a0);
                y = coef[0] * s + coef[1] * pv;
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
