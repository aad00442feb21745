//! glatt's wgpu runtime: WGSL compute kernels and a GPU-resident preconditioned conjugate
//! gradient solver for the systems of Stein et al. 2018 ("Natural Boundary Conditions for
//! Smoothing in Geometry Processing").
//!
//! - [`GpuContext`]: the device (own, chosen by `WGPU_ADAPTER_NAME` / `WGPU_BACKEND`, or the
//!   caller's), with `SHADER_F64` / subgroup detection.
//! - [`GpuSystem`]: one SPD system resident on the device: an assembled CSR matrix
//!   ([`GpuSystem::from_csr`]) or the matrix-free grid operators of Appendix A
//!   ([`GpuSystem::grid_smoothing`], [`GpuSystem::grid_interpolation`]), solved for several
//!   right-hand sides at once to an f64 relative residual ([`GpuSystem::solve`]).
//! - [`multigrid`]: the grid multigrid V-cycle ([`glatt_core::gmg::GridMultigrid`]) applied on
//!   the device with a Chebyshev smoother, and a PCG preconditioned by it.
//! - [`shaders`]: the WGSL sources (`shaders/*.wgsl`, one kernel per file); [`cpu`]: their CPU
//!   twins; [`layout`]: host mirrors of the WGSL uniform structs; [`raster`]: the padded raster
//!   and code words of the matrix-free grid kernels.

pub mod block;
pub mod context;
pub mod cpu;
pub mod layout;
pub mod multigrid;
pub mod probe;
pub mod raster;
pub mod refine;
pub mod shaders;
pub mod stencil;
pub mod system;

pub use context::{configure_software_threads, software_threads, GpuContext, GpuOptions};
pub use cpu::{GridOperator, PcgState, Stage};
pub use system::{GpuSystem, Precision};
