//! `Session::smoother`: repeated solves at new alphas reuse the set-up (pattern, factorisation,
//! GPU system) and give the same answers as fresh solves; a detached `SmootherState` resumes.

mod common;

use common::rel;
use glatt::prelude::*;

fn sessions() -> Vec<Session> {
    let mut out = vec![Session::new(Backend::Cpu).expect("cpu")];
    match Session::new(Backend::Gpu) {
        Ok(s) => out.push(s),
        Err(e) if !common::gpu_required() => eprintln!("skipping the GPU: {e}"),
        Err(e) => panic!("GPU required: {e}"),
    }
    out
}

/// A disk with a hole on an `n x n` grid, and data: a smooth function plus an oscillation.
fn holed_disk(n: usize) -> (GridDomain, Vec<f64>) {
    let h = 1.0 / (n - 1) as f64;
    let g = GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.46 && (x - 0.4).hypot(y - 0.55) > 0.1
    })
    .expect("domain");
    let f = g
        .positions()
        .iter()
        .map(|p| (3.0 * p[0]).sin() * p[1] + 0.1 * (41.0 * p[1]).cos())
        .collect();
    (g, f)
}

#[test]
fn smoother_reuses_its_set_up_across_alphas() {
    let g = GridDomain::from_fn(24, 24, 1.0 / 23.0, |x, y| (x - 0.5).hypot(y - 0.5) < 0.47).expect("disk");
    let f: Vec<f64> = g
        .positions()
        .iter()
        .map(|p| p[0] * p[1] + 0.2 * (31.0 * p[0]).sin())
        .collect();
    let opts = SolveOptions {
        solver: SolverKind::Pcg,
        ..SolveOptions::default()
    };
    for session in sessions() {
        let backend = if session.gpu().is_some() { "gpu" } else { "cpu" };
        let mut smoother = session.smoother(Domain::Grid(&g), Energy::Hessian).expect("set up");
        let mut iterations = Vec::new();
        for (i, alpha) in [1e-2, 1e-3, 1e-2].into_iter().enumerate() {
            let a = smoother
                .solve(alpha, std::slice::from_ref(&f), &opts, &mut |_| true)
                .expect("solves");
            assert_eq!(a.stats.backend, backend, "the session's backend solves");
            assert!(a.stats.relative_residual <= 1e-8);
            assert_eq!(smoother.problem().alpha(), Some(alpha));
            if i > 0 && a.stats.backend == "gpu" {
                assert_eq!(a.stats.setup_seconds, 0.0, "the GPU system is reused");
            }
            iterations.push(a.stats.iterations);
            let fresh = session
                .smooth(
                    Domain::Grid(&g),
                    Energy::Hessian,
                    alpha,
                    std::slice::from_ref(&f),
                    &opts,
                )
                .expect("solves");
            assert!(
                rel(&a.values[0], &fresh.values[0]) < 1e-6,
                "{} alpha {alpha}",
                a.stats.backend
            );
        }
        if backend == "cpu" {
            // Back at the first alpha, the CPU warm start (the extrapolation through the kept
            // solutions) begins at that alpha's solution: far fewer iterations than the first time.
            assert!(iterations[2] * 4 <= iterations[0], "iterations {iterations:?}");
        }
    }
}

#[test]
fn gpu_multigrid_smoother_updates_values_and_warm_starts() {
    let Some(session) = common::gpu_session(Backend::Gpu, true) else {
        return;
    };
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let (g, f) = holed_disk(64);
    // Auto on a requested GPU: the device V-cycle for grid hessian.
    let opts = SolveOptions::default();
    let mut smoother = session.smoother(Domain::Grid(&g), Energy::Hessian).expect("set up");
    let first = smoother
        .solve(1e-3, std::slice::from_ref(&f), &opts, &mut |_| true)
        .expect("first");
    assert_eq!(first.stats.backend, "gpu");
    assert_eq!(first.stats.solver, "multigrid");
    let mut iterations = Vec::new();
    for (k, alpha) in [1.5e-3, 1.5e-3, 3e-3].into_iter().enumerate() {
        let a = smoother
            .solve(alpha, std::slice::from_ref(&f), &opts, &mut |_| true)
            .expect("re-solve");
        assert!(a.stats.relative_residual <= 1e-8);
        // A new alpha refills the values (set-up time spent); the same alpha again rebuilds and
        // uploads nothing. (Not a comparison of times, which a loaded machine can upset.)
        if k == 1 {
            assert_eq!(a.stats.setup_seconds, 0.0, "the same alpha again");
        } else {
            assert!(a.stats.setup_seconds > 0.0, "alpha {alpha}");
        }
        let direct = cpu
            .smooth(
                Domain::Grid(&g),
                Energy::Hessian,
                alpha,
                std::slice::from_ref(&f),
                &SolveOptions {
                    solver: SolverKind::Direct,
                    ..SolveOptions::default()
                },
            )
            .expect("direct");
        assert!(rel(&a.values[0], &direct.values[0]) < 1e-6, "alpha {alpha}");
        iterations.push(a.stats.iterations);
    }
    // The same alpha again starts from its own solution: (almost) nothing left to do.
    assert!(
        iterations[1] < iterations[0] && iterations[1] <= 3,
        "iterations {iterations:?}"
    );
    // A cold solve at the new alpha needs more iterations than the warm-started one.
    let cold = session
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            1.5e-3,
            std::slice::from_ref(&f),
            &opts,
        )
        .expect("cold");
    assert!(
        iterations[0] < cold.stats.iterations,
        "warm {} vs cold {}",
        iterations[0],
        cold.stats.iterations
    );
}

#[test]
fn a_detached_smoother_state_resumes_with_its_set_up() {
    let Some(session) = common::gpu_session(Backend::Gpu, true) else {
        return;
    };
    let (g, f) = holed_disk(48);
    let data = std::slice::from_ref(&f);
    let opts = SolveOptions::default();
    let mut smoother = session.smoother(Domain::Grid(&g), Energy::Hessian).expect("set up");
    let first = smoother.solve(1e-3, data, &opts, &mut |_| true).expect("first");
    assert_eq!(
        (first.stats.backend.as_str(), first.stats.solver.as_str()),
        ("gpu", "multigrid")
    );
    let state = smoother.into_state();
    assert_eq!((state.energy(), state.alpha()), (Energy::Hessian, Some(1e-3)));
    assert!(format!("{state:?}").contains("gpu_vcycle: true"), "{state:?}");
    // Resumed by its session: the device V-cycle and the last solution are kept, so the same
    // alpha again costs no set-up and (almost) no iterations.
    let mut resumed = session.resume_smoother(Domain::Grid(&g), state).expect("resume");
    let again = resumed.solve(1e-3, data, &opts, &mut |_| true).expect("again");
    assert!(again.stats.iterations <= 3, "{} iterations", again.stats.iterations);
    assert_eq!(again.stats.setup_seconds, 0.0, "nothing rebuilt or uploaded");
    assert!(rel(&again.values[0], &first.values[0]) < 1e-6);
    // Resumed by another session (another device): the first device's buffers are not used
    // there (that would be a validation error), the V-cycle is uploaded anew; answers right.
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let direct_opts = SolveOptions {
        solver: SolverKind::Direct,
        ..SolveOptions::default()
    };
    let other = common::gpu_session(Backend::Gpu, true).expect("second GPU session");
    let mut moved = other
        .resume_smoother(Domain::Grid(&g), resumed.into_state())
        .expect("resume");
    let there = moved.solve(2e-3, data, &opts, &mut |_| true).expect("other session");
    let d = cpu
        .smooth(Domain::Grid(&g), Energy::Hessian, 2e-3, data, &direct_opts)
        .expect("direct");
    assert!(there.stats.relative_residual <= 1e-8 && rel(&there.values[0], &d.values[0]) < 1e-6);
    // Resumed for another domain: built afresh for that domain.
    let h = GridDomain::from_fn(40, 40, 1.0 / 39.0, |x, y| (x - 0.5).hypot(y - 0.5) < 0.46).expect("disk");
    let fh: Vec<f64> = h.positions().iter().map(|p| p[0] - p[1] * p[1]).collect();
    let mut rebuilt = other
        .resume_smoother(Domain::Grid(&h), moved.into_state())
        .expect("resume");
    assert_eq!(rebuilt.problem().num_unknowns(), h.num_unknowns());
    let a = rebuilt
        .solve(2e-3, std::slice::from_ref(&fh), &opts, &mut |_| true)
        .expect("new domain");
    let d = cpu
        .smooth(
            Domain::Grid(&h),
            Energy::Hessian,
            2e-3,
            std::slice::from_ref(&fh),
            &direct_opts,
        )
        .expect("direct");
    assert!(rel(&a.values[0], &d.values[0]) < 1e-6);
}
