//! Galerkin products `P^T A P` of a grid level by translation.
//!
//! In the interior of a masked grid every row of the level's operator `A` is one stencil (the
//! same column offsets and the same values), and every row of the prolongation `P` of a given
//! parity `(row mod 2, col mod 2)` has the same coarse offsets and weights. A coarse row whose
//! fine rows (those of `P^T`) and their neighbours are all such rows is then the translate of
//! any other: [`CsrMatrix::galerkin_sets`] computes it from the same terms in the same order
//! (columns ascend with the grid's row-major order, which a translation keeps), so its values
//! are equal bit for bit. [`grid_galerkin`] computes one of these rows and every other row
//! (near the mask, the grid's edge, constrained rows) by [`CsrMatrix::galerkin_rows`], and
//! writes the regular rows as translates: the interior, most of a large level, costs a copy.

use crate::error::Result;
use crate::par::{map_blocks, row_blocks, PRODUCT_BLOCKS};
use crate::sparse::CsrMatrix;

/// Rows of `A` sampled (evenly spaced) to find its interior stencil: the sampled row equal to
/// the most others.
const SAMPLE_ROWS: usize = 64;

/// A grid position's offset from another.
fn offset(to: (usize, usize), from: (usize, usize)) -> (i64, i64) {
    (to.0 as i64 - from.0 as i64, to.1 as i64 - from.1 as i64)
}

/// The Galerkin products `P^T A_s P` of the value sets `sets` on `A`'s pattern (empty: `A`'s
/// own values), as [`CsrMatrix::galerkin_sets`] returns them and equal to them bit for bit
/// (module docs): `fine` holds the grid position of each of `A`'s unknowns (row-major
/// ascending) and `coarse` that of each of `P`'s columns in the coarse grid of `coarse_dims`
/// `(rows, cols)` (row-major ascending), in the coordinates `P` was built in (up to an even
/// shift of the fine positions, which keeps parities and offsets). Errors as
/// [`CsrMatrix::galerkin_sets`] does. Also returns how many rows were translates.
pub(super) fn grid_galerkin(
    a: &CsrMatrix,
    p: &CsrMatrix,
    sets: &[&[f64]],
    fine: &[(usize, usize)],
    coarse: &[(usize, usize)],
    coarse_dims: (usize, usize),
) -> Result<(CsrMatrix, Vec<Vec<f64>>, usize)> {
    let n = a.nrows();
    let nc = p.ncols();
    let own = [a.values()];
    let vals: &[&[f64]] = if sets.is_empty() { &own } else { sets };
    let shapes_fit = a.ncols() == n
        && p.nrows() == n
        && fine.len() == n
        && coarse.len() == nc
        && vals.iter().all(|v| v.len() == a.nnz())
        && coarse.iter().all(|&(r, c)| r < coarse_dims.0 && c < coarse_dims.1);
    if !shapes_fit || n == 0 || nc == 0 {
        // The general product reports what does not fit (or has nothing to translate).
        let (product, rest) = a.galerkin_sets(p, sets)?;
        return Ok((product, rest, 0));
    }
    let (ap, ac, av) = (a.row_ptr(), a.col_idx(), vals);
    let (pp, pc, pv) = (p.row_ptr(), p.col_idx(), p.values());
    let parity = |k: usize| (fine[k].0 % 2) * 2 + fine[k].1 % 2;
    // Rows of P: per parity the first of the most entries is the reference; a row is regular
    // when it has the reference's coarse offsets (from its position halved) and weights.
    let mut p_ref = [usize::MAX; 4];
    for k in 0..n {
        let q = parity(k);
        if p_ref[q] == usize::MAX || pp[k + 1] - pp[k] > pp[p_ref[q] + 1] - pp[p_ref[q]] {
            p_ref[q] = k;
        }
    }
    let half = |k: usize| (fine[k].0 / 2, fine[k].1 / 2);
    let p_same = |k: usize, r: usize| {
        pp[k + 1] - pp[k] == pp[r + 1] - pp[r]
            && (pp[k]..pp[k + 1]).zip(pp[r]..pp[r + 1]).all(|(e, f)| {
                pv[e].to_bits() == pv[f].to_bits()
                    && offset(coarse[pc[e] as usize], half(k)) == offset(coarse[pc[f] as usize], half(r))
            })
    };
    // Flags of the fine rows, by blocks of A's rows on the machine's cores.
    let blocks = row_blocks(ap, PRODUCT_BLOCKS);
    let flags =
        |f: &(dyn Fn(usize) -> bool + Sync)| map_blocks(&blocks, |rows| rows.map(f).collect::<Vec<bool>>()).concat();
    let p_regular = flags(&|k| p_same(k, p_ref[parity(k)]));
    // Rows of A: the sampled row equal to the most sampled rows is the stencil.
    let a_same = |k: usize, r: usize| {
        ap[k + 1] - ap[k] == ap[r + 1] - ap[r]
            && (ap[k]..ap[k + 1]).zip(ap[r]..ap[r + 1]).all(|(e, f)| {
                offset(fine[ac[e] as usize], fine[k]) == offset(fine[ac[f] as usize], fine[r])
                    && av.iter().all(|v| v[e].to_bits() == v[f].to_bits())
            })
    };
    let samples: Vec<usize> = (0..SAMPLE_ROWS.min(n))
        .map(|i| (2 * i + 1) * n / (2 * SAMPLE_ROWS.min(n)))
        .collect();
    let a_ref = samples
        .iter()
        .map(|&r| (samples.iter().filter(|&&s| a_same(s, r)).count(), r))
        .fold((0, 0), |best, cand| if cand.0 > best.0 { cand } else { best })
        .1;
    // A fine row is regular when it is the stencil and it and its neighbours' rows of P are
    // regular (its row of A P is then the translate of the reference's).
    let regular =
        flags(&|k| p_regular[k] && a_same(k, a_ref) && ac[ap[k]..ap[k + 1]].iter().all(|&l| p_regular[l as usize]));
    drop(p_regular);
    // A coarse row is regular when every fine row reaching it is regular and as many reach it
    // as reach a coarse node in the interior (one per reference entry of each parity): each
    // parity and offset then reaches it from exactly one fine node, the interior's box.
    let interior: usize = p_ref
        .iter()
        .filter(|&&r| r != usize::MAX)
        .map(|&r| pp[r + 1] - pp[r])
        .sum();
    let (mut reach, mut good) = (vec![0usize; nc], vec![0usize; nc]);
    for k in 0..n {
        for &c in &pc[pp[k]..pp[k + 1]] {
            reach[c as usize] += 1;
            good[c as usize] += usize::from(regular[k]);
        }
    }
    drop(regular);
    let regular: Vec<bool> = (0..nc).map(|i| reach[i] == interior && good[i] == interior).collect();
    drop((reach, good));
    let Some(first) = regular.iter().position(|&t| t) else {
        let (product, rest) = a.galerkin_sets(p, sets)?;
        return Ok((product, rest, 0));
    };
    // Computed: the first regular row (the reference) and every irregular one.
    let translated: Vec<bool> = (0..nc).map(|i| regular[i] && i != first).collect();
    drop(regular);
    let computed: Vec<u32> = (0..nc as u32).filter(|&i| !translated[i as usize]).collect();
    let (rest, rest_sets) = a.galerkin_rows(p, sets, &computed)?;
    let at = computed.partition_point(|&i| (i as usize) < first);
    let copies = nc - computed.len();
    drop(computed);
    // The reference row's columns as coarse offsets; its translates' columns lie among the
    // coarse nodes (a column outside them would be an error of `from_translates`, not a row).
    let range = rest.row_ptr()[at]..rest.row_ptr()[at + 1];
    let offsets: Vec<(i64, i64)> = rest.col_idx()[range.clone()]
        .iter()
        .map(|&j| offset(coarse[j as usize], coarse[first]))
        .collect();
    let (cr, cc) = coarse_dims;
    let mut index = vec![u32::MAX; cr * cc];
    coarse
        .iter()
        .enumerate()
        .for_each(|(i, &(r, c))| index[r * cc + c] = i as u32);
    let column = |i: usize, o: (i64, i64)| {
        let (r, c) = (coarse[i].0 as i64 + o.0, coarse[i].1 as i64 + o.1);
        if r < 0 || c < 0 || r >= cr as i64 || c >= cc as i64 {
            return u32::MAX;
        }
        index[r as usize * cc + c as usize]
    };
    let rest_sets: Vec<&[f64]> = std::iter::once(rest.values())
        .chain(rest_sets.iter().map(Vec::as_slice))
        .collect();
    let r0_sets: Vec<&[f64]> = rest_sets.iter().map(|v| &v[range.clone()]).collect();
    let (product, values) = CsrMatrix::from_translates(
        nc,
        &translated,
        (|i, j| column(i, offsets[j]), &r0_sets),
        (&rest, &rest_sets),
    )?;
    Ok((product, values, copies))
}

#[cfg(test)]
mod tests {
    use super::super::{GridMultigrid, MultigridOptions};
    use super::*;
    use crate::energy::{Discretization, Energy};
    use crate::grid::{disk_two_holes, GridDomain};

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The hierarchy of `a` with the components `comps` (the energy's and the mass's values on
    /// `a`'s pattern) of a domain of `dims` `(rows, cols)`.
    fn hierarchy(g: &GridDomain, dims: (usize, usize), a: &CsrMatrix, comps: &[&[f64]]) -> GridMultigrid {
        let opts = MultigridOptions {
            coarsest_size: 40,
            ..Default::default()
        };
        GridMultigrid::with_components(dims.0, dims.1, g.nodes(), a, comps, &opts).expect("hierarchy")
    }

    /// Every level of a hierarchy built by translation equals the general Galerkin products of
    /// the level above, operator and components bit for bit, for the three energies on a disk
    /// with two holes and on a full rectangle (whose levels take margins: the positions passed
    /// here are the levels' own, unshifted, where the build passed shifted ones), and over half
    /// the first coarse level's rows are translates. With one interior unknown's data term
    /// changed (as a constraint does) the products still agree.
    #[test]
    fn translated_products_equal_the_general_products_bit_for_bit() {
        let disk = disk_two_holes(150);
        let rect = GridDomain::new(64, 80, 1.0 / 79.0, vec![true; 64 * 80]).expect("rectangle");
        // The poked unknowns lie well inside each domain.
        for (g, dims, poked) in [(disk, (150, 150), (62, 31)), (rect, (64, 80), (30, 41))] {
            for energy in [Energy::Hessian, Energy::Laplacian, Energy::LaplacianNatural] {
                let q = g.energy_matrix(energy).expect("Q");
                let m = CsrMatrix::from_diagonal(&g.mass_diagonal());
                let pattern = q.add_scaled(1.0, &m, 0.0).expect("pattern");
                let (_, qv, mut mv) = q.with_diagonal_component(&g.mass_diagonal()).expect("components");
                for poke in [false, true] {
                    if poke {
                        // One interior unknown with a heavy data term (an interpolation constraint).
                        let k = g.nodes().iter().position(|&rc| rc == poked).expect("interior");
                        let d = pattern.position(k, k).expect("diagonal");
                        mv[d] *= 1e3;
                    }
                    let mut a = pattern.clone();
                    for ((v, q), m) in a.values_mut().iter_mut().zip(&qv).zip(&mv) {
                        *v = 1e-3 * q + (1.0 - 1e-3) * m;
                    }
                    let mg = hierarchy(&g, dims, &a, &[&qv, &mv]);
                    assert!(mg.levels.len() >= 3, "{energy:?}");
                    let mut above = (a.clone(), vec![qv.clone(), mv.clone()], g.nodes().to_vec());
                    for (k, l) in mg.levels.iter().enumerate() {
                        let sets: Vec<&[f64]> = std::iter::once(above.0.values())
                            .chain(above.1.iter().map(Vec::as_slice))
                            .collect();
                        let (want, want_rest) = above.0.galerkin_sets(&l.p, &sets).expect("general");
                        let what = format!("{energy:?}, level {}, poke {poke}", k + 1);
                        assert_eq!(want.row_ptr(), l.a.row_ptr(), "{what}");
                        assert_eq!(want.col_idx(), l.a.col_idx(), "{what}");
                        assert_eq!(bits(want.values()), bits(l.a.values()), "{what}");
                        assert_eq!(want_rest.len(), l.components.len(), "{what}");
                        for (w, c) in want_rest.iter().zip(&l.components) {
                            assert_eq!(bits(w), bits(c), "{what}");
                        }
                        let coarse = l.grid.positions();
                        let (again, again_rest, copies) =
                            grid_galerkin(&above.0, &l.p, &sets, &above.2, &coarse, (l.grid.rows, l.grid.cols))
                                .expect("translated");
                        assert_eq!(again, want, "{what}");
                        assert!(
                            again_rest.iter().zip(&want_rest).all(|(x, y)| bits(x) == bits(y)),
                            "{what}"
                        );
                        if k == 0 {
                            assert!(
                                copies * 2 > l.a.nrows(),
                                "{what}: {copies} of {} translated",
                                l.a.nrows()
                            );
                        }
                        above = ((*l.a).clone(), l.components.clone(), coarse);
                    }
                }
            }
        }
    }

    /// The poked row's coarse neighbours are computed: their values differ from the interior's
    /// translate, which a copy would have given them.
    #[test]
    fn an_irregular_interior_row_is_not_translated() {
        let size = 96;
        let g = disk_two_holes(size);
        let q = g.energy_matrix(Energy::Hessian).expect("Q");
        let (mut a, _, _) = q.with_diagonal_component(&g.mass_diagonal()).expect("pattern");
        let plain = a.clone();
        // (40, 20) lies well inside the disk, away from the holes.
        let k = g.nodes().iter().position(|&rc| rc == (40, 20)).expect("interior");
        let d = a.position(k, k).expect("diagonal");
        a.values_mut()[d] *= 2.0;
        let (p, (cr, cc), coarse) =
            super::super::prolongation(size, size, g.nodes(), super::super::Prolongation::Cubic).expect("P");
        let (x, _, cx) = grid_galerkin(&plain, &p, &[], g.nodes(), &coarse, (cr, cc)).expect("plain");
        let (y, _, cy) = grid_galerkin(&a, &p, &[], g.nodes(), &coarse, (cr, cc)).expect("poked");
        assert_eq!(y, a.galerkin_sets(&p, &[]).expect("general").0);
        assert!(cy < cx, "{cy} translates with the poked row, {cx} without");
        assert_ne!(x.values(), y.values());
    }
}
