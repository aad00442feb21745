//! Object File Format (OFF) in ASCII: the `OFF` header with the optional `ST`, `C`, `N` and `4`
//! prefixes (`COFF`, `NOFF`, `CNOFF`, `4OFF`, ...), counts on the header line or the next one,
//! `#` comments and blank lines anywhere. Vertex lines may carry normals, colours or texture
//! coordinates after the position (ignored); faces are polygons `k i_1 ... i_k [colour]`,
//! fan-triangulated. Binary OFF is rejected.

use super::{LoadedMesh, MeshFormat, MeshIoError};

/// Parses OFF text. `name` (usually the file path) prefixes every error message, which also
/// gives the 1-based line number.
pub fn parse_off(bytes: &[u8], name: &str) -> Result<LoadedMesh, MeshIoError> {
    let text = String::from_utf8_lossy(bytes);
    let err = |line: usize, message: String| MeshIoError::Parse {
        path: name.to_string(),
        line,
        message,
    };
    // Content lines with their numbers, comments stripped.
    let mut lines = text.lines().enumerate().filter_map(|(k, l)| {
        let l = l.split('#').next().unwrap_or("").trim();
        (!l.is_empty()).then_some((k + 1, l))
    });
    let (hline, header) = lines
        .next()
        .ok_or_else(|| err(1, "empty file, expected an OFF header".into()))?;
    let mut htok = header.split_whitespace();
    let keyword = htok.next().unwrap_or("");
    let homogeneous = parse_keyword(keyword).ok_or_else(|| {
        err(
            hline,
            format!("expected an OFF header (OFF, COFF, NOFF, ...), found '{keyword}'"),
        )
    })?;
    let mut rest: Vec<&str> = htok.collect();
    if rest.first().is_some_and(|t| t.eq_ignore_ascii_case("binary")) {
        return Err(err(hline, "binary OFF is not supported".into()));
    }
    let mut count_line = hline;
    if rest.is_empty() {
        let (l, t) = lines
            .next()
            .ok_or_else(|| err(hline, "missing the line with vertex and face counts".into()))?;
        count_line = l;
        rest = t.split_whitespace().collect();
    }
    if rest.len() < 2 {
        return Err(err(count_line, "expected vertex, face and edge counts".into()));
    }
    let count = |t: &str| -> Result<usize, MeshIoError> {
        t.parse::<usize>()
            .map_err(|_| err(count_line, format!("'{t}' is not a count")))
    };
    let nv = count(rest[0])?;
    let nf = count(rest[1])?;
    // Never trust the header for allocations: cap the reservations.
    let mut positions: Vec<[f64; 3]> = Vec::with_capacity(nv.min(1 << 20));
    for k in 0..nv {
        let (l, t) = lines
            .next()
            .ok_or_else(|| err(count_line, format!("file ends after {k} of {nv} vertices")))?;
        let mut tok = t.split_whitespace();
        let mut p = [0.0f64; 4];
        let dims = if homogeneous { 4 } else { 3 };
        for x in p.iter_mut().take(dims) {
            let s = tok
                .next()
                .ok_or_else(|| err(l, format!("vertex {k} has fewer than {dims} coordinates")))?;
            *x = s.parse().map_err(|_| err(l, format!("'{s}' is not a number")))?;
        }
        if homogeneous {
            if p[3] == 0.0 {
                return Err(err(l, format!("vertex {k} has homogeneous coordinate 0")));
            }
            positions.push([p[0] / p[3], p[1] / p[3], p[2] / p[3]]);
        } else {
            positions.push([p[0], p[1], p[2]]);
        }
    }
    let mut faces: Vec<[usize; 3]> = Vec::with_capacity(nf.min(1 << 21));
    let mut polygon: Vec<usize> = Vec::new();
    for k in 0..nf {
        let (l, t) = lines
            .next()
            .ok_or_else(|| err(count_line, format!("file ends after {k} of {nf} faces")))?;
        let mut tok = t.split_whitespace();
        let s = tok.next().unwrap_or("");
        let size: usize = s
            .parse()
            .map_err(|_| err(l, format!("'{s}' is not a vertex count of face {k}")))?;
        if size < 3 {
            return Err(err(l, format!("face {k} has {size} vertices, at least 3 needed")));
        }
        polygon.clear();
        for _ in 0..size {
            let s = tok
                .next()
                .ok_or_else(|| err(l, format!("face {k} lists fewer than {size} vertices")))?;
            let i: usize = s.parse().map_err(|_| err(l, format!("'{s}' is not a vertex index")))?;
            if i >= nv {
                return Err(err(
                    l,
                    format!("face {k} refers to vertex {i}, but the file has {nv} vertices"),
                ));
            }
            polygon.push(i);
        }
        for j in 1..size - 1 {
            faces.push([polygon[0], polygon[j], polygon[j + 1]]);
        }
    }
    Ok(LoadedMesh::unwelded(positions, faces, MeshFormat::Off))
}

/// Whether `kw` is an OFF keyword `[ST][C][N][4][n]OFF`; returns whether coordinates are homogeneous.
fn parse_keyword(kw: &str) -> Option<bool> {
    let mut s = kw.strip_suffix("OFF")?;
    for prefix in ["ST", "C", "N"] {
        s = s.strip_prefix(prefix).unwrap_or(s);
    }
    match s {
        "" => Some(false),
        "4" => Some(true),
        _ => None,
    }
}
