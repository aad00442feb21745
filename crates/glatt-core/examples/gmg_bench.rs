//! Benchmark: Galerkin geometric multigrid PCG against the faer direct solve (CPU, f64).
//!
//! Problem: smoothing `(alpha Q + (1 - alpha) M) u = (1 - alpha) M f` on the disk with two holes
//! of `solver-evidence.md` (n x n grid), alpha = 1e-3, `f` smooth plus seeded noise (`--noise`).
//! Prints one JSON line per (energy, n) with: iterations to the f64 relative residual `tol`
//! (or, when PCG stalls, the residual reached after `--max-it` iterations), set-up and solve
//! seconds, hierarchy memory, the direct solve's time, factor memory and residual (faer's default
//! ordering, `direct_*`, and the nested dissection glatt's grid problems use, `nd_*`), and an
//! estimate of the attainable residual `eps ||A||_2 ||u|| / ||b||`; and one line for the
//! interactive re-solve (alpha change at 256^2: numeric rebuild + warm-started PCG).
//!
//! Usage: `cargo run --release -p glatt-core --example gmg_bench -- [--sizes 128,256,512,1024]
//! [--energies hessian,laplacian,laplacian-natural] [--no-direct] [--no-amd] [--sweeps fb|f|fbfb] [--max-it 60]
//! [--noise gaussian|hashed] [--cycle v|w|default]`

use glatt_core::gmg::{GridMultigrid, MultigridOptions, Sweep};
use glatt_core::ordering::{grid_positions, nested_dissection};
use glatt_core::problem::SmoothingProblem;
use glatt_core::schur::NaturalSchur;
use glatt_core::screened::{ScreenedLayout, ScreenedPoisson};
use glatt_core::solver::{norm, pcg, relative_residual, DirectSolver};
use glatt_core::{
    CsrMatrix, Discretization, Energy, GlattError, GridDomain, LinearOperator, Preconditioner, SolveOptions, SolverKind,
};
use std::time::Instant;

/// Plain PCG from x = 0 (no restarts): per threshold the first iteration whose recursive
/// residual `||r_k|| / ||b||` is at or below it.
fn recursive_history(
    a: &dyn LinearOperator,
    m: &dyn Preconditioner,
    b: &[f64],
    thresholds: &[f64],
    max_it: usize,
) -> Vec<Option<usize>> {
    let n = b.len();
    let nb = norm(b);
    let mut first = vec![None; thresholds.len()];
    let mut r = b.to_vec();
    let mut z = vec![0.0; n];
    m.apply(&r, &mut z);
    let mut p = z.clone();
    let mut ap = vec![0.0; n];
    let mut rz: f64 = r.iter().zip(&z).map(|(x, y)| x * y).sum();
    for it in 1..=max_it {
        a.apply(&p, &mut ap);
        let step = rz / p.iter().zip(&ap).map(|(x, y)| x * y).sum::<f64>();
        for (ri, ai) in r.iter_mut().zip(&ap) {
            *ri -= step * ai;
        }
        let rel = norm(&r) / nb;
        for (slot, &th) in first.iter_mut().zip(thresholds) {
            if slot.is_none() && rel <= th {
                *slot = Some(it);
            }
        }
        if first.iter().all(Option::is_some) {
            break;
        }
        m.apply(&r, &mut z);
        let rz_new: f64 = r.iter().zip(&z).map(|(x, y)| x * y).sum();
        for (pi, zi) in p.iter_mut().zip(&z) {
            *pi = zi + rz_new / rz * *pi;
        }
        rz = rz_new;
    }
    first
}

/// One preconditioner measured: the V-cycle of the system, the screened Poisson one, or (for
/// `laplacian-natural`) its triangular variant and the Schur complement one.
struct Variant<'a> {
    precond: &'a dyn Preconditioner,
    /// The triangular variant for `laplacian-natural`.
    natural: bool,
    /// The Schur complement preconditioner, whose inner iterations are reported.
    schur: Option<&'a NaturalSchur>,
    levels: usize,
    level_sizes: Vec<usize>,
    setup_s: f64,
    memory: usize,
}

fn domain(n: usize) -> Result<GridDomain, GlattError> {
    let h = 1.0 / (n - 1) as f64;
    GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
    })
}

/// The data `f = sin(6x) cos(4y) + noise`: `gaussian` (default) draws the noise from a normal
/// distribution with standard deviation 0.3 (splitmix64 and Box-Muller, seeded), as the
/// prototypes of `solver-evidence.md` do (`0.3 * standard_normal`); `hashed` is the earlier
/// `0.3 * ((i * 2654435761 mod 1000) / 1000 - 0.5)`, periodic in the unknown's index.
fn data(g: &GridDomain, noise: &str) -> Vec<f64> {
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut uniform = move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    g.positions()
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let e = if noise == "hashed" {
                ((i.wrapping_mul(2_654_435_761)) % 1000) as f64 / 1000.0 - 0.5
            } else {
                let (u1, u2) = (uniform(), uniform());
                (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
            };
            (6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.3 * e
        })
        .collect()
}

fn lambda_max(a: &CsrMatrix) -> f64 {
    let n = a.nrows();
    let mut v: Vec<f64> = (0..n).map(|i| 1.0 + ((i * 7919) % 13) as f64).collect();
    let mut l = 0.0;
    for _ in 0..30 {
        let nv = norm(&v);
        v.iter_mut().for_each(|x| *x /= nv);
        let w = a.mul_vec(&v);
        l = glatt_core::solver::dot(&v, &w);
        v = w;
    }
    l
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() -> Result<(), GlattError> {
    let args: Vec<String> = std::env::args().collect();
    let sizes: Vec<usize> = arg(&args, "--sizes")
        .unwrap_or_else(|| "128,256,512,1024".into())
        .split(',')
        .filter_map(|s| s.parse().ok())
        .collect();
    let energies: Vec<Energy> = arg(&args, "--energies")
        .unwrap_or_else(|| "hessian,laplacian,laplacian-natural".into())
        .split(',')
        .map(|s| s.parse())
        .collect::<Result<_, _>>()?;
    let direct = !args.iter().any(|a| a == "--no-direct");
    // --no-amd: only the nested dissection factor (faer's default ordering takes 4 GB and half a
    // minute beyond 1024^2).
    let amd = !args.iter().any(|a| a == "--no-amd");
    let max_it: usize = arg(&args, "--max-it").and_then(|s| s.parse().ok()).unwrap_or(60);
    let tol: f64 = 1e-8;
    let sweeps = arg(&args, "--sweeps").unwrap_or_else(|| "fb".into());
    let noise = arg(&args, "--noise").unwrap_or_else(|| "gaussian".into());
    let pre_smoothing: Vec<Sweep> = sweeps
        .chars()
        .map(|c| if c == 'f' { Sweep::Forward } else { Sweep::Backward })
        .collect();
    // --cycle v: V-cycle; w: full W-cycle; default: the library's (W below level 1).
    let defaults = MultigridOptions::default();
    let (coarse_cycles, single_visit_levels) = match arg(&args, "--cycle").as_deref() {
        Some("v") => (1, 0),
        Some("w") => (2, 0),
        _ => (defaults.coarse_cycles, defaults.single_visit_levels),
    };
    let options = MultigridOptions {
        pre_smoothing,
        coarse_cycles,
        single_visit_levels,
        smoothing_blocks: arg(&args, "--blocks")
            .map_or(Ok(defaults.smoothing_blocks), |v| v.parse())
            .map_err(|e| GlattError::InvalidInput(format!("--blocks: {e}")))?,
        ..defaults
    };
    let alpha = 1e-3;
    for &energy in &energies {
        for &n in &sizes {
            let g = domain(n)?;
            let q = g.energy_matrix(energy)?;
            let m = CsrMatrix::from_diagonal(&g.mass_diagonal());
            let a = q.add_scaled(alpha, &m, 1.0 - alpha)?;
            let f = data(&g, &noise);
            let b: Vec<f64> = f
                .iter()
                .zip(g.mass_diagonal())
                .map(|(fi, mi)| (1.0 - alpha) * mi * fi)
                .collect();
            let nodes = g.nodes();
            let mut line = format!(
                "{{\"kind\":\"smoothing\",\"energy\":\"{energy}\",\"n\":{n},\"unknowns\":{},\"alpha\":{alpha},\"sweeps\":\"{sweeps}\",\"noise\":\"{noise}\",\"coarse_cycles\":{coarse_cycles},\"single_visit_levels\":{single_visit_levels}",
                a.nrows()
            );
            // Direct first: its residual is what an f64 factorisation attains here.
            let mut direct_u = None;
            let mut direct_res = 0.0f64;
            if direct {
                // faer's default ordering (approximate minimum degree), then the geometric nested
                // dissection glatt's grid problems use (`glatt_core::ordering`).
                if amd {
                    let factor_nnz = DirectSolver::factor_nonzeros(&a)?;
                    let t = Instant::now();
                    let mut d = DirectSolver::analyze(&a)?;
                    d.factorize(&a)?;
                    let factor_s = t.elapsed().as_secs_f64();
                    let t = Instant::now();
                    // tol 1: report whatever residual the factor (with refinement) reaches.
                    let (u, steps, rel) = d.solve(&a, &b, 1.0)?;
                    let dsolve_s = t.elapsed().as_secs_f64();
                    drop(d);
                    line += &format!(
                        ",\"direct_factor_s\":{factor_s:.4},\"direct_solve_s\":{dsolve_s:.4},\"direct_refinement_steps\":{steps},\
                         \"direct_residual\":{rel:.3e},\"direct_factor_nnz\":{factor_nnz},\"direct_factor_bytes\":{}",
                        factor_nnz * 8
                    );
                    direct_u = Some(u);
                    direct_res = rel;
                }
                let t = Instant::now();
                let perm = nested_dissection(&a, &grid_positions(nodes))?;
                let order_s = t.elapsed().as_secs_f64();
                let t = Instant::now();
                let mut d = DirectSolver::analyze_ordered(&a, &perm)?;
                d.factorize(&a)?;
                let nd_factor_s = t.elapsed().as_secs_f64();
                let t = Instant::now();
                let (nd_u, nd_steps, nd_rel) = d.solve(&a, &b, 1.0)?;
                let nd_solve_s = t.elapsed().as_secs_f64();
                line += &format!(
                    ",\"nd_order_s\":{order_s:.4},\"nd_factor_s\":{nd_factor_s:.4},\"nd_solve_s\":{nd_solve_s:.4},\
                     \"nd_refinement_steps\":{nd_steps},\"nd_residual\":{nd_rel:.3e},\"nd_factor_nnz\":{},\"nd_factor_bytes\":{}",
                    d.nonzeros(),
                    d.nonzeros() * 8
                );
                if direct_u.is_none() {
                    direct_u = Some(nd_u);
                    direct_res = nd_rel;
                }
            }
            // The V-cycle of the system itself for every energy; for `laplacian` also the screened
            // Poisson preconditioner (two V-cycles of sqrt(1 - alpha) M - sqrt(alpha) K), for
            // `laplacian-natural` its triangular variant and the Schur complement preconditioner.
            let mg = GridMultigrid::new(n, n, nodes, &a, &options)?;
            let mg_precond = mg.preconditioner(&a);
            let mut variants: Vec<Variant<'_>> = vec![Variant {
                precond: &mg_precond,
                levels: mg.num_levels(),
                natural: false,
                schur: None,
                level_sizes: mg.level_sizes(),
                setup_s: mg.setup_seconds(),
                memory: mg.memory_bytes(),
            }];
            let k = g
                .laplacian()
                .ok_or_else(|| GlattError::InvalidInput("no Laplacian".into()))??;
            let layout = ScreenedLayout::Grid {
                rows: n,
                cols: n,
                nodes,
            };
            let screened = match energy {
                Energy::Laplacian => Some(ScreenedPoisson::new(&k, &g.mass_diagonal(), alpha, &layout)?),
                Energy::LaplacianNatural => Some(ScreenedPoisson::natural(
                    &k,
                    &g.mass_diagonal(),
                    &g.laplacian_interior(),
                    alpha,
                    &layout,
                )?),
                Energy::Hessian => None,
            };
            if let Some(sp) = &screened {
                variants.push(Variant {
                    precond: sp,
                    levels: sp.levels(),
                    natural: sp.is_natural(),
                    schur: None,
                    level_sizes: sp.grid_multigrid().map_or_else(Vec::new, |m| m.level_sizes()),
                    setup_s: sp.setup_seconds(),
                    memory: sp.memory_bytes(),
                });
            }
            let schur = match energy {
                Energy::LaplacianNatural => Some(NaturalSchur::new(
                    &k,
                    &g.mass_diagonal(),
                    &g.laplacian_interior(),
                    alpha,
                    &layout,
                )?),
                _ => None,
            };
            if let Some(sc) = &schur {
                variants.push(Variant {
                    precond: sc,
                    levels: sc.levels(),
                    natural: false,
                    schur: Some(sc),
                    level_sizes: Vec::new(),
                    setup_s: sc.setup_seconds(),
                    memory: sc.memory_bytes(),
                });
            }
            for v in &variants {
                let mut line = line.clone();
                let name = if v.natural {
                    format!("{} (triangular)", v.precond.name())
                } else {
                    v.precond.name().to_string()
                };
                line += &format!(",\"preconditioner\":\"{name}\"");
                // Target: 1e-8, or the direct solve's residual where 1e-8 is below what f64 attains.
                let target = tol.max(direct_res);
                let mut x = vec![0.0; a.nrows()];
                let t = Instant::now();
                let res = pcg(&a, v.precond, &b, &mut x, target, max_it, &mut |_| true);
                let solve_s = t.elapsed().as_secs_f64();
                if let Some(sc) = v.schur {
                    line += &format!(",\"inner_iterations\":{}", sc.take_inner_iterations());
                }
                // First iteration at which the recursive residual of a plain PCG run (same
                // preconditioner, no restarts) fell below 1e-5 .. 1e-8 of ||b||: how fast the
                // preconditioner converges, also below the attainable residual where the true
                // residual (`residual_reached` of the solve above) stalls.
                let thresholds = [1e-5, 1e-6, 1e-7, 1e-8];
                // (The Schur complement preconditioner's outer PCG needs a few iterations, each an
                // inner solve: 10 at most.)
                let history_it = if v.schur.is_some() { max_it.min(10) } else { max_it };
                let first_below = recursive_history(&a, v.precond, &b, &thresholds, history_it);
                let below: Vec<String> = thresholds
                    .iter()
                    .zip(&first_below)
                    .map(|(th, it)| format!("\"{th:e}\":{}", it.map_or("null".to_string(), |i| i.to_string())))
                    .collect();
                line += &format!(",\"recursive_first_below\":{{{}}}", below.join(","));
                let (iters, converged) = match &res {
                    Ok(info) => (info.iterations, true),
                    Err(GlattError::NotConverged { iterations, .. }) => (*iterations, false),
                    Err(e) => return Err(e.clone()),
                };
                let reached = relative_residual(&a, &x, &b);
                let attainable = f64::EPSILON * lambda_max(&a) * norm(&x) / norm(&b);
                line += &format!(
                    ",\"levels\":{},\"level_sizes\":{:?},\"mg_target\":{target:.3e},\"converged\":{converged},\
                     \"iterations\":{iters},\"residual_reached\":{reached:.3e},\"attainable_estimate\":{attainable:.3e},\
                     \"mg_setup_s\":{:.4},\"mg_solve_s\":{solve_s:.4},\"mg_total_s\":{:.4},\"mg_memory_bytes\":{},\"system_bytes\":{}",
                    v.levels,
                    v.level_sizes,
                    v.setup_s,
                    v.setup_s + solve_s,
                    v.memory,
                    a.memory_bytes()
                );
                if let Some(u) = &direct_u {
                    let diff = u.iter().zip(&x).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max)
                        / u.iter().fold(0.0f64, |s, v| s.max(v.abs()));
                    line += &format!(",\"max_rel_diff_mg_vs_direct\":{diff:.3e}");
                }
                println!("{line}}}");
            }
        }
    }
    // Interactive figure: 256^2, first solve, then alpha changes (numeric rebuild + warm start),
    // through the problem API with the multigrid solver.
    for &energy in &energies {
        let g = domain(256)?;
        let f = data(&g, &noise);
        let mut p = SmoothingProblem::new(&g, energy)?;
        let opts = SolveOptions {
            solver: SolverKind::Multigrid,
            ..Default::default()
        };
        let t = Instant::now();
        let first = match p.solve(1e-3, std::slice::from_ref(&f), &opts, &mut |_| true) {
            Ok(s) => s,
            Err(e) => {
                println!("{{\"kind\":\"interactive\",\"energy\":\"{energy}\",\"alpha\":0.001,\"error\":\"{e}\"}}");
                continue;
            }
        };
        let first_s = t.elapsed().as_secs_f64();
        for new_alpha in [1.2e-3, 2e-3, 5e-4] {
            let t = Instant::now();
            let s = match p.solve(new_alpha, std::slice::from_ref(&f), &opts, &mut |_| true) {
                Ok(s) => s,
                Err(e) => {
                    println!(
                        "{{\"kind\":\"interactive\",\"energy\":\"{energy}\",\"alpha\":{new_alpha},\"error\":\"{e}\"}}"
                    );
                    continue;
                }
            };
            let wall = t.elapsed().as_secs_f64();
            println!(
                "{{\"kind\":\"interactive\",\"energy\":\"{energy}\",\"n\":256,\"first_solve_wall_s\":{first_s:.4},\
                 \"first_iterations\":{},\"alpha\":{new_alpha},\"resolve_wall_s\":{wall:.4},\"iterations\":{},\
                 \"residual\":{:.3e},\"setup_s\":{:.4},\"solve_s\":{:.4},\"levels\":{},\"preconditioner\":\"{}\",\
                 \"inner_iterations\":{}}}",
                first.stats.iterations,
                s.stats.iterations,
                s.stats.relative_residual,
                s.stats.setup_seconds,
                s.stats.solve_seconds,
                s.stats.levels.map_or("null".to_string(), |l| l.to_string()),
                s.stats.preconditioner,
                s.stats.inner_iterations.map_or("null".to_string(), |k| k.to_string())
            );
        }
    }
    Ok(())
}
