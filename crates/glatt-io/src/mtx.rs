//! Matrix Market files (`coordinate real general`), the exchange format of the libigl fixtures.

use crate::error::IoError;
use glatt_core::CsrMatrix;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

/// Writes `a` as `%%MatrixMarket matrix coordinate real general` with 1-based indices and
/// 17 significant digits (every f64 round-trips).
pub fn write_mtx(path: &Path, a: &CsrMatrix) -> Result<(), IoError> {
    let file = File::create(path).map_err(|e| IoError::io(path, e))?;
    let mut w = BufWriter::new(file);
    write_mtx_to(&mut w, a).map_err(|e| IoError::io(path, e))?;
    w.flush().map_err(|e| IoError::io(path, e))
}

/// Writes `a` in Matrix Market form to any writer.
pub fn write_mtx_to(w: &mut dyn Write, a: &CsrMatrix) -> std::io::Result<()> {
    writeln!(w, "%%MatrixMarket matrix coordinate real general")?;
    writeln!(w, "% written by glatt")?;
    writeln!(w, "{} {} {}", a.nrows(), a.ncols(), a.nnz())?;
    for r in 0..a.nrows() {
        for (c, v) in a.row(r) {
            writeln!(w, "{} {} {:.16e}", r + 1, c + 1, v)?;
        }
    }
    Ok(())
}

/// Reads a Matrix Market `coordinate real` file (`general` or `symmetric`); duplicate entries
/// are summed.
pub fn read_mtx(path: &Path) -> Result<CsrMatrix, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    parse_mtx(&text, path)
}

/// Parses Matrix Market text; `path` names it in messages.
pub fn parse_mtx(text: &str, path: &Path) -> Result<CsrMatrix, IoError> {
    let mut lines = text.lines().enumerate();
    let (_, header) = lines
        .next()
        .ok_or_else(|| IoError::parse(path, 1, "empty file, expected a %%MatrixMarket header"))?;
    let h: Vec<String> = header.split_whitespace().map(|t| t.to_ascii_lowercase()).collect();
    if h.len() < 5 || h[0] != "%%matrixmarket" || h[1] != "matrix" || h[2] != "coordinate" {
        return Err(IoError::parse(
            path,
            1,
            "expected '%%MatrixMarket matrix coordinate real general|symmetric'",
        ));
    }
    if h[3] != "real" && h[3] != "integer" {
        return Err(IoError::parse(path, 1, format!("unsupported field '{}'", h[3])));
    }
    let symmetric = match h[4].as_str() {
        "general" => false,
        "symmetric" => true,
        other => return Err(IoError::parse(path, 1, format!("unsupported symmetry '{other}'"))),
    };
    let mut size: Option<(usize, usize, usize)> = None;
    let mut triplets = Vec::new();
    for (i, line) in lines {
        let ln = i + 1;
        let t = line.trim();
        if t.is_empty() || t.starts_with('%') {
            continue;
        }
        let f: Vec<&str> = t.split_whitespace().collect();
        match size {
            None => {
                if f.len() != 3 {
                    return Err(IoError::parse(path, ln, "expected 'rows cols entries'"));
                }
                let p = |s: &str| {
                    s.parse::<usize>()
                        .map_err(|_| IoError::parse(path, ln, format!("bad size '{s}'")))
                };
                let (r, c, nnz) = (p(f[0])?, p(f[1])?, p(f[2])?);
                if nnz > r.saturating_mul(c) || nnz > 1 << 31 {
                    return Err(IoError::parse(
                        path,
                        ln,
                        format!("{nnz} entries do not fit a {r}x{c} matrix"),
                    ));
                }
                triplets.reserve(nnz);
                size = Some((r, c, nnz));
            }
            Some((nr, nc, _)) => {
                if f.len() != 3 {
                    return Err(IoError::parse(path, ln, "expected 'row col value'"));
                }
                let r: usize = f[0]
                    .parse()
                    .map_err(|_| IoError::parse(path, ln, format!("bad row '{}'", f[0])))?;
                let c: usize = f[1]
                    .parse()
                    .map_err(|_| IoError::parse(path, ln, format!("bad column '{}'", f[1])))?;
                let v: f64 = f[2]
                    .parse()
                    .map_err(|_| IoError::parse(path, ln, format!("bad value '{}'", f[2])))?;
                if r == 0 || c == 0 || r > nr || c > nc {
                    return Err(IoError::parse(
                        path,
                        ln,
                        format!("entry ({r}, {c}) outside the {nr}x{nc} matrix"),
                    ));
                }
                if !v.is_finite() {
                    return Err(IoError::parse(path, ln, format!("value {v} is not finite")));
                }
                triplets.push((r - 1, c - 1, v));
                if symmetric && r != c {
                    triplets.push((c - 1, r - 1, v));
                }
            }
        }
    }
    let (nr, nc, nnz) = size.ok_or_else(|| IoError::parse(path, 1, "missing size line"))?;
    let stored = if symmetric {
        triplets.iter().filter(|t| t.0 >= t.1).count()
    } else {
        triplets.len()
    };
    if stored != nnz {
        return Err(IoError::invalid(
            path,
            format!("header announces {nnz} entries, file has {stored}"),
        ));
    }
    CsrMatrix::from_triplets(nr, nc, &triplets).map_err(|e| IoError::invalid(path, e.to_string()))
}
