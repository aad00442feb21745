//! The three smoothness energies and the interface every discretisation implements.
//!
//! An energy is a quadratic form `E(u) = u^T Q u` (no factor 1/2, as in libigl) together with a
//! lumped mass matrix `M`. Grids ([`crate::GridDomain`]) and triangle meshes implement
//! [`Discretization`]; the problems of [`crate::problem`] only talk to this trait.

use crate::error::{GlattError, Result};
use crate::sparse::CsrMatrix;
use std::fmt;
use std::str::FromStr;

/// Which smoothness energy to minimise (paper sections 3-5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Energy {
    /// The squared Hessian energy `∫ ||∇²u||_F^2` with its natural boundary conditions
    /// (paper eq. (11); grids: `Q_H = h^2 H^T H`, meshes: eq. (26)/(31)). Null space: affine functions.
    Hessian,
    /// The squared Laplacian `∫ (Δu)^2` with zero-Neumann boundary conditions (paper eq. (22)):
    /// `Q_L = L^T M^-1 L`. Null space: constants.
    Laplacian,
    /// The squared Laplacian with its true natural boundary conditions (paper eq. (23)):
    /// `Q_Ln = L(i,:)^T M(i,i)^-1 L(i,:)`. Null space: the discrete harmonic functions.
    LaplacianNatural,
}

impl Energy {
    /// All energies, in the order the CLI and the demo list them.
    pub const ALL: [Energy; 3] = [Energy::Hessian, Energy::Laplacian, Energy::LaplacianNatural];

    /// The name used by the API, the CLI and the demo: `hessian`, `laplacian`, `laplacian-natural`.
    pub fn name(self) -> &'static str {
        match self {
            Energy::Hessian => "hessian",
            Energy::Laplacian => "laplacian",
            Energy::LaplacianNatural => "laplacian-natural",
        }
    }
}

impl fmt::Display for Energy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Energy {
    type Err = GlattError;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "hessian" => Ok(Energy::Hessian),
            "laplacian" => Ok(Energy::Laplacian),
            "laplacian-natural" => Ok(Energy::LaplacianNatural),
            other => Err(GlattError::InvalidInput(format!(
                "unknown energy '{other}' (expected hessian, laplacian or laplacian-natural)"
            ))),
        }
    }
}

/// A discretised domain on which the energies can be assembled.
///
/// Implemented by [`crate::GridDomain`] (finite differences, paper Appendix A) and by triangle
/// meshes (mixed finite elements, paper section 5 and Appendix B).
pub trait Discretization {
    /// Number of unknowns `n` (domain nodes / mesh vertices that take part in the system).
    fn num_unknowns(&self) -> usize;

    /// The diagonal of the lumped mass matrix `M` (length `n`, all entries positive).
    fn mass_diagonal(&self) -> Vec<f64>;

    /// The symmetric positive semidefinite energy matrix `Q` (`n x n`) of `energy`.
    fn energy_matrix(&self, energy: Energy) -> Result<CsrMatrix>;

    /// Planar positions of the unknowns, when the domain is planar (grids, planar meshes).
    ///
    /// Used to detect ill-posed `hessian` interpolation (all fixed nodes collinear): on planar
    /// domains the null space of `Q_H` is exactly the affine functions. `None` for surfaces.
    fn planar_positions(&self) -> Option<Vec<[f64; 2]>>;

    /// A short description for messages and statistics, e.g. `grid 24x20 (231 unknowns)`.
    fn describe(&self) -> String;

    /// Unknown `i` as messages name it, in the numbering of the input: a grid's node with its
    /// row and column, a mesh's vertex in the file's numbering (which differs from the unknowns'
    /// where the file has vertices that no triangle references).
    fn node_name(&self, i: usize) -> String {
        format!("node {i}")
    }

    /// The grid, when the domain is a masked grid (enables geometric multigrid, [`crate::gmg`]).
    fn as_grid(&self) -> Option<&crate::grid::GridDomain> {
        None
    }

    /// The symmetric, negative semidefinite Laplacian `L` of the zero-Neumann squared Laplacian
    /// `Q_L = L^T M^-1 L` (paper eq. (22)), with `M` this domain's [`Discretization::mass_diagonal`]:
    /// the grid's 5-point graph Laplacian `K`, the mesh's cotangent Laplacian. It factors the
    /// `laplacian` smoothing system for [`crate::screened`]. `None` where the domain has none.
    fn laplacian(&self) -> Option<Result<crate::sparse::CsrMatrix>> {
        None
    }

    /// The unknowns whose rows of [`Discretization::laplacian`] the natural squared Laplacian
    /// keeps, `Q_Ln = L_i^T M_i^-1 L_i` (paper eq. (23)), ascending: grid nodes with all four
    /// neighbours in the domain, interior mesh vertices. `None` where the domain has no
    /// Laplacian.
    fn natural_rows(&self) -> Option<Vec<usize>> {
        None
    }

    /// 3D positions of the unknowns for unstructured domains (meshes): they span the affine
    /// near-null space of the aggregation multigrid ([`crate::amg`]). `None` by default.
    fn vertex_positions(&self) -> Option<Vec<[f64; 3]>> {
        None
    }
}
