//! Triangle meshes in and out: OBJ, OFF and glTF 2.0 (`.gltf`, `.glb`) readers, and a glTF/GLB
//! writer that stores a per-vertex result as `COLOR_0` (a perceptual colour map with isolines)
//! and as the custom attribute `_VALUE`.
//!
//! Loading gives a [`LoadedMesh`]: positions, triangles and a vertex map from the file's own
//! vertices to the mesh's vertices. OBJ and OFF keep the file's vertex order (the map is the
//! identity); glTF vertices are welded by exact position, because exporters split vertices at UV
//! and normal seams and unwelded seams would be false boundaries. [`LoadedMesh::to_trimesh`]
//! builds the validated [`TriMesh`] (planar when all `z` agree).
//!
//! ```no_run
//! use glatt_io::mesh::{load_mesh, write_glb, GlbOptions};
//! let loaded = load_mesh("assets/meshes/face.obj".as_ref())?;
//! let mesh = loaded.to_trimesh()?;
//! let u = vec![0.0; mesh.num_vertices()]; // a result on the unknowns
//! let on_vertices = mesh.expand(&u, f64::NAN)?; // onto the loaded vertices
//! write_glb("out.glb".as_ref(), &loaded.positions, &loaded.faces, &on_vertices, &GlbOptions::default())?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod colormap;
mod gltf;
mod obj;
mod off;
mod write_gltf;

pub use self::gltf::parse_gltf;
pub use colormap::{isoline_darkening, srgb_to_linear, value_colors, viridis};
pub use obj::parse_obj;
pub use off::parse_off;
pub use write_gltf::{glb_bytes, gltf_json, write_glb, write_gltf_or_glb, GlbOptions};

use glatt_core::{GlattError, TriMesh};
use std::collections::HashMap;
use std::path::Path;
use thiserror::Error;

/// Everything that can go wrong reading or writing a mesh file. Messages start with the path.
#[derive(Debug, Error)]
pub enum MeshIoError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A syntax error in an OBJ or OFF file, with its 1-based line.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The line.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A malformed or unusable glTF file.
    #[error("{path}: {message}")]
    Gltf {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A glTF primitive that is not made of triangles (points, lines).
    #[error("{path}: mesh {mesh} primitive {primitive} has mode {mode}; only triangles, triangle strips and fans are supported")]
    UnsupportedPrimitive {
        /// The file.
        path: String,
        /// The glTF mesh index.
        mesh: usize,
        /// The primitive index within the mesh.
        primitive: usize,
        /// The glTF mode name (`POINTS`, `LINES`, ...).
        mode: String,
    },
    /// The extension is none of `.obj`, `.off`, `.gltf`, `.glb`.
    #[error("{path}: unknown mesh format (expected .obj, .off, .gltf or .glb)")]
    UnknownFormat {
        /// The file.
        path: String,
    },
    /// The file parsed but the mesh is invalid (see [`glatt_core::MeshDefect`]).
    #[error("{path}: {source}")]
    InvalidMesh {
        /// The file.
        path: String,
        /// The validation error.
        source: GlattError,
    },
    /// Values and mesh do not fit together for writing.
    #[error("{0}")]
    Invalid(String),
}

impl From<MeshIoError> for GlattError {
    fn from(e: MeshIoError) -> Self {
        match e {
            MeshIoError::InvalidMesh { source, .. } => source,
            other => GlattError::InvalidInput(other.to_string()),
        }
    }
}

/// The file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// Wavefront `.obj`.
    Obj,
    /// Object File Format `.off`.
    Off,
    /// glTF 2.0 JSON `.gltf`.
    Gltf,
    /// glTF 2.0 binary `.glb`.
    Glb,
}

impl MeshFormat {
    /// The format of a path, by extension (case-insensitive).
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "obj" => Some(Self::Obj),
            "off" => Some(Self::Off),
            "gltf" => Some(Self::Gltf),
            "glb" => Some(Self::Glb),
            _ => None,
        }
    }
}

/// Where a range of source vertices of a glTF file came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourcePrimitive {
    /// The node that instantiated the mesh.
    pub node: usize,
    /// The glTF mesh.
    pub mesh: usize,
    /// The primitive within the mesh.
    pub primitive: usize,
    /// Index of the primitive's first vertex in [`LoadedMesh::vertex_map`].
    pub first_vertex: usize,
    /// Number of vertices of the primitive.
    pub num_vertices: usize,
}

/// A mesh as read from a file, before validation.
#[derive(Debug, Clone)]
pub struct LoadedMesh {
    /// Vertex positions (welded for glTF; in file order for OBJ / OFF).
    pub positions: Vec<[f64; 3]>,
    /// Triangles, indices into `positions`.
    pub faces: Vec<[usize; 3]>,
    /// For every vertex of the file (glTF: the vertices of all primitives in scene order, see
    /// `sources`) the index of its vertex in `positions`.
    pub vertex_map: Vec<usize>,
    /// glTF only: the primitives the source vertices came from, in order.
    pub sources: Vec<SourcePrimitive>,
    /// The format read.
    pub format: MeshFormat,
    /// Things the loader did that the user should know (dropped degenerate triangles).
    pub warnings: Vec<String>,
}

impl LoadedMesh {
    /// A mesh whose vertices are the file's own (OBJ, OFF).
    pub(crate) fn unwelded(positions: Vec<[f64; 3]>, faces: Vec<[usize; 3]>, format: MeshFormat) -> Self {
        let vertex_map = (0..positions.len()).collect();
        Self {
            positions,
            faces,
            vertex_map,
            sources: Vec::new(),
            format,
            warnings: Vec::new(),
        }
    }

    /// Welds vertices with bitwise equal positions (`-0.0` equals `0.0`), keeping the first
    /// occurrence's order, and drops triangles that welding made degenerate (two equal corners).
    pub(crate) fn welded(
        source_positions: Vec<[f64; 3]>,
        source_faces: Vec<[usize; 3]>,
        format: MeshFormat,
        sources: Vec<SourcePrimitive>,
    ) -> Self {
        let key = |p: &[f64; 3]| [(p[0] + 0.0).to_bits(), (p[1] + 0.0).to_bits(), (p[2] + 0.0).to_bits()];
        let mut index: HashMap<[u64; 3], usize> = HashMap::with_capacity(source_positions.len());
        let mut positions = Vec::new();
        let vertex_map: Vec<usize> = source_positions
            .iter()
            .map(|p| {
                *index.entry(key(p)).or_insert_with(|| {
                    positions.push(*p);
                    positions.len() - 1
                })
            })
            .collect();
        let mut faces = Vec::with_capacity(source_faces.len());
        let mut dropped = 0usize;
        for f in &source_faces {
            let w = [vertex_map[f[0]], vertex_map[f[1]], vertex_map[f[2]]];
            if w[0] == w[1] || w[1] == w[2] || w[0] == w[2] {
                dropped += 1;
            } else {
                faces.push(w);
            }
        }
        let mut warnings = Vec::new();
        if dropped > 0 {
            warnings.push(format!(
                "{dropped} degenerate triangles (two corners at the same position) were dropped"
            ));
        }
        Self {
            positions,
            faces,
            vertex_map,
            sources,
            format,
            warnings,
        }
    }

    /// Whether every `z` coordinate is the same: the mesh is then planar (`z` dropped).
    pub fn is_planar(&self) -> bool {
        TriMesh::is_planar_xyz(&self.positions)
    }

    /// The validated mesh ([`TriMesh::from_xyz`]: planar when all `z` agree). Its "file
    /// vertices" are `positions`; map results back with [`TriMesh::expand`] and then
    /// [`LoadedMesh::source_values`].
    pub fn to_trimesh(&self) -> Result<TriMesh, MeshIoError> {
        TriMesh::from_xyz(&self.positions, &self.faces).map_err(|source| MeshIoError::InvalidMesh {
            path: String::new(),
            source,
        })
    }

    /// Values on `positions` carried to every vertex of the file (through `vertex_map`).
    pub fn source_values(&self, values: &[f64]) -> Result<Vec<f64>, MeshIoError> {
        if values.len() != self.positions.len() {
            return Err(MeshIoError::Invalid(format!(
                "{} values for a mesh of {} vertices",
                values.len(),
                self.positions.len()
            )));
        }
        Ok(self.vertex_map.iter().map(|&w| values[w]).collect())
    }
}

/// Parses mesh bytes of a known format; `name` prefixes error messages and `base` resolves
/// external glTF buffers.
pub fn parse_mesh(
    bytes: &[u8],
    format: MeshFormat,
    name: &str,
    base: Option<&Path>,
) -> Result<LoadedMesh, MeshIoError> {
    match format {
        MeshFormat::Obj => parse_obj(bytes, name),
        MeshFormat::Off => parse_off(bytes, name),
        MeshFormat::Gltf | MeshFormat::Glb => parse_gltf(bytes, name, base),
    }
}

/// Reads a `.obj`, `.off`, `.gltf` or `.glb` file (format by extension).
pub fn load_mesh(path: &Path) -> Result<LoadedMesh, MeshIoError> {
    let name = path.display().to_string();
    let format = MeshFormat::from_path(path).ok_or_else(|| MeshIoError::UnknownFormat { path: name.clone() })?;
    let bytes = std::fs::read(path).map_err(|source| MeshIoError::Io {
        path: name.clone(),
        source,
    })?;
    parse_mesh(&bytes, format, &name, path.parent())
}

/// Reads a mesh file and validates it: the [`TriMesh`] and the [`LoadedMesh`] it came from
/// (positions, faces, vertex map for writing results back).
pub fn read_trimesh(path: &Path) -> Result<(TriMesh, LoadedMesh), MeshIoError> {
    let loaded = load_mesh(path)?;
    let mesh = loaded.to_trimesh().map_err(|e| match e {
        MeshIoError::InvalidMesh { source, .. } => MeshIoError::InvalidMesh {
            path: path.display().to_string(),
            source,
        },
        other => other,
    })?;
    Ok((mesh, loaded))
}
