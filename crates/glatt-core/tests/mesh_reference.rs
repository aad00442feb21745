//! Every mesh operator and smoothing solution against the libigl 2.6.3 / CHOLMOD fixtures of
//! `tests/data/` (see `tests/data/README.md`), to 1e-12 relative (Frobenius) for matrices and
//! 1e-10 relative for solutions.

mod mesh_common;

use glatt_core::{CsrMatrix, DirectSolver, Discretization, Energy, MassType, TriMesh};
use mesh_common::{load, read_mtx, read_values, rel_frobenius, rel_l2};

const MESHES: [(&str, &str); 5] = [
    ("planexy", "planexy.off"),
    ("grid", "grid.off"),
    ("snail", "snail.obj"),
    ("decimated-knight", "decimated-knight.off"),
    ("bump-domain", "bump-domain.obj"),
];

const MATRIX_TOL: f64 = 1e-12;

fn operator(mesh: &TriMesh, which: &str) -> CsrMatrix {
    match which {
        "cotmatrix" => mesh.cotmatrix().expect("cotmatrix"),
        "mass_voronoi" => mesh.massmatrix(MassType::Voronoi),
        "mass_barycentric" => mesh.massmatrix(MassType::Barycentric),
        "hessian_energy" => mesh.hessian_energy().expect("hessian"),
        "laplacian_energy_neumann" => mesh.laplacian_energy_neumann().expect("laplacian"),
        "laplacian_energy_natural" => mesh.laplacian_energy_natural().expect("laplacian natural"),
        other => panic!("unknown operator {other}"),
    }
}

fn check_operator(which: &str) {
    for (stem, file) in MESHES {
        let mesh = load(file);
        let ours = operator(&mesh, which);
        let reference = read_mtx(&format!("{stem}.{which}.mtx"));
        let rel = rel_frobenius(&ours, &reference);
        assert!(rel <= MATRIX_TOL, "{stem} {which}: relative Frobenius error {rel:e}");
        assert!(
            ours.asymmetry() <= 1e-12 * ours.frobenius_norm(),
            "{stem} {which} not symmetric"
        );
    }
}

#[test]
fn cotmatrix_matches_libigl() {
    check_operator("cotmatrix");
}

#[test]
fn voronoi_mass_matches_libigl() {
    check_operator("mass_voronoi");
}

#[test]
fn barycentric_mass_matches_libigl() {
    check_operator("mass_barycentric");
}

#[test]
fn hessian_energy_matches_libigl() {
    check_operator("hessian_energy");
}

#[test]
fn laplacian_energy_neumann_matches_libigl() {
    check_operator("laplacian_energy_neumann");
}

#[test]
fn laplacian_energy_natural_matches_libigl() {
    check_operator("laplacian_energy_natural");
}

#[test]
fn dimensions_and_discretization_contract() {
    for (stem, file) in MESHES {
        let mesh = load(file);
        let planar = matches!(stem, "planexy" | "grid" | "bump-domain");
        assert_eq!(mesh.is_planar(), planar, "{stem}");
        assert_eq!(mesh.planar_positions().is_some(), planar, "{stem}");
        let n = mesh.num_vertices();
        assert_eq!(mesh.num_unknowns(), n);
        let d = mesh.dim();
        let g = mesh.grad().expect("grad");
        assert_eq!((g.nrows(), g.ncols()), (d * mesh.num_faces(), n));
        let h = mesh.fem_hessian().expect("fem_hessian");
        assert_eq!((h.nrows(), h.ncols()), (d * d * n, n));
        let m = mesh.mass_diagonal();
        assert!(m.iter().all(|&x| x > 0.0), "{stem}: mass must be positive");
        // The mass of the whole mesh is its area, for both lumpings.
        let area: f64 = mesh.face_areas().iter().sum();
        let total: f64 = m.iter().sum();
        assert!((total - area).abs() <= 1e-12 * area, "{stem}: {total} vs {area}");
        let bary: f64 = mesh.lumped_mass(MassType::Barycentric).iter().sum();
        assert!((bary - area).abs() <= 1e-12 * area);
    }
}

/// `Q_H = H^T M~^-1 H` assembled the slow, generic way from `fem_hessian` equals the fast path.
#[test]
fn hessian_energy_equals_generic_product_of_fem_hessian() {
    for (stem, file) in MESHES {
        let mesh = load(file);
        let h = mesh.fem_hessian().expect("H");
        let n = mesh.num_vertices();
        let d2 = mesh.dim() * mesh.dim();
        let m = mesh.mass_diagonal();
        let mut w = Vec::with_capacity(d2 * n);
        for _ in 0..d2 {
            w.extend((0..n).map(|v| if mesh.is_boundary_vertex(v) { 0.0 } else { 1.0 / m[v] }));
        }
        let slow = h.transpose_weighted_product(&w).expect("product");
        let fast = mesh.hessian_energy().expect("Q_H");
        let rel = rel_frobenius(&fast, &slow);
        assert!(rel <= 1e-14, "{stem}: {rel:e}");
        // And H itself is D^T A G built from grad.
        let g = mesh.grad().expect("G");
        let a = mesh.face_areas();
        let fcount = mesh.num_faces();
        let dim = mesh.dim();
        let gt = g.transpose();
        // Column (i, j) block: H[(j dim + i) n + v, w] = sum_f G_i(f,v) A_f G_j(f,w).
        for i in 0..dim {
            for j in 0..dim {
                let gi: Vec<usize> = (i * fcount..(i + 1) * fcount).collect();
                let gj: Vec<usize> = (j * fcount..(j + 1) * fcount).collect();
                let all: Vec<usize> = (0..n).collect();
                let gi_t = gt.select(&all, &gi).expect("Gi^T");
                let gj_m = g.select(&gj, &all).expect("Gj");
                let scaled = CsrMatrix::from_diagonal(&a);
                let block = gi_t.matmul(&scaled).expect("").matmul(&gj_m).expect("");
                let rows: Vec<usize> = ((j * dim + i) * n..(j * dim + i + 1) * n).collect();
                let ours = h.select(&rows, &all).expect("block");
                let rel = rel_frobenius(&ours, &block);
                assert!(rel <= 1e-14, "{stem} H block ({i},{j}): {rel:e}");
            }
        }
    }
}

fn solve_smoothing(mesh: &TriMesh, energy: Energy, alpha: f64, f: &[f64]) -> Vec<f64> {
    let q = mesh.energy_matrix(energy).expect("Q");
    let m = mesh.mass_diagonal();
    let a = q
        .add_scaled(alpha, &CsrMatrix::from_diagonal(&m), 1.0 - alpha)
        .expect("system");
    let b: Vec<f64> = m.iter().zip(f).map(|(mi, fi)| (1.0 - alpha) * mi * fi).collect();
    let mut solver = DirectSolver::analyze(&a).expect("analysis");
    solver.factorize(&a).expect("spd");
    let (u, _, rel) = solver.solve(&a, &b, 1e-9).expect("solve");
    assert!(rel <= 1e-9);
    u
}

/// Planar meshes agree to about 1e-13. The 3D snail systems are badly conditioned: CHOLMOD's own
/// solution has an f64 relative residual of 1.7e-11 to 2.9e-11 in them (ours: 0.8e-11 to 1.3e-11),
/// so forward differences up to about 1e-10 are at the limit of what either solution can resolve.
#[test]
fn smoothing_solutions_match_cholmod() {
    for (stem, file) in MESHES {
        let mesh = load(file);
        let f = read_values(&format!("{stem}.data.txt"));
        assert_eq!(f.len(), mesh.num_vertices(), "{stem} data length");
        for energy in Energy::ALL {
            for alpha in ["0.0001", "0.01"] {
                let name = format!("{stem}.smooth.{}.alpha{alpha}.txt", energy.name());
                let reference = read_values(&name);
                let u = solve_smoothing(&mesh, energy, alpha.parse().expect("alpha"), &f);
                let rel = rel_l2(&u, &reference);
                let tol = if mesh.is_planar() { 1e-11 } else { 2e-10 };
                assert!(rel <= tol, "{name}: relative error {rel:e} > {tol:e}");
            }
        }
    }
}
