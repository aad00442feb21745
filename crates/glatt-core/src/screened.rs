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
//! # `laplacian-natural`: a triangular factor
//! `Q_Ln = L_i^T M_i^-1 L_i` keeps only the rows `L_i` of the interior unknowns `i` (paper eq.
//! (23)); with `b` the other (boundary) unknowns, `A = c^2 M + s^2 L_i^T M_i^-1 L_i` equals
//! `c^2 M` on every discrete harmonic function (`L_i u = 0`), a null space of `Q_Ln` as large as
//! the boundary. [`ScreenedPoisson::natural`] factors it approximately as `B = T^T M^-1 T` with
//! the block-triangular
//!
//! `T = [gamma c M_b, 0; -s L_ib, S_ii]`, `S_ii = c M_ii - s L_ii`
//!
//! (the rows of `T` are those of `c M - s L` on the interior, `gamma c M` on the boundary; its
//! interior rows make `B` agree with `A` up to the factor `gamma^2` on the boundary values of
//! harmonic functions). `B^-1 = T^-1 M T^-T` takes two solves with the Dirichlet screened
//! Poisson operator `S_ii` on the interior (three V-cycles each on grids, two on meshes: the
//! boundary rows amplify the inner error, and one V-cycle per solve stalls PCG; with the same
//! symmetric inner solve on both sides `z = T~^-1 M T~^-T r` is symmetric positive definite) and
//! products with `L` for the boundary rows. This `B` is not uniformly equivalent to `A`: the largest eigenvalues of `B^-1 A` grow like `1/h` near the
//! boundary, and PCG needs about `h^-1/2` iterations (exact inner solves, disk with two holes,
//! alpha = 1e-3, `gamma` = 2: 37 / 53 / 77 / 112 at 64^2 / 128^2 / 256^2 / 512^2; `gamma` = 1:
//! 51 / 74 / 110 / 162), where a V-cycle of `A` itself does not converge at all. The solvers
//! use the Schur complement preconditioner of [`crate::schur`] instead (2-3 outer iterations from
//! 128^2 to 1024^2); this variant stays for comparison (`examples/gmg_bench.rs`).
//!
//! # New alpha
//! The pattern of `S` and the hierarchy's structure are kept; [`ScreenedPoisson::set_alpha`]
//! refills `S = c M - s L` and rebuilds the hierarchy's numeric values.

use crate::amg::{AggregationAmg, AmgOptions};
use crate::error::{GlattError, Result};
use crate::gmg::{GridMultigrid, MultigridOptions, Prolongation};
use crate::solver::Preconditioner;
use crate::sparse::CsrMatrix;
use std::sync::Arc;
use std::time::Instant;

/// The multigrid cycle of an inner operator (`S` here, `Sigma` of [`crate::schur`]): geometric
/// on grids, aggregation AMG on meshes.
#[derive(Debug, Clone)]
pub(crate) enum Cycle {
    Grid(GridMultigrid),
    Mesh(AggregationAmg),
    /// Given up to a device plan that holds its matrices ([`crate::schur::NaturalSchur::release_hierarchy`]):
    /// the number of levels it had; it applies NaN and rebuilds nothing.
    Released(usize),
}

impl Cycle {
    /// `z = V r` for the finest operator `a0` (the one the hierarchy was built for).
    pub(crate) fn apply(&self, a0: &CsrMatrix, r: &[f64], z: &mut [f64]) {
        match self {
            Cycle::Grid(mg) => mg.vcycle(a0, r, z),
            Cycle::Mesh(amg) => amg.apply(r, z),
            Cycle::Released(_) => z.iter_mut().for_each(|v| *v = f64::NAN),
        }
    }

    /// Rebuilds the numeric values for new values of `a0 = sum_k weights[k] C_k` (grids: from
    /// the kept components; meshes: a numeric AMG rebuild of `a0`).
    pub(crate) fn rebuild(&mut self, a0: &CsrMatrix, weights: &[f64]) -> Result<()> {
        match self {
            // Built without components (one-shot): the Galerkin products again.
            Cycle::Grid(mg) if mg.num_components() == 0 => mg.rebuild(a0),
            Cycle::Grid(mg) => mg.set_weights(a0, weights),
            Cycle::Mesh(amg) => amg.rebuild(a0),
            Cycle::Released(_) => Err(released_hierarchy()),
        }
    }

    pub(crate) fn levels(&self) -> usize {
        match self {
            Cycle::Grid(mg) => mg.num_levels(),
            Cycle::Mesh(amg) => amg.levels(),
            Cycle::Released(levels) => *levels,
        }
    }

    pub(crate) fn grid(&self) -> Option<&GridMultigrid> {
        match self {
            Cycle::Grid(mg) => Some(mg),
            _ => None,
        }
    }

    pub(crate) fn amg(&self) -> Option<&AggregationAmg> {
        match self {
            Cycle::Mesh(amg) => Some(amg),
            _ => None,
        }
    }

    /// Bytes of the grid hierarchy (the AMG does not report its own).
    pub(crate) fn memory_bytes(&self) -> usize {
        self.grid().map_or(0, GridMultigrid::memory_bytes)
    }
}

/// The error of a rebuild of a hierarchy given up to a device plan ([`Cycle::Released`]).
pub(crate) fn released_hierarchy() -> GlattError {
    GlattError::InvalidInput(
        "the multigrid hierarchy was released to a device plan: build the preconditioner anew".into(),
    )
}

/// `A' = ratio A + diag(shift)` in place, for a square `a` whose pattern holds every diagonal
/// entry ([`CsrMatrix::with_diagonal_component`]): how a one-shot preconditioner refills
/// `c M + s K` (`M` diagonal) for new weights from itself, without `K`'s and `M`'s values on
/// its pattern.
pub(crate) fn rescale_with_diagonal(a: &mut CsrMatrix, ratio: f64, shift: impl Fn(usize) -> f64) {
    let (rows, cols) = (a.row_ptr(), a.col_idx());
    let diagonal: Vec<Option<usize>> = (0..a.nrows())
        .map(|i| (rows[i]..rows[i + 1]).find(|&k| cols[k] as usize == i))
        .collect();
    let values = a.values_mut();
    values.iter_mut().for_each(|v| *v *= ratio);
    for (i, d) in diagonal.into_iter().enumerate() {
        if let Some(k) = d {
            values[k] += shift(i);
        }
    }
}

/// Checks that `interior` lists distinct unknowns of `0..n` in ascending order, and at least one
/// (`what` names the caller in the message).
pub(crate) fn check_interior(interior: &[usize], n: usize, what: &str) -> Result<()> {
    if interior.windows(2).any(|w| w[0] >= w[1]) || interior.last().is_some_and(|&i| i >= n) {
        return Err(GlattError::InvalidInput(format!(
            "{what}: interior unknowns must be distinct, ascending and in range"
        )));
    }
    if interior.is_empty() {
        return Err(GlattError::InvalidInput(format!(
            "{what}: laplacian-natural multigrid needs interior unknowns (this domain has none; the direct solver handles it)"
        )));
    }
    Ok(())
}

/// Checks that every mass is finite and positive.
pub(crate) fn check_masses(mass: &[f64], what: &str) -> Result<()> {
    match mass.iter().enumerate().find(|(_, m)| !(m.is_finite() && **m > 0.0)) {
        Some((i, m)) => Err(GlattError::InvalidInput(format!(
            "{what}: mass of unknown {i} is {m}; every unknown needs a positive mass"
        ))),
        None => Ok(()),
    }
}

/// The near-null vectors restricted to the unknowns `interior` (missing entries as 0).
pub(crate) fn restrict_near_null(near_null: &[Vec<f64>], interior: &[usize]) -> Vec<Vec<f64>> {
    near_null
        .iter()
        .map(|v| interior.iter().map(|&k| v.get(k).copied().unwrap_or(0.0)).collect())
        .collect()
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

/// What [`ScreenedPoisson::natural`] holds beyond `S_ii`.
#[derive(Debug, Clone)]
struct NaturalParts {
    /// The interior unknowns (rows of `L` that `Q_Ln` keeps), ascending.
    interior: Vec<usize>,
    /// The other unknowns, ascending.
    boundary: Vec<usize>,
    /// The full `L`, for the products `L_bi v_i` and `L_ib u_b`.
    l: CsrMatrix,
}

/// Weight of the boundary rows of `T` in [`ScreenedPoisson::natural`] (measured: 37 / 53 / 77 /
/// 112 PCG iterations at 64^2 ... 512^2 with 2, 51 / 74 / 110 / 162 with 1, about as with 2 for 3).
const NATURAL_BOUNDARY_WEIGHT: f64 = 2.0;

/// The preconditioner `z = V M V r` of the module docs for the `laplacian` smoothing system, or
/// `z = T~^-1 M T~^-T r` for `laplacian-natural`, at one alpha (PCG [`Preconditioner`] named
/// [`ScreenedPoisson::NAME`]).
#[derive(Debug, Clone)]
pub struct ScreenedPoisson {
    mass: Vec<f64>,
    /// `laplacian-natural`: `S` is `S_ii` on the interior unknowns.
    natural: Option<NaturalParts>,
    /// `S = c M - s L` on the pattern of `L` (which holds the diagonal).
    s: Arc<CsrMatrix>,
    /// `L` and `M` on the pattern of `s` (empty when built one-shot).
    l_values: Vec<f64>,
    m_values: Vec<f64>,
    /// Built one-shot ([`ScreenedPoisson::one_shot`]): no components, `l_values` and `m_values`
    /// empty.
    one_shot: bool,
    /// The alpha of `s`'s values (which a failed rebuild leaves filled; a one-shot refill
    /// rescales from it).
    s_alpha: f64,
    alpha: f64,
    cycle: Cycle,
    setup_seconds: f64,
    rebuild_seconds: f64,
}

/// `(c, s) = (sqrt(1 - alpha), sqrt(alpha))` for alpha in (0, 1).
fn weights(alpha: f64) -> Result<(f64, f64)> {
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(GlattError::InvalidAlpha(alpha));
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
        Self::build(l, mass, alpha, layout, None, false)
    }

    /// [`ScreenedPoisson::new`] for a solve at one alpha: on grids the hierarchy without the
    /// components `P^T M P` and `P^T L P` that make a new alpha an O(nnz) refill, and without
    /// `L`'s and `M`'s values on the pattern of `S` (at 1024^2, disk with two holes: 88 MB less
    /// in the set-up's resident set, 0.18 instead of 0.26 GB). A new alpha still works
    /// ([`ScreenedPoisson::set_alpha`]): `S` is refilled from itself, `S' = (s'/s) S + (c' - c s'/s) M`,
    /// and the Galerkin products are recomputed. Meshes build the same AMG either way.
    pub fn one_shot(l: &CsrMatrix, mass: &[f64], alpha: f64, layout: &ScreenedLayout<'_>) -> Result<Self> {
        Self::build(l, mass, alpha, layout, None, true)
    }

    /// The triangular factor preconditioner of `laplacian-natural` smoothing (module docs):
    /// `Q_Ln = L_i^T M_i^-1 L_i` with `interior` the unknowns `i` whose rows of `l` it keeps
    /// (ascending); the hierarchy is built for `S_ii` on them (`layout` describes all unknowns).
    pub fn natural(
        l: &CsrMatrix,
        mass: &[f64],
        interior: &[usize],
        alpha: f64,
        layout: &ScreenedLayout<'_>,
    ) -> Result<Self> {
        Self::build(l, mass, alpha, layout, Some(interior), false)
    }

    fn build(
        l_full: &CsrMatrix,
        mass_full: &[f64],
        alpha: f64,
        layout: &ScreenedLayout<'_>,
        interior: Option<&[usize]>,
        one_shot: bool,
    ) -> Result<Self> {
        let t = Instant::now();
        let n_full = l_full.nrows();
        if l_full.ncols() != n_full || mass_full.len() != n_full {
            return Err(GlattError::LengthMismatch {
                what: "screened Poisson: Laplacian and mass (one per unknown)".into(),
                expected: n_full,
                got: if l_full.ncols() != n_full {
                    l_full.ncols()
                } else {
                    mass_full.len()
                },
            });
        }
        let natural = match interior {
            None => None,
            Some(interior) => {
                check_interior(interior, n_full, "screened Poisson")?;
                let mut is_interior = vec![false; n_full];
                interior.iter().for_each(|&i| is_interior[i] = true);
                Some(NaturalParts {
                    interior: interior.to_vec(),
                    boundary: (0..n_full).filter(|&i| !is_interior[i]).collect(),
                    l: l_full.clone(),
                })
            }
        };
        // The unknowns S lives on: all, or the interior ones.
        let (l_sub, mass_sub, nodes_sub, near_null_sub);
        let (l, mass, layout): (&CsrMatrix, &[f64], ScreenedLayout<'_>) = match &natural {
            None => (l_full, mass_full, layout.clone()),
            Some(parts) => {
                let i = &parts.interior;
                l_sub = l_full.select(i, i)?;
                mass_sub = i.iter().map(|&k| mass_full[k]).collect::<Vec<f64>>();
                let sub_layout = match layout {
                    ScreenedLayout::Grid { rows, cols, nodes } => {
                        if nodes.len() != n_full {
                            return Err(GlattError::LengthMismatch {
                                what: "screened Poisson: grid nodes (one per unknown)".into(),
                                expected: n_full,
                                got: nodes.len(),
                            });
                        }
                        nodes_sub = i.iter().map(|&k| nodes[k]).collect::<Vec<_>>();
                        ScreenedLayout::Grid {
                            rows: *rows,
                            cols: *cols,
                            nodes: &nodes_sub,
                        }
                    }
                    ScreenedLayout::Mesh { near_null } => {
                        near_null_sub = restrict_near_null(near_null, i);
                        ScreenedLayout::Mesh {
                            near_null: &near_null_sub,
                        }
                    }
                };
                (&l_sub, &mass_sub, sub_layout)
            }
        };
        let layout = &layout;
        check_masses(mass_full, "screened Poisson")?;
        let (c, s_w) = weights(alpha)?;
        // The pattern of L plus the diagonal, with L's and M's values on it.
        let (mut s, l_values, m_values) = l.with_diagonal_component(mass)?;
        for ((v, lv), mv) in s.values_mut().iter_mut().zip(&l_values).zip(&m_values) {
            *v = c * mv - s_w * lv;
        }
        let cycle = match layout {
            ScreenedLayout::Grid { rows, cols, nodes } => {
                // A V-cycle: second-order operators need neither cubic transfer nor W-cycles.
                let options = MultigridOptions {
                    prolongation: Prolongation::Linear,
                    coarse_cycles: 1,
                    ..Default::default()
                };
                Cycle::Grid(if one_shot {
                    GridMultigrid::new(*rows, *cols, nodes, &s, &options)?
                } else {
                    GridMultigrid::with_components(*rows, *cols, nodes, &s, &[&m_values, &l_values], &options)?
                })
            }
            ScreenedLayout::Mesh { near_null } => {
                Cycle::Mesh(AggregationAmg::new(&s, near_null, &AmgOptions::default())?)
            }
        };
        // One-shot: no components; a new alpha refills S from itself and the mass of its rows.
        let (l_values, m_values) = if one_shot {
            (Vec::new(), Vec::new())
        } else {
            (l_values, m_values)
        };
        Ok(Self {
            mass: mass_full.to_vec(),
            natural,
            s: Arc::new(s),
            l_values,
            m_values,
            one_shot,
            s_alpha: alpha,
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
        // Until the hierarchy is rebuilt, the values belong to no alpha (a failed rebuild must
        // not let a later call with the old alpha return early).
        self.alpha = f64::NAN;
        if !self.one_shot {
            let s = Arc::make_mut(&mut self.s);
            for ((v, lv), mv) in s.values_mut().iter_mut().zip(&self.l_values).zip(&self.m_values) {
                *v = c * mv - s_w * lv;
            }
        } else {
            // S' = c' M - s' L = (s'/s) S + (c' - c s'/s) M, M diagonal.
            let (c0, s0) = weights(self.s_alpha)?;
            let ratio = s_w / s0;
            let shift = c - c0 * ratio;
            // The mass of S's rows: all unknowns', or the interior ones'.
            let (mass, natural) = (&self.mass, self.natural.as_ref());
            rescale_with_diagonal(Arc::make_mut(&mut self.s), ratio, |i| {
                shift * natural.map_or(mass[i], |nat| mass[nat.interior[i]])
            });
        }
        self.s_alpha = alpha;
        self.cycle.rebuild(&self.s, &[c, -s_w])?;
        self.alpha = alpha;
        self.rebuild_seconds = t.elapsed().as_secs_f64();
        Ok(())
    }

    /// Whether this is the triangular factor of `laplacian-natural` ([`ScreenedPoisson::natural`]).
    pub fn is_natural(&self) -> bool {
        self.natural.is_some()
    }

    /// The diagonal of `M` (all unknowns).
    pub fn mass(&self) -> &[f64] {
        &self.mass
    }

    /// The alpha the preconditioner is built for.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The screened Poisson operator `S = sqrt(1 - alpha) M - sqrt(alpha) L` (for
    /// [`ScreenedPoisson::natural`]: `S_ii` on the interior unknowns).
    pub fn operator(&self) -> &CsrMatrix {
        &self.s
    }

    /// [`ScreenedPoisson::operator`], shared: a device plan holds `S` without a copy (a later
    /// [`ScreenedPoisson::set_alpha`] then refills a copy of its own).
    pub fn shared_operator(&self) -> Arc<CsrMatrix> {
        self.s.clone()
    }

    /// Levels of the hierarchy for `S`, the finest included.
    pub fn levels(&self) -> usize {
        self.cycle.levels()
    }

    /// The grid hierarchy for `S` (grids only).
    pub fn grid_multigrid(&self) -> Option<&GridMultigrid> {
        self.cycle.grid()
    }

    /// The aggregation AMG hierarchy for `S` (meshes only).
    pub fn amg(&self) -> Option<&AggregationAmg> {
        self.cycle.amg()
    }

    /// Seconds the set-up took (assembly of `S`, hierarchy).
    pub fn setup_seconds(&self) -> f64 {
        self.setup_seconds
    }

    /// Seconds the last [`ScreenedPoisson::set_alpha`] took (0 before any).
    pub fn rebuild_seconds(&self) -> f64 {
        self.rebuild_seconds
    }

    /// Bytes held: `S` and its two component value arrays (none one-shot), the mass, and the
    /// grid hierarchy beyond `S` (the AMG hierarchy of meshes is not counted).
    pub fn memory_bytes(&self) -> usize {
        let s = self.s.memory_bytes();
        let own = s + (self.l_values.len() + self.m_values.len() + self.mass.len()) * 8;
        own + self.cycle.memory_bytes()
    }

    /// One V-cycle `z = V r` for `S` (`r`, `z`: one value per unknown of `S`).
    pub fn cycle(&self, r: &[f64], z: &mut [f64]) {
        self.cycle.apply(&self.s, r, z)
    }
}

impl ScreenedPoisson {
    /// Stationary V-cycles for `S z = r` from zero (three on grids, two on meshes;
    /// symmetric positive definite with `V`). The triangular factor of `laplacian-natural`
    /// amplifies the inner solves' error through its boundary rows: with one V-cycle per solve
    /// PCG stalls (residual 0.17 after 300 iterations at 129^2); on grids two suffice up to
    /// 129^2 (38 / 57 iterations against exact solves' 37 / 55 at 65^2 / 129^2) but not beyond
    /// (152 against 77 at 256^2, no convergence at 512^2), three give the exact solves' counts
    /// (recursive 1e-8 in 78 / 113 against 77 / 112 at 256^2 / 512^2). On meshes the AMG cycles
    /// are accurate enough with two (bump at alpha 1e-2: 41 iterations with two, three or four).
    fn inner_solve(&self, r: &[f64], z: &mut [f64]) {
        let cycles = match self.cycle {
            Cycle::Mesh(_) => 2,
            _ => 3,
        };
        self.cycle(r, z);
        let mut res = vec![0.0; r.len()];
        let mut d = vec![0.0; r.len()];
        for _ in 1..cycles {
            self.s.residual_into(z, r, &mut res);
            self.cycle(&res, &mut d);
            z.iter_mut().zip(&d).for_each(|(a, b)| *a += b);
        }
    }
}

impl Preconditioner for ScreenedPoisson {
    fn name(&self) -> &str {
        Self::NAME
    }

    /// `z = V M V r` (`laplacian`) or `z = T~^-1 M T~^-T r` (`laplacian-natural`).
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        let Some(nat) = &self.natural else {
            let mut t = vec![0.0; r.len()];
            self.cycle(r, &mut t);
            for (ti, mi) in t.iter_mut().zip(&self.mass) {
                *ti *= mi;
            }
            self.cycle(&t, z);
            return;
        };
        let (c, s) = ((1.0 - self.alpha).sqrt(), self.alpha.sqrt());
        let n = r.len();
        let ni = nat.interior.len();
        let boundary_diag = |b: usize| NATURAL_BOUNDARY_WEIGHT * c * self.mass[b];
        // v = T^-T r: v_i = S_ii^-1 r_i, v_b = (r_b + s L_bi v_i) / (gamma c m_b).
        let r_i: Vec<f64> = nat.interior.iter().map(|&k| r[k]).collect();
        let mut v_i = vec![0.0; ni];
        self.inner_solve(&r_i, &mut v_i);
        let mut v = vec![0.0; n];
        for (&k, &x) in nat.interior.iter().zip(&v_i) {
            v[k] = x;
        }
        let lv = nat.l.mul_vec(&v);
        for &b in &nat.boundary {
            v[b] = (r[b] + s * lv[b]) / boundary_diag(b);
        }
        // y = M v; u = T^-1 y: u_b = y_b / (gamma c m_b), u_i = S_ii^-1 (y_i + s L_ib u_b).
        let y: Vec<f64> = v.iter().zip(&self.mass).map(|(x, m)| x * m).collect();
        z.iter_mut().for_each(|x| *x = 0.0);
        for &b in &nat.boundary {
            z[b] = y[b] / boundary_diag(b);
        }
        let lu = nat.l.mul_vec(z);
        let rhs_i: Vec<f64> = nat.interior.iter().map(|&k| y[k] + s * lu[k]).collect();
        let mut u_i = vec![0.0; ni];
        self.inner_solve(&rhs_i, &mut u_i);
        for (&k, &x) in nat.interior.iter().zip(&u_i) {
            z[k] = x;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::amg::affine_near_null_space;
    use crate::fd::fd_graph_laplacian;
    use crate::grid::disk_two_holes;
    use crate::mesh::TriMesh;
    use crate::solver::{dot, pcg, relative_residual, IdentityPreconditioner};
    use crate::{Discretization, Energy, GridDomain};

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

    /// The layout of grid `g`'s unknowns.
    fn grid_layout(g: &GridDomain) -> ScreenedLayout<'_> {
        ScreenedLayout::Grid {
            rows: g.rows(),
            cols: g.cols(),
            nodes: g.nodes(),
        }
    }

    /// Asserts that `a` and `b` apply the same preconditioner to `r` (to `1e-10` of its size).
    fn assert_applies_alike(a: &ScreenedPoisson, b: &ScreenedPoisson, r: &[f64]) {
        let (mut z1, mut z2) = (vec![0.0; r.len()], vec![0.0; r.len()]);
        a.apply(r, &mut z1);
        b.apply(r, &mut z2);
        let diff = z1.iter().zip(&z2).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        let scale = z2.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(diff <= 1e-10 * scale, "difference {diff} of {scale}");
    }

    /// A new alpha only refills values: the result equals a preconditioner built at that alpha.
    /// `S` handed out shared ([`ScreenedPoisson::shared_operator`], as device plans hold it)
    /// keeps the old alpha's values: the refill writes a copy of its own.
    #[test]
    fn set_alpha_equals_a_fresh_build() {
        let g = disk_two_holes(41);
        let l = fd_graph_laplacian(&g).expect("K");
        let mass = g.mass_diagonal();
        let layout = grid_layout(&g);
        let mut p = ScreenedPoisson::new(&l, &mass, 1e-3, &layout).expect("preconditioner");
        let held = p.shared_operator();
        assert!(std::ptr::eq(&*held, p.operator()));
        p.set_alpha(2e-2).expect("rebuild");
        let first = ScreenedPoisson::new(&l, &mass, 1e-3, &layout).expect("preconditioner");
        assert!(!std::ptr::eq(&*held, p.operator()) && *held == *first.operator());
        let fresh = ScreenedPoisson::new(&l, &mass, 2e-2, &layout).expect("preconditioner");
        assert_applies_alike(&p, &fresh, &rhs(mass.len()));
        assert!(p.set_alpha(1.0).is_err() && p.set_alpha(f64::NAN).is_err());
    }

    /// A one-shot build holds less and applies the same V-cycles as the full one (its Galerkin
    /// products summed otherwise: to rounding), before and after a new alpha.
    #[test]
    fn a_one_shot_build_is_leaner_and_applies_alike() {
        let g = disk_two_holes(41);
        let l = fd_graph_laplacian(&g).expect("K");
        let mass = g.mass_diagonal();
        let layout = grid_layout(&g);
        let r = rhs(mass.len());
        let mut lean = ScreenedPoisson::one_shot(&l, &mass, 1e-3, &layout).expect("one-shot");
        let full = ScreenedPoisson::new(&l, &mass, 1e-3, &layout).expect("full");
        assert!(
            lean.memory_bytes() * 10 < full.memory_bytes() * 7,
            "{} against {}",
            lean.memory_bytes(),
            full.memory_bytes()
        );
        assert_applies_alike(&lean, &full, &r);
        for alpha in [2e-2, 0.4, 1e-3] {
            lean.set_alpha(alpha).expect("new alpha");
            let fresh = ScreenedPoisson::new(&l, &mass, alpha, &layout).expect("fresh");
            let s_diff = lean
                .operator()
                .values()
                .iter()
                .zip(fresh.operator().values())
                .map(|(a, b)| (a - b).abs() / b.abs().max(1e-300))
                .fold(0.0, f64::max);
            assert!(s_diff <= 1e-13, "alpha {alpha}: S differs by {s_diff:e}");
            assert_applies_alike(&lean, &fresh, &r);
        }
        assert!(lean.set_alpha(1.0).is_err());
    }

    fn natural_iterations(n: usize, alpha: f64) -> usize {
        let g = disk_two_holes(n);
        let q = g.energy_matrix(Energy::LaplacianNatural).expect("Q");
        let mass = g.mass_diagonal();
        let a = q
            .add_scaled(alpha, &CsrMatrix::from_diagonal(&mass), 1.0 - alpha)
            .expect("A");
        let l = fd_graph_laplacian(&g).expect("K");
        let layout = ScreenedLayout::Grid {
            rows: n,
            cols: n,
            nodes: g.nodes(),
        };
        let p = ScreenedPoisson::natural(&l, &mass, &g.laplacian_interior(), alpha, &layout).expect("set-up");
        assert!(p.is_natural() && p.operator().nrows() < a.nrows());
        // Symmetric positive definite.
        let u = rhs(a.nrows());
        let v: Vec<f64> = u.iter().rev().map(|x| x * 0.7 + 0.1).collect();
        let (mut pu, mut pv) = (vec![0.0; u.len()], vec![0.0; u.len()]);
        p.apply(&u, &mut pu);
        p.apply(&v, &mut pv);
        let (vpu, upv) = (dot(&v, &pu), dot(&u, &pv));
        assert!((vpu - upv).abs() <= 1e-10 * vpu.abs().max(upv.abs()), "{vpu} vs {upv}");
        assert!(dot(&u, &pu) > 0.0);
        let b = rhs(a.nrows());
        let mut x = vec![0.0; a.nrows()];
        let info = pcg(&a, &p, &b, &mut x, 1e-8, 300, &mut |_| true).expect("converges");
        assert!(relative_residual(&a, &x, &b) <= 1e-8);
        info.iterations
    }

    /// `laplacian-natural`: the triangular factor converges where a V-cycle of `A` does not,
    /// in iterations growing about like `h^-1/2`.
    #[test]
    fn natural_factor_converges_on_grids() {
        let small = natural_iterations(65, 1e-3);
        let large = natural_iterations(129, 1e-3);
        eprintln!("laplacian-natural, triangular factor: {small} / {large} iterations at 65^2 / 129^2");
        assert!(small <= 60 && large <= 80, "iterations {small} / {large}");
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
