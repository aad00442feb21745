//! Paper Fig. 8: interpolating scattered samples of a quadratic on a square with holes. With
//! zero-Neumann boundary conditions (`laplacian`, eq. (22)) the holes distort the solution; the
//! Hessian energy's natural boundary conditions (eq. (26)) barely notice them.

mod mesh_common;

use glatt_core::{CsrMatrix, DirectSolver, Discretization, Energy, MeshWarning, TriMesh};
use mesh_common::Lcg;

const HOLES: [([f64; 2], f64); 2] = [([0.32, 0.36], 0.13), ([0.7, 0.66], 0.11)];

fn quadratic(p: [f64; 2]) -> f64 {
    1.5 * (p[0] - 0.5).powi(2) - (p[1] - 0.4).powi(2) + 0.8 * p[0] * p[1]
}

/// The unit square as a `k x k` grid of nodes, triangles with their centroid in a hole removed
/// (their vertices stay in the numbering, unreferenced), then "ears" (triangles whose three
/// vertices are all on the boundary) clipped until none is left: an ear's corner shares no face
/// with an interior vertex, so no Hessian row sees it and it would be an extra null mode.
fn square_with_holes(k: usize) -> TriMesh {
    let h = 1.0 / (k - 1) as f64;
    let p: Vec<[f64; 2]> = (0..k * k).map(|i| [(i % k) as f64 * h, (i / k) as f64 * h]).collect();
    let in_hole = |q: [f64; 2]| HOLES.iter().any(|(c, r)| (q[0] - c[0]).hypot(q[1] - c[1]) < *r);
    let mut f = Vec::new();
    for r in 0..k - 1 {
        for c in 0..k - 1 {
            let (a, b, cc, d) = (r * k + c, r * k + c + 1, (r + 1) * k + c + 1, (r + 1) * k + c);
            let tris = if (r + c) % 2 == 0 {
                [[a, b, cc], [a, cc, d]]
            } else {
                [[a, b, d], [b, cc, d]]
            };
            for t in tris {
                let centroid = [
                    (p[t[0]][0] + p[t[1]][0] + p[t[2]][0]) / 3.0,
                    (p[t[0]][1] + p[t[1]][1] + p[t[2]][1]) / 3.0,
                ];
                if !in_hole(centroid) {
                    f.push(t);
                }
            }
        }
    }
    loop {
        let mesh = TriMesh::new_planar(&p, &f).expect("valid mesh");
        let file_boundary: Vec<bool> = (0..p.len())
            .map(|i| mesh.system_index(i).is_some_and(|s| mesh.is_boundary_vertex(s)))
            .collect();
        let before = f.len();
        f.retain(|t| !t.iter().all(|&v| file_boundary[v]));
        if f.len() == before {
            return mesh;
        }
    }
}

/// Minimises `u^T Q u` subject to `u_k = g_k` by eliminating the fixed unknowns:
/// `Q_ff u_f = -Q_fk g_k`.
fn interpolate(q: &CsrMatrix, fixed: &[usize], g: &[f64]) -> Vec<f64> {
    let n = q.nrows();
    let mut is_fixed = vec![false; n];
    fixed.iter().for_each(|&k| is_fixed[k] = true);
    let free: Vec<usize> = (0..n).filter(|&i| !is_fixed[i]).collect();
    let qff = q.select(&free, &free).expect("Q_ff");
    let qfk = q.select(&free, fixed).expect("Q_fk");
    let rhs: Vec<f64> = qfk.mul_vec(g).iter().map(|x| -x).collect();
    let mut s = DirectSolver::analyze(&qff).expect("analyze");
    s.factorize(&qff).expect("well posed");
    let (uf, _, _) = s.solve(&qff, &rhs, 1e-10).expect("solve");
    let mut u = vec![0.0; n];
    for (k, &i) in free.iter().enumerate() {
        u[i] = uf[k];
    }
    for (k, &i) in fixed.iter().enumerate() {
        u[i] = g[k];
    }
    u
}

fn rms(errors: impl Iterator<Item = f64>) -> f64 {
    let (s, c) = errors.fold((0.0, 0usize), |(s, c), e| (s + e * e, c + 1));
    assert!(c > 0);
    (s / c as f64).sqrt()
}

#[test]
fn hessian_reproduces_a_quadratic_near_holes_far_better_than_laplacian() {
    let mesh = square_with_holes(41);
    assert!(matches!(
        mesh.warnings().first(),
        Some(MeshWarning::UnreferencedVertices { .. })
    ));
    assert_eq!(mesh.boundary_components().len(), 3, "outer square and two holes");
    let p = mesh.planar_positions().expect("planar");
    let n = p.len();
    // 40 scattered samples, none on a hole's rim.
    let mut rng = Lcg(8);
    let near_hole = |q: [f64; 2], w: f64| HOLES.iter().any(|(c, r)| (q[0] - c[0]).hypot(q[1] - c[1]) < r + w);
    let mut fixed = Vec::new();
    while fixed.len() < 40 {
        let v = (rng.next_f64() * n as f64) as usize;
        if !fixed.contains(&v) && !near_hole(p[v], 0.05) {
            fixed.push(v);
        }
    }
    let g: Vec<f64> = fixed.iter().map(|&v| quadratic(p[v])).collect();
    let exact: Vec<f64> = p.iter().map(|&q| quadratic(q)).collect();
    let error_near_holes = |energy: Energy| {
        let q = mesh.energy_matrix(energy).expect("Q");
        let u = interpolate(&q, &fixed, &g);
        for (k, &v) in fixed.iter().enumerate() {
            assert_eq!(u[v], g[k]);
        }
        let near = (0..n).filter(|&v| near_hole(p[v], 0.08));
        rms(near.map(|v| u[v] - exact[v]))
    };
    let eh = error_near_holes(Energy::Hessian);
    let el = error_near_holes(Energy::Laplacian);
    eprintln!(
        "RMS error near the holes: hessian {eh:.3e}, laplacian {el:.3e}, ratio {:.1}",
        el / eh
    );
    assert!(el > 5.0 * eh, "hessian {eh:e} should be far below laplacian {el:e}");
    // The quadratic's range is about 1: hessian's error is small in absolute terms too.
    assert!(eh < 0.02, "hessian error {eh}");
}
