//! Benchmark of interactive re-solves (prints JSON lines): a [`Smoother`] on the disk with two
//! holes of `solver-evidence.md` (n x n grid, default 256), first solve at alpha = 1e-3, then the
//! alpha changes a slider would make (default 1.2e-3, 2e-3, 5e-4; `--alphas` gives the whole
//! list), each re-solve timed wall-clock from the call to the returned solution, to an f64
//! relative residual of 1e-8. The CPU direct path re-solves from the factor of an earlier alpha
//! (by its shifted Lanczos basis where the idle work built one, else by PCG with it) while that
//! beats a refactorisation (`preconditioner` says which was used).
//!
//! Paths, side by side in one run: the CPU direct solve (numeric refactorisation per alpha), the
//! CPU multigrid PCG (numeric hierarchy rebuild, warm start), and, when a GPU adapter exists, the
//! GPU route that `--backend gpu --solver auto` takes (the device multigrid for every energy: the
//! V-cycle for `hessian`, the screened Poisson V-cycles for `laplacian`, the Schur complement with
//! device inner solves for `laplacian-natural`; with value updates and warm start, capped by
//! `--max-it`; the CPU multigrid is capped at 200).
//! A path that cannot meet the tolerance prints `"converged":false` and the error.
//!
//! `cpu-direct-idle-refresh` is the CPU direct path with the demo worker's idle-time work between
//! two changes (`Smoother::prepare_next_alpha(0.25)` called while it reports work: growing the
//! shifted Lanczos bases, or refactorising far from the factor's alpha); its time is printed on
//! its own `idle-work` line, not added to the re-solve's.
//!
//! `cargo run --release --example interactive_bench -- [--n 256] [--energies hessian,laplacian,laplacian-natural] [--max-it 5000] [--alphas 1e-3,1.2e-3,...] [--accept-roundoff]`
//! (`--accept-roundoff`: accept a residual at the f64 round-off floor, as the demo does).

use glatt::prelude::*;
use std::time::Instant;

fn domain(n: usize) -> Result<GridDomain, GlattError> {
    let h = 1.0 / (n - 1) as f64;
    GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
    })
}

fn data(g: &GridDomain) -> Vec<f64> {
    g.positions()
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let noise = ((i.wrapping_mul(2_654_435_761)) % 1000) as f64 / 1000.0 - 0.5;
            (6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.3 * noise
        })
        .collect()
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

#[allow(clippy::too_many_arguments)]
fn run(
    path: &str,
    session: &Session,
    g: &GridDomain,
    energy: Energy,
    opts: &SolveOptions,
    f: &[f64],
    alphas: &[f64],
    idle_refresh: bool,
) -> Result<(), GlattError> {
    let mut smoother = session.smoother(Domain::Grid(g), energy)?;
    let mut first = None;
    for &alpha in alphas {
        let t = Instant::now();
        let r = smoother.solve(alpha, &[f.to_vec()], opts, &mut |_| true);
        let wall = t.elapsed().as_secs_f64();
        let kind = if first.is_none() { "first" } else { "resolve" };
        let head = format!(
            "{{\"path\":\"{path}\",\"energy\":\"{energy}\",\"unknowns\":{},\"alpha\":{alpha},\"kind\":\"{kind}\",\"wall_s\":{wall:.4}",
            g.num_unknowns()
        );
        match r {
            Ok(s) => {
                let st = &s.stats;
                let floor = st.roundoff_floor.map_or("null".into(), |f| format!("{f:.3e}"));
                println!(
                    "{head},\"converged\":true,\"backend\":\"{}\",\"solver\":\"{}\",\"precision\":\"{}\",\"preconditioner\":\"{}\",\"iterations\":{},\"relative_residual\":{:.3e},\"roundoff_floor\":{floor},\"setup_s\":{:.4},\"solve_s\":{:.4}}}",
                    st.backend, st.solver, st.precision, st.preconditioner, st.iterations, st.relative_residual, st.setup_seconds, st.solve_seconds
                );
            }
            Err(e) => {
                let msg = e.to_string().replace('"', "'");
                println!("{head},\"converged\":false,\"error\":\"{msg}\"}}");
            }
        }
        first.get_or_insert(wall);
        if idle_refresh {
            // The pause between two slider moves (not timed above): the demo's worker calls the
            // idle work while it reports work done (and no job waits).
            let t = Instant::now();
            let mut calls = 0;
            while calls < 100 && smoother.prepare_next_alpha(0.25)? {
                calls += 1;
            }
            if calls > 0 {
                println!(
                    "{{\"path\":\"{path}\",\"energy\":\"{energy}\",\"alpha\":{alpha},\"kind\":\"idle-work\",\"calls\":{calls},\"wall_s\":{:.4}}}",
                    t.elapsed().as_secs_f64()
                );
            }
        }
    }
    Ok(())
}

fn main() -> Result<(), GlattError> {
    // Two lavapipe worker threads per core (where LP_NUM_THREADS is unset), as the glatt programs.
    glatt::gpu::configure_software_threads();
    let args: Vec<String> = std::env::args().collect();
    let n: usize = arg(&args, "--n").and_then(|s| s.parse().ok()).unwrap_or(256);
    let max_it: usize = arg(&args, "--max-it").and_then(|s| s.parse().ok()).unwrap_or(5000);
    // As the demo's worker: a residual at the f64 round-off floor is accepted (and reported).
    let accept_roundoff = args.iter().any(|a| a == "--accept-roundoff");
    let energies: Vec<Energy> = arg(&args, "--energies")
        .unwrap_or_else(|| "hessian,laplacian,laplacian-natural".into())
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let alphas: Vec<f64> = match arg(&args, "--alphas") {
        Some(list) => list
            .split(',')
            .map(|a| {
                a.parse()
                    .map_err(|_| GlattError::InvalidInput(format!("--alphas: '{a}' is not a number")))
            })
            .collect::<Result<_, _>>()?,
        None => vec![1e-3, 1.2e-3, 2e-3, 5e-4],
    };
    let g = domain(n)?;
    let f = data(&g);
    let cpu = Session::new(Backend::Cpu)?;
    let gpu = match Session::new(Backend::Gpu) {
        Ok(s) => Some(s),
        Err(e) => {
            eprintln!("interactive_bench: no GPU path ({e})");
            None
        }
    };
    if let Some(name) = gpu.as_ref().and_then(Session::adapter_name) {
        let threads = glatt::gpu::software_threads().map_or("null".into(), |t| t.to_string());
        println!("{{\"adapter\":\"{name}\",\"lp_num_threads\":{threads}}}");
    }
    for energy in energies {
        let with = |solver| SolveOptions {
            solver,
            max_iterations: Some(max_it),
            accept_roundoff,
            ..SolveOptions::default()
        };
        run(
            "cpu-direct",
            &cpu,
            &g,
            energy,
            &with(SolverKind::Direct),
            &f,
            &alphas,
            false,
        )?;
        let direct = with(SolverKind::Direct);
        run("cpu-direct-idle-refresh", &cpu, &g, energy, &direct, &f, &alphas, true)?;
        let multigrid = SolveOptions {
            max_iterations: Some(200),
            ..with(SolverKind::Multigrid)
        };
        run("cpu-multigrid", &cpu, &g, energy, &multigrid, &f, &alphas, false)?;
        if let Some(gpu) = &gpu {
            run("gpu-auto", gpu, &g, energy, &with(SolverKind::Auto), &f, &alphas, false)?;
        }
    }
    Ok(())
}
