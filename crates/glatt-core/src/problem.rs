//! The problems built on the energies: smoothing (denoising) and interpolation.
//!
//! - [`SmoothingProblem`]: `minimise alpha E(u) + (1 - alpha) (u - f)^T M (u - f)`, i.e. solve
//!   `(alpha Q + (1 - alpha) M) u = (1 - alpha) M f` (paper eq. (2), section 6.1).
//! - [`InterpolationProblem`]: `minimise E(u)` subject to `u_k = g_k` at fixed nodes `k`, solved by
//!   eliminating the fixed unknowns: `Q_ff u_f = -Q_fk g` (paper section 6.2).
//!
//! Both take any [`Discretization`] (grids, meshes), accept several right-hand sides at once, keep
//! the sparsity pattern and the symbolic factorisation across solves, and reject ill-posed
//! requests with [`GlattError::IllPosed`] instead of returning garbage.

use crate::amg::{affine_near_null_space, AggregationAmg, AmgOptions};
use crate::energy::{Discretization, Energy};
use crate::error::{GlattError, Result};
use crate::gmg::{GridMultigrid, MultigridOptions};
use crate::schur::NaturalSchur;
use crate::screened::{ScreenedLayout, ScreenedPoisson};
use crate::shifted::ShiftedLanczos;
use crate::solver::{
    auto_multigrid_min_unknowns, norm, pcg, relative_residual, DirectSolver, Jacobi, Progress, SolveOptions,
    SolveStats, SolverKind,
};
use crate::solver::{Preconditioner, StopRule, Verdict};
use crate::sparse::CsrMatrix;
use std::sync::Arc;
use std::time::Instant;

/// The values computed by a solve, one vector per right-hand side, and what the solve did.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// One vector of length `n` (all unknowns of the discretisation) per right-hand side.
    pub values: Vec<Vec<f64>>,
    /// Solver statistics.
    pub stats: SolveStats,
}

/// Checks that every entry of every vector is finite, naming the first that is not.
fn check_finite(what: &str, vectors: &[Vec<f64>]) -> Result<()> {
    for v in vectors {
        if let Some((i, &x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(GlattError::NonFinite {
                what: what.into(),
                index: i,
                value: x,
            });
        }
    }
    Ok(())
}

/// Default iteration cap of multigrid-PCG (it needs 10-30 iterations where the tolerance is
/// attainable; the cap bounds the time spent when round-off makes it unattainable).
pub const MULTIGRID_MAX_ITERATIONS: usize = 100;

/// Where the unknowns of a system sit on a grid, for geometric multigrid.
#[derive(Debug, Clone)]
struct GridLayout {
    rows: usize,
    cols: usize,
    /// `(row, col)` of every unknown of the system, row-major ascending.
    nodes: Vec<(usize, usize)>,
}

/// The multigrid hierarchy a solve uses: geometric on grids, aggregation AMG on meshes.
#[derive(Clone, Copy)]
enum MgRef<'a> {
    Grid(&'a GridMultigrid),
    Mesh(&'a AggregationAmg),
    Screened(&'a ScreenedPoisson),
    Schur(&'a NaturalSchur),
}

/// Unstructured-domain data for aggregation AMG: positions and planarity.
#[derive(Debug, Clone)]
struct AmgLayout {
    positions: Vec<[f64; 3]>,
    planar: bool,
}

impl AmgLayout {
    fn of(domain: &dyn Discretization) -> Option<Self> {
        domain.vertex_positions().map(|positions| AmgLayout {
            positions,
            planar: domain.planar_positions().is_some(),
        })
    }

    /// The affine near-null space on the given unknowns (all when `subset` is `None`).
    fn near_null(&self, subset: Option<&[usize]>) -> Vec<Vec<f64>> {
        let pos: Vec<[f64; 3]> = match subset {
            Some(s) => s.iter().map(|&i| self.positions[i]).collect(),
            None => self.positions.clone(),
        };
        affine_near_null_space(&pos, self.planar)
    }
}

fn multigrid_unavailable(what: &str) -> GlattError {
    GlattError::InvalidInput(format!(
        "the multigrid solver needs a grid or a mesh; {what} is neither (use --solver direct or pcg)"
    ))
}

/// The preconditioner named in [`SolveStats`] when a direct solve was answered by PCG with the
/// factor of earlier values (see [`SmoothingProblem::solve`]).
pub const REUSED_FACTOR_PRECONDITIONER: &str = "cholesky of an earlier alpha";
/// Fewest PCG iterations a reused factor is given, whatever the timings say (they are noisy;
/// a slider step of 20% needs about 5, a factor 2 about 8-9).
const REUSED_FACTOR_MIN_ITERATIONS: usize = 8;
/// Most PCG iterations a reused factor is given.
const REUSED_FACTOR_MAX_ITERATIONS: usize = 60;

/// The preconditioner named in [`SolveStats`] when a direct solve was answered from the factor of
/// an earlier alpha by a shifted Lanczos basis ([`crate::shifted`]; `iterations` counts the
/// Lanczos steps this solve added, 0 when the basis already covered its alpha).
pub const SHIFTED_LANCZOS_PRECONDITIONER: &str = "shifted lanczos on the cholesky of an earlier alpha";
/// Most vectors of one shifted Lanczos basis (a factor 10 in alpha needs about 30).
pub const MAX_SHIFTED_BASIS: usize = 80;
/// Most reals all shifted Lanczos bases of a problem hold together (128 MiB).
pub const MAX_SHIFTED_REALS: usize = 1 << 24;
/// [`SmoothingProblem::prepare_next_alpha`] refactorises when alpha is more than this factor
/// away from the factor's.
pub const IDLE_REFACTOR_RATIO: f64 = 4.0;
/// Fewest vectors a shifted basis must be allowed for it to be used at all.
const MIN_SHIFTED_BASIS: usize = 8;

/// PCG iterations a reused factor gets: what a refactorisation costs (`factor_seconds`) in
/// iterations of about 1.2 factor applications (`apply_seconds`) each, clamped to
/// [`REUSED_FACTOR_MIN_ITERATIONS`] ..= [`REUSED_FACTOR_MAX_ITERATIONS`]; 0 (refactorise at once)
/// without measured timings.
fn reused_factor_budget(factor_seconds: f64, apply_seconds: f64) -> usize {
    let per_iteration = 1.2 * apply_seconds;
    if !(per_iteration > 0.0 && factor_seconds.is_finite() && factor_seconds > 0.0) {
        return 0;
    }
    let budget = (factor_seconds / per_iteration).min(REUSED_FACTOR_MAX_ITERATIONS as f64) as usize;
    budget.max(REUSED_FACTOR_MIN_ITERATIONS)
}

/// The direct solver's symbolic analysis of `a`: on grids (`grid`, the unknowns' nodes) ordered
/// by geometric nested dissection ([`crate::ordering::nested_dissection`], half the
/// factorisation time of minimum degree for `hessian` at 512^2 and 1024^2), elsewhere by faer's
/// approximate minimum degree.
fn analyze_direct(a: &CsrMatrix, grid: Option<&GridLayout>) -> Result<DirectSolver> {
    match grid {
        Some(layout) if layout.nodes.len() == a.nrows() => {
            let positions = crate::ordering::grid_positions(&layout.nodes);
            DirectSolver::analyze_ordered(a, &crate::ordering::nested_dissection(a, &positions)?)
        }
        _ => DirectSolver::analyze(a),
    }
}

/// Solves the SPD system `a x = b` for every right-hand side with the chosen solver
/// (`opts.solver` already resolved: `Auto` is treated as `Direct`).
///
/// `direct` caches the symbolic analysis (and the numeric factor, which `factor_stale` marks as
/// belonging to other values; `reuse_factor` lets PCG try it before a refactorisation).
/// `guesses` are initial iterates for PCG (ignored by the direct solver).
/// `grid` places the unknowns on a grid (the direct solver orders them by nested dissection there).
/// `mg` is the multigrid hierarchy for [`SolverKind::Multigrid`].
#[allow(clippy::too_many_arguments)]
fn solve_spd(
    a: &CsrMatrix,
    rhs: &[Vec<f64>],
    guesses: Option<&[Vec<f64>]>,
    opts: &SolveOptions,
    direct: &mut Option<DirectSolver>,
    (factor_stale, reuse_factor): (&mut bool, bool),
    grid: Option<&GridLayout>,
    mg: Option<MgRef<'_>>,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<(Vec<Vec<f64>>, SolveStats)> {
    opts.validate()?;
    let n = a.nrows();
    match opts.solver {
        SolverKind::Multigrid => {
            let mg = mg.ok_or_else(|| multigrid_unavailable("this system"))?;
            let grid_precond;
            let (precond, levels, name): (&dyn Preconditioner, usize, &str) = match mg {
                MgRef::Grid(g) => {
                    grid_precond = g.preconditioner(a);
                    (&grid_precond, g.num_levels(), "multigrid")
                }
                MgRef::Mesh(m) => (m, m.levels(), "amg"),
                MgRef::Screened(s) => (s, s.levels(), ScreenedPoisson::NAME),
                MgRef::Schur(s) => (s, s.levels(), NaturalSchur::NAME),
            };
            let mut stats = SolveStats::cpu("multigrid", name, n);
            stats.levels = Some(levels);
            let max_it = opts.max_iterations.unwrap_or(MULTIGRID_MAX_ITERATIONS);
            match mg {
                MgRef::Schur(s) => s
                    .solve_each(s, a, rhs, guesses, opts.stop_rule(), max_it, progress, &mut stats)
                    .map(|values| (values, stats)),
                _ => pcg_each(a, precond, rhs, guesses, opts.stop_rule(), max_it, progress, &mut stats),
            }
        }
        SolverKind::Auto | SolverKind::Direct => {
            let mut stats = SolveStats::cpu("direct", "cholesky", n);
            let t = Instant::now();
            if direct.is_none() {
                *direct = Some(analyze_direct(a, grid)?);
                *factor_stale = true;
            }
            let solver = direct
                .as_mut()
                .ok_or_else(|| GlattError::Factorization("no symbolic analysis".into()))?;
            if *factor_stale && reuse_factor && solver.is_factorized() {
                // The factor of earlier values (another alpha) preconditions PCG from the previous
                // solution, while that is predicted to beat a refactorisation: the iteration
                // budget is what a factorisation costs, one iteration costing about 1.2
                // applications of the factor (two triangular solves, plus a product with `a`),
                // but at least REUSED_FACTOR_MIN_ITERATIONS. A miss costs about one
                // factorisation's time on top of the refactorisation.
                let budget = reused_factor_budget(solver.factor_seconds(), solver.apply_seconds());
                if budget > 0 {
                    let mut reused = SolveStats::cpu("direct", REUSED_FACTOR_PRECONDITIONER, n);
                    let precond = solver.factor_preconditioner(a)?;
                    match pcg_each(
                        a,
                        &precond,
                        rhs,
                        guesses,
                        opts.stop_rule(),
                        budget,
                        progress,
                        &mut reused,
                    ) {
                        // Out of budget (or stalled near the round-off floor): the fresh
                        // factor's solve decides.
                        Err(GlattError::NotConverged { .. }) => {}
                        done => return done,
                    }
                }
            }
            if *factor_stale || !solver.is_factorized() {
                solver.factorize(a)?;
                *factor_stale = false;
            }
            stats.setup_seconds = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mut out = Vec::with_capacity(rhs.len());
            for b in rhs {
                let (u, steps, rel, floor) = solver.solve_with(a, b, opts.stop_rule())?;
                stats.note_roundoff(floor);
                stats.iterations += steps;
                stats.relative_residual = stats.relative_residual.max(rel);
                out.push(u);
            }
            stats.solve_seconds = t.elapsed().as_secs_f64();
            Ok((out, stats))
        }
        SolverKind::Pcg => {
            let mut stats = SolveStats::cpu("pcg", "jacobi", n);
            let t = Instant::now();
            let jacobi = Jacobi::new(a);
            stats.setup_seconds = t.elapsed().as_secs_f64();
            let max_it = opts.max_iterations.unwrap_or_else(|| (10 * n).max(1000));
            pcg_each(a, &jacobi, rhs, guesses, opts.stop_rule(), max_it, progress, &mut stats)
        }
    }
}

/// PCG with `precond` for every right-hand side (starting from `guesses` where given), adding
/// iterations, the largest f64 residual and the solve time to `stats`.
#[allow(clippy::too_many_arguments)]
fn pcg_each(
    a: &CsrMatrix,
    precond: &dyn Preconditioner,
    rhs: &[Vec<f64>],
    guesses: Option<&[Vec<f64>]>,
    rule: StopRule,
    max_iterations: usize,
    progress: &mut dyn FnMut(Progress) -> bool,
    stats: &mut SolveStats,
) -> Result<(Vec<Vec<f64>>, SolveStats)> {
    let n = a.nrows();
    let t = Instant::now();
    let mut out = Vec::with_capacity(rhs.len());
    for (j, b) in rhs.iter().enumerate() {
        let mut x = match guesses.and_then(|g| g.get(j)) {
            Some(g) if g.len() == n => g.clone(),
            _ => vec![0.0; n],
        };
        let info = pcg(a, precond, b, &mut x, rule, max_iterations, &mut |p| {
            progress(Progress { rhs: j, ..p })
        })?;
        stats.note_roundoff(info.roundoff_floor);
        stats.iterations += info.iterations;
        stats.relative_residual = stats.relative_residual.max(info.relative_residual);
        out.push(x);
    }
    stats.solve_seconds = t.elapsed().as_secs_f64();
    Ok((out, stats.clone()))
}

/// Smoothing (denoising) of data `f`: `(alpha Q + (1 - alpha) M) u = (1 - alpha) M f`.
///
/// The energy `Q`, the mass `M` and the sparsity pattern of the system are built once by
/// [`SmoothingProblem::new`]; [`SmoothingProblem::set_alpha`] only refills numeric values, and the
/// direct solver's symbolic analysis is reused for every alpha, so interactive re-solves are cheap.
#[derive(Debug, Clone)]
pub struct SmoothingProblem {
    energy: Energy,
    n: usize,
    mass: Vec<f64>,
    /// The system matrix on the union pattern of `Q` and the diagonal.
    /// Shared with device plans ([`SmoothingProblem::shared_system_matrix`]); new values copy it
    /// first while a plan holds it.
    system: Arc<CsrMatrix>,
    /// `Q` values aligned with the system pattern (0 where `Q` has no entry).
    q_values: Vec<f64>,
    /// Mass values aligned with the system pattern (nonzero on the diagonal only).
    m_values: Vec<f64>,
    alpha: Option<f64>,
    assembly_seconds: f64,
    direct: Option<DirectSolver>,
    /// The alpha the direct solver's factor belongs to (`None`: no factor); the factor is stale
    /// when this is not the current alpha.
    factor_alpha: Option<f64>,
    /// Per data vector of the last solve, the Lanczos basis of the pencil with that factor
    /// ([`crate::shifted`]): direct re-solves at another alpha.
    shifted: Vec<ShiftedLanczos>,
    /// The data of the last direct solve (the idle work builds its bases) and its tolerance.
    last_data: Vec<Vec<f64>>,
    last_tol: f64,
    /// The last three solutions with their alphas (oldest first), for warm starts.
    history: Vec<(f64, Vec<Vec<f64>>)>,
    grid: Option<GridLayout>,
    mg: Option<GridMultigrid>,
    mg_stale: bool,
    /// Solved once ([`SmoothingProblem::set_one_shot`]): the grid hierarchy without components.
    one_shot: bool,
    mesh: Option<AmgLayout>,
    amg: Option<AggregationAmg>,
    /// `L` of `Q_L = L^T M^-1 L` (`laplacian` and `laplacian-natural`, where the domain provides it).
    laplacian: Option<CsrMatrix>,
    /// `laplacian-natural`: the unknowns whose rows of `L` `Q_Ln` keeps.
    natural_rows: Option<Vec<usize>>,
    /// The screened Poisson preconditioner of `laplacian` smoothing, once multigrid used it.
    screened: Option<ScreenedPoisson>,
    /// The Schur complement preconditioner of `laplacian-natural` smoothing, once multigrid used
    /// it.
    schur: Option<NaturalSchur>,
}

impl SmoothingProblem {
    /// Assembles `Q` of `energy` and `M` on `domain` and the pattern of the smoothing system.
    pub fn new(domain: &dyn Discretization, energy: Energy) -> Result<Self> {
        let t = Instant::now();
        let n = domain.num_unknowns();
        if n == 0 {
            return Err(GlattError::EmptyDomain(domain.describe()));
        }
        let q = domain.energy_matrix(energy)?;
        let mass = domain.mass_diagonal();
        if mass.len() != n {
            return Err(GlattError::LengthMismatch {
                what: "mass diagonal".into(),
                expected: n,
                got: mass.len(),
            });
        }
        if let Some((i, &m)) = mass.iter().enumerate().find(|(_, m)| !(m.is_finite() && **m > 0.0)) {
            return Err(GlattError::InvalidInput(format!(
                "mass of unknown {i} is {m}; every unknown needs a positive mass"
            )));
        }
        // The factor `L` of the screened Poisson preconditioners (crate::screened), with the
        // rows `laplacian-natural` keeps.
        let (laplacian, natural_rows) = match energy {
            Energy::Laplacian => (domain.laplacian().transpose()?, None),
            Energy::LaplacianNatural => match domain.natural_rows() {
                Some(rows) => (domain.laplacian().transpose()?, Some(rows)),
                None => (None, None),
            },
            Energy::Hessian => (None, None),
        };
        // Union pattern of Q and M, with Q's values and the mass values on it.
        let (system, q_values, m_values) = q.into_with_diagonal_component(&mass)?;
        Ok(Self {
            energy,
            n,
            mass,
            system: Arc::new(system),
            q_values,
            m_values,
            alpha: None,
            assembly_seconds: t.elapsed().as_secs_f64(),
            direct: None,
            factor_alpha: None,
            shifted: Vec::new(),
            last_data: Vec::new(),
            last_tol: SolveOptions::default().tol,
            history: Vec::new(),
            grid: domain.as_grid().map(|g| GridLayout {
                rows: g.rows(),
                cols: g.cols(),
                nodes: g.nodes().to_vec(),
            }),
            mg: None,
            mg_stale: true,
            one_shot: false,
            mesh: AmgLayout::of(domain),
            amg: None,
            laplacian,
            natural_rows,
            screened: None,
            schur: None,
        })
    }

    /// The energy smoothed with.
    pub fn energy(&self) -> Energy {
        self.energy
    }

    /// Number of unknowns.
    pub fn num_unknowns(&self) -> usize {
        self.n
    }

    /// The lumped mass diagonal `M`.
    pub fn mass(&self) -> &[f64] {
        &self.mass
    }

    /// The current alpha, if set.
    pub fn alpha(&self) -> Option<f64> {
        self.alpha
    }

    /// Sets alpha in (0, 1): refills the system values `alpha Q + (1 - alpha) M` on the fixed
    /// pattern (the symbolic factorisation is kept).
    pub fn set_alpha(&mut self, alpha: f64) -> Result<()> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(GlattError::InvalidAlpha(alpha));
        }
        if self.alpha == Some(alpha) {
            return Ok(());
        }
        let beta = 1.0 - alpha;
        for ((v, q), m) in Arc::make_mut(&mut self.system)
            .values_mut()
            .iter_mut()
            .zip(&self.q_values)
            .zip(&self.m_values)
        {
            *v = alpha * q + beta * m;
        }
        self.alpha = Some(alpha);
        self.mg_stale = true;
        Ok(())
    }

    /// Idle-time work for interactive use, so that the next alpha change re-solves in a few
    /// milliseconds: with the direct solver's factor at `alpha_0` and the current alpha `alpha`,
    /// - if `alpha / alpha_0` is beyond [`IDLE_REFACTOR_RATIO`] either way, refactorise at
    ///   `alpha` (a basis around a distant factor would need many vectors);
    /// - else build the shifted Lanczos bases of the last solve's data ([`crate::shifted`]) and
    ///   grow them until their residual estimates meet half the last solve's tolerance at
    ///   `alpha / 2` and `2 alpha` (so every alpha in between re-solves from the basis without a
    ///   new step), for at most about `max_seconds` per call;
    /// - a basis that is full before covering that range is replaced by a refactorisation at
    ///   `alpha`.
    ///
    /// A refactorisation is done only when the last one took at most `max_seconds` (the
    /// caller's bound on blocking). Returns whether it did some work (call it again while it
    /// does); false when there is no factor yet, or the range is covered.
    pub fn prepare_next_alpha(&mut self, max_seconds: f64) -> Result<bool> {
        let t = Instant::now();
        let (Some(alpha), Some(alpha0)) = (self.alpha, self.factor_alpha) else {
            return Ok(false);
        };
        let Some(solver) = self.direct.as_ref().filter(|s| s.is_factorized()) else {
            return Ok(false);
        };
        if self.last_data.is_empty() {
            // The last solve was not direct (or there was none).
            return Ok(false);
        }
        let can_refactor = solver.factor_seconds() <= max_seconds;
        let ratio = alpha / alpha0;
        if self.factor_stale() && !(1.0 / IDLE_REFACTOR_RATIO..=IDLE_REFACTOR_RATIO).contains(&ratio) {
            return self.refactor_if(can_refactor);
        }
        if self.shifted_capacity(self.last_data.len()) < MIN_SHIFTED_BASIS {
            return Ok(false);
        }
        let data = std::mem::take(&mut self.last_data);
        let built = self.ensure_shifted(&data);
        self.last_data = data;
        if !built? || self.shifted.is_empty() {
            return Ok(false);
        }
        let cap = self.shifted_capacity(self.shifted.len());
        let target = 0.5 * self.last_tol;
        let (lo, hi) = (0.5 * alpha, (2.0 * alpha).min(0.5 * (1.0 + alpha)));
        let covers = |b: &ShiftedLanczos| {
            b.is_exhausted()
                || [lo, hi]
                    .iter()
                    .all(|&x| b.coefficients(x).is_some_and(|(_, est)| est <= target))
        };
        let Some(solver) = self.direct.as_ref() else {
            return Ok(false);
        };
        let apply_f = factor_product(&self.system, &self.mass, self.alpha, alpha0);
        let mut worked = false;
        let mut full = false;
        'bases: for basis in &mut self.shifted {
            while !covers(basis) {
                if basis.len() >= cap {
                    full = true;
                    break 'bases;
                }
                basis.step(solver, &apply_f, &self.mass)?;
                worked = true;
                if t.elapsed().as_secs_f64() > max_seconds {
                    return Ok(true);
                }
            }
        }
        drop(apply_f);
        if full {
            return self.refactor_if(can_refactor && self.factor_stale());
        }
        Ok(worked)
    }

    /// Refactorises at the current alpha when `allowed` (the shifted bases are dropped);
    /// returns whether it did.
    fn refactor_if(&mut self, allowed: bool) -> Result<bool> {
        let Some(solver) = self.direct.as_mut().filter(|_| allowed && self.alpha.is_some()) else {
            return Ok(false);
        };
        let done = solver.factorize(&self.system);
        self.note_factorisation();
        done.map(|()| true)
    }

    /// The system matrix `alpha Q + (1 - alpha) M` for the current alpha (`Q` itself before
    /// [`SmoothingProblem::set_alpha`]).
    pub fn system_matrix(&self) -> &CsrMatrix {
        &self.system
    }

    /// The system matrix, shared (no copy): a holder keeps the values it took, since
    /// [`SmoothingProblem::set_alpha`] copies a shared matrix before it writes new values.
    pub fn shared_system_matrix(&self) -> Arc<CsrMatrix> {
        Arc::clone(&self.system)
    }

    /// The energy matrix `Q` on the system pattern (explicit zeros where only `M` has entries).
    pub fn energy_values(&self) -> &[f64] {
        &self.q_values
    }

    /// The right-hand side `(1 - alpha) M f`.
    pub fn rhs(&self, f: &[f64]) -> Result<Vec<f64>> {
        let alpha = self.alpha.ok_or(GlattError::InvalidAlpha(f64::NAN))?;
        if f.len() != self.n {
            return Err(GlattError::LengthMismatch {
                what: "data values (one per unknown)".into(),
                expected: self.n,
                got: f.len(),
            });
        }
        Ok(f.iter()
            .zip(&self.mass)
            .map(|(fi, mi)| (1.0 - alpha) * mi * fi)
            .collect())
    }

    /// Smooths every data vector in `data` (each of length `n`) at `alpha`.
    ///
    /// PCG starts from the previous solution when there is one, or from its extrapolation in
    /// alpha through the solution before when that has the smaller residual (warm start), else
    /// from `f`.
    ///
    /// Direct solves after an alpha change reuse the factor of the earlier alpha `alpha_0`:
    /// where [`SmoothingProblem::prepare_next_alpha`] (or an earlier re-solve) built shifted
    /// Lanczos bases for this data ([`crate::shifted`]), from them (stats name
    /// [`SHIFTED_LANCZOS_PRECONDITIONER`] and count the steps added); else by PCG preconditioned
    /// by the factor (the eigenvalues of `P^-1 A` lie between `alpha / alpha_0` and
    /// `(1 - alpha) / (1 - alpha_0)`, so a slider's small steps converge in a few iterations;
    /// stats name [`REUSED_FACTOR_PRECONDITIONER`]), each with an iteration budget of what a
    /// refactorisation would cost; only if that misses the tolerance is the matrix
    /// refactorised. Going back to `alpha_0` solves with the factor itself.
    /// [`SolverKind::Auto`] resolves by [`SolverKind::resolve`] with
    /// [`auto_multigrid_min_unknowns`]: multigrid-PCG for `hessian` on grids from
    /// [`crate::solver::AUTO_MULTIGRID_MIN_UNKNOWNS`] unknowns on and for `laplacian` on grids
    /// from [`crate::solver::AUTO_SCREENED_MIN_UNKNOWNS`] on, else the direct solver (always for
    /// `laplacian-natural` and on meshes). Multigrid for `hessian` is a V-cycle of the system
    /// itself: geometric on grids, aggregation AMG on meshes; for `laplacian` it is the screened
    /// Poisson preconditioner [`crate::screened`] (two V-cycles of
    /// `sqrt(1 - alpha) M - sqrt(alpha) L` per iteration, grids and meshes), for
    /// `laplacian-natural` the Schur complement preconditioner [`crate::schur`] (the Woodbury
    /// identity with an inner multigrid-PCG solve of a clamped fourth-order operator on the
    /// interior unknowns: 2-3 outer iterations from 128^2 to 1024^2, where a V-cycle of the system
    /// does not converge; stats report the inner iterations). Hierarchies are
    /// built on first use (their time counted in
    /// `setup_seconds`); a new alpha only rebuilds their numeric values (e.g.
    /// `alpha P^T Q P + (1 - alpha) P^T M P` per level).
    pub fn solve(
        &mut self,
        alpha: f64,
        data: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<Solution> {
        self.set_alpha(alpha)?;
        check_finite("data value", data)?;
        let rhs = data.iter().map(|f| self.rhs(f)).collect::<Result<Vec<_>>>()?;
        // Auto: multigrid only for very large grid `hessian` (AUTO_MULTIGRID_MIN_UNKNOWNS: a V-cycle
        // of the system) and `laplacian` systems (AUTO_SCREENED_MIN_UNKNOWNS: the screened Poisson
        // preconditioner). For laplacian-natural the Schur complement multigrid loses to the
        // direct solve at every size measured (see solver.rs).
        // Meshes: aggregation AMG is used only when asked for (--solver multigrid); on the CPU it
        // loses to the direct solve on every mesh measured (see crate::amg).
        let kind = opts
            .solver
            .resolve(self.n, auto_multigrid_min_unknowns(self.grid.is_some(), self.energy));
        let screened = kind == SolverKind::Multigrid && self.laplacian.is_some();
        let mg_setup = if kind == SolverKind::Multigrid {
            if screened {
                self.prepare_screened(alpha)?
            } else if self.grid.is_some() {
                self.prepare_multigrid(alpha)?
            } else {
                self.prepare_amg()?
            }
        } else {
            0.0
        };
        let opts = SolveOptions { solver: kind, ..*opts };
        let direct = matches!(kind, SolverKind::Auto | SolverKind::Direct);
        if direct {
            self.last_tol = opts.tol;
            self.last_data = data.to_vec();
        } else {
            // The idle work prepares direct re-solves only.
            self.last_data.clear();
        }
        // A direct solve at another alpha than the factor's: the shifted Lanczos basis first.
        let mut reuse_factor = true;
        if direct && self.factor_stale() {
            match self.shifted_solve(alpha, data, &rhs, opts.stop_rule(), progress)? {
                Shifted::Solved(solution) => {
                    self.remember(alpha, &solution.values);
                    return Ok(*solution);
                }
                Shifted::Missed => reuse_factor = false,
                Shifted::Unavailable => {}
            }
        }
        // PCG warm-starts from the previous solutions when there are some, else from the data.
        let guesses = self
            .initial_guesses(alpha, data, &rhs)
            .unwrap_or_else(|| self.data_or_zero(data, &rhs));
        let generation = self.factor_generation();
        let mut stale = self.factor_stale();
        let solved = solve_spd(
            &self.system,
            &rhs,
            Some(&guesses),
            &opts,
            &mut self.direct,
            (&mut stale, reuse_factor),
            self.grid.as_ref(),
            match (&self.screened, &self.mg, &self.amg) {
                (_, _, _) if screened && self.schur.is_some() => self.schur.as_ref().map(MgRef::Schur),
                (Some(s), _, _) if screened => Some(MgRef::Screened(s)),
                (_, Some(g), _) => Some(MgRef::Grid(g)),
                (_, _, Some(m)) => Some(MgRef::Mesh(m)),
                _ => None,
            },
            progress,
        );
        if self.factor_generation() != generation {
            // Factorised at this alpha (whether the solve then succeeded or not): the bases of
            // the earlier factor are void.
            self.note_factorisation();
        }
        let (values, mut stats) = solved?;
        stats.setup_seconds += std::mem::take(&mut self.assembly_seconds) + mg_setup;
        self.remember(alpha, &values);
        Ok(Solution { values, stats })
    }

    /// The direct solver's [`DirectSolver::generation`] (0 without one).
    fn factor_generation(&self) -> u64 {
        self.direct.as_ref().map_or(0, DirectSolver::generation)
    }

    /// Whether the direct solver's factor is missing or belongs to another alpha.
    fn factor_stale(&self) -> bool {
        self.factor_alpha.is_none() || self.factor_alpha != self.alpha
    }

    /// After a factorisation of the current system (successful or not): the factor's alpha is
    /// the current one (none if it failed), the shifted bases of the earlier factor are void.
    fn note_factorisation(&mut self) {
        let factored = self.direct.as_ref().is_some_and(DirectSolver::is_factorized);
        self.factor_alpha = if factored { self.alpha } else { None };
        self.shifted.clear();
    }

    /// Keeps `values` as the newest of the last three solutions (warm starts).
    fn remember(&mut self, alpha: f64, values: &[Vec<f64>]) {
        if self.history.len() == 3 {
            self.history.remove(0);
        }
        self.history.push((alpha, values.to_vec()));
    }

    /// The most vectors a shifted Lanczos basis of one data vector holds: [`MAX_SHIFTED_BASIS`],
    /// fewer where all bases together would exceed [`MAX_SHIFTED_REALS`].
    fn shifted_capacity(&self, bases: usize) -> usize {
        (MAX_SHIFTED_REALS / (self.n * bases.max(1)).max(1))
            .saturating_sub(3)
            .min(MAX_SHIFTED_BASIS)
    }

    /// Whether `self.shifted` holds a basis of the current factor for every vector of `data`.
    fn has_shifted(&self, data: &[Vec<f64>]) -> bool {
        let Some(alpha0) = self.factor_alpha else {
            return false;
        };
        self.direct.as_ref().is_some_and(DirectSolver::is_factorized)
            && self.shifted.len() == data.len()
            && self
                .shifted
                .iter()
                .zip(data)
                .all(|(b, f)| b.serves(alpha0, &self.mass, f))
    }

    /// Makes `self.shifted` the bases of `data` with the current factor (building those that
    /// start from other data or belong to another factor: one refined factor solve each).
    /// Returns false when there is no factor to build them with.
    fn ensure_shifted(&mut self, data: &[Vec<f64>]) -> Result<bool> {
        let (Some(alpha0), Some(solver)) = (self.factor_alpha, self.direct.as_ref()) else {
            return Ok(false);
        };
        if !solver.is_factorized() {
            return Ok(false);
        }
        self.shifted.truncate(data.len());
        let apply_f = factor_product(&self.system, &self.mass, self.alpha, alpha0);
        for (j, f) in data.iter().enumerate() {
            let fresh = self.shifted.get(j).is_some_and(|b| b.serves(alpha0, &self.mass, f));
            if !fresh {
                let basis = ShiftedLanczos::new(solver, &apply_f, alpha0, &self.mass, f)?;
                if j < self.shifted.len() {
                    self.shifted[j] = basis;
                } else {
                    self.shifted.push(basis);
                }
            }
        }
        Ok(true)
    }

    /// A direct solve at `alpha` from the factor of another alpha by the shifted Lanczos bases
    /// ([`crate::shifted`]): each basis grows (a refined factor solve per step, at most what a
    /// refactorisation costs, [`reused_factor_budget`] halved) until its residual estimate for
    /// `alpha` is below half the tolerance; the answer `Q_k y` is then judged by its f64
    /// residual like every solve, and polished by PCG with the factor where it misses (the
    /// factor's own rounding; `iterations` counts Lanczos steps and PCG iterations).
    fn shifted_solve(
        &mut self,
        alpha: f64,
        data: &[Vec<f64>],
        rhs: &[Vec<f64>],
        rule: StopRule,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<Shifted> {
        let t = Instant::now();
        let cap = self.shifted_capacity(data.len());
        // Only bases the idle work ([`SmoothingProblem::prepare_next_alpha`]) or an earlier
        // re-solve built: a first re-solve from a new factor is cheaper by PCG from the previous
        // solution (4-6 iterations for a slider step) than by a basis built from nothing (5-6
        // refined steps of two factor applications each).
        let (Some(alpha0), Some(solver)) = (self.factor_alpha, self.direct.as_ref()) else {
            return Ok(Shifted::Unavailable);
        };
        if cap < MIN_SHIFTED_BASIS || !self.has_shifted(data) {
            return Ok(Shifted::Unavailable);
        }
        // A refined Lanczos step costs about two PCG iterations with the factor.
        let budget = reused_factor_budget(solver.factor_seconds(), solver.apply_seconds()).div_ceil(2);
        if budget == 0 {
            return Ok(Shifted::Unavailable);
        }
        let apply_f = factor_product(&self.system, &self.mass, self.alpha, alpha0);
        let mut stats = SolveStats::cpu("direct", SHIFTED_LANCZOS_PRECONDITIONER, self.n);
        let mut values = Vec::with_capacity(data.len());
        let mut steps = 0;
        for (j, b) in rhs.iter().enumerate() {
            let basis = &mut self.shifted[j];
            loop {
                let mut estimate = basis.coefficients(alpha);
                if estimate.is_none() && basis.is_zero() {
                    // No vector at all: the data is 0, and so is the answer.
                    estimate = Some((Vec::new(), 0.0));
                }
                if let Some((y, est)) = &estimate {
                    if *est <= 0.5 * rule.tol || basis.is_exhausted() {
                        let mut u = basis.combine(y);
                        let rel = relative_residual(&*self.system, &u, b);
                        let verdict = rule.judge(&*self.system, &u, b, rel);
                        if let Verdict::Met { roundoff_floor } = verdict {
                            stats.note_roundoff(roundoff_floor);
                            stats.relative_residual = stats.relative_residual.max(rel);
                            values.push(u);
                            break;
                        }
                        // The basis solves the pencil of the computed factor, whose backward
                        // error (that of one unrefined factor solve, 1e-8 for hessian at
                        // 256^2) remains in the residual: PCG with the factor polishes `u`, the
                        // refinement of a direct solve (one or two iterations).
                        let precond = solver.factor_preconditioner(&self.system)?;
                        let left = budget.saturating_sub(steps).max(2);
                        match pcg(&*self.system, &precond, b, &mut u, rule, left, &mut |p| {
                            progress(Progress { rhs: j, ..p })
                        }) {
                            Ok(info) => {
                                stats.note_roundoff(info.roundoff_floor);
                                stats.relative_residual = stats.relative_residual.max(info.relative_residual);
                                steps += info.iterations;
                                values.push(u);
                                break;
                            }
                            Err(GlattError::NotConverged { .. }) => return Ok(Shifted::Missed),
                            Err(e) => return Err(e),
                        }
                    }
                }
                if steps >= budget || basis.len() >= cap {
                    return Ok(Shifted::Missed);
                }
                basis.step(solver, &apply_f, &self.mass)?;
                steps += 1;
                let est = estimate.map_or(1.0, |(_, e)| e);
                if !progress(Progress {
                    rhs: j,
                    iterations: steps,
                    relative_residual: est,
                }) {
                    return Err(GlattError::Cancelled { iterations: steps });
                }
            }
        }
        stats.iterations = steps;
        stats.solve_seconds = t.elapsed().as_secs_f64();
        Ok(Shifted::Solved(Box::new(Solution { values, stats })))
    }
}

/// The product with the factored matrix `F = A(alpha_0)` from the system at `alpha`:
/// `A(alpha) = s F + c M` (`s = alpha / alpha_0`, `c = 1 - s`), so `F x = (A x - c M x) / s`.
fn factor_product<'a>(
    system: &'a CsrMatrix,
    mass: &'a [f64],
    alpha: Option<f64>,
    alpha0: f64,
) -> impl Fn(&[f64], &mut [f64]) + 'a {
    let s = alpha.map_or(1.0, |a| a / alpha0);
    let c = 1.0 - s;
    move |x: &[f64], y: &mut [f64]| {
        system.mul_vec_into(x, y);
        for ((yi, xi), m) in y.iter_mut().zip(x).zip(mass) {
            *yi = (*yi - c * m * xi) / s;
        }
    }
}

/// Outcome of [`SmoothingProblem::shifted_solve`].
enum Shifted {
    Solved(Box<Solution>),
    /// Tried and missed within its budget (the factor of the earlier alpha is not worth more
    /// PCG: refactorise).
    Missed,
    /// Not tried (no factor, no budget measured yet, or no memory for a basis).
    Unavailable,
}

impl SmoothingProblem {
    /// The first solve's initial iterates: the data `f` where its residual is below `||b||` (a
    /// smooth `f` is close to `u`), else zero (noisy data on a sliver-rich mesh can start
    /// `laplacian-natural` at a residual of 5e8 ||b||).
    fn data_or_zero(&self, data: &[Vec<f64>], rhs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut r = vec![0.0; self.n];
        data.iter()
            .zip(rhs)
            .map(|(f, b)| {
                self.system.residual_into(f, b, &mut r);
                if norm(&r) < norm(b) {
                    f.clone()
                } else {
                    vec![0.0; self.n]
                }
            })
            .collect()
    }

    /// Initial iterates for a solve at `alpha` from the last solutions: per right-hand side the
    /// last solution `u_1`, its linear extrapolation in alpha through the one before, or the
    /// quadratic one through the last three (Lagrange weights in alpha), each extrapolation only
    /// while `|alpha - alpha_1| <= 2 |alpha_1 - alpha_0|`; whichever has the smallest residual
    /// for the current system (the solution is smooth in alpha, so for a slider's steps the
    /// extrapolations' errors are of second and third order in the step). `None` before the
    /// first solve or for another number of right-hand sides.
    fn initial_guesses(&self, alpha: f64, data: &[Vec<f64>], rhs: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
        let (a_last, last) = self.history.last()?;
        if last.len() != data.len() {
            return None;
        }
        // The usable history, newest first: distinct alphas, the same number of solutions.
        let mut points: Vec<(f64, &Vec<Vec<f64>>)> = Vec::with_capacity(3);
        for (a, u) in self.history.iter().rev() {
            if u.len() == last.len() && points.iter().all(|(b, _)| b != a) {
                points.push((*a, u));
            }
        }
        let near = points
            .get(1)
            .is_some_and(|(a_prev, _)| (alpha - a_last).abs() <= 2.0 * (a_last - a_prev).abs());
        if !near {
            return Some(last.clone());
        }
        // Lagrange weights at `alpha` through the first `k` points.
        let weights = |k: usize| -> Vec<f64> {
            (0..k)
                .map(|i| {
                    (0..k)
                        .filter(|&j| j != i)
                        .map(|j| (alpha - points[j].0) / (points[i].0 - points[j].0))
                        .product()
                })
                .collect()
        };
        let schemes: Vec<Vec<f64>> = (2..=points.len()).map(weights).collect();
        let mut r = vec![0.0; self.n];
        let mut residual = |u: &[f64], b: &[f64]| {
            self.system.mul_vec_into(u, &mut r);
            r.iter().zip(b).map(|(x, y)| (y - x) * (y - x)).sum::<f64>()
        };
        Some(
            (0..last.len())
                .map(|k| {
                    let mut best = last[k].clone();
                    let mut best_res = residual(&best, &rhs[k]);
                    for w in &schemes {
                        let mut ext = vec![0.0; self.n];
                        for (wi, (_, u)) in w.iter().zip(&points) {
                            for (e, x) in ext.iter_mut().zip(&u[k]) {
                                *e += wi * x;
                            }
                        }
                        let res = residual(&ext, &rhs[k]);
                        if res < best_res {
                            (best, best_res) = (ext, res);
                        }
                    }
                    best
                })
                .collect(),
        )
    }

    /// Builds the aggregation AMG hierarchy of a mesh system (first use) or rebuilds it for a new
    /// alpha (aggregates and tentative prolongators kept); returns the seconds spent.
    fn prepare_amg(&mut self) -> Result<f64> {
        let layout = self.mesh.as_ref().ok_or_else(|| multigrid_unavailable("this domain"))?;
        let t = Instant::now();
        match &mut self.amg {
            None => {
                self.amg = Some(AggregationAmg::new(
                    &self.system,
                    &layout.near_null(None),
                    &AmgOptions::default(),
                )?);
            }
            Some(amg) if self.mg_stale => amg.rebuild(&self.system)?,
            Some(_) => return Ok(0.0),
        }
        self.mg_stale = false;
        Ok(t.elapsed().as_secs_f64())
    }

    /// Builds the preconditioner of `laplacian` smoothing (the screened Poisson one,
    /// [`crate::screened`]) or of `laplacian-natural` smoothing (the Schur complement one,
    /// [`crate::schur`]) on first use, or refills it for a new alpha; returns the seconds spent.
    fn prepare_screened(&mut self, alpha: f64) -> Result<f64> {
        let l = self.laplacian.as_ref().ok_or_else(|| {
            GlattError::InvalidInput(format!(
                "the screened Poisson and Schur complement preconditioners are for `laplacian` and `laplacian-natural` smoothing, not `{}`",
                self.energy
            ))
        })?;
        // A Schur complement whose hierarchy went to a device plan is built anew.
        if self.schur.as_ref().is_some_and(NaturalSchur::hierarchy_released) {
            self.schur = None;
        }
        if let Some(s) = &mut self.schur {
            if s.alpha() == alpha {
                return Ok(0.0);
            }
            s.set_alpha(alpha)?;
            return Ok(s.rebuild_seconds());
        }
        if let Some(s) = &mut self.screened {
            if s.alpha() == alpha {
                return Ok(0.0);
            }
            s.set_alpha(alpha)?;
            return Ok(s.rebuild_seconds());
        }
        let near_null;
        let layout = match (&self.grid, &self.mesh) {
            (Some(g), _) => ScreenedLayout::Grid {
                rows: g.rows,
                cols: g.cols,
                nodes: &g.nodes,
            },
            (None, Some(m)) => {
                near_null = m.near_null(None);
                ScreenedLayout::Mesh { near_null: &near_null }
            }
            (None, None) => return Err(multigrid_unavailable("this domain")),
        };
        match &self.natural_rows {
            Some(rows) => {
                let s = if self.one_shot {
                    NaturalSchur::one_shot(l, &self.mass, rows, alpha, &layout)?
                } else {
                    NaturalSchur::new(l, &self.mass, rows, alpha, &layout)?
                };
                let t = s.setup_seconds();
                self.schur = Some(s);
                Ok(t)
            }
            None => {
                let s = if self.one_shot {
                    ScreenedPoisson::one_shot(l, &self.mass, alpha, &layout)?
                } else {
                    ScreenedPoisson::new(l, &self.mass, alpha, &layout)?
                };
                let t = s.setup_seconds();
                self.screened = Some(s);
                Ok(t)
            }
        }
    }

    /// `laplacian-natural`: the unknowns whose rows of `L` `Q_Ln` keeps (the interior ones;
    /// `None` for the other energies). Without any, `Q_Ln = 0` and the system is `(1 - alpha) M`.
    pub fn natural_rows(&self) -> Option<&[usize]> {
        self.natural_rows.as_deref()
    }

    /// The Schur complement preconditioner (`laplacian-natural`), once a multigrid solve has
    /// built it.
    pub fn natural_schur(&self) -> Option<&NaturalSchur> {
        self.schur.as_ref()
    }

    /// The screened Poisson preconditioner (`laplacian`), once a multigrid
    /// solve has built it.
    pub fn screened_poisson(&self) -> Option<&ScreenedPoisson> {
        self.screened.as_ref()
    }

    /// Builds the multigrid hierarchy (first use) or rebuilds its numeric values for a new alpha;
    /// returns the seconds spent.
    fn prepare_multigrid(&mut self, alpha: f64) -> Result<f64> {
        let layout = self.grid.as_ref().ok_or_else(|| multigrid_unavailable("this domain"))?;
        match &mut self.mg {
            None => {
                let options = MultigridOptions::default();
                let mg = if self.one_shot {
                    GridMultigrid::new(layout.rows, layout.cols, &layout.nodes, &self.system, &options)?
                } else {
                    GridMultigrid::with_components(
                        layout.rows,
                        layout.cols,
                        &layout.nodes,
                        &self.system,
                        &[&self.q_values, &self.m_values],
                        &options,
                    )?
                };
                let t = mg.setup_seconds();
                self.mg = Some(mg);
                self.mg_stale = false;
                Ok(t)
            }
            Some(mg) if self.mg_stale => {
                if mg.num_components() == 2 {
                    mg.set_weights(&self.system, &[alpha, 1.0 - alpha])?;
                } else {
                    // Built one-shot: the Galerkin products again, with the kept P.
                    mg.rebuild(&self.system)?;
                }
                self.mg_stale = false;
                Ok(mg.rebuild_seconds())
            }
            Some(_) => Ok(0.0),
        }
    }

    /// The multigrid hierarchy, once a multigrid solve has built it.
    pub fn multigrid(&self) -> Option<&GridMultigrid> {
        self.mg.as_ref()
    }

    /// Marks this problem as solved once (`true`) or for several alphas (`false`, the
    /// default). A one-shot problem builds its grid hierarchy without the components `P^T Q P`
    /// and `P^T M P` that make a new alpha an O(nnz) refill ([`GridMultigrid::set_weights`]):
    /// they take 16 bytes per coarse entry where the operators take 12, so the hierarchy then
    /// needs about half the memory (0.31 GB instead of 0.63 GB for the 1024^2 `hessian` disk,
    /// [`GridMultigrid::memory_bytes`]); `laplacian` builds its screened Poisson preconditioner
    /// likewise ([`ScreenedPoisson::one_shot`]), `laplacian-natural` its Schur complement one
    /// ([`NaturalSchur::one_shot`]). A new alpha still works, by recomputing the
    /// Galerkin products ([`GridMultigrid::rebuild`]). Takes effect for a hierarchy built after
    /// the call.
    pub fn set_one_shot(&mut self, one_shot: bool) {
        self.one_shot = one_shot;
    }

    /// Whether this problem is marked as solved once ([`SmoothingProblem::set_one_shot`]).
    pub fn is_one_shot(&self) -> bool {
        self.one_shot
    }

    /// Drops the grid hierarchy and the screened Poisson preconditioner, and gives the
    /// hierarchy of the Schur complement preconditioner (`laplacian-natural`) up
    /// ([`NaturalSchur::release_hierarchy`]), keeping the parts its Woodbury identity applies:
    /// a one-shot device solve, whose plan holds the matrices it needs, frees them with it. A
    /// later multigrid solve (or [`SmoothingProblem::natural_schur_at`]) builds them anew.
    pub fn drop_multigrid(&mut self) {
        self.mg = None;
        self.mg_stale = true;
        self.screened = None;
        if let Some(s) = &mut self.schur {
            s.release_hierarchy();
        }
    }

    /// The aggregation AMG hierarchy (meshes), once a multigrid solve has built it.
    pub fn amg(&self) -> Option<&AggregationAmg> {
        self.amg.as_ref()
    }

    /// Sets `alpha` and returns the aggregation AMG hierarchy of a mesh system at it, with the
    /// seconds spent: built on first use, rebuilt (aggregates kept) when alpha changed. For a GPU
    /// V-cycle kept across alphas. Errors on grids.
    pub fn mesh_amg_at(&mut self, alpha: f64) -> Result<(&AggregationAmg, f64)> {
        self.set_alpha(alpha)?;
        let seconds = self.prepare_amg()?;
        let amg = self.amg.as_ref().ok_or_else(|| multigrid_unavailable("this domain"))?;
        Ok((amg, seconds))
    }

    /// Sets `alpha` and returns the Schur complement preconditioner of the `laplacian-natural`
    /// system at it, with the seconds spent: built on first use, refilled when alpha changed (0
    /// when it did not). For a GPU V-cycle of `Sigma` kept across alphas. Errors for the other
    /// energies.
    pub fn natural_schur_at(&mut self, alpha: f64) -> Result<(&NaturalSchur, f64)> {
        if self.natural_rows.is_none() {
            return Err(GlattError::InvalidInput(format!(
                "the Schur complement preconditioner is for `laplacian-natural` smoothing, not `{}`",
                self.energy
            )));
        }
        self.set_alpha(alpha)?;
        let seconds = self.prepare_screened(alpha)?;
        let s = self
            .schur
            .as_ref()
            .ok_or_else(|| multigrid_unavailable("this domain"))?;
        Ok((s, seconds))
    }

    /// Sets `alpha` and returns the screened Poisson preconditioner of the `laplacian` system at
    /// it, with the seconds spent: built on first use, refilled when alpha changed (0 when it did
    /// not). For a GPU V-cycle kept across alphas. Errors for the other energies.
    pub fn screened_poisson_at(&mut self, alpha: f64) -> Result<(&ScreenedPoisson, f64)> {
        self.set_alpha(alpha)?;
        let seconds = self.prepare_screened(alpha)?;
        let sp = self
            .screened
            .as_ref()
            .ok_or_else(|| multigrid_unavailable("this domain"))?;
        Ok((sp, seconds))
    }

    /// Sets `alpha` and returns the grid multigrid hierarchy of the system at it, with the
    /// seconds spent: built on first use, afterwards only its numeric values are rebuilt
    /// (`alpha P^T Q P + (1 - alpha) P^T M P` per level) when alpha changed (0 when it did not).
    /// For a GPU V-cycle kept across alphas. Errors on meshes.
    pub fn grid_multigrid_at(&mut self, alpha: f64) -> Result<(&GridMultigrid, f64)> {
        self.set_alpha(alpha)?;
        let seconds = self.prepare_multigrid(alpha)?;
        let mg = self.mg.as_ref().ok_or_else(|| multigrid_unavailable("this domain"))?;
        Ok((mg, seconds))
    }
}

/// Interpolation: `minimise E(u)` subject to `u_k = g_k` at the fixed nodes `k`.
///
/// With free nodes `f`, the minimiser solves `Q_ff u_f = -Q_fk g`. Construction checks that the
/// problem is well posed: fixed indices in range and distinct, for `laplacian` a fixed node in
/// every connected part, for `hessian` on planar domains fixed nodes that are not all collinear
/// in every part (its null space is the affine functions), no free node without energy coupling,
/// and finally, numerically, that `Q_ff` is not singular (which catches `laplacian-natural`
/// without values on every piece of boundary, whose null space holds all harmonic functions).
#[derive(Debug, Clone)]
pub struct InterpolationProblem {
    energy: Energy,
    n: usize,
    fixed: Vec<usize>,
    free: Vec<usize>,
    /// `Q_ff`, shared with device plans ([`InterpolationProblem::shared_reduced_matrix`]).
    a_ff: Arc<CsrMatrix>,
    a_fk: CsrMatrix,
    setup_seconds: f64,
    direct: Option<DirectSolver>,
    factor_stale: bool,
    checked: bool,
    planar: bool,
    grid: Option<GridLayout>,
    mg: Option<GridMultigrid>,
    mesh: Option<AmgLayout>,
    amg: Option<AggregationAmg>,
}

impl InterpolationProblem {
    /// Sets up the problem for `energy` on `domain` with the given fixed unknowns.
    pub fn new(domain: &dyn Discretization, energy: Energy, fixed: &[usize]) -> Result<Self> {
        let t = Instant::now();
        let n = domain.num_unknowns();
        if n == 0 {
            return Err(GlattError::EmptyDomain(domain.describe()));
        }
        let mut is_fixed = vec![false; n];
        for &k in fixed {
            if k >= n {
                return Err(GlattError::IndexOutOfRange {
                    what: "fixed node".into(),
                    index: k,
                    len: n,
                });
            }
            if is_fixed[k] {
                return Err(GlattError::InvalidInput(format!(
                    "fixed {} is given more than once",
                    domain.node_name(k)
                )));
            }
            is_fixed[k] = true;
        }
        if fixed.is_empty() {
            return Err(GlattError::IllPosed(format!(
                "interpolation with {energy} needs fixed values, none were given"
            )));
        }
        let q = domain.energy_matrix(energy)?;
        let free: Vec<usize> = (0..n).filter(|&i| !is_fixed[i]).collect();
        check_well_posed(domain, energy, &q, &is_fixed)?;
        let a_ff = q.select(&free, &free)?;
        let a_fk = q.select(&free, fixed)?;
        let grid = domain.as_grid().map(|g| GridLayout {
            rows: g.rows(),
            cols: g.cols(),
            nodes: free.iter().map(|&i| g.nodes()[i]).collect(),
        });
        Ok(Self {
            energy,
            n,
            fixed: fixed.to_vec(),
            free,
            a_ff: Arc::new(a_ff),
            a_fk,
            setup_seconds: t.elapsed().as_secs_f64(),
            direct: None,
            factor_stale: true,
            checked: false,
            planar: domain.planar_positions().is_some(),
            grid,
            mg: None,
            mesh: AmgLayout::of(domain),
            amg: None,
        })
    }

    /// The energy minimised.
    pub fn energy(&self) -> Energy {
        self.energy
    }

    /// The fixed unknowns, in the order their values are expected.
    pub fn fixed(&self) -> &[usize] {
        &self.fixed
    }

    /// The free unknowns (ascending).
    pub fn free(&self) -> &[usize] {
        &self.free
    }

    /// The aggregation AMG hierarchy of the reduced system `Q_ff` (meshes; affine near-null
    /// space on the free vertices), built on first use, with the seconds spent (0 when it
    /// existed). Errors on grids.
    pub fn mesh_amg(&mut self) -> Result<(&AggregationAmg, f64)> {
        let t = Instant::now();
        if self.amg.is_none() {
            let layout = self.mesh.as_ref().ok_or_else(|| multigrid_unavailable("this domain"))?;
            let near_null = layout.near_null(Some(&self.free));
            self.amg = Some(AggregationAmg::new(&self.a_ff, &near_null, &AmgOptions::default())?);
        }
        let seconds = t.elapsed().as_secs_f64();
        let amg = self.amg.as_ref().ok_or_else(|| multigrid_unavailable("this domain"))?;
        Ok((amg, seconds))
    }

    /// The reduced system matrix `Q_ff`.
    pub fn reduced_matrix(&self) -> &CsrMatrix {
        &self.a_ff
    }

    /// `Q_ff` shared, for holders that would otherwise copy it (a device plan: 0.1 GB at 1024^2).
    pub fn shared_reduced_matrix(&self) -> Arc<CsrMatrix> {
        Arc::clone(&self.a_ff)
    }

    /// The reduced right-hand side `-Q_fk g` for fixed values `g` (one per fixed node).
    pub fn reduced_rhs(&self, g: &[f64]) -> Result<Vec<f64>> {
        if g.len() != self.fixed.len() {
            return Err(GlattError::LengthMismatch {
                what: "fixed values (one per fixed node)".into(),
                expected: self.fixed.len(),
                got: g.len(),
            });
        }
        Ok(self.a_fk.mul_vec(g).into_iter().map(|v| -v).collect())
    }

    /// Expands free values `u_f` and fixed values `g` into a full vector of length `n`.
    pub fn expand(&self, u_free: &[f64], g: &[f64]) -> Vec<f64> {
        let mut u = vec![0.0; self.n];
        for (&i, &v) in self.free.iter().zip(u_free) {
            u[i] = v;
        }
        for (&k, &v) in self.fixed.iter().zip(g) {
            u[k] = v;
        }
        u
    }

    /// Checks numerically that `Q_ff` is not singular, by factoring it once (the factor is kept
    /// for the direct solver) and estimating its extreme eigenvalues.
    ///
    /// [`InterpolationProblem::solve`] calls this itself; other solvers (the GPU) call it before
    /// solving when the structural checks of [`InterpolationProblem::new`] cannot decide (for
    /// `laplacian-natural`, and for `hessian` on surfaces). Done once per problem.
    pub fn check_regular(&mut self) -> Result<()> {
        if self.checked || self.free.is_empty() {
            return Ok(());
        }
        if self.direct.is_none() {
            self.direct = Some(analyze_direct(&self.a_ff, self.grid.as_ref())?);
        }
        let solver = self
            .direct
            .as_mut()
            .ok_or_else(|| GlattError::Factorization("no symbolic analysis".into()))?;
        match solver.factorize(&self.a_ff) {
            Ok(()) => {}
            Err(GlattError::Factorization(_)) => {
                return Err(GlattError::IllPosed(format!(
                    "{}: the reduced system is singular (the fixed values do not determine the {} interpolant)",
                    self.energy, self.energy
                )))
            }
            Err(e) => return Err(e),
        }
        self.factor_stale = false;
        check_numerically_regular(&self.a_ff, solver, self.energy)?;
        self.checked = true;
        Ok(())
    }

    /// Whether the structural checks alone settle well-posedness (`laplacian`, and `hessian` on
    /// planar domains); otherwise [`InterpolationProblem::check_regular`] is needed.
    pub fn structurally_settled(&self) -> bool {
        match self.energy {
            Energy::Laplacian => true,
            Energy::Hessian => self.planar,
            Energy::LaplacianNatural => false,
        }
    }

    /// From how many free nodes on [`SolverKind::Auto`] picks multigrid for this problem: for
    /// `hessian` on grids where the structural checks settle well-posedness,
    /// [`crate::solver::AUTO_MULTIGRID_MIN_UNKNOWNS`], or with the V-cycle on a hardware GPU
    /// (`device`) [`crate::solver::AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS`]; never otherwise.
    ///
    /// Measured for interpolation (`examples/auto_bench.rs --problem interpolate`: every 64th
    /// node of the disk with two holes fixed, 2-core CPU, direct against multigrid): first solves
    /// 1.97 vs 1.75 s at 512^2 (155,000 free nodes), 8.1 vs 6.7 s at 1024^2, 18.0 vs 14.8 s at
    /// 1448^2 (1.25 million); solves for new values of the same nodes 0.07 vs 1.47 s, 0.28 vs
    /// 4.05 s, 0.58 vs 10.8 s. Multigrid's first solve is about 1.2x faster throughout (the
    /// direct one includes the numerical regularity check's six solves with the factor, by the
    /// re-solve times about 1.7 s of the 8.1 s at 1024^2), the factor's
    /// later solves 14-21x faster, and its memory about 2.6x the hierarchy's; so the smoothing
    /// thresholds stand, where the factor passes about 4 GB.
    pub fn auto_multigrid_min_free(&self, device: bool) -> Option<usize> {
        (self.grid.is_some() && self.structurally_settled() && self.energy == Energy::Hessian).then_some(if device {
            crate::solver::AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS
        } else {
            crate::solver::AUTO_MULTIGRID_MIN_UNKNOWNS
        })
    }

    /// Solves for every vector of fixed values in `values` (each of length `fixed().len()`).
    ///
    /// [`SolverKind::Multigrid`] builds a hierarchy over the free nodes (`P`'s fine side restricted
    /// to them) on first use. [`SolverKind::Auto`] uses it for `hessian` on grids from
    /// [`crate::solver::AUTO_MULTIGRID_MIN_UNKNOWNS`] free nodes on (where the structural checks
    /// settle well-posedness, so no factor is needed); else the direct solver.
    pub fn solve(
        &mut self,
        values: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<Solution> {
        check_finite("fixed value", values)?;
        let rhs = values.iter().map(|g| self.reduced_rhs(g)).collect::<Result<Vec<_>>>()?;
        if self.free.is_empty() {
            let mut stats = SolveStats::cpu("none", "none", 0);
            stats.setup_seconds = self.setup_seconds;
            return Ok(Solution {
                values: values.iter().map(|g| self.expand(&[], g)).collect(),
                stats,
            });
        }
        let t = Instant::now();
        // Auto picks multigrid only where the structural checks settle well-posedness: otherwise
        // the regularity check factors `Q_ff` anyway and the direct solve is then nearly free.
        let settled = self.structurally_settled();
        let kind = opts
            .solver
            .resolve(self.free.len(), self.auto_multigrid_min_free(false));
        if kind != SolverKind::Multigrid || !settled {
            self.check_regular()?;
        }
        if kind == SolverKind::Multigrid && self.grid.is_none() {
            self.mesh_amg()?;
        }
        if kind == SolverKind::Multigrid && self.grid.is_some() && self.mg.is_none() {
            let layout = self.grid.as_ref().ok_or_else(|| multigrid_unavailable("this domain"))?;
            self.mg = Some(GridMultigrid::new(
                layout.rows,
                layout.cols,
                &layout.nodes,
                &self.a_ff,
                &MultigridOptions::default(),
            )?);
        }
        let extra_setup = t.elapsed().as_secs_f64();
        let opts = SolveOptions { solver: kind, ..*opts };
        let (u_free, mut stats) = solve_spd(
            &self.a_ff,
            &rhs,
            None,
            &opts,
            &mut self.direct,
            (&mut self.factor_stale, true),
            self.grid.as_ref(),
            self.mg.as_ref().map(MgRef::Grid).or(self.amg.as_ref().map(MgRef::Mesh)),
            progress,
        )?;
        stats.setup_seconds += std::mem::take(&mut self.setup_seconds) + extra_setup;
        let values = u_free.iter().zip(values).map(|(uf, g)| self.expand(uf, g)).collect();
        Ok(Solution { values, stats })
    }
}

/// Connected components of the graph of `q` (nodes coupled by a nonzero off-diagonal entry).
fn components(q: &CsrMatrix) -> Vec<usize> {
    let n = q.nrows();
    let mut comp = vec![usize::MAX; n];
    let mut next = 0;
    let mut stack = Vec::new();
    for s in 0..n {
        if comp[s] != usize::MAX {
            continue;
        }
        comp[s] = next;
        stack.push(s);
        while let Some(i) = stack.pop() {
            for (j, v) in q.row(i) {
                if v != 0.0 && comp[j] == usize::MAX {
                    comp[j] = next;
                    stack.push(j);
                }
            }
        }
        next += 1;
    }
    comp
}

fn check_well_posed(domain: &dyn Discretization, energy: Energy, q: &CsrMatrix, is_fixed: &[bool]) -> Result<()> {
    let n = is_fixed.len();
    // A free node that no energy term touches is undetermined.
    let diag = q.diagonal();
    if let Some(i) = (0..n).find(|&i| !is_fixed[i] && diag[i] <= 0.0) {
        return Err(GlattError::IllPosed(format!(
            "{} is free but the {energy} energy does not involve it (no stencil/element reaches \
             it); fix its value or enlarge the domain",
            domain.node_name(i)
        )));
    }
    let comp = components(q);
    let ncomp = comp.iter().copied().max().map_or(0, |m| m + 1);
    let mut fixed_in: Vec<Vec<usize>> = vec![Vec::new(); ncomp];
    let mut has_free = vec![false; ncomp];
    for i in 0..n {
        if is_fixed[i] {
            fixed_in[comp[i]].push(i);
        } else {
            has_free[comp[i]] = true;
        }
    }
    let positions = domain.planar_positions();
    for c in 0..ncomp {
        if !has_free[c] {
            continue;
        }
        let example = (0..n).find(|&i| comp[i] == c && !is_fixed[i]).unwrap_or(0);
        let fx = &fixed_in[c];
        match energy {
            Energy::Laplacian | Energy::LaplacianNatural => {
                if fx.is_empty() {
                    return Err(GlattError::IllPosed(format!(
                        "{energy} interpolation needs at least one fixed node in every connected part; the part \
                         containing {} has none (its null space contains the constants)",
                        domain.node_name(example)
                    )));
                }
            }
            Energy::Hessian => {
                let enough = match &positions {
                    Some(p) => !collinear(fx.iter().map(|&i| p[i])),
                    None => fx.len() >= 3,
                };
                if !enough {
                    return Err(GlattError::IllPosed(format!(
                        "hessian interpolation needs fixed nodes that are not all collinear in every connected \
                         part; the part containing {} has {} fixed node(s){} (the null space of the \
                         Hessian energy is the affine functions)",
                        domain.node_name(example),
                        fx.len(),
                        if fx.len() >= 2 { ", all on one line" } else { "" }
                    )));
                }
            }
        }
    }
    Ok(())
}

/// Whether all points lie on one line (relative tolerance on the spread).
fn collinear(points: impl Iterator<Item = [f64; 2]>) -> bool {
    let pts: Vec<[f64; 2]> = points.collect();
    if pts.len() < 3 {
        return true;
    }
    // Farthest pair from the first point defines the line; any point off it breaks collinearity.
    let p0 = pts[0];
    let far = pts
        .iter()
        .copied()
        .max_by(|a, b| {
            let da = (a[0] - p0[0]).hypot(a[1] - p0[1]);
            let db = (b[0] - p0[0]).hypot(b[1] - p0[1]);
            da.total_cmp(&db)
        })
        .unwrap_or(p0);
    let d = [far[0] - p0[0], far[1] - p0[1]];
    let len = d[0].hypot(d[1]);
    if len == 0.0 {
        return true;
    }
    pts.iter().all(|p| {
        let cross = (p[0] - p0[0]) * d[1] - (p[1] - p0[1]) * d[0];
        (cross / len).abs() <= 1e-9 * len
    })
}

/// Rejects a numerically singular `a` (a non-trivial null vector that survived the structural
/// checks) by comparing the smallest eigenvalue, estimated by inverse iteration with the
/// Cholesky factor, with the largest, estimated by power iteration.
fn check_numerically_regular(a: &CsrMatrix, solver: &DirectSolver, energy: Energy) -> Result<()> {
    let n = a.nrows();
    // Power iteration for lambda_max.
    let mut v: Vec<f64> = (0..n)
        .map(|i| 1.0 + ((i * 2_654_435_761) % 1000) as f64 / 1000.0)
        .collect();
    let mut lmax = 0.0;
    for _ in 0..20 {
        let nv = norm(&v);
        v.iter_mut().for_each(|x| *x /= nv);
        let w = a.mul_vec(&v);
        lmax = crate::solver::dot(&v, &w);
        v = w;
    }
    // Inverse iteration for lambda_min.
    let mut x: Vec<f64> = (0..n).map(|i| 1.0 + ((i * 40_503) % 997) as f64 / 997.0).collect();
    let mut lmin = f64::INFINITY;
    for _ in 0..6 {
        let nx = norm(&x);
        if !(nx.is_finite() && nx > 0.0) {
            lmin = 0.0;
            break;
        }
        x.iter_mut().for_each(|v| *v /= nx);
        let ax = a.mul_vec(&x);
        lmin = crate::solver::dot(&x, &ax);
        solver.apply_inverse(&mut x)?;
    }
    if lmin.partial_cmp(&(SINGULAR_RATIO * lmax)) != Some(std::cmp::Ordering::Greater) {
        return Err(GlattError::IllPosed(format!(
            "{energy} interpolation: the fixed values do not determine the interpolant (the reduced system is \
             singular: smallest/largest eigenvalue {:.1e}); fix more nodes{}",
            (lmin / lmax).max(0.0),
            if energy == Energy::LaplacianNatural {
                ", laplacian-natural needs values along every piece of boundary"
            } else {
                ""
            }
        )));
    }
    Ok(())
}

/// Below this ratio of smallest to largest eigenvalue `Q_ff` counts as singular. Well-posed grid
/// problems have ratios of order `h^4` (about `1e-12` at 1024^2); exact null vectors give round-off
/// level ratios near `1e-16`.
const SINGULAR_RATIO: f64 = 1e-14;

/// Relative residual of a problem's full solution, for tests and diagnostics.
pub fn smoothing_residual(problem: &SmoothingProblem, u: &[f64], f: &[f64]) -> Result<f64> {
    let b = problem.rhs(f)?;
    Ok(relative_residual(problem.system_matrix(), u, &b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warm_starts_extrapolate_in_alpha_when_that_lowers_the_residual() {
        let g = crate::GridDomain::from_fn(24, 24, 1.0 / 23.0, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45).expect("disk");
        let f: Vec<f64> = g.positions().iter().map(|p| (5.0 * p[0]).sin() + p[1] * p[1]).collect();
        let data = std::slice::from_ref(&f);
        let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
        let opts = SolveOptions {
            solver: SolverKind::Direct,
            ..SolveOptions::default()
        };
        assert!(
            p.initial_guesses(1e-3, data, &[]).is_none(),
            "nothing before the first solve"
        );
        p.solve(1e-3, data, &opts, &mut |_| true).expect("solve");
        let one = p.history[0].1.clone();
        p.set_alpha(1.2e-3).expect("alpha");
        let rhs = vec![p.rhs(&f).expect("rhs")];
        assert_eq!(p.initial_guesses(1.2e-3, data, &rhs), Some(one), "one solution: itself");
        p.solve(1.2e-3, data, &opts, &mut |_| true).expect("solve");
        // Next step of the same size: the extrapolation is closer than the last solution (3.8x
        // smaller residual here).
        p.set_alpha(1.4e-3).expect("alpha");
        let rhs = vec![p.rhs(&f).expect("rhs")];
        let guess = p.initial_guesses(1.4e-3, data, &rhs).expect("guess");
        let res = |u: &[f64]| relative_residual(p.system_matrix(), u, &rhs[0]);
        let last = p.history[1].1[0].clone();
        assert!(
            res(&guess[0]) < 0.5 * res(&last),
            "{} vs {}",
            res(&guess[0]),
            res(&last)
        );
        // A third solve: the quadratic extrapolation through all three beats the linear one.
        p.solve(1.4e-3, data, &opts, &mut |_| true).expect("solve");
        p.set_alpha(1.6e-3).expect("alpha");
        let rhs3 = vec![p.rhs(&f).expect("rhs")];
        let guess = p.initial_guesses(1.6e-3, data, &rhs3).expect("guess");
        let (u1, u2) = (&p.history[1].1[0], &p.history[2].1[0]);
        let linear: Vec<f64> = u2.iter().zip(u1).map(|(b, a)| 2.0 * b - a).collect();
        let res3 = |u: &[f64]| relative_residual(p.system_matrix(), u, &rhs3[0]);
        eprintln!("quadratic {} linear {}", res3(&guess[0]), res3(&linear));
        assert!(
            res3(&guess[0]) < 0.5 * res3(&linear),
            "{} vs {}",
            res3(&guess[0]),
            res3(&linear)
        );
        p.set_alpha(1.4e-3).expect("alpha");
        // Far outside the alphas (|t| > 2): the last solution.
        let last = p.history[2].1[0].clone();
        p.set_alpha(0.5).expect("alpha");
        let rhs = vec![p.rhs(&f).expect("rhs")];
        assert_eq!(p.initial_guesses(0.5, data, &rhs).expect("guess")[0], last);
        // Another number of right-hand sides: none.
        assert!(p.initial_guesses(0.5, &[f.clone(), f.clone()], &rhs).is_none());
    }

    #[test]
    fn a_shared_system_matrix_keeps_its_values_when_alpha_changes() {
        let g = crate::GridDomain::from_fn(16, 16, 1.0 / 15.0, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45).expect("disk");
        let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
        p.set_alpha(1e-3).expect("alpha");
        let held = p.shared_system_matrix();
        assert!(std::ptr::eq(&*held, p.system_matrix()), "shared, not copied");
        let before = held.values().to_vec();
        p.set_alpha(1e-2).expect("alpha");
        // The holder keeps the old values; the problem has the new ones on the same pattern.
        assert_eq!(held.values(), before.as_slice());
        assert!(!std::ptr::eq(&*held, p.system_matrix()));
        assert_eq!(p.system_matrix().col_idx(), held.col_idx());
        let expected: Vec<f64> = p
            .q_values
            .iter()
            .zip(&p.m_values)
            .map(|(q, m)| 1e-2 * q + (1.0 - 1e-2) * m)
            .collect();
        assert_eq!(p.system_matrix().values(), expected.as_slice());
        // Unshared again: new values are written in place.
        drop(held);
        let at = p.system_matrix() as *const CsrMatrix;
        p.set_alpha(2e-2).expect("alpha");
        assert!(std::ptr::eq(at, p.system_matrix()));
    }

    /// A one-shot problem's grid hierarchy has no components and takes about half the memory;
    /// its first multigrid solve equals that of a problem for several alphas bit for bit; after a
    /// new alpha its hierarchy (recomputed Galerkin products) equals a fresh one-shot problem's
    /// bit for bit, while the other's refilled components round differently, and both solves
    /// (warm-started) meet the tolerance and agree.
    /// The 64^2 disk with two holes, smooth data, multigrid options, and a one-shot and a kept
    /// `energy` smoothing problem on it.
    fn one_shot_and_kept(
        energy: Energy,
    ) -> (
        crate::GridDomain,
        Vec<f64>,
        SolveOptions,
        SmoothingProblem,
        SmoothingProblem,
    ) {
        let g = crate::grid::disk_two_holes(64);
        let f: Vec<f64> = g.positions().iter().map(|p| (5.0 * p[0]).sin() + p[1] * p[1]).collect();
        let opts = SolveOptions {
            solver: SolverKind::Multigrid,
            ..SolveOptions::default()
        };
        let (mut lean, full) = (
            SmoothingProblem::new(&g, energy).expect("problem"),
            SmoothingProblem::new(&g, energy).expect("problem"),
        );
        lean.set_one_shot(true);
        (g, f, opts, lean, full)
    }

    #[test]
    fn one_shot_problems_build_a_lean_hierarchy_and_solve_alike() {
        let (g, f, opts, mut lean, mut full) = one_shot_and_kept(Energy::Hessian);
        let data = std::slice::from_ref(&f);
        assert!(lean.is_one_shot() && !full.is_one_shot());
        let bits = |s: &Solution| s.values[0].iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let solve = |p: &mut SmoothingProblem, alpha: f64| p.solve(alpha, data, &opts, &mut |_| true).expect("solves");
        let (a, b) = (solve(&mut lean, 1e-3), solve(&mut full, 1e-3));
        assert!(a.stats.relative_residual <= 1e-8);
        assert!(a.stats.iterations == b.stats.iterations && bits(&a) == bits(&b));
        let (a, b) = (solve(&mut lean, 3e-2), solve(&mut full, 3e-2));
        let mut fresh = SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
        fresh.set_one_shot(true);
        solve(&mut fresh, 3e-2);
        assert!(a.stats.relative_residual <= 1e-8 && b.stats.relative_residual <= 1e-8);
        let (rebuilt, new) = (lean.multigrid().expect("kept"), fresh.multigrid().expect("built"));
        let vbits = |m: &CsrMatrix| m.values().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(rebuilt.coarse_operators().count() >= 2);
        assert!(rebuilt
            .coarse_operators()
            .zip(new.coarse_operators())
            .all(|(x, y)| x.col_idx() == y.col_idx() && vbits(x) == vbits(y)));
        let scale = a.values[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let diff = a.values[0]
            .iter()
            .zip(&b.values[0])
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(diff <= 1e-6 * scale, "{diff:e} of {scale:e}");
        let (ml, mf) = (lean.multigrid().expect("built"), full.multigrid().expect("built"));
        assert_eq!((ml.num_components(), mf.num_components()), (0, 2));
        // The components take 16 bytes per coarse entry where the operators take 12 and the
        // prolongations add less: about half.
        assert!(
            ml.memory_bytes() * 20 < mf.memory_bytes() * 11,
            "{} vs {}",
            ml.memory_bytes(),
            mf.memory_bytes()
        );
        lean.drop_multigrid();
        assert!(lean.multigrid().is_none());
        let again = lean.solve(1e-3, data, &opts, &mut |_| true).expect("rebuilt");
        assert!(again.stats.relative_residual <= 1e-8 && lean.multigrid().is_some());
    }

    /// `laplacian` one-shot: the screened Poisson preconditioner without components, the same
    /// solutions (to the solves' accuracy) before and after a new alpha; `laplacian-natural`
    /// likewise with the Schur complement one.
    #[test]
    fn one_shot_laplacian_energies_build_lean_preconditioners() {
        for (energy, name) in [
            (Energy::LaplacianNatural, NaturalSchur::NAME),
            (Energy::Laplacian, ScreenedPoisson::NAME),
        ] {
            let (_, f, opts, mut lean, mut full) = one_shot_and_kept(energy);
            let data = std::slice::from_ref(&f);
            for alpha in [1e-3, 3e-2] {
                let solve = |p: &mut SmoothingProblem| p.solve(alpha, data, &opts, &mut |_| true).expect("solves");
                let (a, b) = (solve(&mut lean), solve(&mut full));
                assert!(a.stats.relative_residual <= 1e-8 && b.stats.relative_residual <= 1e-8);
                assert_eq!(a.stats.preconditioner, name);
                let scale = b.values[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let diff = a.values[0]
                    .iter()
                    .zip(&b.values[0])
                    .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
                assert!(diff <= 1e-6 * scale, "{name}, alpha {alpha}: {diff:e} of {scale:e}");
            }
            // The natural hierarchy without components; the screened one also under 70% of
            // the bytes.
            let components = |p: &SmoothingProblem| {
                p.natural_schur()
                    .and_then(NaturalSchur::grid_multigrid)
                    .map(GridMultigrid::num_components)
            };
            let bytes = |p: &SmoothingProblem| p.screened_poisson().map(ScreenedPoisson::memory_bytes);
            if energy == Energy::LaplacianNatural {
                assert_eq!((components(&lean), components(&full)), (Some(0), Some(2)));
                // A hierarchy given up to a device plan is built anew when asked for again, at
                // the same alpha or another.
                for alpha in [3e-2, 1e-3] {
                    lean.drop_multigrid();
                    assert!(lean.natural_schur().is_some_and(NaturalSchur::hierarchy_released));
                    let (s, _) = lean.natural_schur_at(alpha).expect("built anew");
                    assert!(!s.hierarchy_released() && s.grid_multigrid().is_some() && s.alpha() == alpha);
                    let again = lean.solve(alpha, data, &opts, &mut |_| true).expect("solves");
                    assert!(again.stats.relative_residual <= 1e-8);
                }
            } else {
                let (sl, sf) = (bytes(&lean).expect("built"), bytes(&full).expect("built"));
                assert!(sl * 10 < sf * 7, "{sl} vs {sf}");
            }
        }
    }

    /// The shared reduced matrix of an interpolation problem is the problem's own, not a copy.
    #[test]
    fn interpolation_shares_its_reduced_matrix() {
        let g = crate::GridDomain::from_fn(16, 16, 1.0 / 15.0, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45).expect("disk");
        let fixed: Vec<usize> = (0..g.nodes().len()).step_by(7).collect();
        let p = InterpolationProblem::new(&g, Energy::Hessian, &fixed).expect("problem");
        let shared = p.shared_reduced_matrix();
        assert!(std::ptr::eq(&*shared, p.reduced_matrix()));
        assert_eq!(shared.nrows(), g.nodes().len() - fixed.len());
    }

    #[test]
    fn reused_factor_budget_is_a_factorisation_in_iterations() {
        assert_eq!(reused_factor_budget(0.12, 0.005), 20);
        assert_eq!(reused_factor_budget(10.0, 0.01), REUSED_FACTOR_MAX_ITERATIONS);
        assert_eq!(reused_factor_budget(0.03, 0.01), REUSED_FACTOR_MIN_ITERATIONS);
        assert_eq!(reused_factor_budget(0.12, 0.0), 0);
        assert_eq!(reused_factor_budget(0.0, 0.01), 0);
        assert_eq!(reused_factor_budget(f64::NAN, 0.01), 0);
    }
}
