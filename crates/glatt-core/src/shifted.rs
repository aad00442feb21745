//! Re-solving smoothing systems for a new alpha from one factorisation: Lanczos on the pencil
//! of the smoothing matrices.
//!
//! The smoothing systems `A(alpha) u = (1 - alpha) M f` (eq. (1) of the paper discretised:
//! `alpha Q + (1 - alpha) M`, `M` the lumped mass) form a pencil. With `F = A(alpha_0)` the
//! matrix that was factored,
//!
//! ```text
//! A(alpha) = s F + c M,   s = alpha / alpha_0,   c = 1 - alpha / alpha_0,
//! ```
//!
//! so `F^-1 A(alpha) = s I + c F^-1 M`: every alpha shares the Krylov spaces of `F^-1 M`, and the
//! right-hand side direction `d = M f` does not depend on alpha. Lanczos in the `F` inner product
//! (`q_i^T F q_j = delta_ij`) builds, with one refined solve with the factor (two applications
//! and a product with `F`) and one product with the diagonal `M` per step,
//!
//! ```text
//! M Q_k = F Q_k T_k + beta_{k+1} F q_{k+1} e_k^T,   d = beta_1 F q_1,
//! ```
//!
//! `T_k` tridiagonal. For any alpha, `u = Q_k y` with `(s I + c T_k) y = (1 - alpha) beta_1 e_1`
//! has the residual `-c beta_{k+1} y_k F q_{k+1}` exactly (the relation holds to rounding whether
//! or not the `q_i` stay orthogonal), so a basis built once answers every alpha it covers at the
//! cost of a tridiagonal solve and one combination of `k` vectors (the multi-shift idea of
//! Frommer and Glassner, "Restarted GMRES for shifted linear systems", and of shifted CG).
//! The eigenvalues of `F^-1 A(alpha)` lie between `alpha / alpha_0` and
//! `(1 - alpha) / (1 - alpha_0)` (the same bound as PCG with the earlier factor), so a factor 2 in
//! alpha needs about 12 vectors for a residual of 1e-8, a factor 10 about 30.
//!
//! The caller ([`crate::problem::SmoothingProblem`]) verifies every answer by its f64 residual;
//! the estimate only decides when the basis is large enough.

use crate::error::{GlattError, Result};
use crate::solver::{dot, norm, DirectSolver};

/// `beta_{k+1}` below this fraction of the largest entry of `T_k` ends the basis (invariant).
const INVARIANT_TOL: f64 = 1e-10;

/// A Lanczos basis of the pencil `(M, F)` for one right-hand side direction `d = M f`, `F` the
/// factor of `A(alpha_0)`.
#[derive(Debug, Clone)]
pub struct ShiftedLanczos {
    alpha0: f64,
    /// The right-hand side direction `M f` the basis starts from.
    d: Vec<f64>,
    d_norm: f64,
    /// `q_1 .. q_{k+1}`, orthonormal in the `F` inner product (up to rounding).
    q: Vec<Vec<f64>>,
    /// Diagonal `a_1 .. a_k` of `T_k`.
    a: Vec<f64>,
    /// `beta_1 .. beta_{k+1}` (`beta_1 = sqrt(d^T F^-1 d)`, the others off the diagonal of `T`).
    beta: Vec<f64>,
    /// `F q_k` (empty for `k = 0`) and `F q_{k+1}`, with the norm of the latter (the residual
    /// estimate's factor, asked for on every estimate).
    p_prev: Vec<f64>,
    p_last: Vec<f64>,
    p_last_norm: f64,
    /// Whether the Krylov space is invariant (`beta_{k+1}` vanished): no further step.
    exhausted: bool,
}

impl ShiftedLanczos {
    /// Starts the basis for `d = M f` (`mass` the diagonal of `M`) with the factor of
    /// `F = A(alpha_0)` in `solver` and the product `apply_f(x, y)`: `y = F x`.
    pub fn new(
        solver: &DirectSolver,
        apply_f: &dyn Fn(&[f64], &mut [f64]),
        alpha0: f64,
        mass: &[f64],
        f: &[f64],
    ) -> Result<Self> {
        if mass.len() != f.len() {
            return Err(GlattError::LengthMismatch {
                what: "data values (one per unknown)".into(),
                expected: mass.len(),
                got: f.len(),
            });
        }
        let d: Vec<f64> = mass.iter().zip(f).map(|(m, v)| m * v).collect();
        let d_norm = norm(&d);
        // From d / ||d|| (data of any representable scale): beta_1 = ||d|| sqrt(e^T F^-1 e).
        let e: Vec<f64> = if d_norm > 0.0 && d_norm.is_finite() {
            d.iter().map(|v| v / d_norm).collect()
        } else {
            vec![0.0; d.len()]
        };
        let z = refined_solve(solver, apply_f, &e)?;
        let b1_unit = dot(&e, &z).max(0.0).sqrt();
        let b1 = d_norm * b1_unit;
        let mut basis = Self {
            alpha0,
            d_norm,
            q: Vec::new(),
            a: Vec::new(),
            beta: Vec::new(),
            p_prev: Vec::new(),
            p_last: Vec::new(),
            p_last_norm: 0.0,
            exhausted: false,
            d: Vec::new(),
        };
        if b1 > 0.0 && b1.is_finite() {
            basis.q.push(z.iter().map(|v| v / b1_unit).collect());
            basis.p_last = e.iter().map(|v| v / b1_unit).collect();
            basis.p_last_norm = norm(&basis.p_last);
            basis.beta.push(b1);
        } else {
            // d = 0 (zero data: u = 0 for every alpha) or a factor that is not usable.
            basis.exhausted = true;
        }
        basis.d = d;
        Ok(basis)
    }

    /// The alpha of the factor the basis belongs to.
    pub fn alpha0(&self) -> f64 {
        self.alpha0
    }

    /// Whether the basis starts from `M f` for this `f` (same values, bit for bit).
    pub fn is_for(&self, mass: &[f64], f: &[f64]) -> bool {
        f.len() == self.d.len() && mass.iter().zip(f).zip(&self.d).all(|((m, v), d)| m * v == *d)
    }

    /// Whether the basis answers the data `f` with the factor of `alpha0`: it belongs to that
    /// factor and starts from `M f`.
    pub fn serves(&self, alpha0: f64, mass: &[f64], f: &[f64]) -> bool {
        self.alpha0 == alpha0 && self.is_for(mass, f)
    }

    /// Vectors `k` in the basis (the solution space `Q_k`).
    pub fn len(&self) -> usize {
        self.a.len()
    }

    /// Whether the basis holds no vector yet (only `q_1`, before the first step).
    pub fn is_empty(&self) -> bool {
        self.a.is_empty()
    }

    /// Whether the basis starts from `d = 0` (zero data: the answer is 0 for every alpha).
    pub fn is_zero(&self) -> bool {
        self.d_norm == 0.0
    }

    /// Whether the Krylov space stopped growing (the basis is exact for every alpha).
    pub fn is_exhausted(&self) -> bool {
        self.exhausted
    }

    /// One Lanczos step (`k -> k + 1`; `apply_f` is the product with `F`, for the refinement of
    /// the factor's solve): `w = M q_k - a_k F q_k - beta_k F q_{k-1}`,
    /// `q_{k+1} = F^-1 w / beta_{k+1}`, `beta_{k+1} = sqrt(w^T F^-1 w)`. Returns false (and does
    /// nothing) once the space is exhausted.
    pub fn step(&mut self, solver: &DirectSolver, apply_f: &dyn Fn(&[f64], &mut [f64]), mass: &[f64]) -> Result<bool> {
        if self.exhausted {
            return Ok(false);
        }
        let k = self.a.len();
        let qk = &self.q[k];
        let mut w: Vec<f64> = mass.iter().zip(qk).map(|(m, v)| m * v).collect();
        let ak = dot(qk, &w);
        let bk = if k > 0 { self.beta[k] } else { 0.0 };
        for (i, wi) in w.iter_mut().enumerate() {
            *wi -= ak * self.p_last[i];
            if k > 0 {
                *wi -= bk * self.p_prev[i];
            }
        }
        let z = refined_solve(solver, apply_f, &w)?;
        let wz = dot(&w, &z);
        if !ak.is_finite() || !wz.is_finite() {
            return Err(GlattError::Factorization(
                "the Lanczos basis of the earlier factor overflowed".into(),
            ));
        }
        self.a.push(ak);
        // An invariant space (beta_{k+1} at rounding level against the entries of T, the
        // eigenvalues of F^-1 M): the residual of every alpha in it is 0.
        let scale = self.a.iter().chain(&self.beta[1..]).fold(0.0f64, |m, v| m.max(v.abs()));
        if wz <= (INVARIANT_TOL * scale).powi(2) {
            self.beta.push(0.0);
            self.exhausted = true;
            self.p_prev = std::mem::take(&mut self.p_last);
            self.p_last = vec![0.0; w.len()];
            self.p_last_norm = 0.0;
            self.q.push(vec![0.0; w.len()]);
            return Ok(true);
        }
        let b = wz.sqrt();
        self.q.push(z.iter().map(|v| v / b).collect());
        self.p_prev = std::mem::replace(&mut self.p_last, w.iter().map(|v| v / b).collect());
        self.p_last_norm = norm(&self.p_last);
        self.beta.push(b);
        Ok(true)
    }

    /// The coefficients `y` of the solution at `alpha` in the basis (`(s I + c T_k) y =
    /// (1 - alpha) beta_1 e_1`) and its relative residual `|c beta_{k+1} y_k| ||F q_{k+1}|| /
    /// ((1 - alpha) ||d||)`; `None` for an empty basis, an alpha outside (0, 1) or a
    /// tridiagonal system that is not positive definite (an alpha too far from `alpha_0`).
    pub fn coefficients(&self, alpha: f64) -> Option<(Vec<f64>, f64)> {
        let k = self.a.len();
        if k == 0 || !(alpha > 0.0 && alpha < 1.0) {
            return None;
        }
        let s = alpha / self.alpha0;
        let c = 1.0 - s;
        // Thomas algorithm on the SPD tridiagonal matrix s I + c T_k (diagonal s + c a_i, off
        // diagonal c beta_{i+1}).
        // The off-diagonal entry between rows i - 1 and i.
        let off = |i: usize| c * self.beta[i];
        let mut diag = Vec::with_capacity(k);
        let mut rhs = vec![0.0; k];
        rhs[0] = (1.0 - alpha) * self.beta[0];
        for i in 0..k {
            let mut di = s + c * self.a[i];
            if i > 0 {
                let l = off(i) / diag[i - 1];
                di -= l * off(i);
                rhs[i] -= l * rhs[i - 1];
            }
            if !(di > 0.0 && di.is_finite()) {
                return None;
            }
            diag.push(di);
        }
        let mut y = vec![0.0; k];
        for i in (0..k).rev() {
            let next = if i + 1 < k { off(i + 1) * y[i + 1] } else { 0.0 };
            y[i] = (rhs[i] - next) / diag[i];
        }
        let nb = (1.0 - alpha) * self.d_norm;
        let rel = (c * self.beta[k] * y[k - 1]).abs() * self.p_last_norm / nb;
        rel.is_finite().then_some((y, rel))
    }

    /// The solution `Q_k y` for coefficients from [`ShiftedLanczos::coefficients`].
    pub fn combine(&self, y: &[f64]) -> Vec<f64> {
        let n = self.d.len();
        let mut u = vec![0.0; n];
        for (qi, &yi) in self.q.iter().zip(y) {
            for (ui, v) in u.iter_mut().zip(qi) {
                *ui += yi * v;
            }
        }
        u
    }
}

/// `F^-1 w` by the factor and one step of iterative refinement (`z += L^-T L^-1 (w - F z)`).
/// The basis solves the pencil of whatever the factor's solves compute: unrefined, their backward
/// error (1e-8 relative for `hessian` at 256^2) would stay in every answer's residual; refined,
/// the relation holds with `F` itself.
fn refined_solve(solver: &DirectSolver, apply_f: &dyn Fn(&[f64], &mut [f64]), w: &[f64]) -> Result<Vec<f64>> {
    let mut z = w.to_vec();
    solver.apply_inverse(&mut z)?;
    let mut r = vec![0.0; w.len()];
    apply_f(&z, &mut r);
    for (ri, wi) in r.iter_mut().zip(w) {
        *ri = wi - *ri;
    }
    solver.apply_inverse(&mut r)?;
    for (zi, ri) in z.iter_mut().zip(&r) {
        *zi += ri;
    }
    Ok(z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::relative_residual;
    use crate::sparse::CsrMatrix;

    /// `Q` = the 1D squared second difference (rank n - 2: affine null space, like `hessian`),
    /// `M` a positive diagonal, `A(alpha) = alpha Q + (1 - alpha) M`.
    fn pencil(n: usize) -> (CsrMatrix, Vec<f64>) {
        let mut t = Vec::new();
        for i in 1..n - 1 {
            let s = [(i - 1, 1.0), (i, -2.0), (i + 1, 1.0)];
            for &(a, x) in &s {
                for &(b, y) in &s {
                    t.push((a, b, x * y * 1e4));
                }
            }
        }
        let q = CsrMatrix::from_triplets(n, n, &t).expect("q");
        let mass = (0..n).map(|i| 1.0 + 0.5 * ((i * 7) % 5) as f64).collect();
        (q, mass)
    }

    fn system(q: &CsrMatrix, mass: &[f64], alpha: f64) -> CsrMatrix {
        let (mut a, qv, mv) = q.with_diagonal_component(mass).expect("pattern");
        for ((v, q), m) in a.values_mut().iter_mut().zip(&qv).zip(&mv) {
            *v = alpha * q + (1.0 - alpha) * m;
        }
        a
    }

    #[test]
    fn the_basis_of_one_factor_solves_other_alphas_and_its_estimate_is_the_residual() {
        let n = 60;
        let (q, mass) = pencil(n);
        let alpha0 = 1e-2;
        let f0 = system(&q, &mass, alpha0);
        let mut solver = DirectSolver::analyze(&f0).expect("analyze");
        solver.factorize(&f0).expect("factor");
        let apply_f = |x: &[f64], y: &mut [f64]| f0.mul_vec_into(x, y);
        let f: Vec<f64> = (0..n).map(|i| (0.3 * i as f64).sin() + 0.01 * i as f64).collect();
        let mut basis = ShiftedLanczos::new(&solver, &apply_f, alpha0, &mass, &f).expect("basis");
        assert!(basis.is_empty() && basis.coefficients(alpha0).is_none());
        assert!(basis.is_for(&mass, &f) && !basis.is_for(&mass, &mass));
        let mut last = f64::INFINITY;
        while basis.len() < 25 && basis.step(&solver, &apply_f, &mass).expect("step") {
            let alpha = 3e-2;
            let (y, est) = basis.coefficients(alpha).expect("coefficients");
            let u = basis.combine(&y);
            let a = system(&q, &mass, alpha);
            let b: Vec<f64> = f.iter().zip(&mass).map(|(v, m)| (1.0 - alpha) * m * v).collect();
            let rel = relative_residual(&a, &u, &b);
            // The estimate is the residual (to rounding), and it decreases.
            assert!(
                (est - rel).abs() <= 1e-9 + 0.05 * rel,
                "k {}: estimate {est} vs {rel}",
                basis.len()
            );
            assert!(est < last * 1.5, "k {}: {est} after {last}", basis.len());
            last = est;
        }
        assert!(last < 1e-8, "25 vectors reach {last} at alpha 3 alpha_0");
        // Every alpha of a factor 3 either way is solved from the same basis, below and above.
        for alpha in [4e-3, 7e-3, 1e-2, 2e-2, 3e-2] {
            let (y, est) = basis.coefficients(alpha).expect("coefficients");
            let u = basis.combine(&y);
            let a = system(&q, &mass, alpha);
            let b: Vec<f64> = f.iter().zip(&mass).map(|(v, m)| (1.0 - alpha) * m * v).collect();
            let mut exact = DirectSolver::analyze(&a).expect("analyze");
            exact.factorize(&a).expect("factor");
            let (x, _, _) = exact.solve(&a, &b, 1e-12).expect("solve");
            let err = u.iter().zip(&x).map(|(p, r)| (p - r).abs()).fold(0.0, f64::max);
            let scale = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(err <= 1e-7 * scale, "alpha {alpha}: error {err} (estimate {est})");
            assert!(relative_residual(&a, &u, &b) < 1e-8, "alpha {alpha}");
        }
        // Outside (0, 1) there is no answer.
        assert!(basis.coefficients(0.0).is_none() && basis.coefficients(1.0).is_none());
    }

    #[test]
    fn a_small_space_is_exhausted_and_then_exact() {
        // M = I: F^-1 M has n distinct eigenvalues at most, the space stops growing by n steps.
        let n = 6;
        let (q, _) = pencil(n);
        let mass = vec![1.0; n];
        let alpha0 = 0.2;
        let f0 = system(&q, &mass, alpha0);
        let mut solver = DirectSolver::analyze(&f0).expect("analyze");
        solver.factorize(&f0).expect("factor");
        let apply_f = |x: &[f64], y: &mut [f64]| f0.mul_vec_into(x, y);
        let f = vec![1.0, -2.0, 0.5, 3.0, 0.0, 1.0];
        let mut basis = ShiftedLanczos::new(&solver, &apply_f, alpha0, &mass, &f).expect("basis");
        let mut steps = 0;
        while basis.step(&solver, &apply_f, &mass).expect("step") {
            steps += 1;
            assert!(steps <= n, "more steps than unknowns");
        }
        assert!(basis.is_exhausted() && basis.len() <= n);
        assert!(
            !basis.step(&solver, &apply_f, &mass).expect("step"),
            "no step once exhausted"
        );
        let (y, est) = basis.coefficients(0.7).expect("coefficients");
        assert!(est <= 1e-10, "{est}");
        let a = system(&q, &mass, 0.7);
        let b: Vec<f64> = f.iter().map(|v| 0.3 * v).collect();
        assert!(relative_residual(&a, &basis.combine(&y), &b) < 1e-10);
        // Zero data: nothing to build, u = 0 for every alpha.
        let zero = ShiftedLanczos::new(&solver, &apply_f, alpha0, &mass, &[0.0; 6]).expect("basis");
        assert!(zero.is_exhausted() && zero.is_empty());
    }
}
