//! GPU solves against the CPU direct solver and the reference solutions: grids (matrix-free) and
//! meshes (CSR), smoothing and interpolation, both precisions, to 1e-6 relative in the solution.

mod common;

use common::{context, read_mtx, read_values, rel_l2};
use glatt_core::solver::relative_residual;
use glatt_core::{CsrMatrix, DirectSolver, Energy, GlattError, GridDomain};
use glatt_gpu::{GpuContext, GpuSystem, Precision};

const TOL: f64 = 1e-8;

fn precisions(ctx: &GpuContext) -> Vec<Precision> {
    // F32DoubleSingle: the outer residual in emulated double-single, as on adapters without f64.
    let mut v = vec![Precision::F32Refined, Precision::F32DoubleSingle];
    common::allow_missing_f64(ctx);
    if ctx.has_f64() {
        v.push(Precision::F64);
    }
    v
}

fn direct(a: &CsrMatrix, b: &[f64]) -> Vec<f64> {
    let mut d = DirectSolver::analyze(a).expect("analyze");
    d.factorize(a).expect("factorize");
    d.solve(a, b, 1e-10).expect("direct solve").0
}

/// `alpha Q + (1 - alpha) M` with `M = h^2 I` assembled from an energy matrix.
fn smoothing_matrix(q: &CsrMatrix, alpha: f64, h: f64) -> CsrMatrix {
    q.add_scaled(alpha, &CsrMatrix::identity(q.nrows()), (1.0 - alpha) * h * h)
        .expect("A")
}

fn assembled_grid_energy(d: &GridDomain, e: Energy) -> CsrMatrix {
    let h = d.spacing();
    match e {
        Energy::Hessian => read_mtx("grid24x20.hessian_energy.mtx"),
        _ => {
            let (k, keep) = common::assembled_k(d);
            let w = if e == Energy::Laplacian {
                vec![1.0; keep.len()]
            } else {
                keep
            };
            k.transpose_weighted_product(&w).expect("KtWK").scaled(1.0 / (h * h))
        }
    }
}

fn check_stats(stats: &glatt_core::SolveStats, ctx: &GpuContext, prec: Precision) {
    assert_eq!(stats.backend, "gpu");
    assert_eq!(stats.adapter.as_deref(), Some(ctx.adapter_name()));
    assert_eq!(stats.precision, prec.name());
    assert_eq!(stats.solver, "pcg");
    assert_eq!(stats.preconditioner, "jacobi");
    assert!(stats.relative_residual <= TOL);
    assert!(stats.iterations > 0);
}

#[test]
fn grid_smoothing_matches_reference_and_direct() {
    let Some(ctx) = context() else { return };
    let d = common::grid24x20();
    let h = d.spacing();
    let f = read_values("grid24x20.data.txt");
    let alpha = 1e-3;
    let b: Vec<f64> = f.iter().map(|v| (1.0 - alpha) * h * h * v).collect();
    for e in Energy::ALL {
        let a = smoothing_matrix(&assembled_grid_energy(&d, e), alpha, h);
        let reference = if e == Energy::Hessian {
            read_values("grid24x20.smooth.hessian.alpha0.001.txt")
        } else {
            direct(&a, &b)
        };
        // A second right-hand side solved together with the first.
        let b2: Vec<f64> = b
            .iter()
            .enumerate()
            .map(|(i, v)| v * (1.0 + 0.01 * i as f64) - 1e-4)
            .collect();
        let reference2 = direct(&a, &b2);
        for prec in precisions(&ctx) {
            let sys = GpuSystem::grid_smoothing(&ctx, &d, e, alpha, prec).expect("system");
            let (u, stats) = sys
                .solve(&[b.clone(), b2.clone()], TOL, 200_000, &mut |_| true)
                .expect("converges");
            check_stats(&stats, &ctx, sys.precision());
            assert!(
                relative_residual(&a, &u[0], &b) <= TOL,
                "{e} {prec:?}: assembled residual"
            );
            let err = rel_l2(&u[0], &reference);
            assert!(
                err < 1e-6,
                "{e} {prec:?}: solution differs from the reference by {err:e}"
            );
            let err2 = rel_l2(&u[1], &reference2);
            assert!(err2 < 1e-6, "{e} {prec:?}: second rhs differs by {err2:e}");
        }
    }
}

#[test]
fn update_alpha_gives_the_fresh_system() {
    let Some(ctx) = context() else { return };
    let d = common::grid24x20();
    let h = d.spacing();
    let f = read_values("grid24x20.data.txt");
    let b: Vec<f64> = f.iter().map(|v| 0.9 * h * h * v).collect();
    let a = smoothing_matrix(&assembled_grid_energy(&d, Energy::Hessian), 0.1, h);
    let mut sys = GpuSystem::grid_smoothing(&ctx, &d, Energy::Hessian, 0.5, Precision::Auto).expect("system");
    sys.solve(std::slice::from_ref(&b), TOL, 100_000, &mut |_| true)
        .expect("first");
    sys.update_alpha(0.1).expect("update");
    let (u, _) = sys
        .solve(std::slice::from_ref(&b), TOL, 100_000, &mut |_| true)
        .expect("second");
    assert!(rel_l2(&u[0], &direct(&a, &b)) < 1e-6);
    assert!(sys.update_alpha(1.5).is_err());
}

#[test]
fn grid_interpolation_matches_direct() {
    let Some(ctx) = context() else { return };
    let d = common::grid24x20();
    let n = d.num_unknowns();
    for e in Energy::ALL {
        // Fixed: every 5th unknown (not collinear); for laplacian-natural, whose null space is the
        // harmonic functions, also the whole boundary (Dirichlet values). Values of a smooth function.
        let is_fixed = |k: usize| k % 5 == 0 || (e == Energy::LaplacianNatural && !d.is_laplacian_interior(k));
        let fixed: Vec<usize> = (0..n).filter(|&k| is_fixed(k)).collect();
        let free: Vec<usize> = (0..n).filter(|&k| !is_fixed(k)).collect();
        let g: Vec<f64> = fixed
            .iter()
            .map(|&k| {
                let [x, y] = d.position(k);
                (3.0 * x).sin() + y * y
            })
            .collect();
        let q = assembled_grid_energy(&d, e);
        let qff = q.select(&free, &free).expect("Qff");
        let qfk = q.select(&free, &fixed).expect("Qfk");
        let rhs: Vec<f64> = qfk.mul_vec(&g).iter().map(|v| -v).collect();
        let uf = direct(&qff, &rhs);
        for prec in precisions(&ctx) {
            let sys = GpuSystem::grid_interpolation(&ctx, &d, e, &fixed, prec).expect("system");
            let (u, stats) = sys
                .solve_interpolation(std::slice::from_ref(&g), TOL, 200_000, &mut |_| true)
                .expect("converges");
            check_stats(&stats, &ctx, sys.precision());
            for (i, &k) in fixed.iter().enumerate() {
                assert_eq!(u[0][k], g[i], "fixed value changed");
            }
            let got: Vec<f64> = free.iter().map(|&k| u[0][k]).collect();
            let err = rel_l2(&got, &uf);
            assert!(err < 1e-6, "{e} {prec:?}: interpolation differs by {err:e}");
        }
    }
}

#[test]
fn mesh_smoothing_matches_reference() {
    let Some(ctx) = context() else { return };
    for (stem, energy, file) in [
        ("planexy", "hessian", "hessian_energy"),
        ("grid", "hessian", "hessian_energy"),
        ("grid", "laplacian", "laplacian_energy_neumann"),
        ("grid", "laplacian-natural", "laplacian_energy_natural"),
    ] {
        let q = read_mtx(&format!("{stem}.{file}.mtx"));
        let m = read_mtx(&format!("{stem}.mass_voronoi.mtx"));
        let f = read_values(&format!("{stem}.data.txt"));
        let alpha = 0.01;
        let a = q.add_scaled(alpha, &m, 1.0 - alpha).expect("A");
        let b: Vec<f64> = m.mul_vec(&f).iter().map(|v| (1.0 - alpha) * v).collect();
        let reference = read_values(&format!("{stem}.smooth.{energy}.alpha0.01.txt"));
        for prec in precisions(&ctx) {
            let sys = GpuSystem::from_csr(&ctx, &a, prec).expect("system");
            let (u, stats) = sys
                .solve(std::slice::from_ref(&b), TOL, 100_000, &mut |_| true)
                .expect("converges");
            check_stats(&stats, &ctx, sys.precision());
            let err = rel_l2(&u[0], &reference);
            assert!(
                err < 1e-6,
                "{stem} {energy} {prec:?}: differs from the reference by {err:e}"
            );
        }
    }
}

#[test]
fn mesh_interpolation_matches_direct() {
    let Some(ctx) = context() else { return };
    let q = read_mtx("grid.hessian_energy.mtx");
    let n = q.nrows();
    let fixed: Vec<usize> = (0..n).filter(|k| k % 9 == 0).collect();
    let free: Vec<usize> = (0..n).filter(|k| k % 9 != 0).collect();
    let g: Vec<f64> = fixed.iter().map(|&k| (k as f64 * 0.37).cos()).collect();
    let qff = q.select(&free, &free).expect("Qff");
    let rhs: Vec<f64> = q
        .select(&free, &fixed)
        .expect("Qfk")
        .mul_vec(&g)
        .iter()
        .map(|v| -v)
        .collect();
    let reference = direct(&qff, &rhs);
    for prec in precisions(&ctx) {
        let sys = GpuSystem::from_csr(&ctx, &qff, prec).expect("system");
        let (u, _) = sys
            .solve(std::slice::from_ref(&rhs), TOL, 100_000, &mut |_| true)
            .expect("converges");
        assert!(rel_l2(&u[0], &reference) < 1e-6, "{prec:?}");
    }
}

#[test]
fn failures_are_errors() {
    let Some(ctx) = context() else { return };
    let d = common::grid24x20();
    let sys = GpuSystem::grid_smoothing(&ctx, &d, Energy::Hessian, 1e-3, Precision::Auto).expect("system");
    let b = vec![1.0; d.num_unknowns()];
    match sys.solve(std::slice::from_ref(&b), TOL, 5, &mut |_| true) {
        Err(GlattError::NotConverged { iterations, .. }) => assert!(iterations <= 5),
        other => panic!("expected NotConverged, got {other:?}"),
    }
    match sys.solve(std::slice::from_ref(&b), TOL, 100_000, &mut |p| p.iterations < 10) {
        Err(GlattError::Cancelled { .. }) => {}
        other => panic!("expected Cancelled, got {other:?}"),
    }
    assert!(matches!(
        sys.solve(&[vec![1.0; 3]], TOL, 10, &mut |_| true),
        Err(GlattError::LengthMismatch { .. })
    ));
    let mut bad = b.clone();
    bad[4] = f64::NAN;
    assert!(matches!(
        sys.solve(&[bad], TOL, 10, &mut |_| true),
        Err(GlattError::NonFinite { .. })
    ));
    assert!(matches!(
        sys.solve(std::slice::from_ref(&b), 0.0, 10, &mut |_| true),
        Err(GlattError::InvalidTolerance(_))
    ));
    // An indefinite matrix breaks PCG down: an error, not a wrong answer.
    let a = CsrMatrix::from_diagonal(&[1.0, -2.0, 3.0]);
    let sys = GpuSystem::from_csr(&ctx, &a, Precision::Auto).expect("system");
    match sys.solve(&[vec![1.0, 1.0, 1.0]], TOL, 100, &mut |_| true) {
        Err(GlattError::NotConverged { .. }) | Err(GlattError::Gpu(_)) => {}
        other => panic!("expected a breakdown error, got {other:?}"),
    }
    // Fixed values whose count differs from the fixed nodes': a length error.
    let sys = GpuSystem::grid_interpolation(&ctx, &d, Energy::Hessian, &[0, 1], Precision::Auto).expect("system");
    assert!(matches!(
        sys.solve_interpolation(&[vec![1.0]], TOL, 10, &mut |_| true),
        Err(GlattError::LengthMismatch { .. })
    ));
    // Interpolation with every node fixed is the data itself.
    let all: Vec<usize> = (0..d.num_unknowns()).collect();
    let values: Vec<f64> = all.iter().map(|&k| k as f64 * 0.5 - 3.0).collect();
    let sys = GpuSystem::grid_interpolation(&ctx, &d, Energy::Hessian, &all, Precision::Auto).expect("system");
    let (u, _) = sys
        .solve_interpolation(std::slice::from_ref(&values), TOL, 10, &mut |_| true)
        .expect("nothing to solve");
    assert_eq!(u[0], values);
}

/// Data of 1e-200 and 1e200 (squares beyond f64) solve like data of 1 in every precision: the
/// norms rescale and the device sees residuals of unit norm; no zero answer reported as met.
#[test]
fn extreme_data_scales_solve_like_unit_data() {
    let Some(ctx) = context() else { return };
    let q = read_mtx("grid.laplacian_energy_neumann.mtx");
    let m = read_mtx("grid.mass_voronoi.mtx");
    let f = read_values("grid.data.txt");
    let alpha = 0.01;
    let a = q.add_scaled(alpha, &m, 1.0 - alpha).expect("A");
    let b: Vec<f64> = m.mul_vec(&f).iter().map(|v| (1.0 - alpha) * v).collect();
    let reference = direct(&a, &b);
    for prec in precisions(&ctx) {
        let sys = GpuSystem::from_csr(&ctx, &a, prec).expect("system");
        for scale in [1e-200, 1e-28, 1e28, 1e200] {
            let bs: Vec<f64> = b.iter().map(|v| v * scale).collect();
            let (u, stats) = sys
                .solve(std::slice::from_ref(&bs), TOL, 100_000, &mut |_| true)
                .expect("converges");
            assert!(
                stats.iterations > 0 && stats.relative_residual > 0.0,
                "{prec:?} {scale:e}: {stats:?}"
            );
            assert!(relative_residual(&a, &u[0], &bs) <= TOL, "{prec:?} {scale:e}");
            let back: Vec<f64> = u[0].iter().map(|v| v / scale).collect();
            assert!(rel_l2(&back, &reference) < 1e-6, "{prec:?} {scale:e}");
        }
    }
}

/// A tolerance below the f64 round-off floor: the strict rule fails naming the floor; with
/// `accept_roundoff` the solution at the floor is accepted and the floor reported (the rule used
/// to reach only the multigrid paths). In f64: the f32 refinement stalls above this system's
/// floor (4.7e-11 here), which then is no floor to accept.
#[test]
fn a_tolerance_below_the_floor_is_accepted_on_request() {
    let Some(ctx) = common::f64_context() else { return };
    let q = read_mtx("grid.hessian_energy.mtx");
    let m = read_mtx("grid.mass_voronoi.mtx");
    let f = read_values("grid.data.txt");
    let alpha = 0.5;
    let a = q.add_scaled(alpha, &m, 1.0 - alpha).expect("A");
    let b: Vec<f64> = m.mul_vec(&f).iter().map(|v| (1.0 - alpha) * v).collect();
    let strict = glatt_core::solver::StopRule {
        tol: 1e-17,
        accept_roundoff: false,
    };
    let lenient = glatt_core::solver::StopRule {
        accept_roundoff: true,
        ..strict
    };
    let prec = Precision::F64;
    let sys = GpuSystem::from_csr(&ctx, &a, prec).expect("system");
    match sys.solve(std::slice::from_ref(&b), strict, 100_000, &mut |_| true) {
        Err(GlattError::NotConverged {
            roundoff_floor: Some(_),
            ..
        }) => {}
        other => panic!("{prec:?}: {other:?}"),
    }
    let (u, stats) = sys
        .solve(std::slice::from_ref(&b), lenient, 100_000, &mut |_| true)
        .expect("accepted at the floor");
    let floor = stats.roundoff_floor.expect("the floor is reported");
    let res = relative_residual(&a, &u[0], &b);
    assert!(
        res > 1e-17 && res <= glatt_core::solver::ROUNDOFF_MARGIN * floor,
        "{prec:?}: {res:e} vs {floor:e}"
    );
}

/// The double-single refinement of adapters without `SHADER_F64` stops short of 1e-8 on a
/// 64^2 `hessian` disk at alpha 0.1 (on llvmpipe, as found with its OpenGL adapter, which has no
/// f64): the error says that f32 is the limit and that the CPU solves it in f64.
#[test]
fn a_stalled_f32_refinement_names_its_limit() {
    let Some(ctx) = context() else { return };
    let n = 64;
    let c = (n - 1) as f64 / 2.0;
    let d = GridDomain::from_fn(n, n, 1.0 / (n - 1) as f64, |x, y| {
        let (px, py) = (x * (n - 1) as f64, y * (n - 1) as f64);
        (px - c).hypot(py - c) / (n as f64) < 0.45
            && (px - 0.35 * n as f64).hypot(py - 0.5 * n as f64) / (n as f64) >= 0.08
            && (px - 0.65 * n as f64).hypot(py - 0.45 * n as f64) / (n as f64) >= 0.06
    })
    .expect("disk");
    let h = d.spacing();
    let alpha = 0.1;
    let b: Vec<f64> = (0..d.num_unknowns())
        .map(|k| {
            let p = d.position(k);
            let v =
                0.5 + 0.3 * (6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.05 * ((k * 7919 % 1000) as f64 / 1000.0 - 0.5);
            (1.0 - alpha) * h * h * v
        })
        .collect();
    let sys = GpuSystem::grid_smoothing(&ctx, &d, Energy::Hessian, alpha, Precision::F32DoubleSingle).expect("system");
    match sys.solve(std::slice::from_ref(&b), TOL, 200_000, &mut |_| true) {
        Err(e @ GlattError::NotConverged { .. }) => {
            assert!(e.to_string().contains("--backend cpu solves it in f64"), "{e}")
        }
        // Another adapter's f32 rounding may take it below 1e-8; then it must truly be there.
        Ok((u, _)) => {
            let q = assembled_grid_energy(&d, Energy::Hessian);
            let a = smoothing_matrix(&q, alpha, h);
            assert!(relative_residual(&a, &u[0], &b) <= TOL, "{}", ctx.adapter_name());
        }
        Err(e) => panic!("{e}"),
    }
}
