//! What the demo solves on: built-in grid domains and data, PNG images, sample meshes.

use glatt::core::mesh::TriMesh;
use glatt::core::GridDomain;
use glatt::io::mesh::LoadedMesh;
use std::path::{Path, PathBuf};

/// The built-in grid domains (and a loaded image).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// A disk with three round holes (the default scene).
    DiskWithHoles,
    /// The Greek letter omega.
    Omega,
    /// An annulus.
    Annulus,
    /// A square.
    Square,
    /// The alpha channel of a loaded PNG.
    Image,
}

impl Shape {
    /// The built-in shapes.
    pub const BUILT_IN: [Shape; 4] = [Shape::DiskWithHoles, Shape::Omega, Shape::Annulus, Shape::Square];

    /// The label shown in the UI.
    pub fn label(self) -> &'static str {
        match self {
            Shape::DiskWithHoles => "disk with holes",
            Shape::Omega => "omega",
            Shape::Annulus => "annulus",
            Shape::Square => "square",
            Shape::Image => "PNG image",
        }
    }

    /// Whether the point `(x, y)` of the unit square (y pointing down) is inside.
    pub fn inside(self, x: f64, y: f64) -> bool {
        let r = (x - 0.5).hypot(y - 0.5);
        match self {
            Shape::DiskWithHoles => {
                const HOLES: [(f64, f64, f64); 3] = [(0.33, 0.42, 0.08), (0.64, 0.36, 0.07), (0.52, 0.68, 0.095)];
                r < 0.46 && HOLES.iter().all(|&(cx, cy, rh)| (x - cx).hypot(y - cy) > rh)
            }
            Shape::Omega => {
                // A thick ring open at the bottom, with two feet.
                let (cx, cy) = (0.5, 0.46);
                let rr = (x - cx).hypot(y - cy);
                let angle_from_down = (x - cx).atan2(y - cy).abs(); // 0 pointing down
                let ring = (0.24..0.38).contains(&rr) && angle_from_down > 0.55;
                let foot_y = (0.74..0.84).contains(&y);
                let left_foot = foot_y && (0.16..0.42).contains(&x);
                let right_foot = foot_y && (0.58..0.84).contains(&x);
                ring || left_foot || right_foot
            }
            Shape::Annulus => (0.2..0.46).contains(&r),
            Shape::Square => (0.1..=0.9).contains(&x) && (0.1..=0.9).contains(&y),
            Shape::Image => false,
        }
    }

    /// The grid domain of a built-in shape at `n x n` nodes on the unit square.
    pub fn domain(self, n: usize) -> glatt::Result<GridDomain> {
        let n = n.max(8);
        let h = 1.0 / (n - 1) as f64;
        GridDomain::from_fn(n, n, h, |x, y| self.inside(x, y))
    }
}

/// A small deterministic random number generator (xorshift64*), for reproducible noise.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let x = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (x >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// The smooth test function on the unit square.
pub fn smooth_function(x: f64, y: f64) -> f64 {
    (3.0 * x + 0.4).cos() * (2.5 * y + 0.5).sin() + 0.6 * (x - 0.5) * (y - 0.3)
}

/// Smooth function plus Gaussian noise of standard deviation `noise` at the nodes of `grid`
/// (positions scaled to the unit square).
pub fn grid_data(grid: &GridDomain, noise: f64, seed: u64) -> Vec<f64> {
    let scale = 1.0 / ((grid.rows().max(grid.cols()) - 1).max(1) as f64 * grid.spacing());
    let mut rng = Rng::new(seed);
    grid.positions()
        .iter()
        .map(|p| smooth_function(p[0] * scale, p[1] * scale) + noise * rng.normal())
        .collect()
}

/// A bundled sample mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleMesh {
    /// The name shown in the UI.
    pub name: &'static str,
    /// The file in `assets/meshes`.
    pub file: &'static str,
}

/// The bundled sample meshes, smallest first.
pub const SAMPLE_MESHES: [SampleMesh; 7] = [
    SampleMesh {
        name: "knight",
        file: "decimated-knight.off",
    },
    SampleMesh {
        name: "snail",
        file: "snail.obj",
    },
    SampleMesh {
        name: "bunny",
        file: "bunny.off",
    },
    SampleMesh {
        name: "bump domain",
        file: "bump-domain.obj",
    },
    SampleMesh {
        name: "two parts",
        file: "two-parts.glb",
    },
    SampleMesh {
        name: "beetle",
        file: "beetle.off",
    },
    SampleMesh {
        name: "face",
        file: "face.obj",
    },
];

/// The folder of the bundled meshes.
pub fn assets_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets").join("meshes")
}

/// A mesh ready for the demo: the validated mesh and what was loaded.
#[derive(Debug, Clone)]
pub struct MeshAsset {
    /// Where it came from (file name).
    pub name: String,
    /// The validated mesh.
    pub mesh: TriMesh,
    /// The file's vertices (for exporting on them).
    pub loaded: LoadedMesh,
}

/// Loads a mesh file (OBJ, OFF, glTF); the error is one line for the UI.
pub fn load_mesh_file(path: &Path) -> Result<MeshAsset, String> {
    let (mesh, loaded) = glatt::io::mesh::read_trimesh(path).map_err(|e| e.to_string())?;
    Ok(MeshAsset {
        name: path
            .file_name()
            .map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned()),
        mesh,
        loaded,
    })
}

/// Loads dropped bytes as a mesh (format by the name's extension).
pub fn load_mesh_bytes(name: &str, bytes: &[u8]) -> Result<MeshAsset, String> {
    let path = Path::new(name);
    let format = glatt::io::mesh::MeshFormat::from_path(path)
        .ok_or_else(|| format!("{name}: unknown mesh format (expected .obj, .off, .gltf or .glb)"))?;
    let loaded = glatt::io::mesh::parse_mesh(bytes, format, name, None).map_err(|e| e.to_string())?;
    let mesh = loaded.to_trimesh().map_err(|e| format!("{name}: {e}"))?;
    Ok(MeshAsset {
        name: name.to_owned(),
        mesh,
        loaded,
    })
}

/// Bounding-box centre and radius of points.
pub fn bounds(points: &[[f64; 3]]) -> ([f64; 3], f64) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    if points.is_empty() {
        return ([0.0; 3], 1.0);
    }
    let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0];
    let r = 0.5 * ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt();
    (c, if r > 0.0 { r } else { 1.0 })
}

/// A scalar field on a mesh: a smooth function of the position plus noise (relative to the
/// mesh size).
pub fn mesh_scalar_data(mesh: &TriMesh, noise: f64, seed: u64) -> Vec<f64> {
    let (c, r) = bounds(mesh.positions());
    let mut rng = Rng::new(seed);
    mesh.positions()
        .iter()
        .map(|p| {
            let q = [(p[0] - c[0]) / r, (p[1] - c[1]) / r, (p[2] - c[2]) / r];
            (3.0 * q[0]).sin() * (2.0 * q[1] + 0.3).cos() + 0.5 * q[2] + noise * rng.normal()
        })
        .collect()
}

/// Vertex positions with noise along the vertex normals (relative to the mesh size): the three
/// right-hand sides of fairing.
pub fn mesh_noisy_positions(mesh: &TriMesh, noise: f64, seed: u64) -> Vec<Vec<f64>> {
    let (_, r) = bounds(mesh.positions());
    let normals = vertex_normals(mesh.positions(), mesh.faces());
    let mut rng = Rng::new(seed);
    let amp = 0.02 * r * noise / 0.15;
    let mut xyz: Vec<Vec<f64>> = (0..3).map(|_| Vec::with_capacity(mesh.num_vertices())).collect();
    for (p, n) in mesh.positions().iter().zip(&normals) {
        let s = amp * rng.normal();
        for i in 0..3 {
            xyz[i].push(p[i] + s * n[i] as f64);
        }
    }
    xyz
}

/// Area-weighted unit vertex normals.
pub fn vertex_normals(positions: &[[f64; 3]], faces: &[[usize; 3]]) -> Vec<[f32; 3]> {
    let mut acc = vec![[0.0f64; 3]; positions.len()];
    for f in faces {
        let (a, b, c) = (positions[f[0]], positions[f[1]], positions[f[2]]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        for &i in f {
            for k in 0..3 {
                acc[i][k] += n[k];
            }
        }
    }
    acc.iter()
        .map(|n| {
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if l > 0.0 {
                [(n[0] / l) as f32, (n[1] / l) as f32, (n[2] / l) as f32]
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect()
}
