//! Fill-reducing orderings for the sparse Cholesky factor of [`crate::DirectSolver`].
//!
//! [`nested_dissection`] orders the unknowns of a system whose unknowns have positions (grid
//! nodes, mesh vertices) by geometric nested dissection (George 1973): a part is split in two
//! halves at the median of the positions projected on an axis or a diagonal, the unknowns of one
//! half coupled to the other (the separator) are ordered last, and the halves without the
//! separator are ordered the same way, down to [`ND_LEAF`] unknowns. Eliminating one half never
//! fills the other, so the factor's fill stays within each half and its separator. The splits
//! run across the axes for the 25-point `hessian` stencil (a separator of two lines, where a
//! diagonal one takes four diagonal lines), across the diagonals for the 13-point `laplacian`
//! stencils (whose reach `|dx| + |dy| <= 2` makes a diagonal separator two diagonal lines,
//! about 0.7 times as many nodes as two axis lines); within the family, each part keeps the
//! direction with the smallest separator.
//!
//! Measured on the disk with two holes at 1024^2 (632,837 unknowns, alpha 1e-3, one core,
//! against faer's default approximate minimum degree in the same run; one-off timing of
//! [`crate::DirectSolver`] and `cargo run --release -p glatt-core --example gmg_bench`):
//! - `hessian`: 134 million factor non-zeros instead of 213 million; factorisation 4.0-4.2 s
//!   instead of 9.6-11.1 s; ordering and analysis 0.35 + 0.4 s instead of 1.6-1.8 s.
//! - `laplacian`: 77 million instead of 115 million; 1.75-1.85 s instead of 4.2-4.4 s;
//!   0.35 + 0.3 s instead of 1.1 s.
//!
//! On the shared meshes (up to 26,000 vertices) the same splits fill more than minimum degree
//! (face: 5.0 million instead of 3.8 million non-zeros, beetle 2.8 instead of 1.9), so glatt
//! orders only grid systems this way.

use crate::error::{GlattError, Result};
use crate::sparse::CsrMatrix;

/// Parts of at most this many unknowns are not split further.
pub const ND_LEAF: usize = 64;

/// The positions [`nested_dissection`] takes for grid nodes `(row, col)`: `[col, row, 0]`.
pub fn grid_positions(nodes: &[(usize, usize)]) -> Vec<[f64; 3]> {
    nodes.iter().map(|&(r, c)| [c as f64, r as f64, 0.0]).collect()
}

/// A part split in two halves that no entry couples, and the separator between them.
struct Split {
    first: Vec<usize>,
    second: Vec<usize>,
    separator: Vec<usize>,
}

/// The directions a part may be split across: the three axes, then the diagonals `e_u + e_v`
/// and `e_u - e_v` of each pair of axes `u < v`.
const DIRECTIONS: [[f64; 3]; 9] = [
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [1.0, 1.0, 0.0],
    [1.0, -1.0, 0.0],
    [1.0, 0.0, 1.0],
    [1.0, 0.0, -1.0],
    [0.0, 1.0, 1.0],
    [0.0, 1.0, -1.0],
];

fn project(p: &[f64; 3], e: &[f64; 3]) -> f64 {
    p[0] * e[0] + p[1] * e[1] + p[2] * e[2]
}

/// Splits `ids` at the median of `positions` projected on `direction`: below the median first
/// (up to it where nothing lies below: ties at the smallest value), the rest second; the
/// separator is whichever half's unknowns coupled to the other half are fewer. Only unknowns
/// within `reach` (the largest projected length of an entry of the matrix) of the median can be
/// coupled across. `None` when a half is empty. `side` is all 0 on entry and on return.
fn split_along(
    ids: &[usize],
    positions: &[[f64; 3]],
    direction: &[f64; 3],
    reach: f64,
    (row_ptr, col_idx): (&[usize], &[u32]),
    side: &mut [u8],
) -> Option<Split> {
    let mut keyed: Vec<(f64, usize)> = ids.iter().map(|&k| (project(&positions[k], direction), k)).collect();
    let mid = keyed.len() / 2;
    keyed.select_nth_unstable_by(mid, |p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)));
    let median = keyed[mid].0;
    let strict = keyed.iter().any(|&(t, _)| t < median);
    let in_first = |t: f64| if strict { t < median } else { t <= median };
    let (mut first, mut second): (Vec<usize>, Vec<usize>) = (Vec::new(), Vec::new());
    let mut band: Vec<(bool, usize)> = Vec::new();
    for &(t, k) in &keyed {
        let f = in_first(t);
        side[k] = if f { 1 } else { 2 };
        if f {
            first.push(k);
        } else {
            second.push(k);
        }
        if (t - median).abs() <= reach {
            band.push((f, k));
        }
    }
    let coupled = |k: usize, other: u8| {
        col_idx[row_ptr[k]..row_ptr[k + 1]]
            .iter()
            .any(|&j| side[j as usize] == other)
    };
    let boundary_first: Vec<usize> = band
        .iter()
        .filter(|&&(f, k)| f && coupled(k, 2))
        .map(|&(_, k)| k)
        .collect();
    let boundary_second: Vec<usize> = band
        .iter()
        .filter(|&&(f, k)| !f && coupled(k, 1))
        .map(|&(_, k)| k)
        .collect();
    for &k in ids {
        side[k] = 0;
    }
    if first.is_empty() || second.is_empty() {
        return None;
    }
    let (half, separator) = if boundary_first.len() <= boundary_second.len() {
        (&mut first, boundary_first)
    } else {
        (&mut second, boundary_second)
    };
    // Mark the separator to drop it from its half.
    for &k in &separator {
        side[k] = 1;
    }
    half.retain(|&k| side[k] == 0);
    for &k in &separator {
        side[k] = 0;
    }
    Some(Split {
        first,
        second,
        separator,
    })
}

/// A part of the unknowns still to be ordered, or a separator to append.
enum Task {
    Split(Vec<usize>),
    Append(Vec<usize>),
}

/// Geometric nested dissection of the pattern of `a` (square and structurally symmetric), the
/// unknowns at `positions`: returns `perm` with `perm[k]` the unknown eliminated `k`-th.
///
/// Each part of more than [`ND_LEAF`] unknowns is split at the median of its positions projected
/// on each direction of one family, the axes or the diagonals (whichever band of coupled
/// unknowns is narrower for the entries of `a`, decided once), keeping the direction whose
/// separator is smallest; a separator is whichever half's unknowns coupled to the other half (by
/// an entry of `a`) are fewer. Parts order first, second, then their separator; a part whose
/// positions project to one point in every direction of the family is not split. Leaves and
/// unsplit parts are in ascending order. Deterministic: the same input gives the same order.
pub fn nested_dissection(a: &CsrMatrix, positions: &[[f64; 3]]) -> Result<Vec<usize>> {
    let n = a.square_dim("an ordering")?;
    if positions.len() != n {
        return Err(GlattError::LengthMismatch {
            what: "positions of the unknowns".into(),
            expected: n,
            got: positions.len(),
        });
    }
    for (i, p) in positions.iter().enumerate() {
        if let Some(&x) = p.iter().find(|x| !x.is_finite()) {
            return Err(GlattError::NonFinite {
                what: "position of an unknown".into(),
                index: i,
                value: x,
            });
        }
    }
    let (row_ptr, col_idx) = (a.row_ptr(), a.col_idx());
    // side[k]: 0 outside the part being split, 1 in its first half, 2 in its second.
    let mut side = vec![0u8; n];
    let mut order = Vec::with_capacity(n);
    let mut tasks = vec![Task::Split((0..n).collect())];
    // Per direction, the largest projected length of an entry.
    let mut reaches = [0.0f64; 9];
    for i in 0..n {
        for &j in &col_idx[row_ptr[i]..row_ptr[i + 1]] {
            let j = j as usize;
            let dp = [
                positions[i][0] - positions[j][0],
                positions[i][1] - positions[j][1],
                positions[i][2] - positions[j][2],
            ];
            for (r, e) in reaches.iter_mut().zip(&DIRECTIONS) {
                *r = r.max(project(&dp, e).abs());
            }
        }
    }
    // Every part is split across the axes or every part across the diagonals, whichever band
    // is narrower: a separator holds the unknowns within the reach of the median, so for a given
    // density of unknowns its size grows with `reach / |e|` (25-point stencil: 2 along an axis,
    // 4 / sqrt 2 along a diagonal; 13-point `laplacian` stencils: 2 and 2 / sqrt 2).
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in positions {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    // Directions along an axis in which no position varies (z of a planar domain) are no
    // directions of their own: a diagonal with z splits as the axis alone.
    let usable: Vec<bool> = DIRECTIONS
        .iter()
        .map(|e| (0..3).all(|i| e[i] == 0.0 || hi[i] > lo[i]))
        .collect();
    let band = |diagonal: bool| {
        DIRECTIONS
            .iter()
            .zip(&reaches)
            .zip(&usable)
            .filter(|((e, _), &u)| u && (e.iter().filter(|x| **x != 0.0).count() > 1) == diagonal)
            .map(|((e, r), _)| r / project(e, e).sqrt())
            .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))))
    };
    let diagonal = matches!((band(true), band(false)), (Some(d), Some(a)) if d < a);
    // Positions are rounded: a band a little wider keeps every coupled unknown in it.
    for r in &mut reaches {
        *r *= 1.0 + 1e-9;
    }
    while let Some(task) = tasks.pop() {
        let ids = match task {
            Task::Append(ids) => {
                order.extend(ids);
                continue;
            }
            Task::Split(ids) => ids,
        };
        if ids.len() <= ND_LEAF {
            // Ascending: memory order.
            let start = order.len();
            order.extend(ids);
            order[start..].sort_unstable();
            continue;
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for &k in &ids {
            for d in 0..3 {
                lo[d] = lo[d].min(positions[k][d]);
                hi[d] = hi[d].max(positions[k][d]);
            }
        }
        // The directions of the family along which the part's positions vary.
        let mut best: Option<Split> = None;
        for (d, e) in DIRECTIONS.iter().enumerate() {
            if (d >= 3) != diagonal || !usable[d] || (0..3).all(|i| e[i] == 0.0 || hi[i] <= lo[i]) {
                continue;
            }
            if let Some(split) = split_along(&ids, positions, e, reaches[d], (row_ptr, col_idx), &mut side) {
                if best.as_ref().is_none_or(|b| split.separator.len() < b.separator.len()) {
                    best = Some(split);
                }
            }
        }
        let Some(Split {
            first,
            second,
            separator,
        }) = best
        else {
            // Every position of the part projects to one point: not split, in memory order.
            let start = order.len();
            order.extend(ids);
            order[start..].sort_unstable();
            continue;
        };
        tasks.push(Task::Append(separator));
        tasks.push(Task::Split(second));
        tasks.push(Task::Split(first));
    }
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Discretization, Energy, GridDomain};

    fn positions(g: &GridDomain) -> Vec<[f64; 3]> {
        grid_positions(g.nodes())
    }

    #[test]
    fn nested_dissection_is_a_permutation_with_a_separator_last() {
        // Wider than tall: the first split is at the median column.
        let g = GridDomain::from_fn(33, 40, 1.0 / 39.0, |x, y| (x - 0.6).hypot(y - 0.4) < 0.45).expect("grid");
        let q = g.energy_matrix(Energy::Hessian).expect("hessian");
        let perm = nested_dissection(&q, &positions(&g)).expect("ordering");
        let n = q.nrows();
        let mut seen = vec![false; n];
        for &k in &perm {
            assert!(!seen[k], "unknown {k} twice");
            seen[k] = true;
        }
        assert!(seen.iter().all(|&s| s));
        // The top separator: the unknowns of one half coupled to the other, two columns wide
        // (the 25-point stencil reaches two nodes), ordered last.
        let nodes = g.nodes();
        let mut cols: Vec<usize> = nodes.iter().map(|&(_, c)| c).collect();
        cols.sort_unstable();
        let m = cols[n / 2];
        let neighbours = |k: usize| q.row(k).map(|(j, _)| j).collect::<Vec<usize>>();
        let boundary = |left: bool| -> Vec<usize> {
            (0..n)
                .filter(|&k| (nodes[k].1 < m) == left && neighbours(k).iter().any(|&j| (nodes[j].1 < m) != left))
                .collect()
        };
        let (b1, b2) = (boundary(true), boundary(false));
        let separator = if b1.len() <= b2.len() { b1 } else { b2 };
        assert!(separator.len() > 20, "separator of {}", separator.len());
        let mut tail = perm[n - separator.len()..].to_vec();
        tail.sort_unstable();
        assert_eq!(tail, separator);
        let (c0, c1) = separator
            .iter()
            .fold((usize::MAX, 0), |(a, b), &k| (a.min(nodes[k].1), b.max(nodes[k].1)));
        assert_eq!(c1 - c0, 1, "separator spans columns {c0}..={c1}");
        // The rest splits into two uncoupled halves.
        let in_tail: Vec<bool> = (0..n).map(|k| tail.binary_search(&k).is_ok()).collect();
        for k in (0..n).filter(|&k| !in_tail[k]) {
            for j in neighbours(k).into_iter().filter(|&j| !in_tail[j]) {
                assert_eq!(nodes[k].1 < m, nodes[j].1 < m, "halves coupled at {k}, {j}");
            }
        }
    }

    #[test]
    fn nested_dissection_fills_less_than_minimum_degree_on_grids() {
        let g = GridDomain::from_fn(128, 128, 1.0 / 127.0, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45).expect("grid");
        for energy in [Energy::Hessian, Energy::Laplacian] {
            let q = g.energy_matrix(energy).expect("energy");
            let (a, _, _) = q.with_diagonal_component(&g.mass_diagonal()).expect("system");
            let perm = nested_dissection(&a, &positions(&g)).expect("ordering");
            let nd = crate::DirectSolver::factor_nonzeros_ordered(&a, Some(&perm)).expect("analysis");
            let amd = crate::DirectSolver::factor_nonzeros_ordered(&a, None).expect("analysis");
            let natural = crate::DirectSolver::factor_nonzeros_ordered(&a, Some(&(0..a.nrows()).collect::<Vec<_>>()))
                .expect("analysis");
            println!("{energy}: nested dissection {nd}, minimum degree {amd}, natural {natural}");
            assert!(
                nd < amd && 3 * nd < 2 * natural,
                "{energy} factor non-zeros: nested dissection {nd}, minimum degree {amd}, natural {natural}"
            );
        }
    }

    #[test]
    fn a_corridor_one_node_wide_is_split_too() {
        // One row: the diagonal family of the laplacian stencil still varies along it.
        let g = GridDomain::from_fn(1, 200, 1.0 / 199.0, |_, _| true).expect("grid");
        let q = g.energy_matrix(Energy::Laplacian).expect("laplacian");
        let perm = nested_dissection(&q, &positions(&g)).expect("ordering");
        let mut sorted = perm.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..200).collect::<Vec<_>>());
        let last = g.nodes()[perm[199]].1;
        assert!((90..=110).contains(&last), "last unknown at column {last}");
    }

    #[test]
    fn nested_dissection_checks_its_input() {
        let g = GridDomain::from_fn(12, 12, 1.0 / 11.0, |_, _| true).expect("grid");
        let q = g.energy_matrix(Energy::Laplacian).expect("laplacian");
        let mut p = positions(&g);
        assert!(matches!(
            nested_dissection(&q, &p[1..]),
            Err(GlattError::LengthMismatch { .. })
        ));
        p[3][1] = f64::NAN;
        assert!(matches!(
            nested_dissection(&q, &p),
            Err(GlattError::NonFinite { index: 3, .. })
        ));
        // Every unknown at one point: one part, in the given order.
        let same = vec![[0.5, 0.5, 0.0]; q.nrows()];
        assert_eq!(
            nested_dissection(&q, &same).expect("ordering"),
            (0..q.nrows()).collect::<Vec<_>>()
        );
    }
}
