//! The stencil form of a sparse matrix: a few shared stencils for the rows that have them, CSR
//! for the others (see `shaders/shared/mg_row.wgsl`).
//!
//! The matrices of a grid hierarchy ([`glatt_core::gmg::GridMultigrid`]) repeat themselves: away
//! from the domain's boundary every row of a level operator `A_l` is the same stencil (Galerkin
//! products of a translation-invariant operator, summed in the same order), and every row of a
//! prolongation `P_l` (and of `P_l^T`) one of four, by the parity of its node. Stored in CSR,
//! each of those rows repeats its values (8 bytes) and column indices (4 bytes) per non-zero:
//! 98 MB for level 0 of a 1024^2 Hessian system, 155 MB for level 1, where cubic prolongation
//! widens the 13-point stencil to 81 points, 48 MB for `P_0` and as much for `P_0^T`.
//!
//! A row's entries fall into runs of consecutive columns (a grid row of the stencil: the
//! unknowns of consecutive nodes of a grid row are consecutive in row-major numbering). Rows
//! with the same run widths and the same values, bit for bit, share a stencil, stored once;
//! such a row keeps only its stencil's number and the first column of each run:
//! `(A x)_i = sum_d sum_t s_(d,t) x[c_(i,d) + t]`. Rows of stencils shared by fewer than
//! [`MIN_SHARED_ROWS`] rows stay in CSR. It is an exact re-encoding: the sum runs in CSR's order
//! (columns ascending), so products equal those of the CSR matrix. No geometry is needed, so
//! any matrix can be tried; [`StencilForm::detect`] declines where it would not save memory.

use crate::layout::MG_IRREGULAR as IRREGULAR;
use glatt_core::CsrMatrix;
use std::collections::HashMap;
use std::sync::Arc;

/// Words of the pattern's header: `[stencils, table_start, irregular_ptr_start, 0]`.
const HEADER: usize = 4;

/// A stencil is stored when at least this many rows share it.
pub const MIN_SHARED_ROWS: usize = 32;

/// At most this many stencils per matrix (the most shared ones).
const MAX_STENCILS: usize = 256;

/// A matrix in stencil form (module docs).
///
/// `pattern` (u32): the header `[S, t, q, 0]`; per row its code (for a regular row the position
/// of its block `[stencil s, c_0, ..., c_(D_s - 1)]`, for the `e`-th irregular row
/// `IRREGULAR | e`); at `t` per stencil `[D_s, position of its D_s run widths, index of its first
/// value]`; at `q` the `n_irr + 1` row pointers of the irregular rows (into `col` and `values`);
/// then the widths and the row blocks. `values`: the stencils' values, then the irregular rows';
/// `col`: the irregular rows' columns at the same indices (zeros before them).
#[derive(Debug, Clone, PartialEq)]
pub struct StencilForm {
    /// Shared by the forms of one structure ([`StencilForm::with_values`] copies values only).
    pattern: Arc<[u32]>,
    col: Arc<[u32]>,
    values: Vec<f64>,
    nrows: usize,
    ncols: usize,
    regular: usize,
    /// Per stencil the row whose values it holds.
    representatives: Vec<usize>,
}

/// Appends the run widths of a row with columns `cols` (maximal runs of consecutive columns)
/// to `out`.
fn runs(cols: &[u32], out: &mut Vec<u32>) {
    out.clear();
    for (k, &j) in cols.iter().enumerate() {
        match out.last_mut() {
            Some(w) if k > 0 && cols[k - 1] + 1 == j => *w += 1,
            _ => out.push(1),
        }
    }
}

/// FNV-1a of a row's run widths and value bits; collisions only cost a failed comparison.
fn hash(widths: &[u32], values: &[f64]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for w in widths
        .iter()
        .map(|&w| u64::from(w))
        .chain([u64::MAX])
        .chain(values.iter().map(|v| v.to_bits()))
    {
        h ^= w;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Whether two rows' values are equal bit for bit (a shared stencil must reproduce each row's
/// products exactly).
fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Bytes of an `nrows`-row matrix with `nnz` entries in CSR as the device stores it (u32
/// indices, f64 values).
fn csr_bytes(nrows: usize, nnz: usize) -> usize {
    nnz * 12 + (nrows + 1) * 4
}

impl StencilForm {
    /// The stencil form of `a` with the stencils that at least [`MIN_SHARED_ROWS`] rows share
    /// (at most 256, the most shared); `None` when fewer than half the rows are stencil rows,
    /// when the form would not be at most three quarters of the CSR bytes, or when it exceeds
    /// 32-bit indices.
    pub fn detect(a: &CsrMatrix) -> Option<Self> {
        Self::detect_parts(a.ncols(), a.row_ptr(), a.col_idx(), a.values())
    }

    /// [`StencilForm::detect`] for the CSR arrays of an `(row_ptr.len() - 1) x ncols` matrix
    /// (`row_ptr` indexes `col_idx` and `values`), so that a re-indexed matrix whose values keep
    /// their order is tried without a copy of them.
    pub(crate) fn detect_parts(ncols: usize, rp: &[usize], ci: &[u32], vals: &[f64]) -> Option<Self> {
        let n = rp.len().checked_sub(1)?;
        if n == 0 || ncols > u32::MAX as usize || n >= IRREGULAR as usize {
            return None;
        }
        if rp.last().is_some_and(|&e| e > ci.len() || e > vals.len()) {
            return None;
        }
        let nnz = rp[n] - rp[0];
        let cols = |i: usize| &ci[rp[i]..rp[i + 1]];
        let mut widths = Vec::new();
        let mut counts: HashMap<u64, (usize, usize)> = HashMap::new();
        let hashes: Vec<u64> = (0..n)
            .map(|i| {
                runs(cols(i), &mut widths);
                let h = hash(&widths, &vals[rp[i]..rp[i + 1]]);
                counts.entry(h).or_insert((0, i)).0 += 1;
                h
            })
            .collect();
        let mut shared: Vec<(u64, usize, usize)> = counts
            .into_iter()
            .filter(|&(_, (c, _))| c >= MIN_SHARED_ROWS)
            .map(|(h, (c, first))| (h, c, first))
            .collect();
        // Most shared first; ties by first row, so the form does not depend on hash order.
        shared.sort_unstable_by_key(|&(_, c, first)| (std::cmp::Reverse(c), first));
        shared.truncate(MAX_STENCILS);
        if 2 * shared.iter().map(|s| s.1).sum::<usize>() < n {
            return None;
        }
        // The stencils: widths and values of each one's first row.
        let id: HashMap<u64, usize> = shared.iter().enumerate().map(|(s, &(h, _, _))| (h, s)).collect();
        let mut table = Vec::with_capacity(3 * shared.len());
        let mut all_widths: Vec<Vec<u32>> = Vec::with_capacity(shared.len());
        let mut values = Vec::new();
        for &(_, _, first) in &shared {
            runs(cols(first), &mut widths);
            table.push([widths.len() as u32, 0, u32::try_from(values.len()).ok()?]);
            all_widths.push(widths.clone());
            values.extend_from_slice(&vals[rp[first]..rp[first + 1]]);
        }
        let mut col = vec![0u32; values.len()];
        // Regular rows: the block's position among the blocks (made absolute below).
        let mut codes: Vec<u32> = Vec::with_capacity(n);
        let mut blocks: Vec<u32> = Vec::new();
        let mut irr_ptr = vec![u32::try_from(values.len()).ok()?];
        let mut regular = 0;
        for i in 0..n {
            let row = &vals[rp[i]..rp[i + 1]];
            let stencil = id.get(&hashes[i]).copied().filter(|&s| {
                runs(cols(i), &mut widths);
                let first = shared[s].2;
                widths == all_widths[s] && same_bits(row, &vals[rp[first]..rp[first + 1]])
            });
            match stencil {
                Some(s) => {
                    codes.push(blocks.len() as u32);
                    blocks.push(s as u32);
                    let mut k = rp[i];
                    for &w in &all_widths[s] {
                        blocks.push(ci[k]);
                        k += w as usize;
                    }
                    regular += 1;
                }
                None => {
                    codes.push(IRREGULAR | (irr_ptr.len() as u32 - 1));
                    col.extend_from_slice(&ci[rp[i]..rp[i + 1]]);
                    values.extend_from_slice(row);
                    irr_ptr.push(u32::try_from(col.len()).ok()?);
                }
            }
        }
        if 2 * regular < n {
            return None;
        }
        // Layout: header, codes, table, irregular pointers, widths, blocks.
        let t = HEADER + n;
        let q = t + 3 * table.len();
        let w0 = q + irr_ptr.len();
        let b0 = w0 + all_widths.iter().map(Vec::len).sum::<usize>();
        let total = b0 + blocks.len();
        if total >= IRREGULAR as usize {
            return None;
        }
        let mut pattern = Vec::with_capacity(total);
        pattern.extend([table.len() as u32, t as u32, q as u32, 0]);
        pattern.extend(
            codes
                .iter()
                .map(|&c| if c & IRREGULAR == 0 { c + b0 as u32 } else { c }),
        );
        let mut wpos = w0;
        for (entry, w) in table.iter_mut().zip(&all_widths) {
            entry[1] = wpos as u32;
            wpos += w.len();
        }
        pattern.extend(table.iter().flatten());
        pattern.extend(irr_ptr);
        pattern.extend(all_widths.iter().flatten());
        pattern.extend(blocks);
        let form = Self {
            pattern: pattern.into(),
            col: col.into(),
            values,
            nrows: n,
            ncols,
            regular,
            representatives: shared.iter().map(|&(_, _, first)| first).collect(),
        };
        (4 * form.bytes() <= 3 * csr_bytes(n, nnz)).then_some(form)
    }

    /// The form of `a` with this form's structure: `a` has the pattern of the matrix this form
    /// encodes (the same columns in every row) and its rows share stencils as that matrix's did
    /// (new values, a new alpha). `None` when they do not, bit for bit ([`StencilForm::detect`]
    /// then finds another form).
    pub fn with_values(&self, a: &CsrMatrix) -> Option<Self> {
        if a.nrows() != self.nrows || a.ncols() != self.ncols {
            return None;
        }
        let (rp, ci, vals) = (a.row_ptr(), a.col_idx(), a.values());
        let p = &self.pattern;
        let (t, q) = (p[1] as usize, p[2] as usize);
        let mut values = vec![0.0; self.values.len()];
        let mut widths = Vec::new();
        for i in 0..self.nrows {
            let code = p[HEADER + i];
            let row = &vals[rp[i]..rp[i + 1]];
            if code & IRREGULAR == 0 {
                let b = code as usize;
                let s = p[b] as usize;
                let (d, w0, k0) = (
                    p[t + 3 * s] as usize,
                    p[t + 3 * s + 1] as usize,
                    p[t + 3 * s + 2] as usize,
                );
                // The same runs at the same columns.
                runs(&ci[rp[i]..rp[i + 1]], &mut widths);
                if widths[..] != p[w0..w0 + d] {
                    return None;
                }
                let mut k = rp[i];
                for (dd, &w) in widths.iter().enumerate() {
                    if ci[k] != p[b + 1 + dd] {
                        return None;
                    }
                    k += w as usize;
                }
                // The same values as the stencil's representative row (itself checked in turn).
                let r = self.representatives[s];
                let rep_row = &vals[rp[r]..rp[r + 1]];
                if !same_bits(row, rep_row) {
                    return None;
                }
                if i == r {
                    values[k0..k0 + row.len()].copy_from_slice(row);
                }
            } else {
                let e = (code & !IRREGULAR) as usize;
                let (start, end) = (p[q + e] as usize, p[q + e + 1] as usize);
                let cols = &ci[rp[i]..rp[i + 1]];
                if cols.len() != end - start || !cols.iter().zip(&self.col[start..end]).all(|(&j, &c)| j == c) {
                    return None;
                }
                values[start..end].copy_from_slice(row);
            }
        }
        Some(Self {
            pattern: Arc::clone(&self.pattern),
            col: Arc::clone(&self.col),
            values,
            nrows: self.nrows,
            ncols: self.ncols,
            regular: self.regular,
            representatives: self.representatives.clone(),
        })
    }

    /// `y = A x` decoded as `mg_row.wgsl` does (the CPU twin of the device rows).
    pub fn spmv(&self, x: &[f64], y: &mut [f64]) {
        let p = &self.pattern;
        let (t, q) = (p[1] as usize, p[2] as usize);
        for (i, yi) in y.iter_mut().enumerate().take(self.nrows) {
            let code = p[HEADER + i];
            let mut s = 0.0;
            if code & IRREGULAR == 0 {
                let b = code as usize;
                let e = t + 3 * p[b] as usize;
                let (d, w0, mut k) = (p[e] as usize, p[e + 1] as usize, p[e + 2] as usize);
                for dd in 0..d {
                    let base = p[b + 1 + dd] as usize;
                    for off in 0..p[w0 + dd] as usize {
                        s += self.values[k] * x[base + off];
                        k += 1;
                    }
                }
            } else {
                let e = (code & !IRREGULAR) as usize;
                for k in p[q + e] as usize..p[q + e + 1] as usize {
                    s += self.values[k] * x[self.col[k] as usize];
                }
            }
            *yi = s;
        }
    }

    /// The header, row codes, stencil table, irregular row pointers, widths and row blocks.
    pub fn pattern(&self) -> &[u32] {
        &self.pattern
    }

    /// Columns of the irregular rows (at their values' indices).
    pub fn columns(&self) -> &[u32] {
        &self.col
    }

    /// The stencils' values, then the irregular rows'.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Rows.
    pub fn nrows(&self) -> usize {
        self.nrows
    }

    /// Rows stored as a stencil.
    pub fn regular_rows(&self) -> usize {
        self.regular
    }

    /// Number of stencils.
    pub fn stencils(&self) -> usize {
        self.representatives.len()
    }

    /// Whether `other` encodes a matrix with the same rows in the same places (the same pattern
    /// and columns; values may differ), so that only its values need uploading.
    pub fn same_structure(&self, other: &StencilForm) -> bool {
        let same = |a: &Arc<[u32]>, b: &Arc<[u32]>| Arc::ptr_eq(a, b) || a == b;
        same(&self.pattern, &other.pattern) && same(&self.col, &other.col)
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

    fn check_exact(name: &str, a: &CsrMatrix, f: &StencilForm) {
        let x: Vec<f64> = (0..a.ncols()).map(|i| ((i * 37 % 101) as f64 - 50.0) / 7.0).collect();
        let mut y = vec![0.0; a.nrows()];
        let mut want = vec![0.0; a.nrows()];
        f.spmv(&x, &mut y);
        a.mul_vec_into(&x, &mut want);
        assert_eq!(y, want, "{name}");
    }

    /// The level operators and transfers of a 96^2 Hessian hierarchy that have a stencil form
    /// multiply exactly as their CSR matrices do; the fine levels and P_0, P_0^T have one.
    #[test]
    fn stencil_form_is_exact_re_encoding() {
        let g = disk(96);
        let q = g.energy_matrix(Energy::Hessian).expect("Q");
        let m = CsrMatrix::from_diagonal(&g.mass_diagonal());
        let a0 = q.add_scaled(1e-3, &m, 1.0 - 1e-3).expect("A");
        let mg = GridMultigrid::new(96, 96, g.nodes(), &a0, &MultigridOptions::default()).expect("mg");
        let ops: Vec<&CsrMatrix> = std::iter::once(&a0).chain(mg.coarse_operators()).collect();
        let mut formed = Vec::new();
        for (l, a) in ops.iter().enumerate() {
            if let Some(f) = StencilForm::detect(a) {
                check_exact(&format!("A_{l}"), a, &f);
                formed.push(l);
            }
        }
        assert!(formed.starts_with(&[0, 1]), "levels in stencil form: {formed:?}");
        let f0 = StencilForm::detect(&a0).expect("level 0");
        // On a padded layout's pattern with the unpadded values (no copy of them), the form of
        // the re-indexed matrix; a value array shorter than the pattern's has none.
        let level = crate::block::PaddedLevel::new(mg.level_grids().next().expect("level 0")).expect("padded level 0");
        let padded = crate::block::reindex(&a0, Some(&level), Some(&level)).expect("re-indexed");
        let (_, ncols, rp, ci) = crate::block::reindex_pattern(&a0, Some(&level), Some(&level)).expect("pattern");
        let parts = StencilForm::detect_parts(ncols, &rp, &ci, a0.values()).expect("a form");
        assert_eq!(Some(&parts), StencilForm::detect(&padded).as_ref());
        assert_eq!(parts.nrows(), level.len());
        check_exact("padded A_0", &padded, &parts);
        assert!(StencilForm::detect_parts(ncols, &rp, &ci, &a0.values()[1..]).is_none());
        assert!(
            f0.regular_rows() * 10 > a0.nrows() * 8,
            "{} of {}",
            f0.regular_rows(),
            a0.nrows()
        );
        let p0 = mg.prolongations().next().expect("P_0");
        // P's rows: one stencil per parity class of the fine node (four); P^T's: one for the
        // interior coarse nodes, variants near the boundary.
        for (name, p, min_stencils) in [("P_0", p0.clone(), 4), ("P_0^T", p0.transpose(), 1)] {
            let f = StencilForm::detect(&p).unwrap_or_else(|| panic!("{name} has no stencil form"));
            assert!(f.stencils() >= min_stencils, "{name}: {} stencils", f.stencils());
            check_exact(name, &p, &f);
        }
    }

    #[test]
    fn small_or_irregular_matrices_have_no_form() {
        // Fewer rows than a stencil needs to be shared.
        assert!(StencilForm::detect(&CsrMatrix::from_diagonal(&[2.0; 8])).is_none());
        // Every value different: no row shares a stencil.
        let d: Vec<f64> = (0..100).map(|i| 1.0 + i as f64).collect();
        assert!(StencilForm::detect(&CsrMatrix::from_diagonal(&d)).is_none());
        // A tridiagonal matrix (one stencil) with its end rows in CSR; `right(i)` is the column
        // of row i's right neighbour.
        let n = 100;
        let tridiagonal = |right: &dyn Fn(usize) -> usize| {
            let mut t = Vec::new();
            for i in 0..n {
                t.push((i, i, 2.0));
                if i > 0 {
                    t.push((i, i - 1, -1.0));
                }
                if i + 1 < n {
                    t.push((i, right(i), -1.0));
                }
            }
            CsrMatrix::from_triplets(n, n, &t).expect("tridiagonal")
        };
        let a = tridiagonal(&|i| i + 1);
        let f = StencilForm::detect(&a).expect("one stencil");
        assert_eq!((f.stencils(), f.regular_rows()), (1, n - 2));
        check_exact("tridiagonal", &a, &f);
        let b = a.add_scaled(3.0, &a, 0.0).expect("scaled");
        let g = StencilForm::detect(&b).expect("scaled");
        assert!(g.same_structure(&f) && g.values() != f.values());
        // New values with the old structure: the same form as a fresh detection.
        assert_eq!(f.with_values(&b).as_ref(), Some(&g));
        check_exact("scaled", &b, &g);
        // Values that break a shared stencil: not the old structure.
        let mut c = b.clone();
        let k = c.position(50, 50).expect("diagonal");
        c.values_mut()[k] = 7.0;
        assert!(f.with_values(&c).is_none());
        // The same row lengths and values at other columns: not the old pattern.
        // (Row 40's right neighbour two columns away: a gap in its run.)
        let shifted = tridiagonal(&|i| if i == 40 { i + 2 } else { i + 1 });
        assert!(f.with_values(&shifted).is_none());
        let wider = CsrMatrix::from_csr(
            n,
            n + 1,
            a.row_ptr().to_vec(),
            a.col_idx().to_vec(),
            a.values().to_vec(),
        )
        .expect("wider");
        assert!(f.with_values(&wider).is_none());
    }
}
