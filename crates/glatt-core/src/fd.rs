//! Finite-difference energies on masked grids (paper Appendix A).
//!
//! With `n` domain nodes (row-major over the mask) and spacing `h`:
//! - [`fd_hessian`]: `H` (`3 n_i x n`), three blocks of rows over the `n_i` Hessian-interior nodes
//!   (all 8 neighbours in the domain): `Hxx`, `Hyy`, `sqrt(2) Hxy` with
//!   `Hxx u = (u[r,c-1] - 2u[r,c] + u[r,c+1]) / h^2`, `Hyy` along `r`, and
//!   `Hxy u = (u[r+1,c+1] + u[r-1,c-1] - u[r+1,c-1] - u[r-1,c+1]) / (4h^2)`,
//!   so that `|H u|^2 = |Hxx u|^2 + |Hyy u|^2 + 2|Hxy u|^2`, the discrete `||∇²u||_F^2`.
//! - [`fd_graph_laplacian`]: `K`, the 5-point graph Laplacian of the mask (`K_ij = 1` per pair of
//!   4-neighbours in the domain, `K_ii = -deg(i)`): zero Neumann by construction.
//! - the mass `M = h^2 I`,
//! - the energies `Q_H = h^2 H^T H` ([`hessian_energy`]), `Q_L = K^T M^-1 K`
//!   ([`laplacian_energy_neumann`]), and `Q_Ln = K_i^T M_i^-1 K_i` with `K_i` the rows of `K` whose
//!   4 neighbours are all in the domain ([`laplacian_energy_natural`]).
//!
//! [`GridStencil`] applies the same operators matrix-free, as the GPU kernels do.

use crate::energy::{Discretization, Energy};
use crate::error::Result;
use crate::grid::GridDomain;
use crate::solver::LinearOperator;
use crate::sparse::CsrMatrix;

/// The 8-neighbour offsets `(dr, dc)` with their coefficients in `Hxx`, `Hyy`, `Hxy`
/// (before the `1/h^2` scaling). Used by both the assembly and the matrix-free operator (whose
/// sums take `HXY` in this order).
const HXX: [(isize, isize, f64); 3] = [(0, -1, 1.0), (0, 0, -2.0), (0, 1, 1.0)];
const HYY: [(isize, isize, f64); 3] = [(-1, 0, 1.0), (0, 0, -2.0), (1, 0, 1.0)];
const HXY: [(isize, isize, f64); 4] = [(1, 1, 0.25), (-1, -1, 0.25), (1, -1, -0.25), (-1, 1, -0.25)];
/// `HXY` in row-major order of the offsets, the order of the unknowns they reach (numbered
/// row-major), as the assembly writes a row's columns (`HXX` and `HYY` are in that order).
const HXY_ROW_MAJOR: [(isize, isize, f64); 4] = [HXY[1], HXY[3], HXY[2], HXY[0]];
/// The 4-neighbour offsets in row-major order: two before the node itself, two after.
const NEIGHBOURS4: [(isize, isize); 4] = [(-1, 0), (0, -1), (0, 1), (1, 0)];

fn neighbour(g: &GridDomain, k: usize, dr: isize, dc: isize) -> Option<usize> {
    let (r, c) = g.nodes()[k];
    g.unknown(r as isize + dr, c as isize + dc)
}

/// The finite-difference Hessian `H` of paper Appendix A (`3 n_i x n`): rows `0..n_i` are
/// `Hxx`, `n_i..2n_i` are `Hyy`, `2n_i..3n_i` are `sqrt(2) Hxy`, each over the Hessian-interior
/// nodes in row-major order.
pub fn fd_hessian(g: &GridDomain) -> Result<CsrMatrix> {
    let interior = g.hessian_interior();
    let ni = interior.len();
    let n = g.num_unknowns();
    let s = 1.0 / (g.spacing() * g.spacing());
    let sqrt2 = std::f64::consts::SQRT_2;
    // Row by row, block by block; a row's offsets ascend row-major, so do its columns.
    let mut rows = RowWriter::with_capacity(3 * ni, ni * 10);
    for (stencil, scale) in [(&HXX[..], s), (&HYY[..], s), (&HXY_ROW_MAJOR[..], sqrt2 * s)] {
        for &k in &interior {
            for &(dr, dc, w) in stencil {
                if let Some(j) = neighbour(g, k, dr, dc) {
                    rows.push(j, w * scale);
                }
            }
            rows.end_row();
        }
    }
    rows.finish(n)
}

/// CSR rows written in order, each row's columns ascending (checked by
/// [`CsrMatrix::from_csr`]): the assembly without the triplets' sort.
struct RowWriter {
    row_ptr: Vec<usize>,
    col_idx: Vec<u32>,
    values: Vec<f64>,
}

impl RowWriter {
    fn with_capacity(rows: usize, entries: usize) -> Self {
        let mut row_ptr = Vec::with_capacity(rows + 1);
        row_ptr.push(0);
        Self {
            row_ptr,
            col_idx: Vec::with_capacity(entries),
            values: Vec::with_capacity(entries),
        }
    }

    fn push(&mut self, col: usize, value: f64) {
        // Unknown indices of a grid domain are below its node count, a u32 (`GridDomain`).
        self.col_idx.push(col as u32);
        self.values.push(value);
    }

    fn end_row(&mut self) {
        self.row_ptr.push(self.col_idx.len());
    }

    fn finish(self, ncols: usize) -> Result<CsrMatrix> {
        CsrMatrix::from_csr(self.row_ptr.len() - 1, ncols, self.row_ptr, self.col_idx, self.values)
    }
}

/// The 5-point graph Laplacian `K` (`n x n`) of the mask: `(K u)_i = sum_j (u_j - u_i)` over the
/// 4-neighbours `j` of `i` that lie in the domain. Symmetric, negative semidefinite.
pub fn fd_graph_laplacian(g: &GridDomain) -> Result<CsrMatrix> {
    laplacian_rows(g, &(0..g.num_unknowns()).collect::<Vec<_>>())
}

/// The rows of [`fd_graph_laplacian`] at the nodes whose 4 neighbours all lie in the domain
/// (`K_i`, used by `laplacian-natural`).
pub fn fd_graph_laplacian_interior(g: &GridDomain) -> Result<CsrMatrix> {
    laplacian_rows(g, &g.laplacian_interior())
}

fn laplacian_rows(g: &GridDomain, rows: &[usize]) -> Result<CsrMatrix> {
    let n = g.num_unknowns();
    let mut out = RowWriter::with_capacity(rows.len(), rows.len() * 5);
    for &k in rows {
        let found = NEIGHBOURS4.map(|(dr, dc)| neighbour(g, k, dr, dc));
        let deg = found.iter().flatten().count() as f64;
        // Columns ascending: the neighbours above and left, the node, right and below.
        for (i, j) in found.iter().enumerate() {
            if i == 2 {
                out.push(k, -deg);
            }
            if let Some(j) = *j {
                out.push(j, 1.0);
            }
        }
        out.end_row();
    }
    out.finish(n)
}

/// The lumped mass diagonal `h^2` per domain node.
pub fn fd_mass_diagonal(g: &GridDomain) -> Vec<f64> {
    vec![g.spacing() * g.spacing(); g.num_unknowns()]
}

/// `Q_H = h^2 H^T H`, the squared Hessian energy with natural boundary conditions
/// (paper eq. (11) discretised as in Appendix A).
pub fn hessian_energy(g: &GridDomain) -> Result<CsrMatrix> {
    let h = fd_hessian(g)?;
    let w = g.spacing() * g.spacing();
    // Every row of H touching a node lies in its 3x3 box; with the whole box Hessian-interior
    // they are all there, each a full stencil.
    let interior: Vec<bool> = (0..g.num_unknowns()).map(|k| g.is_hessian_interior(k)).collect();
    let box3: Vec<(isize, isize)> = (-1..=1).flat_map(|dr| (-1..=1).map(move |dc| (dr, dc))).collect();
    Ok(gram_by_translation(g, &h, w, &all_at(g, &interior, &box3))?.0)
}

/// Per node whether every node at `offsets` from it is in the domain with its flag set.
fn all_at(g: &GridDomain, flags: &[bool], offsets: &[(isize, isize)]) -> Vec<bool> {
    (0..g.num_unknowns())
        .map(|k| {
            offsets
                .iter()
                .all(|&(dr, dc)| neighbour(g, k, dr, dc).is_some_and(|j| flags[j]))
        })
        .collect()
}

/// `A^T w A` for a finite-difference operator `A` whose rows are stencils centred at grid nodes
/// and a constant weight `w`, equal bit for bit to [`CsrMatrix::transpose_weighted_product`]:
/// a row `k` of the product sums, over the rows of `A` touching `k` in ascending order, the
/// scaled rows of `A`. Where `regular[k]` says those rows are all present and are full stencils
/// (the interior), the row is the translate of any other such row, the same terms in the same
/// order (rows and columns numbered row-major), so the first such row is computed
/// ([`CsrMatrix::transpose_weighted_rows`], with every other row) and copied to the others
/// (whose columns, the reference's offsets from them, are then in the domain: a column outside
/// it is an error, not a wrong row). Also returns how many rows were translates.
fn gram_by_translation(g: &GridDomain, a: &CsrMatrix, w: f64, regular: &[bool]) -> Result<(CsrMatrix, usize)> {
    let n = g.num_unknowns();
    let weights = vec![w; a.nrows()];
    let Some(first) = regular.iter().position(|&r| r) else {
        return Ok((a.transpose_weighted_product(&weights)?, 0));
    };
    // Computed: the first regular row (the reference) and every irregular one.
    let translated: Vec<bool> = (0..n).map(|k| regular[k] && k != first).collect();
    let computed: Vec<usize> = (0..n).filter(|&k| !translated[k]).collect();
    let rest = a.transpose_weighted_rows(&weights, &computed)?;
    let at = computed.partition_point(|&k| k < first);
    let range = rest.row_ptr()[at]..rest.row_ptr()[at + 1];
    let nodes = g.nodes();
    let at_node = |k: usize| (nodes[k].0 as isize, nodes[k].1 as isize);
    let (r0, c0) = at_node(first);
    let offsets: Vec<(isize, isize)> = rest.col_idx()[range.clone()]
        .iter()
        .map(|&j| (at_node(j as usize).0 - r0, at_node(j as usize).1 - c0))
        .collect();
    // Unknown indices are below the node count, a u32 (`GridDomain`); MAX: no such node.
    let column = |k: usize, j: usize| neighbour(g, k, offsets[j].0, offsets[j].1).map_or(u32::MAX, |u| u as u32);
    let copies = n - computed.len();
    let (q, _) = CsrMatrix::from_translates(
        n,
        &translated,
        (column, &[&rest.values()[range]]),
        (&rest, &[rest.values()]),
    )?;
    Ok((q, copies))
}

/// `Q_L = K^T M^-1 K = K^T K / h^2`, the squared Laplacian with zero-Neumann boundary
/// (paper eq. (22)).
pub fn laplacian_energy_neumann(g: &GridDomain) -> Result<CsrMatrix> {
    let k = fd_graph_laplacian(g)?;
    Ok(gram_by_translation(g, &k, 1.0 / (g.spacing() * g.spacing()), &laplacian_regular(g))?.0)
}

/// Per node whether it and its 4 neighbours have all 4 neighbours in the domain: the rows of
/// `K` (or `K_i`) touching it, centred there, are all present and full.
fn laplacian_regular(g: &GridDomain) -> Vec<bool> {
    let interior: Vec<bool> = (0..g.num_unknowns()).map(|k| g.is_laplacian_interior(k)).collect();
    let plus: Vec<(isize, isize)> = std::iter::once((0, 0)).chain(NEIGHBOURS4).collect();
    all_at(g, &interior, &plus)
}

/// `Q_Ln = K_i^T M_i^-1 K_i`, the squared Laplacian with its natural boundary conditions
/// (paper eq. (23)); its null space holds every discrete harmonic function.
pub fn laplacian_energy_natural(g: &GridDomain) -> Result<CsrMatrix> {
    let k = fd_graph_laplacian_interior(g)?;
    Ok(gram_by_translation(g, &k, 1.0 / (g.spacing() * g.spacing()), &laplacian_regular(g))?.0)
}

impl Discretization for GridDomain {
    fn num_unknowns(&self) -> usize {
        GridDomain::num_unknowns(self)
    }
    fn mass_diagonal(&self) -> Vec<f64> {
        fd_mass_diagonal(self)
    }
    fn energy_matrix(&self, energy: Energy) -> Result<CsrMatrix> {
        match energy {
            Energy::Hessian => hessian_energy(self),
            Energy::Laplacian => laplacian_energy_neumann(self),
            Energy::LaplacianNatural => laplacian_energy_natural(self),
        }
    }
    fn planar_positions(&self) -> Option<Vec<[f64; 2]>> {
        Some(self.positions())
    }
    fn laplacian(&self) -> Option<Result<CsrMatrix>> {
        Some(fd_graph_laplacian(self))
    }

    fn natural_rows(&self) -> Option<Vec<usize>> {
        Some(self.laplacian_interior())
    }

    fn as_grid(&self) -> Option<&GridDomain> {
        Some(self)
    }
    fn node_name(&self, i: usize) -> String {
        match self.nodes().get(i) {
            Some((r, c)) => format!("node {i} (row {r}, column {c})"),
            None => format!("node {i}"),
        }
    }
    fn describe(&self) -> String {
        format!(
            "grid {}x{} (h = {:.6}, {} unknowns)",
            self.rows(),
            self.cols(),
            self.spacing(),
            GridDomain::num_unknowns(self)
        )
    }
}

/// Matrix-free application of `y = a Q u + b M u` for a grid energy `Q` and `M = h^2 I`.
///
/// Reads only the mask and `u`: the Hessian energy is applied as `h^2 H^T (H u)` by gathering
/// the three second differences at each Hessian-interior node and scattering them back with the
/// transposed stencils; the Laplacian energies as `K^T (K u) / h^2`. This is the CPU twin of the
/// GPU stencil kernels. With `a = 1, b = 0` it equals [`Discretization::energy_matrix`]; with
/// `a = alpha, b = 1 - alpha` it is the smoothing system matrix.
#[derive(Debug, Clone)]
pub struct GridStencil<'g> {
    grid: &'g GridDomain,
    energy: Energy,
    a: f64,
    b: f64,
    /// Indices of the rows evaluated (Hessian- or Laplacian-interior nodes, or all).
    rows: Vec<usize>,
}

impl<'g> GridStencil<'g> {
    /// The operator `a Q + b M` of `energy` on `grid`.
    pub fn new(grid: &'g GridDomain, energy: Energy, a: f64, b: f64) -> Self {
        let rows = match energy {
            Energy::Hessian => grid.hessian_interior(),
            Energy::Laplacian => (0..grid.num_unknowns()).collect(),
            Energy::LaplacianNatural => grid.laplacian_interior(),
        };
        Self {
            grid,
            energy,
            a,
            b,
            rows,
        }
    }

    /// Changes the weights `a`, `b` without touching the stencil structure.
    pub fn set_weights(&mut self, a: f64, b: f64) {
        self.a = a;
        self.b = b;
    }

    /// The energy applied.
    pub fn energy(&self) -> Energy {
        self.energy
    }

    /// The diagonal of `a Q + b M` (for Jacobi preconditioning), computed from the stencils.
    pub fn diagonal(&self) -> Vec<f64> {
        let g = self.grid;
        let h2 = g.spacing() * g.spacing();
        let mut d = vec![self.b * h2; g.num_unknowns()];
        match self.energy {
            Energy::Hessian => {
                let s = self.a / (h2 * h2) * h2;
                for &k in &self.rows {
                    for &(dr, dc, w) in &HXX {
                        if let Some(j) = neighbour(g, k, dr, dc) {
                            d[j] += s * w * w;
                        }
                    }
                    for &(dr, dc, w) in &HYY {
                        if let Some(j) = neighbour(g, k, dr, dc) {
                            d[j] += s * w * w;
                        }
                    }
                    for &(dr, dc, w) in &HXY {
                        if let Some(j) = neighbour(g, k, dr, dc) {
                            d[j] += 2.0 * s * w * w;
                        }
                    }
                }
            }
            Energy::Laplacian | Energy::LaplacianNatural => {
                let s = self.a / h2;
                for &k in &self.rows {
                    let mut deg = 0.0;
                    for &(dr, dc) in &NEIGHBOURS4 {
                        if let Some(j) = neighbour(g, k, dr, dc) {
                            d[j] += s;
                            deg += 1.0;
                        }
                    }
                    d[k] += s * deg * deg;
                }
            }
        }
        d
    }
}

impl LinearOperator for GridStencil<'_> {
    fn dim(&self) -> usize {
        self.grid.num_unknowns()
    }

    fn apply(&self, u: &[f64], y: &mut [f64]) {
        let g = self.grid;
        let h2 = g.spacing() * g.spacing();
        for (yi, ui) in y.iter_mut().zip(u) {
            *yi = self.b * h2 * ui;
        }
        let mut nb = [0usize; 9];
        match self.energy {
            Energy::Hessian => {
                // y += a h^2 H^T H u, with H u gathered per interior node.
                let s = self.a / h2;
                for &k in &self.rows {
                    // All 8 neighbours exist for interior rows; gather their indices once.
                    let mut idx = 0;
                    for dr in -1..=1 {
                        for dc in -1..=1 {
                            nb[idx] = neighbour(g, k, dr, dc).unwrap_or(k);
                            idx += 1;
                        }
                    }
                    let at = |dr: isize, dc: isize| nb[((dr + 1) * 3 + dc + 1) as usize];
                    let hxx: f64 = HXX.iter().map(|&(dr, dc, w)| w * u[at(dr, dc)]).sum();
                    let hyy: f64 = HYY.iter().map(|&(dr, dc, w)| w * u[at(dr, dc)]).sum();
                    let hxy: f64 = HXY.iter().map(|&(dr, dc, w)| w * u[at(dr, dc)]).sum();
                    for &(dr, dc, w) in &HXX {
                        y[at(dr, dc)] += s * w * hxx;
                    }
                    for &(dr, dc, w) in &HYY {
                        y[at(dr, dc)] += s * w * hyy;
                    }
                    for &(dr, dc, w) in &HXY {
                        y[at(dr, dc)] += 2.0 * s * w * hxy;
                    }
                }
            }
            Energy::Laplacian | Energy::LaplacianNatural => {
                let s = self.a / h2;
                for &k in &self.rows {
                    let mut count = 0;
                    let mut ku = 0.0;
                    for &(dr, dc) in &NEIGHBOURS4 {
                        if let Some(j) = neighbour(g, k, dr, dc) {
                            nb[count] = j;
                            count += 1;
                            ku += u[j] - u[k];
                        }
                    }
                    for &j in &nb[..count] {
                        y[j] += s * ku;
                    }
                    y[k] -= s * count as f64 * ku;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob() -> GridDomain {
        GridDomain::from_fn(17, 13, 0.1, |x, y| {
            let (dx, dy) = (x - 0.6, y - 0.8);
            dx * dx + 0.6 * dy * dy < 0.35 && (dx - 0.2).powi(2) + dy * dy > 0.02
        })
        .expect("non-empty")
    }

    /// Three nodes: one isolated, two side by side (no interior of either kind).
    fn lonely() -> GridDomain {
        let mask = vec![true, false, false, false, false, false, false, true, true];
        GridDomain::new(3, 3, 0.5, mask).expect("three nodes")
    }

    /// The row-by-row assemblies equal the triplet assembly they replaced, bit for bit
    /// (isolated nodes included: their `-deg` is `-0.0`).
    #[test]
    fn row_by_row_assembly_equals_the_triplets() {
        for g in [blob(), crate::grid::disk_two_holes(40), lonely()] {
            let s = 1.0 / (g.spacing() * g.spacing());
            let interior = g.hessian_interior();
            let ni = interior.len();
            let mut t = Vec::new();
            for (row, &k) in interior.iter().enumerate() {
                for (block, stencil, scale) in [
                    (0, &HXX[..], s),
                    (1, &HYY[..], s),
                    (2, &HXY[..], std::f64::consts::SQRT_2 * s),
                ] {
                    for &(dr, dc, w) in stencil {
                        if let Some(j) = neighbour(&g, k, dr, dc) {
                            t.push((block * ni + row, j, w * scale));
                        }
                    }
                }
            }
            let want = CsrMatrix::from_triplets(3 * ni, g.num_unknowns(), &t).expect("H");
            let bits = |m: &CsrMatrix| m.values().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            let got = fd_hessian(&g).expect("H");
            assert_eq!(
                (got.row_ptr(), got.col_idx(), bits(&got)),
                (want.row_ptr(), want.col_idx(), bits(&want))
            );
            for rows in [(0..g.num_unknowns()).collect::<Vec<_>>(), g.laplacian_interior()] {
                let mut t = Vec::new();
                for (row, &k) in rows.iter().enumerate() {
                    let mut deg = 0.0;
                    for &(dr, dc) in &NEIGHBOURS4 {
                        if let Some(j) = neighbour(&g, k, dr, dc) {
                            t.push((row, j, 1.0));
                            deg += 1.0;
                        }
                    }
                    t.push((row, k, -deg));
                }
                let want = CsrMatrix::from_triplets(rows.len(), g.num_unknowns(), &t).expect("K");
                let got = laplacian_rows(&g, &rows).expect("K");
                assert_eq!(
                    (got.row_ptr(), got.col_idx(), bits(&got)),
                    (want.row_ptr(), want.col_idx(), bits(&want))
                );
            }
        }
    }

    /// The energies by translation equal the products `A^T w A` bit for bit, on masked grids,
    /// a full rectangle (whose interior is one block) and a domain too small for any interior.
    #[test]
    fn translated_energies_equal_the_products_bit_for_bit() {
        let rect = GridDomain::new(23, 31, 0.05, vec![true; 23 * 31]).expect("rectangle");
        let bits = |m: &CsrMatrix| m.values().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for g in [blob(), crate::grid::disk_two_holes(61), rect, lonely()] {
            let h2 = g.spacing() * g.spacing();
            let h = fd_hessian(&g).expect("H");
            let k = fd_graph_laplacian(&g).expect("K");
            let ki = fd_graph_laplacian_interior(&g).expect("K_i");
            for (got, a, w) in [
                (hessian_energy(&g), &h, h2),
                (laplacian_energy_neumann(&g), &k, 1.0 / h2),
                (laplacian_energy_natural(&g), &ki, 1.0 / h2),
            ] {
                let got = got.expect("energy");
                let want = a.transpose_weighted_product(&vec![w; a.nrows()]).expect("product");
                if g.num_unknowns() == 23 * 31 {
                    // The rectangle's interior is translated (two rings short of the edge).
                    let inner: Vec<bool> = g
                        .nodes()
                        .iter()
                        .map(|&(r, c)| (3..20).contains(&r) && (3..28).contains(&c))
                        .collect();
                    let (sub, copies) = gram_by_translation(&g, a, w, &inner).expect("translated");
                    // The first of them is the computed reference.
                    assert_eq!(copies, 17 * 25 - 1);
                    assert_eq!((sub.col_idx(), bits(&sub)), (want.col_idx(), bits(&want)));
                }
                assert_eq!(
                    (got.row_ptr(), got.col_idx()),
                    (want.row_ptr(), want.col_idx()),
                    "{}",
                    g.describe()
                );
                assert_eq!(bits(&got), bits(&want), "{}", g.describe());
            }
        }
    }

    #[test]
    fn stencils_are_exact_on_quadratics() {
        let g = blob();
        let h = fd_hessian(&g).expect("assembles");
        let ni = h.nrows() / 3;
        assert!(ni > 10);
        let (a, b, c) = (0.7, -1.3, 2.1);
        let u: Vec<f64> = g
            .positions()
            .iter()
            .map(|p| a * p[0] * p[0] + b * p[0] * p[1] + c * p[1] * p[1] + p[0] - 3.0)
            .collect();
        let hu = h.mul_vec(&u);
        for i in 0..ni {
            assert!((hu[i] - 2.0 * a).abs() < 1e-9, "Hxx {}", hu[i]);
            assert!((hu[ni + i] - 2.0 * c).abs() < 1e-9, "Hyy {}", hu[ni + i]);
            assert!(
                (hu[2 * ni + i] - std::f64::consts::SQRT_2 * b).abs() < 1e-9,
                "Hxy {}",
                hu[2 * ni + i]
            );
        }
        // K u / h^2 = Laplacian at 4-neighbour interior nodes.
        let k = fd_graph_laplacian_interior(&g).expect("assembles");
        let ku = k.mul_vec(&u);
        let h2 = g.spacing() * g.spacing();
        for v in ku {
            assert!((v / h2 - 2.0 * (a + c)).abs() < 1e-9);
        }
    }

    #[test]
    fn matrix_free_equals_assembled() {
        let g = blob();
        let n = g.num_unknowns();
        let u: Vec<f64> = (0..n).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0).collect();
        for e in Energy::ALL {
            let q = g.energy_matrix(e).expect("assembles");
            let (a, b) = (0.3, 0.7);
            let sys = q
                .add_scaled(a, &CsrMatrix::from_diagonal(&fd_mass_diagonal(&g)), b)
                .expect("same shape");
            let st = GridStencil::new(&g, e, a, b);
            let mut y = vec![0.0; n];
            st.apply(&u, &mut y);
            let yref = sys.mul_vec(&u);
            let err = y.iter().zip(&yref).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
            let scale = yref.iter().map(|v| v.abs()).fold(0.0, f64::max);
            assert!(err <= 1e-12 * scale, "{e}: {err} vs {scale}");
            let d = st.diagonal();
            let dref = sys.diagonal();
            for (p, q) in d.iter().zip(&dref) {
                assert!((p - q).abs() <= 1e-12 * q.abs());
            }
            assert!(q.asymmetry() <= 1e-12 * q.frobenius_norm());
        }
    }
}
