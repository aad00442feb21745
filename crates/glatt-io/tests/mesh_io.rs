//! Mesh loaders and the GLB writer, on the shared meshes of `assets/meshes/` and on hand-made
//! (also broken) files.

use glatt_io::mesh::{
    glb_bytes, load_mesh, parse_gltf, parse_obj, parse_off, read_trimesh, viridis, GlbOptions, LoadedMesh, MeshFormat,
    MeshIoError,
};
use serde_json::json;
use std::collections::{HashMap, HashSet};
use std::path::PathBuf;

fn asset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/meshes")
        .join(name)
}

fn load(name: &str) -> LoadedMesh {
    load_mesh(&asset(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A GLB from a JSON document and a binary chunk.
fn make_glb(doc: &serde_json::Value, bin: &[u8]) -> Vec<u8> {
    let mut j = serde_json::to_vec(doc).expect("json");
    while j.len() % 4 != 0 {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while b.len() % 4 != 0 {
        b.push(0);
    }
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((12 + 8 + j.len() + 8 + b.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b);
    out
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A one-primitive GLB with positions (f32 VEC3) and optional indices of the given component type.
fn primitive_glb(
    positions: &[f32],
    indices: Option<(&[u8], u32, usize)>,
    mode: u32,
    nodes: serde_json::Value,
) -> Vec<u8> {
    let mut bin = f32_bytes(positions);
    let pos_len = bin.len();
    let mut views = vec![json!({"buffer": 0, "byteOffset": 0, "byteLength": pos_len})];
    let mut accessors = vec![
        json!({"bufferView": 0, "componentType": 5126, "count": positions.len() / 3, "type": "VEC3",
        "min": [-100.0, -100.0, -100.0], "max": [100.0, 100.0, 100.0]}),
    ];
    let mut prim = json!({"attributes": {"POSITION": 0}, "mode": mode});
    if let Some((bytes, ctype, count)) = indices {
        views.push(json!({"buffer": 0, "byteOffset": pos_len, "byteLength": bytes.len()}));
        accessors.push(json!({"bufferView": 1, "componentType": ctype, "count": count, "type": "SCALAR"}));
        bin.extend_from_slice(bytes);
        prim["indices"] = json!(1);
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "meshes": [{"primitives": [prim]}],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": views,
        "accessors": accessors,
    });
    make_glb(&doc, &bin)
}

/// A unit square split in two triangles, as 4 positions.
const SQUARE: [f32; 12] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0];

#[test]
fn shared_obj_and_off_meshes_load_with_their_sizes_and_planarity() {
    for (name, nv, nf, planar) in [
        ("planexy.off", 25, 32, true),
        ("grid.off", 145, 256, true),
        ("bump-domain.obj", 4172, 8058, true),
        ("circle.obj", 5201, 10240, true),
        ("snail.obj", 871, 1653, false),
        ("bunny.off", 3485, 6966, false),
        ("decimated-knight.off", 502, 1000, false),
        ("beetle.off", 19887, 38656, false),
    ] {
        let (mesh, loaded) = read_trimesh(&asset(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(loaded.positions.len(), nv, "{name}");
        assert_eq!(loaded.faces.len(), nf, "{name}");
        assert_eq!(mesh.num_vertices(), nv, "{name}");
        assert_eq!(mesh.is_planar(), planar, "{name}");
        assert_eq!(
            loaded.vertex_map,
            (0..nv).collect::<Vec<_>>(),
            "{name}: OBJ/OFF keep the file order"
        );
    }
    // Closed surfaces have no boundary; the others do.
    let (bunny, _) = read_trimesh(&asset("bunny.off")).expect("bunny");
    assert!(bunny.boundary_vertices().is_empty() || bunny.boundary_vertices().len() < 50);
    let (knight, _) = read_trimesh(&asset("decimated-knight.off")).expect("knight");
    assert!(knight.boundary_vertices().is_empty());
    let (beetle, _) = read_trimesh(&asset("beetle.off")).expect("beetle");
    assert!(
        beetle
            .warnings()
            .iter()
            .any(|w| matches!(w, glatt_core::MeshWarning::SliverTriangles { min_angle_degrees, .. } if *min_angle_degrees < 2.0)),
        "beetle has 1-degree slivers: {:?}",
        beetle.warnings()
    );
}

#[test]
fn obj_positions_match_file() {
    let m = load("planexy.off");
    assert_eq!(m.positions[0], [1.0, 1.0, 0.0]);
    assert_eq!(m.faces[0], [11, 3, 16]);
    let s = load("snail.obj");
    assert_eq!(s.faces[0], [1, 31, 0], "OBJ indices are 1-based");
}

#[test]
fn face_split_glb_welds_to_exactly_the_topology_of_face_obj() {
    let (obj_mesh, obj) = read_trimesh(&asset("face.obj")).expect("face.obj");
    let (glb_mesh, glb) = read_trimesh(&asset("face-split.glb")).expect("face-split.glb");
    assert_eq!(glb.format, MeshFormat::Glb);
    assert_eq!(
        glb.vertex_map.len(),
        3 * 51712,
        "every face has its own three vertices in the file"
    );
    assert_eq!(glb_mesh.num_vertices(), obj_mesh.num_vertices());
    assert_eq!(glb_mesh.num_faces(), obj_mesh.num_faces());
    assert_eq!(glb_mesh.boundary_vertices().len(), obj_mesh.boundary_vertices().len());
    assert_eq!(glb_mesh.boundary_edges().len(), obj_mesh.boundary_edges().len());
    assert_eq!(
        glb_mesh.boundary_components().len(),
        obj_mesh.boundary_components().len()
    );
    assert_eq!(glb_mesh.num_components(), obj_mesh.num_components());
    // The same triangles: identify vertices through their f32 positions.
    let key = |p: &[f64; 3]| {
        [
            (p[0] as f32).to_bits(),
            (p[1] as f32).to_bits(),
            (p[2] as f32).to_bits(),
        ]
    };
    let obj_index: HashMap<[u32; 3], usize> = obj.positions.iter().enumerate().map(|(i, p)| (key(p), i)).collect();
    assert_eq!(
        obj_index.len(),
        obj.positions.len(),
        "face.obj positions are distinct in f32"
    );
    let canon = |f: [usize; 3]| {
        let mut s = f;
        s.sort_unstable();
        s
    };
    let obj_faces: HashSet<[usize; 3]> = obj.faces.iter().map(|&f| canon(f)).collect();
    for f in &glb.faces {
        let mapped = f.map(|i| {
            *obj_index
                .get(&key(&glb.positions[i]))
                .expect("glb vertex is an obj vertex")
        });
        assert!(
            obj_faces.contains(&canon(mapped)),
            "glb face {f:?} is not a face of face.obj"
        );
    }
    // Values on welded vertices go back to every file vertex.
    let vals: Vec<f64> = (0..glb.positions.len()).map(|i| i as f64).collect();
    let back = glb.source_values(&vals).expect("map back");
    assert_eq!(back.len(), glb.vertex_map.len());
    assert!(back.iter().zip(&glb.vertex_map).all(|(&v, &w)| v == w as f64));
}

/// beetle.off itself has two pairs of vertices at exactly the same position (14 and 386, 40 and
/// 387): welding the GLB by position merges them, so it has two vertices fewer.
#[test]
fn beetle_glb_matches_beetle_off_up_to_its_duplicate_positions() {
    let (a, off) = read_trimesh(&asset("beetle.off")).expect("off");
    let (b, glb) = read_trimesh(&asset("beetle.glb")).expect("glb");
    assert_eq!(
        glb.vertex_map.len(),
        off.positions.len(),
        "one file vertex per OFF vertex"
    );
    let distinct: HashSet<[u64; 3]> = off.positions.iter().map(|p| p.map(f64::to_bits)).collect();
    assert_eq!(distinct.len(), 19885);
    assert_eq!(b.num_vertices(), distinct.len());
    assert_eq!(a.num_faces(), b.num_faces());
    assert!(b.boundary_vertices().len() <= a.boundary_vertices().len());
}

fn bbox(p: &[[f64; 3]], vertices: impl Iterator<Item = usize>) -> [f64; 3] {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for v in vertices {
        for k in 0..3 {
            lo[k] = lo[k].min(p[v][k]);
            hi[k] = hi[k].max(p[v][k]);
        }
    }
    [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]]
}

fn total_edge_length(p: &[[f64; 3]], faces: &[[usize; 3]]) -> f64 {
    faces
        .iter()
        .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
        .map(|(a, b)| ((0..3).map(|k| (p[a][k] - p[b][k]).powi(2)).sum::<f64>()).sqrt())
        .sum()
}

#[test]
fn two_parts_glb_has_two_parts_with_node_transforms_applied() {
    let (mesh, loaded) = read_trimesh(&asset("two-parts.glb")).expect("two-parts");
    assert_eq!(mesh.num_components(), 2);
    assert_eq!(loaded.sources.len(), 2, "two primitives");
    let bunny = load("bunny.off");
    let snail = load("snail.obj");
    assert_eq!(mesh.num_faces(), bunny.faces.len() + snail.faces.len());
    assert_eq!(mesh.num_vertices(), bunny.positions.len() + snail.positions.len());
    let labels = mesh.component_labels();
    let p = mesh.positions();
    let faces = mesh.faces();
    for c in 0..2 {
        let part: Vec<[usize; 3]> = faces.iter().copied().filter(|f| labels[f[0]] == c).collect();
        let size = bbox(p, part.iter().flatten().copied());
        if part.len() == bunny.faces.len() {
            // The bunny was scaled by 2 (and moved, not rotated).
            let b = bbox(&bunny.positions, 0..bunny.positions.len());
            for k in 0..3 {
                assert!(
                    (size[k] - 2.0 * b[k]).abs() <= 1e-5 * b[k].max(1e-3),
                    "axis {k}: {} vs 2 x {}",
                    size[k],
                    b[k]
                );
            }
        } else {
            assert_eq!(part.len(), snail.faces.len());
            // The snail was rotated and moved: lengths are kept, the bounding box is not.
            let ours = total_edge_length(p, &part);
            let theirs = total_edge_length(&snail.positions, &snail.faces);
            assert!((ours - theirs).abs() <= 1e-5 * theirs, "{ours} vs {theirs}");
        }
    }
}

#[test]
fn obj_syntax_variants() {
    let text =
        b"# a quad and a triangle\nmtllib x.mtl\no thing\nv 0 0 0\nv 1 0 0 1.0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n\
g a\ns off\nf 1/1/1 2/1/1 3/1/1 4/1/1 # quad\nv 2 0 0\nf -4//1 -1//1 -3//1\nl 1 2\n";
    let m = parse_obj(text, "test.obj").expect("valid");
    assert_eq!(m.positions.len(), 5);
    assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3], [1, 4, 2]]);
    let mesh = m.to_trimesh().expect("valid mesh");
    assert!(mesh.is_planar());
}

#[test]
fn obj_errors_name_the_line() {
    let cases: [(&[u8], &str); 5] = [
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "t.obj:4:"),
        (b"v 0 0 0\nv 1 0 0\nf 1 2 0\n", "t.obj:3:"),
        (b"v 0 0 0\nv 1 0 x\n", "t.obj:2:"),
        (b"v 0 0 0\nf -2 1 1\n", "t.obj:2:"),
        (b"v 0 0 0\nv 1 0 0\nf 1 2\n", "t.obj:3:"),
    ];
    for (text, prefix) in cases {
        let e = parse_obj(text, "t.obj").expect_err("must fail");
        assert!(matches!(e, MeshIoError::Parse { .. }), "{e}");
        assert!(e.to_string().starts_with(prefix), "{e} should start with {prefix}");
    }
}

#[test]
fn off_variants() {
    let plain = b"OFF\n# comment\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n";
    let coff =
        b"COFF 4 1 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n1 1 1 0 0 255 255\n0 1 0 1 1 1 1\n4 0 1 2 3 200 10 10\n";
    let noff = b"NOFF\n3 1 3\n\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n";
    let four = b"4OFF\n3 1 0\n0 0 0 2\n2 0 0 2\n0 2 0 2\n3 0 1 2\n";
    let a = parse_off(plain, "a.off").expect("plain");
    assert_eq!(a.faces, vec![[0, 1, 2], [0, 2, 3]]);
    let b = parse_off(coff, "b.off").expect("coff");
    assert_eq!(
        b.faces,
        vec![[0, 1, 2], [0, 2, 3]],
        "quad fan-triangulated, colour ignored"
    );
    assert_eq!(b.positions[2], [1.0, 1.0, 1.0]);
    assert!(!b.is_planar());
    let c = parse_off(noff, "c.off").expect("noff");
    assert_eq!(c.positions[1], [1.0, 0.0, 0.0]);
    let d = parse_off(four, "d.off").expect("4off");
    assert_eq!(d.positions[1], [1.0, 0.0, 0.0]);
}

#[test]
fn broken_off_files_are_rejected_with_line_numbers() {
    let cases: [(&[u8], &str); 7] = [
        (b"OFF\n4 2 0\n0 0 0\n1 0 0\n", "ends after 2 of 4 vertices"),
        (b"OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "ends after 1 of 2 faces"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "refers to vertex 7"),
        (b"PLY\n3 1 0\n", "expected an OFF header"),
        (b"OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n", "fewer than 3 coordinates"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", "at least 3 needed"),
        (b"", "empty file"),
    ];
    for (text, needle) in cases {
        let e = parse_off(text, "bad.off").expect_err("must fail");
        assert!(matches!(e, MeshIoError::Parse { .. }), "{e}");
        assert!(e.to_string().contains(needle), "'{e}' should mention '{needle}'");
        assert!(e.to_string().starts_with("bad.off:"), "{e}");
    }
    // Truncated real file.
    let bytes = std::fs::read(asset("decimated-knight.off")).expect("read");
    let e = parse_off(&bytes[..bytes.len() / 2], "knight.off").expect_err("truncated");
    assert!(e.to_string().contains("file ends after"), "{e}");
}

#[test]
fn invalid_meshes_are_reported_through_to_trimesh() {
    // NaN coordinate, repeated index, zero area, non-manifold edge.
    let nan = parse_obj(b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n", "t").expect("parses");
    let e = nan.to_trimesh().expect_err("NaN");
    assert!(e.to_string().contains("vertex 1"), "{e}");
    let rep = parse_off(b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 1\n", "t").expect("parses");
    assert!(rep
        .to_trimesh()
        .expect_err("repeated")
        .to_string()
        .contains("face 0 uses vertex 1 twice"));
    let flat = parse_off(b"OFF\n3 1 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n", "t").expect("parses");
    assert!(flat
        .to_trimesh()
        .expect_err("zero area")
        .to_string()
        .contains("zero area"));
    let fin = parse_off(
        b"OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 -1 0\n0 0 1\n3 0 1 2\n3 1 0 3\n3 0 1 4\n",
        "t",
    )
    .expect("parses");
    assert!(fin
        .to_trimesh()
        .expect_err("non-manifold")
        .to_string()
        .contains("non-manifold"));
}

#[test]
fn garbage_and_unsupported_gltf_are_rejected() {
    for bytes in [
        &b"glTF\x02\0\0\0garbage"[..],
        b"not a gltf at all",
        b"{\"asset\": 3}",
        b"",
    ] {
        let e = parse_gltf(bytes, "x.glb", None).expect_err("garbage");
        assert!(matches!(e, MeshIoError::Gltf { .. }), "{e}");
        assert!(e.to_string().starts_with("x.glb: "), "{e}");
    }
    let real = std::fs::read(asset("beetle.glb")).expect("read");
    let e = parse_gltf(&real[..real.len() / 2], "cut.glb", None).expect_err("truncated glb");
    assert!(matches!(e, MeshIoError::Gltf { .. }), "{e}");
    for (mode, name) in [(0, "POINTS"), (1, "LINES"), (3, "LINE_STRIP"), (2, "LINE_LOOP")] {
        let glb = primitive_glb(&SQUARE, None, mode, json!([{"mesh": 0}]));
        let e = parse_gltf(&glb, "p.glb", None).expect_err("points/lines");
        assert!(matches!(e, MeshIoError::UnsupportedPrimitive { .. }), "{e}");
        assert!(e.to_string().contains(name), "{e}");
    }
    // Index out of range.
    let idx: Vec<u8> = [0u16, 1, 9].iter().flat_map(|i| i.to_le_bytes()).collect();
    let glb = primitive_glb(&SQUARE, Some((&idx, 5123, 3)), 4, json!([{"mesh": 0}]));
    let e = parse_gltf(&glb, "i.glb", None).expect_err("index");
    assert!(e.to_string().contains("index 9 is out of range"), "{e}");
}

#[test]
fn gltf_index_types_strips_fans_and_non_indexed() {
    let expect_square = |m: &LoadedMesh| {
        let mesh = m.to_trimesh().expect("valid");
        assert_eq!(mesh.num_faces(), 2);
        assert_eq!(mesh.num_vertices(), 4);
        let area: f64 = mesh.face_areas().iter().sum();
        assert!((area - 1.0).abs() < 1e-12, "area {area}");
        assert_eq!(mesh.boundary_edges().len(), 4, "the diagonal is interior");
    };
    let tri_u8 = [0u8, 1, 2, 0, 2, 3];
    let m = parse_gltf(
        &primitive_glb(&SQUARE, Some((&tri_u8, 5121, 6)), 4, json!([{"mesh": 0}])),
        "u8",
        None,
    )
    .expect("u8");
    expect_square(&m);
    let tri_u32: Vec<u8> = [0u32, 1, 2, 0, 2, 3].iter().flat_map(|i| i.to_le_bytes()).collect();
    let m = parse_gltf(
        &primitive_glb(&SQUARE, Some((&tri_u32, 5125, 6)), 4, json!([{"mesh": 0}])),
        "u32",
        None,
    )
    .expect("u32");
    expect_square(&m);
    // Strip 1 0 2 3 gives (v0, v1, v2) = (1, 0, 2) and, odd triangles flipped, (v1, v3, v2) = (0, 3, 2).
    let strip: Vec<u8> = [1u16, 0, 2, 3].iter().flat_map(|i| i.to_le_bytes()).collect();
    let m = parse_gltf(
        &primitive_glb(&SQUARE, Some((&strip, 5123, 4)), 5, json!([{"mesh": 0}])),
        "strip",
        None,
    )
    .expect("strip");
    assert_eq!(m.faces, vec![[1, 0, 2], [0, 3, 2]]);
    expect_square(&m);
    let fan = [0u8, 1, 2, 3];
    let m = parse_gltf(
        &primitive_glb(&SQUARE, Some((&fan, 5121, 4)), 6, json!([{"mesh": 0}])),
        "fan",
        None,
    )
    .expect("fan");
    assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
    expect_square(&m);
    // Non-indexed: six vertices, welded to four.
    let soup: [f32; 18] = [0., 0., 0., 1., 0., 0., 1., 1., 0., 0., 0., 0., 1., 1., 0., 0., 1., 0.];
    let m = parse_gltf(&primitive_glb(&soup, None, 4, json!([{"mesh": 0}])), "soup", None).expect("soup");
    assert_eq!(m.vertex_map, vec![0, 1, 2, 0, 2, 3]);
    expect_square(&m);
}

#[test]
fn gltf_node_hierarchy_transforms_compose() {
    // Parent translates by (10, 0, 0) and scales by 2; the child rotates 90 degrees about z.
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let nodes = json!([
        {"children": [1], "translation": [10.0, 0.0, 0.0], "scale": [2.0, 2.0, 2.0]},
        {"mesh": 0, "rotation": [0.0, 0.0, s, s]}
    ]);
    let tri = [0u8, 1, 2, 0, 2, 3];
    let m = parse_gltf(&primitive_glb(&SQUARE, Some((&tri, 5121, 6)), 4, nodes), "h", None).expect("hierarchy");
    // (1, 0, 0) -> rotate -> (0, 1, 0) -> scale -> (0, 2, 0) -> translate -> (10, 2, 0).
    let p = m.positions[1];
    assert!(
        (p[0] - 10.0).abs() < 1e-6 && (p[1] - 2.0).abs() < 1e-6 && p[2].abs() < 1e-6,
        "{p:?}"
    );
    let area: f64 = m.to_trimesh().expect("valid").face_areas().iter().sum();
    assert!((area - 4.0).abs() < 1e-5);
    // A node used twice is not a tree.
    let cyclic = json!([{"children": [1], "mesh": 0}, {"children": [0]}]);
    let e = parse_gltf(&primitive_glb(&SQUARE, Some((&tri, 5121, 6)), 4, cyclic), "c", None);
    assert!(e.is_err());
}

#[test]
fn glb_writer_output_reimports_with_values_and_colours() {
    let (mesh, loaded) = read_trimesh(&asset("planexy.off")).expect("planexy");
    let values: Vec<f64> = mesh.positions().iter().map(|p| p[0] * p[0] + 0.5 * p[1]).collect();
    let on_file = mesh.expand(&values, f64::NAN).expect("expand");
    let bytes = glb_bytes(&loaded.positions, &loaded.faces, &on_file, &GlbOptions::default()).expect("write");
    // The gltf crate reads it back.
    let (doc, buffers, _) = gltf::import_slice(&bytes).expect("gltf re-import");
    let prim = doc
        .meshes()
        .next()
        .expect("mesh")
        .primitives()
        .next()
        .expect("primitive");
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let pos: Vec<[f32; 3]> = reader.read_positions().expect("positions").collect();
    assert_eq!(pos.len(), 25);
    assert_eq!(pos[0], [1.0, 1.0, 0.0]);
    let idx: Vec<u32> = reader.read_indices().expect("indices").into_u32().collect();
    assert_eq!(idx.len(), 96);
    assert_eq!(&idx[..3], &[11, 3, 16]);
    let colors: Vec<[f32; 3]> = reader.read_colors(0).expect("COLOR_0").into_rgb_f32().collect();
    assert_eq!(colors.len(), 25);
    assert!(colors.iter().flatten().all(|c| (0.0..=1.0).contains(c)));
    // _VALUE: a custom f32 scalar attribute.
    let (_, acc) = prim
        .attributes()
        .find(|(s, _)| matches!(s, gltf::Semantic::Extras(n) if n == "VALUE" || n == "_VALUE"))
        .expect("_VALUE attribute");
    assert_eq!(acc.data_type(), gltf::accessor::DataType::F32);
    assert_eq!(acc.dimensions(), gltf::accessor::Dimensions::Scalar);
    let view = acc.view().expect("view");
    let data = &buffers[view.buffer().index()][view.offset() + acc.offset()..];
    for (i, v) in on_file.iter().enumerate() {
        let x = f32::from_le_bytes([data[4 * i], data[4 * i + 1], data[4 * i + 2], data[4 * i + 3]]);
        assert_eq!(x, *v as f32, "value {i}");
    }
    // And our own loader gives back the mesh.
    let again = parse_gltf(&bytes, "w.glb", None).expect("reload");
    assert_eq!(again.faces, loaded.faces);
    assert!(again.is_planar());
    // Wrong value count is an error.
    assert!(glb_bytes(&loaded.positions, &loaded.faces, &on_file[1..], &GlbOptions::default()).is_err());
}

#[test]
fn colour_map_is_viridis_with_isolines() {
    let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 0.02);
    assert!(close(viridis(0.0), [0.267, 0.005, 0.329]));
    assert!(close(viridis(0.5), [0.128, 0.567, 0.551]));
    assert!(close(viridis(1.0), [0.993, 0.906, 0.144]));
    // Luminance increases monotonically (perceptual map).
    let lum = |c: [f64; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    for k in 0..20 {
        assert!(lum(viridis(k as f64 / 20.0)) < lum(viridis((k + 1) as f64 / 20.0)));
    }
    // A strip of triangles [i, i+1, i+2] with u = i: a vertex on the level is darkest; for the
    // level 4.5 the closest crossing from vertex 4 is on edge (4, 6), a quarter of the way.
    let values: Vec<f64> = (0..=10).map(f64::from).collect();
    let faces: Vec<[usize; 3]> = (0..9).map(|i| [i, i + 1, i + 2]).collect();
    let on = glatt_io::mesh::isoline_darkening(&values, &faces, &[5.0], 0.8);
    assert!((on[5] - 0.2).abs() < 1e-12, "{}", on[5]);
    assert_eq!(on[0], 1.0);
    let half = glatt_io::mesh::isoline_darkening(&values, &faces, &[4.5], 0.8);
    assert!(
        (half[4] - 0.4).abs() < 1e-12 && (half[5] - 0.4).abs() < 1e-12,
        "{half:?}"
    );
    assert!((half[3] - (1.0 - 0.8 * (1.0 - 1.5 / 2.0))).abs() < 1e-12, "{half:?}");
    assert_eq!(half[7], 1.0);
}

/// Found by fuzzing: gltf-json 1.4.1 panics validating a POSITION accessor index that does not
/// exist; the loader checks it first and reports it.
#[test]
fn position_accessor_out_of_range_is_an_error_not_a_panic() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/regressions/glb-position-accessor-out-of-range.gltf");
    let bytes = std::fs::read(path).expect("regression file");
    let e = parse_gltf(&bytes, "r.gltf", None).expect_err("must fail");
    assert!(e.to_string().contains("refers to accessor 5"), "{e}");
}

/// Found by fuzzing: a needle triangle (apex angle 2e-10 rad) gave its apex a Voronoi mass of
/// exactly 0 (the law of cosines loses all accuracy); it is rejected as numerically zero-area.
#[test]
fn numerically_degenerate_needles_are_rejected() {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/off-needle-zero-voronoi-mass.off");
    let loaded = parse_off(&std::fs::read(path).expect("regression file"), "r.off").expect("parses");
    let e = loaded.to_trimesh().expect_err("degenerate");
    assert!(e.to_string().contains("zero area"), "{e}");
}

/// Found by cargo fuzz: `indices` naming a float accessor made the gltf crate's reader reach
/// `unreachable!()`; the loader rejects non-integer indices first.
#[test]
fn float_indices_are_an_error_not_a_panic() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/glb-float-indices.glb");
    let bytes = std::fs::read(path).expect("regression file");
    let e = parse_gltf(&bytes, "r.glb", None).expect_err("must fail");
    assert!(e.to_string().contains("indices must be u8, u16 or u32"), "{e}");
}

#[test]
fn external_gltf_buffers_stay_in_the_files_folder_and_are_named_when_missing() {
    let doc = |uri: &str| {
        json!({
            "asset": {"version": "2.0"},
            "buffers": [{"uri": uri, "byteLength": 48}],
            "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                           "max": [1, 1, 0], "min": [0, 0, 0]}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
            "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}], "scene": 0
        })
        .to_string()
    };
    let dir = std::env::temp_dir();
    for uri in [
        "/etc/passwd",
        "../secret.bin",
        "sub/../../x.bin",
        "https://example.com/b.bin",
    ] {
        let e = parse_gltf(doc(uri).as_bytes(), "m.gltf", Some(&dir)).expect_err(uri);
        assert!(e.to_string().contains("outside the file's folder"), "{uri}: {e}");
    }
    let e = parse_gltf(doc("missing-buffer.bin").as_bytes(), "m.gltf", Some(&dir)).expect_err("missing");
    assert!(
        e.to_string().contains("'missing-buffer.bin', which does not exist"),
        "{e}"
    );
    // Bytes that are neither binary glTF nor JSON say so.
    let e = parse_gltf(b"\x00\x01garbage", "g.glb", None).expect_err("garbage");
    assert!(e.to_string().contains("not a binary glTF file"), "{e}");
    let e = parse_gltf(b"garbage", "g.gltf", None).expect_err("garbage");
    assert!(e.to_string().contains("not a glTF file"), "{e}");
}
