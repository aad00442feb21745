//! Text files of values: one number per line (`--values`, `--out`), and `index value` lines
//! (`--fixed`).

use crate::error::IoError;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

fn read_text(path: &Path) -> Result<String, IoError> {
    std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))
}

/// Lines that carry data: not blank, not a `#` or `%` comment; with their 1-based numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#') && !l.starts_with('%'))
}

fn parse_number(path: &Path, line: usize, token: &str) -> Result<f64, IoError> {
    let v: f64 = token
        .parse()
        .map_err(|_| IoError::parse(path, line, format!("'{token}' is not a number")))?;
    if !v.is_finite() {
        return Err(IoError::parse(path, line, format!("value {token} is not finite")));
    }
    Ok(v)
}

/// Reads one finite number per line (blank lines and `#` comments skipped).
pub fn read_values(path: &Path) -> Result<Vec<f64>, IoError> {
    parse_values(&read_text(path)?, path)
}

/// Parses one number per line; several whitespace-separated numbers on a line are an error.
pub fn parse_values(text: &str, path: &Path) -> Result<Vec<f64>, IoError> {
    data_lines(text)
        .map(|(ln, l)| {
            let mut it = l.split_whitespace();
            let tok = it.next().unwrap_or("");
            if it.next().is_some() {
                return Err(IoError::parse(path, ln, "expected one number per line"));
            }
            parse_number(path, ln, tok)
        })
        .collect()
}

/// Reads `index value` lines (0-based indices of unknowns).
pub fn read_fixed(path: &Path) -> Result<Vec<(usize, f64)>, IoError> {
    parse_fixed(&read_text(path)?, path)
}

/// Parses `index value` lines.
pub fn parse_fixed(text: &str, path: &Path) -> Result<Vec<(usize, f64)>, IoError> {
    let out: Vec<(usize, f64)> = data_lines(text)
        .map(|(ln, l)| {
            let f: Vec<&str> = l.split_whitespace().collect();
            if f.len() != 2 {
                return Err(IoError::parse(path, ln, "expected 'index value'"));
            }
            let k: usize = f[0]
                .parse()
                .map_err(|_| IoError::parse(path, ln, format!("'{}' is not a non-negative index", f[0])))?;
            Ok((k, parse_number(path, ln, f[1])?))
        })
        .collect::<Result<_, _>>()?;
    if out.is_empty() {
        return Err(IoError::invalid(path, "no fixed values"));
    }
    Ok(out)
}

/// Writes one value per line, each with enough digits to round-trip exactly.
pub fn write_values(path: &Path, values: &[f64]) -> Result<(), IoError> {
    let file = File::create(path).map_err(|e| IoError::io(path, e))?;
    let mut w = BufWriter::new(file);
    for v in values {
        writeln!(w, "{v:?}").map_err(|e| IoError::io(path, e))?;
    }
    w.flush().map_err(|e| IoError::io(path, e))
}
