//! `Session::smoother`: repeated solves at new alphas reuse the set-up (pattern, factorisation,
//! GPU system) and give the same answers as fresh solves.

mod common;

use common::rel;
use glatt::prelude::*;

fn sessions() -> Vec<Session> {
    let mut out = vec![Session::new(Backend::Cpu).expect("cpu")];
    match Session::new(Backend::Gpu) {
        Ok(s) => out.push(s),
        Err(e) if std::env::var("GLATT_REQUIRE_GPU").is_err() => eprintln!("skipping the GPU: {e}"),
        Err(e) => panic!("GPU required: {e}"),
    }
    out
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
        let mut smoother = session.smoother(Domain::Grid(&g), Energy::Hessian).expect("set up");
        for (i, alpha) in [1e-2, 1e-3, 1e-2].into_iter().enumerate() {
            let a = smoother
                .solve(alpha, std::slice::from_ref(&f), &opts, &mut |_| true)
                .expect("solves");
            assert!(a.stats.relative_residual <= 1e-8);
            if i > 0 && a.stats.backend == "gpu" {
                assert_eq!(a.stats.setup_seconds, 0.0, "the GPU system is reused");
            }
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
    }
}

#[test]
fn gpu_multigrid_smoother_updates_values_and_warm_starts() {
    let Some(session) = common::gpu_session(Backend::Gpu, true) else {
        return;
    };
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let g = GridDomain::from_fn(64, 64, 1.0 / 63.0, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.46 && (x - 0.4).hypot(y - 0.55) > 0.1
    })
    .expect("domain");
    let f: Vec<f64> = g
        .positions()
        .iter()
        .map(|p| (3.0 * p[0]).sin() * p[1] + 0.1 * (41.0 * p[1]).cos())
        .collect();
    // Auto on a requested GPU: the device V-cycle for grid hessian.
    let opts = SolveOptions::default();
    let mut smoother = session.smoother(Domain::Grid(&g), Energy::Hessian).expect("set up");
    let first = smoother
        .solve(1e-3, std::slice::from_ref(&f), &opts, &mut |_| true)
        .expect("first");
    assert_eq!(first.stats.backend, "gpu");
    assert_eq!(first.stats.solver, "multigrid");
    let mut iterations = Vec::new();
    for alpha in [1.5e-3, 1.5e-3, 3e-3] {
        let a = smoother
            .solve(alpha, std::slice::from_ref(&f), &opts, &mut |_| true)
            .expect("re-solve");
        assert!(a.stats.relative_residual <= 1e-8);
        assert!(
            a.stats.setup_seconds < first.stats.setup_seconds,
            "re-solve set-up {} vs first {}",
            a.stats.setup_seconds,
            first.stats.setup_seconds
        );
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
