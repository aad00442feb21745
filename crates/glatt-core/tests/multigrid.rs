//! Multigrid-PCG through the problem API: residual contract, agreement with the direct solver,
//! numeric rebuild and warm start on an alpha change, interpolation's reduced systems, Auto;
//! direct re-solves with the factor of an earlier alpha.

use glatt_core::problem::{smoothing_residual, InterpolationProblem, SmoothingProblem};
use glatt_core::schur::NaturalSchur;
use glatt_core::screened::ScreenedPoisson;
use glatt_core::solver::relative_residual;
use glatt_core::{Energy, GlattError, GridDomain, SolveOptions, SolverKind};

/// The disk with two holes of `solver-evidence.md` on an `n x n` grid.
fn domain(n: usize) -> GridDomain {
    let h = 1.0 / (n - 1) as f64;
    GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
    })
    .expect("domain")
}

fn data(g: &GridDomain) -> Vec<f64> {
    g.positions()
        .iter()
        .enumerate()
        .map(|(i, p)| {
            (6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.3 * (((i * 2_654_435_761) % 1000) as f64 / 1000.0 - 0.5)
        })
        .collect()
}

fn opts(solver: SolverKind) -> SolveOptions {
    SolveOptions {
        solver,
        ..Default::default()
    }
}

/// Max-norm difference relative to the max norm of `b`.
fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |s, v| s.max(v.abs()));
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max) / scale
}

#[test]
fn multigrid_smoothing_meets_the_contract_and_matches_direct() {
    for energy in [Energy::Hessian, Energy::Laplacian] {
        for n in [48, 80] {
            let g = domain(n);
            let f = data(&g);
            let mut mg = SmoothingProblem::new(&g, energy).expect("problem");
            let mut direct = SmoothingProblem::new(&g, energy).expect("problem");
            let s = mg.solve(
                1e-3,
                std::slice::from_ref(&f),
                &opts(SolverKind::Multigrid),
                &mut |_| true,
            );
            let s = s.expect("multigrid converges");
            assert_eq!(s.stats.solver, "multigrid");
            // laplacian: PCG preconditioned by two V-cycles of the screened Poisson operator.
            let (name, max_it) = match energy {
                Energy::Laplacian => (ScreenedPoisson::NAME, 20),
                _ => ("multigrid", 40),
            };
            assert_eq!(s.stats.preconditioner, name);
            // (The screened Poisson hierarchy coarsens the 5-point operator to fewer nodes.)
            assert!(s.stats.levels.is_some_and(|l| l >= 2), "{:?}", s.stats.levels);
            let res = smoothing_residual(&mg, &s.values[0], &f).expect("residual");
            assert!(res <= 1e-8 && s.stats.relative_residual <= 1e-8, "{energy} {n}: {res}");
            assert!(
                s.stats.iterations <= max_it,
                "{energy} {n}: {} iterations",
                s.stats.iterations
            );
            let d = direct
                .solve(1e-3, std::slice::from_ref(&f), &opts(SolverKind::Direct), &mut |_| true)
                .expect("direct");
            assert!(d.stats.levels.is_none());
            let diff = rel_diff(&s.values[0], &d.values[0]);
            assert!(diff <= 1e-8, "{energy} {n}: multigrid vs direct {diff:e}");

            // A new alpha: numeric rebuild only (the hierarchy's first set-up stays on record, a
            // rebuild is timed; no comparison of times, which a loaded machine can upset), warm
            // start from the previous solution.
            let built = |p: &SmoothingProblem| {
                p.multigrid()
                    .map(|m| (m.setup_seconds(), m.rebuild_seconds()))
                    .or(p.screened_poisson().map(|s| (s.setup_seconds(), s.rebuild_seconds())))
                    .expect("a hierarchy")
            };
            let (first_setup, _) = built(&mg);
            let s2 = mg
                .solve(
                    2e-3,
                    std::slice::from_ref(&f),
                    &opts(SolverKind::Multigrid),
                    &mut |_| true,
                )
                .expect("re-solve");
            let res2 = smoothing_residual(&mg, &s2.values[0], &f).expect("residual");
            assert!(res2 <= 1e-8, "{energy} {n}: {res2}");
            let (setup, rebuild) = built(&mg);
            assert!(setup == first_setup && rebuild > 0.0, "rebuilt, not built anew");
            assert_eq!(s2.stats.setup_seconds, rebuild);
            let d2 = direct
                .solve(2e-3, std::slice::from_ref(&f), &opts(SolverKind::Direct), &mut |_| true)
                .expect("direct");
            let diff2 = rel_diff(&s2.values[0], &d2.values[0]);
            assert!(diff2 <= 1e-8, "{energy} {n}: after alpha change {diff2:e}");
        }
    }
}

/// `laplacian-natural` with `SolverKind::Multigrid`: the Schur complement preconditioner (a
/// V-cycle of the system itself does not converge for it), matching the direct solve, in at
/// most 3 outer iterations at either size.
#[test]
fn natural_multigrid_uses_the_schur_complement_and_matches_direct() {
    for n in [48, 96] {
        let g = domain(n);
        let f = data(&g);
        let mut mg = SmoothingProblem::new(&g, Energy::LaplacianNatural).expect("problem");
        let mut direct = SmoothingProblem::new(&g, Energy::LaplacianNatural).expect("problem");
        for alpha in [1e-3, 3e-3] {
            let s = mg
                .solve(
                    alpha,
                    std::slice::from_ref(&f),
                    &opts(SolverKind::Multigrid),
                    &mut |_| true,
                )
                .expect("converges");
            assert_eq!(s.stats.preconditioner, NaturalSchur::NAME);
            assert!(mg.natural_schur().is_some() && mg.screened_poisson().is_none());
            assert!(
                s.stats.relative_residual <= 1e-8
                    && s.stats.iterations <= 3
                    && s.stats
                        .inner_iterations
                        .is_some_and(|k| (1..=20 * s.stats.iterations).contains(&k)),
                "{n}: {:?}",
                s.stats
            );
            let d = direct
                .solve(alpha, std::slice::from_ref(&f), &opts(SolverKind::Direct), &mut |_| {
                    true
                })
                .expect("direct");
            let diff = rel_diff(&s.values[0], &d.values[0]);
            assert!(diff <= 1e-7, "{n} alpha {alpha}: {diff:e}");
        }
    }
}

#[test]
fn multigrid_interpolation_matches_direct() {
    let g = domain(72);
    let n = g.num_unknowns();
    // Fixed: every 23rd node plus the first and last (not collinear).
    let fixed: Vec<usize> = (0..n).filter(|i| i % 23 == 0 || *i == n - 1).collect();
    let values: Vec<f64> = fixed
        .iter()
        .map(|&k| {
            let p = g.position(k);
            (3.0 * p[0]).cos() + p[1] * p[1]
        })
        .collect();
    // Q_ff is far worse conditioned than the smoothing system: solve to 1e-11 (attainable here) so
    // that the two solutions agree to 1e-8.
    let tight = |solver| SolveOptions {
        tol: 1e-11,
        ..opts(solver)
    };
    for energy in [Energy::Hessian, Energy::Laplacian] {
        let mut mg = InterpolationProblem::new(&g, energy, &fixed).expect("well posed");
        let s = mg
            .solve(
                std::slice::from_ref(&values),
                &tight(SolverKind::Multigrid),
                &mut |_| true,
            )
            .expect("multigrid converges");
        assert_eq!(s.stats.solver, "multigrid");
        let u_free: Vec<f64> = mg.free().iter().map(|&i| s.values[0][i]).collect();
        let b = mg.reduced_rhs(&values).expect("rhs");
        let res = relative_residual(mg.reduced_matrix(), &u_free, &b);
        assert!(res <= 1e-11, "{energy}: {res}");
        let mut direct = InterpolationProblem::new(&g, energy, &fixed).expect("well posed");
        let d = direct
            .solve(std::slice::from_ref(&values), &tight(SolverKind::Direct), &mut |_| true)
            .expect("direct");
        let diff = rel_diff(&s.values[0], &d.values[0]);
        assert!(diff <= 1e-8, "{energy}: multigrid vs direct {diff:e}");
    }
}

#[test]
fn auto_uses_multigrid_on_large_grids_only() {
    let small = domain(24);
    let f = data(&small);
    let mut p = SmoothingProblem::new(&small, Energy::Hessian).expect("problem");
    let s = p
        .solve(1e-3, &[f], &opts(SolverKind::Auto), &mut |_| true)
        .expect("solve");
    assert_eq!(s.stats.solver, "direct");
    // laplacian from AUTO_SCREENED_MIN_UNKNOWNS on: the screened Poisson preconditioner (two
    // iterations show which; its iteration counts are tested in crate::screened).
    let large = domain(1300);
    assert!(large.num_unknowns() >= glatt_core::solver::AUTO_SCREENED_MIN_UNKNOWNS);
    let f = data(&large);
    let mut p = SmoothingProblem::new(&large, Energy::Laplacian).expect("problem");
    let o = SolveOptions {
        max_iterations: Some(2),
        ..opts(SolverKind::Auto)
    };
    match p.solve(1e-3, &[f], &o, &mut |_| true) {
        Err(GlattError::NotConverged { solver, iterations, .. }) => {
            assert_eq!((solver, iterations), (format!("pcg ({})", ScreenedPoisson::NAME), 2));
        }
        other => panic!("expected the screened Poisson PCG to stop after 2 iterations: {other:?}"),
    }
    use glatt_core::solver::{auto_multigrid_min_unknowns, AUTO_MULTIGRID_MIN_UNKNOWNS, AUTO_SCREENED_MIN_UNKNOWNS};
    let hessian = auto_multigrid_min_unknowns(true, Energy::Hessian);
    assert_eq!(hessian, Some(AUTO_MULTIGRID_MIN_UNKNOWNS));
    assert_eq!(SolverKind::Auto.resolve(10, hessian), SolverKind::Direct);
    assert_eq!(
        SolverKind::Auto.resolve(AUTO_MULTIGRID_MIN_UNKNOWNS, hessian),
        SolverKind::Multigrid
    );
    assert_eq!(SolverKind::Auto.resolve(usize::MAX, None), SolverKind::Direct);
    assert_eq!(SolverKind::Direct.resolve(usize::MAX, hessian), SolverKind::Direct);
    let laplacian = auto_multigrid_min_unknowns(true, Energy::Laplacian);
    assert_eq!(laplacian, Some(AUTO_SCREENED_MIN_UNKNOWNS));
    use glatt_core::solver::{
        auto_device_multigrid_min_unknowns, AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS, AUTO_DEVICE_SCREENED_MIN_UNKNOWNS,
    };
    // On a hardware GPU the thresholds are lower (the device V-cycle only has to beat the
    // direct solve once the host set-up is paid), for the same systems only.
    assert_eq!(
        auto_device_multigrid_min_unknowns(true, Energy::Hessian),
        Some(AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS)
    );
    assert_eq!(
        auto_device_multigrid_min_unknowns(true, Energy::Laplacian),
        Some(AUTO_DEVICE_SCREENED_MIN_UNKNOWNS)
    );
    const {
        assert!(AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS < AUTO_MULTIGRID_MIN_UNKNOWNS);
        assert!(AUTO_DEVICE_SCREENED_MIN_UNKNOWNS < AUTO_SCREENED_MIN_UNKNOWNS);
    }
    assert_eq!(auto_device_multigrid_min_unknowns(true, Energy::LaplacianNatural), None);
    assert_eq!(auto_device_multigrid_min_unknowns(false, Energy::Hessian), None);
    assert_eq!(auto_multigrid_min_unknowns(true, Energy::LaplacianNatural), None);
    for energy in [Energy::Hessian, Energy::Laplacian, Energy::LaplacianNatural] {
        assert_eq!(auto_multigrid_min_unknowns(false, energy), None, "{energy} on meshes");
    }
    assert_eq!(
        "multigrid".parse::<SolverKind>().expect("parses"),
        SolverKind::Multigrid
    );
}

#[test]
fn multigrid_reports_unreachable_tolerance() {
    // 1e-15 is below the f64 floor: an honest NotConverged, never a false success.
    let g = domain(40);
    let f = data(&g);
    let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
    let o = SolveOptions {
        solver: SolverKind::Multigrid,
        tol: 1e-15,
        max_iterations: Some(60),
        ..SolveOptions::default()
    };
    match p.solve(1e-3, &[f], &o, &mut |_| true) {
        Err(GlattError::NotConverged { relative_residual, .. }) => assert!(relative_residual > 1e-15),
        other => panic!("expected NotConverged, got {other:?}"),
    }
}

#[test]
fn direct_resolves_after_an_alpha_change_match_fresh_factorisations() {
    // One problem swept through alphas as a slider would (small steps, then large ones): each
    // answer, whether from PCG with the factor of an earlier alpha or from a refactorisation,
    // meets the residual and equals a fresh direct solve.
    for energy in [Energy::Hessian, Energy::Laplacian, Energy::LaplacianNatural] {
        let g = domain(72);
        let f = data(&g);
        let mut swept = SmoothingProblem::new(&g, energy).expect("problem");
        for alpha in [1e-3, 1.05e-3, 1.1e-3, 1.2e-3, 2e-3, 5e-4, 2e-2] {
            let s = swept
                .solve(alpha, std::slice::from_ref(&f), &opts(SolverKind::Direct), &mut |_| {
                    true
                })
                .expect("direct solve");
            // The first solve factorises; the small steps after it (at most 20% from the factor's
            // alpha) re-solve with that factor; the larger ones may do either.
            let reused = glatt_core::problem::REUSED_FACTOR_PRECONDITIONER;
            match alpha {
                1e-3 => assert_eq!(s.stats.preconditioner, "cholesky"),
                1.05e-3 | 1.1e-3 | 1.2e-3 => assert_eq!(s.stats.preconditioner, reused, "{energy} {alpha}"),
                _ => assert!(
                    s.stats.preconditioner == "cholesky" || s.stats.preconditioner == reused,
                    "{}",
                    s.stats.preconditioner
                ),
            }
            let res = smoothing_residual(&swept, &s.values[0], &f).expect("residual");
            assert!(res <= 1e-8, "{energy} alpha {alpha}: residual {res}");
            let mut fresh = SmoothingProblem::new(&g, energy).expect("problem");
            let d = fresh
                .solve(alpha, std::slice::from_ref(&f), &opts(SolverKind::Direct), &mut |_| {
                    true
                })
                .expect("direct solve");
            let diff = rel_diff(&s.values[0], &d.values[0]);
            assert!(
                diff <= 1e-7,
                "{energy} alpha {alpha}: {diff} ({})",
                s.stats.preconditioner
            );
        }
    }
}

#[test]
fn a_tolerance_below_the_roundoff_floor_is_named_and_can_be_accepted() {
    use glatt_core::solver::{attainable_tolerance, ROUNDOFF_MARGIN};
    // hessian at 128^2 and alpha 0.5: rounding the solution to f64 alone leaves a relative
    // residual of several 1e-8, so the default 1e-8 is out of reach of every solver.
    let g = domain(128);
    let f = data(&g);
    for solver in [SolverKind::Direct, SolverKind::Multigrid] {
        let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
        let strict = SolveOptions {
            solver,
            max_iterations: Some(200),
            ..SolveOptions::default()
        };
        let err = p
            .solve(0.5, std::slice::from_ref(&f), &strict, &mut |_| true)
            .expect_err("1e-8 lies below the floor");
        let GlattError::NotConverged {
            relative_residual,
            iterations,
            roundoff_floor: Some(floor),
            ..
        } = err.clone()
        else {
            panic!("{solver:?}: expected NotConverged at the floor, got {err:?}");
        };
        assert!(floor > 1e-8, "{solver:?}: floor {floor:e}");
        assert!(
            relative_residual <= ROUNDOFF_MARGIN * floor && relative_residual >= 0.3 * floor,
            "{solver:?}: residual {relative_residual:e} against the floor {floor:e}"
        );
        // PCG stops when restarts stop improving instead of running to the cap.
        assert!(iterations <= 60, "{solver:?}: {iterations} iterations");
        let message = err.to_string();
        assert!(message.contains("round-off floor"), "{message}");
        // The tolerance the message suggests is met.
        let suggested = attainable_tolerance(floor);
        assert!(message.contains(&format!("{suggested:.0e}")), "{message}");
        let met = p
            .solve(
                0.5,
                std::slice::from_ref(&f),
                &SolveOptions {
                    tol: suggested,
                    ..strict
                },
                &mut |_| true,
            )
            .expect("the suggested tolerance is attainable");
        assert!(met.stats.relative_residual <= suggested && met.stats.roundoff_floor.is_none());
        // Accepted at the floor on request, and said so.
        let accepted = p
            .solve(
                0.5,
                std::slice::from_ref(&f),
                &SolveOptions {
                    accept_roundoff: true,
                    ..strict
                },
                &mut |_| true,
            )
            .expect("accepted at the floor");
        let at = accepted.stats.roundoff_floor.expect("the floor is reported");
        assert!(
            accepted.stats.relative_residual > 1e-8 && accepted.stats.relative_residual <= ROUNDOFF_MARGIN * at,
            "{:?}",
            accepted.stats
        );
    }
}

/// Calls the idle work until it reports none (at most `limit` calls); returns the calls.
fn idle(p: &mut SmoothingProblem, max_seconds: f64, limit: usize) -> usize {
    let mut calls = 0;
    while p.prepare_next_alpha(max_seconds).expect("idle work") {
        calls += 1;
        assert!(calls <= limit, "the idle work does not end");
    }
    calls
}

/// The f64 relative residual of `u` for the smoothing system at `alpha`, formed independently
/// of the problem's solvers.
fn fresh_residual(g: &GridDomain, energy: Energy, alpha: f64, f: &[f64], u: &[f64]) -> f64 {
    let mut p = SmoothingProblem::new(g, energy).expect("problem");
    p.set_alpha(alpha).expect("alpha");
    smoothing_residual(&p, u, f).expect("residual")
}

#[test]
fn idle_work_builds_a_shifted_basis_that_answers_nearby_alphas() {
    use glatt_core::problem::{REUSED_FACTOR_PRECONDITIONER, SHIFTED_LANCZOS_PRECONDITIONER};
    let g = domain(96);
    let f = data(&g);
    let o = opts(SolverKind::Direct);
    let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
    let mut plain = SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
    // Nothing to do before the first factorisation.
    assert_eq!(idle(&mut p, 10.0, 1), 0);
    for q in [&mut p, &mut plain] {
        q.solve(1e-3, std::slice::from_ref(&f), &o, &mut |_| true)
            .expect("first");
    }
    // Idle: the basis of the factor of 1e-3 grows until it covers 5e-4 ..= 2e-3; then nothing.
    assert!(idle(&mut p, 10.0, 50) >= 1);
    assert_eq!(idle(&mut p, 10.0, 1), 0, "covered");
    for alpha in [1.3e-3, 6e-4, 1.8e-3] {
        let s = p
            .solve(alpha, std::slice::from_ref(&f), &o, &mut |_| true)
            .expect("re-solve");
        assert_eq!(s.stats.preconditioner, SHIFTED_LANCZOS_PRECONDITIONER);
        assert!(s.stats.iterations <= 3, "alpha {alpha}: {} steps", s.stats.iterations);
        let rel = fresh_residual(&g, Energy::Hessian, alpha, &f, &s.values[0]);
        assert!(rel <= 1e-8, "alpha {alpha}: residual {rel}");
        assert!(
            (rel - s.stats.relative_residual).abs() <= 1e-3 * rel,
            "the stats report it"
        );
        let d = plain
            .solve(alpha, std::slice::from_ref(&f), &o, &mut |_| true)
            .expect("plain");
        assert!(rel_diff(&s.values[0], &d.values[0]) < 1e-6, "alpha {alpha}");
    }
    // Other data: the basis does not apply (PCG with the earlier factor answers), and the idle
    // work builds one for it.
    let f2: Vec<f64> = f.iter().map(|v| 0.5 * v + 0.1).collect();
    let s = p
        .solve(1.3e-3, std::slice::from_ref(&f2), &o, &mut |_| true)
        .expect("other data");
    assert_eq!(s.stats.preconditioner, REUSED_FACTOR_PRECONDITIONER);
    assert!(fresh_residual(&g, Energy::Hessian, 1.3e-3, &f2, &s.values[0]) <= 1e-8);
    assert!(idle(&mut p, 10.0, 50) >= 1);
    let s = p
        .solve(1.1e-3, std::slice::from_ref(&f2), &o, &mut |_| true)
        .expect("other data, with its basis");
    assert_eq!(s.stats.preconditioner, SHIFTED_LANCZOS_PRECONDITIONER);
    assert!(fresh_residual(&g, Energy::Hessian, 1.1e-3, &f2, &s.values[0]) <= 1e-8);
}

#[test]
fn idle_work_refactorises_far_from_the_factor_and_respects_its_bound() {
    use glatt_core::problem::IDLE_REFACTOR_RATIO;
    for energy in [Energy::Hessian, Energy::Laplacian, Energy::LaplacianNatural] {
        let g = domain(64);
        let f = data(&g);
        let o = opts(SolverKind::Direct);
        let mut p = SmoothingProblem::new(&g, energy).expect("problem");
        p.solve(1e-3, std::slice::from_ref(&f), &o, &mut |_| true)
            .expect("first");
        // The slider jumps far from the factor's alpha (set before its solve: the factor is
        // stale whatever the re-solve would have done).
        let far = 1e-3 * 2.0 * IDLE_REFACTOR_RATIO;
        p.set_alpha(far).expect("alpha");
        // A zero bound refuses the refactorisation; a generous one refactorises at `far`, and
        // a solve there is then the plain factor solve.
        assert!(!p.prepare_next_alpha(0.0).expect("idle"), "{energy:?}");
        assert!(idle(&mut p, 10.0, 50) >= 1, "{energy:?}");
        let s = p
            .solve(far, std::slice::from_ref(&f), &o, &mut |_| true)
            .expect("again");
        assert_eq!(s.stats.preconditioner, "cholesky", "{energy:?}");
        assert!(fresh_residual(&g, energy, far, &f, &s.values[0]) <= 1e-8, "{energy:?}");
        // And the next slider step answers from the new factor's basis.
        let s = p
            .solve(1.2 * far, std::slice::from_ref(&f), &o, &mut |_| true)
            .expect("step");
        assert_eq!(
            s.stats.preconditioner,
            glatt_core::problem::SHIFTED_LANCZOS_PRECONDITIONER,
            "{energy:?}"
        );
        assert!(
            fresh_residual(&g, energy, 1.2 * far, &f, &s.values[0]) <= 1e-8,
            "{energy:?}"
        );
    }
}

/// `hessian` smoothing of `f` on `g` directly at 1e-3, the idle work (at most `calls`), then the
/// re-solve at 1.5e-3.
fn resolve_after_idle(g: &GridDomain, f: &[f64], calls: usize) -> glatt_core::problem::Solution {
    let o = opts(SolverKind::Direct);
    let mut p = SmoothingProblem::new(g, Energy::Hessian).expect("problem");
    p.solve(1e-3, &[f.to_vec()], &o, &mut |_| true).expect("first");
    idle(&mut p, 10.0, calls);
    p.solve(1.5e-3, &[f.to_vec()], &o, &mut |_| true).expect("re-solve")
}

#[test]
fn a_shifted_re_solve_of_zero_data_is_zero() {
    let g = domain(48);
    let zero = vec![0.0; g.num_unknowns()];
    let s = resolve_after_idle(&g, &zero, 5);
    assert_eq!(
        s.stats.preconditioner,
        glatt_core::problem::SHIFTED_LANCZOS_PRECONDITIONER
    );
    assert!(s.values[0].iter().all(|&v| v == 0.0));
}

#[test]
fn failed_solves_and_factorisations_leave_the_factor_state_consistent() {
    let g = domain(64);
    let f = data(&g);
    let o = opts(SolverKind::Direct);
    let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
    p.solve(1e-3, std::slice::from_ref(&f), &o, &mut |_| true)
        .expect("first");
    idle(&mut p, 10.0, 50);
    // A factorisation that fails (alpha a rounding step from 1: Q alone is singular), then
    // solves elsewhere: each as a fresh problem would.
    let near_one = 1.0 - f64::EPSILON / 2.0;
    assert!(p.solve(near_one, std::slice::from_ref(&f), &o, &mut |_| true).is_err());
    for alpha in [1e-5, 1.2e-3, 0.3] {
        let s = p
            .solve(alpha, std::slice::from_ref(&f), &o, &mut |_| true)
            .unwrap_or_else(|e| panic!("alpha {alpha} after a failed factorisation: {e}"));
        assert!(
            fresh_residual(&g, Energy::Hessian, alpha, &f, &s.values[0]) <= 1e-8,
            "alpha {alpha}"
        );
    }
    // A solve that factorises and then misses its tolerance (below the round-off floor): the
    // factor belongs to that alpha now, and going back re-solves correctly.
    let strict = SolveOptions { tol: 1e-13, ..o };
    assert!(p.solve(0.2, std::slice::from_ref(&f), &strict, &mut |_| true).is_err());
    idle(&mut p, 10.0, 50);
    for alpha in [1e-3, 0.25, 0.2] {
        let s = p
            .solve(
                alpha,
                std::slice::from_ref(&f),
                &SolveOptions {
                    accept_roundoff: true,
                    ..o
                },
                &mut |_| true,
            )
            .unwrap_or_else(|e| panic!("alpha {alpha} after a failed solve: {e}"));
        let rel = fresh_residual(&g, Energy::Hessian, alpha, &f, &s.values[0]);
        assert!(
            rel <= 1e-8 || s.stats.roundoff_floor.is_some_and(|fl| rel <= 2.0 * fl),
            "alpha {alpha}: {rel} {:?}",
            s.stats
        );
    }
}

#[test]
fn shifted_re_solves_work_at_any_data_scale() {
    let g = domain(48);
    for scale in [1e-160, 1.0, 1e160] {
        let f: Vec<f64> = data(&g).iter().map(|v| v * scale).collect();
        let s = resolve_after_idle(&g, &f, 50);
        assert_eq!(
            s.stats.preconditioner,
            glatt_core::problem::SHIFTED_LANCZOS_PRECONDITIONER,
            "scale {scale:e}"
        );
        assert!(
            fresh_residual(&g, Energy::Hessian, 1.5e-3, &f, &s.values[0]) <= 1e-8,
            "scale {scale:e}"
        );
    }
}

#[test]
fn pcg_stops_at_the_roundoff_floor_before_the_recurrence_meets_the_tolerance() {
    use glatt_core::gmg::{GridMultigrid, MultigridOptions};
    use glatt_core::solver::{pcg, pcg_recursive, roundoff_floor, StopRule, ROUNDOFF_MARGIN};
    use glatt_core::{CsrMatrix, Discretization, Preconditioner};
    // hessian at 128^2 and alpha 0.5: a floor of several 1e-8 against a tolerance of 1e-10.
    let (n, alpha, tol) = (128, 0.5, 1e-10);
    let g = domain(n);
    let mass = g.mass_diagonal();
    let a = g
        .energy_matrix(Energy::Hessian)
        .expect("energy")
        .add_scaled(alpha, &CsrMatrix::from_diagonal(&mass), 1.0 - alpha)
        .expect("system");
    let b: Vec<f64> = data(&g).iter().zip(&mass).map(|(f, m)| (1.0 - alpha) * m * f).collect();
    let mg = GridMultigrid::new(n, n, g.nodes(), &a, &MultigridOptions::default()).expect("hierarchy");
    let m = mg.preconditioner(&a);
    // Where the recurrence alone meets half the tolerance (pcg's own target).
    let mut y = vec![0.0; b.len()];
    let (deep, _) = pcg_recursive(&a, &mut |r, z| m.apply(r, z), &b, &mut y, 0.5 * tol, 200);
    let rule = StopRule {
        tol,
        accept_roundoff: true,
    };
    let mut x = vec![0.0; b.len()];
    let info = pcg(&a, &m, &b, &mut x, rule, 200, &mut |_| true).expect("accepted at the floor");
    let floor = info.roundoff_floor.expect("accepted at the floor, and said so");
    assert!(floor > 100.0 * tol, "floor {floor:e}");
    let res = relative_residual(&a, &x, &b);
    assert!(
        res <= ROUNDOFF_MARGIN * roundoff_floor(&a, &x, &b),
        "{res:e} against {floor:e}"
    );
    // Stopped at the floor, iterations before the recurrence reached the target.
    assert!(
        info.iterations + 2 <= deep,
        "{} iterations against the recurrence's {deep}",
        info.iterations
    );
    // And the iterate agrees with the deeper one far closer than the floor can tell.
    assert!(rel_diff(&x, &y) <= 1e-9, "{:e}", rel_diff(&x, &y));
}
