// Layout of the refinement kernels (refine_grid, refine_csr, refine_update): one uniform block
// (mirrored by `glatt_gpu::layout::Refine`) and per right-hand side coefficients.
struct Refine {
    // Unknowns (grid: slots, CSR: rows), and the length of one device vector (stride between
    // right-hand sides).
    n: u32,
    n_pad: u32,
    // Grid systems: vec4 per raster row and strips per grid row (0 for CSR).
    stride4: u32,
    strips: u32,
    // Workgroups of the residual kernels per right-hand side (partial sums written per side).
    groups: u32,
    // Bits of the f32 1.0 (`dd_init`: keeps the double-single error terms from being folded away).
    one_bits: u32,
    pad1: u32,
    pad2: u32,
}

// Per right-hand side: the update factor c of x += c d, the scale sb of the residual norm sums
// (1 / ||b||), and the factor f of the inner solver's right-hand side f r (1 / ||r||).
struct RhsCoef {
    c: dd,
    sb: f32,
    f: f32,
}
