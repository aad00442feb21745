//! A preconditioner for squared-Laplacian smoothing built from two screened Poisson solves.
//!
//! # The factorisation
//! For the zero-Neumann squared Laplacian `Q_L = L^T M^-1 L` (paper eq. (22); `L` symmetric and
//! negative semidefinite: the grid's 5-point graph Laplacian `K` with `M = h^2 I`, or the cotangent
//! Laplacian with the Voronoi mass on meshes) the smoothing system is
//! `A = alpha L M^-1 L + (1 - alpha) M`. With `s = sqrt(alpha)`, `c = sqrt(1 - alpha)` and the
//! screened Poisson operator `S = c M - s L` (symmetric positive definite, a 5-point M-matrix on
//! grids),
//!
//! `B = S M^-1 S = A - 2 s c L`,
//!
//! and since `X = M^-1/2 (-L) M^-1/2` is symmetric positive semidefinite,
//! `2A - B = M^1/2 (s X - c)^2 M^1/2 >= 0` and `B - A = 2 s c (-L) >= 0`: the eigenvalues of
//! `B^-1 A` lie in `[1/2, 1]` (per generalised eigenvalue `lambda` of `(-L, M)` they are
//! `(s^2 lambda^2 + c^2) / (s lambda + c)^2`), whatever the grid size, the mesh and alpha.
//!
//! # The preconditioner
//! `z = V M V r`, where `V` is one V-cycle for `S`: Galerkin geometric multigrid with linear
//! transfer on grids ([`GridMultigrid`]; second-order operators need no cubic prolongation),
//! smoothed-aggregation AMG on meshes ([`AggregationAmg`]). `V` is symmetric positive definite,
//! so `V M V` is too and PCG applies. Each PCG iteration costs one product with `A` and two
//! V-cycles of a 5-point (grids) or one-ring (meshes) operator, far cheaper than a V-cycle of the
//! 13-point `A` itself, and the iteration count does not grow with the grid (measured by
//! `examples/gmg_bench.rs`). It does not apply to `laplacian-natural`, whose `Q_Ln` keeps only
//! the interior rows of `L` (its null space of all harmonic functions is no null space of `B`),
//! nor to `hessian`.
//!
//! # New alpha
//! The pattern of `S` and the hierarchy's structure are kept; [`ScreenedPoisson::set_alpha`]
//! refills `S = c M - s L` and rebuilds the hierarchy's numeric values.

use crate::amg::{AggregationAmg, AmgOptions};
use crate::error::{GlattError, Result};
use crate::gmg::{GridMultigrid, MultigridOptions, Prolongation};
use crate::solver::Preconditioner;
use crate::sparse::CsrMatrix;
use std::time::Instant;

/// The multigrid cycle for `S`.
#[derive(Debug, Clone)]
enum Cycle {
    Grid(GridMultigrid),
    Mesh(AggregationAmg),
}

/// Where a [`ScreenedPoisson`] preconditioner's hierarchy lives.
#[derive(Debug, Clone)]
pub enum ScreenedLayout<'a> {
    /// A masked grid: `rows x cols` nodes, the unknowns' nodes in row-major order.
    Grid {
        /// Grid rows.
        rows: usize,
        /// Grid columns.
        cols: usize,
        /// `(row, col)` of every unknown, ascending.
        nodes: &'a [(usize, usize)],
    },
    /// An unstructured domain: the near-null space vectors of the aggregation AMG (at least the
    /// constants, the null space of `-L`).
    Mesh {
        /// Near-null space vectors, one value per unknown each.
        near_null: &'a [Vec<f64>],
    },
}

/// The preconditioner `z = V M V r` of the module docs, for the squared-Laplacian smoothing system
/// at one alpha (PCG [`Preconditioner`] named [`ScreenedPoisson::NAME`]).
#[derive(Debug, Clone)]
pub struct ScreenedPoisson {
    mass: Vec<f64>,
    /// `S = c M - s L` on the pattern of `L` (which holds the diagonal).
    s: CsrMatrix,
    /// `L` and `M` on the pattern of `s`.
    l_values: Vec<f64>,
    m_values: Vec<f64>,
    alpha: f64,
    cycle: Cycle,
    setup_seconds: f64,
    rebuild_seconds: f64,
}

fn weights(alpha: f64) -> Result<(f64, f64)> {
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(GlattError::InvalidInput(format!(
            "alpha must lie in (0, 1); got {alpha}"
        )));
    }
    Ok(((1.0 - alpha).sqrt(), alpha.sqrt()))
}

impl ScreenedPoisson {
    /// The name statistics report for this preconditioner.
    pub const NAME: &'static str = "screened-poisson multigrid";

    /// Builds `S = sqrt(1 - alpha) M - sqrt(alpha) L` and its hierarchy. `l` is the symmetric,
    /// negative semidefinite Laplacian of `Q_L = L^T M^-1 L` and `mass` the diagonal of `M` (the
    /// same `M` as the smoothing system's data term).
    pub fn new(l: &CsrMatrix, mass: &[f64], alpha: f64, layout: &ScreenedLayout<'_>) -> Result<Self> {
        let t = Instant::now();
        let n = l.nrows();
        if l.ncols() != n || mass.len() != n {
            return Err(GlattError::LengthMismatch {
                what: "screened Poisson: Laplacian and mass (one per unknown)".into(),
                expected: n,
                got: if l.ncols() != n { l.ncols() } else { mass.len() },
            });
        }
        if let Some((i, m)) = mass.iter().enumerate().find(|(_, m)| !(m.is_finite() && **m > 0.0)) {
            return Err(GlattError::InvalidInput(format!(
                "screened Poisson: mass of unknown {i} is {m}; every unknown needs a positive mass"
            )));
        }
        let (c, s_w) = weights(alpha)?;
        // The pattern of L plus the diagonal, with L's and M's values on it.
        let m = CsrMatrix::from_diagonal(mass);
        let pattern = l.add_scaled(1.0, &m, 0.0)?;
        let l_values = pattern.values().to_vec();
        let mut m_values = vec![0.0; pattern.nnz()];
        for (i, &mi) in mass.iter().enumerate() {
            let p = pattern
                .position(i, i)
                .ok_or_else(|| GlattError::InvalidInput("screened Poisson: pattern lacks a diagonal".into()))?;
            m_values[p] = mi;
        }
        let mut s = pattern;
        for ((v, lv), mv) in s.values_mut().iter_mut().zip(&l_values).zip(&m_values) {
            *v = c * mv - s_w * lv;
        }
        let cycle = match layout {
            ScreenedLayout::Grid { rows, cols, nodes } => {
                let options = MultigridOptions {
                    prolongation: Prolongation::Linear,
                    ..Default::default()
                };
                Cycle::Grid(GridMultigrid::with_components(
                    *rows,
                    *cols,
                    nodes,
                    &s,
                    &[&m_values, &l_values],
                    &options,
                )?)
            }
            ScreenedLayout::Mesh { near_null } => {
                Cycle::Mesh(AggregationAmg::new(&s, near_null, &AmgOptions::default())?)
            }
        };
        Ok(Self {
            mass: mass.to_vec(),
            s,
            l_values,
            m_values,
            alpha,
            cycle,
            setup_seconds: t.elapsed().as_secs_f64(),
            rebuild_seconds: 0.0,
        })
    }

    /// Refills `S` for a new alpha and rebuilds the hierarchy's numeric values (structure kept).
    pub fn set_alpha(&mut self, alpha: f64) -> Result<()> {
        if alpha == self.alpha {
            return Ok(());
        }
        let t = Instant::now();
        let (c, s_w) = weights(alpha)?;
        for ((v, lv), mv) in self.s.values_mut().iter_mut().zip(&self.l_values).zip(&self.m_values) {
            *v = c * mv - s_w * lv;
        }
        match &mut self.cycle {
            Cycle::Grid(mg) => mg.set_weights(&self.s, &[c, -s_w])?,
            Cycle::Mesh(amg) => amg.rebuild(&self.s)?,
        }
        self.alpha = alpha;
        self.rebuild_seconds = t.elapsed().as_secs_f64();
        Ok(())
    }

    /// The diagonal of `M`.
    pub fn mass(&self) -> &[f64] {
        &self.mass
    }

    /// The alpha the preconditioner is built for.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The screened Poisson operator `S = sqrt(1 - alpha) M - sqrt(alpha) L`.
    pub fn operator(&self) -> &CsrMatrix {
        &self.s
    }

    /// Levels of the hierarchy for `S`, the finest included.
    pub fn levels(&self) -> usize {
        match &self.cycle {
            Cycle::Grid(mg) => mg.num_levels(),
            Cycle::Mesh(amg) => amg.levels(),
        }
    }

    /// The grid hierarchy for `S` (grids only).
    pub fn grid_multigrid(&self) -> Option<&GridMultigrid> {
        match &self.cycle {
            Cycle::Grid(mg) => Some(mg),
            Cycle::Mesh(_) => None,
        }
    }

    /// The aggregation AMG hierarchy for `S` (meshes only).
    pub fn amg(&self) -> Option<&AggregationAmg> {
        match &self.cycle {
            Cycle::Grid(_) => None,
            Cycle::Mesh(amg) => Some(amg),
        }
    }

    /// Seconds the set-up took (assembly of `S`, hierarchy).
    pub fn setup_seconds(&self) -> f64 {
        self.setup_seconds
    }

    /// Seconds the last [`ScreenedPoisson::set_alpha`] took (0 before any).
    pub fn rebuild_seconds(&self) -> f64 {
        self.rebuild_seconds
    }

    /// Bytes held: `S` and its two component value arrays, the mass, and the grid hierarchy
    /// beyond `S` (the AMG hierarchy of meshes is not counted).
    pub fn memory_bytes(&self) -> usize {
        let s = self.s.nnz() * 16 + (self.s.nrows() + 1) * 8;
        let own = s + (self.l_values.len() + self.m_values.len() + self.mass.len()) * 8;
        own + match &self.cycle {
            Cycle::Grid(mg) => mg.memory_bytes(),
            Cycle::Mesh(_) => 0,
        }
    }

    /// One V-cycle `z = V r` for `S`.
    pub fn cycle(&self, r: &[f64], z: &mut [f64]) {
        match &self.cycle {
            Cycle::Grid(mg) => mg.vcycle(&self.s, r, z),
            Cycle::Mesh(amg) => amg.apply(r, z),
        }
    }
}

impl Preconditioner for ScreenedPoisson {
    fn name(&self) -> &str {
        Self::NAME
    }

    /// `z = V M V r`.
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        let mut t = vec![0.0; r.len()];
        self.cycle(r, &mut t);
        for (ti, mi) in t.iter_mut().zip(&self.mass) {
            *ti *= mi;
        }
        self.cycle(&t, z);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::amg::affine_near_null_space;
    use crate::fd::fd_graph_laplacian;
    use crate::grid::GridDomain;
    use crate::mesh::TriMesh;
    use crate::solver::{dot, pcg, relative_residual, IdentityPreconditioner};
    use crate::{Discretization, Energy};

    fn disk_two_holes(n: usize) -> GridDomain {
        let h = 1.0 / (n - 1) as f64;
        GridDomain::from_fn(n, n, h, |x, y| {
            (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
        })
        .expect("domain")
    }

    fn system(d: &dyn Discretization, alpha: f64) -> CsrMatrix {
        let q = d.energy_matrix(Energy::Laplacian).expect("Q");
        let m = CsrMatrix::from_diagonal(&d.mass_diagonal());
        q.add_scaled(alpha, &m, 1.0 - alpha).expect("A")
    }

    fn rhs(n: usize) -> Vec<f64> {
        (0..n).map(|i| ((i * 7919) % 101) as f64 / 101.0 - 0.3).collect()
    }

    /// `B = S M^-1 S` bounds `A` from both sides: `A <= B <= 2A` on random vectors, for grids.
    #[test]
    fn factor_is_spectrally_equivalent_to_the_system() {
        let g = disk_two_holes(33);
        let l = fd_graph_laplacian(&g).expect("K");
        let mass = g.mass_diagonal();
        for alpha in [1e-4, 1e-2, 0.5] {
            let a = system(&g, alpha);
            let nodes = g.nodes();
            let layout = ScreenedLayout::Grid {
                rows: g.rows(),
                cols: g.cols(),
                nodes,
            };
            let p = ScreenedPoisson::new(&l, &mass, alpha, &layout).expect("preconditioner");
            for seed in 0..5usize {
                let v: Vec<f64> = (0..a.nrows())
                    .map(|i| (((i + 13 * seed) * 2_654_435_761) % 1000) as f64 / 1000.0 - 0.5)
                    .collect();
                let sv = p.operator().mul_vec(&v);
                let b: f64 = sv.iter().zip(&mass).map(|(x, m)| x * x / m).sum();
                let av = dot(&v, &a.mul_vec(&v));
                assert!(b >= av * (1.0 - 1e-12), "alpha {alpha}: v^T B v {b} < v^T A v {av}");
                assert!(
                    b <= 2.0 * av * (1.0 + 1e-12),
                    "alpha {alpha}: v^T B v {b} > 2 v^T A v {av}"
                );
            }
        }
    }

    fn grid_iterations(n: usize, alpha: f64) -> usize {
        let g = disk_two_holes(n);
        let a = system(&g, alpha);
        let l = fd_graph_laplacian(&g).expect("K");
        let layout = ScreenedLayout::Grid {
            rows: n,
            cols: n,
            nodes: g.nodes(),
        };
        let p = ScreenedPoisson::new(&l, &g.mass_diagonal(), alpha, &layout).expect("preconditioner");
        let b = rhs(a.nrows());
        let mut x = vec![0.0; a.nrows()];
        let info = pcg(&a, &p, &b, &mut x, 1e-8, 100, &mut |_| true).expect("converges");
        assert!(relative_residual(&a, &x, &b) <= 1e-8);
        info.iterations
    }

    /// Iteration counts stay flat under refinement (plain CG needs hundreds and grows like 1/h^2).
    #[test]
    fn grid_iterations_do_not_grow_with_the_grid() {
        let small = grid_iterations(65, 1e-3);
        let large = grid_iterations(129, 1e-3);
        assert!(small <= 18 && large <= 18, "iterations {small} / {large}");
        assert!(large <= small + 3, "iterations grow: {small} -> {large}");
        let g = disk_two_holes(129);
        let a = system(&g, 1e-3);
        let b = rhs(a.nrows());
        let mut x = vec![0.0; a.nrows()];
        assert!(pcg(&a, &IdentityPreconditioner, &b, &mut x, 1e-8, 4 * large, &mut |_| true).is_err());
    }

    /// A new alpha only refills values: the result equals a preconditioner built at that alpha.
    #[test]
    fn set_alpha_equals_a_fresh_build() {
        let g = disk_two_holes(41);
        let l = fd_graph_laplacian(&g).expect("K");
        let mass = g.mass_diagonal();
        let layout = ScreenedLayout::Grid {
            rows: g.rows(),
            cols: g.cols(),
            nodes: g.nodes(),
        };
        let mut p = ScreenedPoisson::new(&l, &mass, 1e-3, &layout).expect("preconditioner");
        p.set_alpha(2e-2).expect("rebuild");
        let fresh = ScreenedPoisson::new(&l, &mass, 2e-2, &layout).expect("preconditioner");
        let r = rhs(mass.len());
        let (mut z1, mut z2) = (vec![0.0; r.len()], vec![0.0; r.len()]);
        p.apply(&r, &mut z1);
        fresh.apply(&r, &mut z2);
        let diff = z1.iter().zip(&z2).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let scale = z2.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(diff <= 1e-10 * scale, "difference {diff} of {scale}");
        assert!(p.set_alpha(1.0).is_err() && p.set_alpha(f64::NAN).is_err());
    }

    /// Meshes: the cotangent Laplacian with the Voronoi mass, AMG for `S`.
    #[test]
    fn mesh_smoothing_converges_fast() {
        let n = 24;
        let mut v = Vec::new();
        let mut f = Vec::new();
        for i in 0..=n {
            for j in 0..=n {
                let (x, y) = (i as f64 / n as f64, j as f64 / n as f64);
                v.push([x + 0.2 * (y * 5.0).sin() / n as f64, y, 0.1 * (3.0 * x).sin()]);
            }
        }
        for i in 0..n {
            for j in 0..n {
                let a = i * (n + 1) + j;
                f.push([a, a + n + 1, a + 1]);
                f.push([a + 1, a + n + 1, a + n + 2]);
            }
        }
        let mesh = TriMesh::new_surface(&v, &f).expect("mesh");
        let alpha = 1e-2;
        let a = system(&mesh, alpha);
        let l = mesh.cotmatrix().expect("L");
        let near_null = affine_near_null_space(mesh.positions(), false);
        let layout = ScreenedLayout::Mesh { near_null: &near_null };
        let p = ScreenedPoisson::new(&l, &mesh.mass_diagonal(), alpha, &layout).expect("preconditioner");
        assert_eq!(p.name(), ScreenedPoisson::NAME);
        let b = rhs(a.nrows());
        let mut x = vec![0.0; a.nrows()];
        let info = pcg(&a, &p, &b, &mut x, 1e-8, 60, &mut |_| true).expect("converges");
        assert!(info.iterations <= 18, "{} iterations", info.iterations);
        assert!(relative_residual(&a, &x, &b) <= 1e-8);
    }
}
