//! glTF 2.0 (`.gltf` with embedded or external buffers, and binary `.glb`) through the `gltf`
//! crate: every triangle primitive of the default scene (or the first scene) with the node
//! transforms of the full hierarchy applied; triangle strips and fans converted to triangles;
//! points and lines rejected; u8/u16/u32 and non-indexed primitives. Vertices are welded by
//! position afterwards (see [`super::LoadedMesh`]), as exporters split them at UV and normal seams.

use super::{LoadedMesh, MeshFormat, MeshIoError, SourcePrimitive};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;
use std::path::Path;

type Mat4 = [[f64; 4]; 4];

const IDENTITY: Mat4 = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// `a b` for column-major matrices (`m[col][row]`, as glTF stores them).
fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut c = [[0.0; 4]; 4];
    for (col, cc) in c.iter_mut().enumerate() {
        for (row, x) in cc.iter_mut().enumerate() {
            *x = (0..4).map(|k| a[k][row] * b[col][k]).sum();
        }
    }
    c
}

fn apply(m: &Mat4, p: [f32; 3]) -> [f64; 3] {
    if *m == IDENTITY {
        return [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
    }
    let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    let mut out = [0.0; 3];
    for (row, o) in out.iter_mut().enumerate() {
        *o = m[0][row] * x + m[1][row] * y + m[2][row] * z + m[3][row];
    }
    out
}

fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Points => "POINTS",
        Mode::Lines => "LINES",
        Mode::LineLoop => "LINE_LOOP",
        Mode::LineStrip => "LINE_STRIP",
        Mode::Triangles => "TRIANGLES",
        Mode::TriangleStrip => "TRIANGLE_STRIP",
        Mode::TriangleFan => "TRIANGLE_FAN",
    }
}

/// Parses a `.gltf` or `.glb` file's bytes. `base` is the folder against which external buffer
/// URIs are resolved (`None`: only embedded data and the GLB binary chunk are allowed).
///
/// The `gltf` crate is third-party code: should it panic on a malformed file, the panic is
/// caught and reported as [`MeshIoError::Gltf`].
pub fn parse_gltf(bytes: &[u8], name: &str, base: Option<&Path>) -> Result<LoadedMesh, MeshIoError> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| parse_gltf_inner(bytes, name, base))) {
        Ok(r) => r,
        Err(_) => Err(MeshIoError::Gltf {
            path: name.to_string(),
            message: "malformed glTF (the parser failed)".into(),
        }),
    }
}

fn parse_gltf_inner(bytes: &[u8], name: &str, base: Option<&Path>) -> Result<LoadedMesh, MeshIoError> {
    let gerr = |message: String| MeshIoError::Gltf {
        path: name.to_string(),
        message,
    };
    let binary = bytes.starts_with(b"glTF");
    if !binary && name.to_ascii_lowercase().ends_with(".glb") {
        return Err(gerr("not a binary glTF file (it does not begin with 'glTF')".into()));
    }
    let gltf::Gltf { document, blob } = gltf::Gltf::from_slice_without_validation(bytes).map_err(|e| {
        if binary {
            gerr(e.to_string())
        } else {
            gerr(format!("not a glTF file (its JSON does not parse: {e})"))
        }
    })?;
    // gltf-json 1.4.1's validation indexes the POSITION accessor without a bounds check (found
    // by cargo fuzz, see fuzz/regressions/glb-position-accessor-out-of-range): check first.
    {
        let root = document.as_json();
        for (mi, mesh) in root.meshes.iter().enumerate() {
            for (pi, prim) in mesh.primitives.iter().enumerate() {
                let refs = prim.attributes.values().chain(prim.indices.iter());
                if let Some(bad) = refs.map(|i| i.value()).find(|&i| i >= root.accessors.len()) {
                    return Err(gerr(format!(
                        "mesh {mi} primitive {pi} refers to accessor {bad}, but there are {}",
                        root.accessors.len()
                    )));
                }
            }
        }
    }
    let document = gltf::Document::from_json(document.into_json()).map_err(|e| gerr(e.to_string()))?;
    // External buffers: relative to the file's folder only, and named when missing.
    for (i, buffer) in document.buffers().enumerate() {
        if let gltf::buffer::Source::Uri(uri) = buffer.source() {
            if uri.starts_with("data:") {
                continue;
            }
            let rel = Path::new(uri);
            if uri.contains("://")
                || rel.is_absolute()
                || rel.components().any(|c| matches!(c, std::path::Component::ParentDir))
            {
                return Err(gerr(format!(
                    "buffer {i} refers to '{uri}', outside the file's folder (only relative paths below it are read)"
                )));
            }
            // (Percent-encoded names are left to the importer, which decodes them.)
            if let Some(dir) = base.filter(|_| !uri.contains('%')) {
                if !dir.join(rel).is_file() {
                    return Err(gerr(format!(
                        "buffer {i} refers to '{uri}', which does not exist next to the file"
                    )));
                }
            }
        }
    }
    let buffers = gltf::import_buffers(&document, base, blob).map_err(|e| gerr(e.to_string()))?;
    // Roots and their world transforms, depth first, nodes in document order.
    let mut stack: Vec<(gltf::Node, Mat4)> = Vec::new();
    match document.default_scene().or_else(|| document.scenes().next()) {
        Some(scene) => {
            let roots: Vec<gltf::Node> = scene.nodes().collect();
            stack.extend(roots.into_iter().rev().map(|n| (n, IDENTITY)));
        }
        None => {
            return Err(gerr("the file has no scene".into()));
        }
    }
    let mut visited = vec![false; document.nodes().len()];
    let mut positions: Vec<[f64; 3]> = Vec::new();
    let mut faces: Vec<[usize; 3]> = Vec::new();
    let mut sources: Vec<SourcePrimitive> = Vec::new();
    let mut local: Vec<usize> = Vec::new();
    while let Some((node, parent)) = stack.pop() {
        let ni = node.index();
        if visited.get(ni).copied().unwrap_or(true) {
            return Err(gerr(format!(
                "node {ni} appears twice in the scene: the hierarchy is not a tree"
            )));
        }
        visited[ni] = true;
        let m = node.transform().matrix();
        let mut local_m = [[0.0f64; 4]; 4];
        for (c, col) in m.iter().enumerate() {
            for (r, &x) in col.iter().enumerate() {
                local_m[c][r] = f64::from(x);
            }
        }
        let world = mul(&parent, &local_m);
        if let Some(mesh) = node.mesh() {
            for prim in mesh.primitives() {
                let mode = prim.mode();
                let (mi, pi) = (mesh.index(), prim.index());
                match mode {
                    Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan => {}
                    other => {
                        return Err(MeshIoError::UnsupportedPrimitive {
                            path: name.to_string(),
                            mesh: mi,
                            primitive: pi,
                            mode: mode_name(other).to_string(),
                        })
                    }
                }
                // The gltf reader hits `unreachable!()` on float indices (found by cargo fuzz, see
                // fuzz/regressions/glb-float-indices.glb): check the accessor types first.
                if let Some(acc) = prim.indices() {
                    let int = matches!(acc.data_type(), DataType::U8 | DataType::U16 | DataType::U32);
                    if !int || acc.dimensions() != Dimensions::Scalar {
                        return Err(gerr(format!(
                            "mesh {mi} primitive {pi}: indices must be u8, u16 or u32 scalars, found {:?} {:?}",
                            acc.data_type(),
                            acc.dimensions()
                        )));
                    }
                }
                match prim.get(&gltf::Semantic::Positions) {
                    Some(acc) if acc.data_type() == DataType::F32 && acc.dimensions() == Dimensions::Vec3 => {}
                    Some(acc) => {
                        return Err(gerr(format!(
                            "mesh {mi} primitive {pi}: POSITION must be f32 VEC3, found {:?} {:?}",
                            acc.data_type(),
                            acc.dimensions()
                        )))
                    }
                    None => return Err(gerr(format!("mesh {mi} primitive {pi} has no POSITION attribute"))),
                }
                let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
                let pos = reader.read_positions().ok_or_else(|| {
                    gerr(format!(
                        "mesh {mi} primitive {pi}: the POSITION accessor's data lies outside its buffer"
                    ))
                })?;
                let first = positions.len();
                positions.extend(pos.map(|p| apply(&world, p)));
                let count = positions.len() - first;
                local.clear();
                match reader.read_indices() {
                    Some(ix) => local.extend(ix.into_u32().map(|i| i as usize)),
                    None => local.extend(0..count),
                }
                if let Some(&bad) = local.iter().find(|&&i| i >= count) {
                    return Err(gerr(format!(
                        "mesh {mi} primitive {pi}: index {bad} is out of range ({count} vertices)"
                    )));
                }
                let tri = |a: usize, b: usize, c: usize| [first + local[a], first + local[b], first + local[c]];
                let k = local.len();
                match mode {
                    Mode::TriangleStrip => {
                        // glTF 2.0 spec, 3.7.2.1: p_i = {v_i, v_{i+(1+i%2)}, v_{i+(2-i%2)}}.
                        for i in 0..k.saturating_sub(2) {
                            faces.push(tri(i, i + 1 + i % 2, i + 2 - i % 2));
                        }
                    }
                    Mode::TriangleFan => {
                        for i in 1..k.saturating_sub(1) {
                            faces.push(tri(0, i, i + 1));
                        }
                    }
                    _ => {
                        if k % 3 != 0 {
                            return Err(gerr(format!(
                                "mesh {mi} primitive {pi}: {k} indices is not a multiple of 3"
                            )));
                        }
                        for i in (0..k).step_by(3) {
                            faces.push(tri(i, i + 1, i + 2));
                        }
                    }
                }
                sources.push(SourcePrimitive {
                    node: ni,
                    mesh: mi,
                    primitive: pi,
                    first_vertex: first,
                    num_vertices: count,
                });
            }
        }
        let children: Vec<gltf::Node> = node.children().collect();
        stack.extend(children.into_iter().rev().map(|c| (c, world)));
    }
    if faces.is_empty() {
        return Err(gerr("the scene has no triangles".into()));
    }
    let format = if bytes.starts_with(b"glTF") {
        MeshFormat::Glb
    } else {
        MeshFormat::Gltf
    };
    Ok(LoadedMesh::welded(positions, faces, format, sources))
}
