//! CPU twins of the kernels, in f64: the same arithmetic as the WGSL, one function per kernel,
//! used for the host-side f64 residual of every GPU solve and as the reference in the tests.

use crate::layout::{FIXED_BIT, OUTSIDE, S_ALPHA, S_BETA, S_PQ, S_RR, S_RZ, S_TARGET, T_ACTIVE, T_BREAKDOWN, T_ITERS};
use glatt_core::{Energy, GridDomain, LinearOperator};

/// The matrix-free grid operator `y = c_q S^T W S u + c_m u` with fixed (Dirichlet) nodes, the CPU
/// twin of `grid_hessian.wgsl` and `grid_laplacian.wgsl`.
///
/// - `hessian`: `S = [Sxx; Syy; sqrt(2) Sxy]` at Hessian-interior nodes (`H = S / h^2`), so with
///   `c_q = alpha / h^2`, `c_m = (1 - alpha) h^2` it is `alpha Q_H + (1 - alpha) M`,
///   `Q_H = h^2 H^T H`, `M = h^2 I` (paper Appendix A).
/// - `laplacian`: `S = K` the 5-point graph Laplacian of the mask, `Q_L = K^T K / h^2`.
/// - `laplacian-natural`: `S = K` restricted to rows whose 4 neighbours are in the domain, `Q_Ln`.
///
/// At fixed nodes `u` enters as 0 and the row is the identity, `y_k = u_k`: the operator
/// `P A P + (I - P)` whose free block is the reduced interpolation system.
#[derive(Debug, Clone)]
pub struct GridOperator {
    rows: usize,
    cols: usize,
    /// Per grid node: unknown index or [`OUTSIDE`].
    index: Vec<u32>,
    /// Per unknown: fixed?
    fixed: Vec<bool>,
    energy: Energy,
    c_q: f64,
    c_m: f64,
}

impl GridOperator {
    /// The operator on `domain` for `energy` with coefficients `c_q`, `c_m` and the fixed unknowns
    /// flagged in `fixed` (length `n`, or empty for none).
    pub fn new(domain: &GridDomain, energy: Energy, c_q: f64, c_m: f64, fixed: &[bool]) -> Self {
        let n = domain.num_unknowns();
        Self {
            rows: domain.rows(),
            cols: domain.cols(),
            index: domain.index_grid().to_vec(),
            fixed: if fixed.is_empty() {
                vec![false; n]
            } else {
                fixed.to_vec()
            },
            energy,
            c_q,
            c_m,
        }
    }

    /// Changes the coefficients `c_q`, `c_m`.
    pub fn set_coefficients(&mut self, c_q: f64, c_m: f64) {
        self.c_q = c_q;
        self.c_m = c_m;
    }

    /// The coefficients `(c_q, c_m)`.
    pub fn coefficients(&self) -> (f64, f64) {
        (self.c_q, self.c_m)
    }

    /// Per unknown, whether it is fixed.
    pub fn fixed(&self) -> &[bool] {
        &self.fixed
    }

    /// Grid `(rows, cols)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// The energy.
    pub fn energy(&self) -> Energy {
        self.energy
    }

    /// The unknown at grid node `(r, c)`; `None` outside the grid or the domain.
    pub fn unknown_at(&self, r: isize, c: isize) -> Option<usize> {
        self.at(r, c)
    }

    fn at(&self, r: isize, c: isize) -> Option<usize> {
        if r < 0 || c < 0 || r as usize >= self.rows || c as usize >= self.cols {
            return None;
        }
        let v = self.index[r as usize * self.cols + c as usize];
        (v != OUTSIDE).then_some(v as usize)
    }

    /// The index grid as uploaded: unknown index, with [`FIXED_BIT`] set at fixed nodes, [`OUTSIDE`] outside.
    pub fn device_index_grid(&self) -> Vec<u32> {
        self.index
            .iter()
            .map(|&v| {
                if v != OUTSIDE && self.fixed[v as usize] {
                    v | FIXED_BIT
                } else {
                    v
                }
            })
            .collect()
    }

    /// Calls `f(weight, row)` for each row of `S` at node `(r, c)`, `row` listing
    /// `(unknown, coefficient)`; `weight` is the row's factor in `S^T W S` (1, or 2 for the `Sxy`
    /// row of the Hessian). No allocation: this runs once per node per application.
    fn for_each_row(&self, r: isize, c: isize, mut f: impl FnMut(f64, &[(usize, f64)])) {
        let Some(center) = self.at(r, c) else {
            return;
        };
        match self.energy {
            Energy::Hessian => {
                let mut nb = [[0usize; 3]; 3];
                for (i, dr) in (-1..=1).enumerate() {
                    for (j, dc) in (-1..=1).enumerate() {
                        match self.at(r + dr, c + dc) {
                            Some(k) => nb[i][j] = k,
                            None => return,
                        }
                    }
                }
                f(1.0, &[(nb[1][0], 1.0), (center, -2.0), (nb[1][2], 1.0)]);
                f(1.0, &[(nb[0][1], 1.0), (center, -2.0), (nb[2][1], 1.0)]);
                f(
                    2.0,
                    &[(nb[2][2], 0.25), (nb[0][0], 0.25), (nb[2][0], -0.25), (nb[0][2], -0.25)],
                );
            }
            Energy::Laplacian | Energy::LaplacianNatural => {
                let mut row = [(center, 0.0); 5];
                let mut len = 1;
                for (dr, dc) in [(0, -1), (0, 1), (-1, 0), (1, 0)] {
                    if let Some(k) = self.at(r + dr, c + dc) {
                        row[len] = (k, 1.0);
                        len += 1;
                    }
                }
                if self.energy == Energy::LaplacianNatural && len < 5 {
                    return;
                }
                row[0].1 = -((len - 1) as f64);
                f(1.0, &row[..len]);
            }
        }
    }

    /// The diagonal of the operator (`c_q diag(S^T W S) + c_m`, 1 at fixed nodes): the Jacobi
    /// preconditioner's `D`.
    pub fn diagonal(&self) -> Vec<f64> {
        let n = self.fixed.len();
        let mut d = vec![0.0; n];
        for r in 0..self.rows as isize {
            for c in 0..self.cols as isize {
                self.for_each_row(r, c, |w, row| {
                    for &(k, s) in row {
                        d[k] += w * s * s;
                    }
                });
            }
        }
        for (k, dk) in d.iter_mut().enumerate() {
            *dk = if self.fixed[k] { 1.0 } else { self.c_q * *dk + self.c_m };
        }
        d
    }
}

impl LinearOperator for GridOperator {
    fn dim(&self) -> usize {
        self.fixed.len()
    }

    fn apply(&self, x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for r in 0..self.rows as isize {
            for c in 0..self.cols as isize {
                self.for_each_row(r, c, |w, row| {
                    let a: f64 = row
                        .iter()
                        .map(|&(k, s)| if self.fixed[k] { 0.0 } else { s * x[k] })
                        .sum();
                    for &(k, s) in row {
                        y[k] += w * s * a;
                    }
                });
            }
        }
        for k in 0..y.len() {
            y[k] = if self.fixed[k] {
                x[k]
            } else {
                self.c_q * y[k] + self.c_m * x[k]
            };
        }
    }
}

/// Host mirror of the PCG state the kernels work on, for `m` right-hand sides.
///
/// `scalars[j]` = `[rz, alpha, beta, rr, target, pq, 0, 0]`, `status[j]` = `[active, iterations,
/// breakdown, 0]` (the slots of `shaders/shared/params.wgsl`).
#[derive(Debug, Clone, PartialEq)]
pub struct PcgState {
    /// Iterates.
    pub x: Vec<Vec<f64>>,
    /// Residuals.
    pub r: Vec<Vec<f64>>,
    /// Search directions.
    pub p: Vec<Vec<f64>>,
    /// `A p`.
    pub q: Vec<Vec<f64>>,
    /// Per right-hand side scalars.
    pub scalars: Vec<[f64; 8]>,
    /// Per right-hand side status words.
    pub status: Vec<[u32; 4]>,
}

/// One kernel of the device PCG loop (one iteration is `Direction, Operator, Alpha, Update, Beta`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// `pcg_direction.wgsl`: `p = D^-1 r + beta p`.
    Direction,
    /// The operator kernel: `q = A p` (partial sums of `p . q`).
    Operator,
    /// `pcg_alpha.wgsl`: `pq = p . q`, `alpha = rz / pq`, iteration count.
    Alpha,
    /// `pcg_update.wgsl`: `x += alpha p`, `r -= alpha q` (partial sums of `r . z`, `r . r`).
    Update,
    /// `pcg_beta.wgsl`: `rz' = r . D^-1 r`, `rr = r . r`, convergence test, `beta = rz' / rz`.
    Beta,
}

/// CPU twin of one [`Stage`], with the same rules as the kernels (inactive right-hand sides are
/// skipped, breakdowns flagged).
pub fn run_stage(a: &dyn LinearOperator, inv_diag: &[f64], s: &mut PcgState, stage: Stage) {
    for j in 0..s.x.len() {
        if s.status[j][T_ACTIVE] == 0 {
            continue;
        }
        let sc = &mut s.scalars[j];
        let st = &mut s.status[j];
        match stage {
            Stage::Direction => {
                for ((p, r), d) in s.p[j].iter_mut().zip(&s.r[j]).zip(inv_diag) {
                    *p = d * r + sc[S_BETA] * *p;
                }
            }
            Stage::Operator => a.apply(&s.p[j], &mut s.q[j]),
            Stage::Alpha => {
                let pq: f64 = s.p[j].iter().zip(&s.q[j]).map(|(p, q)| p * q).sum();
                sc[S_PQ] = pq;
                if pq > 0.0 && pq < 3.0e38 {
                    sc[S_ALPHA] = sc[S_RZ] / pq;
                    st[T_ITERS] += 1;
                } else {
                    sc[S_ALPHA] = 0.0;
                    st[T_ACTIVE] = 0;
                    st[T_BREAKDOWN] = 1;
                }
            }
            Stage::Update => {
                for (x, p) in s.x[j].iter_mut().zip(&s.p[j]) {
                    *x += sc[S_ALPHA] * p;
                }
                for (r, q) in s.r[j].iter_mut().zip(&s.q[j]) {
                    *r -= sc[S_ALPHA] * q;
                }
            }
            Stage::Beta => {
                let rz: f64 = s.r[j].iter().zip(inv_diag).map(|(r, d)| r * d * r).sum();
                let rr: f64 = s.r[j].iter().map(|r| r * r).sum();
                sc[S_RR] = rr;
                if rr <= sc[S_TARGET] {
                    st[T_ACTIVE] = 0;
                } else if rz.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || rr.is_nan() || rr >= 3.0e38 {
                    st[T_ACTIVE] = 0;
                    st[T_BREAKDOWN] = 1;
                } else {
                    sc[S_BETA] = if sc[S_RZ] > 0.0 { rz / sc[S_RZ] } else { 0.0 };
                    sc[S_RZ] = rz;
                }
            }
        }
    }
}
