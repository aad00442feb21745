//! Benchmark of the choice `--solver auto` makes on grids (prints JSON lines): a first solve and
//! one re-solve (alpha 1e-3, then 1.2e-3) of [`SmoothingProblem`] on an n x n grid of the unit
//! square masked to the disk of radius 0.45 with two holes (the domain of the other multigrid
//! benchmarks), smooth data plus noise, once with the direct solver and once with multigrid-PCG, each on a fresh
//! problem, both to 1e-8 or the f64 round-off floor (`accept_roundoff`, as the demo solves).
//! This is the path a user's solve takes (assembly, nested dissection ordering and factor, or the
//! hierarchy with its components), so [`glatt_core::solver::AUTO_MULTIGRID_MIN_UNKNOWNS`] and
//! [`glatt_core::solver::AUTO_SCREENED_MIN_UNKNOWNS`] are set from its figures.
//!
//! `--problem interpolate` runs [`InterpolationProblem`] instead (from which free-node count
//! `auto` picks multigrid, [`InterpolationProblem::auto_multigrid_min_free`]): every 64th node
//! fixed (scattered data, about 1.6% of the nodes) to the data's values, the first solve and a
//! re-solve for other values of the same nodes; `unknowns` is then the free-node count.
//!
//! Usage: `cargo run --release -p glatt-core --example auto_bench -- [--sizes 512,1024]
//! [--energies hessian,laplacian,laplacian-natural] [--problem smooth|interpolate]`

use glatt_core::problem::{InterpolationProblem, SmoothingProblem, Solution};
use glatt_core::{Energy, GlattError, GridDomain, SolveOptions, SolverKind};
use std::time::Instant;

fn domain(n: usize) -> Result<GridDomain, GlattError> {
    let h = 1.0 / (n - 1) as f64;
    GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
    })
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() -> Result<(), GlattError> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let sizes: Vec<usize> = arg(&args, "--sizes")
        .unwrap_or_else(|| "512,1024".into())
        .split(',')
        .map(|s| s.parse().map_err(|e| GlattError::InvalidInput(format!("--sizes: {e}"))))
        .collect::<Result<_, _>>()?;
    let energies: Vec<Energy> = arg(&args, "--energies")
        .unwrap_or_else(|| "hessian,laplacian".into())
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let interpolate = match arg(&args, "--problem").as_deref() {
        None | Some("smooth") => false,
        Some("interpolate") => true,
        Some(other) => {
            return Err(GlattError::InvalidInput(format!(
                "--problem {other}: expected smooth or interpolate"
            )))
        }
    };
    for &energy in &energies {
        for &n in &sizes {
            let g = domain(n)?;
            let f: Vec<f64> = g
                .positions()
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let noise = ((i.wrapping_mul(2_654_435_761)) % 1000) as f64 / 1000.0 - 0.5;
                    (6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.3 * noise
                })
                .collect();
            for kind in [SolverKind::Direct, SolverKind::Multigrid] {
                let opts = SolveOptions {
                    solver: kind,
                    accept_roundoff: true,
                    ..Default::default()
                };
                let t = Instant::now();
                let (unknowns, assembly_s, first, first_s, again, resolve_s) = if interpolate {
                    let fixed: Vec<usize> = (0..f.len()).step_by(64).collect();
                    let values: Vec<f64> = fixed.iter().map(|&k| f[k]).collect();
                    let other: Vec<f64> = values.iter().map(|v| 0.5 * v + 0.25).collect();
                    let mut p = InterpolationProblem::new(&g, energy, &fixed)?;
                    let assembly_s = t.elapsed().as_secs_f64();
                    let (first, first_s) = timed(|| p.solve(std::slice::from_ref(&values), &opts, &mut |_| true))?;
                    let (again, resolve_s) = timed(|| p.solve(std::slice::from_ref(&other), &opts, &mut |_| true))?;
                    (p.free().len(), assembly_s, first, first_s, again, resolve_s)
                } else {
                    let mut p = SmoothingProblem::new(&g, energy)?;
                    let assembly_s = t.elapsed().as_secs_f64();
                    let (first, first_s) = timed(|| p.solve(1e-3, std::slice::from_ref(&f), &opts, &mut |_| true))?;
                    let (again, resolve_s) = timed(|| p.solve(1.2e-3, std::slice::from_ref(&f), &opts, &mut |_| true))?;
                    (p.num_unknowns(), assembly_s, first, first_s, again, resolve_s)
                };
                println!(
                    "{{\"problem\":\"{}\",\"energy\":\"{energy}\",\"n\":{n},\"unknowns\":{},\"solver\":\"{}\",\"assembly_s\":{assembly_s:.3},\
                     \"first_s\":{first_s:.3},\"first_setup_s\":{:.3},\"first_iterations\":{},\"first_residual\":{:.2e},\"resolve_s\":{resolve_s:.3},\
                     \"resolve_iterations\":{},\"resolve_preconditioner\":\"{}\"}}",
                    if interpolate { "interpolate" } else { "smooth" },
                    unknowns,
                    kind.name(),
                    first.stats.setup_seconds,
                    first.stats.iterations,
                    first.stats.relative_residual,
                    again.stats.iterations,
                    again.stats.preconditioner
                );
            }
        }
    }
    Ok(())
}

/// `f()` and its wall-clock seconds.
fn timed(f: impl FnOnce() -> Result<Solution, GlattError>) -> Result<(Solution, f64), GlattError> {
    let t = Instant::now();
    let out = f()?;
    Ok((out, t.elapsed().as_secs_f64()))
}
