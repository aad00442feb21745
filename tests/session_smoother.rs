//! `Session::smoother`: repeated solves at new alphas reuse the set-up (pattern, factorisation,
//! GPU system) and give the same answers as fresh solves.

use glatt::prelude::*;

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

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
