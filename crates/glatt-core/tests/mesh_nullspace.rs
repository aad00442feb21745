//! Null spaces of the mesh energies (paper section 4.4): on planar meshes `hessian` annihilates
//! exactly the affine functions, `laplacian` only the constants, `laplacian-natural` every
//! discrete harmonic function.

mod mesh_common;

use glatt_core::{CsrMatrix, DirectSolver, Discretization, Energy, TriMesh};
use mesh_common::{load, symmetric_eigenvalues, Lcg};

fn norm(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// `||Q u|| / (||Q||_F ||u||)`.
fn relative_energy_residual(q: &CsrMatrix, u: &[f64]) -> f64 {
    norm(&q.mul_vec(u)) / (q.frobenius_norm() * norm(u))
}

/// The number of eigenvalues below `1e-10 λ_max`, after checking there is a clear gap.
fn null_dimension(q: &CsrMatrix) -> usize {
    let ev = symmetric_eigenvalues(q);
    let max = ev.last().copied().unwrap_or(0.0);
    let k = ev.iter().filter(|&&l| l.abs() <= 1e-10 * max).count();
    assert!(ev[k] > 1e-7 * max, "no clear gap: λ_{k} = {} vs λ_max = {max}", ev[k]);
    k
}

#[test]
fn hessian_annihilates_affine_functions_on_planar_meshes() {
    for file in ["planexy.off", "grid.off", "bump-domain.obj"] {
        let mesh = load(file);
        let q = mesh.energy_matrix(Energy::Hessian).expect("Q_H");
        let p = mesh.planar_positions().expect("planar");
        let affine = [
            vec![1.0; p.len()],
            p.iter().map(|x| x[0]).collect(),
            p.iter().map(|x| x[1]).collect(),
            p.iter().map(|x| 2.0 - 0.3 * x[0] + 1.7 * x[1]).collect::<Vec<f64>>(),
        ];
        for u in &affine {
            let r = relative_energy_residual(&q, u);
            assert!(r < 1e-13, "{file}: affine function has residual {r:e}");
        }
        // A quadratic is not in the null space: u = x^2 + xy has |Hess u|_F^2 = 6, so its energy
        // approaches 6 |Ω| (a little less: the boundary ring carries no Hessian).
        let quad: Vec<f64> = p.iter().map(|x| x[0] * x[0] + x[0] * x[1]).collect();
        let e: f64 = quad.iter().zip(q.mul_vec(&quad)).map(|(a, b)| a * b).sum();
        let area: f64 = mesh.face_areas().iter().sum();
        assert!(
            e > 0.5 * 6.0 * area && e < 1.05 * 6.0 * area,
            "{file}: E = {e}, 6|Ω| = {}",
            6.0 * area
        );
    }
}

/// A `k x k` grid of the unit square, each cell split along a random diagonal, inner nodes
/// jittered. Unless `ears`, the four corner cells are split through the corner, so that no
/// triangle has three boundary vertices.
fn jittered_grid(k: usize, seed: u64, ears: bool) -> TriMesh {
    let mut rng = Lcg(seed);
    let h = 1.0 / (k - 1) as f64;
    let mut p = Vec::new();
    for r in 0..k {
        for c in 0..k {
            let inner = r > 0 && c > 0 && r + 1 < k && c + 1 < k;
            let (jx, jy) = if inner {
                (0.3 * h * (rng.next_f64() - 0.5), 0.3 * h * (rng.next_f64() - 0.5))
            } else {
                (0.0, 0.0)
            };
            p.push([c as f64 * h + jx, r as f64 * h + jy]);
        }
    }
    let mut f = Vec::new();
    for r in 0..k - 1 {
        for c in 0..k - 1 {
            let (a, b, cc, d) = (r * k + c, r * k + c + 1, (r + 1) * k + c + 1, (r + 1) * k + c);
            let coin = rng.next_f64() < 0.5;
            let last = k - 2;
            let through_a = match (r, c) {
                (0, 0) => !ears,
                (0, x) if x == last => ears,
                (y, 0) if y == last => ears,
                (y, x) if y == last && x == last => !ears,
                _ => coin,
            };
            if through_a {
                f.extend([[a, b, cc], [a, cc, d]]);
            } else {
                f.extend([[a, b, d], [b, cc, d]]);
            }
        }
    }
    TriMesh::new_planar(&p, &f).expect("valid grid")
}

#[test]
fn hessian_null_space_is_exactly_three_dimensional() {
    let q = load("grid.off").hessian_energy().expect("Q_H");
    assert_eq!(null_dimension(&q), 3, "grid.off");
    for seed in [1, 2, 3] {
        let q = jittered_grid(11, seed, false).hessian_energy().expect("Q_H");
        assert_eq!(null_dimension(&q), 3, "jittered grid {seed}");
    }
    // A corner triangle with three boundary vertices ("ear") touches no interior vertex: the hat
    // function of its corner is invisible to the energy, one extra null mode per ear.
    let q = jittered_grid(11, 1, true).hessian_energy().expect("Q_H");
    assert_eq!(null_dimension(&q), 3 + 4, "four ears");
    // planexy.off is too coarse (9 interior vertices for 25 unknowns): its null space holds the
    // affine functions and two more modes, exactly as libigl's matrix (the fixtures agree).
    let q = load("planexy.off").hessian_energy().expect("Q_H");
    assert_eq!(null_dimension(&q), 5, "planexy.off");
}

#[test]
fn laplacian_null_space_is_the_constants() {
    for file in ["planexy.off", "grid.off"] {
        let mesh = load(file);
        let q = mesh.laplacian_energy_neumann().expect("Q_L");
        assert_eq!(null_dimension(&q), 1, "{file}");
        assert!(relative_energy_residual(&q, &vec![1.0; mesh.num_vertices()]) < 1e-13);
        let x: Vec<f64> = mesh.positions().iter().map(|p| p[0]).collect();
        assert!(
            relative_energy_residual(&q, &x) > 1e-4,
            "{file}: linear functions are penalised"
        );
    }
}

/// A discrete harmonic function with random boundary values: `L(i,i) u_i = -L(i,b) u_b`.
fn random_harmonic(mesh: &TriMesh, seed: u64) -> Vec<f64> {
    let l = mesh.cotmatrix().expect("L");
    let interior = mesh.interior_vertices();
    let boundary = mesh.boundary_vertices();
    let mut rng = Lcg(seed);
    let ub: Vec<f64> = boundary.iter().map(|_| rng.next_f64() - 0.5).collect();
    // -L(i,i) is positive definite; -L(i,i) u_i = L(i,b) u_b.
    let lii = l.select(&interior, &interior).expect("L(i,i)").scaled(-1.0);
    let lib = l.select(&interior, &boundary).expect("L(i,b)");
    let rhs = lib.mul_vec(&ub);
    let mut solver = DirectSolver::analyze(&lii).expect("analyze");
    solver.factorize(&lii).expect("spd");
    let (ui, _, _) = solver.solve(&lii, &rhs, 1e-13).expect("solve");
    let mut u = vec![0.0; mesh.num_vertices()];
    for (k, &v) in interior.iter().enumerate() {
        u[v] = ui[k];
    }
    for (k, &v) in boundary.iter().enumerate() {
        u[v] = ub[k];
    }
    u
}

#[test]
fn laplacian_natural_annihilates_discrete_harmonic_functions() {
    for (k, file) in ["planexy.off", "grid.off", "bump-domain.obj", "snail.obj"]
        .into_iter()
        .enumerate()
    {
        let mesh = load(file);
        let qn = mesh.laplacian_energy_natural().expect("Q_Ln");
        let q = mesh.laplacian_energy_neumann().expect("Q_L");
        for seed in 0..3 {
            let u = random_harmonic(&mesh, 17 + seed + 100 * k as u64);
            let r = relative_energy_residual(&qn, &u);
            assert!(r < 1e-12, "{file}: harmonic function has Q_Ln residual {r:e}");
            // The Neumann energy does not forgive non-constant harmonic functions.
            assert!(relative_energy_residual(&q, &u) > 1e-6, "{file}");
        }
    }
}

#[test]
fn laplacian_natural_null_space_has_one_dimension_per_boundary_vertex() {
    for file in ["planexy.off", "grid.off"] {
        let mesh = load(file);
        let q = mesh.laplacian_energy_natural().expect("Q_Ln");
        assert_eq!(null_dimension(&q), mesh.boundary_vertices().len(), "{file}");
    }
}

#[test]
fn energies_are_positive_semidefinite() {
    for file in ["planexy.off", "grid.off"] {
        let mesh = load(file);
        for e in Energy::ALL {
            let ev = symmetric_eigenvalues(&mesh.energy_matrix(e).expect("Q"));
            let max = ev.last().copied().unwrap_or(0.0);
            assert!(ev[0] >= -1e-12 * max, "{file} {e}: λ_min = {}", ev[0]);
        }
    }
}
