//! `SolverKind::Multigrid` on meshes: the problems use aggregation AMG-PCG and agree with the
//! direct solver.

mod mesh_common;

use glatt_core::problem::{InterpolationProblem, SmoothingProblem};
use glatt_core::schur::NaturalSchur;
use glatt_core::screened::ScreenedPoisson;
use glatt_core::{Energy, SolveOptions, SolverKind};

fn opts(solver: SolverKind) -> SolveOptions {
    SolveOptions {
        solver,
        tol: 1e-10,
        ..SolveOptions::default()
    }
}

#[test]
fn mesh_smoothing_with_amg_matches_direct_and_rebuilds_for_a_new_alpha() {
    let mesh = mesh_common::load("bump-domain.obj");
    let f: Vec<f64> = mesh
        .positions()
        .iter()
        .map(|p| (4.0 * p[0]).sin() + p[1] * p[1])
        .collect();
    let mut p = SmoothingProblem::new(&mesh, Energy::Hessian).expect("set up");
    let mut direct = SmoothingProblem::new(&mesh, Energy::Hessian).expect("set up");
    for alpha in [1e-2, 1e-4] {
        let a = p
            .solve(
                alpha,
                std::slice::from_ref(&f),
                &opts(SolverKind::Multigrid),
                &mut |_| true,
            )
            .expect("amg-pcg converges");
        assert_eq!(a.stats.preconditioner, "amg");
        assert!(a.stats.levels.is_some_and(|l| l >= 2), "{:?}", a.stats.levels);
        assert!(a.stats.iterations <= 60, "{} iterations", a.stats.iterations);
        assert!(a.stats.relative_residual <= 1e-10);
        let d = direct
            .solve(alpha, std::slice::from_ref(&f), &opts(SolverKind::Direct), &mut |_| {
                true
            })
            .expect("direct");
        let err = mesh_common::rel_l2(&a.values[0], &d.values[0]);
        assert!(err < 1e-8, "alpha {alpha}: {err}");
    }
}

/// `laplacian` on meshes: PCG with two AMG V-cycles of `sqrt(1 - alpha) M - sqrt(alpha) L`;
/// `laplacian-natural`: the Schur complement preconditioner (AMG of the system: 445 iterations on
/// bump), whose outer PCG needs 1-2 iterations (each an inner AMG-PCG solve, 25-71 in all).
#[test]
fn mesh_laplacian_smoothing_uses_the_screened_poisson_preconditioner() {
    for (name, energy, max_it) in [
        ("bump-domain.obj", Energy::Laplacian, 30),
        ("face.obj", Energy::Laplacian, 30),
        ("bump-domain.obj", Energy::LaplacianNatural, 3),
        ("face.obj", Energy::LaplacianNatural, 3),
    ] {
        let mesh = mesh_common::load(name);
        let f: Vec<f64> = mesh
            .positions()
            .iter()
            .map(|p| (4.0 * p[0]).sin() + p[1] * p[1])
            .collect();
        let mut p = SmoothingProblem::new(&mesh, energy).expect("set up");
        let mut direct = SmoothingProblem::new(&mesh, energy).expect("set up");
        for alpha in [1e-2, 1e-4] {
            let a = p
                .solve(
                    alpha,
                    std::slice::from_ref(&f),
                    &opts(SolverKind::Multigrid),
                    &mut |_| true,
                )
                .expect("screened Poisson PCG converges");
            if energy == Energy::LaplacianNatural {
                assert_eq!(a.stats.preconditioner, NaturalSchur::NAME);
                let inner = a.stats.inner_iterations.expect("inner iterations reported");
                assert!(
                    inner <= 60 * a.stats.iterations,
                    "{name} alpha {alpha}: {inner} inner iterations"
                );
            } else {
                assert_eq!(a.stats.preconditioner, ScreenedPoisson::NAME);
                assert_eq!(a.stats.inner_iterations, None);
            }
            assert!(
                a.stats.iterations <= max_it,
                "{name} {energy} alpha {alpha}: {} iterations",
                a.stats.iterations
            );
            assert!(a.stats.relative_residual <= 1e-10);
            let d = direct
                .solve(alpha, std::slice::from_ref(&f), &opts(SolverKind::Direct), &mut |_| {
                    true
                })
                .expect("direct");
            let err = mesh_common::rel_l2(&a.values[0], &d.values[0]);
            assert!(err < 1e-8, "{name} {energy} alpha {alpha}: {err}");
        }
    }
}

#[test]
fn mesh_interpolation_with_amg_matches_direct() {
    let mesh = mesh_common::load("bump-domain.obj");
    let boundary = mesh.boundary_vertices();
    let g: Vec<f64> = boundary.iter().map(|&v| mesh.positions()[v][0].powi(2)).collect();
    let mut p = InterpolationProblem::new(&mesh, Energy::Laplacian, &boundary).expect("well posed");
    let a = p
        .solve(std::slice::from_ref(&g), &opts(SolverKind::Multigrid), &mut |_| true)
        .expect("amg-pcg converges");
    assert_eq!(a.stats.preconditioner, "amg");
    let d = p
        .solve(std::slice::from_ref(&g), &opts(SolverKind::Direct), &mut |_| true)
        .expect("direct");
    let err = mesh_common::rel_l2(&a.values[0], &d.values[0]);
    assert!(err < 1e-8, "{err}");
}
