//! Galerkin geometric multigrid for masked grids, used as the preconditioner of [`crate::solver::pcg`].
//!
//! # Hierarchy
//! Level 0 is the system to solve, `A_0 u = b`, whose unknowns are a set of nodes of a
//! `rows x cols` grid in row-major order (all domain nodes for smoothing; only the free nodes for
//! interpolation's reduced system `Q_ff`). Level `l + 1` lives on the coarse grid of
//! `ceil(rows/2) x ceil(cols/2)` nodes; fine node `i` (per axis) sits on coarse node `i/2` when
//! `i` is even. The prolongation `P_l` (`n_l x n_{l+1}`) is the tensor product of 1D weights:
//! - even fine `i = 2I`: weight 1 on `I`;
//! - odd fine `i = 2I + 1`, **cubic** (4-point): `-1/16, 9/16, 9/16, -1/16` on `I-1, I, I+1, I+2`,
//!   falling back to **linear** `1/2, 1/2` on `I, I+1` where `I - 1 < 0` or `I + 2` lies past the
//!   grid edge, and to weight 1 on `I` for the last node of an even-sized axis (`I + 1` past the
//!   edge), so that every row of `P` sums to 1 and constants are prolongated exactly.
//!
//! Only the rows of the level's unknowns are kept; the coarse unknowns are the coarse nodes
//! reached by them (a nonzero column), so irregular masks and natural boundaries need no special
//! code. Coarse operators are Galerkin products `A_{l+1} = P_l^T A_l P_l`, computed for the rows
//! near the mask, the edge or irregular values and copied, as translates of one computed row,
//! in the interior (bit for bit the products' values; `galerkin`). Coarsening stops at
//! [`MultigridOptions::coarsest_size`] unknowns; the coarsest system is factored by
//! [`DirectSolver`] (sparse Cholesky).
//!
//! Fourth-order operators need interpolation order + restriction order > 4: linear transfer
//! (2 + 2) gives iteration counts that grow with the grid, cubic (4 + 4) keeps them nearly flat
//! (`/work/shared/design/solver-evidence.md`).
//!
//! # V-cycle
//! [`GridMultigrid::vcycle`] applies `z = B r` with `B` symmetric positive definite: on each level
//! the pre-smoothing sweeps of Gauss-Seidel ([`Sweep`]) start from zero, the residual is restricted
//! by `P^T`, the coarse correction is prolongated by `P`, and the post-smoothing applies the
//! adjoint sweeps in reverse order (a forward sweep's adjoint is the backward sweep). With an
//! exact coarsest solve this makes `B` symmetric, so it is a valid PCG preconditioner.
//!
//! The cycle's shape: by default level 1 is visited once per cycle and every level below it twice
//! per visit of its parent (a W-cycle below level 1, [`MultigridOptions::coarse_cycles`],
//! [`MultigridOptions::single_visit_levels`]): the iteration count of PCG stays flat (11 to a
//! recursive residual of 1e-8 at every size from 128^2 to 1024^2 for `hessian` with the coarse
//! margins below, where the V-cycle needed 19 / 24 / 27 / 33) for about 1.4 times the V-cycle's
//! cost per iteration. The name `vcycle` covers both shapes.
//!
//! Parallel smoothing: each level's rows are split into [`MultigridOptions::smoothing_blocks`]
//! contiguous blocks (8 by default, about equal non-zeros, at most one per 2,048 rows), swept
//! concurrently on the machine's cores: Gauss-Seidel inside a block, the other blocks' values
//! from before the sweep (block Jacobi between blocks); a row whose couplings across blocks
//! outweigh its diagonal is relaxed with a larger one (half the "l1" diagonal, which keeps
//! `M + M^T - A` positive definite: the smoother converges on every level). The forward and
//! backward block sweeps are adjoint, so the cycle stays symmetric; the residual and the
//! transfers run on the same blocks. The blocks depend on the matrix only, so the result is the
//! same on every machine.
//! Measured (`hessian`, disk with two holes, alpha 1e-3, this 2-core machine, one-off timing of
//! `vcycle`): 1.05 / 1.32 / 1.47 times faster per cycle than one block at 256^2 / 512^2 /
//! 1024^2, with the same PCG iterations at 128^2 (11) and one more at 1024^2 (10 to the direct
//! solve's residual, `examples/gmg_bench.rs`).
//!
//! Coarse margins: the cubic stencil of an odd index needs two coarse nodes on either side.
//! Where a level of at least 1,600 unknowns comes within reach of the grid's edge (images
//! without alpha fill the grid; every masked domain does so on its coarse levels eventually) the
//! level is placed in a grid larger by 6 per axis, shifted by 2 (even, keeping every index's
//! parity); the extra coarse nodes outside act as the coarse nodes outside a masked domain do.
//! Full 64x50 rectangle, `hessian`: 8 iterations (34 without the margins). Should the margins
//! make a coarse operator singular, the hierarchy is built without them.
//!
//! # Numeric rebuild
//! When `A_0 = sum_k w_k C_k` on a fixed pattern (smoothing: `alpha Q + (1 - alpha) M`), the
//! Galerkin products of the components are kept per level, and
//! [`GridMultigrid::set_weights`] rebuilds every level as `A_l = sum_k w_k P^T C_k P` in
//! O(nnz) plus one refactorisation of the tiny coarsest system; patterns and `P` are kept.

use crate::error::{GlattError, Result};
use crate::par::{for_blocks, row_blocks, run_queue};
use crate::solver::{DirectSolver, Preconditioner};
use crate::sparse::CsrMatrix;
use std::sync::Arc;

mod galerkin;
use std::time::Instant;

/// The interpolation used between levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Prolongation {
    /// 4-point cubic weights `-1/16, 9/16, 9/16, -1/16`, linear where they do not fit.
    #[default]
    Cubic,
    /// Linear weights `1/2, 1/2` everywhere (for comparison: iteration counts grow with the grid).
    Linear,
}

/// One Gauss-Seidel sweep over the unknowns of a level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sweep {
    /// `x_i += (b_i - (A x)_i) / a_ii` for `i = 0, 1, ..., n-1` (with several
    /// [`MultigridOptions::smoothing_blocks`]: in that order inside each block, the other blocks'
    /// values from before the sweep, and a larger diagonal on rows coupled across blocks more
    /// strongly than to themselves).
    Forward,
    /// The same for `i = n-1, ..., 0` (the adjoint of [`Sweep::Forward`] in the `A` inner product).
    Backward,
}

impl Sweep {
    fn adjoint(self) -> Self {
        match self {
            Sweep::Forward => Sweep::Backward,
            Sweep::Backward => Sweep::Forward,
        }
    }
}

/// Options of the hierarchy and of the V-cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct MultigridOptions {
    /// Transfer between levels (default [`Prolongation::Cubic`]).
    pub prolongation: Prolongation,
    /// Pre-smoothing sweeps, in order; post-smoothing applies their adjoints in reverse order.
    /// Default: one symmetric Gauss-Seidel sweep (forward, backward).
    pub pre_smoothing: Vec<Sweep>,
    /// Coarsening stops once a level has at most this many unknowns (default 400).
    pub coarsest_size: usize,
    /// At most this many levels, the finest included (default 24).
    pub max_levels: usize,
    /// Coarse-grid corrections per visit of a level below the first
    /// [`MultigridOptions::single_visit_levels`]: 1 is the V-cycle, 2 the W-cycle (the coarse
    /// level is cycled twice, `x = C r`, then `x += C (r - A x)`, which keeps the cycle
    /// symmetric). The coarsest level is solved exactly either way. Default 2.
    pub coarse_cycles: usize,
    /// The first this many levels (the finest included) correct with their coarse level once per
    /// visit (default 1: level 1 is visited once per cycle, every level below it twice per visit
    /// of its parent). The Galerkin levels of the fourth-order operators are as heavy as the
    /// finest (81-121 non-zeros per row on level 1 against 25), so cycling level 1 twice costs
    /// about one fine sweep more, while the deeper W-cycle is cheap. Measured before the coarse
    /// margins (`examples/gmg_bench.rs`, `hessian`, alpha 1e-3, PCG to a recursive residual of
    /// 1e-8, 2-core CPU): V-cycle 27 / 33 iterations at 512^2 / 1024^2 (0.074 / 0.31 s each),
    /// this default 16 / 15 (0.10 / 0.44 s), the full W-cycle 14 / 14 (0.17 / 0.81 s).
    pub single_visit_levels: usize,
    /// Gauss-Seidel and the transfers run on this many contiguous row blocks of each level (about
    /// equal non-zeros, at most one per 2,048 rows, so small levels keep one), relaxed
    /// concurrently on the machine's cores: Gauss-Seidel inside a block, block Jacobi between
    /// blocks, with a larger diagonal on rows coupled across blocks more strongly than to
    /// themselves, which keeps the smoother convergent and the V-cycle positive definite. The
    /// blocks, not the threads, fix the arithmetic, so the result is the same on every machine.
    /// 1 is plain Gauss-Seidel. Default 8.
    pub smoothing_blocks: usize,
}

impl Default for MultigridOptions {
    fn default() -> Self {
        Self {
            prolongation: Prolongation::Cubic,
            pre_smoothing: vec![Sweep::Forward, Sweep::Backward],
            coarsest_size: 400,
            max_levels: 24,
            coarse_cycles: 2,
            single_visit_levels: 1,
            smoothing_blocks: 8,
        }
    }
}

/// One level below the finest: its operator and the prolongation into the level above.
#[derive(Debug, Clone)]
struct CoarseLevel {
    /// `P` from this level to the level above (`n_above x n_this`), shared with whoever holds
    /// it ([`GridMultigrid::shared_prolongations`]).
    p: Arc<CsrMatrix>,
    /// `A = P^T A_above P`, shared likewise ([`GridMultigrid::shared_coarse_operators`]; new
    /// values copy it first where it is shared).
    a: Arc<CsrMatrix>,
    /// Galerkin products of the components on the pattern of `a` (empty without components).
    components: Vec<Vec<f64>>,
    /// `1 / a_ii`.
    inv_diag: Vec<f64>,
    /// The grid of this level's unknowns.
    grid: LevelGrid,
}

/// Where the unknowns of one level of a [`GridMultigrid`] sit: the level's `rows x cols` grid
/// and one `(row, col)` per unknown, row-major ascending (for a device layout that keeps grid
/// neighbours at fixed offsets).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LevelGrid {
    /// Rows of the level's grid.
    pub rows: usize,
    /// Columns of the level's grid.
    pub cols: usize,
    /// `(row, col)` of each unknown, in the order of the level's operator.
    pub nodes: Vec<(u32, u32)>,
}

impl LevelGrid {
    fn new(rows: usize, cols: usize, nodes: &[(usize, usize)]) -> Self {
        Self {
            rows,
            cols,
            // Grid sizes are far below 2^32 (a level's nodes index a `rows x cols` array).
            nodes: nodes.iter().map(|&(r, c)| (r as u32, c as u32)).collect(),
        }
    }

    /// The nodes' positions as `usize` pairs.
    fn positions(&self) -> Vec<(usize, usize)> {
        self.nodes.iter().map(|&(r, c)| (r as usize, c as usize)).collect()
    }
}

/// A Galerkin geometric multigrid hierarchy over a masked grid (see the module docs).
///
/// The finest operator `A_0` is not stored: [`GridMultigrid::vcycle`] and
/// [`GridMultigrid::preconditioner`] take it, so the problem's own system matrix is used.
#[derive(Debug, Clone)]
pub struct GridMultigrid {
    options: MultigridOptions,
    n0: usize,
    nnz0: usize,
    fine_inv_diag: Vec<f64>,
    /// The grid of the finest unknowns.
    fine_grid: LevelGrid,
    levels: Vec<CoarseLevel>,
    coarse: DirectSolver,
    /// The row blocks of every smoothed level (finest first; [`MultigridOptions::smoothing_blocks`]).
    bounds: Vec<Vec<usize>>,
    setup_seconds: f64,
    rebuild_seconds: f64,
}

/// A prolongation, the coarse grid's `(rows, cols)`, and the coarse nodes.
type Transfer = (CsrMatrix, (usize, usize), Vec<(usize, usize)>);

/// 1D prolongation weights of fine index `i` onto a coarse axis of `nc` nodes.
fn weights_1d(i: usize, nc: usize, kind: Prolongation, out: &mut Vec<(usize, f64)>) {
    out.clear();
    let c = i / 2;
    if i % 2 == 0 {
        out.push((c, 1.0));
        return;
    }
    if kind == Prolongation::Cubic && c >= 1 && c + 2 < nc {
        out.extend_from_slice(&[
            (c - 1, -1.0 / 16.0),
            (c, 9.0 / 16.0),
            (c + 1, 9.0 / 16.0),
            (c + 2, -1.0 / 16.0),
        ]);
    } else if c + 1 < nc {
        out.extend_from_slice(&[(c, 0.5), (c + 1, 0.5)]);
    } else {
        // The last fine node of an even-sized axis has one coarse neighbour: constant
        // extrapolation (weight 1, not 1/2), so that constants stay exact up to the edge.
        out.push((c, 1.0));
    }
}

/// The prolongation from the coarse grid of `(rows, cols)` into the given fine nodes
/// (row-major `(r, c)`, ascending), restricted to the coarse nodes it reaches.
///
/// Returns `P` (`nodes.len() x n_coarse`), the coarse grid size, and the coarse nodes.
fn prolongation(rows: usize, cols: usize, nodes: &[(usize, usize)], kind: Prolongation) -> Result<Transfer> {
    let (cr, cc) = (rows.div_ceil(2), cols.div_ceil(2));
    let coarse_grid = u32::try_from(cr * cc)
        .map_err(|_| GlattError::InvalidInput(format!("multigrid: a {cr}x{cc} coarse grid has too many nodes")))?;
    // Row by row in CSR: the 1D weights' coarse indices ascend and are distinct, so each row's
    // coarse grid positions `ci cc + cj` ascend (rows outer, columns inner), and they keep
    // their order when renumbered to the coarse nodes reached (numbered in grid order).
    let (mut row_ptr, mut col_idx, mut vals) = (vec![0], Vec::new(), Vec::new());
    let (mut wr, mut wc) = (Vec::new(), Vec::new());
    let mut used = vec![u32::MAX; coarse_grid as usize];
    for &(r, c) in nodes {
        weights_1d(r, cr, kind, &mut wr);
        weights_1d(c, cc, kind, &mut wc);
        for &(ci, a) in &wr {
            for &(cj, b) in &wc {
                let g = ci * cc + cj;
                used[g] = 0;
                col_idx.push(g as u32);
                vals.push(a * b);
            }
        }
        row_ptr.push(col_idx.len());
    }
    let mut coarse_nodes = Vec::new();
    for (g, u) in used.iter_mut().enumerate() {
        if *u == 0 {
            *u = coarse_nodes.len() as u32;
            coarse_nodes.push((g / cc, g % cc));
        }
    }
    for g in &mut col_idx {
        *g = used[*g as usize];
    }
    let p = CsrMatrix::from_csr(nodes.len(), coarse_nodes.len(), row_ptr, col_idx, vals)?;
    Ok((p, (cr, cc), coarse_nodes))
}

/// Levels of at least this many unknowns get coarse margins (module docs); smaller levels, whose
/// boundary ring is large against their interior, keep the linear fallback at the edge.
const MARGIN_MIN_UNKNOWNS: usize = 1600;

/// Whether a node of a `rows x cols` level lies within two nodes of the low edges or four of
/// the high edges (where the cubic stencil of an odd index would leave the coarse grid).
fn near_edge(nodes: &[(usize, usize)], rows: usize, cols: usize) -> bool {
    nodes
        .iter()
        .any(|&(r, c)| r < 2 || c < 2 || r + 4 > rows || c + 4 > cols)
}

/// The inverse smoothing diagonal of `a` for its row blocks ([`row_blocks`] with `max_blocks`).
/// Gauss-Seidel with diagonal `D~` (block Jacobi between blocks) converges, and keeps the V-cycle
/// positive definite, when `M + M^T - A = 2 D~ - D - A_between` is positive definite
/// (`A_between`: the couplings across blocks; one block: `D`). By Gershgorin it is when every
/// row has `2 d~_i - a_ii > l_i = sum_{j across} |a_ij|`, so `d~_i = a_ii` where `a_ii > l_i`
/// (every row with one block, and most rows of the grid operators: 20 against at most 13 for the
/// 13-point stencil), else `d~_i = 0.51 (a_ii + l_i)` (the l1 Gauss-Seidel of parallel AMG codes,
/// halved, with a 2% margin). Errors on a diagonal entry that is not positive.
fn smoothing_inverse_diagonal(a: &CsrMatrix, max_blocks: usize) -> Result<Vec<f64>> {
    let mut inv = a.positive_inverse_diagonal().map_err(|(i, d)| {
        GlattError::Factorization(format!(
            "multigrid: diagonal entry {i} of a level operator is {d}; the operator is not positive definite"
        ))
    })?;
    let bounds = row_blocks(a.row_ptr(), max_blocks);
    for w in bounds.windows(2).filter(|_| bounds.len() > 2) {
        for (i, d) in (w[0]..w[1]).zip(&mut inv[w[0]..w[1]]) {
            let across: f64 = a
                .row(i)
                .filter(|&(j, _)| j < w[0] || j >= w[1])
                .map(|(_, v)| v.abs())
                .sum();
            let diag = 1.0 / *d;
            if across >= diag {
                *d = 1.0 / (0.51 * (diag + across));
            }
        }
    }
    Ok(inv)
}

/// One Gauss-Seidel sweep for `a x = b` over the row blocks `bounds`: inside a block rows are
/// relaxed in order (`Sweep`) with the block's newest values, the other blocks' values are those
/// before the sweep (block Jacobi between blocks, the "hybrid" Gauss-Seidel of parallel AMG
/// codes). The backward sweep is the forward one's adjoint, so the symmetric sweep stays
/// symmetric; one block is plain Gauss-Seidel.
fn gauss_seidel(a: &CsrMatrix, inv_diag: &[f64], b: &[f64], x: &mut [f64], sweep: Sweep, bounds: &[usize]) {
    let (rp, ci, v) = (a.row_ptr(), a.col_idx(), a.values());
    let old = if bounds.len() > 2 { x.to_vec() } else { Vec::new() };
    for_blocks(bounds, x, |start, xs| {
        let len = xs.len();
        let mut relax = |li: usize| {
            let i = start + li;
            let mut s = b[i];
            for k in rp[i]..rp[i + 1] {
                let j = ci[k] as usize;
                let local = j.wrapping_sub(start);
                s -= v[k] * if local < len { xs[local] } else { old[j] };
            }
            xs[li] += s * inv_diag[i];
        };
        match sweep {
            Sweep::Forward => (0..len).for_each(&mut relax),
            Sweep::Backward => (0..len).rev().for_each(&mut relax),
        }
    });
}

/// `P^T r` over the row blocks `bounds` of `P`: each block into its own span of coarse unknowns
/// (those its rows reach; the coarse numbering follows the fine one, so the spans are short),
/// the spans summed in block order (with one block the plain sequential product).
fn restrict(p: &CsrMatrix, bounds: &[usize], res: &[f64]) -> Vec<f64> {
    let (pp, pc) = (p.row_ptr(), p.col_idx());
    let spans: Vec<(usize, usize)> = bounds
        .windows(2)
        .map(|w| {
            let lo = (w[0]..w[1])
                .filter(|&i| pp[i] < pp[i + 1])
                .map(|i| pc[pp[i]] as usize)
                .min();
            let hi = (w[0]..w[1])
                .filter(|&i| pp[i] < pp[i + 1])
                .map(|i| pc[pp[i + 1] - 1] as usize + 1)
                .max();
            (lo.unwrap_or(0), hi.unwrap_or(0))
        })
        .collect();
    let mut partial = vec![0.0; spans.iter().map(|(lo, hi)| hi - lo).sum()];
    let mut parts = Vec::with_capacity(spans.len());
    let mut rest = partial.as_mut_slice();
    for (k, &(lo, hi)) in spans.iter().enumerate() {
        let (head, tail) = rest.split_at_mut(hi - lo);
        parts.push((k, head));
        rest = tail;
    }
    run_queue(parts, |(k, part)| {
        let (lo, rows) = (spans[k].0, bounds[k]..bounds[k + 1]);
        for (i, ri) in rows.clone().zip(&res[rows]) {
            for (j, w) in p.row(i) {
                part[j - lo] += w * ri;
            }
        }
    });
    let mut rc = vec![0.0; p.ncols()];
    let mut offset = 0;
    for &(lo, hi) in &spans {
        rc[lo..hi]
            .iter_mut()
            .zip(&partial[offset..offset + hi - lo])
            .for_each(|(r, v)| *r += v);
        offset += hi - lo;
    }
    rc
}

impl GridMultigrid {
    /// Builds the hierarchy for `a0`, whose unknowns are the grid nodes `nodes` (row-major
    /// `(row, col)`, ascending) of a `rows x cols` grid.
    pub fn new(
        rows: usize,
        cols: usize,
        nodes: &[(usize, usize)],
        a0: &CsrMatrix,
        options: &MultigridOptions,
    ) -> Result<Self> {
        Self::build(rows, cols, nodes, a0, &[], options)
    }

    /// Builds the hierarchy for `a0 = sum_k w_k C_k`, where `components[k]` holds the values of
    /// `C_k` on the pattern of `a0`, keeping the Galerkin product of every component per level so
    /// that [`GridMultigrid::set_weights`] rebuilds the numeric values in O(nnz).
    pub fn with_components(
        rows: usize,
        cols: usize,
        nodes: &[(usize, usize)],
        a0: &CsrMatrix,
        components: &[&[f64]],
        options: &MultigridOptions,
    ) -> Result<Self> {
        if let Some(c) = components.iter().find(|c| c.len() != a0.nnz()) {
            return Err(GlattError::LengthMismatch {
                what: "multigrid component values (one per non-zero of the system)".into(),
                expected: a0.nnz(),
                got: c.len(),
            });
        }
        Self::build(rows, cols, nodes, a0, components, options)
    }

    /// [`GridMultigrid::build_with`] with coarse margins; where they make a coarse operator
    /// singular (coarse nodes reached only through the outer cubic weights of a few fine nodes
    /// can make the columns of `P` dependent), the hierarchy is built again without them.
    fn build(
        rows: usize,
        cols: usize,
        nodes: &[(usize, usize)],
        a0: &CsrMatrix,
        components: &[&[f64]],
        options: &MultigridOptions,
    ) -> Result<Self> {
        let build = |margins, pop| Self::build_with(rows, cols, nodes, a0, components, options, margins, pop);
        match build(true, false) {
            Err(GlattError::Factorization(_)) => match build(false, false) {
                Err(GlattError::Factorization(_)) => build(false, true),
                other => other,
            },
            other => other,
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn build_with(
        rows: usize,
        cols: usize,
        nodes: &[(usize, usize)],
        a0: &CsrMatrix,
        components: &[&[f64]],
        options: &MultigridOptions,
        margins: bool,
        pop_singular: bool,
    ) -> Result<Self> {
        let t = Instant::now();
        let n0 = a0.nrows();
        if nodes.len() != n0 || a0.ncols() != n0 {
            return Err(GlattError::LengthMismatch {
                what: "multigrid grid nodes (one per unknown of a square system)".into(),
                expected: n0,
                got: nodes.len(),
            });
        }
        if let Some(&(r, c)) = nodes.iter().find(|&&(r, c)| r >= rows || c >= cols) {
            return Err(GlattError::InvalidInput(format!(
                "multigrid: node ({r}, {c}) lies outside the {rows}x{cols} grid"
            )));
        }
        if nodes.windows(2).any(|w| (w[0].0, w[0].1) >= (w[1].0, w[1].1)) {
            return Err(GlattError::InvalidInput(
                "multigrid: grid nodes must be distinct and in row-major order".into(),
            ));
        }
        let fine_inv_diag = smoothing_inverse_diagonal(a0, options.smoothing_blocks)?;
        let mut levels: Vec<CoarseLevel> = Vec::new();
        let (mut r, mut c) = (rows, cols);
        let mut cur_nodes = nodes.to_vec();
        loop {
            let (a, comps): (&CsrMatrix, Vec<&[f64]>) = match levels.last() {
                None => (a0, components.to_vec()),
                Some(l) => (&l.a, l.components.iter().map(|v| v.as_slice()).collect()),
            };
            let n = a.nrows();
            if n <= options.coarsest_size || levels.len() + 1 >= options.max_levels.max(1) || (r <= 2 && c <= 2) {
                break;
            }
            // Cubic stencils need two coarse nodes on either side: where the level's nodes come
            // within reach of the grid's edge (domains that fill the grid, such as images
            // without alpha, and every coarse level of the others eventually), the level is
            // placed in a larger grid (shifted by 2, an even number, so that the parity of
            // every index is kept) whose extra coarse nodes serve as the stencil's outer nodes,
            // exactly as coarse nodes outside a masked domain do.
            if margins
                && options.prolongation == Prolongation::Cubic
                && n >= MARGIN_MIN_UNKNOWNS
                && near_edge(&cur_nodes, r, c)
            {
                cur_nodes.iter_mut().for_each(|n| *n = (n.0 + 2, n.1 + 2));
                (r, c) = (r + 6, c + 6);
            }
            let (p, (cr, cc), coarse_nodes) = prolongation(r, c, &cur_nodes, options.prolongation)?;
            if coarse_nodes.len() * 10 > n * 9 {
                break; // no longer coarsening
            }
            // P^T A P and P^T C_k P in one pass (one pattern, the same values as separate
            // products), by chunks of coarse rows (`A P` and `P^T` are never held whole); the
            // interior's rows are translates of one computed row (`galerkin`, the same bits).
            let sets: Vec<&[f64]> = std::iter::once(a.values()).chain(comps.iter().copied()).collect();
            let (ac, cvals, _) = galerkin::grid_galerkin(a, &p, &sets, &cur_nodes, &coarse_nodes, (cr, cc))?;
            let inv_diag = smoothing_inverse_diagonal(&ac, options.smoothing_blocks)?;
            levels.push(CoarseLevel {
                p: Arc::new(p),
                a: Arc::new(ac),
                components: cvals,
                inv_diag,
                grid: LevelGrid::new(cr, cc, &coarse_nodes),
            });
            (r, c) = (cr, cc);
            cur_nodes = coarse_nodes;
        }
        let coarse = loop {
            let coarsest = levels.last().map_or(a0, |l| &l.a);
            let mut coarse = DirectSolver::analyze(coarsest)?;
            match coarse.factorize(coarsest) {
                Ok(()) => break coarse,
                // Without margins a coarse operator can still be singular (small masked domains
                // whose coarse nodes are reached by the outer cubic weights of a single fine node
                // only, e.g. a clamped operator on the interior of a 40x40 disk with holes): the
                // level above becomes the coarsest, while it stays small enough for a direct
                // solve (and a dense inverse on the device): at most 4x the coarsest size.
                Err(GlattError::Factorization(_))
                    if pop_singular
                        && !levels.is_empty()
                        && levels.len().checked_sub(2).map_or(n0, |l| levels[l].a.nrows())
                            <= 4 * options.coarsest_size.max(1) =>
                {
                    levels.pop();
                }
                Err(e) => return Err(e),
            }
        };
        let bounds = std::iter::once(a0)
            .chain(levels.iter().map(|l| &*l.a))
            .take(levels.len())
            .map(|a| row_blocks(a.row_ptr(), options.smoothing_blocks))
            .collect();
        Ok(Self {
            options: options.clone(),
            n0,
            nnz0: a0.nnz(),
            fine_inv_diag,
            fine_grid: LevelGrid::new(rows, cols, nodes),
            levels,
            coarse,
            bounds,
            setup_seconds: t.elapsed().as_secs_f64(),
            rebuild_seconds: 0.0,
        })
    }

    /// Numeric rebuild for new values of `a0` on the pattern the hierarchy was built for, given as
    /// the weights `w_k` of the components (`a0 = sum_k w_k C_k`). `P` and all patterns are kept.
    pub fn set_weights(&mut self, a0: &CsrMatrix, weights: &[f64]) -> Result<()> {
        let t = Instant::now();
        self.check_fine(a0)?;
        if self.levels.first().is_some_and(|l| l.components.len() != weights.len()) {
            return Err(GlattError::LengthMismatch {
                what: "multigrid component weights".into(),
                expected: self.levels.first().map_or(0, |l| l.components.len()),
                got: weights.len(),
            });
        }
        self.fine_inv_diag = smoothing_inverse_diagonal(a0, self.options.smoothing_blocks)?;
        let blocks = self.options.smoothing_blocks;
        for l in &mut self.levels {
            let vals = Arc::make_mut(&mut l.a).values_mut();
            vals.iter_mut().for_each(|v| *v = 0.0);
            for (w, comp) in weights.iter().zip(&l.components) {
                for (v, c) in vals.iter_mut().zip(comp) {
                    *v += w * c;
                }
            }
            l.inv_diag = smoothing_inverse_diagonal(&l.a, blocks)?;
        }
        self.refactor(a0)?;
        self.rebuild_seconds = t.elapsed().as_secs_f64();
        Ok(())
    }

    /// Numeric rebuild for new values of `a0` (same pattern) by recomputing the Galerkin
    /// products with the kept `P`.
    pub fn rebuild(&mut self, a0: &CsrMatrix) -> Result<()> {
        let t = Instant::now();
        self.check_fine(a0)?;
        self.fine_inv_diag = smoothing_inverse_diagonal(a0, self.options.smoothing_blocks)?;
        let blocks = self.options.smoothing_blocks;
        for k in 0..self.levels.len() {
            let (above, rest) = self.levels.split_at_mut(k);
            let l = &mut rest[0];
            let (a, fine) = above.last().map_or((a0, &self.fine_grid), |u| (&*u.a, &u.grid));
            // The fine positions as the level lists them: before any margin's shift, an even
            // one, which the translation does not see (see `galerkin`).
            let (ac, _, _) = galerkin::grid_galerkin(
                a,
                &l.p,
                &[],
                &fine.positions(),
                &l.grid.positions(),
                (l.grid.rows, l.grid.cols),
            )?;
            if ac.nnz() != l.a.nnz() {
                return Err(GlattError::InvalidInput("multigrid rebuild: pattern changed".into()));
            }
            Arc::make_mut(&mut l.a).values_mut().copy_from_slice(ac.values());
            l.inv_diag = smoothing_inverse_diagonal(&l.a, blocks)?;
        }
        self.refactor(a0)?;
        self.rebuild_seconds = t.elapsed().as_secs_f64();
        Ok(())
    }

    fn check_fine(&self, a0: &CsrMatrix) -> Result<()> {
        if a0.nrows() != self.n0 || a0.nnz() != self.nnz0 {
            return Err(GlattError::InvalidInput(
                "multigrid: the system's pattern differs from the hierarchy's".into(),
            ));
        }
        Ok(())
    }

    fn refactor(&mut self, a0: &CsrMatrix) -> Result<()> {
        let coarsest = self.levels.last().map_or(a0, |l| &l.a);
        self.coarse.factorize(coarsest)
    }

    /// Number of levels, the finest included.
    pub fn num_levels(&self) -> usize {
        self.levels.len() + 1
    }

    /// Unknowns per level, finest first.
    pub fn level_sizes(&self) -> Vec<usize> {
        std::iter::once(self.n0)
            .chain(self.levels.iter().map(|l| l.a.nrows()))
            .collect()
    }

    /// Non-zeros of the operator per level, finest first.
    pub fn level_nnz(&self) -> Vec<usize> {
        std::iter::once(self.nnz0)
            .chain(self.levels.iter().map(|l| l.a.nnz()))
            .collect()
    }

    /// The options the hierarchy was built with.
    pub fn options(&self) -> &MultigridOptions {
        &self.options
    }

    /// Seconds the set-up took (prolongations, Galerkin products, coarsest factorisation).
    pub fn setup_seconds(&self) -> f64 {
        self.setup_seconds
    }

    /// Seconds the last numeric rebuild took (0 before any).
    pub fn rebuild_seconds(&self) -> f64 {
        self.rebuild_seconds
    }

    /// The coarse operators `A_1, A_2, ...` (coarsest last).
    pub fn coarse_operators(&self) -> impl Iterator<Item = &CsrMatrix> {
        self.levels.iter().map(|l| &*l.a)
    }

    /// The coarse operators, shared (no copy; new values of the hierarchy copy a shared
    /// operator before they change it, so a holder keeps the values it took).
    pub fn shared_coarse_operators(&self) -> impl Iterator<Item = Arc<CsrMatrix>> + '_ {
        self.levels.iter().map(|l| Arc::clone(&l.a))
    }

    /// The prolongations, shared (no copy).
    pub fn shared_prolongations(&self) -> impl Iterator<Item = Arc<CsrMatrix>> + '_ {
        self.levels.iter().map(|l| Arc::clone(&l.p))
    }

    /// The grid of each level's unknowns, finest first.
    pub fn level_grids(&self) -> impl Iterator<Item = &LevelGrid> {
        std::iter::once(&self.fine_grid).chain(self.levels.iter().map(|l| &l.grid))
    }

    /// The prolongations `P_0, P_1, ...` (`P_l` maps level `l + 1` into level `l`).
    pub fn prolongations(&self) -> impl Iterator<Item = &CsrMatrix> {
        self.levels.iter().map(|l| &*l.p)
    }

    /// Bytes held by the hierarchy beyond the finest operator: per coarse level the CSR operator
    /// ([`CsrMatrix::memory_bytes`]), its component values, the diagonal, and `P`; plus the finest
    /// diagonal. The coarsest Cholesky factor (at most `coarsest_size` unknowns) is not counted.
    pub fn memory_bytes(&self) -> usize {
        let csr = CsrMatrix::memory_bytes;
        self.fine_inv_diag.len() * 8
            + self
                .levels
                .iter()
                .map(|l| csr(&l.a) + csr(&l.p) + l.components.len() * l.a.nnz() * 8 + l.inv_diag.len() * 8)
                .sum::<usize>()
    }

    /// The number of components whose Galerkin products the levels keep
    /// ([`GridMultigrid::with_components`]; 0 for [`GridMultigrid::new`]).
    pub fn num_components(&self) -> usize {
        self.levels.first().map_or(0, |l| l.components.len())
    }

    /// One V-cycle `z = B r` for the finest operator `a0` (see the module docs). `r` and `z` have
    /// length `n_0`.
    pub fn vcycle(&self, a0: &CsrMatrix, r: &[f64], z: &mut [f64]) {
        self.cycle(0, a0, r, z);
    }

    fn cycle(&self, l: usize, a0: &CsrMatrix, b: &[f64], x: &mut [f64]) {
        if l == self.levels.len() {
            x.copy_from_slice(b);
            if self.coarse.apply_inverse(x).is_err() {
                // Cannot happen after a successful factorisation; PCG's f64 check would catch it.
                x.iter_mut().for_each(|v| *v = f64::NAN);
            }
            return;
        }
        let (a, inv_diag) = if l == 0 {
            (a0, &self.fine_inv_diag)
        } else {
            (&*self.levels[l - 1].a, &self.levels[l - 1].inv_diag)
        };
        let bounds = &self.bounds[l];
        x.iter_mut().for_each(|v| *v = 0.0);
        for &s in &self.options.pre_smoothing {
            gauss_seidel(a, inv_diag, b, x, s, bounds);
        }
        // Residual, restricted by P^T.
        let mut res = vec![0.0; b.len()];
        a.mul_vec_into(x, &mut res);
        res.iter_mut().zip(b).for_each(|(r, bi)| *r = bi - *r);
        let p = &self.levels[l].p;
        let rc = restrict(p, bounds, &res);
        let mut xc = vec![0.0; p.ncols()];
        self.cycle(l + 1, a0, &rc, &mut xc);
        // W-cycle: further corrections of the coarse problem (the coarsest is solved exactly).
        if l + 1 < self.levels.len() && l >= self.options.single_visit_levels {
            let ac = &self.levels[l].a;
            for _ in 1..self.options.coarse_cycles.max(1) {
                let mut rr = vec![0.0; rc.len()];
                ac.residual_into(&xc, &rc, &mut rr);
                let mut d = vec![0.0; rc.len()];
                self.cycle(l + 1, a0, &rr, &mut d);
                xc.iter_mut().zip(&d).for_each(|(x, e)| *x += e);
            }
        }
        for_blocks(bounds, x, |start, xs| {
            for (li, xi) in xs.iter_mut().enumerate() {
                *xi += p.row(start + li).map(|(j, w)| w * xc[j]).sum::<f64>();
            }
        });
        for &s in self.options.pre_smoothing.iter().rev() {
            gauss_seidel(a, inv_diag, b, x, s.adjoint(), bounds);
        }
    }

    /// The V-cycle as a [`Preconditioner`] for `a0`.
    pub fn preconditioner<'a>(&'a self, a0: &'a CsrMatrix) -> MultigridPreconditioner<'a> {
        MultigridPreconditioner { mg: self, a0 }
    }
}

/// [`GridMultigrid::vcycle`] for a fixed finest operator, as a PCG [`Preconditioner`]
/// (name `multigrid`).
#[derive(Debug, Clone, Copy)]
pub struct MultigridPreconditioner<'a> {
    mg: &'a GridMultigrid,
    a0: &'a CsrMatrix,
}

impl Preconditioner for MultigridPreconditioner<'_> {
    fn name(&self) -> &str {
        "multigrid"
    }
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        self.mg.vcycle(self.a0, r, z);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::energy::{Discretization, Energy};
    use crate::grid::{disk_two_holes, GridDomain};
    use crate::solver::{dot, pcg, relative_residual};

    fn smoothing_system(g: &GridDomain, energy: Energy, alpha: f64) -> (CsrMatrix, Vec<f64>) {
        let q = g.energy_matrix(energy).expect("Q");
        let m = CsrMatrix::from_diagonal(&g.mass_diagonal());
        let a = q.add_scaled(alpha, &m, 1.0 - alpha).expect("A");
        let b = g
            .positions()
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let noise = ((i * 2_654_435_761) % 1000) as f64 / 1000.0 - 0.5;
                (1.0 - alpha) * g.spacing().powi(2) * ((6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.3 * noise)
            })
            .collect();
        (a, b)
    }

    /// The prolongation assembled row by row equals its assembly from triplets (each fine node's
    /// tensor weights, columns renumbered to the coarse nodes reached) bit for bit, for both
    /// weights, on a masked grid with odd and even sizes (the edge fallbacks).
    #[test]
    fn prolongation_rows_equal_the_triplet_assembly() {
        for n in [37, 48] {
            let g = disk_two_holes(n);
            let nodes = g.nodes();
            for kind in [Prolongation::Cubic, Prolongation::Linear] {
                let (p, (cr, cc), coarse) = prolongation(n, n, nodes, kind).expect("P");
                let index: std::collections::HashMap<(usize, usize), usize> =
                    coarse.iter().enumerate().map(|(i, &rc)| (rc, i)).collect();
                let (mut wr, mut wc, mut t) = (Vec::new(), Vec::new(), Vec::new());
                for (k, &(r, c)) in nodes.iter().enumerate() {
                    weights_1d(r, cr, kind, &mut wr);
                    weights_1d(c, cc, kind, &mut wc);
                    for &(ci, a) in &wr {
                        for &(cj, b) in &wc {
                            t.push((k, index[&(ci, cj)], a * b));
                        }
                    }
                }
                let want = CsrMatrix::from_triplets(nodes.len(), coarse.len(), &t).expect("triplets");
                assert_eq!(p, want, "{n} {kind:?}");
                assert!(coarse.windows(2).all(|w| w[0] < w[1]));
            }
        }
    }

    fn iterations(n: usize, kind: Prolongation) -> usize {
        iterations_with(
            n,
            &MultigridOptions {
                prolongation: kind,
                ..Default::default()
            },
        )
    }

    fn iterations_with(n: usize, opts: &MultigridOptions) -> usize {
        let g = disk_two_holes(n);
        let (a, b) = smoothing_system(&g, Energy::Hessian, 1e-3);
        let mg = GridMultigrid::new(n, n, g.nodes(), &a, opts).expect("hierarchy");
        let mut x = vec![0.0; a.nrows()];
        let info = pcg(&a, &mg.preconditioner(&a), &b, &mut x, 1e-8, 500, &mut |_| true).expect("converges");
        assert!(relative_residual(&a, &x, &b) <= 1e-8);
        info.iterations
    }

    #[test]
    fn cubic_iterations_stay_flat_linear_do_not() {
        let c64 = iterations(64, Prolongation::Cubic);
        let c128 = iterations(128, Prolongation::Cubic);
        let l128 = iterations(128, Prolongation::Linear);
        eprintln!("cubic 64: {c64}, cubic 128: {c128}, linear 128: {l128}");
        // Measured: cubic 11 and 11, linear 26 at 128^2 (one symmetric Gauss-Seidel sweep, W below
        // level 1; the V-cycle: cubic 13 and 19, linear 32).
        assert!(c64 <= 16 && c128 <= 22, "cubic iterations {c64}, {c128}");
        assert!(c128 <= c64 + 8, "cubic iterations grow: {c64} -> {c128}");
        assert!(l128 > c128 + 8, "linear {l128} vs cubic {c128}");
    }

    /// Block Jacobi between the smoothing blocks costs (almost) no iterations: 128^2 (9,768
    /// unknowns) splits level 0 into 4 blocks.
    #[test]
    fn smoothing_blocks_keep_the_iterations() {
        let g = disk_two_holes(128);
        let (a, _) = smoothing_system(&g, Energy::Hessian, 1e-3);
        let mg = GridMultigrid::new(128, 128, g.nodes(), &a, &MultigridOptions::default()).expect("hierarchy");
        assert_eq!(mg.bounds[0].len() - 1, 4, "blocks of level 0");
        let blocked = iterations_with(128, &MultigridOptions::default());
        let plain = iterations_with(
            128,
            &MultigridOptions {
                smoothing_blocks: 1,
                ..Default::default()
            },
        );
        eprintln!("128^2: {blocked} iterations in blocks, {plain} with plain Gauss-Seidel");
        assert!(blocked <= plain + 1, "blocks {blocked} vs plain {plain}");
    }

    /// Domains that fill the grid (a PNG without alpha is the full rectangle), here with an
    /// even number of rows: `P` keeps constants up to the edge, and with the margin of coarse
    /// nodes the cubic cycle converges as on the disk.
    #[test]
    fn full_even_rectangle_keeps_constants_and_converges() {
        for kind in [Prolongation::Cubic, Prolongation::Linear] {
            let (rows, cols) = (64, 50);
            let g = GridDomain::new(rows, cols, 1.0 / 63.0, vec![true; rows * cols]).expect("domain");
            let (a, b) = smoothing_system(&g, Energy::Hessian, 1e-3);
            let opts = MultigridOptions {
                prolongation: kind,
                ..Default::default()
            };
            let mg = GridMultigrid::new(rows, cols, g.nodes(), &a, &opts).expect("hierarchy");
            for p in mg.prolongations() {
                for i in 0..p.nrows() {
                    let sum: f64 = p.row(i).map(|(_, w)| w).sum();
                    assert!((sum - 1.0).abs() < 1e-14, "{kind:?}: row {i} of P sums to {sum}");
                }
            }
            let mut x = vec![0.0; a.nrows()];
            let info = pcg(&a, &mg.preconditioner(&a), &b, &mut x, 1e-8, 200, &mut |_| true).expect("converges");
            // Measured: cubic 8 iterations (34 without the margin of the coarse grids, 68 with
            // the edge weight 1/2); linear transfer is too low an order for `hessian` (39).
            if kind == Prolongation::Cubic {
                assert!(info.iterations <= 14, "{kind:?}: {} iterations", info.iterations);
            }
        }
    }

    /// The smoothing diagonal of every level of a `hessian` hierarchy whose first two levels are
    /// split into blocks makes `2 D~ - D - A_between` strictly diagonally dominant (so positive
    /// definite: the block smoother converges), and changes only rows coupled across blocks.
    #[test]
    fn block_smoothing_diagonal_keeps_the_smoother_convergent() {
        let g = disk_two_holes(256);
        let (a, _) = smoothing_system(&g, Energy::Hessian, 1e-3);
        let mg = GridMultigrid::new(256, 256, g.nodes(), &a, &MultigridOptions::default()).expect("hierarchy");
        let ops: Vec<&CsrMatrix> = std::iter::once(&a).chain(mg.levels.iter().map(|l| &*l.a)).collect();
        let mut split = 0;
        for (l, (op, bounds)) in ops.iter().zip(&mg.bounds).enumerate() {
            let inv = if l == 0 {
                &mg.fine_inv_diag
            } else {
                &mg.levels[l - 1].inv_diag
            };
            split += usize::from(bounds.len() > 2);
            let mut changed = 0;
            for w in bounds.windows(2) {
                for (i, &inv_i) in (w[0]..w[1]).zip(&inv[w[0]..w[1]]) {
                    let across: f64 = op
                        .row(i)
                        .filter(|&(j, _)| j < w[0] || j >= w[1])
                        .map(|(_, v)| v.abs())
                        .sum();
                    let (d, dt) = (op.get(i, i), 1.0 / inv_i);
                    assert!(2.0 * dt - d > across, "level {l} row {i}: {dt} {d} {across}");
                    if inv_i != 1.0 / d {
                        assert!(across >= d, "level {l} row {i} raised: {across} < {d}");
                        changed += 1;
                    }
                }
            }
            eprintln!(
                "level {l}: {} rows, {} blocks, {changed} diagonals raised",
                op.nrows(),
                bounds.len() - 1
            );
        }
        assert!(split >= 2, "only {split} levels in blocks");
    }

    /// Symmetric and positive with one smoothing block per level (40^2) and with several on
    /// the finest (112^2: block Jacobi between blocks keeps the sweep pair adjoint).
    #[test]
    fn vcycle_is_symmetric_and_positive() {
        for (n, blocks) in [(40, 1), (112, 3)] {
            vcycle_symmetric_positive(n, blocks);
        }
    }

    fn vcycle_symmetric_positive(size: usize, blocks: usize) {
        let g = disk_two_holes(size);
        let (a, _) = smoothing_system(&g, Energy::Laplacian, 1e-2);
        let opts = MultigridOptions {
            coarsest_size: 30,
            ..Default::default()
        };
        let mg = GridMultigrid::new(size, size, g.nodes(), &a, &opts).expect("hierarchy");
        assert!(mg.num_levels() >= 3);
        assert_eq!(mg.bounds[0].len() - 1, blocks, "blocks of level 0");
        let n = a.nrows();
        let x: Vec<f64> = (0..n).map(|i| ((i * 7919) % 101) as f64 - 50.0).collect();
        let y: Vec<f64> = (0..n).map(|i| ((i * 104_729) % 97) as f64 - 48.0).collect();
        let (mut bx, mut by) = (vec![0.0; n], vec![0.0; n]);
        mg.vcycle(&a, &x, &mut bx);
        mg.vcycle(&a, &y, &mut by);
        let (s1, s2) = (dot(&y, &bx), dot(&x, &by));
        assert!((s1 - s2).abs() <= 1e-10 * s1.abs().max(s2.abs()), "{s1} vs {s2}");
        assert!(dot(&x, &bx) > 0.0);
    }

    #[test]
    fn weights_rebuild_equals_fresh_build() {
        let g = disk_two_holes(48);
        let q = g.energy_matrix(Energy::Hessian).expect("Q");
        let m = CsrMatrix::from_diagonal(&g.mass_diagonal());
        let a = q.add_scaled(1.0, &m, 0.0).expect("pattern");
        let qv = a.values().to_vec();
        let h2 = g.spacing() * g.spacing();
        let mv: Vec<f64> = (0..a.nrows())
            .flat_map(|i| a.row(i).map(move |(j, _)| if i == j { h2 } else { 0.0 }))
            .collect();
        let opts = MultigridOptions {
            coarsest_size: 50,
            ..Default::default()
        };
        let set = |w: [f64; 2]| {
            let mut s = a.clone();
            for ((v, q), m) in s.values_mut().iter_mut().zip(&qv).zip(&mv) {
                *v = w[0] * q + w[1] * m;
            }
            s
        };
        let a1 = set([1e-2, 0.99]);
        let mut mg = GridMultigrid::with_components(48, 48, g.nodes(), &a1, &[&qv, &mv], &opts).expect("mg");
        let a2 = set([1e-4, 1.0 - 1e-4]);
        mg.set_weights(&a2, &[1e-4, 1.0 - 1e-4]).expect("rebuild");
        let fresh = GridMultigrid::new(48, 48, g.nodes(), &a2, &opts).expect("fresh");
        let mut general = GridMultigrid::new(48, 48, g.nodes(), &a1, &opts).expect("general");
        general.rebuild(&a2).expect("rebuild");
        for ((x, y), z) in mg
            .coarse_operators()
            .zip(fresh.coarse_operators())
            .zip(general.coarse_operators())
        {
            let scale = y.frobenius_norm();
            assert!(x.frobenius_distance(y).expect("same shape") <= 1e-12 * scale);
            assert!(z.frobenius_distance(y).expect("same shape") <= 1e-12 * scale);
        }
    }

    #[test]
    fn prolongation_reproduces_cubics_in_the_interior() {
        // On a full grid, P applied to coarse samples of a cubic reproduces it where the 4-point
        // stencil fits in both directions.
        let (rows, cols) = (17, 15);
        let nodes: Vec<(usize, usize)> = (0..rows).flat_map(|r| (0..cols).map(move |c| (r, c))).collect();
        let (p, (cr, cc), coarse) = prolongation(rows, cols, &nodes, Prolongation::Cubic).expect("P");
        assert_eq!((cr, cc), (9, 8));
        assert_eq!(coarse.len(), cr * cc);
        let f = |r: f64, c: f64| r * r * r - 2.0 * c * c * c + r * c * c + 3.0;
        let xc: Vec<f64> = coarse.iter().map(|&(r, c)| f(2.0 * r as f64, 2.0 * c as f64)).collect();
        let xf = p.mul_vec(&xc);
        for (k, &(r, c)) in nodes.iter().enumerate() {
            let fits = |i: usize, n: usize| i % 2 == 0 || (i >= 3 && i / 2 + 2 < n);
            if fits(r, cr) && fits(c, cc) {
                assert!((xf[k] - f(r as f64, c as f64)).abs() < 1e-9, "node ({r}, {c})");
            }
        }
        // Constants are reproduced everywhere except at the last odd column (single coarse node).
        let ones = p.mul_vec(&vec![1.0; coarse.len()]);
        for (k, &(r, c)) in nodes.iter().enumerate() {
            let edge = (c % 2 == 1 && c / 2 + 1 >= cc) || (r % 2 == 1 && r / 2 + 1 >= cr);
            if !edge {
                assert!((ones[k] - 1.0).abs() < 1e-12);
            }
        }
    }
}
