//! A preconditioner for `laplacian-natural` smoothing through the Schur complement of its
//! boundary-free part: the Woodbury identity with a multigrid solve of a clamped fourth-order
//! operator on the interior unknowns.
//!
//! # The identity
//! The `laplacian-natural` smoothing system (paper eq. (23)) is
//! `A = (1 - alpha) M + alpha L_i^T M_i^-1 L_i`, where `L_i` holds the rows of the Laplacian `L`
//! at the interior unknowns `i` (all columns) and `M_i` their masses. With `C = (1 - alpha) M`
//! (diagonal), `U = L_i^T` and `D = M_i / alpha`, `A = C + U D^-1 U^T`, and the Woodbury identity
//! gives
//!
//! `A^-1 r = C^-1 r - C^-1 L_i^T y`,  `Sigma y = alpha L_i C^-1 r`,
//!
//! `Sigma = M_i + alpha / (1 - alpha) L_i M^-1 L_i^T` (on the interior unknowns only).
//!
//! `Q_Ln`'s null space (every discrete harmonic function, as many as there are boundary
//! unknowns) is what makes multigrid on `A` itself fail; `Sigma` has none: its fourth-order part
//! `L_i M^-1 L_i^T` is the squared Laplacian of interior functions extended by zero, measured at
//! every unknown, boundary ones included, a clamped plate (`y = 0` and `dy/dn = 0` in the limit),
//! positive definite, with smooth low modes. Galerkin multigrid handles it: cubic prolongation
//! on grids ([`GridMultigrid`] over the interior nodes), smoothed aggregation on meshes
//! ([`AggregationAmg`], the affine near-null vectors restricted to the interior). PCG on `Sigma`
//! with that cycle needs about 15 iterations to a relative residual of `1e-14`, whatever the grid
//! size (measured from 128^2 to 1024^2, `examples/gmg_bench.rs`; 22 at 2048^2).
//!
//! # Why an outer PCG
//! The map `y -> C^-1 L_i^T y` amplifies the interior solve's error at the boundary: rounding in
//! `Sigma y` leaves low-frequency errors in `y` of relative size `eps ||Sigma|| / lambda_min`,
//! which `L_i^T` does not damp on the boundary rows, so one Woodbury solve leaves a residual of
//! `A` of about 2e-6 / 3e-5 / 6e-4 / 3e-2 at 128^2 / 256^2 / 512^2 / 1024^2 (alpha 1e-3), however
//! accurately `Sigma` is solved. [`NaturalSchur`] is therefore a preconditioner for PCG on `A`
//! (whose f64 residual is what the solve is judged by): each application solves `Sigma` by inner
//! PCG to [`NaturalSchur::INNER_TOLERANCE`] (`1e-14`), and the outer PCG converges in 2 / 2 / 2 /
//! 3 iterations (30 / 30 / 30 / 47 inner) at 128^2 / 256^2 / 512^2 / 1024^2, the last two at the
//! round-off floor of `A` (alpha 1e-3; 6 outer iterations at 2048^2 reach 1.8e-5). The inner
//! solve is not linear in `r`, so the outer PCG is the restarted, residual-checked
//! [`crate::solver::pcg`]. Looser inner solves cost outer iterations (inner `1e-12`: 2 / 3 / 5
//! at 256^2 / 512^2 / 1024^2; `1e-10`: 4 / 7 at 256^2 / 512^2; `1e-8`: 17 at 256^2 and no
//! convergence at 512^2): a Woodbury inverse with an inner error `e` per mode is off by
//! `1 + e sigma^2` in modes where `sigma^2`, the ratio of the fourth-order to the mass term,
//! reaches `1e8`. An inner solve that ends above [`NaturalSchur::INNER_FAILURE`] fails.
//!
//! # New alpha
//! The patterns of `Sigma` and the hierarchy are kept: [`NaturalSchur::set_alpha`] refills
//! `Sigma = M_i + alpha / (1 - alpha) G` from its two components and rebuilds the hierarchy's
//! numeric values.

use crate::amg::{AggregationAmg, AmgOptions};
use crate::error::{GlattError, Result};
use crate::gmg::{GridMultigrid, MultigridOptions};
use crate::screened::{
    check_interior, check_masses, released_hierarchy, rescale_with_diagonal, restrict_near_null, Cycle, ScreenedLayout,
};
use crate::solver::{pcg, pcg_recursive, Preconditioner, Progress, SolveStats, StopRule};
use crate::sparse::CsrMatrix;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// The Schur complement preconditioner of `laplacian-natural` smoothing (module docs): `z = A~^-1 r`
/// by the Woodbury identity with an inner multigrid-PCG solve of `Sigma`.
#[derive(Debug)]
pub struct NaturalSchur {
    /// `L_i` (`n_i x n`; `L_i^T y` by [`CsrMatrix::mul_transpose_vec`], without `L_i^T`).
    l_i: CsrMatrix,
    /// The diagonal of `M` (`n`).
    mass: Vec<f64>,
    /// `Sigma = M_i + rho G` on the pattern of `G = L_i M^-1 L_i^T` plus the diagonal.
    sigma: Arc<CsrMatrix>,
    /// `G` and `M_i` on the pattern of `sigma` (empty when built one-shot).
    g_values: Vec<f64>,
    m_values: Vec<f64>,
    /// Built one-shot ([`NaturalSchur::one_shot`]): `M_i` (one mass per interior unknown) in
    /// place of the components; a new alpha rescales `sigma` from itself.
    mass_i: Option<Vec<f64>>,
    /// The weight `rho` of `G` in `sigma`'s values (which a failed rebuild leaves filled).
    sigma_rho: f64,
    alpha: f64,
    cycle: Cycle,
    inner_tolerance: f64,
    inner_max_iterations: usize,
    /// Inner PCG iterations since the last [`NaturalSchur::take_inner_iterations`].
    inner_iterations: AtomicUsize,
    /// The bits of the worst relative residual of an inner solve that missed
    /// [`NaturalSchur::INNER_FAILURE`] since the last [`NaturalSchur::take_inner_failure`] (0:
    /// none); while set, applications return NaN, so that the outer PCG stops at once.
    inner_failure: AtomicU64,
    setup_seconds: f64,
    rebuild_seconds: f64,
}

impl Clone for NaturalSchur {
    fn clone(&self) -> Self {
        Self {
            l_i: self.l_i.clone(),
            mass: self.mass.clone(),
            sigma: self.sigma.clone(),
            g_values: self.g_values.clone(),
            m_values: self.m_values.clone(),
            mass_i: self.mass_i.clone(),
            sigma_rho: self.sigma_rho,
            alpha: self.alpha,
            cycle: self.cycle.clone(),
            inner_tolerance: self.inner_tolerance,
            inner_max_iterations: self.inner_max_iterations,
            inner_iterations: AtomicUsize::new(self.inner_iterations.load(Ordering::Relaxed)),
            inner_failure: AtomicU64::new(self.inner_failure.load(Ordering::Relaxed)),
            setup_seconds: self.setup_seconds,
            rebuild_seconds: self.rebuild_seconds,
        }
    }
}

/// An inner solve of [`NaturalSchur::woodbury`]: `(g, y)` solves `Sigma y = g` into `y` and
/// returns its iterations and relative residual.
pub type InnerSolve<'a> = dyn FnMut(&[f64], &mut [f64]) -> (usize, f64) + 'a;

/// `alpha / (1 - alpha)`, the weight of `G` in `Sigma`, for alpha in (0, 1).
fn sigma_weight(alpha: f64) -> Result<f64> {
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(GlattError::InvalidAlpha(alpha));
    }
    Ok(alpha / (1.0 - alpha))
}

impl NaturalSchur {
    /// The name statistics report for this preconditioner.
    pub const NAME: &'static str = "schur-complement multigrid";

    /// Relative residual the inner PCG on `Sigma` stops at (module docs: at `1e-14` the outer PCG
    /// needs 2-3 iterations from 128^2 to 1024^2, looser inner solves need more).
    pub const INNER_TOLERANCE: f64 = 1e-14;

    /// Inner PCG iterations per application at most (about 15 on grids, 22 at 2048^2; with the
    /// AMG of `bump-domain` and `face` 22-55 on the CPU, and on the device up to 80 for `face` at
    /// alpha 1e-2, where its Chebyshev smoothing converges more slowly).
    pub const INNER_MAX_ITERATIONS: usize = 120;

    /// An inner solve whose relative residual stays above this fails the application (the
    /// Woodbury inverse is then off by far more than its own size in the stiff modes, and the
    /// outer PCG crawls or diverges: inner `1e-8` does not converge at 512^2; capped at 60
    /// iterations, the AMG of `Sigma` on `beetle`'s slivers left the outer residual at 23 after 5
    /// outer iterations). The outer solve then stops with an error that says so.
    pub const INNER_FAILURE: f64 = 1e-10;

    /// Builds `Sigma` and its hierarchy. `l` is the (full, `n x n`) Laplacian whose rows at
    /// `interior` (ascending) `Q_Ln = L_i^T M_i^-1 L_i` keeps, `mass` the diagonal of `M`;
    /// `layout` describes all `n` unknowns (grid nodes, or the mesh's near-null vectors, which
    /// are restricted to the interior here).
    pub fn new(
        l: &CsrMatrix,
        mass: &[f64],
        interior: &[usize],
        alpha: f64,
        layout: &ScreenedLayout<'_>,
    ) -> Result<Self> {
        Self::build(l, mass, interior, alpha, layout, false)
    }

    /// [`NaturalSchur::new`] for a solve at one alpha: on grids the hierarchy of `Sigma` without
    /// the Galerkin products of its components `M_i` and `G` on every level (the products'
    /// numeric work for one set of values instead of three, and 16 bytes less per coarse
    /// entry), and on grids and meshes without `G`'s and `M_i`'s values on `Sigma`'s pattern
    /// (16 bytes per entry of `Sigma`). A new alpha still works: `Sigma' = (rho'/rho) Sigma +
    /// (1 - rho'/rho) M_i` (`M_i` diagonal), then the Galerkin products anew
    /// ([`GridMultigrid::rebuild`]) or the AMG's values.
    pub fn one_shot(
        l: &CsrMatrix,
        mass: &[f64],
        interior: &[usize],
        alpha: f64,
        layout: &ScreenedLayout<'_>,
    ) -> Result<Self> {
        Self::build(l, mass, interior, alpha, layout, true)
    }

    fn build(
        l: &CsrMatrix,
        mass: &[f64],
        interior: &[usize],
        alpha: f64,
        layout: &ScreenedLayout<'_>,
        one_shot: bool,
    ) -> Result<Self> {
        let t = Instant::now();
        let n = l.nrows();
        if l.ncols() != n || mass.len() != n {
            return Err(GlattError::LengthMismatch {
                what: "schur complement: Laplacian and mass (one per unknown)".into(),
                expected: n,
                got: if l.ncols() != n { l.ncols() } else { mass.len() },
            });
        }
        check_interior(interior, n, "schur complement")?;
        check_masses(mass, "schur complement")?;
        let rho = sigma_weight(alpha)?;
        let all: Vec<usize> = (0..n).collect();
        let l_i = l.select(interior, &all)?;
        let inv_mass: Vec<f64> = mass.iter().map(|m| 1.0 / m).collect();
        let g = l_i.weighted_gram(&inv_mass)?;
        let mass_i: Vec<f64> = interior.iter().map(|&k| mass[k]).collect();
        let (sigma, g_values, m_values) = if one_shot {
            // `Sigma = rho G + M_i` in `G`'s own storage (the same values as `fill`'s), on the
            // pattern `with_diagonal_component` gives: without the components, which would hold
            // two more copies of its values while the hierarchy is built (0.13 GB at 1024^2).
            let mut sigma = if (0..g.nrows()).all(|i| g.position(i, i).is_some()) {
                g
            } else {
                g.add_scaled(1.0, &CsrMatrix::from_diagonal(&mass_i), 0.0)?
            };
            rescale_with_diagonal(&mut sigma, rho, |i| mass_i[i]);
            (sigma, Vec::new(), Vec::new())
        } else {
            let (mut sigma, g_values, m_values) = g.into_with_diagonal_component(&mass_i)?;
            fill(&mut sigma, &g_values, &m_values, rho);
            (sigma, g_values, m_values)
        };
        let cycle = match layout {
            ScreenedLayout::Grid { rows, cols, nodes } => {
                if nodes.len() != n {
                    return Err(GlattError::LengthMismatch {
                        what: "schur complement: grid nodes (one per unknown)".into(),
                        expected: n,
                        got: nodes.len(),
                    });
                }
                let nodes_i: Vec<(usize, usize)> = interior.iter().map(|&k| nodes[k]).collect();
                // Fourth order: cubic prolongation and the W-cycle below level 1 (the defaults).
                let options = MultigridOptions::default();
                Cycle::Grid(if one_shot {
                    GridMultigrid::new(*rows, *cols, &nodes_i, &sigma, &options)?
                } else {
                    GridMultigrid::with_components(*rows, *cols, &nodes_i, &sigma, &[&m_values, &g_values], &options)?
                })
            }
            ScreenedLayout::Mesh { near_null } => {
                let near_null_i = restrict_near_null(near_null, interior);
                Cycle::Mesh(AggregationAmg::new(&sigma, &near_null_i, &AmgOptions::default())?)
            }
        };
        // One-shot: `M_i` instead of the two components on `sigma`'s pattern (at 1024^2 0.25 GB).
        let mass_i = one_shot.then_some(mass_i);
        Ok(Self {
            l_i,
            mass: mass.to_vec(),
            sigma: Arc::new(sigma),
            g_values,
            m_values,
            mass_i,
            sigma_rho: rho,
            alpha,
            cycle,
            inner_tolerance: Self::INNER_TOLERANCE,
            inner_max_iterations: Self::INNER_MAX_ITERATIONS,
            inner_iterations: AtomicUsize::new(0),
            inner_failure: AtomicU64::new(0),
            setup_seconds: t.elapsed().as_secs_f64(),
            rebuild_seconds: 0.0,
        })
    }

    /// Refills `Sigma` for a new alpha and rebuilds the hierarchy's numeric values (structure
    /// kept).
    pub fn set_alpha(&mut self, alpha: f64) -> Result<()> {
        if alpha == self.alpha {
            return Ok(());
        }
        let t = Instant::now();
        let rho = sigma_weight(alpha)?;
        if self.hierarchy_released() {
            // Nothing to rebuild: Sigma keeps the values the device plan was made for.
            return Err(released_hierarchy());
        }
        // Until the hierarchy is rebuilt, the values belong to no alpha (a failed rebuild must
        // not let a later call with the old alpha return early).
        self.alpha = f64::NAN;
        match &self.mass_i {
            None => fill(Arc::make_mut(&mut self.sigma), &self.g_values, &self.m_values, rho),
            // Sigma' = M_i + rho' G = (rho'/rho) Sigma + (1 - rho'/rho) M_i, M_i diagonal.
            Some(mass_i) => {
                let ratio = rho / self.sigma_rho;
                rescale_with_diagonal(Arc::make_mut(&mut self.sigma), ratio, |i| (1.0 - ratio) * mass_i[i]);
            }
        }
        self.sigma_rho = rho;
        self.cycle.rebuild(&self.sigma, &[1.0, rho])?;
        self.alpha = alpha;
        self.rebuild_seconds = t.elapsed().as_secs_f64();
        Ok(())
    }

    /// The alpha of the current values.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// `Sigma` (`n_i x n_i`).
    pub fn sigma(&self) -> &CsrMatrix {
        &self.sigma
    }

    /// [`NaturalSchur::sigma`], shared: a device plan holds `Sigma` without a copy (a later
    /// [`NaturalSchur::set_alpha`] then refills a copy of its own).
    pub fn shared_sigma(&self) -> Arc<CsrMatrix> {
        self.sigma.clone()
    }

    /// Gives up the hierarchy of `Sigma` to a device plan built from it (which shares its
    /// matrices and, dropping its host copies at the upload, then holds the only ones the device
    /// needs): what is left applies the Woodbury identity with the device's inner solves
    /// (`GpuNaturalSchur`), while this preconditioner's own applications return NaN (the outer
    /// PCG fails at once) and [`NaturalSchur::set_alpha`] errors. For one-shot device solves.
    pub fn release_hierarchy(&mut self) {
        self.cycle = Cycle::Released(self.cycle.levels());
    }

    /// Whether [`NaturalSchur::release_hierarchy`] gave the hierarchy up.
    pub fn hierarchy_released(&self) -> bool {
        matches!(self.cycle, Cycle::Released(_))
    }

    /// Levels of the hierarchy of `Sigma`, the finest included.
    pub fn levels(&self) -> usize {
        self.cycle.levels()
    }

    /// Seconds the construction took.
    pub fn setup_seconds(&self) -> f64 {
        self.setup_seconds
    }

    /// Seconds the last [`NaturalSchur::set_alpha`] took.
    pub fn rebuild_seconds(&self) -> f64 {
        self.rebuild_seconds
    }

    /// Bytes held: `L_i`, `Sigma` with its components and the grid hierarchy.
    pub fn memory_bytes(&self) -> usize {
        let csr = CsrMatrix::memory_bytes;
        let own = csr(&self.l_i)
            + csr(&self.sigma)
            + (self.g_values.len() * 2 + self.mass.len()) * 8
            + self.mass_i.as_ref().map_or(0, |m| m.len() * 8);
        own + self.cycle.memory_bytes()
    }

    /// Sets the inner solve's relative tolerance and iteration cap (for experiments; the
    /// defaults are [`NaturalSchur::INNER_TOLERANCE`] and [`NaturalSchur::INNER_MAX_ITERATIONS`]).
    pub fn set_inner(&mut self, tolerance: f64, max_iterations: usize) -> Result<()> {
        if !(tolerance > 0.0 && tolerance < 1.0) || max_iterations == 0 {
            return Err(GlattError::InvalidInput(format!(
                "schur complement: inner tolerance {tolerance} must lie in (0, 1) and the cap {max_iterations} be positive"
            )));
        }
        self.inner_tolerance = tolerance;
        self.inner_max_iterations = max_iterations;
        Ok(())
    }

    /// The inner PCG iterations of every application since the last
    /// [`NaturalSchur::take_inner_iterations`] (which [`NaturalSchur::solve_each`] calls when it
    /// starts), without resetting the count: what a progress callback of a running solve reads.
    pub fn inner_iterations(&self) -> usize {
        self.inner_iterations.load(Ordering::Relaxed)
    }

    /// The inner PCG iterations of every application since the last call, and resets the count.
    pub fn take_inner_iterations(&self) -> usize {
        self.inner_iterations.swap(0, Ordering::Relaxed)
    }

    /// The worst relative residual of an inner solve that missed [`NaturalSchur::INNER_FAILURE`]
    /// since the last call (`None`: every inner solve met it), and clears it.
    pub fn take_inner_failure(&self) -> Option<f64> {
        match self.inner_failure.swap(0, Ordering::Relaxed) {
            0 => None,
            bits => Some(f64::from_bits(bits)),
        }
    }

    /// The outer PCG on the smoothing system `a` for every right-hand side (from `guesses` where
    /// given), preconditioned by `precond`: this preconditioner, or a wrapper that runs its inner
    /// solves elsewhere (the device's `GpuNaturalSchur`). Each right-hand side starts with no
    /// inner failure on record (a failure in a solve that still met its tolerance must not stop
    /// the next one); a solve stopped by one returns the error with the inner figures. Adds the
    /// outer iterations, the largest residual, the round-off floor, the inner iterations and the
    /// solve time to `stats`; the inner count is taken whether or not the solve succeeded.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_each(
        &self,
        precond: &dyn Preconditioner,
        a: &CsrMatrix,
        rhs: &[Vec<f64>],
        guesses: Option<&[Vec<f64>]>,
        rule: StopRule,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
        stats: &mut SolveStats,
    ) -> Result<Vec<Vec<f64>>> {
        let t = Instant::now();
        let n = a.nrows();
        self.take_inner_iterations();
        let mut out = Vec::with_capacity(rhs.len());
        for (j, b) in rhs.iter().enumerate() {
            let mut x = match guesses.and_then(|g| g.get(j)) {
                Some(g) if g.len() == n => g.clone(),
                _ => vec![0.0; n],
            };
            self.take_inner_failure();
            let solved = pcg(a, precond, b, &mut x, rule, max_iterations, &mut |p| {
                progress(Progress { rhs: j, ..p })
            });
            let info = match (solved, self.take_inner_failure()) {
                (Ok(info), _) => info,
                (Err(e), failure) => {
                    self.take_inner_iterations();
                    return Err(match failure {
                        Some(res) => self.failure_error(e, res),
                        None => e,
                    });
                }
            };
            stats.note_roundoff(info.roundoff_floor);
            stats.iterations += info.iterations;
            stats.relative_residual = stats.relative_residual.max(info.relative_residual);
            out.push(x);
        }
        stats.inner_iterations = Some(self.take_inner_iterations());
        stats.solve_seconds = t.elapsed().as_secs_f64();
        Ok(out)
    }

    /// The error of an outer solve that stopped because an inner solve failed: `outer`'s figures,
    /// the inner residual reached and the advice to use the direct solver.
    fn failure_error(&self, outer: GlattError, inner_residual: f64) -> GlattError {
        match outer {
            GlattError::NotConverged {
                solver,
                iterations,
                relative_residual,
                tol,
                roundoff_floor,
            } => GlattError::NotConverged {
                solver: format!(
                    "{solver}: its inner multigrid solve of the interior operator reached only {inner_residual:.1e} \
                     (it needs {:.0e}; use the direct solver for this domain)",
                    self.inner_tolerance
                ),
                iterations,
                relative_residual,
                tol,
                roundoff_floor,
            },
            other => other,
        }
    }

    /// The grid hierarchy of `Sigma` (grids), for a device V-cycle.
    pub fn grid_multigrid(&self) -> Option<&GridMultigrid> {
        self.cycle.grid()
    }

    /// The aggregation AMG hierarchy of `Sigma` (meshes), for a device V-cycle.
    pub fn amg(&self) -> Option<&AggregationAmg> {
        self.cycle.amg()
    }

    /// The inner solve's relative tolerance and iteration cap.
    pub fn inner(&self) -> (f64, usize) {
        (self.inner_tolerance, self.inner_max_iterations)
    }

    /// The Woodbury application `z = C^-1 r - C^-1 L_i^T y` with `y` from
    /// `inner(g, y)`, which solves `Sigma y = g` for `g = alpha L_i C^-1 r` and returns its
    /// iterations (added to the inner count) and relative residual. [`Preconditioner::apply`]
    /// passes the CPU inner PCG; a device solve can be passed instead. An inner residual above
    /// [`NaturalSchur::INNER_FAILURE`] (or a failure recorded earlier and not yet taken) makes
    /// `z` NaN.
    pub fn woodbury(&self, r: &[f64], z: &mut [f64], inner: &mut InnerSolve<'_>) {
        if self.inner_failure.load(Ordering::Relaxed) != 0 {
            z.iter_mut().for_each(|v| *v = f64::NAN);
            return;
        }
        let c = 1.0 - self.alpha;
        let t: Vec<f64> = r.iter().zip(&self.mass).map(|(ri, mi)| ri / (c * mi)).collect();
        let mut g = self.l_i.mul_vec(&t);
        g.iter_mut().for_each(|v| *v *= self.alpha);
        let mut y = vec![0.0; g.len()];
        let (its, res) = inner(&g, &mut y);
        self.inner_iterations.fetch_add(its, Ordering::Relaxed);
        if res.is_nan() || res > Self::INNER_FAILURE {
            let bits = if res.is_nan() {
                f64::INFINITY.to_bits()
            } else {
                res.to_bits()
            };
            self.inner_failure.fetch_max(bits, Ordering::Relaxed);
            z.iter_mut().for_each(|v| *v = f64::NAN);
            return;
        }
        // Serial, and equal bit for bit to the product by `L_i^T` in CSR.
        let ly = self.l_i.mul_transpose_vec(&y);
        for (((zi, ti), li), mi) in z.iter_mut().zip(&t).zip(&ly).zip(&self.mass) {
            *zi = ti - li / (c * mi);
        }
    }

    /// One cycle of the hierarchy for `Sigma`: `z = V r`.
    fn cycle(&self, r: &[f64], z: &mut [f64]) {
        self.cycle.apply(&self.sigma, r, z)
    }

    /// PCG on `Sigma y = g` from zero with the cycle, to the inner tolerance (recursive
    /// residual) or the cap ([`crate::solver::pcg_recursive`]); returns the iterations and the
    /// recursive relative residual.
    fn inner_solve(&self, g: &[f64], y: &mut [f64]) -> (usize, f64) {
        pcg_recursive(
            &*self.sigma,
            &mut |r, z| self.cycle(r, z),
            g,
            y,
            self.inner_tolerance,
            self.inner_max_iterations,
        )
    }
}

/// `Sigma = M_i + rho G` from the components.
fn fill(sigma: &mut CsrMatrix, g_values: &[f64], m_values: &[f64], rho: f64) {
    for ((v, g), m) in sigma.values_mut().iter_mut().zip(g_values).zip(m_values) {
        *v = m + rho * g;
    }
}

impl Preconditioner for NaturalSchur {
    fn name(&self) -> &str {
        Self::NAME
    }

    /// `t = C^-1 r`, `Sigma y = alpha L_i t` (inner PCG), `z = t - C^-1 L_i^T y`.
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        self.woodbury(r, z, &mut |g, y| self.inner_solve(g, y));
    }

    /// Every outer iteration (each is a whole inner solve; 1-3 in all up to 1024^2).
    fn report_every(&self) -> usize {
        1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fd::{fd_graph_laplacian, laplacian_energy_natural};
    use crate::grid::GridDomain;
    use crate::solver::{pcg, relative_residual, DirectSolver, StopRule};

    fn disk(n: usize) -> GridDomain {
        let h = 1.0 / (n - 1) as f64;
        GridDomain::from_fn(n, n, h, |x, y| {
            (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
        })
        .unwrap()
    }

    fn system(g: &GridDomain, alpha: f64) -> (CsrMatrix, Vec<f64>, NaturalSchur) {
        let n = g.num_unknowns();
        let h2 = g.spacing() * g.spacing();
        let q = laplacian_energy_natural(g).unwrap();
        let a = q
            .scaled(alpha)
            .add_scaled(1.0, &CsrMatrix::from_diagonal(&vec![(1.0 - alpha) * h2; n]), 1.0)
            .unwrap();
        let l = fd_graph_laplacian(g).unwrap();
        let layout = ScreenedLayout::Grid {
            rows: g.rows(),
            cols: g.cols(),
            nodes: g.nodes(),
        };
        let s = NaturalSchur::new(&l, &vec![h2; n], &g.laplacian_interior(), alpha, &layout).expect("schur");
        (a, vec![h2; n], s)
    }

    fn noisy(g: &GridDomain) -> Vec<f64> {
        g.positions()
            .iter()
            .enumerate()
            .map(|(i, p)| (6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.3 * (((i * 7919) % 101) as f64 / 101.0 - 0.5))
            .collect()
    }

    /// With an inner solve to the tolerance, the preconditioner is `A^-1` up to the inner error:
    /// `A z` reproduces `r` closely.
    #[test]
    fn woodbury_inverts_the_system() {
        let g = disk(64);
        let (a, mass, s) = system(&g, 1e-2);
        assert!(s.levels() >= 2, "a multigrid hierarchy, not a single exact level");
        let r: Vec<f64> = noisy(&g).iter().zip(&mass).map(|(f, m)| f * m).collect();
        let mut z = vec![0.0; r.len()];
        s.apply(&r, &mut z);
        let rel = relative_residual(&a, &z, &r);
        assert!(rel < 1e-7, "one Woodbury application leaves {rel:.3e}");
        assert!(s.take_inner_iterations() > 0);
        assert_eq!(s.take_inner_iterations(), 0);
    }

    /// Outer PCG iterations stay bounded over grid sizes (the triangular factor of
    /// `ScreenedPoisson::natural` needs 55 / 97 from 128^2 to 256^2), and the solution equals the
    /// direct solve's.
    #[test]
    fn outer_iterations_do_not_grow() {
        for (n, alpha) in [(64, 1e-3), (128, 1e-3), (128, 0.3)] {
            let g = disk(n);
            let (a, mass, s) = system(&g, alpha);
            let b: Vec<f64> = noisy(&g)
                .iter()
                .zip(&mass)
                .map(|(f, m)| (1.0 - alpha) * f * m)
                .collect();
            let mut u = vec![0.0; b.len()];
            let rule = StopRule {
                tol: 1e-9,
                accept_roundoff: true,
            };
            let info = pcg(&a, &s, &b, &mut u, rule, 20, &mut |_| true).unwrap();
            assert!(
                info.iterations <= 3,
                "{n}^2 alpha {alpha}: {} outer iterations",
                info.iterations
            );
            let inner = s.take_inner_iterations();
            assert!(inner <= 20 * info.iterations.max(1), "{n}^2: {inner} inner iterations");
            let mut d = DirectSolver::analyze(&a).unwrap();
            d.factorize(&a).unwrap();
            let (x, ..) = d.solve_with(&a, &b, rule).unwrap();
            let err = u.iter().zip(&x).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
            let scale = x.iter().map(|v| v.abs()).fold(0.0, f64::max);
            assert!(
                err < 1e-6 * scale,
                "{n}^2: max difference {err:.3e} from the direct solve"
            );
        }
    }

    /// A new alpha refills `Sigma` and the hierarchy to what a fresh construction at that alpha
    /// builds: the same operator and the same cycle.
    #[test]
    fn set_alpha_equals_a_fresh_build() {
        let g = disk(64);
        let (_, _, mut s) = system(&g, 1e-3);
        s.set_alpha(0.2).unwrap();
        let (_, _, fresh) = system(&g, 0.2);
        assert!(fresh.levels() >= 2);
        let d = s.sigma().frobenius_distance(fresh.sigma()).unwrap();
        assert!(d <= 1e-14 * fresh.sigma().frobenius_norm(), "distance {d:.3e}");
        let r: Vec<f64> = (0..s.sigma().nrows())
            .map(|i| ((i * 7919) % 101) as f64 - 50.0)
            .collect();
        let (mut z1, mut z2) = (vec![0.0; r.len()], vec![0.0; r.len()]);
        s.cycle(&r, &mut z1);
        fresh.cycle(&r, &mut z2);
        let diff = z1.iter().zip(&z2).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
        let scale = z2.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(diff <= 1e-10 * scale, "cycle differs by {diff:.3e} (scale {scale:.3e})");
        assert!(matches!(s.set_alpha(1.0), Err(GlattError::InvalidAlpha(_))));
        assert_eq!(s.alpha(), 0.2);
    }

    /// A one-shot build holds less (no components on the coarse levels or on `Sigma`) and
    /// applies the same cycle as the full one (its Galerkin products summed otherwise: to
    /// rounding), before and after new alphas (`Sigma` rescaled from itself), and its Woodbury
    /// application too.
    #[test]
    fn a_one_shot_build_is_leaner_and_applies_alike() {
        let g = disk(64);
        let (_, mass, full) = system(&g, 1e-3);
        let l = fd_graph_laplacian(&g).unwrap();
        let layout = ScreenedLayout::Grid {
            rows: g.rows(),
            cols: g.cols(),
            nodes: g.nodes(),
        };
        let interior = g.laplacian_interior();
        let mut lean = NaturalSchur::one_shot(&l, &mass, &interior, 1e-3, &layout).expect("one-shot");
        assert_eq!(full.grid_multigrid().map(GridMultigrid::num_components), Some(2));
        assert_eq!(lean.grid_multigrid().map(GridMultigrid::num_components), Some(0));
        let (lb, fb) = (lean.memory_bytes(), full.memory_bytes());
        // No components on the coarse levels and no component values on Sigma's pattern: at
        // 64^2 1.75 against 3.23 MB.
        assert!(lb * 10 < fb * 6, "{lb} against {fb}");
        // Sigma filled in G's own storage: the full build's values exactly.
        assert!(lean.sigma() == full.sigma());
        let r: Vec<f64> = (0..lean.sigma().nrows())
            .map(|i| ((i * 7919) % 101) as f64 - 50.0)
            .collect();
        let close = |a: &[f64], b: &[f64], rel: f64, what: &str| {
            let diff = a.iter().zip(b).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
            let scale = b.iter().map(|v| v.abs()).fold(0.0, f64::max);
            assert!(diff <= rel * scale, "{what} differs by {diff:.3e} (scale {scale:.3e})");
        };
        let cycles = |a: &NaturalSchur, b: &NaturalSchur, what: &str| {
            let (mut z1, mut z2) = (vec![0.0; r.len()], vec![0.0; r.len()]);
            a.cycle(&r, &mut z1);
            b.cycle(&r, &mut z2);
            close(&z1, &z2, 1e-10, what);
        };
        cycles(&lean, &full, "the cycle at 1e-3");
        let b: Vec<f64> = noisy(&g).iter().zip(&mass).map(|(f, m)| f * m).collect();
        let (mut z1, mut z2) = (vec![0.0; b.len()], vec![0.0; b.len()]);
        lean.apply(&b, &mut z1);
        full.apply(&b, &mut z2);
        close(&z1, &z2, 1e-6, "the Woodbury application");
        for alpha in [2e-2, 0.4, 1e-3] {
            lean.set_alpha(alpha).unwrap();
            let (_, _, fresh) = system(&g, alpha);
            let d = lean.sigma().frobenius_distance(fresh.sigma()).unwrap();
            assert!(
                d <= 1e-14 * fresh.sigma().frobenius_norm(),
                "alpha {alpha}: distance {d:.3e}"
            );
            cycles(&lean, &fresh, &format!("the cycle at {alpha}"));
        }
        assert!(lean.set_alpha(1.0).is_err());
    }

    /// A released hierarchy (given up to a device plan) leaves `Sigma` shared and the Woodbury
    /// parts, which apply the identity with any inner solve exactly as before; the
    /// preconditioner's own applications are NaN, the outer PCG errors with the inner figures,
    /// and a new alpha errors instead of rebuilding.
    #[test]
    fn a_released_hierarchy_keeps_the_woodbury_parts_and_fails_its_own_cycles() {
        let g = disk(48);
        let (a, mass, mut s) = system(&g, 1e-3);
        let kept = s.clone();
        let held = s.shared_sigma();
        assert!(std::ptr::eq(&*held, s.sigma()) && !s.hierarchy_released());
        let levels = s.levels();
        s.release_hierarchy();
        assert!(s.hierarchy_released() && s.grid_multigrid().is_none() && s.amg().is_none());
        assert_eq!(s.levels(), levels);
        assert!(
            s.memory_bytes() * 2 < kept.memory_bytes(),
            "{} of {}",
            s.memory_bytes(),
            kept.memory_bytes()
        );
        let b: Vec<f64> = noisy(&g).iter().zip(&mass).map(|(f, m)| f * m).collect();
        // The Woodbury identity with the kept preconditioner's inner solve: the same bits.
        let (mut z1, mut z2) = (vec![0.0; b.len()], vec![0.0; b.len()]);
        s.woodbury(&b, &mut z1, &mut |g, y| kept.inner_solve(g, y));
        kept.apply(&b, &mut z2);
        assert!(z1.iter().zip(&z2).all(|(p, q)| p.to_bits() == q.to_bits()));
        let mut z = vec![0.0; b.len()];
        s.apply(&b, &mut z);
        assert!(z.iter().all(|v| v.is_nan()));
        let mut stats = SolveStats::cpu("multigrid", "", a.nrows());
        let rule = StopRule {
            tol: 1e-8,
            accept_roundoff: false,
        };
        let e = s
            .solve_each(
                &s,
                &a,
                std::slice::from_ref(&b),
                None,
                rule,
                20,
                &mut |_| true,
                &mut stats,
            )
            .expect_err("no cycle");
        assert!(e.to_string().contains("inner multigrid solve"), "{e}");
        // A new alpha errors and leaves Sigma and the alpha as they were.
        assert!(s.set_alpha(2e-2).is_err());
        assert!(std::ptr::eq(&*held, s.sigma()) && s.alpha() == 1e-3);
    }

    /// An inner solve that cannot reach its tolerance (capped at one iteration here, as the AMG of
    /// a sliver mesh cannot) fails the application: NaN, the outer PCG stops at once, and the
    /// error names the inner residual; the next solve starts afresh.
    #[test]
    fn failed_inner_solve_stops_the_outer_pcg_with_its_figures() {
        let g = disk(48);
        let (a, mass, mut s) = system(&g, 1e-3);
        s.set_inner(1e-14, 1).unwrap();
        let b: Vec<f64> = noisy(&g).iter().zip(&mass).map(|(f, m)| f * m).collect();
        let mut z = vec![0.0; b.len()];
        s.apply(&b, &mut z);
        assert!(z.iter().all(|v| v.is_nan()));
        let res = s.take_inner_failure().expect("failure recorded");
        assert!(res > NaturalSchur::INNER_FAILURE, "{res}");
        assert_eq!(s.take_inner_failure(), None);
        let mut u = vec![0.0; b.len()];
        let err = pcg(&a, &s, &b, &mut u, StopRule::from(1e-8), 50, &mut |_| true).unwrap_err();
        let res = s.take_inner_failure().expect("failure recorded");
        let msg = s.failure_error(err, res).to_string();
        assert!(
            msg.contains("inner multigrid solve") && msg.contains("direct solver"),
            "{msg}"
        );
        // With the default cap the same preconditioner converges again.
        s.set_inner(NaturalSchur::INNER_TOLERANCE, NaturalSchur::INNER_MAX_ITERATIONS)
            .unwrap();
        s.apply(&b, &mut z);
        assert!(z.iter().all(|v| v.is_finite()));
        assert_eq!(s.take_inner_failure(), None);
        assert!(s.set_inner(0.0, 5).is_err() && s.set_inner(1e-3, 0).is_err());
    }

    /// Each outer iteration is a whole inner solve: progress comes after every one, and a
    /// cancellation stops the solve after the first.
    #[test]
    fn reports_and_cancels_every_outer_iteration() {
        let g = disk(48);
        let (a, mass, s) = system(&g, 1e-3);
        let b: Vec<f64> = noisy(&g).iter().zip(&mass).map(|(f, m)| f * m).collect();
        let mut u = vec![0.0; b.len()];
        let mut calls = 0;
        let err = pcg(&a, &s, &b, &mut u, StopRule::from(1e-12), 20, &mut |_| {
            calls += 1;
            false
        })
        .unwrap_err();
        assert_eq!((calls, err), (1, GlattError::Cancelled { iterations: 1 }));
    }

    #[test]
    fn rejects_bad_input() {
        let g = disk(20);
        let n = g.num_unknowns();
        let l = fd_graph_laplacian(&g).unwrap();
        let layout = ScreenedLayout::Grid {
            rows: g.rows(),
            cols: g.cols(),
            nodes: g.nodes(),
        };
        let interior = g.laplacian_interior();
        let mut bad_mass = vec![1.0; n];
        bad_mass[3] = f64::NAN;
        assert!(NaturalSchur::new(&l, &bad_mass, &interior, 0.1, &layout).is_err());
        assert!(NaturalSchur::new(&l, &vec![1.0; n - 1], &interior, 0.1, &layout).is_err());
        assert!(NaturalSchur::new(&l, &vec![1.0; n], &[], 0.1, &layout).is_err());
        assert!(NaturalSchur::new(&l, &vec![1.0; n], &[5, 2], 0.1, &layout).is_err());
        assert!(NaturalSchur::new(&l, &vec![1.0; n], &[n], 0.1, &layout).is_err());
        assert!(NaturalSchur::new(&l, &vec![1.0; n], &interior, 0.0, &layout).is_err());
    }
}
