//! The stencil form of a grid level's operator: one shared stencil for the rows that have it,
//! CSR for the others (see `shaders/shared/mg_row.wgsl`).
//!
//! A level of a grid hierarchy ([`glatt_core::gmg::GridMultigrid`]) has one row per grid node.
//! Away from the domain's boundary every row of `A_l` is the same stencil: the same offsets
//! `(dr, dc)` to its neighbours, with the same values (Galerkin products of a
//! translation-invariant operator, summed in the same order). Stored in CSR, each of those rows
//! repeats its values (8 bytes) and column indices (4 bytes) per non-zero: 98 MB for level 0 of
//! a 1024^2 Hessian system and 155 MB for level 1, where cubic prolongation widens the 13-point
//! stencil to 81 points (121 below). The stencil form stores the shared stencil once, grouped
//! in its `D` runs (entries of one grid row `dr` with consecutive columns `dc`), and per regular
//! row `D` offsets `delta_d`: the unknown at the run's first point minus the row's own index
//! (the unknowns of consecutive nodes of a grid row are consecutive in row-major numbering, and
//! every point of a row's stencil is a node). So `(A x)_i = sum_d sum_t s_(d,t) x[i + delta_d + t]`:
//! the reads of `x` are runs. Rows that differ are kept in CSR. It is an exact re-encoding: regular rows are those
//! whose offsets and values equal the stencil's bit for bit, and the sum runs in CSR's order
//! (columns ascending), so products equal those of the CSR matrix.

use crate::layout::MG_IRREGULAR as IRREGULAR;
use glatt_core::gmg::LevelGrid;
use glatt_core::CsrMatrix;
use std::collections::HashMap;

/// Words of the pattern's header: `[D runs, widths_start, irregular_ptr_start, K points]`.
const HEADER: usize = 4;

/// A level operator in stencil form (module docs).
///
/// `pattern` (u32): the header `[D, o, q, K]`, then per row its code (for a regular row the
/// position in `pattern` of its `D` offsets `delta_d`, i32 bits; `IRREGULAR | e` for the `e`-th
/// irregular row), at `o` the widths of the stencil's `D` runs, at `q` the `n_irr + 1` row
/// pointers of the irregular rows (into `col` and `values`, from `K` on), then the regular rows'
/// offsets. `col`: the irregular rows' columns, after `K` unused entries. `values`: the `K`
/// stencil values (row-major), then the irregular rows' values.
#[derive(Debug, Clone, PartialEq)]
pub struct StencilForm {
    pattern: Vec<u32>,
    col: Vec<u32>,
    values: Vec<f64>,
    nrows: usize,
    regular: usize,
}

/// A row's entries as `(dr, dc, value bits)`.
fn signature(a: &CsrMatrix, grid: &LevelGrid, i: usize, out: &mut Vec<(i64, i64, u64)>) {
    out.clear();
    let (ri, ci) = grid.nodes[i];
    let (rp, cols, vals) = (a.row_ptr(), a.col_idx(), a.values());
    for k in rp[i]..rp[i + 1] {
        let (rj, cj) = grid.nodes[cols[k]];
        out.push((rj as i64 - ri as i64, cj as i64 - ci as i64, vals[k].to_bits()));
    }
}

fn hash(sig: &[(i64, i64, u64)]) -> u64 {
    // FNV-1a over the words; collisions only cost a failed comparison.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &(dr, dc, v) in sig {
        for w in [dr as u64, dc as u64, v] {
            h ^= w;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// The stencil's runs: `(index of its first entry, width)` per maximal run of entries in one
/// grid row (`dr`) with consecutive columns (`dc`).
fn runs(stencil: &[(i64, i64, u64)]) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for (k, &(dr, dc, _)) in stencil.iter().enumerate() {
        match out.last_mut() {
            Some((_, w)) if k > 0 && stencil[k - 1].0 == dr && stencil[k - 1].1 + 1 == dc => *w += 1,
            _ => out.push((k, 1)),
        }
    }
    out
}

impl StencilForm {
    /// The stencil form of `a`, whose unknowns are the nodes of `grid`, with the most frequent
    /// row as the stencil; `None` when fewer than half the rows are that stencil (small coarse
    /// levels, where the boundary dominates), when `grid` does not match `a`, or when the
    /// pattern exceeds 32-bit indices.
    pub fn detect(a: &CsrMatrix, grid: &LevelGrid) -> Option<Self> {
        let n = a.nrows();
        if grid.nodes.len() != n || a.ncols() != n || n == 0 || n >= IRREGULAR as usize {
            return None;
        }
        let mut sig = Vec::new();
        let mut counts: HashMap<u64, (usize, usize)> = HashMap::new();
        let hashes: Vec<u64> = (0..n)
            .map(|i| {
                signature(a, grid, i, &mut sig);
                let h = hash(&sig);
                counts.entry(h).or_insert((0, i)).0 += 1;
                h
            })
            .collect();
        let (&best, &(count, first)) = counts.iter().max_by_key(|(_, &(c, f))| (c, std::cmp::Reverse(f)))?;
        if 2 * count < n {
            return None;
        }
        let mut stencil = Vec::new();
        signature(a, grid, first, &mut stencil);
        let runs = runs(&stencil);
        let (k, d) = (stencil.len(), runs.len());
        let (rp, ci, vals) = (a.row_ptr(), a.col_idx(), a.values());
        let mut regular_rows = Vec::new();
        let mut irr_ptr = vec![k as u32];
        let mut col = vec![0u32; k];
        let mut values: Vec<f64> = stencil.iter().map(|&(_, _, v)| f64::from_bits(v)).collect();
        let mut codes = Vec::with_capacity(n);
        for i in 0..n {
            let is_regular = hashes[i] == best && {
                signature(a, grid, i, &mut sig);
                sig == stencil
            };
            if is_regular {
                codes.push(None);
                regular_rows.push(i);
            } else {
                codes.push(Some(IRREGULAR | (irr_ptr.len() as u32 - 1)));
                col.extend(ci[rp[i]..rp[i + 1]].iter().map(|&j| j as u32));
                values.extend_from_slice(&vals[rp[i]..rp[i + 1]]);
                irr_ptr.push(u32::try_from(col.len()).ok()?);
            }
        }
        if 2 * regular_rows.len() < n {
            return None;
        }
        let o = HEADER + n;
        let q = o + d;
        let deltas = q + irr_ptr.len();
        if deltas + regular_rows.len() * d >= IRREGULAR as usize {
            return None;
        }
        let mut pattern = Vec::with_capacity(deltas + regular_rows.len() * d);
        pattern.extend([d as u32, o as u32, q as u32, k as u32]);
        let mut next = deltas;
        pattern.extend(codes.iter().map(|c| {
            c.unwrap_or_else(|| {
                next += d;
                (next - d) as u32
            })
        }));
        pattern.extend(runs.iter().map(|&(_, w)| w as u32));
        pattern.extend(irr_ptr);
        for &i in &regular_rows {
            for &(first, _) in &runs {
                // The column of the run's first entry: row i's entry `first` (same pattern).
                let j = ci[rp[i] + first];
                pattern.push(i32::try_from(j as i64 - i as i64).ok()? as u32);
            }
        }
        Some(Self {
            pattern,
            col,
            values,
            nrows: n,
            regular: regular_rows.len(),
        })
    }

    /// `y = A x` decoded as `mg_row.wgsl` does (the CPU twin of the device rows).
    pub fn spmv(&self, x: &[f64], y: &mut [f64]) {
        let p = &self.pattern;
        let (d, o, q) = (p[0] as usize, p[1] as usize, p[2] as usize);
        for (i, yi) in y.iter_mut().enumerate().take(self.nrows) {
            let code = p[HEADER + i];
            let mut s = 0.0;
            if code & IRREGULAR == 0 {
                let mut kk = 0;
                for dd in 0..d {
                    let base = (i as i64 + p[code as usize + dd] as i32 as i64) as usize;
                    for t in 0..p[o + dd] as usize {
                        s += self.values[kk] * x[base + t];
                        kk += 1;
                    }
                }
            } else {
                let e = (code & !IRREGULAR) as usize;
                for kk in p[q + e] as usize..p[q + e + 1] as usize {
                    s += self.values[kk] * x[self.col[kk] as usize];
                }
            }
            *yi = s;
        }
    }

    /// The header, row codes, run widths, irregular row pointers and run offsets (`u32`).
    pub fn pattern(&self) -> &[u32] {
        &self.pattern
    }

    /// Columns of the irregular rows (after `K` unused entries).
    pub fn columns(&self) -> &[u32] {
        &self.col
    }

    /// The stencil's values, then the irregular rows'.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Rows.
    pub fn nrows(&self) -> usize {
        self.nrows
    }

    /// Rows stored as the stencil.
    pub fn regular_rows(&self) -> usize {
        self.regular
    }

    /// Points of the stencil.
    pub fn stencil_len(&self) -> usize {
        self.pattern[3] as usize
    }

    /// Whether `other` encodes a matrix with the same rows in the same places (the same pattern
    /// and columns; values may differ), so that only its values need uploading.
    pub fn same_structure(&self, other: &StencilForm) -> bool {
        self.pattern == other.pattern && self.col == other.col
    }

    /// Bytes of the three arrays.
    pub fn bytes(&self) -> usize {
        self.pattern.len() * 4 + self.col.len() * 4 + self.values.len() * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glatt_core::gmg::{GridMultigrid, MultigridOptions};
    use glatt_core::{Discretization, Energy, GridDomain};

    fn disk(n: usize) -> GridDomain {
        let h = 1.0 / (n as f64 - 1.0);
        GridDomain::from_fn(n, n, h, |x, y| {
            (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08
        })
        .expect("disk")
    }

    /// Every level of a 96^2 Hessian hierarchy that has a stencil form multiplies exactly as its
    /// CSR matrix does, the stencil covers most rows of the fine levels, and the form is smaller.
    #[test]
    fn stencil_form_is_exact_re_encoding() {
        let g = disk(96);
        let q = g.energy_matrix(Energy::Hessian).expect("Q");
        let m = CsrMatrix::from_diagonal(&g.mass_diagonal());
        let a0 = q.add_scaled(1e-3, &m, 1.0 - 1e-3).expect("A");
        let mg = GridMultigrid::new(96, 96, g.nodes(), &a0, &MultigridOptions::default()).expect("mg");
        let ops: Vec<&CsrMatrix> = std::iter::once(&a0).chain(mg.coarse_operators()).collect();
        let mut formed = 0;
        for (l, a) in ops.iter().enumerate() {
            let grid = mg.level_grid(l).expect("grid");
            let Some(f) = StencilForm::detect(a, grid) else {
                continue;
            };
            formed += 1;
            assert!(2 * f.regular_rows() >= a.nrows());
            assert!(f.bytes() < a.nnz() * 12, "level {l}: {} bytes", f.bytes());
            let x: Vec<f64> = (0..a.nrows()).map(|i| ((i * 37 % 101) as f64 - 50.0) / 7.0).collect();
            let mut y = vec![0.0; a.nrows()];
            let mut want = vec![0.0; a.nrows()];
            f.spmv(&x, &mut y);
            a.mul_vec_into(&x, &mut want);
            assert_eq!(y, want, "level {l}");
        }
        assert!(formed >= 2, "only {formed} levels in stencil form");
        let f0 = StencilForm::detect(&a0, mg.level_grid(0).expect("grid")).expect("level 0");
        assert_eq!(f0.stencil_len(), 13, "the Hessian's 13-point stencil");
        assert!(
            f0.regular_rows() * 10 > a0.nrows() * 8,
            "{} of {}",
            f0.regular_rows(),
            a0.nrows()
        );
    }

    #[test]
    fn mismatched_grid_has_no_form() {
        let a = CsrMatrix::from_diagonal(&[1.0, 2.0, 3.0]);
        let grid = LevelGrid {
            rows: 1,
            cols: 2,
            nodes: vec![(0, 0), (0, 1)],
        };
        assert!(StencilForm::detect(&a, &grid).is_none());
        let grid = LevelGrid {
            rows: 1,
            cols: 3,
            nodes: vec![(0, 0), (0, 1), (0, 2)],
        };
        // Three different diagonal values: no row is the majority's stencil.
        assert!(StencilForm::detect(&a, &grid).is_none());
        let same = CsrMatrix::from_diagonal(&[2.0, 2.0, 3.0]);
        let f = StencilForm::detect(&same, &grid).expect("two of three rows agree");
        assert_eq!(f.regular_rows(), 2);
        let mut y = vec![0.0; 3];
        f.spmv(&[1.0, 2.0, 3.0], &mut y);
        assert_eq!(y, vec![2.0, 4.0, 9.0]);
    }
}
