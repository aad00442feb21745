//! The block form of a grid level: a padded layout in which four consecutive nodes of a grid row
//! share one aligned `vec4`, and the level's interior stencil applied to such blocks with
//! uniform coefficients (`shaders/mg_block.wgsl`).
//!
//! # Why
//! The CSR and stencil-form kernels ([`crate::stencil`]) work one row per invocation and load
//! each non-zero's value and neighbour by its own index. Software adapters (lavapipe) run such
//! loads one lane at a time; measured there on a 1024^2 grid with a 25-point stencil (f32, a
//! one-off program): CSR 15 ns per non-zero, per-node coefficients 12.6 ns, per-node
//! coefficients with aligned `vec4` loads 5.3 ns, uniform coefficients with aligned `vec4` loads
//! 2.0 ns. Away from the domain's boundary every row of a grid level is the same stencil (bit for
//! bit; [`crate::stencil`]), so that last form covers most rows. On GPUs it is the usual
//! stencil layout too: coalesced `vec4` loads, no index or value traffic for interior rows.
//!
//! # Layout
//! [`PaddedLevel`]: the node `(r, c)` of a level's `rows x cols` grid sits at
//! `r * width + c + 4`, `width` a multiple of 4 of at least `cols + 8`, so a block (padded
//! indices `4k .. 4k + 3`) and the `vec4`s two either side of it lie in the same padded row for
//! every block of nodes whose stencils (radius at most 5: the 13-point fine operators have
//! radius 2, the first Galerkin level of cubic prolongation 4, the levels below it 5) fit the
//! grid. Positions that are not nodes hold zeros, which every kernel keeps (their rows are
//! empty and never listed).
//!
//! # Form
//! [`BlockForm::detect`] takes a level operator and the layout, finds its most common row
//! (padded offsets and values, bit for bit) and lists the blocks whose four rows all equal it
//! (the regular blocks, in runs of up to four consecutive blocks per invocation) and every other
//! row (the irregular rows). The other blocks with a node whose rows all lie within the 11 x 11
//! window are window blocks (`shaders/mg_window.wgsl`: per-block coefficients, one vec4 per
//! column for the block's four rows, [`BlockForm::window_coefficients`]) where that takes fewer
//! loads than CSR (the Galerkin levels' 49- to 121-point boundary rows, not the fine level's
//! 13-point ones); the remaining rows go to the row kernel in CSR with a row list
//! ([`BlockForm::irregular_matrix`]). [`BlockForm::spmv`] is the CPU twin: it sums each row in
//! the order of its CSR columns, as both block kernels do, so its products equal the CSR ones
//! bit for bit (for finite `x`: the kernels also add the window's zero coefficients times `x`,
//! which leaves a finite sum's value as it is).
//!
//! [`TransferForm`] does the same for the transfers between two padded levels: the blocks of
//! four output rows whose rows of `P` (or `P^T`) are the interior cubic tensor stencil (or the
//! linear one, [`TransferWeights`]) run `shaders/mg_transfer.wgsl` without indices or values.
//!
//! On software adapters the regular blocks run in tiles of two grid rows per invocation
//! ([`BlockForm::tiled`], `shaders/mg_block2.wgsl`), which load each padded row once for both.

use crate::layout::{MG_BLOCK_COEFS, MG_BLOCK_HEADER, MG_WINDOW_BYTES};
use crate::shaders::Real;
use glatt_core::gmg::LevelGrid;
use glatt_core::CsrMatrix;
use std::collections::HashMap;
use std::sync::Arc;

/// Columns of halo left of each padded row (and at least as many right of it).
const HALO: usize = 4;

/// The largest stencil radius (rows and columns) of a regular row.
pub const MAX_RADIUS: usize = 5;

/// Coefficients per stencil row of the table.
const SPAN: usize = 2 * MAX_RADIUS + 1;

/// A level's padded layout (module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PaddedLevel {
    width: usize,
    len: usize,
    /// Padded index of each unknown.
    map: Vec<u32>,
}

impl PaddedLevel {
    /// The layout of `grid`; `None` where its nodes are not row-major ascending inside the grid
    /// or the padded length passes `u32`.
    pub fn new(grid: &LevelGrid) -> Option<Self> {
        let width = (grid.cols + 2 * HALO).div_ceil(4) * 4;
        let len = grid.rows.checked_mul(width)?;
        if len > u32::MAX as usize {
            return None;
        }
        let mut map = Vec::with_capacity(grid.nodes.len());
        for &(r, c) in &grid.nodes {
            let (r, c) = (r as usize, c as usize);
            if r >= grid.rows || c >= grid.cols {
                return None;
            }
            let p = r * width + c + HALO;
            if map.last().is_some_and(|&q| q as usize >= p) {
                return None;
            }
            map.push(p as u32);
        }
        Some(Self { width, len, map })
    }

    /// Length of the padded vectors (a multiple of 4).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the layout has no positions.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Padded row width (a multiple of 4).
    pub fn width(&self) -> usize {
        self.width
    }

    /// The padded index of each unknown.
    pub fn map(&self) -> &[u32] {
        &self.map
    }

    /// `v` (one value per unknown) in the padded layout, zeros elsewhere.
    pub fn embed(&self, v: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.len];
        for (&p, &x) in self.map.iter().zip(v) {
            out[p as usize] = x;
        }
        out
    }

    /// The unknowns' values of a padded vector.
    pub fn extract(&self, v: &[f64]) -> Vec<f64> {
        self.map
            .iter()
            .map(|&p| v.get(p as usize).copied().unwrap_or(0.0))
            .collect()
    }
}

/// `m` with its rows moved to `rows`' padded indices and its columns to `cols`' (`None`: kept),
/// empty rows elsewhere; the values keep their order. Errors when `m` does not match the layouts.
pub fn reindex(
    m: &CsrMatrix,
    rows: Option<&PaddedLevel>,
    cols: Option<&PaddedLevel>,
) -> Result<CsrMatrix, glatt_core::GlattError> {
    let (nrows, ncols, row_ptr, col_idx) = reindex_pattern(m, rows, cols)?;
    CsrMatrix::from_csr(nrows, ncols, row_ptr, col_idx, m.values().to_vec()).map_err(|_| layout_mismatch(m))
}

/// The error of a matrix that does not match the level layouts it is re-indexed to.
fn layout_mismatch(m: &CsrMatrix) -> glatt_core::GlattError {
    glatt_core::GlattError::InvalidInput(format!(
        "block layout: a {}x{} matrix does not match the level layouts",
        m.nrows(),
        m.ncols()
    ))
}

/// The shape, row pointers and columns of [`reindex`]'s matrix, whose values are `m`'s in
/// their order.
pub fn reindex_pattern(
    m: &CsrMatrix,
    rows: Option<&PaddedLevel>,
    cols: Option<&PaddedLevel>,
) -> Result<(usize, usize, Vec<usize>, Vec<u32>), glatt_core::GlattError> {
    if rows.is_some_and(|r| r.map.len() != m.nrows()) || cols.is_some_and(|c| c.map.len() != m.ncols()) {
        return Err(layout_mismatch(m));
    }
    let nrows = rows.map_or(m.nrows(), PaddedLevel::len);
    let ncols = cols.map_or(m.ncols(), PaddedLevel::len);
    let col_idx: Vec<u32> = match cols {
        Some(c) => m.col_idx().iter().map(|&j| c.map[j as usize]).collect(),
        None => m.col_idx().to_vec(),
    };
    let row_ptr = match rows {
        None => m.row_ptr().to_vec(),
        Some(r) => {
            let mut counts = vec![0usize; nrows + 1];
            for (i, &p) in r.map.iter().enumerate() {
                counts[p as usize + 1] = m.row_ptr()[i + 1] - m.row_ptr()[i];
            }
            for i in 0..nrows {
                counts[i + 1] += counts[i];
            }
            counts
        }
    };
    // Padded indices ascend with the unknowns' ([`PaddedLevel::new`]), so the rows keep their
    // order and the values theirs.
    Ok((nrows, ncols, row_ptr, col_idx))
}

/// A level operator's block form (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct BlockForm {
    /// Block numbers `k` (padded rows `4k .. 4k + 3`) of the regular blocks, ascending.
    blocks: Arc<[u32]>,
    /// The kernel's runs: `k | mask << 28`, the regular blocks among `k .. k + 3` by bit;
    /// `tile_rows` of them per invocation ([`BlockForm::tiled`]).
    runs: Arc<[u32]>,
    /// Grid rows per invocation of the block kernel (1 to [`MAX_TILE_ROWS`]).
    tile_rows: usize,
    /// The window blocks (`mg_window.wgsl`): `k | lanes << 28`, the other blocks with a node
    /// all of whose rows lie within the 11 x 11 window, `lanes` their nodes by bit.
    windows: Arc<[u32]>,
    /// The window blocks' unknowns, ascending.
    window_unknowns: Arc<[u32]>,
    /// The window blocks' stencil radius in grid rows (at most 5) and per window row (`2
    /// window_radius + 1`) the kernel's load mask (as [`BlockForm::row_masks`]).
    window_radius: usize,
    window_masks: Arc<[u32]>,
    /// Padded indices of the remaining rows of unknowns (for the row kernel), ascending.
    rows: Arc<[u32]>,
    /// The same rows' unknowns (rows of the level operator).
    row_unknowns: Arc<[u32]>,
    /// `coef[11 d + e + 5]`: the stencil's value `d - radius` rows below and `e` columns right.
    coef: [f64; MG_BLOCK_COEFS],
    radius: usize,
    width: usize,
    /// A regular row (an unknown), whose values the stencil holds.
    representative: usize,
    /// Its padded position.
    map_position: usize,
}

/// A padded offset `d width + e` (`|e| <= 5`, `width >= 20`) as `(d, e)`.
fn split_offset(o: i64, width: usize) -> (i64, i64) {
    let w = width as i64;
    let d = (o + MAX_RADIUS as i64).div_euclid(w);
    let d = if (o - d * w).abs() > MAX_RADIUS as i64 {
        d + 1
    } else {
        d
    };
    (d, o - d * w)
}

/// The kernels' load mask of a stencil row from its 11 coefficients' presence: bit 0 a value
/// left of the centre column, bit 1 right of it, bit 2 five columns left, bit 3 five right, bit
/// 4 any.
fn load_mask(present: &[bool]) -> u32 {
    let any = |r: std::ops::Range<usize>| present[r].iter().any(|&c| c);
    let left5 = any(0..1);
    let right5 = any(SPAN - 1..SPAN);
    u32::from(any(0..MAX_RADIUS) || left5)
        | u32::from(any(MAX_RADIUS + 1..SPAN) || right5) << 1
        | u32::from(left5) << 2
        | u32::from(right5) << 3
        | u32::from(any(0..SPAN)) << 4
}

/// The WGSL expression of `x` at column offset `o` (`-5 ..= 5`) from block `l` (`0..4`) of a
/// run, for its four lanes, from a padded row `row` as `x_row` loads it (`row.a`, `row.p`, the
/// run's `row.q.v0 .. v3`, `row.n`, `row.z`): the vec4 itself where the offset is a multiple of
/// four, else the four components that `add_row` in `shared/mg_block.wgsl` gathers.
fn shifted_x(l: usize, o: isize) -> String {
    let name = |v: isize| match v {
        -2 => "row.a".to_string(),
        -1 => "row.p".to_string(),
        4 => "row.n".to_string(),
        5 => "row.z".to_string(),
        v => format!("row.q.v{v}"),
    };
    let first = 4 * l as isize + o;
    if first.rem_euclid(4) == 0 {
        return name(first.div_euclid(4));
    }
    let lanes: Vec<String> = (0..4)
        .map(|j| {
            let p = first + j;
            format!(
                "{}.{}",
                name(p.div_euclid(4)),
                ["x", "y", "z", "w"][p.rem_euclid(4) as usize]
            )
        })
        .collect();
    format!("vec4<real>({})", lanes.join(", "))
}

/// The vec4 loads of `mg_window.wgsl` for one window row of load mask `m`: x and coefficients.
fn window_row_loads(m: u32) -> usize {
    if m & 16 == 0 {
        return 0;
    }
    let bit = |b: u32| usize::from(m & b != 0);
    2 + bit(1) * (5 + bit(4) * 2) + bit(2) * (5 + bit(8) * 2)
}

/// FNV-1a of row `i`'s padded offsets (relative to its own position) and value bits;
/// collisions only cost a failed comparison.
fn row_hash(a: &CsrMatrix, map: &[u32], i: usize) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let p = i64::from(map[i]);
    for (j, v) in a.row(i) {
        for w in [(i64::from(map[j]) - p) as u64, v.to_bits()] {
            h ^= w;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// Whether rows `i` and `k` of `a` have the same padded offsets and values, bit for bit.
fn same_row(a: &CsrMatrix, map: &[u32], i: usize, k: usize) -> bool {
    let (rp, ci, v) = (a.row_ptr(), a.col_idx(), a.values());
    let (si, sk) = (rp[i]..rp[i + 1], rp[k]..rp[k + 1]);
    let (pi, pk) = (i64::from(map[i]), i64::from(map[k]));
    si.len() == sk.len()
        && si.zip(sk).all(|(s, t)| {
            i64::from(map[ci[s] as usize]) - pi == i64::from(map[ci[t] as usize]) - pk
                && v[s].to_bits() == v[t].to_bits()
        })
}

/// Rows `unknowns` of `m` at the padded positions `positions` (ascending) of `out`, their columns
/// in `inp`'s layout, every other row empty.
fn rows_in_layout(
    m: &CsrMatrix,
    unknowns: &[u32],
    positions: &[u32],
    out: &PaddedLevel,
    inp: &PaddedLevel,
) -> Result<CsrMatrix, glatt_core::GlattError> {
    let mut row_ptr = vec![0usize; out.len + 1];
    let nnz: usize = unknowns.iter().map(|&i| m.row(i as usize).count()).sum();
    let (mut cols, mut vals) = (Vec::with_capacity(nnz), Vec::with_capacity(nnz));
    let mut next = 0;
    for (&i, &p) in unknowns.iter().zip(positions) {
        row_ptr[next + 1..=p as usize].fill(cols.len());
        for (j, v) in m.row(i as usize) {
            cols.push(inp.map[j]);
            vals.push(v);
        }
        row_ptr[p as usize + 1] = cols.len();
        next = p as usize + 1;
    }
    row_ptr[next + 1..].fill(cols.len());
    CsrMatrix::from_csr(out.len, inp.len, row_ptr, cols, vals)
}

/// The most grid rows per invocation of the block kernels ([`BlockForm::tiled`]: 1 for
/// `mg_block.wgsl`, 2 for `mg_block2.wgsl`).
pub const MAX_TILE_ROWS: usize = 2;

/// Runs of up to four consecutive blocks of `blocks` (ascending), each from its first block:
/// `k | mask << 28`.
fn single_runs(blocks: &[u32]) -> Vec<u32> {
    let mut runs = Vec::new();
    let mut i = 0;
    while i < blocks.len() {
        let k = blocks[i];
        let mut mask = 0u32;
        while i < blocks.len() && blocks[i] < k + 4 {
            mask |= 1 << (blocks[i] - k);
            i += 1;
        }
        runs.push(k | mask << 28);
    }
    runs
}

/// Tiles of `rows` padded rows and four columns of blocks, both aligned, in row-major order:
/// `rows` runs each (`k + h width4 | mask_h << 28`); `None` when a run's block number passes
/// 28 bits.
fn tile_runs(blocks: &[u32], width4: usize, rows: usize) -> Option<Vec<u32>> {
    let mut tiles: std::collections::BTreeMap<(usize, usize), [u32; MAX_TILE_ROWS]> = Default::default();
    for &k in blocks {
        let (r, c) = (k as usize / width4, k as usize % width4);
        tiles.entry((r / rows, c / 4)).or_default()[r % rows] |= 1 << (c % 4);
    }
    let mut runs = Vec::with_capacity(tiles.len() * rows);
    for ((tr, tc), masks) in tiles {
        for (h, &mask) in masks.iter().enumerate().take(rows) {
            let k = (tr * rows + h) * width4 + 4 * tc;
            if k >= 1 << 28 {
                return None;
            }
            runs.push(k as u32 | mask << 28);
        }
    }
    Some(runs)
}

/// Bytes of `struct MgBlock` composed with `real`.
pub fn uniform_len(real: Real) -> usize {
    MG_BLOCK_HEADER + 4 * real.size() * (1 + MG_BLOCK_COEFS)
}

impl BlockForm {
    /// The block form of the level operator `a` (square, one row per unknown of `level`) in
    /// `level`'s layout: `None` when its most common row is not a stencil of radius at most
    /// [`MAX_RADIUS`] with a positive diagonal, or its regular blocks hold fewer than a quarter
    /// of the rows.
    pub fn detect(a: &CsrMatrix, level: &PaddedLevel) -> Option<Self> {
        if a.nrows() != level.map.len() || a.ncols() != level.map.len() || level.map.is_empty() {
            return None;
        }
        let mut counts: HashMap<u64, (usize, usize)> = HashMap::new();
        for i in 0..a.nrows() {
            let e = counts.entry(row_hash(a, &level.map, i)).or_insert((0, i));
            e.0 += 1;
        }
        let (_, representative) = counts.into_values().max_by_key(|&(n, i)| (n, std::cmp::Reverse(i)))?;
        Self::build(a, level, representative)
    }

    /// The form of `a` (new values on the pattern this form was detected on) with the same
    /// regular blocks; `None` when one of them no longer equals the representative row.
    pub fn with_values(&self, a: &CsrMatrix, level: &PaddedLevel) -> Option<Self> {
        if a.nrows() != level.map.len() || a.ncols() != level.map.len() {
            return None;
        }
        let form = Self::build(a, level, self.representative)?;
        (form.blocks == self.blocks && form.rows == self.rows && form.windows == self.windows).then_some(form)
    }

    fn build(a: &CsrMatrix, level: &PaddedLevel, representative: usize) -> Option<Self> {
        let (width, map) = (level.width, level.map.as_slice());
        let len = level.len;
        // Offsets `d width + e` with |e| <= 5 decompose uniquely.
        if width < 4 * MAX_RADIUS {
            return None;
        }
        let mut coef = [0.0; MG_BLOCK_COEFS];
        let rep = representative;
        let p = i64::from(*map.get(rep)?);
        let entries: Vec<(i64, i64, f64)> = a
            .row(rep)
            .map(|(j, v)| {
                let (d, e) = split_offset(i64::from(map[j]) - p, width);
                (d, e, v)
            })
            .collect();
        let radius = entries.iter().map(|e| e.0.unsigned_abs() as usize).max()?;
        if radius > MAX_RADIUS || entries.iter().any(|e| e.1.unsigned_abs() as usize > MAX_RADIUS) {
            return None;
        }
        let mut diag = 0.0;
        for &(d, e, v) in &entries {
            let k = SPAN * (d + radius as i64) as usize + (e + MAX_RADIUS as i64) as usize;
            coef[k] = v;
            if d == 0 && e == 0 {
                diag = v;
            }
        }
        if !(diag > 0.0 && diag.is_finite()) {
            return None;
        }
        let mut regular = vec![false; len];
        for (i, &q) in map.iter().enumerate() {
            regular[q as usize] = same_row(a, map, rep, i);
        }
        // The kernel's loads reach `radius` padded rows and two vec4s beyond a block, and a run
        // starting at block k loads up to block k + 5 (for the rest of the run): every listed
        // block keeps all of them inside the layout.
        let (reach, n4) = (radius * width / 4 + 2, len / 4);
        let blocks: Vec<u32> = (reach..n4.saturating_sub(reach + 3))
            .filter(|&k| regular[4 * k..4 * k + 4].iter().all(|&r| r))
            .map(|k| k as u32)
            .collect();
        if blocks.len() * 16 < map.len() {
            return None;
        }
        let mut in_block = vec![false; len];
        for &k in &blocks {
            in_block[4 * k as usize..4 * k as usize + 4].fill(true);
        }
        // The other blocks with a node: window blocks where every node's row lies within the
        // 11 x 11 window, else their rows go to the row kernel.
        let n4 = len.div_ceil(4);
        let mut lanes = vec![0u32; n4];
        let mut fits = vec![true; n4];
        for (i, &q) in map.iter().enumerate() {
            let q = q as usize;
            if in_block[q] {
                continue;
            }
            lanes[q / 4] |= 1 << (q % 4);
            fits[q / 4] &= a.row(i).all(|(j, _)| {
                let (d, e) = split_offset(i64::from(map[j]) - q as i64, width);
                d.unsigned_abs() as usize <= MAX_RADIUS && e.unsigned_abs() as usize <= MAX_RADIUS
            });
        }
        // Block numbers past 28 bits: no window blocks (their rows go to the row kernel).
        let windows: Vec<u32> = (0..n4.min(1 << 28))
            .filter(|&k| lanes[k] != 0 && fits[k])
            .map(|k| k as u32 | lanes[k] << 28)
            .collect();
        let in_window = |q: u32| (q as usize / 4) < 1 << 28 && lanes[q as usize / 4] != 0 && fits[q as usize / 4];
        let (window_unknowns, row_unknowns): (Vec<u32>, Vec<u32>) = (0..map.len() as u32)
            .filter(|&i| !in_block[map[i as usize] as usize])
            .partition(|&i| in_window(map[i as usize]));
        // The window rows' radius in grid rows, and per window row the columns any window row
        // has a value in.
        let offsets = |i: u32| {
            let q = i64::from(map[i as usize]);
            a.row(i as usize)
                .map(move |(j, _)| split_offset(i64::from(map[j]) - q, width))
        };
        let window_radius = window_unknowns
            .iter()
            .flat_map(|&i| offsets(i))
            .map(|(d, _)| d.unsigned_abs() as usize)
            .max()
            .unwrap_or(0);
        let mut present = vec![[false; SPAN]; 2 * window_radius + 1];
        for (d, e) in window_unknowns.iter().flat_map(|&i| offsets(i)) {
            present[(d + window_radius as i64) as usize][(e + MAX_RADIUS as i64) as usize] = true;
        }
        let window_masks: Vec<u32> = present.iter().map(|r| load_mask(r)).collect();
        // The window kernel pays off where its loads (per block and window row the vec4s of x
        // and coefficients its mask reaches; a vec4 costs about four scalars on lavapipe) stay
        // below the row kernel's (an index, a value and x per non-zero): the Galerkin levels'
        // 49-121-point rows, not the 13-point fine rows (measured at 1024^2, lavapipe: level 0's
        // boundary band 3.2 ms per step in window blocks, 2.2 ms in CSR; levels 1 and 2 4.6-5.4
        // and 4.3-4.9 ms, 7.8 and 6.9 ms in CSR).
        let vec4_loads: usize = window_masks.iter().map(|&m| window_row_loads(m)).sum();
        let csr_loads: usize = window_unknowns.iter().map(|&i| 3 * a.row(i as usize).count()).sum();
        let windows_pay = 4 * vec4_loads * windows.len() < csr_loads;
        let rows: Vec<u32> = row_unknowns.iter().map(|&i| map[i as usize]).collect();
        if blocks.last().is_some_and(|&k| k >= 1 << 28) {
            return None;
        }
        let runs = single_runs(&blocks);
        let form = Self {
            blocks: blocks.into(),
            runs: runs.into(),
            tile_rows: 1,
            windows: windows.into(),
            window_unknowns: window_unknowns.into(),
            window_radius,
            window_masks: window_masks.into(),
            rows: rows.into(),
            row_unknowns: row_unknowns.into(),
            coef,
            radius,
            width,
            representative,
            map_position: p as usize,
        };
        Some(if windows_pay { form } else { form.without_windows(level) })
    }

    /// The regular blocks' numbers.
    pub fn blocks(&self) -> &[u32] {
        &self.blocks
    }

    /// The kernel's runs of up to four consecutive blocks: `k | mask << 28` (`mg_block.wgsl`),
    /// [`BlockForm::tile_rows`] consecutive entries per invocation.
    pub fn runs(&self) -> &[u32] {
        &self.runs
    }

    /// Invocations of the block kernel (tiles).
    pub fn invocations(&self) -> usize {
        self.runs.len() / self.tile_rows
    }

    /// Grid rows per invocation of the block kernel.
    pub fn tile_rows(&self) -> usize {
        self.tile_rows
    }

    /// This form with tiles of `rows` grid rows per invocation of the block kernel (clamped to
    /// 1 ..= [`MAX_TILE_ROWS`]; 2 runs `mg_block2.wgsl`): the regular blocks grouped by `rows`
    /// padded rows and four columns of blocks (both aligned), `rows` runs per tile, the run `h`
    /// of a tile at `k + h width4` with the tile's blocks of that row by bit (possibly none). A
    /// tile of `r` rows loads each padded row its stencil rows reach once for all its rows:
    /// `2 radius + r` rows of loads for `4 r` blocks instead of `r (2 radius + 1)`. For software
    /// adapters, whose kernels cost their loads: measured on lavapipe (f32, 1024^2 disk with two
    /// holes, a one-off program alternating the kernels, fastest of 12 applications), the
    /// device cycle of `hessian` (truncated f32 cycle, radii 2 and 4) 0.335 s in one-row runs,
    /// 0.291-0.295 s in two-row tiles; the screened Poisson cycle pair of `laplacian` (radius 1)
    /// 0.47 s, 0.44-0.45 s. GPUs keep one row per invocation (twice the invocations). Tiles of
    /// three and four rows measured 0.27-0.29 s for `hessian` and 0.45-0.48 s for `laplacian`:
    /// not enough more to keep a kernel per height. `rows` 1: runs of up to four consecutive
    /// blocks from each run's first block, unaligned. Falls back to one row where a tile's
    /// block numbers would pass 28 bits.
    pub fn tiled(&self, rows: usize) -> Self {
        let rows = rows.clamp(1, MAX_TILE_ROWS);
        let (runs, tile_rows) = match (rows > 1)
            .then(|| tile_runs(&self.blocks, self.width / 4, rows))
            .flatten()
        {
            Some(runs) => (runs, rows),
            None => (single_runs(&self.blocks), 1),
        };
        Self {
            runs: runs.into(),
            tile_rows,
            ..self.clone()
        }
    }

    /// The rows for the row kernel (neither in a regular nor in a window block): padded indices.
    pub fn rows(&self) -> &[u32] {
        &self.rows
    }

    /// The window blocks (`mg_window.wgsl`): `k | lanes << 28`, `lanes` the block's nodes by bit.
    pub fn windows(&self) -> &[u32] {
        &self.windows
    }

    /// The window blocks' unknowns, ascending.
    pub fn window_unknowns(&self) -> &[u32] {
        &self.window_unknowns
    }

    /// The window blocks' stencil radius in grid rows.
    pub fn window_radius(&self) -> usize {
        self.window_radius
    }

    /// The window blocks' coefficients for `a` (the level operator this form was detected on):
    /// per window row `d` (`2 window_radius + 1` of them), column `e` (`-5..=5`) and window
    /// block `w` a vec4 of the block's four rows' values, at `((d 11 + e + 5) windows + w) 4 +
    /// lane` (zeros where a row has no value, and in lanes without a node; consecutive blocks
    /// adjacent, so that a GPU's neighbouring invocations load neighbouring vec4s).
    /// Errors when `a` or `level` is not what the form was detected on.
    pub fn window_coefficients(&self, a: &CsrMatrix, level: &PaddedLevel) -> Result<Vec<f64>, glatt_core::GlattError> {
        let mismatch = || {
            glatt_core::GlattError::InvalidInput(format!(
                "block form: a {}x{} operator does not match the window blocks it was detected with",
                a.nrows(),
                a.ncols()
            ))
        };
        let n = level.map.len();
        if a.nrows() != n || a.ncols() != n || level.width != self.width {
            return Err(mismatch());
        }
        let rows = 2 * self.window_radius + 1;
        let mut out = vec![0.0; self.windows.len() * rows * SPAN * 4];
        let mut w = 0;
        for &i in self.window_unknowns.iter() {
            let q = *level.map.get(i as usize).ok_or_else(mismatch)?;
            // Both ascending: the block of `q` is at or after `w`.
            while self.windows.get(w).ok_or_else(mismatch)? & 0x0fff_ffff != q / 4 {
                w += 1;
            }
            let lane = (q % 4) as usize;
            for (j, v) in a.row(i as usize) {
                let (d, e) = split_offset(i64::from(level.map[j]) - i64::from(q), self.width);
                if d.unsigned_abs() as usize > self.window_radius || e.unsigned_abs() as usize > MAX_RADIUS {
                    return Err(mismatch());
                }
                let d = (d + self.window_radius as i64) as usize;
                let e = (e + MAX_RADIUS as i64) as usize;
                out[((d * SPAN + e) * self.windows.len() + w) * 4 + lane] = v;
            }
        }
        Ok(out)
    }

    /// The number of window coefficients ([`BlockForm::window_coefficients`]).
    pub fn window_reals(&self) -> usize {
        self.windows.len() * (2 * self.window_radius + 1) * SPAN * 4
    }

    /// This form without window blocks: their rows join the row kernel's (for a device whose
    /// dispatch or binding limits the window blocks pass).
    pub fn without_windows(&self, level: &PaddedLevel) -> Self {
        let mut unknowns: Vec<u32> = self
            .row_unknowns
            .iter()
            .chain(self.window_unknowns.iter())
            .copied()
            .collect();
        unknowns.sort_unstable();
        Self {
            rows: unknowns.iter().map(|&i| level.map[i as usize]).collect(),
            row_unknowns: unknowns.into(),
            windows: Arc::from([]),
            window_unknowns: Arc::from([]),
            window_radius: 0,
            window_masks: Arc::from([0u32]),
            ..self.clone()
        }
    }

    /// The bytes of `struct MgWindow` (mg_window.wgsl): counts, the layout's length in vec4s
    /// and the window rows' load masks.
    pub fn window_uniform_bytes(&self, len: usize) -> Vec<u8> {
        let mut out = Vec::with_capacity(MG_WINDOW_BYTES);
        let words = [
            self.windows.len() as u32,
            (self.width / 4) as u32,
            (2 * self.window_radius + 1) as u32,
            self.window_radius as u32,
            len.div_ceil(4) as u32,
            0,
            0,
            0,
        ];
        for w in words.into_iter().chain(self.window_masks.iter().copied()) {
            out.extend_from_slice(&w.to_le_bytes());
        }
        out.resize(MG_WINDOW_BYTES, 0);
        out
    }

    /// The padded position of the row whose values the stencil holds.
    pub fn representative_position(&self) -> usize {
        self.map_position
    }

    /// The stencil radius (rows and columns).
    pub fn radius(&self) -> usize {
        self.radius
    }

    /// The stencil's diagonal entry.
    pub fn diagonal(&self) -> f64 {
        self.coef[SPAN * self.radius + MAX_RADIUS]
    }

    /// Whether both list the same blocks and rows and their stencils have values in the same
    /// places (values may differ; a specialised kernel, [`BlockForm::specialised_rows`], adds
    /// the terms of those places only).
    pub fn same_structure(&self, other: &BlockForm) -> bool {
        self.blocks == other.blocks
            && self.rows == other.rows
            && self.windows == other.windows
            && self.window_radius == other.window_radius
            && self.width == other.width
            && self.radius == other.radius
            && self
                .coef
                .iter()
                .zip(other.coef.iter())
                .all(|(a, b)| (*a == 0.0) == (*b == 0.0))
    }

    /// The statements that specialise `mg_block2.wgsl` to this stencil (in place of its generic
    /// loop, [`crate::shaders::compose_specialised`]): per padded row `t` of a
    /// tile (`0 ..= 2 radius + 1`) whose stencil rows have values, one load of the row with the
    /// constant mask of both (`x_row`), and for each of the tile's rows that lists blocks
    /// (`u0`, `u1`) and each of its four blocks one term `coef[c] x` per non-zero coefficient
    /// of the stencil row, the row's columns ascending: the terms and order of
    /// [`BlockForm::spmv`], so that the kernel's sums are the generic kernel's without the
    /// zero coefficients' terms. The coefficients stay in the uniform (forms of one pattern,
    /// a new alpha's, share the kernel).
    pub fn specialised_rows(&self) -> String {
        use std::fmt::Write;
        let rows = 2 * self.radius + 1;
        let masks = self.row_masks();
        // A stencil row with values: bit 4 of its mask.
        let has = |d: usize| masks[d] & 16 != 0;
        let mut s = String::new();
        let _ = writeln!(s, "let u0 = r0 != 0u;\nlet u1 = r1 != 0u;");
        let _ = writeln!(s, "let top = k0 - {}u * st.width4;", self.radius);
        for t in 0..=rows {
            let d0 = Some(t).filter(|&d| d < rows && has(d));
            let d1 = t.checked_sub(1).filter(|&d| has(d));
            if d0.is_none() && d1.is_none() {
                continue;
            }
            let mask = d0.map_or(0, |d| masks[d]) | d1.map_or(0, |d| masks[d]);
            let _ = writeln!(s, "{{\nlet row = x_row(top + {t}u * st.width4, {mask}u);");
            for (which, d) in [(0, d0), (1, d1)] {
                let Some(d) = d else { continue };
                let _ = writeln!(s, "if u{which} {{");
                if d == self.radius {
                    let _ = writeln!(s, "xc{which} = row.q;");
                }
                for l in 0..4 {
                    for e in 0..SPAN {
                        if self.coef[SPAN * d + e] != 0.0 {
                            let x = shifted_x(l, e as isize - MAX_RADIUS as isize);
                            let c = SPAN * d + e;
                            let _ = writeln!(s, "s{which}.v{l} = s{which}.v{l} + st.coef[{c}u] * {x};");
                        }
                    }
                }
                s.push_str("}\n");
            }
            s.push_str("}\n");
        }
        s
    }

    /// The irregular rows of `a` (the level operator this form was detected on) in the padded
    /// layout, all other rows empty: what the row kernel multiplies by.
    pub fn irregular_matrix(&self, a: &CsrMatrix, level: &PaddedLevel) -> Result<CsrMatrix, glatt_core::GlattError> {
        rows_in_layout(a, &self.row_unknowns, &self.rows, level, level)
    }

    /// `y = A x` (padded vectors; `a` the level operator this form was detected on, one row per
    /// unknown of `level`): regular blocks by the stencil, in the order of the kernel (which is
    /// the CSR columns' order), the irregular rows by `a`'s rows, zeros elsewhere.
    pub fn spmv(&self, a: &CsrMatrix, level: &PaddedLevel, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        let stencil_rows = 2 * self.radius + 1;
        for &k in self.blocks.iter() {
            for l in 0..4 {
                let i = 4 * k as usize + l;
                let mut s = 0.0;
                for d in 0..stencil_rows {
                    let m = i + d * self.width - self.radius * self.width;
                    for e in 0..SPAN {
                        let c = self.coef[SPAN * d + e];
                        if c != 0.0 {
                            s += c * x[m + e - MAX_RADIUS];
                        }
                    }
                }
                y[i] = s;
            }
        }
        // Window rows are summed in the order of their columns, as the kernel does (the
        // window's zeros add nothing): the CSR sums.
        for &i in self.row_unknowns.iter().chain(self.window_unknowns.iter()) {
            let p = level.map[i as usize];
            y[p as usize] = a.row(i as usize).map(|(j, v)| v * x[level.map[j] as usize]).sum();
        }
    }

    /// Per stencil row (`2 radius + 1` of them) the kernel's mask: bit 0 a value left of the
    /// centre column, bit 1 right of it, bit 2 five columns left, bit 3 five right, bit 4 any.
    pub fn row_masks(&self) -> Vec<u32> {
        (0..2 * self.radius + 1)
            .map(|d| {
                let present: Vec<bool> = self.coef[SPAN * d..SPAN * (d + 1)].iter().map(|&c| c != 0.0).collect();
                load_mask(&present)
            })
            .collect()
    }

    /// The bytes of `struct MgBlock` (shared/mg_block.wgsl) for kernels composed with `real`.
    pub fn uniform_bytes(&self, real: Real) -> Vec<u8> {
        let mut out = Vec::with_capacity(uniform_len(real));
        let words = [
            self.invocations() as u32,
            (self.width / 4) as u32,
            (2 * self.radius + 1) as u32,
            self.radius as u32,
        ];
        for w in words {
            out.extend_from_slice(&w.to_le_bytes());
        }
        for w in self.row_masks() {
            out.extend_from_slice(&w.to_le_bytes());
        }
        out.resize(MG_BLOCK_HEADER, 0);
        let mut splat = |v: f64| {
            for _ in 0..4 {
                match real {
                    Real::F64 => out.extend_from_slice(&v.to_le_bytes()),
                    Real::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
                }
            }
        };
        splat(1.0 / self.diagonal());
        for &c in &self.coef {
            splat(c);
        }
        out
    }

    /// Bytes of the form's lists on the device.
    pub fn bytes(&self) -> usize {
        4 * (self.runs.len() + self.rows.len() + self.windows.len())
    }
}

/// Which grid transfer a [`TransferForm`] holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transfer {
    /// `P` (fine rows, coarse columns).
    Prolongation,
    /// `P^T` (coarse rows, fine columns).
    Restriction,
}

/// The 1D weights of a grid prolongation ([`glatt_core::gmg::Prolongation`]) away from the
/// grid's edges: a fine node of even (shifted) index takes its coarse node with weight 1, an odd
/// one `2c + 1` the coarse nodes around it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransferWeights {
    /// `(-1, 9, 9, -1) / 16` on the coarse nodes `c - 1 .. c + 2` (the `hessian` hierarchies).
    Cubic,
    /// `(1, 1) / 2` on `c, c + 1` (the screened Poisson hierarchies of `laplacian`).
    Linear,
}

impl TransferWeights {
    /// The coarse offsets from `c` and weights of an odd fine index `2c + 1`.
    fn odd(self) -> &'static [(i64, f64)] {
        match self {
            TransferWeights::Cubic => &[(-1, -0.0625), (0, 0.5625), (1, 0.5625), (2, -0.0625)],
            TransferWeights::Linear => &[(0, 0.5), (1, 0.5)],
        }
    }

    /// The fine offsets from `2C` and weights of a restriction row `C` (a column of `P`).
    fn restrict(self) -> &'static [(i64, f64)] {
        match self {
            TransferWeights::Cubic => &[(-3, -0.0625), (-1, 0.5625), (0, 1.0), (1, 0.5625), (3, -0.0625)],
            TransferWeights::Linear => &[(-1, 0.5), (0, 1.0), (1, 0.5)],
        }
    }
}

/// Bytes of `struct MgTransfer` (mg_transfer.wgsl).
pub const TRANSFER_UNIFORM_BYTES: usize = 32;

/// A level pair's transfer in block form (`shaders/mg_transfer.wgsl`): the blocks of four
/// output nodes whose rows are the interior cubic (or linear) tensor stencil, multiplied without
/// indices or values, and the other rows (a list for the row kernel).
///
/// `P` of a [`glatt_core::gmg::GridMultigrid`] takes fine node `(r, c)` (at `(r + s, c + s)` in
/// the grid the prolongation was built on, `s` the level's even shift) from coarse node
/// `(R, C)` with weight `w(r + s - 2R) w(c + s - 2C)`, `w(0) = 1`, `w(+-1) = 9/16`,
/// `w(+-3) = -1/16` (cubic; linear near the grid's edge, where rows differ and stay irregular),
/// or `w(0) = 1`, `w(+-1) = 1/2` ([`TransferWeights::Linear`], the screened Poisson
/// hierarchies). A row is regular when it holds exactly those entries (bit for bit) in its CSR
/// order.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferForm {
    transfer: Transfer,
    weights: TransferWeights,
    shift: usize,
    /// Prolongation: blocks of the fine layout in rows of even shifted index, then odd;
    /// restriction: blocks of the coarse layout (and an empty list).
    lists: [Arc<[u32]>; 2],
    /// Output positions of the other rows, and their rows of the matrix.
    rows: Arc<[u32]>,
    row_unknowns: Arc<[u32]>,
    fine_width: usize,
    coarse_width: usize,
}

/// Unknown index per grid node (`u32::MAX`: none).
fn node_index(grid: &LevelGrid) -> Vec<u32> {
    let mut idx = vec![u32::MAX; grid.rows * grid.cols];
    for (i, &(r, c)) in grid.nodes.iter().enumerate() {
        idx[r as usize * grid.cols + c as usize] = i as u32;
    }
    idx
}

impl TransferForm {
    /// The block forms of `p` (the prolongation from the coarse level into the fine one) and of
    /// `pt` (its transpose), with the cubic weights or else the linear ones
    /// ([`TransferWeights`]), each `None` where too few blocks are regular (fewer than a quarter
    /// of its rows) or the shift cannot be read off `p`.
    pub fn detect_pair(
        p: &CsrMatrix,
        pt: &CsrMatrix,
        fine: (&LevelGrid, &PaddedLevel),
        coarse: (&LevelGrid, &PaddedLevel),
    ) -> (Option<Self>, Option<Self>) {
        match Self::detect_weights(p, pt, fine, coarse, TransferWeights::Cubic) {
            (None, None) => Self::detect_weights(p, pt, fine, coarse, TransferWeights::Linear),
            found => found,
        }
    }

    /// [`TransferForm::detect_pair`] for one kind of weights.
    fn detect_weights(
        p: &CsrMatrix,
        pt: &CsrMatrix,
        fine: (&LevelGrid, &PaddedLevel),
        coarse: (&LevelGrid, &PaddedLevel),
        kind: TransferWeights,
    ) -> (Option<Self>, Option<Self>) {
        let ((fg, fl), (cg, cl)) = (fine, coarse);
        if p.nrows() != fg.nodes.len()
            || p.ncols() != cg.nodes.len()
            || pt.nrows() != p.ncols()
            || pt.ncols() != p.nrows()
            || fl.map.len() != fg.nodes.len()
            || cl.map.len() != cg.nodes.len()
        {
            return (None, None);
        }
        // The shift, from a row with one entry of weight 1.
        let shift = (0..p.nrows()).find_map(|i| {
            let mut row = p.row(i);
            let (j, v) = row.next()?;
            if row.next().is_some() || v != 1.0 {
                return None;
            }
            let ((r, c), (rr, cc)) = (fg.nodes[i], cg.nodes[j]);
            let s = 2 * i64::from(rr) - i64::from(r);
            (s >= 0 && s % 2 == 0 && 2 * i64::from(cc) - i64::from(c) == s).then_some(s as usize)
        });
        let Some(shift) = shift else {
            return (None, None);
        };
        let (fidx, cidx) = (node_index(fg), node_index(cg));
        let s = shift as i64;
        // 1D weights of a fine index onto coarse indices.
        let weights = |i: i64| -> Vec<(i64, f64)> {
            if (i + s) % 2 == 0 {
                vec![((i + s) / 2, 1.0)]
            } else {
                let c = (i + s - 1) / 2;
                kind.odd().iter().map(|&(o, w)| (c + o, w)).collect()
            }
        };
        let at = |idx: &[u32], g: &LevelGrid, r: i64, c: i64| -> Option<usize> {
            (r >= 0 && c >= 0 && (r as usize) < g.rows && (c as usize) < g.cols)
                .then(|| idx[r as usize * g.cols + c as usize])
                .filter(|&i| i != u32::MAX)
                .map(|i| i as usize)
        };
        let row_is = |m: &CsrMatrix, i: usize, want: &mut dyn Iterator<Item = Option<(usize, f64)>>| -> bool {
            let mut got = m.row(i);
            for w in want {
                match (w, got.next()) {
                    (Some((j, v)), Some((gj, gv))) if j == gj && v.to_bits() == gv.to_bits() => {}
                    _ => return false,
                }
            }
            got.next().is_none()
        };
        // Prolongation rows (fine unknowns).
        let p_regular: Vec<bool> = (0..p.nrows())
            .map(|i| {
                let (r, c) = (i64::from(fg.nodes[i].0), i64::from(fg.nodes[i].1));
                let (wr, wc) = (weights(r), weights(c));
                let mut want = wr
                    .iter()
                    .flat_map(|&(rr, a)| wc.iter().map(move |&(cc, b)| (rr, cc, a * b)))
                    .map(|(rr, cc, w)| at(&cidx, cg, rr, cc).map(|j| (j, w)));
                row_is(p, i, &mut want)
            })
            .collect();
        // Restriction rows (coarse unknowns).
        let pt_regular: Vec<bool> = (0..pt.nrows())
            .map(|j| {
                let (rr, cc) = (i64::from(cg.nodes[j].0), i64::from(cg.nodes[j].1));
                let taps = kind.restrict();
                let mut want = taps
                    .iter()
                    .flat_map(|&(dr, a)| taps.iter().map(move |&(dc, b)| (dr, dc, a * b)))
                    .map(|(dr, dc, w)| at(&fidx, fg, 2 * rr + dr - s, 2 * cc + dc - s).map(|i| (i, w)));
                row_is(pt, j, &mut want)
            })
            .collect();
        let form = |transfer: Transfer, regular: &[bool], out: &PaddedLevel| -> Option<Self> {
            let mut pos_regular = vec![false; out.len];
            for (i, &q) in out.map.iter().enumerate() {
                pos_regular[q as usize] = regular[i];
            }
            let mut lists: [Vec<u32>; 2] = [Vec::new(), Vec::new()];
            let mut in_block = vec![false; out.len];
            for k in 0..out.len / 4 {
                if !pos_regular[4 * k..4 * k + 4].iter().all(|&b| b) {
                    continue;
                }
                in_block[4 * k..4 * k + 4].fill(true);
                let list = match transfer {
                    Transfer::Prolongation => (4 * k / out.width + shift) % 2,
                    Transfer::Restriction => 0,
                };
                lists[list].push(k as u32);
            }
            if (lists[0].len() + lists[1].len()) * 16 < out.map.len() {
                return None;
            }
            let row_unknowns: Vec<u32> = (0..out.map.len() as u32)
                .filter(|&i| !in_block[out.map[i as usize] as usize])
                .collect();
            let rows = row_unknowns.iter().map(|&i| out.map[i as usize]).collect::<Vec<u32>>();
            let [l0, l1] = lists;
            Some(Self {
                transfer,
                weights: kind,
                shift,
                lists: [l0.into(), l1.into()],
                rows: rows.into(),
                row_unknowns: row_unknowns.into(),
                fine_width: fl.width,
                coarse_width: cl.width,
            })
        };
        (
            form(Transfer::Prolongation, &p_regular, fl),
            form(Transfer::Restriction, &pt_regular, cl),
        )
    }

    /// Which transfer this is.
    pub fn transfer(&self) -> Transfer {
        self.transfer
    }

    /// The weights of its regular rows.
    pub fn weights(&self) -> TransferWeights {
        self.weights
    }

    /// Bytes of the form's lists (the two block lists and the other rows' positions).
    pub fn bytes(&self) -> usize {
        4 * (self.lists[0].len() + self.lists[1].len() + self.rows.len())
    }

    /// The kernel's block lists (`mode` 0 and 1 for a prolongation; the restriction's in the
    /// first).
    pub fn lists(&self) -> [&[u32]; 2] {
        [&self.lists[0], &self.lists[1]]
    }

    /// Output positions of the rows the row kernel multiplies.
    pub fn rows(&self) -> &[u32] {
        &self.rows
    }

    /// `struct MgTransfer` (mg_transfer.wgsl) for the dispatch of list `list`.
    pub fn uniform_bytes(&self, list: usize) -> Vec<u8> {
        let mode = match self.transfer {
            Transfer::Prolongation => list as u32,
            Transfer::Restriction => 2,
        };
        let words = [
            self.lists[list.min(1)].len() as u32,
            mode,
            (self.fine_width / 4) as u32,
            (self.coarse_width / 4) as u32,
            self.shift as u32,
            u32::from(self.weights == TransferWeights::Linear),
            0,
            0,
        ];
        words.iter().flat_map(|w| w.to_le_bytes()).collect()
    }

    /// The other rows of `m` re-indexed to the layouts (output rows `out`, input columns `inp`),
    /// all other rows empty: what the row kernel multiplies by.
    pub fn irregular_matrix(
        &self,
        m: &CsrMatrix,
        out: &PaddedLevel,
        inp: &PaddedLevel,
    ) -> Result<CsrMatrix, glatt_core::GlattError> {
        rows_in_layout(m, &self.row_unknowns, &self.rows, out, inp)
    }

    /// `y = T x` on padded vectors as the kernel computes it (regular blocks by the weights,
    /// row-major), the other rows by `m`'s rows (`m` the matrix this form was detected on,
    /// `inp` its columns' layout), zeros elsewhere (`y` in its rows' layout).
    pub fn spmv(&self, m: &CsrMatrix, inp: &PaddedLevel, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        let s = self.shift;
        match self.transfer {
            Transfer::Prolongation => {
                for (list, blocks) in self.lists.iter().enumerate() {
                    for &k in blocks.iter() {
                        let pos = 4 * k as usize;
                        let (r, c0) = (pos / self.fine_width, pos % self.fine_width - 4);
                        let col = (c0 + s) / 2;
                        let odd = self.weights.odd();
                        let rows: Vec<(usize, f64)> = if list == 0 {
                            vec![((r + s) / 2, 1.0)]
                        } else {
                            odd.iter()
                                .map(|&(o, w)| ((((r + s - 1) / 2) as i64 + o) as usize, w))
                                .collect()
                        };
                        for l in 0..4 {
                            let cols: Vec<(usize, f64)> = if l % 2 == 0 {
                                vec![(col + l / 2, 1.0)]
                            } else {
                                odd.iter()
                                    .map(|&(o, w)| (((col + l / 2) as i64 + o) as usize, w))
                                    .collect()
                            };
                            let mut acc = 0.0;
                            for &(rr, a) in &rows {
                                for &(cc, b) in &cols {
                                    acc += (a * b) * x[rr * self.coarse_width + cc + 4];
                                }
                            }
                            y[pos + l] = acc;
                        }
                    }
                }
            }
            Transfer::Restriction => {
                for &k in self.lists[0].iter() {
                    let pos = 4 * k as usize;
                    let (rr, cc0) = (pos / self.coarse_width, pos % self.coarse_width - 4);
                    for l in 0..4 {
                        let mut acc = 0.0;
                        let taps = self.weights.restrict();
                        for &(dr, a) in taps {
                            let fr = (2 * rr as i64 + dr - s as i64) as usize;
                            for &(dc, b) in taps {
                                let fc = (2 * (cc0 + l) as i64 + dc - s as i64) as usize;
                                acc += (a * b) * x[fr * self.fine_width + fc + 4];
                            }
                        }
                        y[pos + l] = acc;
                    }
                }
            }
        }
        for (&i, &p) in self.row_unknowns.iter().zip(self.rows.iter()) {
            y[p as usize] = m.row(i as usize).map(|(j, v)| v * x[inp.map[j] as usize]).sum();
        }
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
            (x - 0.5).powi(2) + (y - 0.5).powi(2) < 0.45f64.powi(2)
                && (x - 0.35).powi(2) + (y - 0.6).powi(2) > 0.08f64.powi(2)
        })
        .expect("domain")
    }

    #[test]
    fn block_products_equal_csr_on_every_level() {
        let d = disk(96);
        for energy in [Energy::Hessian, Energy::LaplacianNatural] {
            let q = d.energy_matrix(energy).expect("Q");
            let m = CsrMatrix::from_diagonal(&d.mass_diagonal());
            let a0 = q.add_scaled(1e-3, &m, 1.0 - 1e-3).expect("A");
            let mg = GridMultigrid::new(d.rows(), d.cols(), d.nodes(), &a0, &MultigridOptions::default()).expect("mg");
            let ops: Vec<&CsrMatrix> = std::iter::once(&a0).chain(mg.coarse_operators()).collect();
            let mut found = 0;
            for (l, (a, grid)) in ops.iter().zip(mg.level_grids()).enumerate() {
                let level = PaddedLevel::new(grid).expect("layout");
                let ap = reindex(a, Some(&level), Some(&level)).expect("reindex");
                let x: Vec<f64> = (0..a.nrows()).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0).collect();
                let want = level.embed(&a.mul_vec(&x));
                let mut csr = vec![0.0; level.len()];
                ap.mul_vec_into(&level.embed(&x), &mut csr);
                assert_eq!(csr, want, "{energy:?} level {l}: re-indexed product");
                let Some(form) = BlockForm::detect(a, &level) else {
                    continue;
                };
                found += 1;
                assert!(form.radius() <= MAX_RADIUS);
                let mut y = vec![0.0; level.len()];
                form.spmv(a, &level, &level.embed(&x), &mut y);
                // The irregular rows' matrix plus the blocks is the whole re-indexed operator.
                let irr = form.irregular_matrix(a, &level).expect("irregular rows");
                let mut yi = vec![0.0; level.len()];
                irr.mul_vec_into(&level.embed(&x), &mut yi);
                for &p in form.rows() {
                    assert_eq!(yi[p as usize].to_bits(), want[p as usize].to_bits());
                }
                let window_nnz: usize = form.window_unknowns().iter().map(|&i| a.row(i as usize).count()).sum();
                assert_eq!(
                    irr.nnz() + window_nnz + 4 * form.blocks().len() * ap.row(form.representative_position()).count(),
                    ap.nnz()
                );
                // The window coefficients hold each window row's values at its offsets, and
                // the window blocks' products (as the kernel sums them) equal CSR bit for bit.
                let coef = form.window_coefficients(a, &level).expect("window coefficients");
                // Another operator's shape is an error, not a panic.
                assert!(form.window_coefficients(&CsrMatrix::identity(3), &level).is_err());
                assert_eq!(coef.len(), form.window_reals());
                let (wr, w4) = (2 * form.window_radius() + 1, level.width() / 4);
                let xp = level.embed(&x);
                for (w, &entry) in form.windows().iter().enumerate() {
                    let k = (entry & 0x0fff_ffff) as usize;
                    for lane in 0..4 {
                        let mut s = 0.0;
                        for d in 0..wr {
                            for e in 0..SPAN {
                                let c = coef[((d * SPAN + e) * form.windows().len() + w) * 4 + lane];
                                let q = (4 * k + lane + d * 4 * w4 + e) as i64
                                    - (form.window_radius() * 4 * w4 + MAX_RADIUS) as i64;
                                if c != 0.0 {
                                    s += c * xp[q as usize];
                                }
                            }
                        }
                        let node = entry >> 28 >> lane & 1 == 1;
                        assert_eq!(s.to_bits(), if node { want[4 * k + lane].to_bits() } else { 0 });
                    }
                }
                // Without window blocks: the same product, their rows in the row list.
                let plain = form.without_windows(&level);
                assert!(
                    plain.windows().is_empty()
                        && plain.rows().len() == form.rows().len() + form.window_unknowns().len()
                );
                let mut yp = vec![0.0; level.len()];
                plain.spmv(a, &level, &xp, &mut yp);
                assert_eq!(yp, want);
                for (i, (a, b)) in y.iter().zip(&want).enumerate() {
                    assert_eq!(a.to_bits(), b.to_bits(), "{energy:?} level {l} position {i}");
                }
                assert_eq!(level.extract(&y), a.mul_vec(&x));
                // The runs cover the blocks exactly.
                let mut covered: Vec<u32> = form
                    .runs()
                    .iter()
                    .flat_map(|&e| {
                        (0..4)
                            .filter(move |j| e >> 28 >> j & 1 == 1)
                            .map(move |j| (e & 0x0fff_ffff) + j)
                    })
                    .collect();
                covered.sort_unstable();
                assert_eq!(covered, form.blocks());
                assert!(form.runs().iter().all(|e| e >> 28 & 1 == 1));
                // Tiles of two rows cover them exactly too: per invocation two runs, the second
                // a padded row below the first, both aligned to four blocks.
                let tiled = form.tiled(2);
                let w4 = level.width() as u32 / 4;
                assert_eq!((tiled.tile_rows(), tiled.runs().len()), (2, 2 * tiled.invocations()));
                assert!(tiled.invocations() < form.invocations(), "{energy:?} level {l}");
                let mut covered: Vec<u32> = Vec::new();
                for pair in tiled.runs().chunks_exact(2) {
                    let (k0, k1) = (pair[0] & 0x0fff_ffff, pair[1] & 0x0fff_ffff);
                    assert_eq!((k1, k0 % w4 % 4, (k0 / w4) % 2), (k0 + w4, 0, 0));
                    assert!(pair.iter().any(|e| e >> 28 != 0));
                    for e in pair {
                        covered.extend((0..4).filter(|j| e >> 28 >> j & 1 == 1).map(|j| (e & 0x0fff_ffff) + j));
                    }
                }
                covered.sort_unstable();
                assert_eq!(covered, form.blocks());
                assert_eq!(tiled.tiled(1).runs(), form.runs());
                // Every unknown is in exactly one block, window block or the row list; window
                // blocks hold their nodes, and no other row's block.
                assert_eq!(
                    4 * form.blocks().len() + form.window_unknowns().len() + form.rows().len(),
                    a.nrows(),
                    "{energy:?} level {l}"
                );
                let lanes: u32 = form.windows().iter().map(|e| (e >> 28).count_ones()).sum();
                assert_eq!(lanes as usize, form.window_unknowns().len());
                assert!(form
                    .rows()
                    .iter()
                    .all(|p| form.windows().iter().all(|e| e & 0x0fff_ffff != p / 4)));
                eprintln!(
                    "{energy:?} level {l}: {} rows, {} in regular blocks, {} in {} window blocks (radius {}), {} for the row kernel",
                    a.nrows(),
                    4 * form.blocks().len(),
                    form.window_unknowns().len(),
                    form.windows().len(),
                    form.window_radius(),
                    form.rows().len()
                );
                if l == 0 {
                    assert!(
                        form.blocks().len() * 16 > 3 * a.nrows(),
                        "{energy:?}: level 0 mostly in blocks"
                    );
                }
                // The same values again: the same form; other values on the same stencil: the
                // same structure.
                assert_eq!(form.with_values(a, &level).as_ref(), Some(&form));
                let scaled = a.scaled(2.0);
                let f2 = form.with_values(&scaled, &level).expect("scaled form");
                assert!(f2.same_structure(&form));
                assert_eq!(f2.diagonal(), 2.0 * form.diagonal());
                assert_eq!(form.uniform_bytes(Real::F64).len(), uniform_len(Real::F64));
                assert_eq!(form.uniform_bytes(Real::F32).len(), uniform_len(Real::F32));
            }
            assert!(found >= 2, "{energy:?}: block forms on {found} levels");
        }
    }

    /// The transfers between the padded levels of 96^2 and 160^2 hierarchies (the larger with
    /// shifted coarse grids), cubic and linear, multiply as their CSR matrices, bit for bit, most
    /// rows in blocks, with the weights of their prolongation.
    #[test]
    fn transfer_products_equal_csr() {
        use glatt_core::gmg::Prolongation;
        for (n, prolongation) in [
            (96, Prolongation::Cubic),
            (160, Prolongation::Cubic),
            (96, Prolongation::Linear),
            (160, Prolongation::Linear),
        ] {
            let kind = match prolongation {
                Prolongation::Cubic => TransferWeights::Cubic,
                Prolongation::Linear => TransferWeights::Linear,
            };
            let d = disk(n);
            let q = d.energy_matrix(Energy::Hessian).expect("Q");
            let m = CsrMatrix::from_diagonal(&d.mass_diagonal());
            let a0 = q.add_scaled(1e-3, &m, 1.0 - 1e-3).expect("A");
            let options = MultigridOptions {
                prolongation,
                ..MultigridOptions::default()
            };
            let mg = GridMultigrid::new(d.rows(), d.cols(), d.nodes(), &a0, &options).expect("mg");
            let grids: Vec<&LevelGrid> = mg.level_grids().collect();
            let layouts: Vec<PaddedLevel> = grids.iter().map(|g| PaddedLevel::new(g).expect("layout")).collect();
            let mut found = 0;
            for (l, p) in mg.prolongations().enumerate() {
                let pt = p.transpose();
                let (fine, coarse) = ((grids[l], &layouts[l]), (grids[l + 1], &layouts[l + 1]));
                let (fp, fpt) = TransferForm::detect_pair(p, &pt, fine, coarse);
                for (form, mat, out, inp) in [
                    (fp, p, &layouts[l], &layouts[l + 1]),
                    (fpt, &pt, &layouts[l + 1], &layouts[l]),
                ] {
                    let Some(form) = form else { continue };
                    assert_eq!(form.weights(), kind);
                    found += 1;
                    let x: Vec<f64> = (0..mat.ncols())
                        .map(|i| ((i * 7919) % 97) as f64 / 40.0 - 1.2)
                        .collect();
                    let want = out.embed(&mat.mul_vec(&x));
                    let mut y = vec![0.0; out.len()];
                    form.spmv(mat, inp, &inp.embed(&x), &mut y);
                    for (i, (a, b)) in y.iter().zip(&want).enumerate() {
                        assert_eq!(
                            a.to_bits(),
                            b.to_bits(),
                            "n {n} level {l} {:?} position {i}",
                            form.transfer()
                        );
                    }
                    let blocked = 4 * (form.lists()[0].len() + form.lists()[1].len());
                    assert_eq!(blocked + form.rows().len(), mat.nrows());
                    let irr = form.irregular_matrix(mat, out, inp).expect("irregular");
                    let mut yi = vec![0.0; out.len()];
                    irr.mul_vec_into(&inp.embed(&x), &mut yi);
                    for &p in form.rows() {
                        assert_eq!(yi[p as usize].to_bits(), want[p as usize].to_bits());
                    }
                    assert_eq!(form.uniform_bytes(0).len(), TRANSFER_UNIFORM_BYTES);
                }
            }
            assert!(found >= 4, "n {n} {kind:?}: {found} transfer forms");
        }
    }

    #[test]
    fn layouts_reject_what_they_cannot_hold() {
        let bad = LevelGrid {
            rows: 4,
            cols: 4,
            nodes: vec![(1, 1), (1, 0)],
        };
        assert!(PaddedLevel::new(&bad).is_none());
        let outside = LevelGrid {
            rows: 4,
            cols: 4,
            nodes: vec![(4, 0)],
        };
        assert!(PaddedLevel::new(&outside).is_none());
        let ok = LevelGrid {
            rows: 3,
            cols: 5,
            nodes: vec![(0, 0), (2, 4)],
        };
        let l = PaddedLevel::new(&ok).expect("layout");
        assert_eq!(l.width() % 4, 0);
        assert!(l.width() >= 5 + 8);
        assert_eq!(l.extract(&l.embed(&[1.0, 2.0])), [1.0, 2.0]);
        let m = CsrMatrix::identity(3);
        assert!(reindex(&m, Some(&l), Some(&l)).is_err());
    }

    /// The specialised kernel of every block level of the three energies' hierarchies (the fine
    /// 13- and 25-point stencils, the Galerkin levels' 81- and 121-point ones) is valid WGSL in
    /// both precisions, adds each non-zero coefficient once per block of both rows of a tile
    /// and no other, loads each padded row with values once, and a form with another zero
    /// pattern is another structure.
    #[test]
    fn specialised_kernels_validate_and_add_the_stencils_terms() {
        use crate::shaders::{compose, compose_specialised, MG_BLOCK2};
        let d = disk(96);
        let mut radii = Vec::new();
        for energy in [Energy::Hessian, Energy::Laplacian, Energy::LaplacianNatural] {
            let q = d.energy_matrix(energy).expect("Q");
            let m = CsrMatrix::from_diagonal(&d.mass_diagonal());
            let a0 = q.add_scaled(1e-3, &m, 1.0 - 1e-3).expect("A");
            let mg = GridMultigrid::new(d.rows(), d.cols(), d.nodes(), &a0, &MultigridOptions::default()).expect("mg");
            let ops: Vec<&CsrMatrix> = std::iter::once(&a0).chain(mg.coarse_operators()).collect();
            for (a, grid) in ops.iter().zip(mg.level_grids()) {
                let level = PaddedLevel::new(grid).expect("layout");
                let Some(form) = BlockForm::detect(a, &level) else {
                    continue;
                };
                let form = form.tiled(2);
                radii.push(form.radius());
                let body = form.specialised_rows();
                let nnz = form.coef.iter().filter(|&&c| c != 0.0).count();
                assert_eq!(body.matches("st.coef[").count(), 8 * nnz, "{energy:?}");
                let rows_with_values = (0..2 * form.radius() + 1)
                    .filter(|&r| form.coef[SPAN * r..SPAN * (r + 1)].iter().any(|&c| c != 0.0))
                    .count();
                // Padded rows 0 ..= rows: each row with values serves the tile's two rows.
                let loads = body.matches("x_row(").count();
                assert!((rows_with_values..=rows_with_values + 1).contains(&loads), "{loads}");
                for real in [Real::F64, Real::F32] {
                    let text = compose_specialised(&MG_BLOCK2, real, &body).expect("compose");
                    assert!(!text.contains("for (var t") && text != compose(&MG_BLOCK2, real).expect("compose"));
                    let module = naga::front::wgsl::parse_str(&text)
                        .unwrap_or_else(|e| panic!("{energy:?}: {}", e.emit_to_string(&text)));
                    let mut v = naga::valid::Validator::new(
                        naga::valid::ValidationFlags::all(),
                        naga::valid::Capabilities::all(),
                    );
                    v.validate(&module)
                        .unwrap_or_else(|e| panic!("{energy:?}: {}", e.emit_to_string(&text)));
                }
                // The same values pattern is the same structure; a zero more is not.
                let mut other = form.clone();
                assert!(other.same_structure(&form));
                let c = other.coef.iter().position(|&c| c != 0.0).expect("a value");
                other.coef[c] = 0.0;
                assert!(!other.same_structure(&form) && other.specialised_rows() != body);
            }
        }
        radii.sort_unstable();
        radii.dedup();
        assert!(radii.contains(&2) && radii.contains(&4), "{radii:?}");
    }
}
