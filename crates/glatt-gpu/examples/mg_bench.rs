//! Benchmark of the device multigrid PCG (prints JSON lines): Hessian smoothing (alpha = 1e-3) on
//! the disk with two holes of `solver-evidence.md`, n x n grids. Per grid: the
//! faer direct solve (seconds, residual and the bytes of its factor's values), the
//! device V-cycle PCG (`glatt_gpu::multigrid`, f64), the CPU multigrid PCG (`GridMultigrid`,
//! Gauss-Seidel), and the CPU Jacobi PCG (iterations capped, default 20000), each to an f64
//! relative residual of `--tol` (default 1e-8) recomputed on the host; a solve that misses it prints
//! `"converged":false` with the residual reached.
//!
//! `--energy laplacian` smooths with `laplacian` instead: the device and the CPU PCG then use the
//! screened Poisson preconditioner (`glatt_core::screened`: two V-cycles of
//! `sqrt(1 - alpha) M - sqrt(alpha) K` per iteration).
//!
//! `--energy laplacian-natural`: the Schur complement preconditioner (`glatt_core::schur`), whose
//! outer PCG runs on the host; the device line solves `Sigma` by the device V-cycle PCG
//! (`GpuNaturalSchur`), the CPU line by the CPU one; both report the inner iterations. Its
//! tolerance is the larger of `--tol` and the faer direct solve's residual (printed too), as
//! 1e-8 lies below the f64 round-off floor from 512^2 on; without the direct line (`--only
//! device|cpu`) `--tol` with `--accept-roundoff`. Each line builds its own one-shot
//! preconditioner and reports `peak_bytes` and `time_to_solution_seconds` as the other energies'
//! lines do (`hierarchy_bytes`: `NaturalSchur::memory_bytes`); a device line's plan drops its
//! host copies and the preconditioner its hierarchy of `Sigma` before the upload, unless
//! `--keep-host-copies`.
//!
//! `--storage csr|stencil|block|all`: the device stores the V-cycle's matrices (level operators,
//! transfers, the screened system) in stencil form where they have one (`glatt_gpu::stencil`),
//! with the grid levels that have a block form padded and smoothed block by block
//! (`glatt_gpu::block`; `block`, the default), or all in CSR; `all` prints a device line for each.
//!
//! `--precision f64|f32|both`: the device V-cycle in f64 (the default) or in f32 preconditioning
//! an f64 PCG on the host (what adapters without `SHADER_F64` run); `both` prints a device line
//! for each. Each device solve follows one untimed V-cycle (the first dispatches).
//!
//! Memory: the direct line's `factor_bytes` (its factor's values); each grid device line's
//! `device_bytes`, `hierarchy_bytes` (`GridMultigrid::memory_bytes` of the hierarchy the line
//! built, null for the screened Poisson hierarchy), `plan_bytes` (`VcyclePlan::memory_bytes`,
//! the plan's own host copies after the upload; the system matrix is shared with it) and
//! `host_bytes` (`GpuVcycle::host_bytes`: the device layout's host side and the host coarse
//! level's factor). `peak_bytes` (Linux): how far the process's peak resident set rose above
//! where it stood when the line began (direct: analysis, factorisation and solves; device:
//! hierarchy, plan, upload and solves, on software adapters the device's buffers being host
//! memory that counts too; CPU multigrid: hierarchy and solves), for the first line of the
//! process only (null for the others, whose peaks the allocator's reuse of freed memory
//! hides): one `--only` line and `--precision` per process measures each. The first line's
//! figure still depends on what the system's assembly left with the allocator before it
//! (freed blocks a line reuses do not raise its resident set): with glibc's thresholds fixed
//! (`MALLOC_MMAP_THRESHOLD_=131072 MALLOC_TRIM_THRESHOLD_=131072`, every large block returned
//! when freed) it is the line's own, whatever ran before; the process's maximum resident set
//! (`/usr/bin/time`) is the other honest figure.
//!
//! Each device line builds its hierarchy afresh and drops it once its plan is made, the plan
//! dropping its host copies of the matrices the device holds at the upload
//! (`VcycleOptions::keep_host_copies` false), as a one-shot solve does; `--keep-host-copies`
//! keeps them. `--only direct|direct-nd|device|cpu`: only those lines.
//!
//! `cpu-direct-nd`: the direct solve glatt's grid problems run (`--solver direct` and `auto`
//! below the multigrid sizes): faer's factorisation in the geometric nested dissection order of
//! `glatt_core::ordering`, whose factor is about two thirds of the default ordering's; its
//! seconds include the ordering.
//!
//! `--accept-roundoff`: every solve also stops, converged, at the f64 round-off floor of the
//! system where that lies above `--tol` (`StopRule::accept_roundoff`; from 512^2 on 1e-8 does).
//!
//! `--repeat R`: the direct, device and CPU multigrid solves of `hessian` and `laplacian` run R
//! times each; `seconds` / `solve_seconds` is the median, `*_min` the fastest.
//!
//! `--symmetric-coarse`: the f32 device solves apply the symmetric product with the host's
//! coarse level from any start (`VcycleOptions::deflate_f32` false) instead of the deflated one;
//! lines print `deflated`.
//!
//! `cargo run -p glatt-gpu --release --example mg_bench -- [--jacobi-cap K] [--tol T] [--accept-roundoff] [--repeat R]
//! [--energy hessian|laplacian|laplacian-natural] [--cycle v|w|default] [--storage S]
//! [--precision P] [--host-rows N] [--symmetric-coarse] [--keep-host-copies] [--only L] [n ...]`
//! (default 256 512).

use glatt_core::gmg::{GridMultigrid, MultigridOptions};
use glatt_core::ordering::{grid_positions, nested_dissection};
use glatt_core::schur::NaturalSchur;
use glatt_core::screened::{ScreenedLayout, ScreenedPoisson};
use glatt_core::solver::{pcg, relative_residual};
use glatt_core::solver::{DirectSolver, StopRule};
use glatt_core::{CsrMatrix, Discretization, Energy, GlattError, GridDomain, Jacobi, Preconditioner};
use glatt_gpu::multigrid::{GpuNaturalSchur, GpuVcycle, Matrix, VcycleOptions, VcyclePlan};
use glatt_gpu::{GpuContext, GpuOptions, Precision};
use std::time::Instant;

fn disk_with_two_holes(n: usize) -> Result<GridDomain, GlattError> {
    let h = 1.0 / (n as f64 - 1.0);
    GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
    })
}

/// The 5-point graph Laplacian `K` of the grid (`Q_L = K^T M^-1 K`).
fn fd_laplacian(g: &GridDomain) -> Result<CsrMatrix, GlattError> {
    g.laplacian()
        .ok_or_else(|| GlattError::InvalidInput("grid without a Laplacian".into()))?
}

/// The matrices of `plan` the device stores in stencil form (`A0`, `P0`, `Pt0`, ..., and
/// `system` for the screened Poisson plans' PCG operator), as a JSON array.
fn stencil_matrices(plan: &VcyclePlan) -> String {
    let levels = plan.num_levels();
    let mut names: Vec<String> = Vec::new();
    for (name, kind) in [
        ("A", Matrix::A as fn(usize) -> Matrix),
        ("P", Matrix::P),
        ("Pt", Matrix::Pt),
    ] {
        names.extend(
            (0..levels)
                .filter(|&l| plan.stencil_form(kind(l)).is_some())
                .map(|l| format!("\"{name}{l}\"")),
        );
    }
    if plan.is_screened() && plan.pcg_operator_form().is_some() {
        names.push("\"system\"".into());
    }
    format!("[{}]", names.join(","))
}

/// How the device stores the V-cycle's matrices (`--storage`).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Storage {
    Csr,
    Stencil,
    Block,
}

impl Storage {
    /// `(stencil_form, block_form)` of [`VcycleOptions`].
    fn flags(self) -> (bool, bool) {
        match self {
            Storage::Csr => (false, false),
            Storage::Stencil => (true, false),
            Storage::Block => (true, true),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Storage::Csr => "csr",
            Storage::Stencil => "stencil",
            Storage::Block => "block",
        }
    }
}

/// `[[a, b], ...]` (JSON).
fn pairs(v: &[(usize, usize)]) -> String {
    let items: Vec<String> = v.iter().map(|(a, b)| format!("[{a}, {b}]")).collect();
    format!("[{}]", items.join(", "))
}

/// The median and the minimum of `times` (not empty).
fn spread(times: &mut [f64]) -> (f64, f64) {
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times[0])
}

fn json(fields: &[(&str, String)]) {
    let body: Vec<String> = fields.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
    println!("{{{}}}", body.join(","));
}

/// Linux: this process's resident set (`VmRSS`) and its peak since the last reset (`VmHWM`), in
/// bytes; `None` elsewhere.
fn memory_status() -> Option<(usize, usize)> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| -> Option<usize> {
        let line = status.lines().find(|l| l.starts_with(name))?;
        let kb: usize = line[name.len()..].trim().trim_end_matches("kB").trim().parse().ok()?;
        Some(kb * 1024)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

/// Resets the peak resident set to the current one (Linux: `5` to `/proc/self/clear_refs`) and
/// returns the resident set; `None` where that is not possible.
fn reset_peak() -> Option<usize> {
    std::fs::write("/proc/self/clear_refs", "5").ok()?;
    memory_status().map(|(rss, _)| rss)
}

/// How far the peak resident set since [`reset_peak`] lies above `base` (its return): the peak
/// memory of what ran since, host and (on software adapters) device alike.
fn peak_over(base: Option<usize>) -> Option<usize> {
    let (_, peak) = memory_status()?;
    Some(peak.saturating_sub(base?))
}

/// [`reset_peak`] for the first line of this process that measures its peak (`fresh`, then
/// cleared), `None` for the others: memory that earlier lines freed stays with the allocator
/// (glibc keeps freed blocks below its mmap threshold, which it raises up to 32 MiB after
/// large frees) and serves later lines without raising the resident set, so their peaks would
/// read low. Run one line per process (`--only`, one `--precision`) for each peak.
fn first_peak(fresh: &mut bool) -> Option<usize> {
    std::mem::take(fresh).then(reset_peak).flatten()
}

/// A JSON number or `null`.
fn optional(v: Option<usize>) -> String {
    v.map_or("null".into(), |v| v.to_string())
}

fn s(v: &str) -> String {
    format!("\"{v}\"")
}

/// Adds `converged`, `iterations` and `relative_residual` (host f64) of a solve that met the
/// tolerance or stopped with [`GlattError::NotConverged`]; other errors are returned.
fn outcome(f: &mut Vec<(&str, String)>, r: Result<(usize, f64), &GlattError>) -> Result<usize, GlattError> {
    let (converged, iterations, res) = match r {
        Ok((i, res)) => (true, i, res),
        Err(GlattError::NotConverged {
            iterations,
            relative_residual,
            ..
        }) => (false, *iterations, *relative_residual),
        Err(e) => return Err(e.clone()),
    };
    f.extend([
        ("converged", converged.to_string()),
        ("iterations", iterations.to_string()),
        ("relative_residual", format!("{res:e}")),
    ]);
    Ok(iterations)
}

fn main() -> Result<(), GlattError> {
    // Two lavapipe worker threads per core (where LP_NUM_THREADS is unset), as the glatt programs.
    glatt_gpu::configure_software_threads();
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut jacobi_cap = 20000;
    if let Some(i) = args.iter().position(|a| a == "--jacobi-cap") {
        jacobi_cap = args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| GlattError::InvalidInput("--jacobi-cap needs a number".into()))?;
        args.drain(i..i + 2);
    }
    // `--repeat R`: the direct, device and CPU multigrid solves of the grid energies run R times
    // each; their seconds are the median, `*_min` the fastest (this machine's speed varies).
    let mut repeat = 1usize;
    if let Some(i) = args.iter().position(|a| a == "--repeat") {
        repeat = args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .filter(|&r| r >= 1)
            .ok_or_else(|| GlattError::InvalidInput("--repeat needs a positive number".into()))?;
        args.drain(i..i + 2);
    }
    let mut tol = 1e-8;
    if let Some(i) = args.iter().position(|a| a == "--tol") {
        tol = args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| GlattError::InvalidInput("--tol needs a number".into()))?;
        args.drain(i..i + 2);
    }
    // `--accept-roundoff`: a solve also stops, converged, at the f64 round-off floor of the
    // system when that lies above `--tol` (the library's `StopRule::accept_roundoff`).
    let mut accept_roundoff = false;
    if let Some(i) = args.iter().position(|a| a == "--accept-roundoff") {
        accept_roundoff = true;
        args.remove(i);
    }
    let rule = StopRule { tol, accept_roundoff };
    // `--only direct|direct-nd|device|cpu`: only those lines (the direct solve in faer's
    // ordering; in glatt's nested dissection; the device lines; the CPU multigrid and Jacobi
    // lines); default all.
    let mut only: Option<String> = None;
    if let Some(i) = args.iter().position(|a| a == "--only") {
        only = Some(
            args.get(i + 1)
                .filter(|v| ["direct", "direct-nd", "device", "cpu"].contains(&v.as_str()))
                .cloned()
                .ok_or_else(|| GlattError::InvalidInput("--only needs direct, direct-nd, device or cpu".into()))?,
        );
        args.drain(i..i + 2);
    }
    let runs = |line: &str| only.as_deref().is_none_or(|o| o == line);
    // Peaks are measured for the first measured line of the process only (`first_peak`).
    let mut fresh = true;
    // `--keep-host-copies`: the device lines' plans keep their host copies of the matrices the
    // device holds (`VcycleOptions::keep_host_copies`); by default they drop them at the upload,
    // as a one-shot solve would.
    let mut keep_host_copies = false;
    if let Some(i) = args.iter().position(|a| a == "--keep-host-copies") {
        keep_host_copies = true;
        args.remove(i);
    }
    // `--host-rows N`: the f32 device path's host coarse level is the first with at most N rows
    // (`VcycleOptions::host_coarse_max_rows`; default the library's).
    let mut host_rows: Option<usize> = None;
    if let Some(i) = args.iter().position(|a| a == "--host-rows") {
        host_rows = Some(
            args.get(i + 1)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| GlattError::InvalidInput("--host-rows needs a number of rows".into()))?,
        );
        args.drain(i..i + 2);
    }
    // `--symmetric-coarse`: f32 device solves apply the symmetric product with the host's coarse
    // level from any start rather than the deflated one (`VcycleOptions::deflate_f32` false).
    let mut deflate = true;
    if let Some(i) = args.iter().position(|a| a == "--symmetric-coarse") {
        deflate = false;
        args.remove(i);
    }
    // `--cycle v|w`: V-cycles or W-cycles below level 1, CPU and device (default: the library's
    // choices: on the device a V-cycle, for Sigma a W-cycle in f64; on the CPU a W-cycle).
    let mut cycles: Option<usize> = None;
    if let Some(i) = args.iter().position(|a| a == "--cycle") {
        cycles = match args.get(i + 1).map(String::as_str) {
            Some("v") => Some(1),
            Some("w") => Some(2),
            Some("default") => None,
            _ => return Err(GlattError::InvalidInput("--cycle needs v, w or default".into())),
        };
        args.drain(i..i + 2);
    }
    // `--storage csr|stencil|block|all`: how the device stores its matrices (default block: the
    // block form of grid levels with the stencil form for the rest); `all` prints a device line
    // for each.
    let mut storages = vec![Storage::Block];
    if let Some(i) = args.iter().position(|a| a == "--storage") {
        storages = match args.get(i + 1).map(String::as_str) {
            Some("csr") => vec![Storage::Csr],
            Some("stencil") => vec![Storage::Stencil],
            Some("block") => vec![Storage::Block],
            Some("all") => vec![Storage::Block, Storage::Stencil, Storage::Csr],
            _ => {
                return Err(GlattError::InvalidInput(
                    "--storage needs csr, stencil, block or all".into(),
                ))
            }
        };
        args.drain(i..i + 2);
    }
    // `--precision f64|f32|both`: the device V-cycle's arithmetic (f32: the V-cycle in f32
    // preconditioning the host's f64 PCG, as on adapters without f64); `both` prints a line for each.
    let mut precisions = vec![Precision::F64];
    if let Some(i) = args.iter().position(|a| a == "--precision") {
        precisions = match args.get(i + 1).map(String::as_str) {
            Some("f64") => vec![Precision::F64],
            Some("f32") => vec![Precision::F32Refined],
            Some("both") => vec![Precision::F64, Precision::F32Refined],
            _ => return Err(GlattError::InvalidInput("--precision needs f64, f32 or both".into())),
        };
        args.drain(i..i + 2);
    }
    let mut energy = Energy::Hessian;
    if let Some(i) = args.iter().position(|a| a == "--energy") {
        energy = args
            .get(i + 1)
            .ok_or_else(|| GlattError::InvalidInput("--energy needs a name".into()))?
            .parse()?;
        args.drain(i..i + 2);
    }
    let sizes: Vec<usize> = if args.is_empty() {
        vec![256, 512]
    } else {
        args.iter()
            .map(|a| a.parse().map_err(|_| GlattError::InvalidInput(format!("bad size {a}"))))
            .collect::<Result<_, _>>()?
    };
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let alpha = 1e-3;
    for n in sizes {
        let g = disk_with_two_holes(n)?;
        let q = g.energy_matrix(energy)?;
        // Shared with the plans, as a problem's system matrix is (no copy of A_0 in plan_bytes).
        let a = std::sync::Arc::new(q.add_scaled(alpha, &CsrMatrix::from_diagonal(&g.mass_diagonal()), 1.0 - alpha)?);
        // The right-hand side of glatt-core's multigrid tests: smooth plus deterministic noise.
        let b: Vec<f64> = g
            .positions()
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let noise = ((i * 2_654_435_761) % 1000) as f64 / 1000.0 - 0.5;
                (1.0 - alpha) * g.spacing().powi(2) * ((6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.3 * noise)
            })
            .collect();
        if energy == Energy::LaplacianNatural {
            natural(
                &ctx,
                &g,
                (&a, &b),
                (alpha, rule),
                (&storages, &precisions),
                (cycles, deflate, keep_host_copies),
                &runs,
                &mut fresh,
            )?;
            continue;
        }
        let common = |solver: &str| {
            vec![
                ("energy", s(energy.name())),
                ("n", n.to_string()),
                ("unknowns", a.nrows().to_string()),
                ("solver", s(solver)),
                ("tol", format!("{tol:e}")),
                ("accept_roundoff", accept_roundoff.to_string()),
            ]
        };
        // The faer direct solves (factor, solve with refinement to whatever residual it
        // reaches): in faer's default ordering (`cpu-direct`, whose factor's values the targets
        // compare with) and in the geometric nested dissection glatt's grid problems run
        // (`cpu-direct-nd`, `glatt_core::ordering`; the ordering in its seconds).
        for (solver, nd) in [("cpu-direct", false), ("cpu-direct-nd", true)] {
            if !runs(if nd { "direct-nd" } else { "direct" }) {
                continue;
            }
            let mut times = Vec::new();
            let (mut res, mut factor_nnz) = (f64::NAN, 0);
            let base = first_peak(&mut fresh);
            for _ in 0..repeat {
                let t = Instant::now();
                let mut d = if nd {
                    DirectSolver::analyze_ordered(&a, &nested_dissection(&a, &grid_positions(g.nodes()))?)?
                } else {
                    DirectSolver::analyze(&a)?
                };
                d.factorize(&a)?;
                res = d.solve(&a, &b, 1.0)?.2;
                times.push(t.elapsed().as_secs_f64());
                factor_nnz = d.nonzeros();
            }
            let peak = peak_over(base);
            let (median, min) = spread(&mut times);
            let mut f = common(solver);
            f.extend([
                ("relative_residual", format!("{res:e}")),
                ("seconds", format!("{median:.4}")),
                ("seconds_min", format!("{min:.4}")),
                ("repeats", repeat.to_string()),
                ("factor_bytes", (factor_nnz * 8).to_string()),
                ("peak_bytes", optional(peak)),
            ]);
            json(&f);
        }
        // hessian: a V-cycle of `a`; laplacian: the screened Poisson preconditioner. Each
        // device line builds its own (and drops it once its plan is made), so that its peak
        // memory is that of a one-shot solve; the CPU line builds one after them.
        let build = || -> Result<(Option<ScreenedPoisson>, Option<GridMultigrid>), GlattError> {
            if energy == Energy::Laplacian {
                let k = fd_laplacian(&g)?;
                let layout = ScreenedLayout::Grid {
                    rows: n,
                    cols: n,
                    nodes: g.nodes(),
                };
                // One-shot, as the library's one-shot solves build it (no components).
                return Ok((
                    Some(ScreenedPoisson::one_shot(&k, &g.mass_diagonal(), alpha, &layout)?),
                    None,
                ));
            }
            let mut o = MultigridOptions::default();
            if let Some(c) = cycles {
                o.coarse_cycles = c;
            }
            Ok((None, Some(GridMultigrid::new(n, n, g.nodes(), &a, &o)?)))
        };
        // The CPU set-up of a hierarchy (Galerkin products, coarsest factor) and its bytes.
        let hierarchy_stats = |h: &(Option<ScreenedPoisson>, Option<GridMultigrid>)| match h {
            (Some(sp), _) => (sp.setup_seconds(), None),
            (None, Some(m)) => (m.setup_seconds(), Some(m.memory_bytes())),
            _ => (0.0, None),
        };
        // Device V-cycle PCG, per storage of its matrices and precision.
        let device_lines = storages.iter().flat_map(|&st| precisions.iter().map(move |&p| (st, p)));
        for (storage, precision) in device_lines.filter(|_| runs("device")) {
            let (stencil_form, block_form) = storage.flags();
            let line_base = first_peak(&mut fresh);
            let hierarchy = build()?;
            let (hierarchy_seconds, hierarchy_bytes) = hierarchy_stats(&hierarchy);
            let t_plan = Instant::now();
            let plan = match &hierarchy {
                (Some(sp), _) => VcyclePlan::from_screened(
                    &a,
                    sp,
                    &VcycleOptions {
                        stencil_form,
                        block_form,
                        keep_host_copies,
                        ..VcycleOptions::screened()
                    },
                )?,
                (None, Some(mg)) => {
                    let mut o = VcycleOptions {
                        stencil_form,
                        block_form,
                        keep_host_copies,
                        deflate_f32: deflate,
                        ..VcycleOptions::grid()
                    };
                    if let Some(c) = cycles {
                        o.coarse_cycles = c;
                    }
                    if let Some(r) = host_rows {
                        o.host_coarse_max_rows = r;
                    }
                    VcyclePlan::from_multigrid(&a, mg, &o)?
                }
                (None, None) => return Err(GlattError::InvalidInput("no hierarchy".into())),
            };
            let plan_seconds = t_plan.elapsed().as_secs_f64();
            drop(hierarchy);
            // The plan's stencil forms, named before the upload (a plan without its host copies
            // drops them there).
            let stencil_form = stencil_matrices(&plan);
            let gpu = GpuVcycle::with_precision(&ctx, plan, precision)?;
            // One V-cycle first (the device's first dispatches), then the timed solve.
            gpu.apply(&b)?;
            let mut times = Vec::new();
            let mut r = Err(GlattError::InvalidInput("not solved".into()));
            for _ in 0..repeat {
                let t = Instant::now();
                r = gpu.solve_from(&b, None, rule, 200, &mut |_| true);
                times.push(t.elapsed().as_secs_f64());
            }
            let (seconds, seconds_min) = spread(&mut times);
            // The peak of hierarchy, plan, upload and solve beyond what was there before.
            let peak = peak_over(line_base);
            let mut f = common("gpu-multigrid-pcg");
            f.extend([
                ("adapter", s(ctx.adapter_name())),
                ("lp_num_threads", optional(glatt_gpu::software_threads())),
                ("precision", s(gpu.precision().name())),
                (
                    "host_coarse_level",
                    gpu.host_coarse_level().map_or("null".into(), |l| l.to_string()),
                ),
                ("deflated", gpu.is_deflated().to_string()),
                ("levels", format!("{:?}", gpu.plan().level_sizes())),
                ("storage", s(storage.name())),
                ("stencil_form", stencil_form),
                ("block_rows", format!("{:?}", gpu.block_rows())),
                ("specialised_levels", format!("{:?}", gpu.specialised_levels())),
                ("window_rows", format!("{:?}", gpu.window_rows())),
                ("transfer_rows", pairs(&gpu.transfer_rows())),
            ]);
            let iterations = outcome(
                &mut f,
                r.as_ref().map(|o| (o.iterations, relative_residual(&*a, &o.x, &b))),
            )?;
            if let Ok(o) = &r {
                f.push(("restarts", o.restarts.to_string()));
                f.push((
                    "roundoff_floor",
                    o.roundoff_floor.map_or("null".into(), |v| format!("{v:e}")),
                ));
            }
            f.extend([
                ("hierarchy_seconds", format!("{hierarchy_seconds:.4}")),
                ("plan_seconds", format!("{plan_seconds:.4}")),
                ("setup_seconds", format!("{:.4}", gpu.setup_seconds())),
                ("solve_seconds", format!("{seconds:.4}")),
                ("solve_seconds_min", format!("{seconds_min:.4}")),
                ("repeats", repeat.to_string()),
                (
                    "seconds_per_iteration",
                    format!("{:.5}", seconds / iterations.max(1) as f64),
                ),
                ("device_bytes", gpu.device_bytes().to_string()),
                // Host memory of the device path beyond the system matrix: the hierarchy (grids;
                // its coarse operators and prolongations shared with the plan) and the plan's own.
                ("hierarchy_bytes", optional(hierarchy_bytes)),
                ("plan_bytes", gpu.plan().memory_bytes().to_string()),
                ("host_bytes", gpu.host_bytes().to_string()),
                ("peak_bytes", optional(peak)),
                // Hierarchy, plan, upload and solve: what the direct solve's seconds compare with.
                (
                    "time_to_solution_seconds",
                    format!(
                        "{:.4}",
                        hierarchy_seconds + plan_seconds + gpu.setup_seconds() + seconds
                    ),
                ),
            ]);
            json(&f);
        }
        if !runs("cpu") {
            continue;
        }
        // CPU multigrid PCG (its peak over set-up and solves).
        let base = first_peak(&mut fresh);
        let (screened, mg) = build()?;
        let mg_pre = mg.as_ref().map(|m| m.preconditioner(&a));
        let (cpu_pre, cpu_setup): (&dyn Preconditioner, f64) = match (&screened, &mg_pre, &mg) {
            (Some(sp), _, _) => (sp, sp.setup_seconds()),
            (None, Some(p), Some(m)) => (p, m.setup_seconds()),
            _ => return Err(GlattError::InvalidInput("no hierarchy".into())),
        };
        let mut times = Vec::new();
        let mut r = Err(GlattError::InvalidInput("not solved".into()));
        for _ in 0..repeat {
            let mut x = vec![0.0; a.nrows()];
            let t = Instant::now();
            r = pcg(&*a, cpu_pre, &b, &mut x, rule, 200, &mut |_| true);
            times.push(t.elapsed().as_secs_f64());
        }
        let (median, min) = spread(&mut times);
        let mut f = common("cpu-multigrid-pcg");
        f.push(("preconditioner", s(cpu_pre.name())));
        outcome(&mut f, r.as_ref().map(|i| (i.iterations, i.relative_residual)))?;
        f.extend([
            ("setup_seconds", format!("{cpu_setup:.4}")),
            ("solve_seconds", format!("{median:.4}")),
            ("solve_seconds_min", format!("{min:.4}")),
            ("peak_bytes", optional(peak_over(base))),
        ]);
        json(&f);
        // CPU Jacobi PCG (capped).
        let mut x = vec![0.0; a.nrows()];
        let t = Instant::now();
        let r = pcg(&*a, &Jacobi::new(&a), &b, &mut x, rule, jacobi_cap, &mut |_| true);
        let mut f = common("cpu-jacobi-pcg");
        outcome(&mut f, r.as_ref().map(|i| (i.iterations, i.relative_residual)))?;
        f.push(("solve_seconds", format!("{:.4}", t.elapsed().as_secs_f64())));
        json(&f);
    }
    Ok(())
}

/// `laplacian-natural`: the faer direct solve, then the Schur complement preconditioner with its
/// inner solves on the device and on the CPU, to the larger of `rule.tol` and the direct residual
/// where the direct line ran (`--only`: `rule` as given). Each line builds its own one-shot
/// preconditioner, so that its `peak_bytes` (first line of the process) covers set-up, plan,
/// upload and solve; a device line's plan drops its host copies at the upload and the
/// preconditioner its hierarchy of `Sigma` (`NaturalSchur::release_hierarchy`), as a one-shot
/// solve does, unless `keep_host_copies`.
#[allow(clippy::too_many_arguments)]
fn natural(
    ctx: &GpuContext,
    g: &GridDomain,
    (a, b): (&CsrMatrix, &[f64]),
    (alpha, rule): (f64, StopRule),
    (storages, precisions): (&[Storage], &[Precision]),
    (cycles, deflate, keep_host_copies): (Option<usize>, bool, bool),
    runs: &dyn Fn(&str) -> bool,
    fresh: &mut bool,
) -> Result<(), GlattError> {
    let n = g.rows();
    let common = |solver: &str| {
        vec![
            ("energy", s(Energy::LaplacianNatural.name())),
            ("n", n.to_string()),
            ("unknowns", a.nrows().to_string()),
            ("solver", s(solver)),
        ]
    };
    let mut rule = rule;
    if runs("direct") {
        let base = first_peak(fresh);
        let t = Instant::now();
        let mut d = DirectSolver::analyze(a)?;
        d.factorize(a)?;
        let (_, _, direct_res) = d.solve(a, b, 1.0)?;
        let seconds = t.elapsed().as_secs_f64();
        let mut f = common("cpu-direct");
        f.extend([
            ("relative_residual", format!("{direct_res:e}")),
            ("seconds", format!("{seconds:.4}")),
            ("factor_bytes", (d.nonzeros() * 8).to_string()),
            ("peak_bytes", optional(peak_over(base))),
        ]);
        json(&f);
        rule.tol = rule.tol.max(direct_res);
    }
    let layout = ScreenedLayout::Grid {
        rows: n,
        cols: g.cols(),
        nodes: g.nodes(),
    };
    // One-shot, as the library's one-shot solves build it (no components).
    let build = || -> Result<NaturalSchur, GlattError> {
        let k = fd_laplacian(g)?;
        NaturalSchur::one_shot(&k, &g.mass_diagonal(), &g.laplacian_interior(), alpha, &layout)
    };
    let rhs = [b.to_vec()];
    // The device lines (one per storage of Sigma's levels and precision), then the CPU line.
    let mut lines: Vec<Option<(Storage, Precision)>> = Vec::new();
    if runs("device") {
        lines.extend(
            storages
                .iter()
                .flat_map(|&st| precisions.iter().map(move |&p| Some((st, p)))),
        );
    }
    if runs("cpu") {
        lines.push(None);
    }
    for line in lines {
        let base = first_peak(fresh);
        let mut schur = build()?;
        let hierarchy_bytes = schur.memory_bytes();
        let mut stats = glatt_core::SolveStats::cpu("multigrid", "", a.nrows());
        let mut f = common(if line.is_some() {
            "gpu-schur-pcg"
        } else {
            "cpu-schur-pcg"
        });
        let (r, seconds, upload) = match line {
            Some((storage, precision)) => {
                let (stencil_form, block_form) = storage.flags();
                let t = Instant::now();
                // The library's options for Sigma (a W-cycle in f64, a V-cycle in f32).
                let mut options = VcycleOptions {
                    stencil_form,
                    block_form,
                    deflate_f32: deflate,
                    keep_host_copies,
                    ..VcycleOptions::schur(glatt_gpu::multigrid::vcycle_precision(ctx, precision)?.0)
                };
                if let Some(c) = cycles {
                    options.coarse_cycles = c;
                }
                let mg = schur
                    .grid_multigrid()
                    .ok_or_else(|| GlattError::InvalidInput("no grid hierarchy".into()))?;
                let plan = VcyclePlan::from_multigrid(schur.shared_sigma(), mg, &options)?;
                let stencil_form = stencil_matrices(&plan);
                if !keep_host_copies {
                    schur.release_hierarchy();
                }
                let gpu = GpuVcycle::with_precision(ctx, plan, precision)?;
                let upload = t.elapsed().as_secs_f64();
                let pre = GpuNaturalSchur::new(&schur, &gpu)?;
                let t = Instant::now();
                let r = pre.solve_each(a, &rhs, None, rule, 20, &mut |_| true, &mut stats);
                f.extend([
                    ("preconditioner", s(pre.name())),
                    ("adapter", s(ctx.adapter_name())),
                    ("lp_num_threads", optional(glatt_gpu::software_threads())),
                    ("precision", s(gpu.precision().name())),
                    ("deflated", gpu.is_deflated().to_string()),
                    ("storage", s(storage.name())),
                    ("stencil_form", stencil_form),
                    ("block_rows", format!("{:?}", gpu.block_rows())),
                    ("specialised_levels", format!("{:?}", gpu.specialised_levels())),
                    ("window_rows", format!("{:?}", gpu.window_rows())),
                    ("transfer_rows", pairs(&gpu.transfer_rows())),
                    ("upload_seconds", format!("{upload:.4}")),
                    ("device_bytes", gpu.device_bytes().to_string()),
                    ("plan_bytes", gpu.plan().memory_bytes().to_string()),
                    ("host_bytes", gpu.host_bytes().to_string()),
                ]);
                (r, t.elapsed().as_secs_f64(), upload)
            }
            None => {
                let t = Instant::now();
                let r = schur.solve_each(&schur, a, &rhs, None, rule, 20, &mut |_| true, &mut stats);
                f.push(("preconditioner", s(schur.name())));
                (r, t.elapsed().as_secs_f64(), 0.0)
            }
        };
        let peak = peak_over(base);
        f.extend([
            ("tol", format!("{:e}", rule.tol)),
            ("accept_roundoff", rule.accept_roundoff.to_string()),
        ]);
        outcome(
            &mut f,
            r.as_ref().map(|x| (stats.iterations, relative_residual(a, &x[0], b))),
        )?;
        f.extend([
            (
                "inner_iterations",
                stats.inner_iterations.map_or("null".into(), |k| k.to_string()),
            ),
            ("setup_seconds", format!("{:.4}", schur.setup_seconds())),
            ("solve_seconds", format!("{seconds:.4}")),
            // The preconditioner's bytes as built (`NaturalSchur::memory_bytes`: L_i,
            // Sigma and the hierarchy).
            ("hierarchy_bytes", hierarchy_bytes.to_string()),
            ("peak_bytes", optional(peak)),
            (
                "time_to_solution_seconds",
                format!("{:.4}", schur.setup_seconds() + upload + seconds),
            ),
        ]);
        json(&f);
    }
    Ok(())
}
