//! Mesh validation: what makes a mesh unusable ([`MeshDefect`], rejected) and what only deserves
//! a word to the user ([`MeshWarning`]).

use super::topology::Topology;
use super::UNREFERENCED;
use crate::error::GlattError;
use std::fmt;
use thiserror::Error;

/// Triangles whose smallest angle is below this many degrees are reported as slivers.
pub const SLIVER_ANGLE_DEGREES: f64 = 5.0;

/// A face whose smallest angle has a sine below this is numerically degenerate and rejected as
/// zero-area: the law of cosines behind the Voronoi mass loses relative accuracy like
/// `eps / θ²`, so near `θ ≈ 1e-8` the mass of a corner can come out zero or negative. At `1e-7`
/// radians (6e-6 degrees) the error is still below a few percent; no mesh means such a needle.
const DEGENERATE_SIN: f64 = 1e-7;

/// Why a mesh is rejected. Indices are those of the input (file) numbering.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MeshDefect {
    /// No faces (and so no unknowns).
    #[error("the mesh is empty ({vertices} vertices, no faces)")]
    Empty {
        /// Number of vertices given.
        vertices: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("coordinate {axis} of vertex {vertex} is not finite ({value})")]
    NonFiniteCoordinate {
        /// The vertex.
        vertex: usize,
        /// `x`, `y` or `z`.
        axis: char,
        /// The offending value.
        value: f64,
    },
    /// A face refers to a vertex that does not exist.
    #[error("face {face} refers to vertex {index}, but the mesh has {num_vertices} vertices")]
    IndexOutOfRange {
        /// The face.
        face: usize,
        /// The offending index.
        index: usize,
        /// Number of vertices.
        num_vertices: usize,
    },
    /// A face uses the same vertex twice.
    #[error("face {face} uses vertex {index} twice")]
    RepeatedIndex {
        /// The face.
        face: usize,
        /// The repeated vertex.
        index: usize,
    },
    /// A face has (numerically) zero area: its corners are collinear or coincide, or it is a
    /// needle with an angle below 1e-7 radians, beyond what f64 formulas for it can resolve.
    #[error("face {face} (vertices {a}, {b}, {c}) has zero area (or an angle below 1e-7 radians)")]
    ZeroArea {
        /// The face.
        face: usize,
        /// Its first corner.
        a: usize,
        /// Its second corner.
        b: usize,
        /// Its third corner.
        c: usize,
    },
    /// The edge lengths or the area of a face overflow f64.
    #[error("face {face} is too large: its edge lengths or area are not finite in f64")]
    NonFiniteGeometry {
        /// The face.
        face: usize,
    },
    /// An edge has more than two faces.
    #[error("edge ({a}, {b}) is non-manifold: it has {faces} faces (at most 2 allowed)")]
    NonManifoldEdge {
        /// One end of the edge.
        a: usize,
        /// The other end.
        b: usize,
        /// How many faces share it.
        faces: u32,
    },
}

impl From<MeshDefect> for GlattError {
    fn from(d: MeshDefect) -> Self {
        match d {
            MeshDefect::Empty { .. } => GlattError::EmptyDomain(d.to_string()),
            MeshDefect::NonFiniteCoordinate { vertex, axis, value } => GlattError::NonFinite {
                what: format!("{axis} coordinate of vertex"),
                index: vertex,
                value,
            },
            other => GlattError::InvalidMesh(other.to_string()),
        }
    }
}

/// Something worth telling the user about a mesh that is nevertheless accepted.
#[derive(Debug, Clone, PartialEq)]
pub enum MeshWarning {
    /// Vertices that no face uses: kept in the numbering, left out of the linear system.
    UnreferencedVertices {
        /// How many.
        count: usize,
        /// The first few (at most 10), file numbering.
        first: Vec<usize>,
    },
    /// Triangles with an angle below [`SLIVER_ANGLE_DEGREES`]: accepted, but they make the
    /// operators badly conditioned.
    SliverTriangles {
        /// How many.
        count: usize,
        /// The face with the smallest angle.
        worst_face: usize,
        /// Its smallest angle, in degrees.
        min_angle_degrees: f64,
    },
    /// Vertices where separate fans of triangles meet that share no edge there (a "bowtie"):
    /// every edge is manifold, but the surface is pinched at the vertex. Accepted (the operators
    /// are well defined), but the fans are coupled through that one vertex only, and where it
    /// lies on the boundary, the boundary passes through it more than once.
    NonManifoldVertices {
        /// How many.
        count: usize,
        /// The first few (at most 10), file numbering.
        first: Vec<usize>,
    },
}

impl fmt::Display for MeshWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MeshWarning::UnreferencedVertices { count, first } => {
                let list: Vec<String> = first.iter().map(|v| v.to_string()).collect();
                write!(
                    f,
                    "{count} vertices are not used by any face and are left out of the system (first: {}{})",
                    list.join(", "),
                    if *count > first.len() { ", ..." } else { "" }
                )
            }
            MeshWarning::NonManifoldVertices { count, first } => {
                let list: Vec<String> = first.iter().map(|v| v.to_string()).collect();
                write!(
                    f,
                    "{count} vertices are non-manifold: separate fans of triangles meet there without a \
                     shared edge (first: {}{})",
                    list.join(", "),
                    if *count > first.len() { ", ..." } else { "" }
                )
            }
            MeshWarning::SliverTriangles {
                count,
                worst_face,
                min_angle_degrees,
            } => write!(
                f,
                "{count} sliver triangles with an angle below {SLIVER_ANGLE_DEGREES} degrees \
                 (smallest: {min_angle_degrees:.3} degrees in face {worst_face})"
            ),
        }
    }
}

fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm2(a: &[f64; 3]) -> f64 {
    a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
}

fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Kahan's stable Heron formula for twice the area from the three edge lengths (libigl
/// `doublearea(l)`): with `a >= b >= c`, `2 A = 1/2 sqrt((a+(b+c))(c-(a-b))(c+(a-b))(a+(b-c)))`.
pub(crate) fn kahan_double_area(l: [f64; 3]) -> f64 {
    let mut s = l;
    s.sort_unstable_by(|x, y| y.total_cmp(x));
    let [a, b, c] = s;
    let arg = (a + (b + c)) * (c - (a - b)) * (c + (a - b)) * (a + (b - c));
    2.0 * 0.25 * arg.sqrt()
}

type Checked = (Vec<usize>, Vec<usize>, Topology, Vec<MeshWarning>);

/// Validates and returns `(referenced, file_to_system, topology in system numbering, warnings)`.
pub(crate) fn check(positions: &[[f64; 3]], faces: &[[usize; 3]]) -> Result<Checked, MeshDefect> {
    if faces.is_empty() {
        return Err(MeshDefect::Empty {
            vertices: positions.len(),
        });
    }
    for (v, p) in positions.iter().enumerate() {
        for (k, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
            if !p[k].is_finite() {
                return Err(MeshDefect::NonFiniteCoordinate {
                    vertex: v,
                    axis,
                    value: p[k],
                });
            }
        }
    }
    let n = positions.len();
    for (fi, f) in faces.iter().enumerate() {
        for &i in f {
            if i >= n {
                return Err(MeshDefect::IndexOutOfRange {
                    face: fi,
                    index: i,
                    num_vertices: n,
                });
            }
        }
        if f[0] == f[1] || f[0] == f[2] {
            return Err(MeshDefect::RepeatedIndex { face: fi, index: f[0] });
        }
        if f[1] == f[2] {
            return Err(MeshDefect::RepeatedIndex { face: fi, index: f[1] });
        }
    }
    let sliver_sin = SLIVER_ANGLE_DEGREES.to_radians().sin();
    let mut slivers = 0usize;
    let mut worst = (usize::MAX, f64::INFINITY);
    for (fi, f) in faces.iter().enumerate() {
        let (p0, p1, p2) = (&positions[f[0]], &positions[f[1]], &positions[f[2]]);
        let l2 = [norm2(&sub(p1, p2)), norm2(&sub(p2, p0)), norm2(&sub(p0, p1))];
        let dbl = norm2(&cross(&sub(p1, p0), &sub(p2, p0))).sqrt();
        if !(l2.iter().all(|x| x.is_finite()) && dbl.is_finite()) {
            return Err(MeshDefect::NonFiniteGeometry { face: fi });
        }
        let l = [l2[0].sqrt(), l2[1].sqrt(), l2[2].sqrt()];
        let kahan = kahan_double_area(l);
        // Smallest angle: between the two longest edges, sin = 2A / (l_i l_j).
        let mut s = l;
        s.sort_unstable_by(|x, y| y.total_cmp(x));
        let sin_min = (dbl / (s[0] * s[1])).min(1.0);
        if sin_min.is_nan() || sin_min < DEGENERATE_SIN || kahan.is_nan() || kahan <= 0.0 {
            return Err(MeshDefect::ZeroArea {
                face: fi,
                a: f[0],
                b: f[1],
                c: f[2],
            });
        }
        if sin_min < sliver_sin {
            slivers += 1;
        }
        if sin_min < worst.1 {
            worst = (fi, sin_min);
        }
    }
    let mut file_to_system = vec![UNREFERENCED; n];
    for f in faces {
        for &i in f {
            file_to_system[i] = 0;
        }
    }
    let mut referenced = Vec::with_capacity(n);
    for (i, s) in file_to_system.iter_mut().enumerate() {
        if *s != UNREFERENCED {
            *s = referenced.len();
            referenced.push(i);
        }
    }
    let sys_faces: Vec<[usize; 3]> = faces
        .iter()
        .map(|f| [file_to_system[f[0]], file_to_system[f[1]], file_to_system[f[2]]])
        .collect();
    let topo = Topology::build(referenced.len(), &sys_faces);
    if let Some((a, b, count)) = topo.first_nonmanifold_edge() {
        return Err(MeshDefect::NonManifoldEdge {
            a: referenced[a],
            b: referenced[b],
            faces: count,
        });
    }
    let mut warnings = Vec::new();
    let unreferenced = n - referenced.len();
    if unreferenced > 0 {
        let first = (0..n).filter(|&i| file_to_system[i] == UNREFERENCED).take(10).collect();
        warnings.push(MeshWarning::UnreferencedVertices {
            count: unreferenced,
            first,
        });
    }
    let pinched = topo.pinched_vertices();
    if !pinched.is_empty() {
        warnings.push(MeshWarning::NonManifoldVertices {
            count: pinched.len(),
            first: pinched.iter().take(10).map(|&v| referenced[v]).collect(),
        });
    }
    if slivers > 0 {
        warnings.push(MeshWarning::SliverTriangles {
            count: slivers,
            worst_face: worst.0,
            min_angle_degrees: worst.1.asin().to_degrees(),
        });
    }
    Ok((referenced, file_to_system, topo, warnings))
}
