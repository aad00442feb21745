//! glatt's core: the smoothness energies of Stein et al. 2018, "Natural Boundary Conditions for
//! Smoothing in Geometry Processing", on masked 2D grids (finite differences, Appendix A) and on
//! triangle meshes (mixed finite elements, section 5), the problems built on them (smoothing,
//! interpolation) and CPU solvers (sparse Cholesky, preconditioned conjugate gradients), all in f64.
//!
//! Conventions follow libigl: energies are `E(u) = u^T Q u` without a factor 1/2, mass matrices
//! are lumped, unknowns of grids are the domain nodes in row-major order.

pub mod amg;
pub mod energy;
pub mod error;
pub mod fd;
pub mod gmg;
pub mod grid;
pub mod mesh;
pub mod ordering;
mod par;
pub mod problem;
pub mod schur;
pub mod screened;
pub mod shifted;
pub mod solver;
pub mod sparse;

pub use energy::{Discretization, Energy};
pub use error::{GlattError, Result};
pub use grid::GridDomain;
pub use mesh::{MassType, MeshDefect, MeshWarning, TriMesh};
pub use solver::{
    DirectSolver, IdentityPreconditioner, Jacobi, LinearOperator, Preconditioner, Progress, SolveOptions, SolveStats,
    SolverKind,
};
pub use sparse::CsrMatrix;
