//! Masked 2D grids: the finite-difference domain of paper Appendix A.
//!
//! A grid of `rows x cols` nodes with spacing `h`; node `(r, c)` sits at `x = c h`, `y = r h`.
//! A boolean mask selects the domain nodes; the unknowns are the domain nodes in row-major order.

use crate::error::{GlattError, Result};

/// Marker for a grid node outside the domain in [`GridDomain::index_grid`].
const OUTSIDE: u32 = u32::MAX;

/// A masked regular grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GridDomain {
    rows: usize,
    cols: usize,
    h: f64,
    mask: Vec<bool>,
    /// For every grid node (row-major), its unknown index or [`OUTSIDE`].
    index: Vec<u32>,
    /// For every unknown, its `(row, col)`.
    nodes: Vec<(usize, usize)>,
}

impl GridDomain {
    /// Builds the domain from a row-major mask of `rows * cols` booleans.
    ///
    /// Errors on a mask of the wrong length, a non-positive or non-finite spacing, an empty mask,
    /// or more than `u32::MAX - 1` nodes.
    pub fn new(rows: usize, cols: usize, h: f64, mask: Vec<bool>) -> Result<Self> {
        let total = rows
            .checked_mul(cols)
            .ok_or_else(|| GlattError::InvalidInput("grid size overflows".into()))?;
        if mask.len() != total {
            return Err(GlattError::LengthMismatch {
                what: "mask entries (rows x cols)".into(),
                expected: total,
                got: mask.len(),
            });
        }
        if !(h.is_finite() && h > 0.0) {
            return Err(GlattError::InvalidInput(format!(
                "grid spacing must be positive and finite, got {h}"
            )));
        }
        if total >= OUTSIDE as usize {
            return Err(GlattError::InvalidInput(format!("grid of {total} nodes is too large")));
        }
        let mut index = vec![OUTSIDE; total];
        let mut nodes = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                if mask[r * cols + c] {
                    index[r * cols + c] = nodes.len() as u32;
                    nodes.push((r, c));
                }
            }
        }
        if nodes.is_empty() {
            return Err(GlattError::EmptyDomain("the mask selects no grid node".into()));
        }
        Ok(Self {
            rows,
            cols,
            h,
            mask,
            index,
            nodes,
        })
    }

    /// Builds the domain from a predicate on the node position `(x, y) = (c h, r h)`.
    pub fn from_fn(rows: usize, cols: usize, h: f64, inside: impl Fn(f64, f64) -> bool) -> Result<Self> {
        let mut mask = Vec::with_capacity(rows.saturating_mul(cols));
        for r in 0..rows {
            for c in 0..cols {
                mask.push(inside(c as f64 * h, r as f64 * h));
            }
        }
        Self::new(rows, cols, h, mask)
    }

    /// The conventional default spacing `1 / (max(rows, cols) - 1)` (1 for a single node).
    pub fn default_spacing(rows: usize, cols: usize) -> f64 {
        let m = rows.max(cols);
        if m > 1 {
            1.0 / (m - 1) as f64
        } else {
            1.0
        }
    }

    /// Number of grid rows.
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Number of grid columns.
    pub fn cols(&self) -> usize {
        self.cols
    }
    /// Grid spacing `h`.
    pub fn spacing(&self) -> f64 {
        self.h
    }
    /// The row-major mask.
    pub fn mask(&self) -> &[bool] {
        &self.mask
    }
    /// Number of unknowns (domain nodes).
    pub fn num_unknowns(&self) -> usize {
        self.nodes.len()
    }
    /// `(row, col)` of every unknown, in unknown order.
    pub fn nodes(&self) -> &[(usize, usize)] {
        &self.nodes
    }
    /// Position `(x, y) = (c h, r h)` of unknown `k`.
    pub fn position(&self, k: usize) -> [f64; 2] {
        let (r, c) = self.nodes[k];
        [c as f64 * self.h, r as f64 * self.h]
    }
    /// Positions of all unknowns.
    pub fn positions(&self) -> Vec<[f64; 2]> {
        (0..self.num_unknowns()).map(|k| self.position(k)).collect()
    }

    /// Unknown index of grid node `(r, c)` (signed so neighbours can be probed), `None` outside
    /// the grid or the mask.
    pub fn unknown(&self, r: isize, c: isize) -> Option<usize> {
        if r < 0 || c < 0 || r as usize >= self.rows || c as usize >= self.cols {
            return None;
        }
        let i = self.index[r as usize * self.cols + c as usize];
        (i != OUTSIDE).then_some(i as usize)
    }

    /// Per grid node (row-major), its unknown index or `u32::MAX` outside the domain: the
    /// compact form the stencil kernels read.
    pub fn index_grid(&self) -> &[u32] {
        &self.index
    }

    /// Whether unknown `k` is a Hessian-interior node: all 8 neighbours are in the domain.
    pub fn is_hessian_interior(&self, k: usize) -> bool {
        let (r, c) = (self.nodes[k].0 as isize, self.nodes[k].1 as isize);
        (-1..=1).all(|dr| (-1..=1).all(|dc| self.unknown(r + dr, c + dc).is_some()))
    }

    /// Whether unknown `k` has all 4 axis neighbours in the domain (a row of `K` kept by
    /// `laplacian-natural`).
    pub fn is_laplacian_interior(&self, k: usize) -> bool {
        let (r, c) = (self.nodes[k].0 as isize, self.nodes[k].1 as isize);
        [(-1, 0), (1, 0), (0, -1), (0, 1)]
            .iter()
            .all(|&(dr, dc)| self.unknown(r + dr, c + dc).is_some())
    }

    /// The Hessian-interior unknowns in row-major order (the rows of each block of `H`).
    pub fn hessian_interior(&self) -> Vec<usize> {
        (0..self.num_unknowns())
            .filter(|&k| self.is_hessian_interior(k))
            .collect()
    }

    /// The 4-neighbour-interior unknowns in row-major order.
    pub fn laplacian_interior(&self) -> Vec<usize> {
        (0..self.num_unknowns())
            .filter(|&k| self.is_laplacian_interior(k))
            .collect()
    }

    /// Scatters values defined on the unknowns into a full row-major `rows x cols` raster, with
    /// `fill` outside the domain (for images and views).
    pub fn to_raster(&self, values: &[f64], fill: f64) -> Vec<f64> {
        let mut out = vec![fill; self.rows * self.cols];
        for (k, &(r, c)) in self.nodes.iter().enumerate() {
            if let Some(&v) = values.get(k) {
                out[r * self.cols + c] = v;
            }
        }
        out
    }
}

/// The multigrid benchmark domain of `solver-evidence.md` for unit tests: a disk with two round
/// holes on an `n x n` grid with spacing `1 / (n - 1)`.
#[cfg(test)]
pub(crate) fn disk_two_holes(n: usize) -> GridDomain {
    let h = 1.0 / (n - 1) as f64;
    GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
    })
    .expect("domain")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbering_is_row_major_over_the_mask() {
        let mask = vec![false, true, true, true, false, true];
        let g = GridDomain::new(2, 3, 0.5, mask).unwrap();
        assert_eq!(g.num_unknowns(), 4);
        assert_eq!(g.nodes(), &[(0, 1), (0, 2), (1, 0), (1, 2)]);
        assert_eq!(g.unknown(1, 2), Some(3));
        assert_eq!(g.unknown(1, 1), None);
        assert_eq!(g.unknown(-1, 0), None);
        assert_eq!(g.position(2), [0.0, 0.5]);
    }

    #[test]
    fn bad_masks_are_errors() {
        assert!(matches!(
            GridDomain::new(2, 2, 1.0, vec![false; 4]),
            Err(GlattError::EmptyDomain(_))
        ));
        assert!(GridDomain::new(2, 2, 1.0, vec![true; 3]).is_err());
        assert!(GridDomain::new(2, 2, f64::NAN, vec![true; 4]).is_err());
    }

    #[test]
    fn interior_classification() {
        let g = GridDomain::new(3, 3, 1.0, vec![true; 9]).unwrap();
        assert_eq!(g.hessian_interior(), vec![4]);
        assert_eq!(g.laplacian_interior(), vec![4]);
        assert_eq!(GridDomain::default_spacing(24, 20), 1.0 / 23.0);
    }
}
