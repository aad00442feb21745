//! Test helpers shared by the `mesh_*` integration tests: minimal readers for the fixture
//! formats (Matrix Market, one-number-per-line text, OFF, OBJ). glatt-core must not depend on
//! glatt-io, so these are deliberately small and strict; the real loaders live in glatt-io.
#![allow(dead_code)]

use glatt_core::{CsrMatrix, TriMesh};
use std::path::PathBuf;

/// The repository root (two levels above this crate).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A file of `tests/data/`.
pub fn data(name: &str) -> PathBuf {
    repo_root().join("tests/data").join(name)
}

/// A mesh of `assets/meshes/`.
pub fn mesh_path(name: &str) -> PathBuf {
    repo_root().join("assets/meshes").join(name)
}

/// Reads a Matrix Market `coordinate real general|symmetric` file.
pub fn read_mtx(name: &str) -> CsrMatrix {
    let path = data(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().expect("header line").to_ascii_lowercase();
    assert!(
        header.starts_with("%%matrixmarket matrix coordinate real"),
        "header {header}"
    );
    let symmetric = header.contains("symmetric");
    let mut size: Option<(usize, usize, usize)> = None;
    let mut triplets = Vec::new();
    for line in lines {
        let line = line.trim();
        if line.is_empty() || line.starts_with('%') {
            continue;
        }
        let tok: Vec<&str> = line.split_whitespace().collect();
        if size.is_none() {
            let p = |k: usize| tok[k].parse::<usize>().expect("size");
            size = Some((p(0), p(1), p(2)));
            triplets.reserve(p(2) * if symmetric { 2 } else { 1 });
            continue;
        }
        let i: usize = tok[0].parse().expect("row");
        let j: usize = tok[1].parse().expect("col");
        let v: f64 = tok[2].parse().expect("value");
        triplets.push((i - 1, j - 1, v));
        if symmetric && i != j {
            triplets.push((j - 1, i - 1, v));
        }
    }
    let (r, c, nnz) = size.expect("size line");
    let stored = if symmetric {
        triplets.iter().filter(|t| t.0 >= t.1).count()
    } else {
        triplets.len()
    };
    assert_eq!(stored, nnz, "entry count of {name}");
    CsrMatrix::from_triplets(r, c, &triplets).expect("valid mtx")
}

/// Reads one number per line.
pub fn read_values(name: &str) -> Vec<f64> {
    let path = data(name);
    std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.trim().parse::<f64>().expect("number"))
        .collect()
}

/// Reads the positions and triangles of an OFF or OBJ test mesh (triangles only).
pub fn read_mesh_raw(name: &str) -> (Vec<[f64; 3]>, Vec<[usize; 3]>) {
    let path = mesh_path(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let mut v = Vec::new();
    let mut f = Vec::new();
    if name.ends_with(".off") {
        let mut tok = text
            .lines()
            .map(|l| l.split('#').next().unwrap_or(""))
            .flat_map(|l| l.split_whitespace());
        assert_eq!(tok.next(), Some("OFF"));
        let mut num = || tok.next().expect("token").to_string();
        let nv: usize = num().parse().expect("nv");
        let nf: usize = num().parse().expect("nf");
        let _ne = num();
        for _ in 0..nv {
            let p: Vec<f64> = (0..3).map(|_| num().parse().expect("coordinate")).collect();
            v.push([p[0], p[1], p[2]]);
        }
        for _ in 0..nf {
            let k: usize = num().parse().expect("count");
            assert_eq!(k, 3, "triangles only");
            let t: Vec<usize> = (0..3).map(|_| num().parse().expect("index")).collect();
            f.push([t[0], t[1], t[2]]);
        }
    } else {
        for line in text.lines() {
            let mut it = line.split_whitespace();
            match it.next() {
                Some("v") => {
                    let p: Vec<f64> = it.take(3).map(|s| s.parse().expect("coordinate")).collect();
                    v.push([p[0], p[1], p[2]]);
                }
                Some("f") => {
                    let t: Vec<usize> = it
                        .map(|s| s.split('/').next().expect("index").parse::<usize>().expect("index") - 1)
                        .collect();
                    assert_eq!(t.len(), 3, "triangles only");
                    f.push([t[0], t[1], t[2]]);
                }
                _ => {}
            }
        }
    }
    (v, f)
}

/// Loads a test mesh (planar when all z agree).
pub fn load(name: &str) -> TriMesh {
    let (v, f) = read_mesh_raw(name);
    TriMesh::from_xyz(&v, &f).expect("valid test mesh")
}

/// `||a - b||_F / ||b||_F`.
pub fn rel_frobenius(a: &CsrMatrix, b: &CsrMatrix) -> f64 {
    assert_eq!((a.nrows(), a.ncols()), (b.nrows(), b.ncols()), "shapes");
    a.frobenius_distance(b).expect("same shape") / b.frobenius_norm()
}

/// `||a - b||_2 / ||b||_2`.
pub fn rel_l2(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

/// Eigenvalues of a small dense symmetric matrix (cyclic Jacobi rotations), ascending.
#[allow(clippy::needless_range_loop)] // rotations index rows and columns of the same matrix
pub fn symmetric_eigenvalues(a: &CsrMatrix) -> Vec<f64> {
    let n = a.nrows();
    let mut m = a.to_dense();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i][j] * m[i][j])
            .sum();
        let diag: f64 = (0..n).map(|i| m[i][i] * m[i][i]).sum();
        if off <= 1e-30 * diag {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if m[p][q].abs() <= 1e-300 {
                    continue;
                }
                let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (mkp, mkq) = (m[k][p], m[k][q]);
                    m[k][p] = c * mkp - s * mkq;
                    m[k][q] = s * mkp + c * mkq;
                }
                for k in 0..n {
                    let (mpk, mqk) = (m[p][k], m[q][k]);
                    m[p][k] = c * mpk - s * mqk;
                    m[q][k] = s * mpk + c * mqk;
                }
            }
        }
    }
    let mut ev: Vec<f64> = (0..n).map(|i| m[i][i]).collect();
    ev.sort_by(f64::total_cmp);
    ev
}

/// A deterministic pseudo-random sequence in [0, 1) (64-bit LCG).
pub struct Lcg(pub u64);

impl Lcg {
    /// The next number in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}
