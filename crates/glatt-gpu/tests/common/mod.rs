//! Shared helpers of the GPU tests: the device (skip or fail when there is none), fixtures, a
//! deterministic random generator, comparisons.
#![allow(dead_code)]

use glatt_core::{CsrMatrix, GridDomain};
use glatt_gpu::{GpuContext, GpuOptions};
use std::sync::OnceLock;

/// Whether `GLATT_REQUIRE_GPU` asks for the GPU tests to run (set to anything but `0` or empty;
/// `scripts/test` sets it on lavapipe, which has `SHADER_F64`).
pub fn required() -> bool {
    std::env::var("GLATT_REQUIRE_GPU").is_ok_and(|v| !v.is_empty() && v != "0")
}

/// [`context`] when the adapter has `SHADER_F64`; without it `None` (a note), or a failure when
/// the GPU tests are [`required`].
pub fn f64_context() -> Option<GpuContext> {
    let ctx = context()?;
    if ctx.has_f64() {
        return Some(ctx);
    }
    assert!(!required(), "GLATT_REQUIRE_GPU is set but the adapter lacks SHADER_F64");
    eprintln!("note: skipping, adapter lacks SHADER_F64");
    None
}

/// Asserts that an adapter without `SHADER_F64` is acceptable (the GPU tests are not
/// [`required`]) before a test drops its f64 cases.
pub fn allow_missing_f64(ctx: &GpuContext) {
    assert!(
        ctx.has_f64() || !required(),
        "GLATT_REQUIRE_GPU is set but the adapter lacks SHADER_F64"
    );
}

/// The shared context, or `None` (with a printed note) when no adapter exists. With
/// `GLATT_REQUIRE_GPU` set ([`required`]) a missing adapter fails the test instead.
pub fn context() -> Option<GpuContext> {
    static CTX: OnceLock<Result<GpuContext, String>> = OnceLock::new();
    let c = CTX.get_or_init(|| GpuContext::new(&GpuOptions::default()).map_err(|e| e.to_string()));
    match c {
        Ok(ctx) => Some(ctx.clone()),
        Err(e) => {
            if required() {
                panic!("GLATT_REQUIRE_GPU is set but no GPU adapter is usable: {e}");
            }
            eprintln!("note: skipping GPU test, no adapter ({e}); set GLATT_REQUIRE_GPU=1 to make this an error");
            None
        }
    }
}

pub fn data_path(name: &str) -> String {
    format!("{}/../../tests/data/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// Reads a Matrix Market `coordinate real` file (`general`, or `symmetric` with one triangle stored).
pub fn read_mtx(name: &str) -> CsrMatrix {
    let text = std::fs::read_to_string(data_path(name)).expect("fixture");
    let symmetric = text.lines().next().is_some_and(|l| l.contains("symmetric"));
    let mut lines = text.lines().filter(|l| !l.starts_with('%') && !l.trim().is_empty());
    let head: Vec<usize> = lines
        .next()
        .expect("size line")
        .split_whitespace()
        .map(|t| t.parse().expect("size"))
        .collect();
    let mut t = Vec::with_capacity(head[2]);
    for l in lines {
        let mut it = l.split_whitespace();
        let r: usize = it.next().expect("row").parse().expect("row");
        let c: usize = it.next().expect("col").parse().expect("col");
        let v: f64 = it.next().expect("val").parse().expect("val");
        t.push((r - 1, c - 1, v));
        if symmetric && r != c {
            t.push((c - 1, r - 1, v));
        }
    }
    CsrMatrix::from_triplets(head[0], head[1], &t).expect("valid mtx")
}

pub fn read_values(name: &str) -> Vec<f64> {
    std::fs::read_to_string(data_path(name))
        .expect("fixture")
        .split_whitespace()
        .map(|t| t.parse().expect("number"))
        .collect()
}

/// The 24x20 reference grid, h = 1/19.
pub fn grid24x20() -> GridDomain {
    let text = std::fs::read_to_string(data_path("grid24x20.mask.txt")).expect("mask");
    let rows: Vec<Vec<bool>> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|t| t == "1").collect())
        .collect();
    let (r, c) = (rows.len(), rows[0].len());
    GridDomain::new(r, c, 1.0 / 19.0, rows.concat()).expect("grid")
}

/// Deterministic xorshift generator.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.0 = x;
        x
    }
    /// Uniform in [-1, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
    pub fn vec(&mut self, n: usize) -> Vec<f64> {
        (0..n).map(|_| self.uniform()).collect()
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// A random sparse symmetric diagonally dominant (hence SPD) matrix.
pub fn random_spd(n: usize, rng: &mut Rng) -> CsrMatrix {
    let mut t = Vec::new();
    let mut diag = vec![1.0; n];
    for i in 0..n {
        for _ in 0..3 {
            if n > 1 {
                let j = rng.below(n);
                if j != i {
                    let v = rng.uniform();
                    t.push((i, j, v));
                    t.push((j, i, v));
                    diag[i] += v.abs();
                    diag[j] += v.abs();
                }
            }
        }
    }
    for (i, d) in diag.iter().enumerate() {
        t.push((i, i, *d));
    }
    CsrMatrix::from_triplets(n, n, &t).expect("spd")
}

/// max_i |a_i - b_i| / max_i |b_i|.
pub fn rel_max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// ||a - b|| / ||b||.
pub fn rel_l2(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    d / nb.max(1e-300)
}

/// Assembled 5-point graph Laplacian K of the mask, and its rows kept by `laplacian-natural`.
pub fn assembled_k(g: &GridDomain) -> (CsrMatrix, Vec<f64>) {
    let n = g.num_unknowns();
    let mut t = Vec::new();
    let mut keep = vec![0.0; n];
    for (i, &(r, c)) in g.nodes().iter().enumerate() {
        let (r, c) = (r as isize, c as isize);
        let mut all = true;
        for (dr, dc) in [(0, 1), (0, -1), (1, 0), (-1, 0)] {
            match g.unknown(r + dr, c + dc) {
                Some(j) => {
                    t.push((i, j, 1.0));
                    t.push((i, i, -1.0));
                }
                None => all = false,
            }
        }
        if all {
            keep[i] = 1.0;
        }
    }
    (CsrMatrix::from_triplets(n, n, &t).expect("K"), keep)
}
