//! **glatt**: the smoothness energies of geometry processing — the squared Hessian energy with
//! its natural boundary conditions, and the squared Laplacian with zero-Neumann or natural
//! boundary conditions — on masked 2D grids and triangle meshes, solved on the GPU (wgpu, WGSL)
//! or the CPU.
//!
//! The specification is Stein, Grinspun, Wardetzky, Jacobson 2018, "Natural Boundary Conditions
//! for Smoothing in Geometry Processing". Matrices follow libigl's conventions.
//!
//! This facade re-exports the workspace crates ([`core`], [`io`], [`gpu`]) and adds
//! [`Session`], which runs the problems on the backend the user asked for
//! ([`Backend::Auto`]: the GPU when an adapter exists, the CPU otherwise).
//!
//! ```
//! use glatt::prelude::*;
//!
//! // A disk on a 32x32 grid, noisy data, Hessian smoothing on the CPU.
//! let grid = GridDomain::from_fn(32, 32, 1.0 / 31.0, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45)?;
//! let data: Vec<f64> = grid.positions().iter().map(|p| p[0] + 0.1 * (40.0 * p[1]).sin()).collect();
//! let session = Session::new(Backend::Cpu)?;
//! let solution = session.smooth(Domain::Grid(&grid), Energy::Hessian, 1e-3, &[data], &SolveOptions::default())?;
//! assert!(solution.stats.relative_residual <= 1e-8);
//! # Ok::<(), glatt::GlattError>(())
//! ```

pub use glatt_core as core;
pub use glatt_core::{
    CsrMatrix, Discretization, Energy, GlattError, GridDomain, Progress, Result, SolveOptions, SolveStats, SolverKind,
};
pub use glatt_gpu as gpu;
pub use glatt_io as io;

use glatt_core::gmg::{GridMultigrid, MultigridOptions};
use glatt_core::mesh::TriMesh;
use glatt_core::problem::{InterpolationProblem, SmoothingProblem, Solution};
use glatt_gpu::multigrid::{GpuNaturalSchur, GpuVcycle, VcycleKind, VcycleOptions, VcyclePlan};
use glatt_gpu::{GpuContext, GpuOptions, GpuSystem, Precision};
use std::fmt;
use std::str::FromStr;

/// The names most programs need.
pub mod prelude {
    pub use crate::{Backend, Domain, Route, Session, Smoother, SmootherState};
    pub use glatt_core::mesh::TriMesh;
    pub use glatt_core::problem::{InterpolationProblem, SmoothingProblem, Solution};
    pub use glatt_core::{
        CsrMatrix, Discretization, Energy, GlattError, GridDomain, Progress, SolveOptions, SolveStats, SolverKind,
    };
}

/// Where solves run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// The GPU when an adapter exists, else the CPU (with a one-line warning).
    #[default]
    Auto,
    /// The GPU; no adapter is an error.
    Gpu,
    /// The CPU (sparse Cholesky or f64 PCG).
    Cpu,
}

impl Backend {
    /// `auto`, `gpu` or `cpu`.
    pub fn name(self) -> &'static str {
        match self {
            Backend::Auto => "auto",
            Backend::Gpu => "gpu",
            Backend::Cpu => "cpu",
        }
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Backend {
    type Err = GlattError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(Backend::Auto),
            "gpu" => Ok(Backend::Gpu),
            "cpu" => Ok(Backend::Cpu),
            other => Err(GlattError::InvalidInput(format!(
                "unknown backend '{other}' (expected auto, gpu or cpu)"
            ))),
        }
    }
}

/// The domain a problem lives on.
#[derive(Debug, Clone, Copy)]
pub enum Domain<'a> {
    /// A masked grid (finite differences, paper Appendix A).
    Grid(&'a GridDomain),
    /// A triangle mesh (mixed finite elements, paper section 5).
    Mesh(&'a TriMesh),
}

impl Domain<'_> {
    fn discretization(&self) -> &dyn Discretization {
        match self {
            Domain::Grid(g) => *g,
            Domain::Mesh(m) => *m,
        }
    }

    /// Number of unknowns.
    pub fn num_unknowns(&self) -> usize {
        self.discretization().num_unknowns()
    }
}

/// Where and how one solve runs, as [`Session::route`] chooses it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// A CPU solver of glatt-core: [`SolverKind::Direct`], [`SolverKind::Pcg`] or
    /// [`SolverKind::Multigrid`] (geometric multigrid on grids, aggregation AMG on meshes).
    Cpu(SolverKind),
    /// Jacobi-preconditioned CG on the GPU ([`GpuSystem`]: matrix-free on grids, CSR on meshes).
    GpuPcg,
    /// CG preconditioned by the geometric-multigrid V-cycle on the GPU ([`GpuVcycle`]; grids).
    GpuMultigrid,
}

/// A backend choice made once (creating the GPU device if needed) and used for many solves.
pub struct Session {
    gpu: Option<GpuContext>,
    /// The GPU was asked for ([`Backend::Gpu`], [`Session::with_gpu`]), not merely found.
    gpu_requested: bool,
    precision: Precision,
    warning: Option<String>,
    /// Identity of this session (and its device), so that a [`SmootherState`] keeps its GPU
    /// objects only when resumed by the session that made them.
    id: u64,
}

/// A fresh [`Session`] identity.
fn next_session_id() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

impl fmt::Debug for Session {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Session")
            .field("adapter", &self.adapter_name())
            .field("warning", &self.warning)
            .finish()
    }
}

impl Session {
    /// Chooses the backend: for [`Backend::Auto`] and [`Backend::Gpu`] a GPU device is created
    /// (honouring `WGPU_ADAPTER_NAME` / `WGPU_BACKEND`); `Auto` falls back to the CPU and records
    /// a warning ([`Session::warning`]) when no adapter exists, `Gpu` returns the error.
    pub fn new(backend: Backend) -> Result<Self> {
        let gpu = match backend {
            Backend::Cpu => {
                return Ok(Self {
                    gpu: None,
                    gpu_requested: false,
                    precision: Precision::Auto,
                    warning: None,
                    id: next_session_id(),
                })
            }
            Backend::Gpu | Backend::Auto => GpuContext::new(&GpuOptions::default()),
        };
        match (gpu, backend) {
            (Ok(ctx), Backend::Auto) => Ok(Self::auto_with_gpu(ctx)),
            (Ok(ctx), _) => Ok(Self::with_gpu(ctx)),
            (Err(e), Backend::Auto) => Ok(Self {
                gpu: None,
                gpu_requested: false,
                precision: Precision::Auto,
                warning: Some(format!("no usable GPU ({e}); solving on the CPU")),
                id: next_session_id(),
            }),
            (Err(e), _) => Err(e),
        }
    }

    /// Uses an existing GPU context (for example one wrapping the demo's eframe device) as
    /// [`Backend::Gpu`] does: [`SolverKind::Auto`] picks a GPU solver.
    pub fn with_gpu(ctx: GpuContext) -> Self {
        Self {
            gpu: Some(ctx),
            gpu_requested: true,
            precision: Precision::Auto,
            warning: None,
            id: next_session_id(),
        }
    }

    /// Uses an existing GPU context as [`Backend::Auto`] does: [`SolverKind::Auto`] uses it only
    /// where a GPU solver is the better choice (see [`Session::route`]).
    pub fn auto_with_gpu(ctx: GpuContext) -> Self {
        Self {
            gpu_requested: false,
            ..Self::with_gpu(ctx)
        }
    }

    /// Where a smoothing solve of `energy` on `domain` with `solver` runs (interpolation:
    /// [`Session::interpolation_route`]).
    ///
    /// - No GPU in the session: the CPU, with [`SolverKind::resolve`] for `Auto` (multigrid-PCG
    ///   for grid `hessian` systems of at least [`glatt_core::solver::AUTO_MULTIGRID_MIN_UNKNOWNS`]
    ///   unknowns and grid `laplacian` systems of at least
    ///   [`glatt_core::solver::AUTO_SCREENED_MIN_UNKNOWNS`], the direct solver otherwise).
    /// - `Direct` always runs on the CPU; `Pcg` runs Jacobi-PCG on the GPU.
    /// - `Multigrid` runs the GPU V-cycle (geometric multigrid on grids, aggregation AMG on
    ///   meshes, Chebyshev smoothing) when the GPU was asked for or is a hardware adapter, the CPU
    ///   multigrid (Gauss-Seidel) on a software adapter (lavapipe: an iteration of the CPU
    ///   V-cycle is faster than the device V-cycle there, 0.27 s against 0.51 s in f32 and
    ///   0.75 s in f64 at 1024^2, and it needs fewer of them). For `laplacian` the multigrid is
    ///   the screened Poisson preconditioner ([`glatt_core::screened`]) on either side; for
    ///   `laplacian-natural` the Schur complement preconditioner ([`glatt_core::schur`]), whose
    ///   inner solves run on the device as PCG with the V-cycle of its interior operator
    ///   ([`GpuNaturalSchur`]; the outer PCG and the Woodbury transforms on the host, in f64).
    /// - `Auto` with the GPU asked for: the GPU multigrid for every energy, grids and meshes; on
    ///   meshes only while it converges fast: a device AMG solve predicted or found to need more
    ///   than [`AUTO_MESH_MAX_CYCLES`] iterations ([`AUTO_MESH_MAX_INNER_CYCLES`] inner ones for
    ///   `laplacian-natural`), or not converging, is given up and the CPU direct solver answers
    ///   instead ([`SolveStats::fallback`] says why; a [`Smoother`] whose AMG was too slow then
    ///   stays direct, while [`Session::smooth`] and [`Session::interpolate`] start afresh each
    ///   call). The route is the first choice: that fallback happens during the solve.
    /// - The device V-cycle runs in f64 on a hardware adapter with `SHADER_F64`, else (on
    ///   software adapters, whose f32 cycle is faster, on adapters without f64, or with
    ///   [`Session::set_precision`] f32) in f32 as the preconditioner of an f64 PCG on the host
    ///   ([`glatt_gpu::multigrid`], "f32"; statistics report `f32+refinement`); the f64 residual
    ///   contract holds either way (with [`Precision::F64`] an adapter without f64 fails the
    ///   device multigrid if the GPU was asked for, and is not used for it if the GPU was merely
    ///   found). `Auto` with a GPU merely found ([`Backend::Auto`]): the CPU's choice, except
    ///   that its multigrid runs as the GPU V-cycle on a hardware adapter, from
    ///   [`glatt_core::solver::AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS`] (`hessian`) and
    ///   [`glatt_core::solver::AUTO_DEVICE_SCREENED_MIN_UNKNOWNS`] (`laplacian`) unknowns on. Jacobi-PCG is never an
    ///   automatic choice: it needs more than 20,000 iterations on a 256^2 `hessian` grid.
    pub fn route(&self, domain: Domain<'_>, energy: Energy, solver: SolverKind) -> Result<Route> {
        let grid = matches!(domain, Domain::Grid(_));
        let n = domain.num_unknowns();
        let Some(ctx) = &self.gpu else {
            return Ok(Route::Cpu(
                solver.resolve(n, glatt_core::solver::auto_multigrid_min_unknowns(grid, energy)),
            ));
        };
        // The device V-cycle runs in f64, or without SHADER_F64 (or asked to) in f32 inside the
        // host's f64 PCG. `Precision::F64` on an adapter without f64: an error at the V-cycle's
        // set-up where the GPU was asked for, the CPU's choice where it was merely found.
        let gpu_mg_wanted =
            self.gpu_requested || (!ctx.is_software() && (ctx.has_f64() || self.precision != Precision::F64));
        // Auto's multigrid threshold: lower where the V-cycle runs on the device.
        let mg_from = if gpu_mg_wanted {
            glatt_core::solver::auto_device_multigrid_min_unknowns(grid, energy)
        } else {
            glatt_core::solver::auto_multigrid_min_unknowns(grid, energy)
        };
        Ok(match solver {
            SolverKind::Direct => Route::Cpu(SolverKind::Direct),
            SolverKind::Pcg => Route::GpuPcg,
            SolverKind::Multigrid if gpu_mg_wanted => Route::GpuMultigrid,
            SolverKind::Multigrid => Route::Cpu(SolverKind::Multigrid),
            // The device multigrid converges for every energy (`laplacian`: the screened Poisson
            // preconditioner, 24 iterations at 96^2, where Jacobi-PCG misses 1e-8 after 5000 at
            // 256^2; `laplacian-natural`: the Schur complement one); on meshes only while the
            // AMG converges fast (`MeshBudget`, during the solve).
            SolverKind::Auto if self.gpu_requested => Route::GpuMultigrid,
            SolverKind::Auto => match solver.resolve(n, mg_from) {
                // (`resolve` picks multigrid only for grid hessian and laplacian systems.)
                SolverKind::Multigrid if gpu_mg_wanted => Route::GpuMultigrid,
                kind => Route::Cpu(kind),
            },
        })
    }

    /// [`Session::route`] for interpolating `problem` (on `domain` with `energy`): `Auto`'s
    /// multigrid counts free nodes and is chosen only for `hessian` on grids
    /// ([`InterpolationProblem::auto_multigrid_min_free`]), as the CPU's
    /// [`InterpolationProblem::solve`] does; other solvers route as for smoothing.
    pub fn interpolation_route(
        &self,
        domain: Domain<'_>,
        energy: Energy,
        solver: SolverKind,
        problem: &InterpolationProblem,
    ) -> Result<Route> {
        let route = self.route(domain, energy, solver)?;
        if solver != SolverKind::Auto || self.gpu_requested {
            return Ok(route);
        }
        let n = problem.free().len();
        Ok(match route {
            Route::GpuMultigrid => match solver.resolve(n, problem.auto_multigrid_min_free(true)) {
                SolverKind::Multigrid => Route::GpuMultigrid,
                kind => Route::Cpu(kind),
            },
            Route::Cpu(_) => Route::Cpu(solver.resolve(n, problem.auto_multigrid_min_free(false))),
            other => other,
        })
    }

    /// Sets the GPU arithmetic (`Auto`: f64 when the adapter has `SHADER_F64`, else f32; for the
    /// device multigrid f32 on software adapters too, [`glatt_gpu::multigrid::vcycle_precision`]):
    /// for Jacobi-PCG f32 kernels refined on the device ([`GpuSystem`]), for the device multigrid
    /// an f32 V-cycle inside the host's f64 PCG ([`glatt_gpu::multigrid`]). `F64` without
    /// `SHADER_F64` makes GPU solves fail with the reason where the GPU was asked for; where it
    /// was merely found ([`Backend::Auto`]) multigrid leaves such an adapter out.
    pub fn set_precision(&mut self, precision: Precision) {
        self.precision = precision;
    }

    /// Why `Auto` fell back to the CPU, if it did.
    pub fn warning(&self) -> Option<&str> {
        self.warning.as_deref()
    }

    /// The GPU adapter in use, `None` on the CPU.
    pub fn adapter_name(&self) -> Option<&str> {
        self.gpu.as_ref().map(|g| g.adapter_name())
    }

    /// The GPU context, if solves run on the GPU.
    pub fn gpu(&self) -> Option<&GpuContext> {
        self.gpu.as_ref()
    }

    /// Smoothing `(alpha Q + (1 - alpha) M) u = (1 - alpha) M f` for every data vector.
    pub fn smooth(
        &self,
        domain: Domain<'_>,
        energy: Energy,
        alpha: f64,
        data: &[Vec<f64>],
        opts: &SolveOptions,
    ) -> Result<Solution> {
        self.smooth_with_progress(domain, energy, alpha, data, opts, &mut |_| true)
    }

    /// [`Session::smooth`] with a progress callback (return `false` to cancel).
    ///
    /// A one-shot solve ([`SmoothingProblem::set_one_shot`]): a grid multigrid hierarchy is
    /// built without the components that make new alphas cheap (about half its memory), and the
    /// device V-cycle of a grid `hessian` or `laplacian` system drops the hierarchy and the
    /// plan's host copies before its uploads ([`VcycleOptions::keep_host_copies`]). Use
    /// [`Session::smoother`] for repeated solves.
    pub fn smooth_with_progress(
        &self,
        domain: Domain<'_>,
        energy: Energy,
        alpha: f64,
        data: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<Solution> {
        let mut smoother = self.smoother(domain, energy)?;
        smoother.state.problem.set_one_shot(true);
        smoother.solve(alpha, data, opts, progress)
    }

    /// A smoothing problem kept for repeated solves (for example while a user drags an alpha
    /// slider): `Q`, `M`, the sparsity pattern and the symbolic factorisation are built once, and
    /// the GPU system (pipelines, bind groups, buffers) on its first GPU solve; a new alpha then
    /// only refills numeric values and uploads what changed.
    pub fn smoother<'a>(&'a self, domain: Domain<'a>, energy: Energy) -> Result<Smoother<'a>> {
        Ok(Smoother {
            session: self,
            domain,
            state: SmootherState {
                session_id: self.id,
                domain_fingerprint: None,
                problem: SmoothingProblem::new(domain.discretization(), energy)?,
                gpu_system: None,
                gpu_vcycle: None,
                gpu_vcycle_last: None,
                auto_cpu: None,
            },
        })
    }

    /// Continues a [`Smoother`] from the set-up [`Smoother::into_state`] detached (for example a
    /// worker thread keeping one per view between jobs): `domain` must be the domain it was
    /// made for. Its GPU objects are kept only if this session made them; a state made for
    /// another domain (told apart by a hash of its description, nodes or vertex positions and
    /// masses) starts afresh ([`Session::smoother`]).
    pub fn resume_smoother<'a>(&'a self, domain: Domain<'a>, state: SmootherState) -> Result<Smoother<'a>> {
        let print = fingerprint(domain);
        if state.domain_fingerprint != Some(print) {
            return self.smoother(domain, state.problem.energy());
        }
        let same_device = state.session_id == self.id;
        Ok(Smoother {
            session: self,
            domain,
            state: SmootherState {
                session_id: self.id,
                domain_fingerprint: Some(print),
                gpu_system: state.gpu_system.filter(|_| same_device),
                gpu_vcycle: state.gpu_vcycle.filter(|_| same_device),
                // Another device may hold what this one could not (a slow AMG stays slow).
                auto_cpu: state.auto_cpu.filter(|f| same_device || f.solver == SolverKind::Direct),
                ..state
            },
        })
    }

    /// Interpolation: minimise `E(u)` subject to `u_k = g_k` at `fixed`, for every vector of
    /// fixed values in `values` (each of length `fixed.len()`).
    pub fn interpolate(
        &self,
        domain: Domain<'_>,
        energy: Energy,
        fixed: &[usize],
        values: &[Vec<f64>],
        opts: &SolveOptions,
    ) -> Result<Solution> {
        self.interpolate_with_progress(domain, energy, fixed, values, opts, &mut |_| true)
    }

    /// [`Session::interpolate`] with a progress callback (return `false` to cancel).
    pub fn interpolate_with_progress(
        &self,
        domain: Domain<'_>,
        energy: Energy,
        fixed: &[usize],
        values: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<Solution> {
        opts.validate()?;
        let mut problem = InterpolationProblem::new(domain.discretization(), energy, fixed)?;
        let route = self.interpolation_route(domain, energy, opts.solver, &problem)?;
        let Some(ctx) = self.gpu.as_ref().filter(|_| !matches!(route, Route::Cpu(_))) else {
            return problem.solve(values, opts, progress);
        };
        if problem.free().is_empty() {
            return problem.solve(values, opts, progress);
        }
        if !problem.structurally_settled() {
            problem.check_regular()?;
        }
        let attempt = std::time::Instant::now();
        let auto = opts.solver == SolverKind::Auto;
        let solved = self.interpolate_gpu(ctx, route, &mut problem, domain, values, opts, progress);
        match device_limit_fallback(solved, auto, values.len())? {
            Ok(solution) => Ok(solution),
            Err(fallback) => {
                let spent = attempt.elapsed().as_secs_f64();
                fallback.solve(opts, spent, |cpu| problem.solve(values, cpu, progress))
            }
        }
    }

    /// The GPU part of [`Session::interpolate_with_progress`] (`route` is a GPU one): its
    /// solution, or `auto`'s [`Fallback`] to the CPU for the caller to solve.
    #[allow(clippy::too_many_arguments)]
    fn interpolate_gpu(
        &self,
        ctx: &GpuContext,
        route: Route,
        problem: &mut InterpolationProblem,
        domain: Domain<'_>,
        values: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<Attempt> {
        let n_free = problem.free().len();
        let grid = matches!(domain, Domain::Grid(_));
        if route == Route::GpuMultigrid {
            let rhs = values
                .iter()
                .map(|v| problem.reduced_rhs(v))
                .collect::<Result<Vec<_>>>()?;
            let t = std::time::Instant::now();
            let vcycle = match domain {
                Domain::Grid(g) => {
                    let nodes: Vec<(usize, usize)> = problem.free().iter().map(|&k| g.nodes()[k]).collect();
                    let a = problem.reduced_matrix();
                    let mg = GridMultigrid::new(g.rows(), g.cols(), &nodes, a, &MultigridOptions::default())?;
                    // A one-shot solve: the plan shares `Q_ff`, drops its copies of what the
                    // device holds, and holds the hierarchy's matrices alone once the hierarchy
                    // is dropped, so they are freed before the upload.
                    let options = VcycleOptions {
                        keep_host_copies: false,
                        ..VcycleOptions::grid()
                    };
                    let plan = VcyclePlan::from_multigrid(problem.shared_reduced_matrix(), &mg, &options)?;
                    drop(mg);
                    GpuVcycle::with_precision(ctx, plan, self.precision)?
                }
                Domain::Mesh(_) => {
                    let amg = problem.mesh_amg()?.0;
                    GpuVcycle::with_precision(
                        ctx,
                        VcyclePlan::from_amg(amg, &VcycleOptions::default())?,
                        self.precision,
                    )?
                }
            };
            // Hierarchy, plan and upload.
            let setup_seconds = t.elapsed().as_secs_f64();
            // `auto` keeps a mesh on the device AMG only while it converges fast.
            let auto_mesh = opts.solver == SolverKind::Auto && !grid;
            let mut budget = MeshBudget::new(auto_mesh, opts.tol);
            let solved = {
                let mut watched = |p: Progress| budget.within(&p, p.iterations, true) && progress(p);
                vcycle_solve(&vcycle, &rhs, None, opts, &mut watched)
            };
            let (u_free, mut stats) = match budget.outcome(solved)? {
                Ok(solved) => solved,
                Err(fallback) => return Ok(Err(fallback)),
            };
            stats.setup_seconds = setup_seconds;
            let values = u_free.iter().zip(values).map(|(uf, v)| problem.expand(uf, v)).collect();
            return Ok(Ok(Solution { values, stats }));
        }
        match domain {
            Domain::Grid(g) => {
                let system = GpuSystem::grid_interpolation(ctx, g, problem.energy(), problem.fixed(), self.precision)?;
                let (values, mut stats) =
                    system.solve_interpolation(values, opts.stop_rule(), max_iterations(opts, n_free), progress)?;
                stats.setup_seconds = system.setup_seconds();
                Ok(Ok(Solution { values, stats }))
            }
            Domain::Mesh(_) => {
                let rhs = values
                    .iter()
                    .map(|g| problem.reduced_rhs(g))
                    .collect::<Result<Vec<_>>>()?;
                let system = GpuSystem::from_csr(ctx, problem.reduced_matrix(), self.precision)?;
                let (u_free, mut stats) =
                    system.solve(&rhs, opts.stop_rule(), max_iterations(opts, n_free), progress)?;
                stats.setup_seconds = system.setup_seconds();
                let values = u_free.iter().zip(values).map(|(uf, g)| problem.expand(uf, g)).collect();
                Ok(Ok(Solution { values, stats }))
            }
        }
    }
}

/// A GPU solve's end: its solution, or `auto`'s decision to solve on the CPU instead.
type Attempt = std::result::Result<Solution, Fallback>;

/// `solved` under `auto`: a problem beyond the device's limits ([`GlattError::DeviceLimit`])
/// becomes a fallback to the CPU's own choice of solver ([`Fallback::cpu`]), for `rhs`
/// right-hand sides solved together.
fn device_limit_fallback(solved: Result<Attempt>, auto: bool, rhs: usize) -> Result<Attempt> {
    match solved {
        Err(e @ GlattError::DeviceLimit { .. }) if auto => Ok(Err(Fallback::cpu(e.to_string(), rhs))),
        solved => solved,
    }
}

/// How many PCG iterations [`SolverKind::Auto`] lets the device AMG of a mesh spend on one
/// right-hand side when the GPU was asked for, before it solves directly on the CPU instead
/// ([`SolveStats::fallback`] says why), for a tolerance of 1e-8 (a tighter one scales it by
/// `ln tol / ln 1e-8`). The solve is given up at iteration 20 already when its residual
/// reduction since iteration 10 predicts more than this (the prediction of
/// [`glatt_core::amg::amg_trial`]), and whenever it fails short of the f64 round-off floor.
/// 60 is 1.5 times the 40 iterations glatt aims at for AMG on meshes, above what every shared
/// mesh but beetle needs (`examples/mesh_multigrid_bench.rs --paths cpu-direct,gpu-auto`,
/// device AMG to 1e-8 at alpha 1e-2 and 1e-4 on lavapipe: bump-domain, face, bunny, snail,
/// circle and decimated-knight 10-51 iterations, the most for circle `hessian` at 1e-2; none
/// fell back). On beetle, whose sliver triangles defeat aggregation, the device AMG of `hessian`
/// reached a recursive residual of 1e-8 after about 90 iterations (48 s on lavapipe, against
/// 0.1-0.2 s for the direct solve); the prediction at iteration 20 says 81-83 and stops it.
/// Interpolation (`glatt interpolate --backend gpu`, the boundary and every 20th vertex fixed,
/// all three energies) needs 9-33 device iterations on all seven meshes, beetle included.
pub const AUTO_MESH_MAX_CYCLES: usize = 60;

/// [`AUTO_MESH_MAX_CYCLES`] for `laplacian-natural`, whose outer PCG iterations each cost a
/// whole inner solve of the Schur complement: the most inner iterations (summed over the outer
/// ones) a right-hand side may take, checked after every outer iteration (no prediction: one or
/// two outer iterations say nothing about a rate). Measured (the same run, device inner solves
/// on lavapipe): 20-119 on the same six meshes, one or two outer iterations each (face at 1e-2:
/// one outer iteration of 80 inner ones, so a second would exceed the budget; bunny at 1e-4:
/// two of 60); beetle at 1e-2 took 978 in 10 outer iterations (356 s, where the direct solve
/// takes 0.2 s) and is now stopped after two (209, 75 s on lavapipe). A report whose recursive
/// residual meets the tolerance is let through (PCG checks the true one next): bunny at alpha
/// 1e-3 (its z plus noise of 0.01) meets it after three outer iterations (180 inner), misses
/// the true residual, restarts and finishes on the device after four (241 inner, 10 s on
/// lavapipe).
pub const AUTO_MESH_MAX_INNER_CYCLES: usize = 150;

/// The watch [`SolverKind::Auto`] keeps on a device AMG solve of a mesh ([`AUTO_MESH_MAX_CYCLES`],
/// [`AUTO_MESH_MAX_INNER_CYCLES`]): fed every PCG iteration's progress, it stops the solve (by
/// cancelling it) once the budget is spent or predicted to be exceeded, and turns the end of the
/// solve into its answer, a [`Fallback`] or its error ([`MeshBudget::outcome`]).
struct MeshBudget {
    /// Watching at all (`auto` on a mesh); otherwise every solve passes.
    enabled: bool,
    tol: f64,
    /// The iterations a right-hand side may take (scaled to `tol`), and what they are.
    max: usize,
    counted: &'static str,
    /// The right-hand side being solved, and the running count when its solve began
    /// ([`MeshBudget::within_total`]).
    rhs: usize,
    base: usize,
    last_total: usize,
    /// The relative residual after iteration 10 of this right-hand side.
    at_ten: Option<f64>,
    /// Why the solve was stopped.
    stop: Option<String>,
}

/// `auto`'s decision to give up the device for the CPU: the device AMG of a mesh that is too
/// slow for the direct solver ([`MeshBudget`]), or a problem beyond the device's limits for
/// the CPU's own choice ([`Fallback::cpu`]).
#[derive(Debug, Clone)]
struct Fallback {
    /// What the device did (or could not hold).
    why: String,
    /// The AMG was too slow or the device too small (not merely unlucky), so a [`Smoother`]
    /// stays on the CPU for its solves of at least `from_rhs` right-hand sides.
    sticky: bool,
    /// How many right-hand sides a later solve needs for a sticky fallback to apply to it: 1
    /// (every solve), or the number whose vectors did not fit the device.
    from_rhs: usize,
    /// The CPU solver: [`SolverKind::Direct`], or [`SolverKind::Auto`] (the CPU's choice).
    solver: SolverKind,
}

impl MeshBudget {
    /// A watch when `enabled` (`auto` on a mesh) for tolerance `tol`, allowing
    /// [`AUTO_MESH_MAX_CYCLES`] PCG iterations per right-hand side at 1e-8.
    fn new(enabled: bool, tol: f64) -> Self {
        Self::counting(enabled, tol, AUTO_MESH_MAX_CYCLES, "iterations")
    }

    /// The watch of a `laplacian-natural` solve: [`AUTO_MESH_MAX_INNER_CYCLES`] inner iterations
    /// of the Schur complement per right-hand side at 1e-8, for [`MeshBudget::within_total`].
    fn inner(enabled: bool, tol: f64) -> Self {
        Self::counting(enabled, tol, AUTO_MESH_MAX_INNER_CYCLES, "inner iterations")
    }

    fn counting(enabled: bool, tol: f64, max: usize, counted: &'static str) -> Self {
        let scale = (tol.ln() / 1e-8f64.ln()).max(1.0);
        Self {
            enabled,
            tol,
            max: (max as f64 * scale).ceil() as usize,
            counted,
            rhs: 0,
            base: 0,
            last_total: 0,
            at_ten: None,
            stop: None,
        }
    }

    /// Whether the solve may go on after `p`, `spent` iterations having been spent on
    /// right-hand side `p.rhs`: not once the budget is spent above the tolerance, nor (with
    /// `predict`) when at iteration 20 the reduction since iteration 10, `q`, predicts more
    /// (`20 + ln(tol / r_20) / ln q`, as the AMG trial predicts).
    fn within(&mut self, p: &Progress, spent: usize, predict: bool) -> bool {
        if !self.enabled {
            return true;
        }
        if p.rhs != self.rhs {
            self.rhs = p.rhs;
            self.at_ten = None;
        }
        let (r, max) = (p.relative_residual, self.max);
        if p.iterations == 10 {
            self.at_ten = Some(r);
        }
        // A report whose recursive residual meets the tolerance is never stopped: PCG checks
        // the true residual next (a restart after a miss is bounded by PCG's own stall rule).
        if spent >= max && r > self.tol {
            self.stop = Some(format!(
                "the device AMG spent {spent} {} on right-hand side {} (at most {max}) and reached only {r:.1e}",
                self.counted, p.rhs
            ));
        } else if let Some(r10) = self.at_ten.filter(|_| predict && p.iterations == 20 && r > self.tol) {
            let q = (r / r10).powf(0.1);
            let predicted = if q > 0.0 && q < 1.0 {
                20.0 + (self.tol / r).ln() / q.ln()
            } else {
                f64::INFINITY
            };
            if predicted > max as f64 {
                self.stop = Some(format!(
                    "the device AMG reduced the residual by {q:.3} per iteration from iteration 10 to 20 ({r:.1e}), which predicts {predicted:.0} iterations, more than {max}"
                ));
            }
        }
        self.stop.is_none()
    }

    /// [`MeshBudget::within`] for a running count `total` over every right-hand side so far
    /// (the Schur complement's inner iterations, reported after every outer iteration; the
    /// count at a right-hand side's first report, less the last one's before it, is its own),
    /// without prediction.
    fn within_total(&mut self, p: &Progress, total: usize) -> bool {
        if p.rhs != self.rhs {
            self.base = self.last_total;
        }
        self.last_total = total;
        self.within(p, total.saturating_sub(self.base), false)
    }

    /// What the watched solve's `result` comes to: its answer (`Ok(Ok)`), a fallback to the
    /// direct solver (`Ok(Err)`: the budget stopped it, sticky; or it did not converge, short of
    /// the round-off floor), or its error (a cancel by the caller, a device failure, a
    /// tolerance at the round-off floor, which the direct solve cannot meet either; or any
    /// error when not watching).
    fn outcome<T>(&self, result: Result<T>) -> Result<std::result::Result<T, Fallback>> {
        let e = match result {
            Ok(t) => return Ok(Ok(t)),
            Err(e) if !self.enabled => return Err(e),
            Err(e) => e,
        };
        let (why, sticky) = match &e {
            GlattError::Cancelled { .. } => match &self.stop {
                Some(why) => (why.clone(), true),
                None => return Err(e),
            },
            GlattError::NotConverged {
                roundoff_floor: None, ..
            } => (format!("the device AMG did not converge ({e})"), false),
            _ => return Err(e),
        };
        Ok(Err(Fallback::new(why, sticky)))
    }
}

impl Fallback {
    fn new(why: String, sticky: bool) -> Self {
        Self {
            why,
            sticky,
            from_rhs: 1,
            solver: SolverKind::Direct,
        }
    }

    /// The problem does not fit the device (`why`: the [`GlattError::DeviceLimit`]) with `rhs`
    /// right-hand sides: the CPU solves it with its own choice of solver (multigrid for large
    /// grids, else direct). Sticky for solves of `rhs` or more: fewer may fit (the per-vector
    /// buffers and dispatches scale with their number), one never fits if one did not.
    fn cpu(why: String, rhs: usize) -> Self {
        Self {
            why,
            sticky: true,
            from_rhs: rhs.max(1),
            solver: SolverKind::Auto,
        }
    }

    /// Why, as [`SolveStats::fallback`] reports it.
    fn reason(&self) -> String {
        match self.solver {
            SolverKind::Direct => format!("auto: {}; solved by the direct solver instead", self.why),
            _ => format!("auto: {}; solved on the CPU instead", self.why),
        }
    }

    /// The CPU solve `direct(options)` in place of the device one (`opts` with this fallback's
    /// solver), `spent` seconds after that one began: its statistics carry the reason and count
    /// those seconds as solve time; its error says it was the fallback.
    fn solve(
        &self,
        opts: &SolveOptions,
        spent: f64,
        direct: impl FnOnce(&SolveOptions) -> Result<Solution>,
    ) -> Result<Solution> {
        let opts = SolveOptions {
            solver: self.solver,
            ..*opts
        };
        match direct(&opts) {
            Ok(mut solution) => {
                solution.stats.fallback = Some(self.reason());
                solution.stats.solve_seconds += spent;
                Ok(solution)
            }
            Err(GlattError::NotConverged {
                solver,
                iterations,
                relative_residual,
                tol,
                roundoff_floor,
            }) => Err(GlattError::NotConverged {
                solver: format!("{solver} (auto's fallback, because {})", self.why),
                iterations,
                relative_residual,
                tol,
                roundoff_floor,
            }),
            Err(e) => Err(e),
        }
    }
}

/// Empty statistics of a device multigrid solve (`preconditioner` names it) of `n` unknowns.
fn device_stats(vcycle: &GpuVcycle, preconditioner: &str, n: usize) -> SolveStats {
    let mut stats = SolveStats::cpu("multigrid", preconditioner, n);
    stats.backend = "gpu".into();
    stats.adapter = Some(vcycle.adapter_name().to_string());
    stats.levels = Some(vcycle.plan().num_levels());
    stats.precision = vcycle.precision().name().into();
    stats
}

/// One device V-cycle PCG solve per right-hand side (warm-started from `guesses` when given), the
/// f64 residual checked on the host; `setup_seconds` is left 0 for the caller.
fn vcycle_solve(
    vcycle: &GpuVcycle,
    rhs: &[Vec<f64>],
    guesses: Option<&[Vec<f64>]>,
    opts: &SolveOptions,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<(Vec<Vec<f64>>, SolveStats)> {
    let n = vcycle.plan().fine_operator().nrows();
    // Geometric multigrid (grids) or aggregation AMG (meshes: `Domain::Mesh`, more iterations
    // on sliver-rich meshes, hence the larger default cap).
    let (name, default_cap) = match (vcycle.plan().is_screened(), vcycle.kind()) {
        (false, VcycleKind::Geometric) => ("multigrid (chebyshev, gpu)", 200),
        (false, VcycleKind::Aggregation) => ("amg (chebyshev, gpu)", 1000),
        (true, VcycleKind::Geometric) => ("screened-poisson multigrid (chebyshev, gpu)", 200),
        (true, VcycleKind::Aggregation) => ("screened-poisson amg (chebyshev, gpu)", 1000),
    };
    let mut stats = device_stats(vcycle, name, n);
    let max_it = opts.max_iterations.unwrap_or(default_cap);
    let mut values = Vec::with_capacity(rhs.len());
    for (k, b) in rhs.iter().enumerate() {
        let x0 = guesses.and_then(|g| g.get(k)).map(Vec::as_slice);
        let mut report = |p: Progress| progress(Progress { rhs: k, ..p });
        // solve_from returns only solutions its stop rule accepts.
        let s = vcycle.solve_from(b, x0, opts.stop_rule(), max_it, &mut report)?;
        stats.note_roundoff(s.roundoff_floor);
        stats.iterations += s.iterations;
        stats.relative_residual = stats.relative_residual.max(s.relative_residual);
        stats.solve_seconds += s.seconds;
        values.push(s.x);
    }
    Ok((values, stats))
}

/// `laplacian-natural` on the device: per right-hand side the host's outer PCG on the f64 system
/// `a` (warm-started from `guesses` when given), preconditioned by the Schur complement with its
/// inner solves on the device ([`GpuNaturalSchur`]); `setup_seconds` is left 0 for the caller.
fn natural_schur_solve(
    schur: &glatt_core::schur::NaturalSchur,
    vcycle: &GpuVcycle,
    a: &glatt_core::CsrMatrix,
    rhs: &[Vec<f64>],
    guesses: Option<&[Vec<f64>]>,
    opts: &SolveOptions,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<(Vec<Vec<f64>>, SolveStats)> {
    let pre = GpuNaturalSchur::new(schur, vcycle)?;
    let mut stats = device_stats(vcycle, GpuNaturalSchur::NAME, a.nrows());
    let max_it = opts
        .max_iterations
        .unwrap_or(glatt_core::problem::MULTIGRID_MAX_ITERATIONS);
    let values = pre.solve_each(a, rhs, guesses, opts.stop_rule(), max_it, progress, &mut stats)?;
    Ok((values, stats))
}

/// Smoothing `(alpha Q + (1 - alpha) M) u = (1 - alpha) M f` on one domain and energy, solved
/// repeatedly on the backend of its [`Session`] (see [`Session::smoother`]).
pub struct Smoother<'a> {
    session: &'a Session,
    domain: Domain<'a>,
    state: SmootherState,
}

/// A hash telling domains apart: description, grid nodes or mesh vertex positions, masses.
fn fingerprint(domain: Domain<'_>) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    let d = domain.discretization();
    d.describe().hash(&mut h);
    d.num_unknowns().hash(&mut h);
    match domain {
        Domain::Grid(g) => {
            (g.rows(), g.cols(), g.spacing().to_bits()).hash(&mut h);
            g.nodes().hash(&mut h);
        }
        Domain::Mesh(_) => {
            for p in d.vertex_positions().unwrap_or_default() {
                p.map(f64::to_bits).hash(&mut h);
            }
        }
    }
    for m in d.mass_diagonal() {
        m.to_bits().hash(&mut h);
    }
    h.finish()
}

/// The set-up of a [`Smoother`] without its borrows of the session and domain
/// ([`Smoother::into_state`], [`Session::resume_smoother`]): the CPU problem (pattern, factor or
/// multigrid hierarchy), the GPU system or device V-cycle, and the last solution.
pub struct SmootherState {
    /// The session whose device holds the GPU objects.
    session_id: u64,
    /// The domain's [`fingerprint`], once known (a resumed smoother's; else taken on detaching).
    domain_fingerprint: Option<u64>,
    problem: SmoothingProblem,
    /// The Jacobi-PCG system on the GPU and the alpha its values were uploaded for.
    gpu_system: Option<(GpuSystem, f64)>,
    /// The device V-cycle and the alpha its values were uploaded for.
    gpu_vcycle: Option<(GpuVcycle, f64)>,
    /// The last device V-cycle solution, the next solve's initial guess.
    gpu_vcycle_last: Option<Vec<Vec<f64>>>,
    /// Why `auto` gave up the device for the CPU (the AMG of this mesh too slow, or the problem
    /// beyond the device's limits: [`Fallback`]); later `auto` solves go there at once and
    /// report it.
    auto_cpu: Option<Fallback>,
}

impl fmt::Debug for SmootherState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SmootherState")
            .field("energy", &self.problem.energy())
            .field("alpha", &self.problem.alpha())
            .field("unknowns", &self.problem.num_unknowns())
            .field("gpu_system", &self.gpu_system.is_some())
            .field("gpu_vcycle", &self.gpu_vcycle.is_some())
            .field("auto_cpu", &self.auto_cpu.as_ref().map(Fallback::reason))
            .finish()
    }
}

impl fmt::Debug for Smoother<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Smoother")
            .field("session", self.session)
            .field("state", &self.state)
            .finish()
    }
}

impl SmootherState {
    /// The energy smoothed with.
    pub fn energy(&self) -> Energy {
        self.problem.energy()
    }

    /// The alpha of the last solve, if any.
    pub fn alpha(&self) -> Option<f64> {
        self.problem.alpha()
    }

    /// Idle-time work that makes the next alpha change of the CPU direct solver cheap
    /// ([`SmoothingProblem::prepare_next_alpha`]: grows the shifted Lanczos basis of the factor,
    /// or refactorises far from its alpha; nothing for GPU or multigrid set-ups): call it while it
    /// returns true and no solve is waiting, with the longest one call may block.
    pub fn prepare_next_alpha(&mut self, max_seconds: f64) -> Result<bool> {
        self.problem.prepare_next_alpha(max_seconds)
    }
}

impl Smoother<'_> {
    /// Detaches the set-up from the session and domain borrows, to resume later with
    /// [`Session::resume_smoother`].
    pub fn into_state(self) -> SmootherState {
        let domain = self.domain;
        let mut state = self.state;
        state.domain_fingerprint.get_or_insert_with(|| fingerprint(domain));
        state
    }

    /// Idle-time work for the next alpha change ([`SmootherState::prepare_next_alpha`]).
    pub fn prepare_next_alpha(&mut self, max_seconds: f64) -> Result<bool> {
        self.state.prepare_next_alpha(max_seconds)
    }

    /// The CPU problem (pattern, `Q`, `M`, the current system matrix).
    pub fn problem(&self) -> &SmoothingProblem {
        &self.state.problem
    }

    /// The CPU solve of `fallback` in place of the device one, `spent` seconds after that began:
    /// the device V-cycle, its last solution and the GPU system are dropped; a sticky fallback
    /// is kept once the CPU solve succeeded, so later `auto` solves of this smoother go there at
    /// once.
    fn fall_back(
        &mut self,
        fallback: Fallback,
        alpha: f64,
        data: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
        spent: f64,
    ) -> Result<Solution> {
        self.state.gpu_vcycle = None;
        self.state.gpu_vcycle_last = None;
        let problem = &mut self.state.problem;
        let solution = fallback.solve(opts, spent, |direct| problem.solve(alpha, data, direct, progress))?;
        self.state.gpu_system = None;
        if fallback.sticky
            && self
                .state
                .auto_cpu
                .as_ref()
                .is_none_or(|f| fallback.from_rhs < f.from_rhs)
        {
            self.state.auto_cpu = Some(fallback);
        }
        Ok(solution)
    }

    /// Smooths every data vector at `alpha` (progress callback: return `false` to cancel).
    pub fn solve(
        &mut self,
        alpha: f64,
        data: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<Solution> {
        opts.validate()?;
        let session = self.session;
        let route = session.route(self.domain, self.state.problem.energy(), opts.solver)?;
        let Some(ctx) = session.gpu.as_ref().filter(|_| !matches!(route, Route::Cpu(_))) else {
            return self.state.problem.solve(alpha, data, opts, progress);
        };
        let auto = opts.solver == SolverKind::Auto;
        if let Some(fallback) = self.state.auto_cpu.clone().filter(|f| auto && data.len() >= f.from_rhs) {
            let problem = &mut self.state.problem;
            return fallback.solve(opts, 0.0, |cpu| problem.solve(alpha, data, cpu, progress));
        }
        let attempt = std::time::Instant::now();
        let solved = self.solve_gpu(ctx, route, alpha, data, opts, progress);
        match device_limit_fallback(solved, auto, data.len())? {
            Ok(solution) => Ok(solution),
            Err(fallback) => {
                let spent = attempt.elapsed().as_secs_f64();
                self.fall_back(fallback, alpha, data, opts, progress, spent)
            }
        }
    }

    /// The GPU part of [`Smoother::solve`] (`route` is a GPU one): its solution, or `auto`'s
    /// [`Fallback`] to the CPU for the caller to solve.
    fn solve_gpu(
        &mut self,
        ctx: &GpuContext,
        route: Route,
        alpha: f64,
        data: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<Attempt> {
        let session = self.session;
        let problem = &mut self.state.problem;
        problem.set_alpha(alpha)?;
        let rhs = data.iter().map(|f| problem.rhs(f)).collect::<Result<Vec<_>>>()?;
        let n = problem.num_unknowns();
        // A `laplacian-natural` domain without interior unknowns has `Q_Ln = 0` and nothing for
        // the Schur complement to work on: auto takes Jacobi-PCG on the diagonal system.
        let no_interior = problem.natural_rows().is_some_and(<[usize]>::is_empty);
        if route == Route::GpuMultigrid && !(no_interior && opts.solver == SolverKind::Auto) {
            let grid = matches!(self.domain, Domain::Grid(_));
            // `auto` keeps a mesh on the device AMG only while it converges fast.
            let auto_mesh = opts.solver == SolverKind::Auto && !grid;
            // The CPU hierarchy: built once, numeric values rebuilt for a new alpha; the device
            // V-cycle: uploaded once, its values rewritten for a new alpha.
            // `laplacian`: the screened Poisson preconditioner, z = V(M V(r)) with V-cycles of
            // sqrt(1 - alpha) M - sqrt(alpha) L (glatt_core::screened).
            let screened = problem.energy() == Energy::Laplacian;
            // `laplacian-natural`: the Schur complement preconditioner (glatt_core::schur), its
            // inner solves of Sigma by the device V-cycle of Sigma's hierarchy.
            let natural = problem.energy() == Energy::LaplacianNatural;
            let mut setup = if screened {
                problem.screened_poisson_at(alpha)?.1
            } else if natural {
                problem.natural_schur_at(alpha)?.1
            } else if grid {
                problem.grid_multigrid_at(alpha)?.1
            } else {
                problem.mesh_amg_at(alpha)?.1
            };
            // The V-cycle's arithmetic (f64, or f32 inside the host's f64 PCG).
            let precision = glatt_gpu::multigrid::vcycle_precision(ctx, session.precision)?.0;
            // A one-shot grid solve: the plan drops its host copies at the upload, and the
            // problem its hierarchy once the plan is made (the plan then holds the matrices
            // alone, so the drop frees them); `laplacian-natural` keeps the Woodbury parts of
            // its Schur complement preconditioner and gives up the hierarchy of `Sigma`.
            let lean = problem.is_one_shot() && grid;
            let plan = |old: Option<&VcyclePlan>| -> Result<VcyclePlan> {
                // The plans share the system matrix (no copy).
                let shared = problem.shared_system_matrix();
                let missing = || GlattError::Gpu("multigrid hierarchy missing after set-up".into());
                if natural {
                    let sc = problem.natural_schur().ok_or_else(missing)?;
                    // The plans share Sigma (no copy).
                    return match (sc.grid_multigrid(), old) {
                        (Some(mg), Some(old)) => old.with_operators(sc.shared_sigma(), mg),
                        (Some(mg), None) => VcyclePlan::from_multigrid(
                            sc.shared_sigma(),
                            mg,
                            &VcycleOptions {
                                keep_host_copies: !lean,
                                ..VcycleOptions::schur(precision)
                            },
                        ),
                        (None, _) => VcyclePlan::from_amg(sc.amg().ok_or_else(missing)?, &VcycleOptions::default()),
                    };
                }
                if screened {
                    let sp = problem.screened_poisson().ok_or_else(missing)?;
                    return match old {
                        Some(old) if old.is_screened() => old.with_screened(shared, sp),
                        _ => VcyclePlan::from_screened(
                            shared,
                            sp,
                            &VcycleOptions {
                                keep_host_copies: !lean,
                                ..VcycleOptions::screened()
                            },
                        ),
                    };
                }
                match (grid, old) {
                    (true, Some(old)) => old.with_operators(shared, problem.multigrid().ok_or_else(missing)?),
                    (true, None) => VcyclePlan::from_multigrid(
                        shared,
                        problem.multigrid().ok_or_else(missing)?,
                        &VcycleOptions {
                            keep_host_copies: !lean,
                            ..VcycleOptions::grid()
                        },
                    ),
                    (false, _) => VcyclePlan::from_amg(problem.amg().ok_or_else(missing)?, &VcycleOptions::default()),
                }
            };
            let t = std::time::Instant::now();
            if self
                .state
                .gpu_vcycle
                .as_ref()
                .is_some_and(|(v, _)| v.precision() != precision)
            {
                // A resumed state from a session of another precision: upload anew.
                self.state.gpu_vcycle = None;
            }
            match &mut self.state.gpu_vcycle {
                Some((_, a_old)) if *a_old == alpha => {}
                Some((vcycle, a_old)) => {
                    let next = plan(Some(vcycle.plan()))?;
                    if vcycle.fits(&next) {
                        vcycle.update(next)?;
                    } else {
                        // An AMG rebuild can change a pattern (exact cancellation): upload anew.
                        *vcycle = GpuVcycle::with_precision(ctx, next, precision)?;
                    }
                    *a_old = alpha;
                    setup += t.elapsed().as_secs_f64();
                }
                None => {
                    let first = plan(None)?;
                    if lean {
                        problem.drop_multigrid();
                    }
                    let vcycle = GpuVcycle::with_precision(ctx, first, precision)?;
                    setup += t.elapsed().as_secs_f64();
                    self.state.gpu_vcycle = Some((vcycle, alpha));
                }
            }
            let (vcycle, _) = self
                .state
                .gpu_vcycle
                .as_ref()
                .ok_or_else(|| GlattError::Gpu("GPU V-cycle missing after set-up".into()))?;
            let guesses = self.state.gpu_vcycle_last.as_deref().filter(|g| g.len() == rhs.len());
            let mut budget = if natural {
                MeshBudget::inner(auto_mesh, opts.tol)
            } else {
                MeshBudget::new(auto_mesh, opts.tol)
            };
            let solved = if natural {
                let sc = problem
                    .natural_schur()
                    .ok_or_else(|| GlattError::Gpu("Schur complement missing after set-up".into()))?;
                let mut watched = |p: Progress| budget.within_total(&p, sc.inner_iterations()) && progress(p);
                natural_schur_solve(sc, vcycle, problem.system_matrix(), &rhs, guesses, opts, &mut watched)
            } else {
                let mut watched = |p: Progress| budget.within(&p, p.iterations, true) && progress(p);
                vcycle_solve(vcycle, &rhs, guesses, opts, &mut watched)
            };
            let (values, mut stats) = match budget.outcome(solved)? {
                Ok(solved) => solved,
                Err(fallback) => return Ok(Err(fallback)),
            };
            stats.setup_seconds = setup;
            self.state.gpu_vcycle_last = Some(values.clone());
            return Ok(Ok(Solution { values, stats }));
        }
        let fresh = self.state.gpu_system.is_none();
        match (&mut self.state.gpu_system, self.domain) {
            (Some((_, a)), _) if *a == alpha => {}
            (Some((system, a)), Domain::Grid(_)) => {
                system.update_alpha(alpha)?;
                *a = alpha;
            }
            (Some((system, a)), Domain::Mesh(_)) => {
                system.update_values(problem.system_matrix())?;
                *a = alpha;
            }
            (None, Domain::Grid(g)) => {
                let system = GpuSystem::grid_smoothing(ctx, g, problem.energy(), alpha, session.precision)?;
                self.state.gpu_system = Some((system, alpha));
            }
            (None, Domain::Mesh(_)) => {
                let system = GpuSystem::from_csr(ctx, problem.system_matrix(), session.precision)?;
                self.state.gpu_system = Some((system, alpha));
            }
        }
        let (system, _) = self
            .state
            .gpu_system
            .as_ref()
            .ok_or_else(|| GlattError::Gpu("GPU system missing after set-up".into()))?;
        let (values, mut stats) = system.solve(&rhs, opts.stop_rule(), max_iterations(opts, n), progress)?;
        stats.setup_seconds = if fresh { system.setup_seconds() } else { 0.0 };
        Ok(Ok(Solution { values, stats }))
    }
}

/// The iteration cap of GPU PCG: the caller's, else `max(2000, 20 n)`.
fn max_iterations(opts: &SolveOptions, n: usize) -> usize {
    opts.max_iterations.unwrap_or_else(|| (20 * n).max(2000))
}

/// The README's examples, compiled and run as doctests.
#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;

#[cfg(test)]
mod tests {
    use super::*;

    fn at(rhs: usize, iterations: usize, relative_residual: f64) -> Progress {
        Progress {
            rhs,
            iterations,
            relative_residual,
        }
    }

    fn not_converged(roundoff_floor: Option<f64>) -> GlattError {
        GlattError::NotConverged {
            solver: "gpu multigrid pcg".into(),
            iterations: 100,
            relative_residual: 8e-8,
            tol: 1e-8,
            roundoff_floor,
        }
    }

    /// Feeds `rate^k` until the budget stops or the tolerance is met; the iteration it stopped at.
    fn run(budget: &mut MeshBudget, rate: f64) -> Option<usize> {
        (1..=1000).find(|&k| {
            let r = rate.powi(k as i32);
            !budget.within(&at(0, k, r), k, true) || r <= 1e-8
        })
    }

    #[test]
    fn mesh_budget_predicts_slow_convergence_at_iteration_20() {
        // A synthetic rate of 0.75 per iteration (beetle's device AMG reduces by about that):
        // 64 iterations to 1e-8, predicted at iteration 20.
        let mut slow = MeshBudget::new(true, 1e-8);
        assert_eq!(run(&mut slow, 0.75), Some(20));
        let stopped = slow.outcome::<()>(Err(GlattError::Cancelled { iterations: 20 }));
        let fallback = stopped.expect("a fallback, not an error").expect_err("no answer");
        let why = &fallback.reason();
        assert!(
            why.starts_with("auto: ") && why.contains("predicts 64 iterations, more than 60"),
            "{why}"
        );
        assert!(fallback.sticky, "too slow: the smoother stays direct");
        // 0.55 per iteration (bump-domain's): 31 iterations, not stopped.
        let mut fast = MeshBudget::new(true, 1e-8);
        let met = run(&mut fast, 0.55).expect("met");
        assert!(fast.stop.is_none() && met == 31, "{met} {:?}", fast.stop);
        // 0.7 (circle's 51 iterations): predicted 52 at iteration 20, not stopped; at 1e-12 it
        // needs 78 and the budget grows to 90 with the tolerance.
        assert_eq!(run(&mut MeshBudget::new(true, 1e-8), 0.7), Some(52));
        let mut tight = MeshBudget::new(true, 1e-12);
        assert_eq!(tight.max, 90);
        assert!((1..=200).all(|k| tight.within(&at(0, k, 0.7f64.powi(k as i32)), k, true)));
        assert_eq!(MeshBudget::new(true, 1e-6).max, 60);
        // Not watching (an explicit solver): nothing stops, errors are returned as they are.
        let mut off = MeshBudget::new(false, 1e-8);
        assert!(run(&mut off, 0.9).is_some_and(|k| k > 100) && off.stop.is_none());
        assert!(off.outcome::<()>(Err(not_converged(None))).is_err());
    }

    #[test]
    fn mesh_budget_caps_iterations_per_right_hand_side() {
        // Without prediction (the Schur complement's outer iterations): only the cap counts, per
        // right-hand side, from a running total of inner iterations.
        let mut b = MeshBudget::inner(true, 1e-8);
        assert!(b.within_total(&at(0, 1, 1e-3), 80));
        assert!(b.within_total(&at(0, 2, 1e-9), 160), "met: the count no longer matters");
        // The second right-hand side starts at 160: 300 is 140 of its own.
        assert!(b.within_total(&at(1, 1, 1e-4), 240));
        assert!(b.within_total(&at(1, 2, 1e-6), 300));
        assert!(!b.within_total(&at(1, 3, 1e-7), 320));
        // A report that meets the tolerance is let through whatever was spent (PCG checks the
        // true residual next); one after it that misses is stopped.
        let mut c = MeshBudget::inner(true, 1e-8);
        assert!(c.within_total(&at(0, 3, 1e-9), 200), "met: the true residual decides");
        assert!(!c.within_total(&at(0, 4, 1e-7), 260));
        let fallback = b
            .outcome::<()>(Err(GlattError::Cancelled { iterations: 3 }))
            .expect("a fallback")
            .expect_err("no answer");
        let why = &fallback.reason();
        assert!(why.contains("spent 160 inner iterations on right-hand side 1"), "{why}");
    }

    #[test]
    fn mesh_budget_falls_back_on_non_convergence_but_not_on_a_cancel_or_the_floor() {
        let b = MeshBudget::new(true, 1e-8);
        assert_eq!(b.outcome(Ok(7)).ok().and_then(Result::ok), Some(7));
        // A cancel by the caller (the budget stopped nothing) and device errors are returned.
        assert!(b.outcome::<()>(Err(GlattError::Cancelled { iterations: 5 })).is_err());
        assert!(b.outcome::<()>(Err(GlattError::Gpu("lost".into()))).is_err());
        // At the round-off floor the tolerance, not the AMG, is at fault: the direct solve
        // could not meet it either.
        assert!(b.outcome::<()>(Err(not_converged(Some(3e-8)))).is_err());
        let fallback = b
            .outcome::<()>(Err(not_converged(None)))
            .expect("a fallback")
            .expect_err("no answer");
        assert!(fallback.reason().contains("did not converge") && fallback.reason().contains("8.000e-8"));
        assert!(
            !fallback.sticky,
            "one failure does not make the smoother direct for good"
        );
    }

    #[test]
    fn a_fallback_reports_its_reason_and_time_and_names_itself_when_it_fails() {
        let fallback = Fallback::new("slow".into(), true);
        let opts = SolveOptions::default();
        let ok = fallback
            .solve(&opts, 2.5, |direct| {
                assert_eq!(direct.solver, SolverKind::Direct);
                Ok(Solution {
                    values: vec![],
                    stats: SolveStats::cpu("direct", "cholesky", 0),
                })
            })
            .expect("solved");
        assert_eq!(
            ok.stats.fallback.as_deref(),
            Some("auto: slow; solved by the direct solver instead")
        );
        assert_eq!(ok.stats.solve_seconds, 2.5);
        let err = fallback
            .solve(&opts, 0.0, |_| Err(not_converged(Some(1e-8))))
            .expect_err("fails");
        assert!(err.to_string().contains("(auto's fallback, because slow)"), "{err}");
    }
}
