//! The padded raster of the matrix-free grid kernels (`grid_hessian.wgsl`, `grid_laplacian.wgsl`)
//! and the per-strip code words that replace the index grid, with CPU twins of both kernels.
//!
//! On the device every vector of a grid system is a raster of `rows + 4` rows of `4 * stride4`
//! nodes (`stride4 = strips * width / 4 + 2`, `strips = ceil(cols / width)`, `width` = 16 nodes per
//! strip for the Hessian kernel, 4 for the Laplacian ones): node `(r, c)` sits at
//! `(r + 2) * 4 * stride4 + 4 + c`, every position that is not an unknown holds 0. So the kernels
//! read any neighbour within 2 rows and 4 columns of a strip without bounds checks or index
//! indirection, and the nodes `width j .. width (j + 1) - 1` of strip `j` are aligned `vec4`s.
//! The code words (one `u32` per strip and grid row `-1 ..= rows`; two for the Hessian kernel)
//! tell the kernels which stencil rows exist there; see the kernel headers for the bit layout.

use crate::cpu::GridOperator;
use glatt_core::Energy;

/// Raster geometry and the unknown-to-raster map of one grid.
#[derive(Debug, Clone)]
pub struct Raster {
    rows: usize,
    width: usize,
    strips: usize,
    /// Raster position of each unknown.
    slots: Vec<usize>,
}

/// The work list of the vector kernels (`pcg_direction`, `pcg_update`, `grid_mask`): pairs
/// `(first vec4, count)` with `count <= UPDATE_CHUNK`, covering every `vec4` of a device vector of
/// `n_pad` reals that holds an unknown; the kernels touch nothing else (those positions stay 0).
/// For a grid raster, per grid row the `vec4`s from its first to its last unknown.
pub fn work_list(raster: Option<&Raster>, n_pad: usize) -> Vec<u32> {
    let chunk = crate::layout::UPDATE_CHUNK as usize;
    let mut ranges = Vec::new();
    match raster {
        None => ranges.push((0, n_pad / 4)),
        Some(g) => {
            let mut row = vec![(usize::MAX, 0usize); g.rows];
            let w = 4 * g.stride4();
            for &s in &g.slots {
                let (r, v) = (s / w - 2, s / 4);
                row[r] = (row[r].0.min(v), row[r].1.max(v + 1));
            }
            ranges.extend(row.into_iter().filter(|&(a, b)| a < b));
        }
    }
    let mut out = Vec::new();
    for (a, b) in ranges {
        let mut i = a;
        while i < b {
            let k = chunk.min(b - i);
            out.push(i as u32);
            out.push(k as u32);
            i += k;
        }
    }
    out
}

impl Raster {
    /// The raster of `op`'s grid.
    pub fn new(op: &GridOperator) -> Self {
        let (rows, cols) = op.shape();
        let width = if op.energy() == Energy::Hessian { 16 } else { 4 };
        // The Laplacian kernels run 4 adjacent strips per invocation: pad to a multiple of 4.
        let strips = if op.energy() == Energy::Hessian {
            cols.div_ceil(width)
        } else {
            cols.div_ceil(width).div_ceil(4) * 4
        };
        let mut slots = vec![0; op.fixed().len()];
        let mut raster = Self {
            rows,
            width,
            strips,
            slots: Vec::new(),
        };
        for r in 0..rows {
            for c in 0..cols {
                if let Some(k) = op.unknown_at(r as isize, c as isize) {
                    slots[k] = raster.position(r, c);
                }
            }
        }
        raster.slots = slots;
        raster
    }

    /// Strips per grid row.
    pub fn strips(&self) -> usize {
        self.strips
    }

    /// Strips one kernel invocation sweeps side by side: 1 for the Hessian kernel (16 nodes), 4 for
    /// the Laplacian ones (4 strips of 4 nodes; `strips` is a multiple of 4 there, the padding
    /// strips hold no unknowns).
    pub fn strips_per_invocation(&self) -> usize {
        if self.width == 4 {
            4
        } else {
            1
        }
    }

    /// Nodes per strip (16 for the Hessian kernel, 4 for the Laplacian ones).
    pub fn width(&self) -> usize {
        self.width
    }

    /// `vec4`s per raster row.
    pub fn stride4(&self) -> usize {
        self.strips * self.width / 4 + 2
    }

    /// Raster position of each unknown.
    pub fn slots(&self) -> &[usize] {
        &self.slots
    }

    /// Nodes in the raster (a multiple of 4).
    pub fn len(&self) -> usize {
        (self.rows + 4) * 4 * self.stride4()
    }

    /// Whether the raster is empty (never: it has at least the padding).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Raster position of grid node `(r, c)`.
    pub fn position(&self, r: usize, c: usize) -> usize {
        (r + 2) * 4 * self.stride4() + 4 + c
    }

    /// The unknowns of `compact` written to their raster positions of `out` (other positions are
    /// left alone).
    pub fn scatter(&self, compact: &[f64], out: &mut [f64]) {
        for (&s, &v) in self.slots.iter().zip(compact) {
            out[s] = v;
        }
    }

    /// The unknowns read from their raster positions.
    pub fn gather(&self, raster: &[f64]) -> Vec<f64> {
        self.slots.iter().map(|&s| raster[s]).collect()
    }

    /// Per raster node: 1 at free unknowns, 0 at fixed ones and outside the domain (the `free`
    /// vector of `grid_mask.wgsl`).
    pub fn free_mask(&self, fixed: &[bool]) -> Vec<f64> {
        let mut m = vec![0.0; self.len()];
        for (&s, &f) in self.slots.iter().zip(fixed) {
            m[s] = if f { 0.0 } else { 1.0 };
        }
        m
    }
}

/// Flags of node `(r, c)` (any integers; `None` outside the grid or the domain).
struct Node {
    inside: bool,
    fixed: bool,
    /// All 8 neighbours in the domain (a row of the Hessian stencils exists).
    interior: bool,
    /// In-domain 4-neighbours.
    deg: u32,
}

fn node(op: &GridOperator, r: isize, c: isize) -> Node {
    let Some(k) = op.unknown_at(r, c) else {
        return Node {
            inside: false,
            fixed: false,
            interior: false,
            deg: 0,
        };
    };
    let mut all8 = true;
    for dr in -1..=1 {
        for dc in -1..=1 {
            all8 &= op.unknown_at(r + dr, c + dc).is_some();
        }
    }
    let deg = [(0, -1), (0, 1), (-1, 0), (1, 0)]
        .iter()
        .filter(|(dr, dc)| op.unknown_at(r + dr, c + dc).is_some())
        .count() as u32;
    Node {
        inside: true,
        fixed: op.fixed()[k],
        interior: all8,
        deg,
    }
}

/// Code words per strip and grid row (`(rows + 2) * strips`) before the spans: two arrays of them
/// for the Hessian kernel (interior bits, then fixed bits), one for the Laplacian ones.
pub fn code_words(energy: Energy, raster: &Raster) -> usize {
    let words = (raster.rows + 2) * raster.strips;
    if energy == Energy::Hessian {
        2 * words
    } else {
        words
    }
}

/// The code words of `op` (grid row `s` of strip `j` at `(s + 1) * strips + j`), in the layout of
/// `grid_hessian.wgsl` or `grid_laplacian.wgsl` by `op`'s energy, followed (at
/// [`code_words`]) per strip by its span: the first grid row holding an unknown in the strip's
/// columns and the last plus 1 (`0, 0` for an empty strip).
///
/// Hessian: word `(s + 1) * strips + j` has bit `t` set when node `(s, width j - 1 + t)` is
/// Hessian-interior (`t = 0 ..= width + 1`); the word `(rows + 2) * strips` further has bit `t`
/// set when node `(s, width j + t)` is fixed. Laplacian: per node `t = 0 ..= 5` (columns `4j - 1
/// ..= 4j + 4`) a nibble `deg | keep << 3` at bit `4t`, then bit `24 + t` for the 4 strip nodes
/// inside the domain and bit `28 + t` for the fixed ones.
pub fn codes(op: &GridOperator, raster: &Raster) -> Vec<u32> {
    let (rows, strips, w) = (raster.rows, raster.strips, raster.width);
    let words = (rows + 2) * strips;
    let spans = code_words(op.energy(), raster);
    let mut out = vec![0u32; spans + 2 * strips];
    for j in 0..strips {
        let has = |r: usize| (0..w).any(|t| op.unknown_at(r as isize, (w * j + t) as isize).is_some());
        if let Some(lo) = (0..rows).find(|&r| has(r)) {
            let hi = (0..rows).rev().find(|&r| has(r)).unwrap_or(lo);
            out[spans + 2 * j] = lo as u32;
            out[spans + 2 * j + 1] = hi as u32 + 1;
        }
    }
    for s in -1..=rows as isize {
        for j in 0..strips {
            let mut code = 0u32;
            let mut fixed = 0u32;
            let c0 = (w * j) as isize;
            for t in 0..w as u32 + 2 {
                let n = node(op, s, c0 - 1 + t as isize);
                match op.energy() {
                    Energy::Hessian => code |= u32::from(n.interior) << t,
                    Energy::Laplacian | Energy::LaplacianNatural => {
                        let keep = n.inside && (op.energy() == Energy::Laplacian || n.deg == 4);
                        code |= (n.deg | u32::from(keep) << 3) << (4 * t);
                    }
                }
            }
            for t in 0..w as u32 {
                let n = node(op, s, c0 + t as isize);
                match op.energy() {
                    Energy::Hessian => fixed |= u32::from(n.fixed) << t,
                    Energy::Laplacian | Energy::LaplacianNatural => {
                        code |= u32::from(n.inside) << (24 + t) | u32::from(n.fixed) << (28 + t);
                    }
                }
            }
            let k = (s + 1) as usize * strips + j;
            out[k] = code;
            if op.energy() == Energy::Hessian {
                out[words + k] = fixed;
            }
        }
    }
    out
}

/// CPU twin of `grid_hessian.wgsl` / `grid_laplacian.wgsl` on the raster: `q` (raster length) gets
/// the operator applied to `p` (raster length, 0 outside the domain) exactly as the kernels form it
/// from the code words, strip by strip (the positions the kernels write; others are left alone).
/// With `fixed`, the stencil reads `p` with the fixed nodes zeroed (`grid_mask.wgsl`).
#[allow(clippy::too_many_arguments)]
pub fn apply_codes(
    energy: Energy,
    raster: &Raster,
    codes: &[u32],
    (c_q, c_m): (f64, f64),
    free: Option<&[f64]>,
    p: &[f64],
    q: &mut [f64],
) {
    let pm: Vec<f64> = match free {
        Some(f) => p.iter().zip(f).map(|(a, b)| a * b).collect(),
        None => p.to_vec(),
    };
    let w = 4 * raster.stride4() as isize;
    // Value of pm at grid node (s, c) relative to a raster origin; padding is 0.
    let at = |s: isize, c: isize| pm[((s + 2) * w + 4 + c) as usize];
    let strips = raster.strips;
    let code = |s: isize, j: usize| codes[(s + 1) as usize * strips + j];
    let spans = &codes[code_words(energy, raster)..];
    let words = (raster.rows + 2) * strips;
    for r in 0..raster.rows as isize {
        for j in 0..strips {
            if r < spans[2 * j] as isize || r >= spans[2 * j + 1] as isize {
                continue;
            }
            let wd = raster.width;
            let c0 = (wd * j) as isize;
            let own = code(r, j);
            let mut y = vec![0.0; wd];
            match energy {
                Energy::Hessian => {
                    // S at rows r - 1 ..= r + 1, nodes c0 - 1 ..= c0 + width: (xx, yy, xy).
                    let mut sv = vec![vec![[0.0; 3]; wd + 2]; 3];
                    for (i, row) in sv.iter_mut().enumerate() {
                        let s = r - 1 + i as isize;
                        let cw = code(s, j);
                        for (t, v) in row.iter_mut().enumerate() {
                            if cw >> t & 1 == 1 {
                                let c = c0 - 1 + t as isize;
                                *v = [
                                    at(s, c - 1) - 2.0 * at(s, c) + at(s, c + 1),
                                    at(s - 1, c) - 2.0 * at(s, c) + at(s + 1, c),
                                    0.25 * (at(s + 1, c + 1) + at(s - 1, c - 1) - at(s + 1, c - 1) - at(s - 1, c + 1)),
                                ];
                            }
                        }
                    }
                    for (t, yt) in y.iter_mut().enumerate() {
                        let t = t + 1;
                        let xx = sv[1][t - 1][0] - 2.0 * sv[1][t][0] + sv[1][t + 1][0];
                        let yy = sv[0][t][1] - 2.0 * sv[1][t][1] + sv[2][t][1];
                        let xy = 0.5 * (sv[2][t + 1][2] + sv[0][t - 1][2] - sv[2][t - 1][2] - sv[0][t + 1][2]);
                        *yt = c_q * (xx + yy + xy) + c_m * at(r, c0 + t as isize - 1);
                    }
                }
                Energy::Laplacian | Energy::LaplacianNatural => {
                    let mut kv = [[0.0; 6]; 3];
                    for (i, row) in kv.iter_mut().enumerate() {
                        let s = r - 1 + i as isize;
                        let cw = code(s, j);
                        for (t, v) in row.iter_mut().enumerate() {
                            let nib = cw >> (4 * t) & 15;
                            if nib & 8 != 0 {
                                let c = c0 - 1 + t as isize;
                                let sum = at(s, c - 1) + at(s, c + 1) + at(s - 1, c) + at(s + 1, c);
                                *v = sum - f64::from(nib & 7) * at(s, c);
                            }
                        }
                    }
                    for (t, yt) in y.iter_mut().enumerate() {
                        if own >> (24 + t) & 1 == 1 {
                            let u = t + 1;
                            let deg = f64::from(own >> (4 * u) & 7);
                            let s = kv[1][u - 1] + kv[1][u + 1] + kv[0][u] + kv[2][u] - deg * kv[1][u];
                            *yt = c_q * s + c_m * at(r, c0 + t as isize);
                        }
                    }
                }
            }
            let (fixed_word, fixed_bit) = if energy == Energy::Hessian {
                (codes[words + (r + 1) as usize * strips + j], 0)
            } else {
                (own, 28)
            };
            for (t, yt) in y.iter().enumerate() {
                let pos = raster.position(r as usize, 0) as isize + c0 + t as isize;
                let pos = pos as usize;
                q[pos] = if free.is_some() && fixed_word >> (fixed_bit + t) & 1 == 1 {
                    p[pos]
                } else {
                    *yt
                };
            }
        }
    }
}
