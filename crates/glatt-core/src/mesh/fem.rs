//! The mixed finite-element operators of paper section 5.2 and Appendix B, with libigl's names
//! and formulas (libigl 2.6.3: `grad`, `doublearea`, `massmatrix`, `cotmatrix`, `fem_hessian`,
//! `hessian_energy`), and the two squared-Laplacian energies of eqs. (22) and (23).
//!
//! Assembly is O(n + m): every operator lives on the 1-ring pattern of the mesh (see
//! `topology.rs`), face contributions are scattered into precomputed slots, and the energies
//! `B^T diag(w) B` are formed row by row from the 1-rings without transposes or triplet sorts.

use super::validate::kahan_double_area;
use super::{MassType, TriMesh};
use crate::error::Result;
use crate::sparse::CsrMatrix;

#[inline]
fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
fn scale(a: &[f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

impl TriMesh {
    #[inline]
    fn corners(&self, f: usize) -> [&[f64; 3]; 3] {
        let t = &self.faces[f];
        [&self.positions[t[0]], &self.positions[t[1]], &self.positions[t[2]]]
    }

    /// Squared edge lengths of face `f`, numbered after the opposite corner (libigl
    /// `squared_edge_lengths`): `[|p1 - p2|^2, |p2 - p0|^2, |p0 - p1|^2]`.
    #[inline]
    fn squared_edge_lengths(&self, f: usize) -> [f64; 3] {
        let [p0, p1, p2] = self.corners(f);
        let (a, b, c) = (sub(p1, p2), sub(p2, p0), sub(p0, p1));
        [dot(&a, &a), dot(&b, &b), dot(&c, &c)]
    }

    /// Twice the area of face `f` as libigl `doublearea(V, F)` computes it: in 2D
    /// `|r_x s_y - r_y s_x|` with `r = p0 - p2`, `s = p1 - p2`; in 3D the root of the sum of the
    /// squared 2D double areas of the projections onto the `xy`, `yz` and `zx` planes.
    #[inline]
    fn face_doublearea(&self, f: usize) -> f64 {
        let [p0, p1, p2] = self.corners(f);
        let (r, s) = (sub(p0, p2), sub(p1, p2));
        if self.dim == 2 {
            (r[0] * s[1] - r[1] * s[0]).abs()
        } else {
            let mut acc = 0.0;
            for d in 0..3 {
                let e = (d + 1) % 3;
                let a = r[d] * s[e] - r[e] * s[d];
                acc += a * a;
            }
            acc.sqrt()
        }
    }

    /// Gradients of the three hat functions of face `f` (libigl `grad`, non-uniform): with
    /// `v32 = p2 - p1`, `v13 = p0 - p2`, `v21 = p1 - p0` and unit normal `u`,
    /// `∇φ1 = (u × v13) / (2A)`, `∇φ2 = (u × v21) / (2A)`, `∇φ0 = -∇φ1 - ∇φ2`.
    #[inline]
    fn face_gradients(&self, f: usize) -> [[f64; 3]; 3] {
        let [p0, p1, p2] = self.corners(f);
        let v32 = sub(p2, p1);
        let v13 = sub(p0, p2);
        let v21 = sub(p1, p0);
        let n = cross(&v32, &v13);
        let dbl = dot(&n, &n).sqrt();
        let u = scale(&n, 1.0 / dbl);
        let norm21 = dot(&v21, &v21).sqrt();
        let norm13 = dot(&v13, &v13).sqrt();
        let mut e21 = cross(&u, &v21);
        e21 = scale(&e21, 1.0 / dot(&e21, &e21).sqrt());
        e21 = scale(&e21, norm21 / dbl);
        let mut e13 = cross(&u, &v13);
        e13 = scale(&e13, 1.0 / dot(&e13, &e13).sqrt());
        e13 = scale(&e13, norm13 / dbl);
        let g0 = [-e13[0] - e21[0], -e13[1] - e21[1], -e13[2] - e21[2]];
        [g0, e13, e21]
    }

    /// Cotangent weights of face `f` (libigl `cotmatrix_entries`): entry `k` is
    /// `cot(θ_k) / 2 = (l_a^2 + l_b^2 - l_k^2) / (4 · 2A)` for the angle `θ_k` at corner `k`,
    /// with `2A` from Kahan's Heron formula.
    #[inline]
    fn cot_entries(&self, f: usize) -> [f64; 3] {
        let l2 = self.squared_edge_lengths(f);
        let dbl = kahan_double_area([l2[0].sqrt(), l2[1].sqrt(), l2[2].sqrt()]);
        [
            (l2[1] + l2[2] - l2[0]) / dbl / 4.0,
            (l2[2] + l2[0] - l2[1]) / dbl / 4.0,
            (l2[0] + l2[1] - l2[2]) / dbl / 4.0,
        ]
    }

    /// Twice the area of every face (libigl `doublearea`), always non-negative.
    pub fn doublearea(&self) -> Vec<f64> {
        (0..self.num_faces()).map(|f| self.face_doublearea(f)).collect()
    }

    /// The area of every face, `doublearea / 2`: the diagonal of `A` in eq. (26) (once per coordinate).
    pub fn face_areas(&self) -> Vec<f64> {
        (0..self.num_faces()).map(|f| 0.5 * self.face_doublearea(f)).collect()
    }

    /// The gradient operator `G` (`dim·m x n`, libigl `grad`): row `c·m + f` gives the `c`-th
    /// coordinate of the (constant) gradient of a piecewise-linear function on face `f`
    /// (Appendix B, eq. (30)).
    pub fn grad(&self) -> Result<CsrMatrix> {
        let m = self.num_faces();
        let mut t = Vec::with_capacity(3 * self.dim * m);
        for f in 0..m {
            let g = self.face_gradients(f);
            let face = &self.faces[f];
            for c in 0..self.dim {
                for (k, gk) in g.iter().enumerate() {
                    t.push((c * m + f, face[k], gk[c]));
                }
            }
        }
        CsrMatrix::from_triplets(self.dim * m, self.num_vertices(), &t)
    }

    /// The diagonal of the lumped mass matrix of type `kind` (libigl `massmatrix`).
    ///
    /// Barycentric: `M_v = Σ_{f ∋ v} 2A_f / 6`. Voronoi (libigl's formula): per face, with
    /// `cos θ_k` from the law of cosines and the circumcentre's barycentric coordinates
    /// `b_k ∝ l_k cos θ_k`, corner `k` receives `(A b_{k+1} + A b_{k+2}) / 2`; if some angle is
    /// obtuse the corner there receives `A / 2` and the others `A / 4`.
    pub fn lumped_mass(&self, kind: MassType) -> Vec<f64> {
        let mut mass = vec![0.0; self.num_vertices()];
        for f in 0..self.num_faces() {
            let l2 = self.squared_edge_lengths(f);
            let l = [l2[0].sqrt(), l2[1].sqrt(), l2[2].sqrt()];
            let dbl = kahan_double_area(l);
            let quads = match kind {
                MassType::Barycentric => [dbl / 6.0; 3],
                MassType::Voronoi => voronoi_corners(l, dbl),
            };
            for (k, &v) in self.faces[f].iter().enumerate() {
                mass[v] += quads[k];
            }
        }
        mass
    }

    /// The lumped mass matrix `M` of type `kind` (libigl `massmatrix`), diagonal `n x n`.
    pub fn massmatrix(&self, kind: MassType) -> CsrMatrix {
        CsrMatrix::from_diagonal(&self.lumped_mass(kind))
    }

    /// Values of `L` on the 1-ring slots.
    fn cot_slot_values(&self) -> Vec<f64> {
        let mut vals = vec![0.0; self.topo.adj_cols.len()];
        for f in 0..self.num_faces() {
            let c = self.cot_entries(f);
            let s = &self.topo.face_slots[f];
            // Edges (1,2), (2,0), (0,1), weighted by the cotangent of the opposite corner.
            for (e, (a, b)) in [(1usize, 2usize), (2, 0), (0, 1)].into_iter().enumerate() {
                vals[s[3 * a + b]] += c[e];
                vals[s[3 * b + a]] += c[e];
                vals[s[3 * a + a]] -= c[e];
                vals[s[3 * b + b]] -= c[e];
            }
        }
        vals
    }

    /// The cotangent Laplacian `L` (libigl `cotmatrix`, `n x n`, symmetric negative
    /// semidefinite): `L_ij = (cot α_ij + cot β_ij) / 2`, `L_ii = -Σ_j L_ij`.
    pub fn cotmatrix(&self) -> Result<CsrMatrix> {
        let vals = self.cot_slot_values();
        CsrMatrix::from_csr(
            self.num_vertices(),
            self.num_vertices(),
            self.topo.adj_ptr.clone(),
            // Vertex indices; from_csr rejects more vertices than u32 columns.
            self.topo.adj_cols.iter().map(|&c| c as u32).collect(),
            vals,
        )
    }

    /// Values of `H = D^T A G` on the 1-ring slots, `dim^2` per slot (block `j·dim + i` at
    /// `slot·dim^2 + j·dim + i`).
    fn hessian_slot_values(&self) -> Vec<f64> {
        let d = self.dim;
        let nb = d * d;
        let mut vals = vec![0.0; self.topo.adj_cols.len() * nb];
        for f in 0..self.num_faces() {
            let g = self.face_gradients(f);
            let area = 0.5 * self.face_doublearea(f);
            let s = &self.topo.face_slots[f];
            for a in 0..3 {
                for b in 0..3 {
                    let base = s[3 * a + b] * nb;
                    for j in 0..d {
                        for i in 0..d {
                            vals[base + j * d + i] += g[a][i] * area * g[b][j];
                        }
                    }
                }
            }
        }
        vals
    }

    /// The FEM Hessian `H = D^T A G` (libigl `fem_hessian`, `dim^2·n x n`; Appendix B, eqs. (29)-(31)).
    ///
    /// Row `(j·dim + i)·n + v` integrates the `(i, j)` entry of the weak Hessian against the hat
    /// function of vertex `v`: `H u = Σ_f A_f ∂_i φ_v (∂_j u)_f`, i.e. `-∫ ∂_j u ∂_i φ_v`.
    /// Rows of boundary vertices are included; [`TriMesh::hessian_energy`] gives them zero weight.
    pub fn fem_hessian(&self) -> Result<CsrMatrix> {
        let n = self.num_vertices();
        let nb = self.dim * self.dim;
        let vals = self.hessian_slot_values();
        let (ptr, cols) = (&self.topo.adj_ptr, &self.topo.adj_cols);
        let mut row_ptr = Vec::with_capacity(nb * n + 1);
        let mut col_idx = Vec::with_capacity(nb * cols.len());
        let mut values = Vec::with_capacity(nb * cols.len());
        row_ptr.push(0);
        for b in 0..nb {
            for v in 0..n {
                for s in ptr[v]..ptr[v + 1] {
                    col_idx.push(cols[s] as u32);
                    values.push(vals[s * nb + b]);
                }
                row_ptr.push(col_idx.len());
            }
        }
        CsrMatrix::from_csr(nb * n, n, row_ptr, col_idx, values)
    }

    /// `1 / M_v` for interior vertices, 0 on the boundary: the diagonal of `M(i,i)^-1` padded
    /// with zeros (the `M~^-1` of eq. (26), once per Hessian entry).
    fn interior_inverse_mass(&self) -> Vec<f64> {
        self.lumped_mass(MassType::Voronoi)
            .iter()
            .zip(&self.topo.boundary)
            .map(|(&m, &b)| if !b && m > 0.0 { 1.0 / m } else { 0.0 })
            .collect()
    }

    /// The squared Hessian energy with natural boundary conditions, eq. (26)/(31):
    /// `Q_H = H^T M~^-1 H = G^T A D M~^-1 D^T A G` (libigl `hessian_energy`), where `M~` repeats
    /// the Voronoi mass of the interior vertices `dim^2` times and boundary rows get zero weight.
    /// On planar meshes its null space is exactly the affine functions. On surfaces this is the
    /// paper's naive extension (section 5.3, 3x3 Hessians).
    pub fn hessian_energy(&self) -> Result<CsrMatrix> {
        let vals = self.hessian_slot_values();
        self.ring_gram(&vals, self.dim * self.dim, &self.interior_inverse_mass())
    }

    /// The squared Laplacian with zero Neumann boundary conditions, eq. (22):
    /// `Q_L = L^T M^-1 L` (Voronoi `M`). Null space: the constants.
    pub fn laplacian_energy_neumann(&self) -> Result<CsrMatrix> {
        let vals = self.cot_slot_values();
        let w: Vec<f64> = self
            .lumped_mass(MassType::Voronoi)
            .iter()
            .map(|&m| if m > 0.0 { 1.0 / m } else { 0.0 })
            .collect();
        self.ring_gram(&vals, 1, &w)
    }

    /// The squared Laplacian with its natural boundary conditions, eq. (23):
    /// `Q_Ln = L(i,:)^T M(i,i)^-1 L(i,:)` over the interior vertices `i`. Its null space holds
    /// every discrete harmonic function (`L(i,:) u = 0`), whatever its boundary values.
    pub fn laplacian_energy_natural(&self) -> Result<CsrMatrix> {
        let vals = self.cot_slot_values();
        self.ring_gram(&vals, 1, &self.interior_inverse_mass())
    }

    /// `B^T diag(w) B` for the `blocks·n x n` matrix `B` whose row `(b, v)` has the pattern of
    /// 1-ring `v` and values `vals[slot·blocks + b]`.
    ///
    /// Row `r` of the result is `Σ_{v ∈ ring(r)} w_v Σ_b B[(b,v), r] B[(b,v), :]`: one pass over
    /// the 2-ring of `r` with a dense accumulator (Gustavson), O(n · ring²· blocks) in all.
    fn ring_gram(&self, vals: &[f64], blocks: usize, w: &[f64]) -> Result<CsrMatrix> {
        let n = self.num_vertices();
        let (ptr, cols, tslot) = (&self.topo.adj_ptr, &self.topo.adj_cols, &self.topo.transpose_slot);
        let mut marker = vec![usize::MAX; n];
        let mut acc = vec![0.0f64; n];
        let mut row_cols: Vec<usize> = Vec::with_capacity(64);
        let mut coef = vec![0.0f64; blocks];
        let mut row_ptr = Vec::with_capacity(n + 1);
        row_ptr.push(0);
        let mut col_idx = Vec::with_capacity(cols.len() * 3);
        let mut values = Vec::with_capacity(cols.len() * 3);
        for r in 0..n {
            row_cols.clear();
            for s in ptr[r]..ptr[r + 1] {
                let v = cols[s];
                let wv = w[v];
                if wv == 0.0 {
                    continue;
                }
                // B[(b, v), r] sits at the slot of (v, r).
                let p = tslot[s] * blocks;
                for (b, c) in coef.iter_mut().enumerate() {
                    *c = vals[p + b] * wv;
                }
                for t in ptr[v]..ptr[v + 1] {
                    let c = cols[t];
                    let row = &vals[t * blocks..(t + 1) * blocks];
                    let x: f64 = coef.iter().zip(row).map(|(a, b)| a * b).sum();
                    if marker[c] != r {
                        marker[c] = r;
                        acc[c] = x;
                        row_cols.push(c);
                    } else {
                        acc[c] += x;
                    }
                }
            }
            row_cols.sort_unstable();
            for &c in &row_cols {
                col_idx.push(c as u32);
                values.push(acc[c]);
            }
            row_ptr.push(col_idx.len());
        }
        CsrMatrix::from_csr(n, n, row_ptr, col_idx, values)
    }
}

/// libigl's Voronoi area of the three corners of a triangle with edge lengths `l` (opposite the
/// corners) and double area `dbl`.
fn voronoi_corners(l: [f64; 3], dbl: f64) -> [f64; 3] {
    let sq = [l[0] * l[0], l[1] * l[1], l[2] * l[2]];
    let cosines = [
        (sq[2] + sq[1] - sq[0]) / (l[1] * l[2] * 2.0),
        (sq[0] + sq[2] - sq[1]) / (l[2] * l[0] * 2.0),
        (sq[1] + sq[0] - sq[2]) / (l[0] * l[1] * 2.0),
    ];
    let bary = [cosines[0] * l[0], cosines[1] * l[1], cosines[2] * l[2]];
    let sum = bary[0] + bary[1] + bary[2];
    let half = dbl * 0.5;
    let partial = [bary[0] / sum * half, bary[1] / sum * half, bary[2] / sum * half];
    let mut quads = [
        (partial[1] + partial[2]) * 0.5,
        (partial[2] + partial[0]) * 0.5,
        (partial[0] + partial[1]) * 0.5,
    ];
    for k in 0..3 {
        if cosines[k] < 0.0 {
            quads = [0.125 * dbl; 3];
            quads[k] = 0.25 * dbl;
        }
    }
    quads
}
