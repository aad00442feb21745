//! Host mirrors of the WGSL uniform structs (checked against naga's layout in the tests).

use bytemuck::{Pod, Zeroable};

/// Mirror of `struct Params` in `shaders/shared/params.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Params {
    /// Unknowns `n`.
    pub n: u32,
    /// `n` rounded up to a multiple of 4: the stride between right-hand sides.
    pub n_pad: u32,
    /// Right-hand sides.
    pub nrhs: u32,
    /// Grid rows (matrix-free operators).
    pub rows: u32,
    /// Grid columns.
    pub cols: u32,
    /// Bit 0: `laplacian-natural`.
    pub flags: u32,
    /// Partial sums the operator kernel writes per right-hand side.
    pub op_groups: u32,
    /// Invocations of `pcg_update.wgsl` (pairs of partial sums) per right-hand side.
    pub vec_groups: u32,
    /// Stride between the partial sums of consecutive right-hand sides.
    pub partial_stride: u32,
    /// Grid operators: vec4 per row of the padded raster.
    pub stride4: u32,
    /// Grid operators: strips of 4 nodes per grid row.
    pub strips: u32,
    /// Grid operators: grid rows swept by one invocation of the operator kernel.
    pub sweep: u32,
}

/// Mirror of `struct Stream` in `shaders/stream_vec4.wgsl` and `stream_scalar.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Stream {
    /// Items (vec4 or scalars) to process.
    pub len: u32,
    /// Padding.
    pub pad0: u32,
    /// Padding.
    pub pad1: u32,
    /// Padding.
    pub pad2: u32,
}

/// Slots of the per-right-hand-side scalars (`S_*` in params.wgsl).
pub const S_STRIDE: usize = 8;
/// Slots of the per-right-hand-side status words (`T_*` in params.wgsl).
pub const T_STRIDE: usize = 4;
/// Scalar slot `r . z` (`S_RZ` in params.wgsl).
pub const S_RZ: usize = 0;
/// Scalar slot of the step length (`S_ALPHA`).
pub const S_ALPHA: usize = 1;
/// Scalar slot of the direction update factor (`S_BETA`).
pub const S_BETA: usize = 2;
/// Scalar slot `r . r` (`S_RR`).
pub const S_RR: usize = 3;
/// Scalar slot of the stopping target on `r . r` (`S_TARGET`).
pub const S_TARGET: usize = 4;
/// Scalar slot `p . A p` (`S_PQ`).
pub const S_PQ: usize = 5;
/// Status slot: 1 while iterating (`T_ACTIVE` in params.wgsl).
pub const T_ACTIVE: usize = 0;
/// Status slot: iterations performed (`T_ITERS`).
pub const T_ITERS: usize = 1;
/// Status slot: 1 after a breakdown (`T_BREAKDOWN`).
pub const T_BREAKDOWN: usize = 2;
/// Index-grid word of a node outside the domain (`OUTSIDE` in params.wgsl).
pub const OUTSIDE: u32 = u32::MAX;
/// Index-grid bit of a fixed node (`FIXED_BIT` in params.wgsl).
pub const FIXED_BIT: u32 = 0x8000_0000;
/// Workgroup size of the 1D kernels (`WG` in params.wgsl).
pub const WG: u32 = 256;
/// Most vec4s per work-list item of the vector kernels (`UPDATE_CHUNK` in params.wgsl).
pub const UPDATE_CHUNK: u32 = 16;

/// Mirror of `struct Refine` in `shaders/shared/refine.wgsl` (the refinement kernels).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Refine {
    /// Unknowns (grid slots or CSR rows).
    pub n: u32,
    /// Length of one device vector (stride between right-hand sides).
    pub n_pad: u32,
    /// Grid systems: vec4 per raster row (0 for CSR).
    pub stride4: u32,
    /// Grid systems: strips per grid row (0 for CSR).
    pub strips: u32,
    /// Workgroups of the residual kernels per right-hand side.
    pub groups: u32,
    /// `1.0f32.to_bits()`: the run-time 1.0 that guards the double-single error terms.
    pub one_bits: u32,
    /// Padding.
    pub pad1: u32,
    /// Padding.
    pub pad2: u32,
}

/// Mirror of `struct MgParams` in `shaders/shared/mg_params.wgsl` composed with `real = f64`
/// (the f64 V-cycle; [`MgParams32`] is the f32 one's). The host builds this and
/// [`MgParams::bytes`] writes the layout of the kernels' precision.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct MgParams {
    /// Rows the kernel visits: all rows of the output vector, or with `MG_ROW_LIST` the listed ones.
    pub n: u32,
    /// `MG_X_ZERO` (bit 0), `MG_DIAG` (bit 1), `MG_STENCIL` (bit 2), `MG_ROW_LIST` (bit 3).
    pub flags: u32,
    /// With `MG_ROW_LIST`: where the list of rows starts in the `row_ptr` binding.
    pub list: u32,
    /// Padding.
    pub pad1: u32,
    /// First coefficient.
    pub c0: f64,
    /// Second coefficient.
    pub c1: f64,
    /// Third coefficient.
    pub c2: f64,
    /// Fourth coefficient (unused by the current kernels).
    pub c3: f64,
}

/// Mirror of `struct MgParams` composed with `real = f32` (the f32 V-cycle): [`MgParams`] with
/// the coefficients rounded to f32.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
pub struct MgParams32 {
    /// Rows the kernel visits: all rows of the output vector, or with `MG_ROW_LIST` the listed ones.
    pub n: u32,
    /// `MG_X_ZERO` (bit 0), `MG_DIAG` (bit 1), `MG_STENCIL` (bit 2), `MG_ROW_LIST` (bit 3).
    pub flags: u32,
    /// With `MG_ROW_LIST`: where the list of rows starts in the `row_ptr` binding.
    pub list: u32,
    /// Padding.
    pub pad1: u32,
    /// First coefficient.
    pub c0: f32,
    /// Second coefficient.
    pub c1: f32,
    /// Third coefficient.
    pub c2: f32,
    /// Fourth coefficient (unused by the current kernels).
    pub c3: f32,
}

impl MgParams {
    /// The uniform's bytes for kernels composed with `real` (f32: [`MgParams32`]).
    pub fn bytes(&self, real: crate::shaders::Real) -> Vec<u8> {
        match real {
            crate::shaders::Real::F64 => bytemuck::bytes_of(self).to_vec(),
            crate::shaders::Real::F32 => bytemuck::bytes_of(&MgParams32 {
                n: self.n,
                flags: self.flags,
                list: self.list,
                pad1: self.pad1,
                c0: self.c0 as f32,
                c1: self.c1 as f32,
                c2: self.c2 as f32,
                c3: self.c3 as f32,
            })
            .to_vec(),
        }
    }
}

/// `MG_X_ZERO` in mg_params.wgsl: the input `x` is zero.
pub const MG_X_ZERO: u32 = 1;
/// `MG_DIAG` in mg_params.wgsl: scale the residual by the inverse diagonal.
pub const MG_DIAG: u32 = 2;
/// `MG_STENCIL` in mg_params.wgsl: the matrix is in stencil form ([`crate::stencil::StencilForm`]).
pub const MG_STENCIL: u32 = 4;
/// `MG_ROW_LIST` in mg_params.wgsl: invocation `t` works on the `t`-th listed row
/// (`row_ptr[list + t]`).
pub const MG_ROW_LIST: u32 = 8;
/// Bytes of `struct MgBlock` (shared/mg_block.wgsl) before `dinv`: four counts and the row masks
/// (`array<vec4<u32>, 3>`).
pub const MG_BLOCK_HEADER: usize = 64;
/// Coefficients of `struct MgBlock`: an 11 x 11 table (stencil radius at most 5).
pub const MG_BLOCK_COEFS: usize = 121;
/// `MG_IRREGULAR` in mg_params.wgsl: flag of a stencil form's row code for a row stored as CSR.
pub const MG_IRREGULAR: u32 = 1 << 31;
/// `MG_WG` in mg_params.wgsl: workgroup size of the multigrid kernels.
pub const MG_WG: u32 = 256;
/// Bytes of `struct MgWindow` (mg_window.wgsl): eight counts and the window rows' load masks
/// (`array<vec4<u32>, 3>`).
pub const MG_WINDOW_BYTES: usize = 80;
/// Workgroup size of `mg_block.wgsl` (a run of up to four blocks of four rows per invocation),
/// `mg_block2.wgsl` (two runs, one below the other) and `mg_transfer.wgsl` (one block).
pub const MG_BLOCK_WG: u32 = 64;
