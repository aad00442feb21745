//! Compressed sparse row (CSR) matrices in f64.
//!
//! The one sparse type of glatt: operators are assembled into it, the GPU path uploads its three
//! arrays as they are, and the direct solver hands its pattern to faer. Column indices within a
//! row are always sorted and unique, and stored as `u32` (4 bytes an entry, as on the device; a
//! matrix has at most [`MAX_DIMENSION`] rows and columns).

/// The largest number of rows or columns of a [`CsrMatrix`]: column indices are `u32`, and a
/// transpose's columns are the rows.
pub const MAX_DIMENSION: usize = u32::MAX as usize;

/// Entries of `P` per chunk of coarse rows in [`CsrMatrix::galerkin_sets`]: 256Ki, a sixteenth
/// of the first prolongation of the 1024^2 `hessian` disk (3.96 million entries), whose chunk
/// of `A P` then holds about a sixteenth of the whole product's 15.9 million entries (196 MB)
/// plus the fine rows it shares with its neighbours (a band of a few grid rows of cubic
/// prolongation, computed for both chunks). Half as many chunks (512Ki) left the set-up's
/// peak 40-50 MB higher (432-482 against 393-433 MB, two runs each).
pub const GALERKIN_CHUNK_ENTRIES: usize = 1 << 18;

use crate::error::{GlattError, Result};
use crate::par::{for_blocks, map_blocks, row_blocks, run_queue, MIN_PARALLEL_NNZ, PRODUCT_BLOCKS};

/// A sparse matrix in CSR form with sorted, unique column indices in every row.
#[derive(Debug, Clone, PartialEq)]
pub struct CsrMatrix {
    nrows: usize,
    ncols: usize,
    row_ptr: Vec<usize>,
    col_idx: Vec<u32>,
    values: Vec<f64>,
}

/// Errors when a `nrows x ncols` matrix exceeds [`MAX_DIMENSION`].
fn check_dimensions(nrows: usize, ncols: usize) -> Result<()> {
    if nrows > MAX_DIMENSION || ncols > MAX_DIMENSION {
        return Err(GlattError::InvalidInput(format!(
            "a {nrows}x{ncols} sparse matrix exceeds {MAX_DIMENSION} rows or columns"
        )));
    }
    Ok(())
}

impl CsrMatrix {
    /// Builds `A` from `(row, col, value)` triplets; duplicates are summed (as in libigl and scipy).
    ///
    /// Errors if an index lies outside `nrows x ncols` or a dimension exceeds [`MAX_DIMENSION`].
    /// Runs in O(nnz + nrows) plus the sort of each row.
    pub fn from_triplets(nrows: usize, ncols: usize, triplets: &[(usize, usize, f64)]) -> Result<Self> {
        check_dimensions(nrows, ncols)?;
        let mut counts = vec![0usize; nrows + 1];
        for &(r, c, _) in triplets {
            if r >= nrows {
                return Err(GlattError::IndexOutOfRange {
                    what: "row".into(),
                    index: r,
                    len: nrows,
                });
            }
            if c >= ncols {
                return Err(GlattError::IndexOutOfRange {
                    what: "column".into(),
                    index: c,
                    len: ncols,
                });
            }
            counts[r + 1] += 1;
        }
        for i in 0..nrows {
            counts[i + 1] += counts[i];
        }
        let mut next = counts.clone();
        let mut cols = vec![0u32; triplets.len()];
        let mut vals = vec![0.0f64; triplets.len()];
        for &(r, c, v) in triplets {
            let k = next[r];
            // In range: c < ncols <= MAX_DIMENSION.
            cols[k] = c as u32;
            vals[k] = v;
            next[r] += 1;
        }
        // Sort each row and merge duplicates.
        let mut row_ptr = Vec::with_capacity(nrows + 1);
        row_ptr.push(0);
        let mut col_idx = Vec::with_capacity(triplets.len());
        let mut values = Vec::with_capacity(triplets.len());
        let mut scratch: Vec<(u32, f64)> = Vec::new();
        for r in 0..nrows {
            scratch.clear();
            scratch.extend((counts[r]..counts[r + 1]).map(|k| (cols[k], vals[k])));
            scratch.sort_unstable_by_key(|&(c, _)| c);
            let mut last: Option<u32> = None;
            for &(c, v) in &scratch {
                if last == Some(c) {
                    if let Some(x) = values.last_mut() {
                        *x += v;
                    }
                } else {
                    col_idx.push(c);
                    values.push(v);
                    last = Some(c);
                }
            }
            row_ptr.push(col_idx.len());
        }
        Ok(Self {
            nrows,
            ncols,
            row_ptr,
            col_idx,
            values,
        })
    }

    /// Builds a matrix from raw CSR arrays, checking every invariant (monotone `row_ptr`, sorted
    /// unique in-range columns, matching lengths, dimensions within [`MAX_DIMENSION`]).
    pub fn from_csr(
        nrows: usize,
        ncols: usize,
        row_ptr: Vec<usize>,
        col_idx: Vec<u32>,
        values: Vec<f64>,
    ) -> Result<Self> {
        check_dimensions(nrows, ncols)?;
        if row_ptr.len() != nrows + 1 {
            return Err(GlattError::LengthMismatch {
                what: "CSR row pointer".into(),
                expected: nrows + 1,
                got: row_ptr.len(),
            });
        }
        if col_idx.len() != values.len() || row_ptr[nrows] != col_idx.len() || row_ptr[0] != 0 {
            return Err(GlattError::InvalidInput("CSR arrays have inconsistent lengths".into()));
        }
        for r in 0..nrows {
            if row_ptr[r] > row_ptr[r + 1] {
                return Err(GlattError::InvalidInput(format!(
                    "CSR row pointer decreases at row {r}"
                )));
            }
            let row = &col_idx[row_ptr[r]..row_ptr[r + 1]];
            for (k, &c) in row.iter().enumerate() {
                if c as usize >= ncols {
                    return Err(GlattError::IndexOutOfRange {
                        what: "column".into(),
                        index: c as usize,
                        len: ncols,
                    });
                }
                if k > 0 && row[k - 1] >= c {
                    return Err(GlattError::InvalidInput(format!(
                        "CSR columns of row {r} are not sorted and unique"
                    )));
                }
            }
        }
        Ok(Self {
            nrows,
            ncols,
            row_ptr,
            col_idx,
            values,
        })
    }

    /// The `n x n` diagonal matrix with the given diagonal (`n` at most [`MAX_DIMENSION`]: an
    /// f64 slice that long would take 32 GiB).
    pub fn from_diagonal(diag: &[f64]) -> Self {
        let n = diag.len();
        Self {
            nrows: n,
            ncols: n,
            row_ptr: (0..=n).collect(),
            col_idx: (0..n as u32).collect(),
            values: diag.to_vec(),
        }
    }

    /// The `n x n` identity.
    pub fn identity(n: usize) -> Self {
        Self::from_diagonal(&vec![1.0; n])
    }

    /// The dimension `n` of this matrix if it is square, else [`GlattError::InvalidInput`]
    /// saying that `who` needs a square matrix.
    pub fn square_dim(&self, who: &str) -> Result<usize> {
        if self.ncols != self.nrows {
            return Err(GlattError::InvalidInput(format!(
                "{who} needs a square matrix, got {}x{}",
                self.nrows, self.ncols
            )));
        }
        Ok(self.nrows)
    }

    /// Number of rows.
    pub fn nrows(&self) -> usize {
        self.nrows
    }
    /// Number of columns.
    pub fn ncols(&self) -> usize {
        self.ncols
    }
    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.values.len()
    }
    /// Row pointer: the entries of row `r` are `row_ptr[r]..row_ptr[r+1]`.
    pub fn row_ptr(&self) -> &[usize] {
        &self.row_ptr
    }
    /// Column index of every stored entry.
    pub fn col_idx(&self) -> &[u32] {
        &self.col_idx
    }
    /// Value of every stored entry.
    pub fn values(&self) -> &[f64] {
        &self.values
    }
    /// Bytes of the three arrays: 4 per column index, 8 per value, 8 per row pointer.
    pub fn memory_bytes(&self) -> usize {
        self.nnz() * (4 + 8) + (self.nrows + 1) * 8
    }
    /// Mutable values: the pattern stays fixed, so this is how numeric updates are made.
    pub fn values_mut(&mut self) -> &mut [f64] {
        &mut self.values
    }

    /// Iterates over the `(col, value)` pairs of row `r`.
    pub fn row(&self, r: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let range = self.row_ptr[r]..self.row_ptr[r + 1];
        self.col_idx[range.clone()]
            .iter()
            .map(|&c| c as usize)
            .zip(self.values[range].iter().copied())
    }

    /// Position of entry `(r, c)` in the value array, if it is stored.
    pub fn position(&self, r: usize, c: usize) -> Option<usize> {
        if r >= self.nrows || c >= self.ncols {
            return None;
        }
        let start = self.row_ptr[r];
        self.col_idx[start..self.row_ptr[r + 1]]
            .binary_search(&(c as u32))
            .ok()
            .map(|k| start + k)
    }

    /// Entry `(r, c)`, zero where not stored.
    pub fn get(&self, r: usize, c: usize) -> f64 {
        self.position(r, c).map_or(0.0, |k| self.values[k])
    }

    /// `1 / a_ii` for every row, or `(i, a_ii)` of the first row whose diagonal is not positive
    /// and finite (the matrix is then not positive definite): the smoothers' scaling.
    pub fn positive_inverse_diagonal(&self) -> std::result::Result<Vec<f64>, (usize, f64)> {
        self.diagonal()
            .into_iter()
            .enumerate()
            .map(|(i, d)| {
                if d > 0.0 && d.is_finite() {
                    Ok(1.0 / d)
                } else {
                    Err((i, d))
                }
            })
            .collect()
    }

    /// The diagonal `A_ii` (zero where not stored).
    pub fn diagonal(&self) -> Vec<f64> {
        (0..self.nrows.min(self.ncols)).map(|i| self.get(i, i)).collect()
    }

    /// `y = A x`, on row blocks spread over the machine's cores for large matrices (each row's
    /// sum is the same either way). Panics only on a length mismatch, which is a programming
    /// error.
    pub fn mul_vec_into(&self, x: &[f64], y: &mut [f64]) {
        assert_eq!(x.len(), self.ncols, "x has the wrong length");
        assert_eq!(y.len(), self.nrows, "y has the wrong length");
        for_blocks(&self.product_blocks(), y, |start, ys| {
            for (li, yr) in ys.iter_mut().enumerate() {
                let r = start + li;
                let mut s = 0.0;
                for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                    s += self.values[k] * x[self.col_idx[k] as usize];
                }
                *yr = s;
            }
        });
    }

    /// `r = b - A x` with every row summed in compensated arithmetic (the products split exactly
    /// by a fused multiply-add, the sums by Knuth's two-sum, the error terms accumulated apart:
    /// Ogita, Rump and Oishi's `Dot2`), so each entry is as accurate as if computed in twice the
    /// working precision and then rounded. This is the residual solves are judged by: the
    /// plain f64 product would add rounding of about `eps sum_j |a_ij x_j|` per row, as large
    /// as the true residual of an accurate solution of these ill-conditioned systems.
    pub fn residual_into(&self, x: &[f64], b: &[f64], r: &mut [f64]) {
        assert_eq!(x.len(), self.ncols, "x has the wrong length");
        assert_eq!(b.len(), self.nrows, "b has the wrong length");
        assert_eq!(r.len(), self.nrows, "r has the wrong length");
        for_blocks(&self.product_blocks(), r, |start, rs| {
            for (li, ri) in rs.iter_mut().enumerate() {
                let row = start + li;
                let range = self.row_ptr[row]..self.row_ptr[row + 1];
                let (mut s, mut err) = (b[row], 0.0);
                for (&c, &v) in self.col_idx[range.clone()].iter().zip(&self.values[range]) {
                    let c = c as usize;
                    // -v x_c = p + e exactly.
                    let p = -v * x[c];
                    let e = (-v).mul_add(x[c], -p);
                    // s + p = t + d exactly.
                    let t = s + p;
                    let z = t - s;
                    let d = (s - (t - z)) + (p - z);
                    s = t;
                    err += d + e;
                }
                *ri = s + err;
            }
        });
    }

    /// `A^T x` without forming `A^T`: one pass over the rows in order, scattering `a_rk x_r`
    /// into entry `k`. Each entry sums its terms in ascending `r`, the order of row `k` of
    /// [`CsrMatrix::transpose`], so the result equals `A^T x` by [`CsrMatrix::mul_vec`] bit for
    /// bit (the restrictions `P^T r` of a multigrid hierarchy that keeps `P` only). Serial.
    /// Panics only on a length mismatch, which is a programming error.
    pub fn mul_transpose_vec(&self, x: &[f64]) -> Vec<f64> {
        assert_eq!(x.len(), self.nrows, "x has the wrong length");
        let mut y = vec![0.0; self.ncols];
        for (r, &xr) in x.iter().enumerate() {
            for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                y[self.col_idx[k] as usize] += self.values[k] * xr;
            }
        }
        y
    }

    /// The row blocks of the products ([`crate::par`]): several for large matrices (each row's
    /// sum is computed the same way whatever the blocks), one otherwise.
    fn product_blocks(&self) -> Vec<usize> {
        if self.nnz() >= MIN_PARALLEL_NNZ {
            row_blocks(&self.row_ptr, PRODUCT_BLOCKS)
        } else {
            vec![0, self.nrows]
        }
    }

    /// Returns `A x`.
    pub fn mul_vec(&self, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; self.nrows];
        self.mul_vec_into(x, &mut y);
        y
    }

    /// `A^T`.
    pub fn transpose(&self) -> Self {
        let mut counts = vec![0usize; self.ncols + 1];
        for &c in &self.col_idx {
            counts[c as usize + 1] += 1;
        }
        for i in 0..self.ncols {
            counts[i + 1] += counts[i];
        }
        let mut next = counts.clone();
        let mut col_idx = vec![0u32; self.nnz()];
        let mut values = vec![0.0; self.nnz()];
        for r in 0..self.nrows {
            for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                let c = self.col_idx[k] as usize;
                let dst = next[c];
                // r < nrows <= MAX_DIMENSION.
                col_idx[dst] = r as u32;
                values[dst] = self.values[k];
                next[c] += 1;
            }
        }
        Self {
            nrows: self.ncols,
            ncols: self.nrows,
            row_ptr: counts,
            col_idx,
            values,
        }
    }

    /// The product `A B` (Gustavson's algorithm, O(flops)). Errors on a shape mismatch.
    pub fn matmul(&self, other: &Self) -> Result<Self> {
        Ok(self.matmul_sets(&[], other, &[])?.0)
    }

    /// The `S` products `A_s B` or `A B_s` on the patterns of `A` and `B` in one pass (Gustavson's
    /// algorithm, the pattern found once; the Galerkin products of a system and its components):
    /// `left` holds `S` value arrays on `A`'s pattern, or `right` `S` on `B`'s, and the other
    /// list is empty (that factor's own values) or holds one array; both empty is the one
    /// product `A B`. Every product has the pattern of `A B` (explicit zeros kept), so the
    /// result is the first product and the values of the others on its pattern, each equal bit
    /// for bit to [`CsrMatrix::matmul`] of that set. Errors on a shape mismatch, sets on both
    /// factors, or value arrays of the wrong lengths.
    pub fn matmul_sets(&self, left: &[&[f64]], other: &Self, right: &[&[f64]]) -> Result<(Self, Vec<Vec<f64>>)> {
        if self.ncols != other.nrows {
            return Err(GlattError::LengthMismatch {
                what: "inner dimension of a matrix product".into(),
                expected: self.ncols,
                got: other.nrows,
            });
        }
        if left.len() > 1 && right.len() > 1 {
            return Err(GlattError::InvalidInput(
                "matrix product: several value sets on both factors".into(),
            ));
        }
        let sets = left.len().max(right.len()).max(1);
        for (list, nnz, what) in [(left, self.nnz(), "left"), (right, other.nnz(), "right")] {
            if !list.is_empty() && list.len() != sets {
                return Err(GlattError::LengthMismatch {
                    what: format!("value sets of the {what} factor of a matrix product"),
                    expected: sets,
                    got: list.len(),
                });
            }
            if let Some(v) = list.iter().find(|v| v.len() != nnz) {
                return Err(GlattError::LengthMismatch {
                    what: format!("values of the {what} factor of a matrix product"),
                    expected: nnz,
                    got: v.len(),
                });
            }
        }
        let self_values = [self.values.as_slice()];
        let other_values = [other.values.as_slice()];
        let a_sets: &[&[f64]] = if left.is_empty() { &self_values } else { left };
        let b_sets: &[&[f64]] = if right.is_empty() { &other_values } else { right };
        let n = other.ncols;
        // Per row block (on the machine's cores), the blocks' rows joined in order.
        let blocks = map_blocks(&row_blocks(&self.row_ptr, PRODUCT_BLOCKS), |rows| {
            let mut marker = vec![usize::MAX; n];
            let mut acc = vec![0.0f64; n * sets];
            let mut lens = Vec::with_capacity(rows.len());
            let mut col_idx = Vec::new();
            let mut values: Vec<Vec<f64>> = vec![Vec::new(); sets];
            let mut cols: Vec<u32> = Vec::new();
            // The values of the current entry of A per set (when A has several).
            let mut av = vec![0.0; sets];
            let (a0, b0) = (a_sets[0], b_sets[0]);
            for r in rows {
                cols.clear();
                for ka in self.row_ptr[r]..self.row_ptr[r + 1] {
                    let k = self.col_idx[ka] as usize;
                    let (lo, hi) = (other.row_ptr[k], other.row_ptr[k + 1]);
                    if sets == 1 {
                        let a = a0[ka];
                        for (&cu, &b) in other.col_idx[lo..hi].iter().zip(&b0[lo..hi]) {
                            let c = cu as usize;
                            if marker[c] != r {
                                marker[c] = r;
                                acc[c] = 0.0;
                                cols.push(cu);
                            }
                            acc[c] += a * b;
                        }
                        continue;
                    }
                    // Several sets on one side: the other side's value serves every set.
                    let left_sets = a_sets.len() > 1;
                    if left_sets {
                        av.iter_mut().zip(a_sets).for_each(|(v, set)| *v = set[ka]);
                    }
                    let a = a0[ka];
                    for kb in lo..hi {
                        let cu = other.col_idx[kb];
                        let c = cu as usize;
                        let slot = &mut acc[c * sets..(c + 1) * sets];
                        if marker[c] != r {
                            marker[c] = r;
                            slot.iter_mut().for_each(|v| *v = 0.0);
                            cols.push(cu);
                        }
                        if left_sets {
                            let b = b0[kb];
                            slot.iter_mut().zip(&av).for_each(|(v, a)| *v += a * b);
                        } else {
                            slot.iter_mut().zip(b_sets).for_each(|(v, set)| *v += a * set[kb]);
                        }
                    }
                }
                cols.sort_unstable();
                col_idx.extend_from_slice(&cols);
                for (s, vals) in values.iter_mut().enumerate() {
                    vals.extend(cols.iter().map(|&c| acc[c as usize * sets + s]));
                }
                lens.push(cols.len());
            }
            (lens, col_idx, values)
        });
        let nnz = blocks.iter().map(|b| b.1.len()).sum();
        let mut row_ptr = Vec::with_capacity(self.nrows + 1);
        row_ptr.push(0);
        let mut col_idx = Vec::with_capacity(nnz);
        let mut values: Vec<Vec<f64>> = (0..sets).map(|_| Vec::with_capacity(nnz)).collect();
        for (lens, c, v) in blocks {
            for len in lens {
                row_ptr.push(row_ptr[row_ptr.len() - 1] + len);
            }
            col_idx.extend(c);
            values.iter_mut().zip(v).for_each(|(all, block)| all.extend(block));
        }
        let rest = values.split_off(1);
        let first = Self {
            nrows: self.nrows,
            ncols: n,
            row_ptr,
            col_idx,
            values: values.swap_remove(0),
        };
        Ok((first, rest))
    }

    /// The Galerkin products `P^T A_s P` (`A` this square matrix, `P` = `p`) of the value sets
    /// `sets` on `A`'s pattern (empty: `A`'s own values; the coarse operator and its components
    /// of a multigrid level), in one pass: the first product and the values of the others on
    /// its pattern, as [`CsrMatrix::matmul_sets`] returns them.
    ///
    /// Equal bit for bit to `P^T (A P)` by two [`CsrMatrix::matmul_sets`] calls, but `A P` is
    /// never held whole: the coarse rows are taken in chunks of at most
    /// [`GALERKIN_CHUNK_ENTRIES`] entries of `P`'s columns, each from the rows of `A P` its rows
    /// of `P^T` reach (every such row of `A P` is computed as the whole product computes it, and
    /// each chunk's rows of `P^T` list those rows in ascending order, as `P^T` does), and
    /// neither is `P^T`. Where a grid hierarchy's first product held `A P` (1.24x the coarse
    /// operator's entries for the 13-point `hessian` stencil and cubic prolongation: 196 MB at
    /// 1024^2) and `P^T` (52 MB) at once, the chunks hold a fraction of each. Each chunk scans
    /// the fine rows for those it needs (O(n) per chunk) and gathers their rows serially; the
    /// products run on the machine's cores. Errors on shape mismatches or value arrays of the
    /// wrong length.
    pub fn galerkin_sets(&self, p: &Self, sets: &[&[f64]]) -> Result<(Self, Vec<Vec<f64>>)> {
        self.galerkin_chunked(p, sets, None, GALERKIN_CHUNK_ENTRIES)
    }

    /// The coarse rows `rows` (ascending, distinct, each below `P`'s number of columns) of the
    /// Galerkin products of [`CsrMatrix::galerkin_sets`], as a `rows.len() x n_coarse` matrix
    /// (its row `i` is coarse row `rows[i]`) and the other sets' values on its pattern: each row
    /// equal bit for bit to that row of the whole product (a row is computed alone, from the
    /// same terms in the same order). The fine rows of `A P` computed are only those the chosen
    /// rows reach. Errors as [`CsrMatrix::galerkin_sets`] does, and on rows out of order or
    /// range.
    pub fn galerkin_rows(&self, p: &Self, sets: &[&[f64]], rows: &[u32]) -> Result<(Self, Vec<Vec<f64>>)> {
        self.galerkin_chunked(p, sets, Some(rows), GALERKIN_CHUNK_ENTRIES)
    }

    /// [`CsrMatrix::galerkin_rows`] of `rows` (all coarse rows: `None`) with chunks of at most
    /// `chunk_entries` entries of `P`.
    fn galerkin_chunked(
        &self,
        p: &Self,
        sets: &[&[f64]],
        coarse_rows: Option<&[u32]>,
        chunk_entries: usize,
    ) -> Result<(Self, Vec<Vec<f64>>)> {
        let n = self.square_dim("Galerkin product")?;
        if p.nrows != n {
            return Err(GlattError::LengthMismatch {
                what: "rows of the prolongation of a Galerkin product".into(),
                expected: n,
                got: p.nrows,
            });
        }
        if let Some(v) = sets.iter().find(|v| v.len() != self.nnz()) {
            return Err(GlattError::LengthMismatch {
                what: "values of a Galerkin product's operator".into(),
                expected: self.nnz(),
                got: v.len(),
            });
        }
        let own = [self.values.as_slice()];
        let sets: &[&[f64]] = if sets.is_empty() { &own } else { sets };
        let nc = p.ncols;
        if let Some(rows) = coarse_rows {
            if rows.windows(2).any(|w| w[0] >= w[1]) || rows.last().is_some_and(|&r| r as usize >= nc) {
                return Err(GlattError::InvalidInput(format!(
                    "Galerkin rows must ascend, distinct, below the {nc} coarse rows"
                )));
            }
        }
        // Each coarse column's position among the rows computed (u32::MAX: not computed); with
        // all rows the position is the column.
        let position: Vec<u32> = match coarse_rows {
            None => (0..nc as u32).collect(),
            Some(rows) => {
                let mut position = vec![u32::MAX; nc];
                rows.iter()
                    .enumerate()
                    .for_each(|(i, &r)| position[r as usize] = i as u32);
                position
            }
        };
        let m = coarse_rows.map_or(nc, <[u32]>::len);
        // Each fine row's range of positions in P (which chunks it reaches; (MAX, 0): none).
        let span: Vec<(u32, u32)> = (0..n)
            .map(|k| {
                let cols = &p.col_idx[p.row_ptr[k]..p.row_ptr[k + 1]];
                cols.iter()
                    .map(|&c| position[c as usize])
                    .filter(|&q| q != u32::MAX)
                    .fold((u32::MAX, 0), |(lo, hi), q| (lo.min(q), hi.max(q)))
            })
            .collect();
        // Chunk bounds (in positions): at most `chunk_entries` entries of P per chunk.
        let mut per_row = vec![0usize; m];
        p.col_idx
            .iter()
            .map(|&c| position[c as usize])
            .filter(|&q| q != u32::MAX)
            .for_each(|q| per_row[q as usize] += 1);
        let mut bounds = vec![0];
        let mut acc = 0;
        for (j, &count) in per_row.iter().enumerate() {
            if acc > 0 && acc + count > chunk_entries {
                bounds.push(j);
                acc = 0;
            }
            acc += count;
        }
        bounds.push(m);
        drop(per_row);
        let mut row_ptr = Vec::with_capacity(m + 1);
        row_ptr.push(0);
        let mut col_idx: Vec<u32> = Vec::new();
        let mut values: Vec<Vec<f64>> = vec![Vec::new(); sets.len()];
        for w in bounds.windows(2) {
            let (c0, c1) = (w[0] as u32, w[1] as u32);
            // The fine rows whose P row reaches a column of the chunk, ascending.
            let rows: Vec<usize> = (0..n).filter(|&k| span[k].0 < c1 && span[k].1 >= c0).collect();
            // Those rows of A (with every value set) and of P^T (columns: positions in `rows`).
            let mut a_ptr = Vec::with_capacity(rows.len() + 1);
            a_ptr.push(0);
            let mut a_col = Vec::new();
            let mut a_sets: Vec<Vec<f64>> = vec![Vec::new(); sets.len()];
            let mut t_count = vec![0usize; (c1 - c0) as usize + 1];
            for &k in &rows {
                let range = self.row_ptr[k]..self.row_ptr[k + 1];
                a_col.extend_from_slice(&self.col_idx[range.clone()]);
                a_sets
                    .iter_mut()
                    .zip(sets)
                    .for_each(|(v, s)| v.extend_from_slice(&s[range.clone()]));
                a_ptr.push(a_col.len());
                for q in p.col_idx[p.row_ptr[k]..p.row_ptr[k + 1]]
                    .iter()
                    .map(|&c| position[c as usize])
                    .filter(|&q| q >= c0 && q < c1)
                {
                    t_count[(q - c0) as usize + 1] += 1;
                }
            }
            for i in 0..(c1 - c0) as usize {
                t_count[i + 1] += t_count[i];
            }
            let t_nnz = t_count[(c1 - c0) as usize];
            let mut next = t_count.clone();
            let mut t_col = vec![0u32; t_nnz];
            let mut t_val = vec![0.0; t_nnz];
            for (local, &k) in rows.iter().enumerate() {
                for e in p.row_ptr[k]..p.row_ptr[k + 1] {
                    let q = position[p.col_idx[e] as usize];
                    if q >= c0 && q < c1 {
                        let dst = &mut next[(q - c0) as usize];
                        // local < rows.len() <= n <= MAX_DIMENSION.
                        t_col[*dst] = local as u32;
                        t_val[*dst] = p.values[e];
                        *dst += 1;
                    }
                }
            }
            let a_rest = a_sets.split_off(1);
            let a_rows = Self {
                nrows: rows.len(),
                ncols: n,
                row_ptr: a_ptr,
                col_idx: a_col,
                values: a_sets.swap_remove(0),
            };
            let a_views: Vec<&[f64]> = std::iter::once(a_rows.values.as_slice())
                .chain(a_rest.iter().map(Vec::as_slice))
                .collect();
            let left: &[&[f64]] = if a_views.len() > 1 { &a_views } else { &[] };
            let (ap, ap_rest) = a_rows.matmul_sets(left, p, &[])?;
            drop(a_views);
            drop(a_rows);
            drop(a_rest);
            let pt_rows = Self {
                nrows: (c1 - c0) as usize,
                ncols: rows.len(),
                row_ptr: t_count,
                col_idx: t_col,
                values: t_val,
            };
            let ap_views: Vec<&[f64]> = std::iter::once(ap.values.as_slice())
                .chain(ap_rest.iter().map(Vec::as_slice))
                .collect();
            let right: &[&[f64]] = if ap_views.len() > 1 { &ap_views } else { &[] };
            let (chunk, chunk_rest) = pt_rows.matmul_sets(&[], &ap, right)?;
            let base = col_idx.len();
            row_ptr.extend(chunk.row_ptr[1..].iter().map(|&r| base + r));
            col_idx.extend_from_slice(&chunk.col_idx);
            values[0].extend_from_slice(&chunk.values);
            for (all, v) in values[1..].iter_mut().zip(&chunk_rest) {
                all.extend_from_slice(v);
            }
        }
        let rest = values.split_off(1);
        Ok((
            Self {
                nrows: m,
                ncols: nc,
                row_ptr,
                col_idx,
                values: values.swap_remove(0),
            },
            rest,
        ))
    }

    /// Rows from two sources (square, `n x n` with `n = translated.len()`, or `ncols` columns):
    /// each row `i` with `translated[i]` takes the columns `column(i, j)` for the `j`-th entry
    /// of a reference row and that row's values (`reference`: one slice per value set, all of
    /// one length, the row's width), each other row, in order, the next row of `computed`
    /// (with its value sets `computed_sets`, the first its own values). Returns the matrix
    /// (the first set's values) and the other sets' values on its pattern. The rows are written
    /// in blocks on the machine's cores. Errors where the columns are not ascending and in range
    /// ([`CsrMatrix::from_csr`]), where `computed` has too few rows, or on sets of unequal
    /// number or length.
    pub(crate) fn from_translates(
        ncols: usize,
        translated: &[bool],
        (column, reference): (impl Fn(usize, usize) -> u32 + Sync, &[&[f64]]),
        (computed, computed_sets): (&Self, &[&[f64]]),
    ) -> Result<(Self, Vec<Vec<f64>>)> {
        let n = translated.len();
        let width = reference.first().map_or(0, |r| r.len());
        let sets = reference.len().max(1);
        let fits = computed_sets.len() == sets
            && reference.iter().all(|r| r.len() == width)
            && computed_sets.iter().all(|v| v.len() == computed.nnz())
            && computed.nrows() >= translated.iter().filter(|&&t| !t).count();
        if !fits {
            return Err(GlattError::InvalidInput(
                "translated rows: sources that do not fit".into(),
            ));
        }
        // Each row's source: a computed row (its position among them) or the translate (MAX).
        let mut source = vec![u32::MAX; n];
        let mut row_ptr = Vec::with_capacity(n + 1);
        row_ptr.push(0);
        let mut next = 0;
        for (i, &t) in translated.iter().enumerate() {
            let len = if t {
                width
            } else {
                // next < computed.nrows() <= MAX_DIMENSION.
                source[i] = next as u32;
                next += 1;
                computed.row_ptr[next] - computed.row_ptr[next - 1]
            };
            row_ptr.push(row_ptr[i] + len);
        }
        let nnz = row_ptr[n];
        let mut col_idx = vec![0u32; nnz];
        let mut values: Vec<Vec<f64>> = vec![vec![0.0; nnz]; sets];
        // Each block writes its own part of every array.
        let bounds = row_blocks(&row_ptr, PRODUCT_BLOCKS);
        let mut parts = Vec::with_capacity(bounds.len());
        let mut cols_left = col_idx.as_mut_slice();
        let mut vals_left: Vec<&mut [f64]> = values.iter_mut().map(Vec::as_mut_slice).collect();
        for w in bounds.windows(2) {
            let len = row_ptr[w[1]] - row_ptr[w[0]];
            let (cols, tail) = std::mem::take(&mut cols_left).split_at_mut(len);
            cols_left = tail;
            let mut block_vals = Vec::with_capacity(vals_left.len());
            for v in &mut vals_left {
                let (head, tail) = std::mem::take(v).split_at_mut(len);
                block_vals.push(head);
                *v = tail;
            }
            parts.push((w[0]..w[1], cols, block_vals));
        }
        run_queue(parts, |(rows, cols, mut block_vals)| {
            let base = row_ptr[rows.start];
            for i in rows {
                let dst = row_ptr[i] - base..row_ptr[i + 1] - base;
                if source[i] == u32::MAX {
                    cols[dst.clone()]
                        .iter_mut()
                        .enumerate()
                        .for_each(|(j, c)| *c = column(i, j));
                    for (out, v) in block_vals.iter_mut().zip(reference) {
                        out[dst.clone()].copy_from_slice(v);
                    }
                } else {
                    let s = source[i] as usize;
                    let src = computed.row_ptr[s]..computed.row_ptr[s + 1];
                    cols[dst.clone()].copy_from_slice(&computed.col_idx[src.clone()]);
                    for (out, v) in block_vals.iter_mut().zip(computed_sets) {
                        out[dst.clone()].copy_from_slice(&v[src.clone()]);
                    }
                }
            }
        });
        let mut values = values.into_iter();
        let first = values.next().unwrap_or_default();
        let matrix = Self::from_csr(n, ncols, row_ptr, col_idx, first)?;
        Ok((matrix, values.collect()))
    }

    /// `A diag(w) A^T` (one weight per column of `A`; `L_i M^-1 L_i^T`), equal bit for bit to
    /// `A^T`'s [`CsrMatrix::transpose_weighted_product`], with one transpose instead of two.
    pub fn weighted_gram(&self, weights: &[f64]) -> Result<Self> {
        let mut scaled = self.transpose();
        scaled.scale_rows(weights, "column weights")?;
        self.matmul(&scaled)
    }

    /// An error (naming `what`) unless there is one weight per row.
    fn check_row_weights(&self, weights: &[f64], what: &str) -> Result<()> {
        if weights.len() != self.nrows {
            return Err(GlattError::LengthMismatch {
                what: what.into(),
                expected: self.nrows,
                got: weights.len(),
            });
        }
        Ok(())
    }

    /// Row `r` times `weights[r]`; errors (naming `what`) unless there is one weight per row.
    fn scale_rows(&mut self, weights: &[f64], what: &str) -> Result<()> {
        self.check_row_weights(weights, what)?;
        for (r, w) in weights.iter().enumerate() {
            for v in &mut self.values[self.row_ptr[r]..self.row_ptr[r + 1]] {
                *v *= w;
            }
        }
        Ok(())
    }

    /// The rows `rows` (distinct columns of `A`, in the order given) of
    /// [`CsrMatrix::transpose_weighted_product`], equal to them bit for bit (each row sums the
    /// same terms in the same order: the rows of `A` that touch it, ascending), without `A^T`
    /// or a scaled copy of `A`: two passes over `A` pick the columns' entries, and only the rows
    /// of `A` they touch are scaled. Errors on a weight count other than `A`'s rows, or rows
    /// out of range or repeated.
    pub fn transpose_weighted_rows(&self, weights: &[f64], rows: &[usize]) -> Result<Self> {
        self.check_row_weights(weights, "row weights")?;
        // Each column's place among `rows` (MAX: not wanted).
        let mut place = vec![u32::MAX; self.ncols];
        for (i, &c) in rows.iter().enumerate() {
            if c >= self.ncols || place[c] != u32::MAX {
                return Err(GlattError::InvalidInput(format!(
                    "weighted product rows: column {c} out of range or repeated"
                )));
            }
            // i < rows.len() <= ncols <= MAX_DIMENSION.
            place[c] = i as u32;
        }
        // Rows of A^T for the wanted columns (entries in ascending rows of A, as the transpose
        // has them), and which rows of A they touch.
        let mut t_ptr = vec![0usize; rows.len() + 1];
        self.col_idx
            .iter()
            .filter(|&&c| place[c as usize] != u32::MAX)
            .for_each(|&c| t_ptr[place[c as usize] as usize + 1] += 1);
        for i in 0..rows.len() {
            t_ptr[i + 1] += t_ptr[i];
        }
        let mut next = t_ptr.clone();
        let mut t_col = vec![0u32; t_ptr[rows.len()]];
        let mut t_val = vec![0.0; t_ptr[rows.len()]];
        let mut touched = vec![false; self.nrows];
        for (r, touches) in touched.iter_mut().enumerate() {
            for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                let q = place[self.col_idx[k] as usize];
                if q != u32::MAX {
                    let dst = &mut next[q as usize];
                    // r < nrows <= MAX_DIMENSION (renumbered below).
                    t_col[*dst] = r as u32;
                    t_val[*dst] = self.values[k];
                    *dst += 1;
                    *touches = true;
                }
            }
        }
        drop((place, next));
        // The touched rows of A, scaled, numbered in ascending order (which keeps every sum's
        // order); A^T's columns renumbered to them.
        let mut number = vec![u32::MAX; self.nrows];
        let (mut s_ptr, mut s_col, mut s_val) = (vec![0], Vec::new(), Vec::new());
        for r in (0..self.nrows).filter(|&r| touched[r]) {
            number[r] = (s_ptr.len() - 1) as u32;
            let range = self.row_ptr[r]..self.row_ptr[r + 1];
            s_col.extend_from_slice(&self.col_idx[range.clone()]);
            s_val.extend(self.values[range].iter().map(|v| v * weights[r]));
            s_ptr.push(s_col.len());
        }
        t_col.iter_mut().for_each(|c| *c = number[*c as usize]);
        let scaled = Self {
            nrows: s_ptr.len() - 1,
            ncols: self.ncols,
            row_ptr: s_ptr,
            col_idx: s_col,
            values: s_val,
        };
        let picked = Self {
            nrows: rows.len(),
            ncols: scaled.nrows,
            row_ptr: t_ptr,
            col_idx: t_col,
            values: t_val,
        };
        picked.matmul(&scaled)
    }

    /// `A^T diag(w) A`, the form of every energy here (`H^T M^-1 H`, `L^T M^-1 L`).
    pub fn transpose_weighted_product(&self, weights: &[f64]) -> Result<Self> {
        let mut scaled = self.clone();
        scaled.scale_rows(weights, "row weights")?;
        self.transpose().matmul(&scaled)
    }

    /// The union pattern of this square matrix `A` and a diagonal `D = diag(d)`, with the values
    /// of `A` and of `D` on it (zero where a matrix has no entry), in pattern order: the
    /// components of `w_A A + w_D D` for numeric refills at new weights in O(nnz). The returned
    /// matrix holds `A`'s values. Errors when `d` does not have one entry per row.
    pub fn with_diagonal_component(&self, d: &[f64]) -> Result<(Self, Vec<f64>, Vec<f64>)> {
        if d.len() != self.nrows || self.nrows != self.ncols {
            return Err(GlattError::InvalidInput(format!(
                "a diagonal of {} entries for a {}x{} matrix",
                d.len(),
                self.nrows,
                self.ncols
            )));
        }
        let pattern = self.add_scaled(1.0, &Self::from_diagonal(d), 0.0)?;
        let a_values = pattern.values().to_vec();
        let mut d_values = vec![0.0; pattern.nnz()];
        for (i, &di) in d.iter().enumerate() {
            let p = pattern
                .position(i, i)
                .ok_or_else(|| GlattError::InvalidInput("union pattern lacks a diagonal".into()))?;
            d_values[p] = di;
        }
        Ok((pattern, a_values, d_values))
    }

    /// [`CsrMatrix::with_diagonal_component`] taking `A`: where every row holds its diagonal
    /// (the energies' matrices), the union is `A`'s own pattern and `A`'s arrays are kept rather
    /// than copied; the values are those the union's sum gives, bit for bit.
    pub fn into_with_diagonal_component(mut self, d: &[f64]) -> Result<(Self, Vec<f64>, Vec<f64>)> {
        let diagonal: Option<Vec<usize>> = (0..self.nrows.min(d.len())).map(|i| self.position(i, i)).collect();
        match diagonal {
            Some(at) if d.len() == self.nrows && self.nrows == self.ncols => {
                let mut d_values = vec![0.0; self.nnz()];
                for (&p, &di) in at.iter().zip(d) {
                    // As `add_scaled(1.0, D, 0.0)` sums a shared entry (other entries: `1.0 a`, `a`).
                    self.values[p] = 1.0 * self.values[p] + 0.0 * di;
                    d_values[p] = di;
                }
                let a_values = self.values.clone();
                Ok((self, a_values, d_values))
            }
            _ => self.with_diagonal_component(d),
        }
    }

    /// `a A + b B` over the union of both patterns. Errors on a shape mismatch.
    pub fn add_scaled(&self, a: f64, other: &Self, b: f64) -> Result<Self> {
        if self.nrows != other.nrows || self.ncols != other.ncols {
            return Err(GlattError::InvalidInput(format!(
                "cannot add a {}x{} and a {}x{} matrix",
                self.nrows, self.ncols, other.nrows, other.ncols
            )));
        }
        let mut row_ptr = Vec::with_capacity(self.nrows + 1);
        row_ptr.push(0);
        let mut col_idx = Vec::with_capacity(self.nnz() + other.nnz());
        let mut values = Vec::with_capacity(self.nnz() + other.nnz());
        for r in 0..self.nrows {
            let (mut i, ie) = (self.row_ptr[r], self.row_ptr[r + 1]);
            let (mut j, je) = (other.row_ptr[r], other.row_ptr[r + 1]);
            while i < ie || j < je {
                // u32::MAX is no column (at most MAX_DIMENSION columns, so indices < u32::MAX).
                let ci = if i < ie { self.col_idx[i] } else { u32::MAX };
                let cj = if j < je { other.col_idx[j] } else { u32::MAX };
                if ci == cj {
                    col_idx.push(ci);
                    values.push(a * self.values[i] + b * other.values[j]);
                    i += 1;
                    j += 1;
                } else if ci < cj {
                    col_idx.push(ci);
                    values.push(a * self.values[i]);
                    i += 1;
                } else {
                    col_idx.push(cj);
                    values.push(b * other.values[j]);
                    j += 1;
                }
            }
            row_ptr.push(col_idx.len());
        }
        Ok(Self {
            nrows: self.nrows,
            ncols: self.ncols,
            row_ptr,
            col_idx,
            values,
        })
    }

    /// Returns `s A`.
    pub fn scaled(&self, s: f64) -> Self {
        let mut m = self.clone();
        m.values.iter_mut().for_each(|v| *v *= s);
        m
    }

    /// The submatrix `A(rows, cols)`, for index lists given in increasing or any order.
    pub fn select(&self, rows: &[usize], cols: &[usize]) -> Result<Self> {
        let mut col_map = vec![usize::MAX; self.ncols];
        for (j, &c) in cols.iter().enumerate() {
            if c >= self.ncols {
                return Err(GlattError::IndexOutOfRange {
                    what: "column".into(),
                    index: c,
                    len: self.ncols,
                });
            }
            col_map[c] = j;
        }
        if let Some(&r) = rows.iter().find(|&&r| r >= self.nrows) {
            return Err(GlattError::IndexOutOfRange {
                what: "row".into(),
                index: r,
                len: self.nrows,
            });
        }
        check_dimensions(rows.len(), cols.len())?;
        // Row by row; the kept columns keep their order where `cols` ascends, and are sorted
        // per row otherwise (a column listed twice maps to its last place, as before).
        let ascending = cols.windows(2).all(|w| w[0] < w[1]);
        let mut row_ptr = Vec::with_capacity(rows.len() + 1);
        row_ptr.push(0);
        let mut col_idx = Vec::new();
        let mut values = Vec::new();
        let mut entries: Vec<(u32, f64)> = Vec::new();
        for &r in rows {
            entries.clear();
            // col_map's values are below cols.len() <= MAX_DIMENSION.
            entries.extend(
                self.row(r)
                    .filter(|&(c, _)| col_map[c] != usize::MAX)
                    .map(|(c, v)| (col_map[c] as u32, v)),
            );
            if !ascending {
                entries.sort_unstable_by_key(|e| e.0);
            }
            col_idx.extend(entries.iter().map(|e| e.0));
            values.extend(entries.iter().map(|e| e.1));
            row_ptr.push(col_idx.len());
        }
        Ok(Self {
            nrows: rows.len(),
            ncols: cols.len(),
            row_ptr,
            col_idx,
            values,
        })
    }

    /// Drops stored entries with `|a_ij| <= threshold`.
    pub fn pruned(&self, threshold: f64) -> Self {
        let mut row_ptr = Vec::with_capacity(self.nrows + 1);
        row_ptr.push(0);
        let mut col_idx = Vec::new();
        let mut values = Vec::new();
        for r in 0..self.nrows {
            for (&c, &v) in self.col_idx[self.row_ptr[r]..self.row_ptr[r + 1]]
                .iter()
                .zip(&self.values[self.row_ptr[r]..self.row_ptr[r + 1]])
            {
                if v.abs() > threshold {
                    col_idx.push(c);
                    values.push(v);
                }
            }
            row_ptr.push(col_idx.len());
        }
        Self {
            nrows: self.nrows,
            ncols: self.ncols,
            row_ptr,
            col_idx,
            values,
        }
    }

    /// Frobenius norm `sqrt(sum a_ij^2)`.
    pub fn frobenius_norm(&self) -> f64 {
        self.values.iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// `||A - B||_F`, over the union of patterns. Errors on a shape mismatch.
    pub fn frobenius_distance(&self, other: &Self) -> Result<f64> {
        Ok(self.add_scaled(1.0, other, -1.0)?.frobenius_norm())
    }

    /// Largest `|a_ij - a_ji|`; zero for a symmetric matrix.
    pub fn asymmetry(&self) -> f64 {
        let t = self.transpose();
        self.add_scaled(1.0, &t, -1.0)
            .map_or(f64::INFINITY, |d| d.values.iter().fold(0.0, |m, v| m.max(v.abs())))
    }

    /// Dense row-major copy (for tests and small problems).
    pub fn to_dense(&self) -> Vec<Vec<f64>> {
        let mut d = vec![vec![0.0; self.ncols]; self.nrows];
        for (r, row) in d.iter_mut().enumerate() {
            for (c, v) in self.row(r) {
                row[c] = v;
            }
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A banded `n x m` matrix with hashed values (some explicit zeros), large enough for several
    /// row blocks.
    fn banded(n: usize, m: usize, seed: usize) -> CsrMatrix {
        let mut t = Vec::new();
        for i in 0..n {
            for d in 0..7 {
                let j = (i * m / n + d * 3 + seed) % m;
                let h = (i * 2_654_435_761 + d * 40_503 + seed * 97) % 1000;
                t.push((i, j, if h % 11 == 0 { 0.0 } else { h as f64 / 500.0 - 1.0 }));
            }
        }
        CsrMatrix::from_triplets(n, m, &t).expect("valid")
    }

    #[test]
    fn products_of_several_value_sets_equal_separate_products_bit_for_bit() {
        let a = banded(9000, 7000, 1);
        let b = banded(7000, 3000, 2);
        assert!(row_blocks(a.row_ptr(), PRODUCT_BLOCKS).len() > 2, "one block only");
        let a2: Vec<f64> = a.values().iter().map(|v| v * 3.0 - 0.25).collect();
        let b2: Vec<f64> = b.values().iter().map(|v| v * v).collect();
        let with = |m: &CsrMatrix, v: &[f64]| {
            CsrMatrix::from_csr(
                m.nrows(),
                m.ncols(),
                m.row_ptr().to_vec(),
                m.col_idx().to_vec(),
                v.to_vec(),
            )
            .expect("same pattern")
        };
        let (first, rest) = a.matmul_sets(&[a.values(), &a2], &b, &[]).expect("product");
        let one = a.matmul(&b).expect("product");
        assert_eq!(first, one);
        // An independent reference: per row, an ordered map summed in the same order.
        for i in 0..a.nrows() {
            let mut row = std::collections::BTreeMap::new();
            for (k, x) in a.row(i) {
                for (j, y) in b.row(k) {
                    *row.entry(j).or_insert(0.0) += x * y;
                }
            }
            let got: Vec<(usize, f64)> = one.row(i).collect();
            assert_eq!(got, row.into_iter().collect::<Vec<_>>(), "row {i}");
        }
        let two = with(&a, &a2).matmul(&b).expect("product");
        assert_eq!((two.row_ptr(), two.col_idx()), (one.row_ptr(), one.col_idx()));
        assert_eq!(rest, vec![two.values().to_vec()]);
        let (_, rest) = a.matmul_sets(&[], &b, &[b.values(), &b2]).expect("product");
        assert_eq!(rest[0], a.matmul(&with(&b, &b2)).expect("product").values());
        assert!(
            a.matmul_sets(&[&a2], &b, &[&b2, &b2]).is_err(),
            "two lists of different lengths"
        );
        assert!(a.matmul_sets(&[&b2], &b, &[]).is_err(), "values of the wrong length");
        assert!(
            a.matmul_sets(&[a.values(), &a2], &b, &[b.values(), &b2]).is_err(),
            "several sets on both factors"
        );
        // The blocked products equal one sequential pass.
        let x: Vec<f64> = (0..7000).map(|i| ((i * 7919) % 1000) as f64 / 1000.0 - 0.5).collect();
        let big = banded(60_000, 7000, 3);
        assert!(big.nnz() >= MIN_PARALLEL_NNZ);
        let mut y = vec![0.0; big.nrows()];
        big.mul_vec_into(&x, &mut y);
        let seq: Vec<f64> = (0..big.nrows())
            .map(|i| big.row(i).map(|(j, v)| v * x[j]).sum())
            .collect();
        assert_eq!(y, seq);
    }

    #[test]
    fn transposed_products_equal_products_with_the_transpose_bit_for_bit() {
        let a = banded(500, 120, 5);
        let x: Vec<f64> = (0..500).map(|i| ((i * 7919) % 1013) as f64 / 97.0 - 5.0).collect();
        let want = a.transpose().mul_vec(&x);
        let got = a.mul_transpose_vec(&x);
        assert_eq!(got.len(), 120);
        assert!(got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()));
        assert!(want.iter().any(|&w| w != 0.0));
    }

    #[test]
    fn chunked_galerkin_products_equal_the_whole_products_bit_for_bit() {
        let n = 300;
        let a = banded(n, n, 3);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let same = |x: &CsrMatrix, y: &CsrMatrix| {
            x.row_ptr() == y.row_ptr() && x.col_idx() == y.col_idx() && bits(x.values()) == bits(y.values())
        };
        let comp: Vec<f64> = (0..a.nnz()).map(|k| ((k * 37) % 101) as f64 / 7.0 - 3.0).collect();
        let third: Vec<f64> = (0..a.nnz()).map(|k| ((k * 53) % 89) as f64 / 5.0 - 8.0).collect();
        // A prolongation onto 100 coarse nodes: rows of one to four entries, some rows empty.
        let mut t = Vec::new();
        for i in 0..n {
            for d in 0..(i % 5) {
                let j = (i / 3 + 7 * d) % 100;
                t.push((i, j, 1.0 + ((i + d) % 9) as f64 / 16.0));
            }
        }
        let p = CsrMatrix::from_triplets(n, 100, &t).expect("P");
        let pt = p.transpose();
        // Three sets: the operator's values and two components (a list's order is kept).
        let sets: [&[f64]; 3] = [a.values(), &comp, &third];
        let (ap, ap_rest) = a.matmul_sets(&sets, &p, &[]).expect("AP");
        let (whole, whole_rest) = pt
            .matmul_sets(&[], &ap, &[ap.values(), &ap_rest[0], &ap_rest[1]])
            .expect("PtAP");
        for chunk in [1, 7, 60, usize::MAX] {
            let (c, rest) = a.galerkin_chunked(&p, &sets, None, chunk).expect("chunked");
            assert!(same(&c, &whole), "chunk {chunk}");
            assert_eq!(rest.len(), 2);
            assert!(
                rest.iter().zip(&whole_rest).all(|(r, w)| bits(r) == bits(w)),
                "chunk {chunk}"
            );
            let (single, none) = a.galerkin_chunked(&p, &[], None, chunk).expect("one set");
            assert!(same(&single, &whole), "chunk {chunk}, own values");
            assert!(none.is_empty());
            // Some rows alone (every third, the first and last among them): those rows of the
            // whole products, bit for bit.
            let picked: Vec<u32> = (0..100).filter(|r| r % 3 == 0 || *r == 99).collect();
            let (part, part_rest) = a.galerkin_chunked(&p, &sets, Some(&picked), chunk).expect("rows");
            assert_eq!((part.nrows(), part.ncols()), (picked.len(), 100), "chunk {chunk}");
            for (i, &r) in picked.iter().enumerate() {
                let (got, want) = (
                    part.row_ptr()[i]..part.row_ptr()[i + 1],
                    whole.row_ptr()[r as usize]..whole.row_ptr()[r as usize + 1],
                );
                assert_eq!(part.col_idx()[got.clone()], whole.col_idx()[want.clone()], "row {r}");
                assert_eq!(
                    bits(&part.values()[got.clone()]),
                    bits(&whole.values()[want.clone()]),
                    "row {r}"
                );
                for (pr, wr) in part_rest.iter().zip(&whole_rest) {
                    assert_eq!(
                        bits(&pr[got.clone()]),
                        bits(&wr[want.clone()]),
                        "row {r}, chunk {chunk}"
                    );
                }
            }
        }
        let (empty, _) = a.galerkin_rows(&p, &sets, &[]).expect("no rows");
        assert_eq!((empty.nrows(), empty.nnz()), (0, 0));
        assert!(a.galerkin_rows(&p, &[], &[3, 3]).is_err(), "rows repeated");
        assert!(a.galerkin_rows(&p, &[], &[5, 2]).is_err(), "rows out of order");
        assert!(a.galerkin_rows(&p, &[], &[100]).is_err(), "a row out of range");
        let plain = pt.matmul(&a.matmul(&p).expect("AP")).expect("PtAP");
        assert!(same(&a.galerkin_sets(&p, &[]).expect("default chunks").0, &plain));
        assert!(a.galerkin_sets(&pt, &[]).is_err(), "P with the wrong row count");
        assert!(a.galerkin_sets(&p, &[&comp[1..]]).is_err(), "a short value set");
    }

    #[test]
    fn compensated_residual_is_exact_where_the_plain_one_rounds() {
        // Row [1e16, 1, -1e16] at x = 1: A x = 1 exactly, the plain sum gives 0 (1e16 + 1
        // rounds to 1e16); b = 0.5 so r = -0.5.
        let a = CsrMatrix::from_triplets(1, 3, &[(0, 0, 1e16), (0, 1, 1.0), (0, 2, -1e16)]).expect("valid");
        let x = [1.0, 1.0, 1.0];
        let mut r = [0.0];
        a.residual_into(&x, &[0.5], &mut r);
        assert_eq!(r[0], -0.5);
        let plain = 0.5 - a.mul_vec(&x)[0];
        assert_eq!(plain, 0.5);
        // A product that does not fit a double: 0.1 * 3 = p + e with p = fl(0.1 * 3) and the
        // exact error e; the residual of b = 0.3 is (0.3 - p) - e (0.3 - p is exact, Sterbenz),
        // where the plain residual loses e.
        let a = CsrMatrix::from_triplets(1, 1, &[(0, 0, 0.1)]).expect("valid");
        a.residual_into(&[3.0], &[0.3], &mut r);
        let p = 0.1f64 * 3.0;
        let e = 0.1f64.mul_add(3.0, -p);
        assert!(e != 0.0);
        assert_eq!(r[0], (0.3 - p) - e);
        assert_ne!(r[0], 0.3 - a.mul_vec(&[3.0])[0]);
    }

    fn sample() -> CsrMatrix {
        CsrMatrix::from_triplets(
            3,
            4,
            &[(0, 1, 2.0), (2, 3, 1.0), (0, 1, 1.0), (1, 0, -1.0), (2, 0, 4.0)],
        )
        .unwrap()
    }

    #[test]
    fn triplets_sum_duplicates_and_sort() {
        let a = sample();
        assert_eq!(a.nnz(), 4);
        assert_eq!(a.get(0, 1), 3.0);
        assert_eq!(a.col_idx(), &[1, 0, 0, 3]);
        assert!(CsrMatrix::from_triplets(2, 2, &[(2, 0, 1.0)]).is_err());
    }

    #[test]
    fn transpose_matmul_add() {
        let a = sample();
        let at = a.transpose();
        assert_eq!(at.get(3, 2), 1.0);
        let ata = at.matmul(&a).unwrap();
        let dense = a.to_dense();
        for i in 0..4 {
            for j in 0..4 {
                let e: f64 = (0..3).map(|k| dense[k][i] * dense[k][j]).sum();
                assert_eq!(ata.get(i, j), e);
            }
        }
        assert_eq!(ata.asymmetry(), 0.0);
        let w = a.transpose_weighted_product(&[1.0, 2.0, 3.0]).unwrap();
        let wt = a.transpose().weighted_gram(&[1.0, 2.0, 3.0]).unwrap();
        assert!(w
            .values()
            .iter()
            .zip(wt.values())
            .all(|(x, y)| x.to_bits() == y.to_bits()));
        assert_eq!((w.row_ptr(), w.col_idx()), (wt.row_ptr(), wt.col_idx()));
        let band = banded(300, 120, 4);
        let weights: Vec<f64> = (0..300).map(|i| 1.0 / (1.0 + (i % 7) as f64)).collect();
        let slow = band.transpose_weighted_product(&weights).unwrap();
        let fast = band.transpose().weighted_gram(&weights).unwrap();
        assert_eq!((slow.row_ptr(), slow.col_idx()), (fast.row_ptr(), fast.col_idx()));
        assert!(slow
            .values()
            .iter()
            .zip(fast.values())
            .all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(band.weighted_gram(&weights).is_err(), "one weight per column");
        // Chosen rows alone, in any order: those rows of the whole product, bit for bit.
        let picked = [119, 0, 57, 58, 3];
        let part = band.transpose_weighted_rows(&weights, &picked).unwrap();
        assert_eq!((part.nrows(), part.ncols()), (5, 120));
        for (i, &k) in picked.iter().enumerate() {
            let (got, want) = (
                part.row_ptr()[i]..part.row_ptr()[i + 1],
                slow.row_ptr()[k]..slow.row_ptr()[k + 1],
            );
            assert_eq!(part.col_idx()[got.clone()], slow.col_idx()[want.clone()], "row {k}");
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&part.values()[got]), bits(&slow.values()[want]), "row {k}");
        }
        assert!(band.transpose_weighted_rows(&weights, &[3, 3]).is_err(), "a row twice");
        assert!(
            band.transpose_weighted_rows(&weights, &[120]).is_err(),
            "a row out of range"
        );
        assert!(
            band.transpose_weighted_rows(&weights[1..], &[0]).is_err(),
            "too few weights"
        );
        assert_eq!(w.get(0, 0), 2.0 + 3.0 * 16.0);
        let s = ata.add_scaled(2.0, &CsrMatrix::identity(4), -1.0).unwrap();
        assert_eq!(s.get(0, 0), 2.0 * ata.get(0, 0) - 1.0);
        assert_eq!(s.get(1, 2), 0.0);
        assert!(a.matmul(&a).is_err());
    }

    /// The union with a diagonal taking `A`: where every row has its diagonal, `A`'s own pattern
    /// with the values the borrowing union gives (bit for bit, a `-0.0` diagonal included);
    /// where one lacks it, the borrowing union itself.
    #[test]
    fn diagonal_components_of_a_taken_matrix_equal_the_borrowed_ones() {
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut full = banded(60, 60, 1)
            .add_scaled(1.0, &CsrMatrix::identity(60), 1.0)
            .expect("diagonal");
        let p0 = full.position(3, 3).expect("diagonal");
        full.values_mut()[p0] = -0.0;
        let d: Vec<f64> = (0..60).map(|i| 1.0 + i as f64 / 8.0).collect();
        let holed =
            CsrMatrix::from_triplets(3, 3, &[(0, 0, 2.0), (0, 1, -1.0), (1, 0, -1.0), (2, 2, 4.0)]).expect("holed");
        for (m, d) in [(full, d.as_slice()), (holed, &[1.0, 2.0, 3.0][..])] {
            let (p1, a1, d1) = m.with_diagonal_component(d).expect("borrowed");
            let (p2, a2, d2) = m.into_with_diagonal_component(d).expect("taken");
            assert_eq!((p1.row_ptr(), p1.col_idx()), (p2.row_ptr(), p2.col_idx()));
            assert_eq!(bits(p1.values()), bits(p2.values()));
            assert_eq!((bits(&a1), bits(&d1)), (bits(&a2), bits(&d2)));
        }
        assert!(CsrMatrix::identity(3).into_with_diagonal_component(&[1.0]).is_err());
    }

    /// Rows from translates and computed rows, in order; sources that do not fit are errors.
    #[test]
    fn rows_from_translates_and_computed_rows() {
        let computed = CsrMatrix::from_triplets(2, 5, &[(0, 0, 1.0), (0, 4, 2.0), (1, 3, 3.0)]).expect("rows");
        let other = [4.0, 5.0, 6.0];
        let reference: [&[f64]; 2] = [&[7.0, 8.0], &[9.0, 10.0]];
        let translated = [true, false, true, false];
        let (m, rest) = CsrMatrix::from_translates(
            5,
            &translated,
            (|i, j| (i + j) as u32, &reference),
            (&computed, &[computed.values(), &other]),
        )
        .expect("fits");
        assert_eq!(m.row_ptr(), &[0, 2, 4, 6, 7]);
        assert_eq!(m.col_idx(), &[0, 1, 0, 4, 2, 3, 3]);
        assert_eq!(m.values(), &[7.0, 8.0, 1.0, 2.0, 7.0, 8.0, 3.0]);
        assert_eq!(rest, vec![vec![9.0, 10.0, 4.0, 5.0, 9.0, 10.0, 6.0]]);
        let too_few = [false, false, false];
        let one: [&[f64]; 1] = [&[7.0, 8.0]];
        let bad = CsrMatrix::from_translates(5, &too_few, (|_, j| j as u32, &one), (&computed, &[computed.values()]));
        assert!(bad.is_err(), "three computed rows from two");
        let descending = CsrMatrix::from_translates(
            5,
            &[true],
            (|_, j| 4 - j as u32, &one),
            (&computed, &[computed.values()]),
        );
        assert!(descending.is_err(), "columns out of order");
    }

    #[test]
    fn select_and_matvec() {
        let a = sample();
        let s = a.select(&[2, 0], &[3, 1]).unwrap();
        assert_eq!(s.to_dense(), vec![vec![1.0, 0.0], vec![0.0, 3.0]]);
        // Row by row equals the assembly from triplets: ascending columns, columns in any
        // order, a column listed twice (its last place), rows repeated, stored zeros kept.
        let mut b = banded(40, 30, 2);
        b.values_mut()[5] = 0.0;
        let by_triplets = |rows: &[usize], cols: &[usize]| {
            let mut map = vec![usize::MAX; b.ncols()];
            cols.iter().enumerate().for_each(|(j, &c)| map[c] = j);
            let t: Vec<(usize, usize, f64)> = rows
                .iter()
                .enumerate()
                .flat_map(|(i, &r)| {
                    b.row(r)
                        .filter(|&(c, _)| map[c] != usize::MAX)
                        .map(move |(c, v)| (i, c, v))
                        .collect::<Vec<_>>()
                })
                .map(|(i, c, v)| (i, map[c], v))
                .collect();
            CsrMatrix::from_triplets(rows.len(), cols.len(), &t).unwrap()
        };
        let rows: Vec<usize> = vec![0, 3, 3, 7, 39, 12];
        for cols in [
            (0..30).collect::<Vec<_>>(),
            vec![29, 4, 17, 0, 8, 9, 3],
            vec![5, 6, 5, 1],
        ] {
            assert_eq!(b.select(&rows, &cols).unwrap(), by_triplets(&rows, &cols), "{cols:?}");
        }
        assert!(b.select(&[40], &[0]).is_err());
        assert!(b.select(&[0], &[30]).is_err());
        assert_eq!(a.mul_vec(&[1.0, 2.0, 3.0, 4.0]), vec![6.0, -1.0, 8.0]);
        assert!(CsrMatrix::from_csr(1, 2, vec![0, 2], vec![1, 0], vec![1.0, 1.0]).is_err());
    }

    #[test]
    fn u32_columns_reach_the_largest_dimension_and_no_further() {
        // The last column index a u32 holds (no storage proportional to ncols is needed).
        let last = MAX_DIMENSION - 1;
        let a = CsrMatrix::from_triplets(2, MAX_DIMENSION, &[(1, last, 2.5), (0, 3, 1.0)]).expect("fits");
        assert_eq!(a.row(1).collect::<Vec<_>>(), vec![(last, 2.5)]);
        assert_eq!((a.get(1, last), a.get(1, last - 1), a.get(0, 3)), (2.5, 0.0, 1.0));
        assert_eq!(a.position(1, MAX_DIMENSION), None);
        assert_eq!(a.memory_bytes(), 2 * 12 + 3 * 8);
        let wide = CsrMatrix::from_triplets(1, MAX_DIMENSION + 1, &[]);
        assert!(matches!(wide, Err(GlattError::InvalidInput(m)) if m.contains("exceeds")));
        let tall = CsrMatrix::from_csr(MAX_DIMENSION + 1, 1, vec![0; 2], vec![], vec![]);
        assert!(tall.is_err());
        let c = CsrMatrix::from_csr(1, MAX_DIMENSION, vec![0, 1], vec![u32::MAX - 1], vec![4.0]).expect("fits");
        assert_eq!(c.get(0, last), 4.0);
        assert!(CsrMatrix::from_csr(1, 5, vec![0, 1], vec![5], vec![4.0]).is_err());
    }
}
