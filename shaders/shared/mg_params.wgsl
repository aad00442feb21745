// Uniform block of the multigrid kernels (`glatt_gpu::multigrid`): one per dispatch.
// Mirrored on the host by `glatt_gpu::layout::MgParams` (real = f64) and `MgParams32` (real = f32),
// both checked against naga's layout in a test.
struct MgParams {
    // Rows the kernel visits: all rows of the output vector (and of the matrix), or with
    // MG_ROW_LIST the listed ones.
    n: u32,
    // Bit 0 (MG_X_ZERO): the input x is zero (skip A x and x). Bit 1 (MG_DIAG): scale the
    // residual by the inverse diagonal. Bit 2 (MG_STENCIL): the matrix is in stencil form
    // (mg_row.wgsl). Bit 3 (MG_ROW_LIST): invocation t works on row row_ptr[list + t] (n rows
    // listed), not on row t.
    flags: u32,
    // With MG_ROW_LIST: where the list of rows starts in the row_ptr binding.
    list: u32,
    pad1: u32,
    // Coefficients; their meaning is per kernel.
    c0: real,
    c1: real,
    c2: real,
    c3: real,
}

const MG_X_ZERO: u32 = 1u;
const MG_DIAG: u32 = 2u;
const MG_STENCIL: u32 = 4u;
const MG_ROW_LIST: u32 = 8u;
// Row code flag of the stencil form: the row is stored as CSR.
const MG_IRREGULAR: u32 = 0x80000000u;
const MG_WG: u32 = 256u;
