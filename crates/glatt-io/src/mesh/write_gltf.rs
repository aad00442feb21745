//! A glTF 2.0 binary (`.glb`) writer for a triangle mesh with a per-vertex result: positions,
//! `u32` indices, the result as `COLOR_0` (viridis with isolines, linear RGB, f32) and as the
//! custom attribute `_VALUE` (f32 scalar), in one buffer of the GLB binary chunk.

use super::colormap::value_colors;
use super::MeshIoError;
use serde_json::json;
use std::path::Path;

/// How [`write_glb`] colours the values.
#[derive(Debug, Clone, PartialEq)]
pub struct GlbOptions {
    /// Value range mapped onto the colour map; `None`: the finite range of the values.
    pub range: Option<(f64, f64)>,
    /// Number of equal value steps between isolines over the range (isolines at the inner
    /// step boundaries); below 2: no isolines.
    pub isoline_steps: usize,
    /// How dark isolines are, in `[0, 1]`.
    pub isoline_strength: f64,
}

impl Default for GlbOptions {
    fn default() -> Self {
        Self {
            range: None,
            isoline_steps: 10,
            isoline_strength: 0.75,
        }
    }
}

fn push_f32(buf: &mut Vec<u8>, x: f32) {
    buf.extend_from_slice(&x.to_le_bytes());
}

fn pad4(buf: &mut Vec<u8>, byte: u8) {
    while buf.len() % 4 != 0 {
        buf.push(byte);
    }
}

/// The bytes of a `.glb` holding the mesh and `values` (one per position; non-finite values are
/// written as they are to `_VALUE` and grey in `COLOR_0`).
pub fn glb_bytes(
    positions: &[[f64; 3]],
    faces: &[[usize; 3]],
    values: &[f64],
    options: &GlbOptions,
) -> Result<Vec<u8>, MeshIoError> {
    let n = positions.len();
    if values.len() != n {
        return Err(MeshIoError::Invalid(format!(
            "{} values for a mesh of {n} vertices",
            values.len()
        )));
    }
    if n == 0 || faces.is_empty() {
        return Err(MeshIoError::Invalid("cannot write an empty mesh".into()));
    }
    if n > u32::MAX as usize {
        return Err(MeshIoError::Invalid(format!("{n} vertices do not fit u32 indices")));
    }
    if let Some(f) = faces.iter().find(|f| f.iter().any(|&i| i >= n)) {
        return Err(MeshIoError::Invalid(format!(
            "face {f:?} refers to a vertex beyond {n}"
        )));
    }
    let colors = value_colors(
        values,
        faces,
        options.range,
        options.isoline_steps,
        options.isoline_strength,
    );
    let mut bin = Vec::with_capacity(n * 28 + faces.len() * 12);
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in positions {
        for k in 0..3 {
            let x = p[k] as f32;
            min[k] = min[k].min(x);
            max[k] = max[k].max(x);
            push_f32(&mut bin, x);
        }
    }
    let pos_len = bin.len();
    for c in &colors {
        for &x in c {
            push_f32(&mut bin, x);
        }
    }
    let col_len = bin.len() - pos_len;
    for &v in values {
        push_f32(&mut bin, v as f32);
    }
    let val_len = bin.len() - pos_len - col_len;
    let idx_off = bin.len();
    for f in faces {
        for &i in f {
            bin.extend_from_slice(&(i as u32).to_le_bytes());
        }
    }
    let idx_len = bin.len() - idx_off;
    pad4(&mut bin, 0);
    let doc = json!({
        "asset": {"version": "2.0", "generator": "glatt"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "glatt result"}],
        "meshes": [{"primitives": [{
            "attributes": {"POSITION": 0, "COLOR_0": 1, "_VALUE": 2},
            "indices": 3,
            "mode": 4
        }]}],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": pos_len, "target": 34962},
            {"buffer": 0, "byteOffset": pos_len, "byteLength": col_len, "target": 34962},
            {"buffer": 0, "byteOffset": pos_len + col_len, "byteLength": val_len, "target": 34962},
            {"buffer": 0, "byteOffset": idx_off, "byteLength": idx_len, "target": 34963}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": n, "type": "VEC3",
             "min": [min[0], min[1], min[2]], "max": [max[0], max[1], max[2]]},
            {"bufferView": 1, "componentType": 5126, "count": n, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5126, "count": n, "type": "SCALAR"},
            {"bufferView": 3, "componentType": 5125, "count": faces.len() * 3, "type": "SCALAR"}
        ]
    });
    let mut json_bytes = serde_json::to_vec(&doc).map_err(|e| MeshIoError::Invalid(e.to_string()))?;
    pad4(&mut json_bytes, b' ');
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    let total32 = u32::try_from(total).map_err(|_| MeshIoError::Invalid("mesh too large for a GLB".into()))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    Ok(out)
}

/// Writes `positions`, `faces` and `values` (one per position) as a `.glb` file (see [`glb_bytes`]).
pub fn write_glb(
    path: &Path,
    positions: &[[f64; 3]],
    faces: &[[usize; 3]],
    values: &[f64],
    options: &GlbOptions,
) -> Result<(), MeshIoError> {
    let bytes = glb_bytes(positions, faces, values, options)?;
    std::fs::write(path, bytes).map_err(|source| MeshIoError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Standard base64 (RFC 4648, with padding).
fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        out.push(T[(n >> 18) as usize & 63] as char);
        out.push(T[(n >> 12) as usize & 63] as char);
        out.push(if chunk.len() > 1 {
            T[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        out.push(if chunk.len() > 2 {
            T[n as usize & 63] as char
        } else {
            '='
        });
    }
    out
}

/// The same content as [`glb_bytes`] as a self-contained `.gltf` JSON document, the buffer
/// embedded as a base64 data URI.
pub fn gltf_json(
    positions: &[[f64; 3]],
    faces: &[[usize; 3]],
    values: &[f64],
    options: &GlbOptions,
) -> Result<String, MeshIoError> {
    let glb = glb_bytes(positions, faces, values, options)?;
    let bad = || MeshIoError::Invalid("internal GLB layout".into());
    let word = |at: usize| -> Result<usize, MeshIoError> {
        let b = glb.get(at..at + 4).ok_or_else(bad)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    };
    let json_len = word(12)?;
    let json = glb.get(20..20 + json_len).ok_or_else(bad)?;
    let bin_len = word(20 + json_len)?;
    let bin_start = 28 + json_len;
    let bin = glb.get(bin_start..bin_start + bin_len).ok_or_else(bad)?;
    let mut doc: serde_json::Value = serde_json::from_slice(json).map_err(|e| MeshIoError::Invalid(e.to_string()))?;
    doc["buffers"][0]["uri"] =
        serde_json::Value::String(format!("data:application/octet-stream;base64,{}", base64(bin)));
    serde_json::to_string(&doc).map_err(|e| MeshIoError::Invalid(e.to_string()))
}

/// Writes a `.glb` or, when `path` ends in `.gltf`, a self-contained `.gltf` (see [`gltf_json`]).
pub fn write_gltf_or_glb(
    path: &Path,
    positions: &[[f64; 3]],
    faces: &[[usize; 3]],
    values: &[f64],
    options: &GlbOptions,
) -> Result<(), MeshIoError> {
    let is_text = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("gltf"));
    if !is_text {
        return write_glb(path, positions, faces, values, options);
    }
    let text = gltf_json(positions, faces, values, options)?;
    std::fs::write(path, text).map_err(|source| MeshIoError::Io {
        path: path.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (input, expected) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(input.as_bytes()), expected);
        }
    }

    #[test]
    fn gltf_text_reimports_with_the_same_values() {
        let positions = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.5]];
        let faces = [[0, 1, 2], [1, 3, 2]];
        let values = [0.0, 0.25, 0.5, 1.0];
        let text = gltf_json(&positions, &faces, &values, &GlbOptions::default()).expect("writes");
        let (doc, buffers, _) = gltf::import_slice(text.as_bytes()).expect("valid glTF");
        let prim = doc
            .meshes()
            .next()
            .expect("mesh")
            .primitives()
            .next()
            .expect("primitive");
        let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
        let pos: Vec<[f32; 3]> = reader.read_positions().expect("positions").collect();
        assert_eq!(pos.len(), 4);
        assert_eq!(pos[3], [1.0, 1.0, 0.5]);
        let idx: Vec<u32> = reader.read_indices().expect("indices").into_u32().collect();
        assert_eq!(idx, vec![0, 1, 2, 1, 3, 2]);
    }
}
