//! Smoothed-aggregation AMG (with the affine near-null space) against the faer direct solver on
//! the smoothing systems `(alpha Q + (1 - alpha) M) u = (1 - alpha) M f` of the test meshes.
//!
//! Prints one JSON line per (mesh, energy, alpha, preconditioner): iterations of PCG to a relative
//! residual of 1e-8 (f64, true residual), AMG set-up / numeric-rebuild / solve seconds, levels,
//! operator complexity, the quick-trial verdict of [`glatt_core::amg::amg_trial`], and the direct
//! solve (analyze + factorize + solve) seconds of the same system in the same run.
//!
//! Usage: `cargo run -p glatt-core --release --example amg_bench [-- MESH... [--smoother sgs|cheb]
//! [--near-null affine|constant] [--energy NAME] [--alpha A]]`; default meshes
//! `bump-domain.obj face.obj beetle.off`, all three energies, alpha 1e-6, 1e-4, 1e-2.
//! The environment variables `AMG_THETA`, `AMG_CTHETA`, `AMG_COARSE`, `AMG_SWEEPS`, `AMG_OMEGA`,
//! `AMG_POWER` override the corresponding [`AmgOptions`] (defaults otherwise) for experiments.

#[path = "../tests/mesh_common/mod.rs"]
mod mesh_common;

use glatt_core::amg::{affine_near_null_space, amg_trial, AggregationAmg, AmgOptions, AmgSmoother, TrialOptions};
use glatt_core::screened::{ScreenedLayout, ScreenedPoisson};
use glatt_core::solver::{pcg, relative_residual};
use glatt_core::{CsrMatrix, DirectSolver, Discretization, Energy};
use std::time::Instant;

/// Iterations and whether PCG met the tolerance (`NotConverged` is a result here, other
/// errors end the benchmark).
fn outcome(res: &Result<glatt_core::solver::CgInfo, glatt_core::GlattError>) -> (usize, bool) {
    match res {
        Ok(info) => (info.iterations, true),
        Err(glatt_core::GlattError::NotConverged { iterations, .. }) => (*iterations, false),
        Err(e) => panic!("pcg failed: {e}"),
    }
}

/// The smoothing system of the prototype (`mesh_precond.py`): data `z = z + y/2 + y^2 + z^3` plus
/// 20% uniform noise (deterministic generator here).
fn system(mesh: &glatt_core::TriMesh, q: &CsrMatrix, alpha: f64) -> (CsrMatrix, Vec<f64>) {
    let m = mesh.mass_diagonal();
    let a = q
        .scaled(alpha)
        .add_scaled(1.0, &CsrMatrix::from_diagonal(&m), 1.0 - alpha)
        .expect("same shape");
    let z: Vec<f64> = mesh
        .positions()
        .iter()
        .map(|p| p[2] + 0.5 * p[1] + p[1] * p[1] + p[2].powi(3))
        .collect();
    let (lo, hi) = z
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
    let mut s: u64 = 5;
    let b = z
        .iter()
        .zip(&m)
        .map(|(zi, mi)| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let u = (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
            (1.0 - alpha) * mi * (zi + 0.2 * (hi - lo) * u)
        })
        .collect();
    (a, b)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut meshes = Vec::new();
    let mut smoother = AmgSmoother::SymmetricGaussSeidel { sweeps: 2 };
    let mut constant_only = false;
    let mut energies = Energy::ALL.to_vec();
    let mut alphas = vec![1e-6, 1e-4, 1e-2];
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--smoother" => {
                smoother = match it.next().map(String::as_str) {
                    Some("cheb") => AmgSmoother::Chebyshev { degree: 3 },
                    _ => AmgSmoother::SymmetricGaussSeidel { sweeps: 2 },
                }
            }
            "--near-null" => constant_only = it.next().map(String::as_str) == Some("constant"),
            "--energy" => energies = vec![it.next().expect("energy name").parse().expect("energy")],
            "--alpha" => alphas = vec![it.next().expect("alpha").parse().expect("number")],
            other => meshes.push(other.to_string()),
        }
    }
    if meshes.is_empty() {
        meshes = vec!["bump-domain.obj".into(), "face.obj".into(), "beetle.off".into()];
    }
    let env = |k: &str, d: f64| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
    if let AmgSmoother::SymmetricGaussSeidel { sweeps } = &mut smoother {
        *sweeps = env("AMG_SWEEPS", 2.0) as usize;
    }
    let options = AmgOptions {
        smoother,
        power_iterations: env("AMG_POWER", 30.0) as usize,
        prolongator_omega: env("AMG_OMEGA", 4.0 / 3.0),
        strength_theta: env("AMG_THETA", 0.2),
        coarse_strength_theta: env("AMG_CTHETA", 0.3),
        max_coarse: env("AMG_COARSE", 300.0) as usize,
        ..AmgOptions::default()
    };
    let tol = 1e-8;
    for name in &meshes {
        let mesh = mesh_common::load(name);
        let mut near_null = affine_near_null_space(mesh.positions(), mesh.is_planar());
        if constant_only {
            near_null.truncate(1);
        }
        for &energy in &energies {
            let q = mesh.energy_matrix(energy).expect("energy matrix");
            for &alpha in &alphas {
                let (a, b) = system(&mesh, &q, alpha);
                // Direct solve of the same system.
                let t0 = Instant::now();
                let mut direct = DirectSolver::analyze(&a).expect("analysis");
                direct.factorize(&a).expect("factorisation");
                // The factor does not always reach 1e-8 (beetle: 1.3e-8 at alpha 1e-4, 1.4e-6 at
                // 1e-2 after refinement), so tol 1: report the residual reached.
                let (u_direct, _, direct_res) = direct.solve(&a, &b, 1.0).expect("direct solve");
                let direct_s = t0.elapsed().as_secs_f64();
                // AMG set-up, numeric rebuild (what a new alpha costs), PCG solve.
                let t0 = Instant::now();
                let mut amg = AggregationAmg::new(&a, &near_null, &options).expect("AMG set-up");
                let setup_s = t0.elapsed().as_secs_f64();
                let t0 = Instant::now();
                amg.rebuild(&a).expect("AMG rebuild");
                let rebuild_s = t0.elapsed().as_secs_f64();
                let t0 = Instant::now();
                let trial = amg_trial(&a, &amg, &b, tol, &TrialOptions::default()).expect("trial");
                let trial_s = t0.elapsed().as_secs_f64();
                let mut x = vec![0.0; a.nrows()];
                let t0 = Instant::now();
                let res = pcg(&a, &amg, &b, &mut x, tol, 1000, &mut |_| true);
                let solve_s = t0.elapsed().as_secs_f64();
                let (iters, converged) = outcome(&res);
                let rel = relative_residual(&a, &x, &b);
                let diff = x
                    .iter()
                    .zip(&u_direct)
                    .map(|(p, q)| (p - q).powi(2))
                    .sum::<f64>()
                    .sqrt()
                    / u_direct.iter().map(|v| v * v).sum::<f64>().sqrt();
                println!(
                    "{{\"mesh\":\"{name}\",\"n\":{},\"energy\":\"{energy}\",\"alpha\":{alpha:e},\"preconditioner\":\"amg\",\"near_null\":\"{}\",\
                     \"smoother\":\"{:?}\",\"iterations\":{iters},\"converged\":{converged},\"residual\":{rel:.2e},\
                     \"rel_diff_direct\":{diff:.2e},\"levels\":{},\"sizes\":{:?},\"operator_complexity\":{:.3},\
                     \"setup_s\":{setup_s:.4},\"rebuild_s\":{rebuild_s:.4},\"solve_s\":{solve_s:.4},\
                     \"trial_predicted\":{},\"trial_recommends_amg\":{},\"trial_s\":{trial_s:.4},\
                     \"direct_s\":{direct_s:.4},\"direct_residual\":{direct_res:.2e}}}",
                    a.nrows(),
                    if constant_only { "constant" } else { "affine" },
                    options.smoother,
                    amg.levels(),
                    amg.level_sizes(),
                    amg.operator_complexity(),
                    if trial.predicted_iterations.is_finite() {
                        format!("{:.1}", trial.predicted_iterations)
                    } else {
                        "null".to_string()
                    },
                    trial.recommended,
                );
                if energy != Energy::Hessian {
                    // The screened Poisson preconditioner: two AMG V-cycles of
                    // sqrt(1 - alpha) M - sqrt(alpha) L per iteration (glatt_core::screened).
                    let l = mesh.cotmatrix().expect("cotangent Laplacian");
                    let t0 = Instant::now();
                    let layout = ScreenedLayout::Mesh { near_null: &near_null };
                    let sp = if energy == Energy::Laplacian {
                        ScreenedPoisson::new(&l, &mesh.mass_diagonal(), alpha, &layout)
                    } else {
                        let interior = mesh.interior_vertices();
                        ScreenedPoisson::natural(&l, &mesh.mass_diagonal(), &interior, alpha, &layout)
                    }
                    .expect("set-up");
                    let setup_s = t0.elapsed().as_secs_f64();
                    let mut x = vec![0.0; a.nrows()];
                    let t0 = Instant::now();
                    let res = pcg(&a, &sp, &b, &mut x, tol, 1000, &mut |_| true);
                    let solve_s = t0.elapsed().as_secs_f64();
                    let (iters, converged) = outcome(&res);
                    println!(
                        "{{\"mesh\":\"{name}\",\"n\":{},\"energy\":\"{energy}\",\"alpha\":{alpha:e},\
                         \"preconditioner\":\"{}\",\"iterations\":{iters},\"converged\":{converged},\
                         \"residual\":{:.2e},\"levels\":{},\"setup_s\":{setup_s:.4},\"solve_s\":{solve_s:.4},\
                         \"direct_s\":{direct_s:.4}}}",
                        a.nrows(),
                        ScreenedPoisson::NAME,
                        relative_residual(&a, &x, &b),
                        sp.levels(),
                    );
                }
            }
        }
    }
}
