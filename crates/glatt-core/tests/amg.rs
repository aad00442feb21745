//! Smoothed-aggregation AMG on the mesh smoothing systems `alpha Q + (1 - alpha) M`.

mod mesh_common;

use glatt_core::amg::{affine_near_null_space, amg_trial, AggregationAmg, AmgOptions, AmgSmoother, TrialOptions};
use glatt_core::solver::{dot, pcg, relative_residual};
use glatt_core::{CsrMatrix, DirectSolver, Discretization, Energy, Preconditioner, TriMesh};

fn system(mesh: &TriMesh, energy: Energy, alpha: f64) -> (CsrMatrix, Vec<f64>) {
    let q = mesh.energy_matrix(energy).expect("energy");
    let m = mesh.mass_diagonal();
    let a = q
        .scaled(alpha)
        .add_scaled(1.0, &CsrMatrix::from_diagonal(&m), 1.0 - alpha)
        .expect("same shape");
    let b = mesh
        .positions()
        .iter()
        .zip(&m)
        .enumerate()
        .map(|(i, (p, mi))| (1.0 - alpha) * mi * (0.5 * p[1] + p[1] * p[1] + 0.3 * ((i * 7919) % 13) as f64))
        .collect();
    (a, b)
}

fn pseudo_random(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        })
        .collect()
}

fn apply(p: &dyn Preconditioner, r: &[f64]) -> Vec<f64> {
    let mut z = vec![0.0; r.len()];
    p.apply(r, &mut z);
    z
}

fn bump() -> TriMesh {
    let mesh = mesh_common::load("bump-domain.obj");
    assert!(mesh.is_planar());
    assert_eq!(mesh.positions().len(), mesh.num_unknowns());
    mesh
}

#[test]
fn v_cycle_is_symmetric_and_positive() {
    let mesh = bump();
    let (a, _) = system(&mesh, Energy::Hessian, 1e-2);
    let near_null = affine_near_null_space(mesh.positions(), true);
    for smoother in [
        AmgSmoother::SymmetricGaussSeidel { sweeps: 2 },
        AmgSmoother::Chebyshev { degree: 3 },
    ] {
        let options = AmgOptions {
            smoother,
            ..AmgOptions::default()
        };
        let amg = AggregationAmg::new(&a, &near_null, &options).expect("set-up");
        assert!(amg.levels() >= 3, "levels {:?}", amg.level_sizes());
        assert_eq!(amg.prolongators().len(), amg.levels() - 1);
        assert_eq!(amg.level_matrices().len(), amg.levels());
        for seed in 1..4 {
            let x = pseudo_random(a.nrows(), seed);
            let y = pseudo_random(a.nrows(), seed + 100);
            let (px, py) = (apply(&amg, &x), apply(&amg, &y));
            let (xpy, ypx) = (dot(&x, &py), dot(&y, &px));
            let scale = (dot(&x, &px) * dot(&y, &py)).sqrt();
            assert!(
                (xpy - ypx).abs() <= 1e-10 * scale,
                "{smoother:?}: x^T B y = {xpy}, y^T B x = {ypx}"
            );
            assert!(dot(&x, &px) > 0.0, "{smoother:?}: not positive");
        }
    }
}

#[test]
fn amg_pcg_on_bump_domain_matches_direct() {
    let mesh = bump();
    let (a, b) = system(&mesh, Energy::Hessian, 1e-2);
    let amg = AggregationAmg::new(
        &a,
        &affine_near_null_space(mesh.positions(), true),
        &AmgOptions::default(),
    )
    .expect("set-up");
    let mut x = vec![0.0; a.nrows()];
    let info = pcg(&a, &amg, &b, &mut x, 1e-8, 1000, &mut |_| true).expect("converges");
    eprintln!("bump-domain hessian alpha 1e-2: {} iterations", info.iterations);
    // Measured: 33 iterations (amg_bench, alpha 1e-2); Jacobi needs about 3300.
    assert!(info.iterations <= 40, "{} iterations", info.iterations);
    assert!(relative_residual(&a, &x, &b) <= 1e-8);
    assert!(
        amg.operator_complexity() < 4.0,
        "complexity {}",
        amg.operator_complexity()
    );
    let mut direct = DirectSolver::analyze(&a).expect("analysis");
    direct.factorize(&a).expect("factor");
    let (u, _, _) = direct.solve(&a, &b, 1e-10).expect("direct");
    let diff = x.iter().zip(&u).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt();
    let nu = dot(&u, &u).sqrt();
    assert!(diff <= 1e-7 * nu, "relative difference {}", diff / nu);
}

#[test]
fn affine_near_null_space_beats_constants() {
    let mesh = bump();
    let (a, b) = system(&mesh, Energy::Hessian, 1e-2);
    let affine = affine_near_null_space(mesh.positions(), true);
    assert_eq!(affine.len(), 3);
    let count = |near_null: &[Vec<f64>]| {
        let amg = AggregationAmg::new(&a, near_null, &AmgOptions::default()).expect("set-up");
        let mut x = vec![0.0; a.nrows()];
        pcg(&a, &amg, &b, &mut x, 1e-8, 3000, &mut |_| true)
            .expect("converges")
            .iterations
    };
    let with_affine = count(&affine);
    let constants_only = count(&affine[..1]);
    eprintln!("bump-domain hessian alpha 1e-2: affine {with_affine}, constants only {constants_only} iterations");
    assert!(
        constants_only >= 3 * with_affine,
        "constants only {constants_only}, affine {with_affine}"
    );
}

#[test]
fn rebuild_for_new_alpha_matches_the_fresh_hierarchy_quality() {
    let mesh = bump();
    let near_null = affine_near_null_space(mesh.positions(), true);
    let (a1, _) = system(&mesh, Energy::Hessian, 1e-4);
    let (a2, b2) = system(&mesh, Energy::Hessian, 1e-2);
    let mut amg = AggregationAmg::new(&a1, &near_null, &AmgOptions::default()).expect("set-up");
    amg.rebuild(&a2).expect("rebuild");
    let fresh = AggregationAmg::new(&a2, &near_null, &AmgOptions::default()).expect("set-up");
    let solve = |p: &AggregationAmg| {
        let mut x = vec![0.0; a2.nrows()];
        let info = pcg(&a2, p, &b2, &mut x, 1e-8, 1000, &mut |_| true).expect("converges");
        assert!(relative_residual(&a2, &x, &b2) <= 1e-8);
        info.iterations
    };
    let (rebuilt, new) = (solve(&amg), solve(&fresh));
    eprintln!("alpha 1e-4 -> 1e-2: rebuilt {rebuilt}, fresh {new} iterations");
    assert!(rebuilt <= new + new / 2, "rebuilt {rebuilt}, fresh {new}");
    // A matrix of another pattern is refused.
    assert!(amg.rebuild(&CsrMatrix::identity(a2.nrows())).is_err());
}

#[test]
fn trial_recommends_amg_on_bump_domain() {
    let mesh = bump();
    let (a, b) = system(&mesh, Energy::Hessian, 1e-2);
    let amg = AggregationAmg::new(
        &a,
        &affine_near_null_space(mesh.positions(), true),
        &AmgOptions::default(),
    )
    .expect("set-up");
    let verdict = amg_trial(&a, &amg, &b, 1e-8, &TrialOptions::default()).expect("trial");
    eprintln!("{verdict:?}");
    assert!(verdict.recommended, "{verdict:?}");
    assert!(verdict.predicted_iterations <= 60.0, "{verdict:?}");
    // With a threshold below what the system needs, the verdict flips.
    let strict = TrialOptions {
        max_predicted_iterations: 10.0,
        ..TrialOptions::default()
    };
    assert!(!amg_trial(&a, &amg, &b, 1e-8, &strict).expect("trial").recommended);
    let dense = TrialOptions {
        max_operator_complexity: 1.5,
        ..TrialOptions::default()
    };
    let refused = amg_trial(&a, &amg, &b, 1e-8, &dense).expect("trial");
    assert!(!refused.recommended && refused.iterations == 0, "{refused:?}");
}

#[test]
fn surface_near_null_space_has_four_vectors_spanning_affine_functions() {
    let p = [[1.0, 2.0, 3.0], [4.0, -1.0, 0.5], [0.0, 0.0, 7.0]];
    let b = affine_near_null_space(&p, false);
    assert_eq!(b.len(), 4);
    assert!(b[0].iter().all(|&v| v == 1.0));
    // Column d is an affine function of coordinate d: differences scale by one common factor.
    for d in 0..3 {
        let s = (b[d + 1][1] - b[d + 1][0]) / (p[1][d] - p[0][d]);
        let t = (b[d + 1][2] - b[d + 1][0]) / (p[2][d] - p[0][d]);
        assert!((s - t).abs() < 1e-14 && s > 0.0);
    }
    assert!(AggregationAmg::new(&CsrMatrix::identity(3), &[], &AmgOptions::default()).is_err());
}
