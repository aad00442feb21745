//! Benchmark of the choice `--solver auto` makes on grids (prints JSON lines): a first solve and
//! one re-solve (alpha 1e-3, then 1.2e-3) of [`SmoothingProblem`] on an n x n grid of the unit
//! square masked to the disk of radius 0.45 with two holes (the domain of the other multigrid
//! benchmarks), smooth data plus noise, once with the direct solver and once with multigrid-PCG, each on a fresh
//! problem, both to 1e-8 or the f64 round-off floor (`accept_roundoff`, as the demo solves).
//! This is the path a user's solve takes (assembly, nested dissection ordering and factor, or the
//! hierarchy with its components), so [`glatt_core::solver::AUTO_MULTIGRID_MIN_UNKNOWNS`] and
//! [`glatt_core::solver::AUTO_SCREENED_MIN_UNKNOWNS`] are set from its figures.
//!
//! Usage: `cargo run --release -p glatt-core --example auto_bench -- [--sizes 512,1024]
//! [--energies hessian,laplacian,laplacian-natural]`

use glatt_core::problem::SmoothingProblem;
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
                let t = Instant::now();
                let mut p = SmoothingProblem::new(&g, energy)?;
                let assembly_s = t.elapsed().as_secs_f64();
                let opts = SolveOptions {
                    solver: kind,
                    accept_roundoff: true,
                    ..Default::default()
                };
                let t = Instant::now();
                let first = p.solve(1e-3, std::slice::from_ref(&f), &opts, &mut |_| true)?;
                let first_s = t.elapsed().as_secs_f64();
                let t = Instant::now();
                let again = p.solve(1.2e-3, std::slice::from_ref(&f), &opts, &mut |_| true)?;
                let resolve_s = t.elapsed().as_secs_f64();
                println!(
                    "{{\"energy\":\"{energy}\",\"n\":{n},\"unknowns\":{},\"solver\":\"{}\",\"assembly_s\":{assembly_s:.3},\
                     \"first_s\":{first_s:.3},\"first_setup_s\":{:.3},\"first_iterations\":{},\"first_residual\":{:.2e},\"resolve_s\":{resolve_s:.3},\
                     \"resolve_iterations\":{},\"resolve_preconditioner\":\"{}\"}}",
                    p.num_unknowns(),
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
