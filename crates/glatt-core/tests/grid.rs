//! Grid (finite-difference) core: libigl fixtures, null spaces, the paper's behaviour, convergence.

use faer::prelude::Solve;
use glatt_core::fd::{fd_graph_laplacian, fd_hessian};
use glatt_core::problem::{InterpolationProblem, SmoothingProblem};
use glatt_core::{CsrMatrix, Discretization, Energy, GlattError, GridDomain, SolveOptions, SolverKind};
use std::path::PathBuf;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data")
        .join(name)
}

fn read_text(name: &str) -> String {
    std::fs::read_to_string(data(name)).unwrap_or_else(|e| panic!("reading {name}: {e}"))
}

fn read_values(name: &str) -> Vec<f64> {
    read_text(name)
        .split_whitespace()
        .map(|t| t.parse::<f64>().expect("number"))
        .collect()
}

fn read_mtx(name: &str) -> CsrMatrix {
    let text = read_text(name);
    let mut lines = text.lines().filter(|l| !l.starts_with('%'));
    let header: Vec<usize> = lines
        .next()
        .expect("size line")
        .split_whitespace()
        .map(|t| t.parse().expect("size"))
        .collect();
    let triplets: Vec<(usize, usize, f64)> = lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let t: Vec<&str> = l.split_whitespace().collect();
            (
                t[0].parse::<usize>().expect("row") - 1,
                t[1].parse::<usize>().expect("col") - 1,
                t[2].parse::<f64>().expect("value"),
            )
        })
        .collect();
    assert_eq!(triplets.len(), header[2]);
    CsrMatrix::from_triplets(header[0], header[1], &triplets).expect("valid fixture")
}

fn fixture_grid() -> GridDomain {
    let mask: Vec<bool> = read_text("grid24x20.mask.txt")
        .split_whitespace()
        .map(|t| t == "1")
        .collect();
    GridDomain::new(24, 20, 1.0 / 19.0, mask).expect("fixture mask")
}

fn rel_diff(a: &CsrMatrix, b: &CsrMatrix) -> f64 {
    a.frobenius_distance(b).expect("same shape") / b.frobenius_norm()
}

fn rel_vec(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

fn no_progress() -> impl FnMut(glatt_core::Progress) -> bool {
    |_| true
}

#[test]
fn fd_hessian_matches_libigl_fixture() {
    let g = fixture_grid();
    assert_eq!(g.num_unknowns(), 231);
    let h = fd_hessian(&g).expect("assembles");
    let reference = read_mtx("grid24x20.fd_hessian.mtx");
    assert_eq!((h.nrows(), h.ncols()), (405, 231));
    let d = rel_diff(&h, &reference);
    assert!(d <= 1e-12, "relative difference {d}");
}

#[test]
fn hessian_energy_matches_libigl_fixture() {
    let g = fixture_grid();
    let q = g.energy_matrix(Energy::Hessian).expect("assembles");
    let d = rel_diff(&q, &read_mtx("grid24x20.hessian_energy.mtx"));
    assert!(d <= 1e-12, "relative difference {d}");
}

#[test]
fn smoothing_matches_cholmod_solution_with_both_solvers() {
    let g = fixture_grid();
    let f = read_values("grid24x20.data.txt");
    let reference = read_values("grid24x20.smooth.hessian.alpha0.001.txt");
    let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("set up");
    for solver in [SolverKind::Direct, SolverKind::Pcg] {
        let opts = SolveOptions {
            solver,
            tol: 1e-12,
            max_iterations: Some(100_000),
            ..SolveOptions::default()
        };
        let sol = p
            .solve(1e-3, std::slice::from_ref(&f), &opts, &mut no_progress())
            .expect("solves");
        assert!(sol.stats.relative_residual <= 1e-12);
        let d = rel_vec(&sol.values[0], &reference);
        assert!(d <= 1e-11, "{solver}: relative difference {d}");
    }
}

/// An irregular, connected domain: an ellipse with an off-centre hole. For `n >= 24` every node is
/// reached by a Hessian stencil.
fn blob(n: usize) -> GridDomain {
    let h = 1.0 / (n - 1) as f64;
    GridDomain::from_fn(n, n, h, |x, y| {
        let e = ((x - 0.5) / 0.45).powi(2) + ((y - 0.5) / 0.35).powi(2) < 1.0;
        let hole = (x - 0.62).powi(2) + (y - 0.45).powi(2) < 0.012;
        e && !hole
    })
    .expect("non-empty")
}

fn dense_eigenvalues(q: &CsrMatrix) -> Vec<f64> {
    let n = q.nrows();
    let m = faer::Mat::<f64>::from_fn(n, n, |i, j| q.get(i, j));
    m.self_adjoint_eigenvalues(faer::Side::Lower).expect("eigenvalues")
}

fn null_dimension(q: &CsrMatrix) -> usize {
    let ev = dense_eigenvalues(q);
    let max = ev.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    ev.iter().filter(|&&l| l.abs() <= 1e-10 * max).count()
}

#[test]
fn hessian_null_space_is_exactly_the_affine_functions() {
    let g = blob(24);
    let q = g.energy_matrix(Energy::Hessian).expect("assembles");
    let scale = q.frobenius_norm();
    for (a, b, c) in [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.3, -2.0, 1.7)] {
        let u: Vec<f64> = g.positions().iter().map(|p| a + b * p[0] + c * p[1]).collect();
        let qu = q.mul_vec(&u);
        let m = qu.iter().fold(0.0f64, |x, y| x.max(y.abs()));
        assert!(m <= 1e-12 * scale, "affine not annihilated: {m}");
    }
    // The fixture mask and a finer domain have exactly the affine null space too.
    let q24 = fixture_grid().energy_matrix(Energy::Hessian).expect("assembles");
    assert_eq!(null_dimension(&q24), 3);
    // A quadratic is not annihilated.
    let u: Vec<f64> = g.positions().iter().map(|p| p[0] * p[1]).collect();
    let qu = q.mul_vec(&u);
    assert!(qu.iter().fold(0.0f64, |x, y| x.max(y.abs())) > 1e-3);
    assert_eq!(null_dimension(&q), 3);
    let q32 = blob(32).energy_matrix(Energy::Hessian).expect("assembles");
    assert_eq!(null_dimension(&q32), 3);
}

#[test]
fn nodes_no_hessian_stencil_reaches_are_reported() {
    // A thin spike: its tip lies in no 3x3 block of domain nodes, so Q_H has a zero row there
    // and the null space grows beyond the affine functions.
    let n = 12;
    let mut mask = vec![false; n * n];
    for r in 2..8 {
        for c in 2..8 {
            mask[r * n + c] = true;
        }
    }
    mask[8 * n + 4] = true; // the spike
    let g = GridDomain::new(n, n, 0.1, mask).expect("non-empty");
    let q = g.energy_matrix(Energy::Hessian).expect("assembles");
    assert!(null_dimension(&q) > 3);
    let tip = g.unknown(8, 4).expect("in domain");
    assert_eq!(q.get(tip, tip), 0.0);
    let fixed = [0, 5, 30];
    let e = InterpolationProblem::new(&g, Energy::Hessian, &fixed).unwrap_err();
    assert!(
        matches!(e, GlattError::IllPosed(ref m) if m.contains(&format!("node {tip} (row 8, column 4) is free"))),
        "{e}"
    );
    // Fixing the tip makes it well posed; smoothing never needs that (the mass term is positive).
    let fixed = [0, 5, 30, tip];
    let mut p = InterpolationProblem::new(&g, Energy::Hessian, &fixed).expect("well posed");
    p.solve(
        &[vec![0.0, 1.0, 2.0, 3.0]],
        &SolveOptions::default(),
        &mut no_progress(),
    )
    .expect("solves");
}

#[test]
fn laplacian_null_space_is_the_constants() {
    let g = blob(24);
    let q = g.energy_matrix(Energy::Laplacian).expect("assembles");
    let qu = q.mul_vec(&vec![2.5; g.num_unknowns()]);
    assert!(qu.iter().all(|v| v.abs() <= 1e-9));
    let u: Vec<f64> = g.positions().iter().map(|p| p[0]).collect();
    assert!(
        q.mul_vec(&u).iter().any(|v| v.abs() > 1e-3),
        "linear functions are not in Q_L's kernel"
    );
    assert_eq!(null_dimension(&q), 1);
}

#[test]
fn laplacian_natural_annihilates_harmonic_functions() {
    let g = blob(24);
    let n = g.num_unknowns();
    let q = g.energy_matrix(Energy::LaplacianNatural).expect("assembles");
    let interior = g.laplacian_interior();
    let boundary: Vec<usize> = (0..n).filter(|&k| !g.is_laplacian_interior(k)).collect();
    // The null space is as large as the boundary: one harmonic function per boundary value.
    assert_eq!(null_dimension(&q), boundary.len());
    // Build a discrete harmonic function from random boundary values: K_ii u_i = -K_ib u_b.
    let k = fd_graph_laplacian(&g).expect("assembles");
    let ub: Vec<f64> = (0..boundary.len())
        .map(|i| ((i * 37) % 11) as f64 / 5.0 - 1.0)
        .collect();
    let kii = k.select(&interior, &interior).expect("select").scaled(-1.0);
    let kib = k.select(&interior, &boundary).expect("select");
    let rhs = kib.mul_vec(&ub);
    let mut solver = glatt_core::DirectSolver::analyze(&kii).expect("analysis");
    solver.factorize(&kii).expect("spd");
    let (ui, _, _) = solver.solve(&kii, &rhs, 1e-14).expect("solve");
    let mut u = vec![0.0; n];
    for (&i, &v) in interior.iter().zip(&ui) {
        u[i] = v;
    }
    for (&i, &v) in boundary.iter().zip(&ub) {
        u[i] = v;
    }
    let qu = q.mul_vec(&u);
    let m = qu.iter().fold(0.0f64, |x, y| x.max(y.abs()));
    assert!(m <= 1e-9 * q.frobenius_norm(), "harmonic function not annihilated: {m}");
    // The Neumann Laplacian energy does not annihilate it.
    let ql = g.energy_matrix(Energy::Laplacian).expect("assembles");
    assert!(ql.mul_vec(&u).iter().fold(0.0f64, |x, y| x.max(y.abs())) > 1e-3);
}

fn noisy_data(g: &GridDomain) -> Vec<f64> {
    // A smooth non-affine function plus deterministic pseudo-random noise of RMS ~0.1.
    let mut state = 12345u64;
    g.positions()
        .iter()
        .map(|p| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let noise = ((state >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.35;
            (3.0 * p[0]).sin() + p[1] * p[1] + noise
        })
        .collect()
}

fn least_squares_affine(g: &GridDomain, f: &[f64]) -> Vec<f64> {
    // Normal equations for (1, x, y).
    let mut ata = [[0.0; 3]; 3];
    let mut atb = [0.0; 3];
    for (p, &v) in g.positions().iter().zip(f) {
        let row = [1.0, p[0], p[1]];
        for i in 0..3 {
            atb[i] += row[i] * v;
            for j in 0..3 {
                ata[i][j] += row[i] * row[j];
            }
        }
    }
    let m = faer::Mat::<f64>::from_fn(3, 3, |i, j| ata[i][j]);
    let rhs = faer::Mat::<f64>::from_fn(3, 1, |i, _| atb[i]);
    let x = m.partial_piv_lu().solve(&rhs);
    g.positions()
        .iter()
        .map(|p| x[(0, 0)] + x[(1, 0)] * p[0] + x[(2, 0)] * p[1])
        .collect()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn heavy_smoothing_tends_to_the_null_space_projections() {
    // Paper Figs. 1 and 3: as alpha -> 1 the smoothed function tends to the M-orthogonal
    // projection of the data onto the energy's null space.
    // Close to alpha = 1 the right-hand side (1 - alpha) M f is small against the terms of A u:
    // round-off limits the attainable f64 relative residual to about eps ||A|| ||u|| / ||b||
    // (2.6e-6 here), so ask for 1e-5.
    let g = blob(32);
    let f = noisy_data(&g);
    let opts = SolveOptions {
        tol: 1e-5,
        ..SolveOptions::default()
    };
    let alpha = 0.999;
    let solve = |e: Energy| {
        let mut p = SmoothingProblem::new(&g, e).expect("set up");
        p.solve(alpha, std::slice::from_ref(&f), &opts, &mut no_progress())
            .expect("solves")
            .values
            .remove(0)
    };
    let uh = solve(Energy::Hessian);
    let affine = least_squares_affine(&g, &f);
    let dh = max_abs_diff(&uh, &affine);
    assert!(dh < 1e-3, "hessian result is {dh} from the best-fit affine function");

    let ul = solve(Energy::Laplacian);
    let mean = f.iter().sum::<f64>() / f.len() as f64;
    let dl = ul.iter().map(|v| (v - mean).abs()).fold(0.0, f64::max);
    assert!(dl < 1e-3, "laplacian result is {dl} from the mean");

    // laplacian-natural keeps the noisy boundary: along the boundary its result deviates from a
    // smooth function by about as much as the noise, far more than the hessian result does.
    let un = solve(Energy::LaplacianNatural);
    let boundary: Vec<usize> = (0..g.num_unknowns()).filter(|&k| !g.is_laplacian_interior(k)).collect();
    let rms = |u: &[f64], v: &[f64]| {
        (boundary.iter().map(|&k| (u[k] - v[k]).powi(2)).sum::<f64>() / boundary.len() as f64).sqrt()
    };
    let smooth: Vec<f64> = (0..f.len()).map(|k| noisy_free(&g, k)).collect();
    let noise_rms = rms(&f, &smooth);
    assert!(noise_rms > 0.05, "noise rms {noise_rms}");
    // Its boundary values stay close to the noisy data; the hessian result's do not.
    let keep = rms(&un, &f);
    let moved = rms(&uh, &f);
    eprintln!("boundary rms: noise {noise_rms}, laplacian-natural - data {keep}, hessian - data {moved}");
    assert!(
        keep < 0.7 * noise_rms,
        "laplacian-natural moved the boundary by {keep} (noise rms {noise_rms})"
    );
    assert!(
        moved > noise_rms,
        "hessian boundary moved by {moved} only (noise rms {noise_rms})"
    );
    assert!(keep < 0.4 * moved, "laplacian-natural {keep} vs hessian {moved}");
}

fn noisy_free(g: &GridDomain, k: usize) -> f64 {
    let p = g.position(k);
    (3.0 * p[0]).sin() + p[1] * p[1]
}

#[test]
fn smoothing_solves_several_right_hand_sides_and_reuses_the_pattern() {
    let g = blob(24);
    let f = noisy_data(&g);
    let f2: Vec<f64> = f.iter().map(|v| 2.0 * v - 1.0).collect();
    let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("set up");
    let opts = SolveOptions::default();
    let a = p
        .solve(1e-2, &[f.clone(), f2.clone()], &opts, &mut no_progress())
        .expect("solves");
    assert_eq!(a.values.len(), 2);
    // Linearity: u(2f - 1) = 2u(f) - 1 (constants are in the null space of Q_H).
    let expect: Vec<f64> = a.values[0].iter().map(|v| 2.0 * v - 1.0).collect();
    assert!(max_abs_diff(&a.values[1], &expect) < 1e-7);
    let nnz = p.system_matrix().nnz();
    let b = p
        .solve(1e-4, std::slice::from_ref(&f), &opts, &mut no_progress())
        .expect("solves");
    assert_eq!(p.system_matrix().nnz(), nnz);
    assert!(b.stats.relative_residual <= 1e-8);
    // Smaller alpha stays closer to the data.
    assert!(rel_vec(&b.values[0], &f) < rel_vec(&a.values[0], &f));
}

#[test]
fn ill_posed_requests_are_errors() {
    let g = blob(24);
    let n = g.num_unknowns();
    let f = noisy_data(&g);
    let mut p = SmoothingProblem::new(&g, Energy::Hessian).expect("set up");
    let opts = SolveOptions::default();
    for alpha in [0.0, 1.0, -0.5, f64::NAN] {
        let e = p
            .solve(alpha, std::slice::from_ref(&f), &opts, &mut no_progress())
            .unwrap_err();
        assert!(matches!(e, GlattError::InvalidAlpha(_)), "{e}");
    }
    let mut bad = f.clone();
    bad[7] = f64::NAN;
    let e = p.solve(0.5, &[bad], &opts, &mut no_progress()).unwrap_err();
    assert!(matches!(e, GlattError::NonFinite { index: 7, .. }), "{e}");
    let e = p
        .solve(0.5, &[f[..n - 1].to_vec()], &opts, &mut no_progress())
        .unwrap_err();
    assert!(matches!(e, GlattError::LengthMismatch { .. }), "{e}");

    assert!(matches!(
        GridDomain::new(3, 3, 0.1, vec![false; 9]),
        Err(GlattError::EmptyDomain(_))
    ));
    // Interpolation: no fixed node, collinear fixed nodes, out of range, duplicates.
    assert!(matches!(
        InterpolationProblem::new(&g, Energy::Laplacian, &[]),
        Err(GlattError::IllPosed(_))
    ));
    // Fixed nodes along one grid row: collinear.
    let (r0, _) = g.nodes()[n / 2];
    let row: Vec<usize> = (0..n).filter(|&k| g.nodes()[k].0 == r0).collect();
    assert!(row.len() >= 3);
    let e = InterpolationProblem::new(&g, Energy::Hessian, &row).unwrap_err();
    assert!(
        matches!(e, GlattError::IllPosed(ref m) if m.contains("collinear")),
        "{e}"
    );
    // ... which is enough for the Laplacian.
    let mut ok = InterpolationProblem::new(&g, Energy::Laplacian, &row).expect("well posed");
    let vals = vec![1.0; row.len()];
    let sol = ok.solve(&[vals], &opts, &mut no_progress()).expect("solves");
    assert!(
        sol.values[0].iter().all(|v| (v - 1.0).abs() < 1e-6),
        "constant data gives a constant"
    );
    assert!(matches!(
        InterpolationProblem::new(&g, Energy::Hessian, &[0, n]),
        Err(GlattError::IndexOutOfRange { index, .. }) if index == n
    ));
    assert!(matches!(
        InterpolationProblem::new(&g, Energy::Hessian, &[0, 3, 0]),
        Err(GlattError::InvalidInput(_))
    ));
    // laplacian-natural with a handful of scattered values: harmonic functions remain free.
    let few = [0, n / 3, n / 2, n - 1];
    let mut p = InterpolationProblem::new(&g, Energy::LaplacianNatural, &few).expect("structurally fine");
    let e = p
        .solve(&[vec![0.0, 1.0, 2.0, 3.0]], &opts, &mut no_progress())
        .unwrap_err();
    assert!(matches!(e, GlattError::IllPosed(_)), "{e}");
    // ... but with the whole boundary fixed it is well posed.
    let boundary: Vec<usize> = (0..n).filter(|&k| !g.is_laplacian_interior(k)).collect();
    let vals: Vec<f64> = boundary.iter().map(|&k| g.position(k)[0]).collect();
    let mut p = InterpolationProblem::new(&g, Energy::LaplacianNatural, &boundary).expect("well posed");
    let sol = p.solve(&[vals], &opts, &mut no_progress()).expect("solves");
    // Linear boundary data gives the linear (harmonic) function.
    for (k, v) in sol.values[0].iter().enumerate() {
        assert!((v - g.position(k)[0]).abs() < 1e-6);
    }
}

#[test]
fn hessian_interpolation_reproduces_affine_data_from_three_points() {
    let g = blob(32);
    let n = g.num_unknowns();
    let fixed = [0, n / 2, n - 1];
    let f = |p: [f64; 2]| 0.5 - 2.0 * p[0] + 3.0 * p[1];
    let vals: Vec<f64> = fixed.iter().map(|&k| f(g.position(k))).collect();
    let mut p = InterpolationProblem::new(&g, Energy::Hessian, &fixed).expect("well posed");
    for solver in [SolverKind::Direct, SolverKind::Pcg] {
        let opts = SolveOptions {
            solver,
            tol: 1e-12,
            max_iterations: Some(200_000),
            ..SolveOptions::default()
        };
        let sol = p
            .solve(std::slice::from_ref(&vals), &opts, &mut no_progress())
            .expect("solves");
        for (k, v) in sol.values[0].iter().enumerate() {
            assert!((v - f(g.position(k))).abs() < 1e-6, "{solver} at {k}: {v}");
        }
    }
}

/// The radial minimiser of the Hessian energy on the annulus `r1 < r < r2` with `u(r1) = 1`,
/// `u(r2) = 0` and the natural conditions `u_rr(r1) = u_rr(r2) = 0`.
///
/// Radial biharmonic functions are `a + b r^2 + c ln r + d r^2 ln r`; with
/// `u_rr = 2b - c / r^2 + d (2 ln r + 3)` the four conditions give a 4x4 linear system.
fn annulus_solution(r1: f64, r2: f64) -> impl Fn(f64) -> f64 {
    let row_u = |r: f64| [1.0, r * r, r.ln(), r * r * r.ln()];
    let row_urr = |r: f64| [0.0, 2.0, -1.0 / (r * r), 2.0 * r.ln() + 3.0];
    let rows = [row_u(r1), row_u(r2), row_urr(r1), row_urr(r2)];
    let m = faer::Mat::<f64>::from_fn(4, 4, |i, j| rows[i][j]);
    let rhs = faer::Mat::<f64>::from_fn(4, 1, |i, _| if i == 0 { 1.0 } else { 0.0 });
    let x = m.partial_piv_lu().solve(&rhs);
    let c = [x[(0, 0)], x[(1, 0)], x[(2, 0)], x[(3, 0)]];
    move |r: f64| c[0] + c[1] * r * r + c[2] * r.ln() + c[3] * r * r * r.ln()
}

#[test]
fn annulus_interpolation_converges_to_the_radial_minimiser() {
    // Paper Fig. 10.
    let (r1, r2) = (0.2, 0.45);
    let exact = annulus_solution(r1, r2);
    // The analytic solution really satisfies its conditions.
    assert!((exact(r1) - 1.0).abs() < 1e-12 && exact(r2).abs() < 1e-12);
    let eps = 1e-5;
    let urr = |r: f64| (exact(r + eps) - 2.0 * exact(r) + exact(r - eps)) / (eps * eps);
    assert!(urr(r1 + 1e-4).abs() < 1e-2 && urr(r2 - 1e-4).abs() < 1e-2);

    let mut errors = Vec::new();
    for n in [33usize, 65, 129] {
        let h = 1.0 / (n - 1) as f64;
        let g = GridDomain::from_fn(n, n, h, |x, y| {
            let r = (x - 0.5).hypot(y - 0.5);
            (r1..=r2).contains(&r)
        })
        .expect("annulus");
        let radius = |k: usize| {
            let p = g.position(k);
            (p[0] - 0.5).hypot(p[1] - 0.5)
        };
        // Fix the outermost layer of nodes on both circles to the exact solution.
        let fixed: Vec<usize> = (0..g.num_unknowns()).filter(|&k| !g.is_hessian_interior(k)).collect();
        let vals: Vec<f64> = fixed.iter().map(|&k| exact(radius(k))).collect();
        let mut p = InterpolationProblem::new(&g, Energy::Hessian, &fixed).expect("well posed");
        let sol = p
            .solve(&[vals], &SolveOptions::default(), &mut no_progress())
            .expect("solves");
        let err = (0..g.num_unknowns())
            .map(|k| (sol.values[0][k] - exact(radius(k))).abs())
            .fold(0.0, f64::max);
        errors.push(err);
    }
    // The error falls under refinement: measured 0.0113 / 0.0080 / 0.0059, about h^0.45 in the
    // max norm (each halving at most 0.8 times the error before).
    eprintln!("annulus max errors for h = 1/32, 1/64, 1/128: {errors:?}");
    assert!(errors[0] < 0.05, "errors {errors:?}");
    assert!(errors[1] < 0.8 * errors[0], "errors {errors:?}");
    assert!(errors[2] < 0.8 * errors[1], "errors {errors:?}");
}
