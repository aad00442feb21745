//! Wavefront OBJ: `v` positions and `f` polygons (fan-triangulated), with the `v/vt/vn`, `v//vn`
//! and `v/vt` index forms, negative (relative) indices and `#` comments. Every other statement
//! (`vt`, `vn`, `g`, `o`, `s`, `usemtl`, `mtllib`, `l`, `p`, ...) is ignored.

use super::{LoadedMesh, MeshFormat, MeshIoError};

/// Parses OBJ text. `name` (usually the file path) prefixes every error message, which also
/// gives the 1-based line number.
pub fn parse_obj(bytes: &[u8], name: &str) -> Result<LoadedMesh, MeshIoError> {
    let text = String::from_utf8_lossy(bytes);
    let err = |line: usize, message: String| MeshIoError::Parse {
        path: name.to_string(),
        line,
        message,
    };
    let mut positions: Vec<[f64; 3]> = Vec::new();
    let mut faces: Vec<[usize; 3]> = Vec::new();
    let mut face_lines: Vec<usize> = Vec::new();
    let mut polygon: Vec<usize> = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line_no = k + 1;
        let line = raw.split('#').next().unwrap_or("");
        let mut tok = line.split_whitespace();
        match tok.next() {
            Some("v") => {
                let mut p = [0.0f64; 3];
                for (axis, x) in p.iter_mut().enumerate() {
                    let t = tok
                        .next()
                        .ok_or_else(|| err(line_no, format!("vertex has {axis} coordinates, expected 3")))?;
                    *x = t.parse().map_err(|_| err(line_no, format!("'{t}' is not a number")))?;
                }
                positions.push(p);
            }
            Some("f") => {
                polygon.clear();
                for t in tok {
                    let first = t.split('/').next().unwrap_or("");
                    let i: i64 = first
                        .parse()
                        .map_err(|_| err(line_no, format!("'{t}' is not a vertex index")))?;
                    let idx = if i > 0 {
                        (i - 1) as usize
                    } else if i < 0 {
                        let back = i.unsigned_abs() as usize;
                        if back > positions.len() {
                            return Err(err(
                                line_no,
                                format!(
                                    "relative index {i} points before the first vertex ({} defined so far)",
                                    positions.len()
                                ),
                            ));
                        }
                        positions.len() - back
                    } else {
                        return Err(err(line_no, "vertex index 0 (OBJ indices start at 1)".into()));
                    };
                    polygon.push(idx);
                }
                if polygon.len() < 3 {
                    return Err(err(
                        line_no,
                        format!("face has {} vertices, at least 3 needed", polygon.len()),
                    ));
                }
                for j in 1..polygon.len() - 1 {
                    faces.push([polygon[0], polygon[j], polygon[j + 1]]);
                    face_lines.push(line_no);
                }
            }
            _ => {}
        }
    }
    for (f, &line) in faces.iter().zip(&face_lines) {
        if let Some(&bad) = f.iter().find(|&&i| i >= positions.len()) {
            return Err(err(
                line,
                format!(
                    "vertex index {} is out of range (the file has {} vertices)",
                    bad as u64 + 1,
                    positions.len()
                ),
            ));
        }
    }
    Ok(LoadedMesh::unwelded(positions, faces, MeshFormat::Obj))
}
