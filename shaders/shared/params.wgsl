// Layout shared by every PCG kernel: one uniform block and fixed slots per right-hand side.
// Mirrored on the host by `glatt_gpu::layout::Params` (checked against naga's layout in a test).
struct Params {
    // Number of unknowns n, and n rounded up to a multiple of 4 (the stride between right-hand sides).
    n: u32,
    n_pad: u32,
    // Number of right-hand sides solved together.
    nrhs: u32,
    // Grid rows and columns (matrix-free operators only).
    rows: u32,
    cols: u32,
    // Bit 0: laplacian-natural (keep only rows of K whose 4 neighbours are in the domain).
    flags: u32,
    // Partial sums written by the operator kernel and partial pairs by pcg_update (per right-hand side).
    op_groups: u32,
    vec_groups: u32,
    // Stride, in reals, between the partial sums of consecutive right-hand sides.
    partial_stride: u32,
    // Grid operators on the padded raster (glatt_gpu::raster): vec4 per raster row, strips of 4
    // nodes per grid row, grid rows swept by one invocation of the operator kernel.
    stride4: u32,
    strips: u32,
    sweep: u32,
}

// Per right-hand side, `scalars[8 j + k]`.
const S_RZ: u32 = 0u;      // r . z of the current residual
const S_ALPHA: u32 = 1u;   // step length
const S_BETA: u32 = 2u;    // direction update factor
const S_RR: u32 = 3u;      // r . r
const S_TARGET: u32 = 4u;  // stop when r . r <= target
const S_PQ: u32 = 5u;      // p . A p
const S_STRIDE: u32 = 8u;

// Per right-hand side, `status[4 j + k]`.
const T_ACTIVE: u32 = 0u;     // 1 while iterating, 0 once converged or broken down
const T_ITERS: u32 = 1u;      // iterations performed
const T_BREAKDOWN: u32 = 2u;  // 1 if p . A p <= 0 or a non-finite value was met
const T_STRIDE: u32 = 4u;

// Workgroup size of the 1D kernels.
const WG: u32 = 256u;
// Most vec4s per work-list item of the vector kernels (one item per invocation).
const UPDATE_CHUNK: u32 = 16u;
// Index-grid value of a node outside the domain, and the bit marking a fixed (Dirichlet) node.
const OUTSIDE: u32 = 0xffffffffu;
const FIXED_BIT: u32 = 0x80000000u;
