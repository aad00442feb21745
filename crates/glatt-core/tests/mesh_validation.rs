//! Mesh validation on hand-made meshes: typed errors that name the vertex or face, warnings for
//! what is accepted, unreferenced vertices excluded from the system, boundary and components.

use glatt_core::{CsrMatrix, DirectSolver, Discretization, Energy, GlattError, MeshDefect, MeshWarning, TriMesh};

/// The unit square as two triangles.
fn square() -> (Vec<[f64; 3]>, Vec<[usize; 3]>) {
    (
        vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
        vec![[0, 1, 2], [0, 2, 3]],
    )
}

fn defect(p: &[[f64; 3]], f: &[[usize; 3]]) -> MeshDefect {
    TriMesh::validate(p, f).expect_err("must be rejected")
}

#[test]
fn non_finite_coordinates_name_the_vertex() {
    let (mut p, f) = square();
    p[2][1] = f64::NAN;
    assert!(matches!(
        defect(&p, &f),
        MeshDefect::NonFiniteCoordinate {
            vertex: 2,
            axis: 'y',
            ..
        }
    ));
    let err = TriMesh::from_xyz(&p, &f).expect_err("NaN");
    assert!(matches!(err, GlattError::NonFinite { index: 2, .. }), "{err}");
    assert!(err.to_string().contains("vertex 2"), "{err}");
    p[2][1] = 1.0;
    p[3][2] = f64::INFINITY;
    assert!(matches!(
        defect(&p, &f),
        MeshDefect::NonFiniteCoordinate {
            vertex: 3,
            axis: 'z',
            ..
        }
    ));
    // Also on an unreferenced vertex: the data is broken.
    let (mut p, f) = square();
    p.push([f64::NEG_INFINITY, 0.0, 0.0]);
    assert!(matches!(
        defect(&p, &f),
        MeshDefect::NonFiniteCoordinate { vertex: 4, .. }
    ));
}

#[test]
fn bad_indices_name_the_face() {
    let (p, mut f) = square();
    f[1] = [0, 2, 7];
    assert_eq!(
        defect(&p, &f),
        MeshDefect::IndexOutOfRange {
            face: 1,
            index: 7,
            num_vertices: 4
        }
    );
    let e = TriMesh::from_xyz(&p, &f).expect_err("bad index");
    assert!(
        matches!(&e, GlattError::InvalidMesh(m) if m.contains("face 1") && m.contains("vertex 7")),
        "{e}"
    );
    f[1] = [0, 2, 2];
    assert_eq!(defect(&p, &f), MeshDefect::RepeatedIndex { face: 1, index: 2 });
    f[1] = [3, 2, 3];
    assert_eq!(defect(&p, &f), MeshDefect::RepeatedIndex { face: 1, index: 3 });
}

#[test]
fn zero_area_faces_are_rejected() {
    // Collinear corners.
    let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let f = vec![[0, 1, 3], [0, 1, 2]];
    assert_eq!(
        defect(&p, &f),
        MeshDefect::ZeroArea {
            face: 1,
            a: 0,
            b: 1,
            c: 2
        }
    );
    // Coincident corners (distinct indices, same position).
    let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
    assert!(matches!(defect(&p, &[[0, 1, 2]]), MeshDefect::ZeroArea { face: 0, .. }));
    // Nearly collinear in 3D (angle ~1e-17 rad).
    let p = vec![[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0 + 1e-17]];
    assert!(matches!(defect(&p, &[[0, 1, 2]]), MeshDefect::ZeroArea { .. }));
    let e = TriMesh::from_xyz(&p, &[[0, 1, 2]]).expect_err("zero area");
    assert!(
        e.to_string().contains("face 0") && e.to_string().contains("zero area"),
        "{e}"
    );
    // Coordinates so large the area overflows.
    let p = vec![[0.0, 0.0, 0.0], [1e300, 0.0, 0.0], [0.0, 1e300, 0.0]];
    assert!(matches!(
        defect(&p, &[[0, 1, 2]]),
        MeshDefect::NonFiniteGeometry { face: 0 }
    ));
}

#[test]
fn non_manifold_edges_are_rejected() {
    // Three triangles on edge (0, 1).
    let p = vec![
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.5, 1.0, 0.0],
        [0.5, -1.0, 0.0],
        [0.5, 0.0, 1.0],
    ];
    let f = vec![[0, 1, 2], [1, 0, 3], [0, 1, 4]];
    assert_eq!(defect(&p, &f), MeshDefect::NonManifoldEdge { a: 0, b: 1, faces: 3 });
    // A duplicated face is the same problem... with an unreferenced vertex shifting numbers, the
    // message still gives file indices.
    let p = vec![[9.0, 9.0, 9.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let f = vec![[1, 2, 3], [1, 2, 3], [3, 2, 1]];
    let e = TriMesh::from_xyz(&p, &f).expect_err("non-manifold");
    assert!(e.to_string().contains("(1, 2)"), "{e}");
}

#[test]
fn bowtie_vertices_are_warned_about() {
    // Two triangles sharing only vertex 2 (a bowtie), after an unreferenced vertex 0.
    let p = vec![
        [9.0, 9.0, 0.0],
        [0.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 2.0, 0.0],
        [2.0, 0.0, 0.0],
        [2.0, 2.0, 0.0],
    ];
    let f = vec![[1, 2, 3], [2, 4, 5]];
    let mesh = TriMesh::from_xyz(&p, &f).expect("accepted");
    let w = mesh
        .warnings()
        .iter()
        .find(|w| matches!(w, MeshWarning::NonManifoldVertices { .. }))
        .expect("warned");
    assert_eq!(
        w,
        &MeshWarning::NonManifoldVertices {
            count: 1,
            first: vec![2]
        }
    );
    assert!(w.to_string().contains("non-manifold"), "{w}");
    // A closed fan (every vertex of a disk, its centre included) is manifold.
    let (sq, sf) = square();
    let ok = TriMesh::from_xyz(&sq, &sf).expect("square");
    assert!(ok.warnings().is_empty(), "{:?}", ok.warnings());
    let mut fan = vec![[0.0, 0.0, 0.0]];
    fan.extend((0..6).map(|k| {
        let t = k as f64 * std::f64::consts::PI / 3.0;
        [t.cos(), t.sin(), 0.0]
    }));
    let faces: Vec<[usize; 3]> = (0..6).map(|k| [0, 1 + k, 1 + (k + 1) % 6]).collect();
    assert!(TriMesh::from_xyz(&fan, &faces).expect("fan").warnings().is_empty());
    // A closed surface (a tetrahedron) is manifold at every vertex.
    let tet = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let tf = vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    assert!(TriMesh::from_xyz(&tet, &tf).expect("tetrahedron").warnings().is_empty());
    // Two tetrahedra sharing one vertex: pinched there.
    let mut two = tet.clone();
    two.extend([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]);
    let mut f2 = tf.clone();
    f2.extend([[0, 4, 5], [0, 6, 4], [0, 5, 6], [4, 6, 5]]);
    let pinched = TriMesh::from_xyz(&two, &f2).expect("double tetrahedron");
    assert_eq!(
        pinched.warnings(),
        &[MeshWarning::NonManifoldVertices {
            count: 1,
            first: vec![0]
        }]
    );
}

#[test]
fn empty_meshes_are_rejected() {
    assert_eq!(defect(&[], &[]), MeshDefect::Empty { vertices: 0 });
    let (p, _) = square();
    assert!(matches!(TriMesh::from_xyz(&p, &[]), Err(GlattError::EmptyDomain(_))));
}

#[test]
fn unreferenced_vertices_are_kept_in_numbering_but_left_out_of_the_system() {
    // A fan of 6 triangles around vertex 1, with unreferenced vertices 0 and 5.
    let mut p = vec![[5.0, 5.0, 0.0], [0.0, 0.0, 0.0]];
    let mut ring = Vec::new();
    for k in 0..6 {
        let t = k as f64 * std::f64::consts::PI / 3.0;
        if k == 3 {
            p.push([7.0, 7.0, 0.0]); // file vertex 5: unreferenced
        }
        ring.push(p.len());
        p.push([t.cos(), t.sin(), 0.0]);
    }
    let f: Vec<[usize; 3]> = (0..6).map(|k| [1, ring[k], ring[(k + 1) % 6]]).collect();
    let mesh = TriMesh::from_xyz(&p, &f).expect("valid");
    assert_eq!(mesh.num_file_vertices(), 9);
    assert_eq!(mesh.num_vertices(), 7);
    assert_eq!(mesh.unreferenced_vertices(), vec![0, 5]);
    assert_eq!(mesh.referenced_vertices(), &[1, 2, 3, 4, 6, 7, 8]);
    assert_eq!(mesh.system_index(0), None);
    assert_eq!(mesh.system_index(6), Some(4));
    assert!(mesh
        .warnings()
        .iter()
        .any(|w| matches!(w, MeshWarning::UnreferencedVertices { count: 2, first } if first == &[0, 5])));
    assert!(mesh.warnings()[0].to_string().contains("2 vertices are not used"));
    // The system is the 7 referenced vertices, and smoothing is well posed for every energy.
    let m = mesh.mass_diagonal();
    assert!(m.iter().all(|&x| x > 0.0));
    for e in Energy::ALL {
        let q = mesh.energy_matrix(e).expect("Q");
        assert_eq!(q.nrows(), 7);
        let a = q.add_scaled(0.5, &CsrMatrix::from_diagonal(&m), 0.5).expect("system");
        let mut s = DirectSolver::analyze(&a).expect("analyze");
        s.factorize(&a)
            .expect("positive definite without the unreferenced vertices");
    }
    // expand / restrict map between unknowns and file vertices.
    let u: Vec<f64> = (0..7).map(|i| i as f64 + 0.5).collect();
    let full = mesh.expand(&u, -1.0).expect("expand");
    assert_eq!(full, vec![-1.0, 0.5, 1.5, 2.5, 3.5, -1.0, 4.5, 5.5, 6.5]);
    assert_eq!(mesh.restrict(&full).expect("restrict"), u);
    assert!(mesh.expand(&full, 0.0).is_err());
    assert!(mesh.restrict(&u).is_err());
    // Messages name vertices in the file's numbering.
    assert_eq!(mesh.node_name(4), "vertex 6 (unknown 4)");
    assert_eq!(mesh.node_name(0), "vertex 1 (unknown 0)");
    let e = glatt_core::problem::InterpolationProblem::new(&mesh, Energy::Hessian, &[0, 1])
        .expect_err("two fixed vertices cannot determine an affine function");
    assert!(
        matches!(e, GlattError::IllPosed(ref m) if m.contains("the part containing vertex 3 (unknown 2)")),
        "{e}"
    );
    // Vertex 1 (system 0) is the only interior vertex.
    assert_eq!(mesh.interior_vertices(), vec![0]);
    assert_eq!(mesh.boundary_components().len(), 1);
    assert_eq!(mesh.boundary_edges().len(), 6);
}

#[test]
fn slivers_are_warned_about_not_rejected() {
    // A triangle with a 1-degree angle at vertex 0.
    let t = 1.0f64.to_radians();
    let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [t.cos(), t.sin(), 0.0]];
    let mesh = TriMesh::from_xyz(&p, &[[0, 1, 2]]).expect("slivers are accepted");
    match mesh.warnings() {
        [MeshWarning::SliverTriangles {
            count: 1,
            worst_face: 0,
            min_angle_degrees,
        }] => {
            assert!((min_angle_degrees - 1.0).abs() < 1e-9, "{min_angle_degrees}")
        }
        other => panic!("expected one sliver warning, got {other:?}"),
    }
    let (p, f) = square();
    assert!(TriMesh::from_xyz(&p, &f).expect("square").warnings().is_empty());
}

#[test]
fn boundary_components_and_planarity() {
    let (p, f) = square();
    let mesh = TriMesh::from_xyz(&p, &f).expect("square");
    assert!(mesh.is_planar());
    assert_eq!(mesh.boundary_vertices(), vec![0, 1, 2, 3]);
    assert_eq!(mesh.boundary_edges(), vec![[0, 1], [0, 3], [1, 2], [2, 3]]);
    // A square lifted to z = 2 is still planar; tilted it is a surface.
    let lifted: Vec<[f64; 3]> = p.iter().map(|q| [q[0], q[1], 2.0]).collect();
    assert!(TriMesh::from_xyz(&lifted, &f).expect("lifted").is_planar());
    let tilted: Vec<[f64; 3]> = p.iter().map(|q| [q[0], q[1], q[0]]).collect();
    let t = TriMesh::from_xyz(&tilted, &f).expect("tilted");
    assert!(!t.is_planar() && t.planar_positions().is_none());
    assert!((t.face_areas().iter().sum::<f64>() - 2f64.sqrt()).abs() < 1e-14);
    // Two separate squares: two components, two boundary loops.
    let mut p2 = p.clone();
    p2.extend(p.iter().map(|q| [q[0] + 3.0, q[1], 0.0]));
    let mut f2 = f.clone();
    f2.extend(f.iter().map(|t| [t[0] + 4, t[1] + 4, t[2] + 4]));
    let two = TriMesh::from_xyz(&p2, &f2).expect("two squares");
    assert_eq!(two.num_components(), 2);
    assert_eq!(two.component_labels(), &[0, 0, 0, 0, 1, 1, 1, 1]);
    assert_eq!(two.boundary_components(), vec![vec![0, 1, 2, 3], vec![4, 5, 6, 7]]);
}

#[test]
fn annulus_has_two_boundary_loops_and_closed_tetrahedron_none() {
    // A square ring: 4 inner and 4 outer corners, 8 triangles.
    let p = vec![
        [-2.0, -2.0, 0.0],
        [2.0, -2.0, 0.0],
        [2.0, 2.0, 0.0],
        [-2.0, 2.0, 0.0],
        [-1.0, -1.0, 0.0],
        [1.0, -1.0, 0.0],
        [1.0, 1.0, 0.0],
        [-1.0, 1.0, 0.0],
    ];
    let mut f = Vec::new();
    for k in 0..4 {
        let (o0, o1, i0, i1) = (k, (k + 1) % 4, 4 + k, 4 + (k + 1) % 4);
        f.push([o0, o1, i1]);
        f.push([o0, i1, i0]);
    }
    let ring = TriMesh::from_xyz(&p, &f).expect("annulus");
    assert_eq!(ring.boundary_components().len(), 2);
    assert!(ring.interior_vertices().is_empty());
    let tet = TriMesh::from_xyz(
        &[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        &[[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
    )
    .expect("tetrahedron");
    assert!(tet.boundary_vertices().is_empty() && tet.boundary_components().is_empty());
    assert_eq!(tet.describe(), "surface triangle mesh (4 vertices, 4 faces)");
}

#[test]
fn needles_below_1e_7_radians_are_numerically_zero_area() {
    // Apex angle about 2e-10 radians: the Voronoi mass of the apex would round to 0.
    let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 4.0e9, 0.0]];
    assert!(matches!(defect(&p, &[[0, 1, 2]]), MeshDefect::ZeroArea { face: 0, .. }));
    // Apex angle 1e-6 radians is accepted (a sliver) with positive masses.
    let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0e6, 0.0]];
    let mesh = TriMesh::from_xyz(&p, &[[0, 1, 2]]).expect("accepted");
    assert!(mesh.mass_diagonal().iter().all(|&m| m > 0.0));
    assert!(matches!(mesh.warnings(), [MeshWarning::SliverTriangles { .. }]));
}
