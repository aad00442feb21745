//! Triangle meshes and their mixed finite-element operators (paper section 5.2, Appendix B, and
//! the "naive extension" to surfaces in 3D of section 5.3).
//!
//! A [`TriMesh`] holds planar (2D) or surface (3D) positions and triangles. It is validated on
//! construction (see [`MeshDefect`] for what is rejected and [`MeshWarning`] for what is only
//! reported) and keeps the file's vertex numbering: vertices that no face references are left out
//! of the linear system (they would make it singular) and [`TriMesh::expand`] /
//! [`TriMesh::restrict`] map values between the system's unknowns and the file's vertices.
//!
//! The operators carry libigl's names and match libigl 2.6.3 to rounding:
//! [`TriMesh::grad`], [`TriMesh::doublearea`], [`TriMesh::massmatrix`], [`TriMesh::cotmatrix`],
//! [`TriMesh::fem_hessian`], [`TriMesh::hessian_energy`], [`TriMesh::laplacian_energy_neumann`]
//! and [`TriMesh::laplacian_energy_natural`]. All of them are expressed in the system numbering
//! (`n = num_vertices()` unknowns, the referenced vertices in file order).

mod fem;
mod topology;
mod validate;

pub use validate::{MeshDefect, MeshWarning, SLIVER_ANGLE_DEGREES};

use crate::energy::{Discretization, Energy};
use crate::error::{GlattError, Result};
use crate::sparse::CsrMatrix;
use topology::Topology;

/// Marker for an unreferenced file vertex in the file-to-system map.
const UNREFERENCED: usize = usize::MAX;

/// Which lumped mass matrix [`TriMesh::massmatrix`] assembles (libigl `MassMatrixType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum MassType {
    /// Voronoi areas (Meyer et al. 2003), with libigl's rule for obtuse triangles: the corner at
    /// the obtuse angle receives half of the triangle's area, the other two a quarter each.
    /// libigl `MASSMATRIX_TYPE_VORONOI`; the `M` of every energy here.
    #[default]
    Voronoi,
    /// One third of every incident triangle's area (libigl `MASSMATRIX_TYPE_BARYCENTRIC`).
    Barycentric,
}

/// A validated triangle mesh in the plane (`dim = 2`) or in space (`dim = 3`).
///
/// Positions are stored as `[x, y, z]` with `z = 0` for planar meshes. Faces and all operators
/// use the *system numbering*: the referenced vertices, in the order of the file.
#[derive(Debug, Clone)]
pub struct TriMesh {
    dim: usize,
    /// Positions of the system vertices.
    positions: Vec<[f64; 3]>,
    /// Faces in system numbering, in file order.
    faces: Vec<[usize; 3]>,
    /// For every system vertex its file index.
    referenced: Vec<usize>,
    /// For every file vertex its system index or [`UNREFERENCED`].
    file_to_system: Vec<usize>,
    topo: Topology,
    warnings: Vec<MeshWarning>,
}

impl TriMesh {
    /// A planar mesh from 2D positions and triangles (indices into `positions`).
    ///
    /// Errors ([`GlattError::InvalidMesh`], [`GlattError::NonFinite`], [`GlattError::EmptyDomain`])
    /// on any [`MeshDefect`]; sliver triangles and unreferenced vertices are only reported in
    /// [`TriMesh::warnings`].
    pub fn new_planar(positions: &[[f64; 2]], faces: &[[usize; 3]]) -> Result<Self> {
        let p3: Vec<[f64; 3]> = positions.iter().map(|p| [p[0], p[1], 0.0]).collect();
        Self::build(2, p3, faces)
    }

    /// A surface mesh in 3D from positions and triangles (indices into `positions`), using the
    /// paper's naive extension of the mixed finite elements to surfaces (section 5.3).
    ///
    /// Errors as [`TriMesh::new_planar`].
    pub fn new_surface(positions: &[[f64; 3]], faces: &[[usize; 3]]) -> Result<Self> {
        Self::build(3, positions.to_vec(), faces)
    }

    /// A mesh from 3D positions that is planar when every `z` coordinate is the same (for example
    /// all 0: the `z` coordinate is then dropped) and a surface otherwise. This is the rule the
    /// file loaders apply.
    pub fn from_xyz(positions: &[[f64; 3]], faces: &[[usize; 3]]) -> Result<Self> {
        if Self::is_planar_xyz(positions) {
            let p2: Vec<[f64; 2]> = positions.iter().map(|p| [p[0], p[1]]).collect();
            Self::new_planar(&p2, faces)
        } else {
            Self::new_surface(positions, faces)
        }
    }

    /// Whether all `z` coordinates are equal (bitwise the same value), the planarity rule of
    /// [`TriMesh::from_xyz`]. An empty list counts as planar.
    pub fn is_planar_xyz(positions: &[[f64; 3]]) -> bool {
        positions
            .first()
            .is_none_or(|p0| positions.iter().all(|p| p[2] == p0[2]))
    }

    /// Checks positions and faces without building a mesh: the first defect found (in the order
    /// empty mesh, non-finite coordinates, bad indices, repeated indices, zero-area faces,
    /// non-manifold edges), or the warnings a mesh built from them would carry.
    pub fn validate(positions: &[[f64; 3]], faces: &[[usize; 3]]) -> std::result::Result<Vec<MeshWarning>, MeshDefect> {
        let (_, _, _, warnings) = validate::check(positions, faces)?;
        Ok(warnings)
    }

    fn build(dim: usize, file_positions: Vec<[f64; 3]>, faces: &[[usize; 3]]) -> Result<Self> {
        let (referenced, file_to_system, topo, warnings) = validate::check(&file_positions, faces)?;
        let positions = referenced.iter().map(|&i| file_positions[i]).collect();
        let faces = faces
            .iter()
            .map(|f| [file_to_system[f[0]], file_to_system[f[1]], file_to_system[f[2]]])
            .collect();
        Ok(Self {
            dim,
            positions,
            faces,
            referenced,
            file_to_system,
            topo,
            warnings,
        })
    }

    /// 2 for planar meshes, 3 for surfaces.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Whether the mesh is planar (`dim() == 2`).
    pub fn is_planar(&self) -> bool {
        self.dim == 2
    }

    /// Number of system vertices `n` (the referenced vertices): the size of every operator.
    pub fn num_vertices(&self) -> usize {
        self.positions.len()
    }

    /// Number of faces `m`.
    pub fn num_faces(&self) -> usize {
        self.faces.len()
    }

    /// Number of vertices of the input, referenced or not.
    pub fn num_file_vertices(&self) -> usize {
        self.file_to_system.len()
    }

    /// Positions of the system vertices (`z = 0` on planar meshes).
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.positions
    }

    /// Faces in system numbering.
    pub fn faces(&self) -> &[[usize; 3]] {
        &self.faces
    }

    /// For every system vertex (unknown) its index in the input: the map from unknowns back to
    /// file vertices. The identity when every vertex is referenced.
    pub fn referenced_vertices(&self) -> &[usize] {
        &self.referenced
    }

    /// The input vertices that no face references (kept in the numbering, left out of the system).
    pub fn unreferenced_vertices(&self) -> Vec<usize> {
        (0..self.file_to_system.len())
            .filter(|&i| self.file_to_system[i] == UNREFERENCED)
            .collect()
    }

    /// The system index of input vertex `file_vertex`, `None` when it is unreferenced or out of range.
    pub fn system_index(&self, file_vertex: usize) -> Option<usize> {
        self.file_to_system
            .get(file_vertex)
            .copied()
            .filter(|&s| s != UNREFERENCED)
    }

    /// Maps values on the unknowns (length [`TriMesh::num_vertices`]) to values on the input's
    /// vertices (length [`TriMesh::num_file_vertices`]), writing `fill` at unreferenced vertices.
    pub fn expand(&self, values: &[f64], fill: f64) -> Result<Vec<f64>> {
        if values.len() != self.num_vertices() {
            return Err(GlattError::LengthMismatch {
                what: "values on the mesh unknowns".into(),
                expected: self.num_vertices(),
                got: values.len(),
            });
        }
        Ok(self
            .file_to_system
            .iter()
            .map(|&s| if s == UNREFERENCED { fill } else { values[s] })
            .collect())
    }

    /// Maps values on the input's vertices (length [`TriMesh::num_file_vertices`]) to the
    /// unknowns, dropping unreferenced vertices. Values already of length
    /// [`TriMesh::num_vertices`] are not accepted here: call it only with per-file-vertex data.
    pub fn restrict(&self, file_values: &[f64]) -> Result<Vec<f64>> {
        if file_values.len() != self.num_file_vertices() {
            return Err(GlattError::LengthMismatch {
                what: "values on the mesh file's vertices".into(),
                expected: self.num_file_vertices(),
                got: file_values.len(),
            });
        }
        Ok(self.referenced.iter().map(|&i| file_values[i]).collect())
    }

    /// What was found but not rejected: unreferenced vertices, sliver triangles.
    pub fn warnings(&self) -> &[MeshWarning] {
        &self.warnings
    }

    /// Whether system vertex `v` lies on the boundary: on an edge that has exactly one face.
    pub fn is_boundary_vertex(&self, v: usize) -> bool {
        self.topo.boundary.get(v).copied().unwrap_or(false)
    }

    /// Per system vertex: on the boundary or not.
    pub fn boundary_mask(&self) -> &[bool] {
        &self.topo.boundary
    }

    /// The boundary vertices (system numbering, increasing).
    pub fn boundary_vertices(&self) -> Vec<usize> {
        (0..self.num_vertices()).filter(|&v| self.topo.boundary[v]).collect()
    }

    /// The interior vertices `i` of the paper (system numbering, increasing).
    pub fn interior_vertices(&self) -> Vec<usize> {
        (0..self.num_vertices()).filter(|&v| !self.topo.boundary[v]).collect()
    }

    /// The boundary edges `[a, b]` with `a < b` (system numbering), each on exactly one face.
    pub fn boundary_edges(&self) -> Vec<[usize; 2]> {
        self.topo.boundary_edges()
    }

    /// The connected pieces of the boundary: boundary vertices grouped by connectivity along
    /// boundary edges (each list increasing; lists ordered by their smallest vertex). A disc has
    /// one, an annulus two, a closed surface none. `laplacian-natural` interpolation needs fixed
    /// values on each of them.
    pub fn boundary_components(&self) -> Vec<Vec<usize>> {
        self.topo.boundary_components()
    }

    /// Number of connected components (vertices joined by faces).
    pub fn num_components(&self) -> usize {
        self.topo.num_components
    }

    /// For every system vertex its connected component, numbered from 0 in order of first appearance.
    pub fn component_labels(&self) -> &[usize] {
        &self.topo.component
    }

    /// The vertex adjacency (1-ring including the vertex itself) as CSR arrays `(row_ptr, cols)`:
    /// the sparsity pattern of [`TriMesh::cotmatrix`].
    pub fn adjacency(&self) -> (&[usize], &[usize]) {
        (&self.topo.adj_ptr, &self.topo.adj_cols)
    }
}

impl Discretization for TriMesh {
    fn num_unknowns(&self) -> usize {
        self.num_vertices()
    }

    /// The Voronoi lumped mass (libigl `massmatrix(V, F, VORONOI)`).
    fn mass_diagonal(&self) -> Vec<f64> {
        self.lumped_mass(MassType::Voronoi)
    }

    fn energy_matrix(&self, energy: Energy) -> Result<CsrMatrix> {
        match energy {
            Energy::Hessian => self.hessian_energy(),
            Energy::Laplacian => self.laplacian_energy_neumann(),
            Energy::LaplacianNatural => self.laplacian_energy_natural(),
        }
    }

    fn laplacian(&self) -> Option<Result<CsrMatrix>> {
        Some(self.cotmatrix())
    }

    fn natural_rows(&self) -> Option<Vec<usize>> {
        Some(self.interior_vertices())
    }

    fn vertex_positions(&self) -> Option<Vec<[f64; 3]>> {
        Some(self.positions().to_vec())
    }

    fn planar_positions(&self) -> Option<Vec<[f64; 2]>> {
        (self.dim == 2).then(|| self.positions.iter().map(|p| [p[0], p[1]]).collect())
    }

    fn node_name(&self, i: usize) -> String {
        match self.referenced.get(i) {
            Some(&f) if f != i => format!("vertex {f} (unknown {i})"),
            _ => format!("vertex {i}"),
        }
    }

    fn describe(&self) -> String {
        let kind = if self.dim == 2 { "planar" } else { "surface" };
        format!(
            "{kind} triangle mesh ({} vertices, {} faces)",
            self.num_vertices(),
            self.num_faces()
        )
    }
}
