//! Solvers for the symmetric positive definite systems `A u = b` of glatt's problems.
//!
//! One vocabulary for the CPU and GPU paths:
//! - a [`LinearOperator`] applies `y = A x` (an assembled [`CsrMatrix`] or a matrix-free stencil),
//! - a [`Preconditioner`] applies `z = P^-1 r` ([`Jacobi`], [`IdentityPreconditioner`]),
//! - a solver ([`pcg`], [`DirectSolver`]) produces values and [`SolveStats`],
//!   chosen by [`SolverKind`] and configured by [`SolveOptions`].
//!
//! Whatever the solver, convergence is judged by the relative residual
//! `||b - A u||_2 / ||b||_2` computed in f64 ([`relative_residual`]; for assembled matrices each
//! row of `b - A u` is summed in compensated arithmetic, [`CsrMatrix::residual_into`], so the
//! measurement itself adds no rounding); a solve that misses the tolerance is an error
//! ([`GlattError::NotConverged`]), never a silent answer.

use crate::energy::Energy;
use crate::error::{GlattError, Result};
use crate::sparse::CsrMatrix;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltError as NumericLltError;
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::FaerError;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Side};
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

/// A symmetric linear operator `x -> A x` on vectors of length [`LinearOperator::dim`].
pub trait LinearOperator {
    /// The dimension `n` of the square operator.
    fn dim(&self) -> usize;
    /// `y = A x`; `x` and `y` have length `n` and do not alias.
    fn apply(&self, x: &[f64], y: &mut [f64]);
    /// The residual `r = b - A x` that convergence is judged by. The default forms `A x` and
    /// subtracts; [`CsrMatrix`] sums each row in compensated arithmetic
    /// ([`CsrMatrix::residual_into`]), so the measurement adds no rounding of its own.
    fn residual_into(&self, x: &[f64], b: &[f64], r: &mut [f64]) {
        self.apply(x, r);
        for (ri, bi) in r.iter_mut().zip(b) {
            *ri = bi - *ri;
        }
    }
}

impl LinearOperator for CsrMatrix {
    fn dim(&self) -> usize {
        self.nrows()
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.mul_vec_into(x, y);
    }
    fn residual_into(&self, x: &[f64], b: &[f64], r: &mut [f64]) {
        CsrMatrix::residual_into(self, x, b, r);
    }
}

/// An approximate inverse `r -> z = P^-1 r` used by preconditioned conjugate gradients.
pub trait Preconditioner {
    /// A short name reported in statistics (`jacobi`, `none`, `multigrid`, ...).
    fn name(&self) -> &str;
    /// `z = P^-1 r`.
    fn apply(&self, r: &[f64], z: &mut [f64]);
    /// [`pcg`] reports progress (and may be cancelled) every this many iterations: 10 by
    /// default, fewer for preconditioners whose application is a whole inner solve.
    fn report_every(&self) -> usize {
        10
    }
}

/// No preconditioning: `z = r`.
#[derive(Debug, Clone, Copy, Default)]
pub struct IdentityPreconditioner;

impl Preconditioner for IdentityPreconditioner {
    fn name(&self) -> &str {
        "none"
    }
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        z.copy_from_slice(r);
    }
}

/// Jacobi (diagonal) preconditioner `P = diag(A)`.
#[derive(Debug, Clone)]
pub struct Jacobi {
    inv_diag: Vec<f64>,
}

impl Jacobi {
    /// Builds `P^-1 = diag(A)^-1`; rows with a zero or non-finite diagonal are left unscaled.
    pub fn new(a: &CsrMatrix) -> Self {
        Self::from_diagonal(&a.diagonal())
    }

    /// Builds the preconditioner from a diagonal already at hand.
    pub fn from_diagonal(diag: &[f64]) -> Self {
        let inv_diag = diag
            .iter()
            .map(|&d| if d > 0.0 && d.is_finite() { 1.0 / d } else { 1.0 })
            .collect();
        Self { inv_diag }
    }

    /// The entries of `diag(A)^-1`.
    pub fn inverse_diagonal(&self) -> &[f64] {
        &self.inv_diag
    }
}

impl Preconditioner for Jacobi {
    fn name(&self) -> &str {
        "jacobi"
    }
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        for ((zi, ri), di) in z.iter_mut().zip(r).zip(&self.inv_diag) {
            *zi = ri * di;
        }
    }
}

/// Euclidean dot product.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Euclidean norm, rescaled where the plain sum of squares would overflow or underflow (entries
/// beyond about 1e154 or below 1e-154); NaN if an entry is NaN.
pub fn norm(a: &[f64]) -> f64 {
    let s = dot(a, a);
    if s.is_finite() && s > 1e-290 || s.is_nan() {
        return s.sqrt();
    }
    let m = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if m == 0.0 || !m.is_finite() {
        return m;
    }
    a.iter().map(|v| (v / m) * (v / m)).sum::<f64>().sqrt() * m
}

/// A power of two `s` that brings the largest magnitude of `v` into `[0.5, 1)` when it lies
/// outside `[2^-100, 2^100]` (1 otherwise, and for a zero or non-finite `v`; at most `2^1000`
/// either way). Scaling a linear system's right-hand side and initial guess by it is exact in
/// binary floating point and keeps the dot products of an iterative solve clear of f64 underflow
/// and overflow: data of 1e-200 or 1e200 solve as data of 1 do (the solution is scaled back).
pub fn unit_scale(v: &[f64]) -> f64 {
    unit_scale_within(v, 100)
}

/// [`unit_scale`] with the window `[2^-window, 2^window]` (for f32 kernels, whose range and
/// subnormals end near 2^-126, a narrower one).
pub fn unit_scale_within(v: &[f64], window: i32) -> f64 {
    if v.iter().any(|x| !x.is_finite()) {
        return 1.0;
    }
    let m = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if m == 0.0 || (2f64.powi(-window)..=2f64.powi(window)).contains(&m) {
        return 1.0;
    }
    // m lies in [2^(e - 1), 2^e): from the exponent bits of a normal m, else (subnormal) from
    // log2; 2^-e is exact for |e| <= 1000.
    let biased = ((m.to_bits() >> 52) & 0x7ff) as i64;
    let e = if biased > 0 {
        biased - 1022
    } else {
        m.log2().floor() as i64 + 1
    };
    f64::from_bits(((1023 - e.clamp(-1000, 1000)) as u64) << 52)
}

/// Undoes [`unit_scale`] on a solution: `x /= s` (exact), and an error when the solution then
/// exceeds f64's range (data or constraint values too large for the system).
pub fn unscale(x: &mut [f64], s: f64) -> Result<()> {
    x.iter_mut().for_each(|v| *v /= s);
    if x.iter().any(|v| !v.is_finite()) {
        return Err(GlattError::InvalidInput(
            "the solution exceeds f64's range: data or constraint values too large for this system".into(),
        ));
    }
    Ok(())
}

/// The error of a solve whose right-hand side or first residual is not finite although the
/// inputs are: the values overflow f64 arithmetic with this system.
fn overflow_error(relative_residual: f64) -> GlattError {
    GlattError::InvalidInput(format!(
        "the solve overflows f64 (relative residual {relative_residual:.3e} when it stopped): data or \
         constraint values too large for this system"
    ))
}

/// The f64 relative residual `||b - A u||_2 / ||b||_2` (the residual norm itself when `b = 0`), with
/// `b - A u` from [`LinearOperator::residual_into`] (compensated row sums for a [`CsrMatrix`]).
pub fn relative_residual(a: &dyn LinearOperator, u: &[f64], b: &[f64]) -> f64 {
    let mut res = vec![0.0; b.len()];
    a.residual_into(u, b, &mut res);
    let r = norm(&res);
    let nb = norm(b);
    if nb > 0.0 {
        r / nb
    } else {
        r
    }
}

/// How far above [`roundoff_floor`] a residual may lie and still count as stopped at the
/// round-off floor (an accepted solve under [`StopRule::accept_roundoff`], or the note of
/// [`GlattError::NotConverged::roundoff_floor`]). Solves run to the floor reach 0.70-0.77 times
/// the estimate (direct solves with refinement on the grids of `solver-evidence.md`, all three
/// energies, alpha 1e-3 .. 0.5, 128^2 .. 512^2), so 2 leaves room for PCG iterates.
pub const ROUNDOFF_MARGIN: f64 = 2.0;

/// The largest round-off floor at which [`StopRule::accept_roundoff`] accepts a solution: above
/// it the system is too ill-conditioned for f64 to say anything useful (for example `alpha`
/// within 1e-6 of 1), and the solve fails whatever the rule.
pub const ROUNDOFF_FLOOR_LIMIT: f64 = 1e-3;

/// The relative residual `||A (x - fl(x))|| / ||b||` that rounding the solution `x` to f64
/// alone leaves, estimated as `eps / (2 sqrt 3) ||A (x o s)|| / ||b||` with `s` a fixed pattern
/// of random signs: each component of `x` carries a rounding error of about
/// `x_i u_i`, `u_i` uniform in `[-eps / 2, eps / 2]` (standard deviation `eps / (2 sqrt 3)`).
/// On the ill-conditioned systems of the smoothness energies this floor exceeds `1e-8` for large
/// `alpha / h^4` (`hessian` at 256^2 from alpha 1e-2 on, at 512^2 already at 1e-3): no f64
/// vector meets a smaller tolerance there, whatever the solver. One product with `A`.
pub fn roundoff_floor(a: &dyn LinearOperator, x: &[f64], b: &[f64]) -> f64 {
    let nb = norm(b);
    if x.len() != a.dim() || b.len() != a.dim() || nb == 0.0 {
        return 0.0;
    }
    let signed: Vec<f64> = x
        .iter()
        .enumerate()
        .map(|(i, v)| {
            // The top bit of a multiplicative hash of the index.
            if (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 63 == 0 {
                *v
            } else {
                -*v
            }
        })
        .collect();
    let mut y = vec![0.0; x.len()];
    a.apply(&signed, &mut y);
    f64::EPSILON / (2.0 * 3f64.sqrt()) * norm(&y) / nb
}

/// The smallest tolerance of one significant digit at or above [`ROUNDOFF_MARGIN`] times the
/// round-off floor `floor` (what a failed solve's message suggests asking for).
pub fn attainable_tolerance(floor: f64) -> f64 {
    let v = ROUNDOFF_MARGIN * floor;
    if !(v > 0.0 && v.is_finite()) {
        return v;
    }
    let e = v.log10().floor();
    let scale = 10f64.powf(e);
    let digit = (v / scale * (1.0 - 1e-12)).ceil();
    digit * scale
}

/// When an iterative solve may stop: the f64 relative residual tolerance, and whether a residual
/// at the round-off floor of the solution is accepted in its place. An `f64` converts to the
/// strict rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopRule {
    /// Required f64 relative residual `||b - A u|| / ||b||`.
    pub tol: f64,
    /// Also accept `u` when its residual exceeds `tol` but is at most [`ROUNDOFF_MARGIN`] times
    /// [`roundoff_floor`] of `u`: the tolerance lies below what f64 can represent.
    pub accept_roundoff: bool,
}

impl From<f64> for StopRule {
    fn from(tol: f64) -> Self {
        Self {
            tol,
            accept_roundoff: false,
        }
    }
}

/// A [`StopRule`]'s verdict on one iterate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// The iterate is accepted; `roundoff_floor` is `Some` when it was accepted at the
    /// round-off floor instead of meeting the tolerance.
    Met {
        /// The floor it was accepted at.
        roundoff_floor: Option<f64>,
    },
    /// The iterate misses; `roundoff_floor` is `Some` when its residual is already at the floor
    /// (no further iteration can help).
    Missed {
        /// The floor its residual lies at.
        roundoff_floor: Option<f64>,
    },
}

impl StopRule {
    /// Judges the iterate `x` of relative residual `rel` (NaN misses).
    pub fn judge(&self, a: &dyn LinearOperator, x: &[f64], b: &[f64], rel: f64) -> Verdict {
        if rel <= self.tol {
            return Verdict::Met { roundoff_floor: None };
        }
        if !rel.is_finite() {
            return Verdict::Missed { roundoff_floor: None };
        }
        let floor = roundoff_floor(a, x, b);
        let at_floor = (rel <= ROUNDOFF_MARGIN * floor).then_some(floor);
        match at_floor {
            Some(f) if self.accept_roundoff && f <= ROUNDOFF_FLOOR_LIMIT => Verdict::Met {
                roundoff_floor: at_floor,
            },
            _ => Verdict::Missed {
                roundoff_floor: at_floor,
            },
        }
    }

    /// [`GlattError::NotConverged`] for `solver` with the figures of a missed verdict.
    pub fn not_converged(&self, solver: &str, iterations: usize, rel: f64, roundoff_floor: Option<f64>) -> GlattError {
        GlattError::NotConverged {
            solver: solver.into(),
            iterations,
            relative_residual: rel,
            tol: self.tol,
            roundoff_floor,
        }
    }
}

/// Which solver a problem uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverKind {
    /// Let glatt choose: [`SolverKind::Multigrid`] for grid `hessian` systems of at least
    /// [`AUTO_MULTIGRID_MIN_UNKNOWNS`] unknowns and grid `laplacian` systems of at least
    /// [`AUTO_SCREENED_MIN_UNKNOWNS`], else [`SolverKind::Direct`] (see [`SolverKind::resolve`];
    /// the facade's `Session::route` adds the GPU's choices).
    #[default]
    Auto,
    /// Sparse Cholesky factorisation (faer), followed by iterative refinement.
    Direct,
    /// Jacobi-preconditioned conjugate gradients in f64.
    Pcg,
    /// Conjugate gradients in f64 preconditioned by multigrid: one cycle of Galerkin geometric
    /// multigrid ([`crate::gmg`]) on grids, of aggregation AMG ([`crate::amg`]) on meshes; for
    /// `laplacian` the screened Poisson preconditioner ([`crate::screened`]), for
    /// `laplacian-natural` the Schur complement one ([`crate::schur`]).
    Multigrid,
}

/// [`SolverKind::Auto`] uses multigrid-PCG from this many unknowns on (grid `hessian` systems
/// only, solved on the CPU), the direct solver below. Measured (`cargo run --release -p
/// glatt-core --example auto_bench`: [`crate::problem::SmoothingProblem`] as a user's solve
/// runs it, disk with two holes, alpha = 1e-3 then 1.2e-3, to 1e-8 or the f64 round-off floor,
/// 2-core CPU), first solve and re-solve, the direct solver (nested dissection,
/// [`crate::ordering`]) against multigrid: 1.0 vs 1.9 s and 0.26 vs 0.77 s at 512^2 (157,931
/// unknowns), 5.8 vs 8.3 s and 1.1 vs 3.5 s at 1024^2 (632,837), 13.9 vs 16.7 s and 2.3 vs 6.4 s
/// at 1448^2 (1,266,281), 38.8 vs 40.4 s and 5.8 vs 14.3 s at 2048^2 (2,534,047; another run
/// 39.6 vs 36.3 s). The first solves meet near 2,000,000 unknowns, where the factor takes about
/// 4 GB against the hierarchy's 1.3 GB (`examples/gmg_bench.rs`: 1.08 against 0.41 GB at
/// 1024^2, 2.32 against 0.82 GB at 1448^2, with the 8-byte column indices of then; 0.31 GB at
/// 1024^2 with today's 4-byte ones); multigrid's advantage is its memory and its growth
/// (time and memory linear in the unknowns, against the factorisation's `n^1.5` time and the
/// factor's `n log n` memory). Against faer's default minimum degree ordering (12.5 s
/// at 1024^2 in `gmg_bench`) multigrid had won from about 200,000 unknowns on, the threshold
/// before nested dissection. Since PCG stops at the round-off floor ([`FloorProbe`]; one run
/// each): 6.1 vs 5.2 s and 0.90 vs 2.1 s at 1024^2 (11 and 9 iterations instead of 15 and
/// 11), 10.7 vs 10.1 s and 1.5 vs 3.9 s at 1448^2: the first solves now meet near 1,000,000
/// unknowns, the re-solves stay 2.3-2.6x faster with the factor, and the threshold stays
/// where the first solves of the direct solver's largest systems still win (re-solves after an
/// alpha change are what an interactive session runs). On a hardware GPU see
/// [`AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS`].
/// (A V-cycle of `A` itself does not suit the other energies: for `laplacian` its iteration
/// counts grow with the grid, 23 / 32 / 46 / 54 at 128^2 ... 1024^2 even with the W-cycle, and
/// it does not converge for `laplacian-natural`; `laplacian` uses [`crate::screened`] instead,
/// see [`AUTO_SCREENED_MIN_UNKNOWNS`].)
pub const AUTO_MULTIGRID_MIN_UNKNOWNS: usize = 2_000_000;

/// [`SolverKind::Auto`] uses PCG with the screened Poisson preconditioner ([`crate::screened`])
/// for grid `laplacian` smoothing on the CPU from this many unknowns on (about a 1300^2 disk).
/// Measured as for [`AUTO_MULTIGRID_MIN_UNKNOWNS`] (`examples/auto_bench.rs`), first solve and
/// re-solve, direct against multigrid: 0.63 vs 0.62 s and 0.25 vs 0.60 s at 512^2, 3.3 vs 3.2 s
/// and 1.0 vs 2.2 s at 1024^2, 7.1 vs 7.0 s and 2.0 vs 5.4 s at 1448^2, 17.7 vs 15.1 s and
/// 4.3 vs 11.3 s at 2048^2. The first solves are even up to 1448^2, the re-solves 2.5x faster
/// with the factor; multigrid takes a third of the memory (0.22 against 0.62 GB at 1024^2).
/// Since PCG stops at the round-off floor ([`FloorProbe`]; one run each): 2.5 vs 1.9 s and 0.67
/// vs 1.4 s at 1024^2 (22 and 18 iterations instead of 29 and 25), 5.6 vs 4.0 s and 1.4 vs
/// 2.8 s at 1448^2: the first solves favour multigrid by 20-30% from 1024^2 on, the re-solves
/// the factor by 2x; the threshold stays between the two sizes.
/// (Against faer's default ordering the threshold was 100,000.)
pub const AUTO_SCREENED_MIN_UNKNOWNS: usize = 1_000_000;

/// [`AUTO_MULTIGRID_MIN_UNKNOWNS`] where the V-cycle runs on a hardware GPU (`Backend::Auto`
/// of the `glatt` crate with a hardware adapter; in f64 where it has `SHADER_F64`, else in f32
/// inside the host's f64 PCG, which adds three host products with the system and two coarse
/// solves per iteration: the same threshold, not measured separately). The hierarchy is built
/// on the host whatever runs the V-cycle, and that set-up leaves the device little of the
/// direct solve's time below about 1000^2: 0.8 of 1.1 s at 512^2 (0.3 s for 13 iterations),
/// 3.5 of 6.0 s at 1024^2 (2.5 s for 15; `examples/auto_bench.rs`, `first_setup_s` less the
/// assembly, against the direct `first_s`). From here on a GPU V-cycle of a few tens of
/// milliseconds per iteration wins; how fast it is was not measured (no hardware GPU was
/// available). This weighs first solves: a
/// re-solve after an alpha change is 3x faster with the CPU's factor than with the CPU's
/// multigrid, and the device's re-solves were not measured either. (Before nested dissection
/// the device V-cycle was chosen from 200,000 `hessian` and 100,000 `laplacian` unknowns on.)
pub const AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS: usize = 600_000;

/// [`AUTO_SCREENED_MIN_UNKNOWNS`] where the V-cycles run on a hardware GPU: from about 512^2
/// the CPU's screened Poisson multigrid already ties the direct solve (0.62 vs 0.63 s,
/// `examples/auto_bench.rs`), so a device V-cycle that beats the CPU's wins from here on.
pub const AUTO_DEVICE_SCREENED_MIN_UNKNOWNS: usize = 150_000;

/// From how many unknowns on [`SolverKind::Auto`] picks multigrid-PCG for smoothing `energy` on a
/// grid (`grid`) or a mesh: [`AUTO_MULTIGRID_MIN_UNKNOWNS`] for grid `hessian`,
/// [`AUTO_SCREENED_MIN_UNKNOWNS`] for grid `laplacian`, never (`None`) otherwise: on meshes
/// the direct solve wins at the sizes measured, and so it does for `laplacian-natural`, whose
/// factor is cheap (the Schur complement preconditioner of [`crate::schur`] converges in 2-3
/// outer iterations from 128^2 to 1024^2, but `examples/gmg_bench.rs` measured set-up + solve
/// 3.2 / 27 s against the nested dissection factor's 0.49 / 2.7 s at 512^2 / 1024^2, and
/// 1.08 GB against the factor's 0.62 GB at 1024^2).
pub fn auto_multigrid_min_unknowns(grid: bool, energy: Energy) -> Option<usize> {
    match (grid, energy) {
        (true, Energy::Hessian) => Some(AUTO_MULTIGRID_MIN_UNKNOWNS),
        (true, Energy::Laplacian) => Some(AUTO_SCREENED_MIN_UNKNOWNS),
        _ => None,
    }
}

/// [`auto_multigrid_min_unknowns`] where multigrid would run as the GPU V-cycle of a hardware
/// adapter: [`AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS`] for grid `hessian`,
/// [`AUTO_DEVICE_SCREENED_MIN_UNKNOWNS`] for grid `laplacian`, never otherwise.
pub fn auto_device_multigrid_min_unknowns(grid: bool, energy: Energy) -> Option<usize> {
    match (grid, energy) {
        (true, Energy::Hessian) => Some(AUTO_DEVICE_MULTIGRID_MIN_UNKNOWNS),
        (true, Energy::Laplacian) => Some(AUTO_DEVICE_SCREENED_MIN_UNKNOWNS),
        _ => None,
    }
}

impl SolverKind {
    /// `auto`, `direct`, `pcg` or `multigrid`.
    pub fn name(self) -> &'static str {
        match self {
            SolverKind::Auto => "auto",
            SolverKind::Direct => "direct",
            SolverKind::Pcg => "pcg",
            SolverKind::Multigrid => "multigrid",
        }
    }

    /// The solver [`SolverKind::Auto`] stands for on a system of `unknowns` unknowns, where
    /// multigrid-PCG takes over from `multigrid_from` unknowns on (`None`: multigrid does not fit
    /// the system; see [`auto_multigrid_min_unknowns`]); other kinds are returned unchanged.
    pub fn resolve(self, unknowns: usize, multigrid_from: Option<usize>) -> SolverKind {
        match self {
            SolverKind::Auto if multigrid_from.is_some_and(|m| unknowns >= m) => SolverKind::Multigrid,
            SolverKind::Auto => SolverKind::Direct,
            other => other,
        }
    }
}

impl fmt::Display for SolverKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SolverKind {
    type Err = GlattError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(SolverKind::Auto),
            "direct" => Ok(SolverKind::Direct),
            "pcg" => Ok(SolverKind::Pcg),
            "multigrid" => Ok(SolverKind::Multigrid),
            other => Err(GlattError::InvalidInput(format!(
                "unknown solver '{other}' (expected auto, direct, pcg or multigrid)"
            ))),
        }
    }
}

/// Progress of an iterative solve, passed to the caller's callback.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Which right-hand side (0-based) is being solved.
    pub rhs: usize,
    /// Iterations done so far.
    pub iterations: usize,
    /// Current relative residual estimate.
    pub relative_residual: f64,
}

/// Options shared by every solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    /// Which solver to use.
    pub solver: SolverKind,
    /// Required f64 relative residual `||b - A u|| / ||b||` (default `1e-8`).
    pub tol: f64,
    /// Iteration cap for iterative solvers (`None`: `max(1000, 10 n)`).
    pub max_iterations: Option<usize>,
    /// Accept a solution whose residual misses `tol` only because `tol` lies below the f64
    /// round-off floor of the system ([`StopRule::accept_roundoff`]); the statistics then report
    /// the floor ([`SolveStats::roundoff_floor`]). Default `false`: such a solve is
    /// [`GlattError::NotConverged`], whose message names the floor.
    pub accept_roundoff: bool,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self {
            solver: SolverKind::Auto,
            tol: 1e-8,
            max_iterations: None,
            accept_roundoff: false,
        }
    }
}

impl SolveOptions {
    /// Checks that the tolerance is positive and finite.
    pub fn validate(&self) -> Result<()> {
        if !(self.tol > 0.0 && self.tol.is_finite()) {
            return Err(GlattError::InvalidTolerance(self.tol));
        }
        Ok(())
    }

    /// The [`StopRule`] of these options.
    pub fn stop_rule(&self) -> StopRule {
        StopRule {
            tol: self.tol,
            accept_roundoff: self.accept_roundoff,
        }
    }
}

/// What a solve did: the figures `--stats-json` reports.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveStats {
    /// `cpu` or `gpu`.
    pub backend: String,
    /// The GPU adapter's name, `None` on the CPU.
    pub adapter: Option<String>,
    /// Arithmetic precision of the kernels (`f64`, or `f32+refinement` on some GPUs).
    pub precision: String,
    /// The solver actually used (`direct`, `pcg`, `multigrid`).
    pub solver: String,
    /// The preconditioner (`cholesky` for the direct solver, `jacobi`, `multigrid`, ...).
    pub preconditioner: String,
    /// Iterations (summed over right-hand sides; refinement steps for the direct solver).
    pub iterations: usize,
    /// The largest f64 relative residual `||b - A u|| / ||b||` over the right-hand sides.
    pub relative_residual: f64,
    /// Seconds spent on set-up (assembly of the system, analysis, factorisation).
    pub setup_seconds: f64,
    /// Seconds spent solving.
    pub solve_seconds: f64,
    /// Number of unknowns of the system solved.
    pub unknowns: usize,
    /// Levels of the multigrid hierarchy (the finest included), `None` without multigrid.
    pub levels: Option<usize>,
    /// `Some(floor)` when a right-hand side was accepted at the f64 round-off floor
    /// ([`SolveOptions::accept_roundoff`]): its residual exceeds the tolerance but not
    /// [`ROUNDOFF_MARGIN`] times this [`roundoff_floor`] (the largest over the right-hand sides).
    pub roundoff_floor: Option<f64>,
    /// Iterations of the inner solves of a nested preconditioner (the inner PCG on the Schur
    /// complement of [`crate::schur::NaturalSchur`]), summed over the outer iterations and the
    /// right-hand sides; `None` for the others.
    pub inner_iterations: Option<usize>,
    /// Why [`SolverKind::Auto`] left the solver it chose first for the one that produced this
    /// solution (the device AMG of a mesh that did not converge fast, solved directly instead:
    /// see `glatt::AUTO_MESH_MAX_CYCLES`; a problem beyond the device's limits, solved on the
    /// CPU); `None` when the first choice solved it.
    pub fallback: Option<String>,
}

impl SolveStats {
    /// Empty CPU statistics for a system of `unknowns` unknowns.
    pub fn cpu(solver: &str, preconditioner: &str, unknowns: usize) -> Self {
        Self {
            backend: "cpu".into(),
            adapter: None,
            precision: "f64".into(),
            solver: solver.into(),
            preconditioner: preconditioner.into(),
            iterations: 0,
            relative_residual: 0.0,
            setup_seconds: 0.0,
            solve_seconds: 0.0,
            unknowns,
            levels: None,
            roundoff_floor: None,
            inner_iterations: None,
            fallback: None,
        }
    }

    /// Records that a right-hand side was accepted at the round-off floor `floor` (`None`: it
    /// met the tolerance).
    pub fn note_roundoff(&mut self, floor: Option<f64>) {
        if let Some(f) = floor {
            self.roundoff_floor = Some(self.roundoff_floor.map_or(f, |g| g.max(f)));
        }
    }
}

/// Early stopping at the round-off floor, for a solve under [`StopRule::accept_roundoff`] whose
/// tolerance lies below the floor: there the recurrence residual of CG runs on far below what
/// the true residual `b - A x` can reach, and the iterates it adds differ from each other by
/// less than any residual can certify. Measured on the disk with two holes, alpha 1e-3,
/// tolerance 1e-8, `laplacian` at 1024^2 (CPU screened multigrid PCG, f64, plain recurrence
/// from zero): the true residual stays at 2.6-2.8e-6 from iteration 17 on while the recurrence needs
/// 21 iterations to reach 5e-9; the 17th iterate differs from the 30th by 1.6e-11 (relative
/// 2-norm), either from faer's direct solution by 2.3e-7. With the probe (`examples/mg_bench.rs
/// --accept-roundoff`, 1024^2): `laplacian` 22 instead of 29 iterations on the CPU, 17 instead
/// of 22 with the device's f32 V-cycles; `hessian` 11 instead of 15 and 12 instead of 16.
///
/// The probe watches the recurrence residual `rel` (relative to `|b|`): at `1e-3`
/// ([`ROUNDOFF_FLOOR_LIMIT`]) and each further decade an estimate of [`roundoff_floor`] of the
/// current iterate is due (one product with `A`: [`FloorProbe::estimate_due`],
/// [`FloorProbe::record`]); once `rel` is at that estimate the true residual is to be judged
/// ([`FloorProbe::judge_due`]), and a miss ([`FloorProbe::missed`]) restarts the solve the first
/// time and lowers the next look by a decade after that. The estimate only decides when to
/// look: acceptance is always [`StopRule::judge`] on the true residual. A strict rule, or a
/// floor below half the tolerance, never looks.
///
/// [`pcg`] also looks early, wherever `rel` lies above the look's threshold but within
/// [`ROUNDOFF_MARGIN`] of it ([`FloorProbe::early_look_due`]): the judge accepts true residuals
/// up to that margin over the floor, and a miss there only lets the recurrence go on (no
/// restart). That saves an outer iteration of `laplacian-natural` (each a whole inner solve of
/// the Schur complement): at 1024^2 with the device's inner solves the recurrence stood at
/// 2.85e-6 after two outer iterations against an estimate of 2.31e-6, and the true residual,
/// 3.69e-6, passed the judge (the direct solve's: 4.51e-6), so 2 outer iterations (37 inner,
/// solve 4.65 s) instead of 3 (55 inner, 6.94 s; `examples/mg_bench.rs --energy
/// laplacian-natural --jacobi-cap 0 --precision f32 --accept-roundoff --only device 1024`,
/// lavapipe, one run each). `hessian` and `laplacian` kept their iterations and residuals at
/// 1024^2 (device and CPU lines). The device's f64 loop (`GpuVcycle::solve` in `glatt-gpu`),
/// where a look reads the iterate back and restarts, looks at the estimate only.
#[derive(Debug, Clone)]
pub struct FloorProbe {
    /// Whether the rule accepts the floor at all.
    active: bool,
    tol: f64,
    /// The recurrence residual at or below which the next floor estimate is due.
    estimate_at: f64,
    /// The latest floor estimate (0: none yet, or below half the tolerance).
    floor: f64,
    /// The true residual is judged where the recurrence residual is at most `scale` times the
    /// estimate (a decade less after each miss but the first).
    scale: f64,
    /// Whether a miss has restarted the solve.
    restarted: bool,
    /// The recurrence residual below which the next early look may come (halved after each
    /// early miss).
    early_below: f64,
}

impl FloorProbe {
    /// The probe of a solve under `rule`.
    pub fn new(rule: StopRule) -> Self {
        Self {
            active: rule.accept_roundoff,
            tol: rule.tol,
            estimate_at: ROUNDOFF_FLOOR_LIMIT,
            floor: 0.0,
            scale: 1.0,
            restarted: false,
            early_below: f64::INFINITY,
        }
    }

    /// Whether an estimate of the floor is due at the recurrence residual `rel`.
    pub fn estimate_due(&self, rel: f64) -> bool {
        self.active && rel <= self.estimate_at
    }

    /// Records the estimate `floor` ([`roundoff_floor`] of the iterate) made at `rel`.
    pub fn record(&mut self, rel: f64, floor: f64) {
        self.estimate_at = rel / 10.0;
        // A floor below half the tolerance: the solve's own target comes first.
        self.floor = if floor.is_finite() && floor > 0.5 * self.tol && floor <= ROUNDOFF_FLOOR_LIMIT {
            floor
        } else {
            0.0
        };
    }

    /// Whether the iterate of recurrence residual `rel` is to be judged by its true residual.
    pub fn judge_due(&self, rel: f64) -> bool {
        self.active && rel <= self.scale * self.floor
    }

    /// Whether the iterate of recurrence residual `rel` is to be judged early: above the look's
    /// threshold ([`FloorProbe::judge_due`]) but within [`ROUNDOFF_MARGIN`] of it, where the
    /// judge may already accept it, and below half the residual of the last early look that
    /// missed ([`FloorProbe::early_missed`]: one look per band of the margin's width, however
    /// slowly a cheap preconditioner's recurrence crosses it). A miss there does not restart: the
    /// recurrence goes on. It costs two products with `A` (the true residual and the judge's
    /// floor), worth one iteration less where each iteration is a whole inner solve
    /// (`laplacian-natural`'s outer PCG, [`crate::schur::NaturalSchur`]).
    pub fn early_look_due(&self, rel: f64) -> bool {
        let at = self.scale * self.floor;
        self.active && at > 0.0 && rel > at && rel <= ROUNDOFF_MARGIN * at && rel < self.early_below
    }

    /// The early look at recurrence residual `rel` missed: the next one comes below `rel / 2`.
    pub fn early_missed(&mut self, rel: f64) {
        self.early_below = rel / 2.0;
    }

    /// The judged iterate missed. Returns `true` the first time: restart from the true residual
    /// (the recurrence's drift, which a restart removes, often holds the true residual just
    /// above the margin: 2.3e-6 against a floor of 1.1e-6 at 1024^2, `laplacian`, f32 V-cycles;
    /// replacing the recurrence residual by the true one and going on with the same search
    /// direction instead made PCG diverge there); later misses look again a decade further down
    /// the recurrence.
    pub fn missed(&mut self) -> bool {
        if !self.restarted {
            self.restarted = true;
            return true;
        }
        self.scale /= 10.0;
        false
    }
}

/// Outcome of one conjugate-gradient solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CgInfo {
    /// Iterations performed.
    pub iterations: usize,
    /// The f64 relative residual of the returned iterate, recomputed from `b - A x`.
    pub relative_residual: f64,
    /// `Some(floor)` when the iterate was accepted at the round-off floor
    /// ([`StopRule::accept_roundoff`]).
    pub roundoff_floor: Option<f64>,
}

/// Preconditioned conjugate gradients for SPD `A`, in f64.
///
/// `x` holds the initial guess on entry and the solution on return. The recurrence residual is
/// trusted only to decide when to stop; the true residual `b - A x` is then recomputed and judged
/// by `rule` (a plain `f64` is the tolerance; see [`StopRule`]); if it misses (round-off drift),
/// the iteration restarts from it. Two restarts in a row that each ran the recurrence residual
/// down to the target but left the true residual more than half of what it was stop the solve:
/// the iterate sits at the round-off floor. Under [`StopRule::accept_roundoff`] the true residual
/// is also judged where the recurrence residual reaches an estimate of the floor
/// ([`FloorProbe`]), so that a solve whose tolerance lies below the floor stops there rather
/// than where the recurrence meets the tolerance. `progress` is called every
/// [`Preconditioner::report_every`] iterations (10 by default) and may
/// return `false` to cancel ([`GlattError::Cancelled`]). Returns [`GlattError::NotConverged`]
/// with the figures (and the floor, when the residual lies at it) when `max_iterations` is
/// reached or the solve stalls.
pub fn pcg(
    a: &dyn LinearOperator,
    precond: &dyn Preconditioner,
    b: &[f64],
    x: &mut [f64],
    rule: impl Into<StopRule>,
    max_iterations: usize,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<CgInfo> {
    let rule: StopRule = rule.into();
    // Data far from 1 (1e-200, 1e200): solve `A (s x) = s b` for a power of two `s`
    // ([`unit_scale`]), whose dot products neither underflow nor overflow.
    let s = unit_scale(b);
    if s == 1.0 || b.len() != x.len() {
        return pcg_scaled(a, precond, b, x, rule, max_iterations, progress);
    }
    let bs: Vec<f64> = b.iter().map(|v| v * s).collect();
    x.iter_mut().for_each(|v| *v *= s);
    if x.iter().any(|v| !v.is_finite()) {
        // A guess far larger than this data: start from zero instead.
        x.iter_mut().for_each(|v| *v = 0.0);
    }
    let out = pcg_scaled(a, precond, &bs, x, rule, max_iterations, progress);
    let unscaled = unscale(x, s);
    out.and_then(|info| unscaled.map(|()| info))
}

/// [`pcg`] on a right-hand side of moderate magnitude.
fn pcg_scaled(
    a: &dyn LinearOperator,
    precond: &dyn Preconditioner,
    b: &[f64],
    x: &mut [f64],
    rule: StopRule,
    max_iterations: usize,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<CgInfo> {
    let tol = rule.tol;
    let n = a.dim();
    if b.len() != n || x.len() != n {
        return Err(GlattError::LengthMismatch {
            what: "right-hand side / initial guess length".into(),
            expected: n,
            got: if b.len() != n { b.len() } else { x.len() },
        });
    }
    if !(tol > 0.0 && tol.is_finite()) {
        return Err(GlattError::InvalidTolerance(tol));
    }
    let nb = norm(b);
    if nb == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return Ok(CgInfo {
            iterations: 0,
            relative_residual: 0.0,
            roundoff_floor: None,
        });
    }
    if !nb.is_finite() {
        return Err(overflow_error(nb));
    }
    let solver = format!("pcg ({})", precond.name());
    let mut r = vec![0.0; n];
    let mut z = vec![0.0; n];
    let mut p = vec![0.0; n];
    let mut ap = vec![0.0; n];
    let mut it = 0usize;
    let mut last_true = f64::INFINITY;
    let mut stalls = 0usize;
    let report_every = precond.report_every().max(1);
    let mut probe = FloorProbe::new(rule);
    let mut true_r: Vec<f64> = Vec::new();
    // Whether the last cycle ended at a missed floor check, not at the target: its restart
    // is no stall.
    let mut restart = false;
    loop {
        // (Re)start from the true residual.
        a.residual_into(x, b, &mut r);
        let true_rel = norm(&r) / nb;
        if !true_rel.is_finite() {
            if it == 0 && x.iter().all(|v| v.is_finite()) {
                return Err(overflow_error(true_rel));
            }
            return Err(rule.not_converged(&solver, it, true_rel, None));
        }
        let floor = match rule.judge(a, x, b, true_rel) {
            Verdict::Met { roundoff_floor } => {
                return Ok(CgInfo {
                    iterations: it,
                    relative_residual: true_rel,
                    roundoff_floor,
                })
            }
            Verdict::Missed { roundoff_floor } => roundoff_floor,
        };
        stalls = if restart {
            stalls
        } else if true_rel > 0.5 * last_true {
            stalls + 1
        } else {
            0
        };
        last_true = last_true.min(true_rel);
        if it >= max_iterations || stalls >= 2 {
            return Err(rule.not_converged(&solver, it, true_rel, floor));
        }
        precond.apply(&r, &mut z);
        p.copy_from_slice(&z);
        let mut rz = dot(&r, &z);
        // Aim a little below tol so that the recomputed residual usually passes first time.
        let target = 0.5 * tol * nb;
        let cycle_start = it;
        let mut diverged = false;
        restart = false;
        let mut overflow = rz == f64::INFINITY;
        while it < max_iterations && rz > 0.0 && rz.is_finite() {
            a.apply(&p, &mut ap);
            let pap = dot(&p, &ap);
            if pap.is_nan() || pap <= 0.0 || pap.is_infinite() {
                // Breakdown: A is not positive definite along p (or p vanished, or p . A p
                // overflows).
                overflow = pap == f64::INFINITY;
                break;
            }
            let step = rz / pap;
            for i in 0..n {
                x[i] += step * p[i];
                r[i] -= step * ap[i];
            }
            it += 1;
            let rn = norm(&r);
            if it % report_every == 0
                && !progress(Progress {
                    rhs: 0,
                    iterations: it,
                    relative_residual: rn / nb,
                })
            {
                return Err(GlattError::Cancelled { iterations: it });
            }
            if rn <= target {
                break;
            }
            let rel = rn / nb;
            if probe.estimate_due(rel) {
                probe.record(rel, roundoff_floor(a, x, b));
            }
            let early = probe.early_look_due(rel);
            if early || probe.judge_due(rel) {
                // At the round-off floor by the recurrence (or within the judge's margin of it:
                // an early look): judge the true residual.
                true_r.resize(n, 0.0);
                a.residual_into(x, b, &mut true_r);
                let rel = norm(&true_r) / nb;
                if let Verdict::Met { roundoff_floor } = rule.judge(a, x, b, rel) {
                    return Ok(CgInfo {
                        iterations: it,
                        relative_residual: rel,
                        roundoff_floor,
                    });
                }
                if early {
                    probe.early_missed(rn / nb);
                } else if probe.missed() {
                    restart = true;
                    break;
                }
            }
            if rn > 1e6 * true_rel * nb {
                // A million times where the cycle began: the residual of CG may rise before it
                // falls (it minimises the error's A-norm), but not like this unless the
                // preconditioner is not positive definite (e.g. an inaccurate inner solve).
                // Restart from the true residual; if that did not improve either, the solve
                // stops as stalled.
                diverged = true;
                break;
            }
            precond.apply(&r, &mut z);
            let rz_new = dot(&r, &z);
            if !(rz_new > 0.0 && rz_new.is_finite()) {
                // Breakdown: the preconditioner is not positive definite along r.
                break;
            }
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                p[i] = z[i] + beta * p[i];
            }
        }
        if diverged {
            stalls = stalls.max(1);
        }
        if it == cycle_start {
            // Not a single step (immediate breakdown): restarting cannot help.
            if overflow {
                return Err(overflow_error(true_rel));
            }
            stalls = 2;
        }
        if !x.iter().all(|v| v.is_finite()) {
            return Err(rule.not_converged(&solver, it, f64::NAN, None));
        }
    }
}

/// Plain PCG for the inner solve of a nested preconditioner: `a x = b` from `x = 0` with the
/// preconditioner `apply(r, z)`, until the recursive residual is at most `tol |b|` or
/// `max_iterations` are done, stopping early with what it reached where `r . z` or `p . A p`
/// is no longer positive (a preconditioner positive definite only up to rounding) or not
/// finite. No true residual is formed: the outer solve judges the result. Returns the
/// iterations and the recursive relative residual (0 for a zero `b`, NaN for a tolerance that
/// gives no finite positive target). The inner solves of [`crate::schur::NaturalSchur`] on the
/// CPU and of its device counterpart with an f32 V-cycle.
pub fn pcg_recursive(
    a: &dyn LinearOperator,
    apply: &mut dyn FnMut(&[f64], &mut [f64]),
    b: &[f64],
    x: &mut [f64],
    tol: f64,
    max_iterations: usize,
) -> (usize, f64) {
    let n = b.len();
    x.iter_mut().for_each(|v| *v = 0.0);
    let gn = norm(b);
    let target = tol * gn;
    if gn == 0.0 {
        return (0, 0.0);
    }
    if !(target > 0.0 && target.is_finite()) {
        return (0, f64::NAN);
    }
    let mut r = b.to_vec();
    let mut z = vec![0.0; n];
    let mut ap = vec![0.0; n];
    apply(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let mut it = 0;
    let mut rn = gn;
    while it < max_iterations && rz > 0.0 && rz.is_finite() {
        a.apply(&p, &mut ap);
        let pap = dot(&p, &ap);
        if !(pap > 0.0 && pap.is_finite()) {
            break;
        }
        let step = rz / pap;
        for i in 0..n {
            x[i] += step * p[i];
            r[i] -= step * ap[i];
        }
        it += 1;
        rn = norm(&r);
        if rn <= target {
            break;
        }
        apply(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    (it, rn / gn)
}

/// A factor as a preconditioner (`z = P^-1 r` by two triangular solves); built by
/// [`DirectSolver::factor_preconditioner`], which checks that the factor exists and has the
/// size of the system it preconditions.
#[derive(Debug, Clone, Copy)]
pub struct FactorPreconditioner<'a>(&'a DirectSolver);

impl Preconditioner for FactorPreconditioner<'_> {
    fn name(&self) -> &str {
        "cholesky"
    }
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        z.copy_from_slice(r);
        if self.0.apply_inverse(z).is_err() {
            // Unreachable (factor and length checked by the constructor); a NaN direction makes
            // PCG report non-convergence rather than a wrong answer.
            z.fill(f64::NAN);
        }
    }
}

/// The most iterative-refinement steps [`DirectSolver::solve`] takes.
pub const MAX_REFINEMENT_STEPS: usize = 20;

/// Sparse Cholesky solver (faer) for SPD systems whose sparsity pattern is fixed.
///
/// [`DirectSolver::analyze`] computes the fill-reducing ordering (faer's approximate minimum
/// degree) and symbolic factor once per pattern, [`DirectSolver::analyze_ordered`] the symbolic
/// factor for a given ordering (the geometric nested dissection of
/// [`crate::ordering::nested_dissection`] on grids); [`DirectSolver::factorize`] computes the
/// numeric factor for new values on the same pattern (for example a new alpha), and
/// [`DirectSolver::solve`] solves with a few steps of iterative refinement so that the f64
/// residual contract is met whenever the factor allows.
#[derive(Debug, Clone)]
pub struct DirectSolver {
    n: usize,
    row_ptr: Vec<usize>,
    col_idx: Vec<usize>,
    symbolic: Arc<SymbolicCholesky<usize>>,
    /// The factor's values on the symbolic structure, once factored.
    numeric: Option<Vec<f64>>,
    /// Seconds the last numeric factorisation took.
    factor_seconds: f64,
    /// Seconds the fastest application of the factor took (0 before the first): the least
    /// disturbed measurement, the pattern and so the work being the same for every factor.
    apply_seconds: std::cell::Cell<f64>,
    /// Numeric factorisations started (successful or not), see [`DirectSolver::generation`].
    generation: u64,
}

/// What a failure of faer's sparse machinery (not the numbers) means.
fn faer_reason(e: FaerError) -> &'static str {
    match e {
        FaerError::IndexOverflow => "the factor's indices overflow",
        FaerError::OutOfMemory => "out of memory for the factor",
        _ => "faer reported an internal error",
    }
}

/// faer's symbolic Cholesky analysis of the lower triangle of `a`'s (structurally symmetric)
/// pattern, whose column indices `cols` are [`wide_columns`] of `a`, ordered by `perm`
/// (`perm[k]`: the unknown eliminated `k`-th) or, without one, by approximate minimum degree.
fn symbolic_cholesky(a: &CsrMatrix, cols: &[usize], perm: Option<&[usize]>) -> Result<SymbolicCholesky<usize>> {
    let n = a.square_dim("direct solver")?;
    let inverse = match perm {
        None => None,
        Some(p) if p.len() != n => {
            return Err(GlattError::LengthMismatch {
                what: "fill-reducing ordering".into(),
                expected: n,
                got: p.len(),
            })
        }
        Some(p) => {
            let mut inverse = vec![usize::MAX; n];
            for (k, &i) in p.iter().enumerate() {
                match inverse.get_mut(i) {
                    Some(slot) if *slot == usize::MAX => *slot = k,
                    _ => {
                        return Err(GlattError::InvalidInput(format!(
                            "the fill-reducing ordering is not a permutation of 0..{n} (entry {k} is {i})"
                        )))
                    }
                }
            }
            Some(inverse)
        }
    };
    // A symmetric matrix in CSR is the same arrays read as CSC (faer's indices: usize).
    let sym = SymbolicSparseColMatRef::new_checked(n, n, a.row_ptr(), None, cols);
    let ordering = match (perm, &inverse) {
        (Some(p), Some(inverse)) => SymmetricOrdering::Custom(PermRef::new_checked(p, inverse, n)),
        _ => SymmetricOrdering::Amd,
    };
    factorize_symbolic_cholesky(sym, Side::Lower, ordering, CholeskySymbolicParams::default()).map_err(|e| {
        GlattError::Factorization(format!(
            "symbolic analysis of the {n}x{n} system failed: {}",
            faer_reason(e)
        ))
    })
}

/// The column indices of `a` as faer's `usize` indices.
fn wide_columns(a: &CsrMatrix) -> Vec<usize> {
    a.col_idx().iter().map(|&c| c as usize).collect()
}

impl DirectSolver {
    /// Symbolic analysis of the (structurally symmetric) pattern of `a`, ordered by faer's
    /// approximate minimum degree.
    pub fn analyze(a: &CsrMatrix) -> Result<Self> {
        Self::with_symbolic(a, None)
    }

    /// Symbolic analysis of the (structurally symmetric) pattern of `a` for the elimination order
    /// `perm` (`perm[k]` is the unknown eliminated `k`-th; an error unless a permutation of
    /// `0..n`), for example [`crate::ordering::nested_dissection`].
    pub fn analyze_ordered(a: &CsrMatrix, perm: &[usize]) -> Result<Self> {
        Self::with_symbolic(a, Some(perm))
    }

    /// The analysis for `perm` (see [`symbolic_cholesky`]), keeping the pattern it analysed.
    fn with_symbolic(a: &CsrMatrix, perm: Option<&[usize]>) -> Result<Self> {
        let col_idx = wide_columns(a);
        let symbolic = symbolic_cholesky(a, &col_idx, perm)?;
        Ok(Self {
            n: a.nrows(),
            row_ptr: a.row_ptr().to_vec(),
            col_idx,
            symbolic: Arc::new(symbolic),
            numeric: None,
            factor_seconds: 0.0,
            apply_seconds: std::cell::Cell::new(0.0),
            generation: 0,
        })
    }

    /// Non-zeros of the Cholesky factor of `a`'s (structurally symmetric) pattern, from faer's
    /// symbolic analysis with the default ordering [`DirectSolver::analyze`] uses (approximate
    /// minimum degree): the factor's values take 8 bytes each (the memory the benchmarks compare
    /// multigrid with).
    pub fn factor_nonzeros(a: &CsrMatrix) -> Result<usize> {
        Self::factor_nonzeros_ordered(a, None)
    }

    /// Non-zeros of the Cholesky factor of `a`'s pattern for the elimination order `perm`, or
    /// with approximate minimum degree for `None` (see [`DirectSolver::analyze_ordered`]).
    pub fn factor_nonzeros_ordered(a: &CsrMatrix, perm: Option<&[usize]>) -> Result<usize> {
        symbolic_cholesky(a, &wide_columns(a), perm).map(|s| s.len_val())
    }

    /// Non-zeros of this solver's Cholesky factor (8 bytes each once factored).
    pub fn nonzeros(&self) -> usize {
        self.symbolic.len_val()
    }

    /// Bytes this solver holds: the factor's values once factored (8 per non-zero) and its copy
    /// of the analysed pattern (8 per row pointer and column index); faer's symbolic structure
    /// (supernode and row lists, a small fraction of the values) is not counted.
    pub fn memory_bytes(&self) -> usize {
        self.numeric.as_ref().map_or(0, |v| v.len() * 8) + (self.row_ptr.len() + self.col_idx.len()) * 8
    }

    /// Numeric Cholesky factorisation of `a`, which must have the analysed pattern.
    pub fn factorize(&mut self, a: &CsrMatrix) -> Result<()> {
        self.check_pattern(a)?;
        self.numeric = None;
        self.generation += 1;
        let t = std::time::Instant::now();
        let n = self.n;
        let out_of_memory = || {
            GlattError::Factorization(format!(
                "Cholesky factorisation of the {n}x{n} system failed: {}",
                faer_reason(FaerError::OutOfMemory)
            ))
        };
        let par = faer::get_global_parallelism();
        let mut values = Vec::new();
        values
            .try_reserve_exact(self.symbolic.len_val())
            .map_err(|_| out_of_memory())?;
        values.resize(self.symbolic.len_val(), 0.0);
        let mut scratch = MemBuffer::try_new(
            self.symbolic
                .factorize_numeric_llt_scratch::<f64>(par, Default::default()),
        )
        .map_err(|_| out_of_memory())?;
        let sym = SymbolicSparseColMatRef::new_checked(n, n, &self.row_ptr, None, &self.col_idx);
        let mat = SparseColMatRef::new(sym, a.values());
        self.symbolic
            .factorize_numeric_llt::<f64>(
                &mut values,
                mat,
                Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut scratch),
                Default::default(),
            )
            .map_err(|NumericLltError::NonPositivePivot { index }| {
                GlattError::Factorization(format!(
                    "Cholesky factorisation failed: the system matrix is not positive definite \
                     (pivot {index} of {n} in elimination order is not positive)"
                ))
            })?;
        self.numeric = Some(values);
        self.factor_seconds = t.elapsed().as_secs_f64();
        Ok(())
    }

    /// How many numeric factorisations were started (the factor, or its absence after a failed
    /// one, changes exactly when this does): callers that keep data tied to one factor compare it.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Seconds the last numeric factorisation took (0 before the first).
    pub fn factor_seconds(&self) -> f64 {
        self.factor_seconds
    }

    /// Seconds the fastest application of the factor ([`DirectSolver::apply_inverse`]) took so
    /// far (0 before the first).
    pub fn apply_seconds(&self) -> f64 {
        self.apply_seconds.get()
    }

    /// Errors unless `a` has the analysed pattern.
    fn check_pattern(&self, a: &CsrMatrix) -> Result<()> {
        if a.nrows() != self.n
            || a.row_ptr() != self.row_ptr.as_slice()
            || a.nnz() != self.col_idx.len()
            || a.col_idx().iter().zip(&self.col_idx).any(|(&c, &d)| c as usize != d)
        {
            return Err(GlattError::InvalidInput(
                "matrix pattern differs from the analysed one".into(),
            ));
        }
        Ok(())
    }

    /// Whether a numeric factor is present.
    pub fn is_factorized(&self) -> bool {
        self.numeric.is_some()
    }

    /// Overwrites `rhs` (length `n`) with `L^-T L^-1 rhs`, one application of the factor.
    pub fn apply_inverse(&self, rhs: &mut [f64]) -> Result<()> {
        let values = self
            .numeric
            .as_ref()
            .ok_or_else(|| GlattError::Factorization("solve before factorisation".into()))?;
        if rhs.len() != self.n {
            return Err(GlattError::LengthMismatch {
                what: "right-hand side length".into(),
                expected: self.n,
                got: rhs.len(),
            });
        }
        let n = self.n;
        let par = faer::get_global_parallelism();
        let t = std::time::Instant::now();
        let mut scratch = MemBuffer::try_new(self.symbolic.solve_in_place_scratch::<f64>(1, par)).map_err(|_| {
            GlattError::Factorization(format!(
                "solving with the factor of the {n}x{n} system failed: {}",
                faer_reason(FaerError::OutOfMemory)
            ))
        })?;
        let m = MatMut::from_column_major_slice_mut(rhs, n, 1);
        LltRef::new(&self.symbolic, values).solve_in_place_with_conj(Conj::No, m, par, MemStack::new(&mut scratch));
        let seconds = t.elapsed().as_secs_f64();
        let best = self.apply_seconds.get();
        self.apply_seconds
            .set(if best > 0.0 { best.min(seconds) } else { seconds });
        Ok(())
    }

    /// The current factor as a PCG preconditioner for `a`, which must have the analysed pattern
    /// (its values may differ: an earlier alpha). With `P` the factored matrix, PCG's iterations
    /// depend on the spread of the eigenvalues of `P^-1 a` (for smoothing systems
    /// `alpha Q + (1 - alpha) M` factored at `alpha_0`, they lie between `alpha / alpha_0` and
    /// `(1 - alpha) / (1 - alpha_0)`), not on the grid size.
    pub fn factor_preconditioner(&self, a: &CsrMatrix) -> Result<FactorPreconditioner<'_>> {
        if !self.is_factorized() {
            return Err(GlattError::Factorization("solve before factorisation".into()));
        }
        self.check_pattern(a)?;
        Ok(FactorPreconditioner(self))
    }

    /// PCG on `a x = b` preconditioned by the current factor
    /// ([`DirectSolver::factor_preconditioner`]) from the initial guess in `x`, at most
    /// `max_iterations`; the result is judged by the f64 residual like every PCG solve.
    pub fn pcg_with_factor(
        &self,
        a: &CsrMatrix,
        b: &[f64],
        x: &mut [f64],
        tol: f64,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<CgInfo> {
        pcg(a, &self.factor_preconditioner(a)?, b, x, tol, max_iterations, progress)
    }

    /// Solves `a u = b` with the current factor of `a` plus iterative refinement
    /// (`u += L^-T L^-1 (b - a u)`, residual in f64): at least 3 steps unless `tol / 100` is met,
    /// and on while each step at least halves the residual (an ill-conditioned factor, as on
    /// sliver meshes, converges slowly but steadily), at most [`MAX_REFINEMENT_STEPS`]; the
    /// iterate with the smallest residual is returned. Returns `u`, the number of refinement
    /// steps and the relative residual, or [`GlattError::NotConverged`] if the f64 relative
    /// residual still exceeds `tol`.
    pub fn solve(&self, a: &CsrMatrix, b: &[f64], tol: f64) -> Result<(Vec<f64>, usize, f64)> {
        self.solve_with(a, b, tol.into())
            .map(|(u, steps, rel, _)| (u, steps, rel))
    }

    /// [`DirectSolver::solve`] judged by `rule`; also returns the round-off floor the solution
    /// was accepted at ([`StopRule::accept_roundoff`]), if it was.
    pub fn solve_with(&self, a: &CsrMatrix, b: &[f64], rule: StopRule) -> Result<(Vec<f64>, usize, f64, Option<f64>)> {
        let tol = rule.tol;
        let nb = norm(b);
        if !nb.is_finite() {
            return Err(overflow_error(nb));
        }
        let mut u = b.to_vec();
        self.apply_inverse(&mut u)?;
        let mut steps = 0;
        let mut rel;
        let mut r = vec![0.0; self.n];
        let mut best: Option<(f64, Vec<f64>)> = None;
        loop {
            a.residual_into(&u, b, &mut r);
            let rn = norm(&r);
            rel = if nb > 0.0 { rn / nb } else { rn };
            if !rel.is_finite() {
                if steps == 0 {
                    // The factor's solution (or its product with `a`) overflows.
                    return Err(overflow_error(rel));
                }
                break;
            }
            let previous = best.as_ref().map_or(f64::INFINITY, |(p, _)| *p);
            if rel < previous {
                best = Some((rel, u.clone()));
            }
            let stalled = rel > 0.5 * previous;
            if rel <= tol * 0.01 || steps >= MAX_REFINEMENT_STEPS || (steps >= 3 && stalled) {
                break;
            }
            self.apply_inverse(&mut r)?;
            for (ui, di) in u.iter_mut().zip(&r) {
                *ui += di;
            }
            steps += 1;
        }
        if let Some((best_rel, best_u)) = best.filter(|(p, _)| rel.is_nan() || rel > *p) {
            rel = best_rel;
            u = best_u;
        }
        match rule.judge(a, &u, b, rel) {
            Verdict::Met { roundoff_floor } => Ok((u, steps, rel, roundoff_floor)),
            Verdict::Missed { roundoff_floor } => {
                Err(rule.not_converged("direct (cholesky)", steps, rel, roundoff_floor))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn laplacian_1d(n: usize, shift: f64) -> CsrMatrix {
        let mut t = Vec::new();
        for i in 0..n {
            t.push((i, i, 2.0 + shift));
            if i > 0 {
                t.push((i, i - 1, -1.0));
            }
            if i + 1 < n {
                t.push((i, i + 1, -1.0));
            }
        }
        CsrMatrix::from_triplets(n, n, &t).expect("valid triplets")
    }

    #[test]
    fn ordered_factor_solves_like_the_default_one() {
        let g = crate::GridDomain::from_fn(40, 40, 1.0 / 39.0, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45).expect("grid");
        use crate::Discretization;
        let q = g.energy_matrix(Energy::Hessian).expect("hessian");
        let (a, qv, mv) = q.with_diagonal_component(&g.mass_diagonal()).expect("system");
        let values: Vec<f64> = qv.iter().zip(&mv).map(|(q, m)| 1e-3 * q + 0.999 * m).collect();
        let a = CsrMatrix::from_csr(a.nrows(), a.ncols(), a.row_ptr().to_vec(), a.col_idx().to_vec(), values)
            .expect("system");
        let perm =
            crate::ordering::nested_dissection(&a, &crate::ordering::grid_positions(g.nodes())).expect("ordering");
        let b: Vec<f64> = (0..a.nrows())
            .map(|i| ((i * 7919) % 101) as f64 / 101.0 - 0.5)
            .collect();
        let mut amd = DirectSolver::analyze(&a).expect("analysis");
        let mut nd = DirectSolver::analyze_ordered(&a, &perm).expect("analysis");
        assert_eq!(
            nd.nonzeros(),
            DirectSolver::factor_nonzeros_ordered(&a, Some(&perm)).expect("analysis")
        );
        assert_eq!(amd.nonzeros(), DirectSolver::factor_nonzeros(&a).expect("analysis"));
        amd.factorize(&a).expect("factor");
        nd.factorize(&a).expect("factor");
        let (u, _, rel) = nd.solve(&a, &b, 1e-12).expect("solve");
        let (v, _, _) = amd.solve(&a, &b, 1e-12).expect("solve");
        assert!(rel <= 1e-12);
        let diff = u.iter().zip(&v).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        let scale = v.iter().map(|x| x.abs()).fold(0.0, f64::max);
        assert!(diff <= 1e-9 * scale, "orderings differ by {diff} (scale {scale})");
        // An indefinite matrix on the same pattern is refused, with the pivot.
        let neg = a.scaled(-1.0);
        assert!(matches!(nd.factorize(&neg), Err(GlattError::Factorization(m)) if m.contains("not positive definite")));
        assert!(!nd.is_factorized());
    }

    #[test]
    fn an_ordering_is_the_elimination_order() {
        // An arrow matrix: unknown 0 coupled to all. Eliminated last it fills nothing (the
        // factor holds the diagonal and the hub's row, 2n - 1 entries); eliminated first it
        // fills everything (n (n + 1) / 2).
        let n = 10;
        let mut t: Vec<(usize, usize, f64)> = (0..n).map(|i| (i, i, if i == 0 { n as f64 } else { 2.0 })).collect();
        for i in 1..n {
            t.push((0, i, -1.0));
            t.push((i, 0, -1.0));
        }
        let a = CsrMatrix::from_triplets(n, n, &t).expect("arrow");
        let hub_last: Vec<usize> = (1..n).chain([0]).collect();
        let hub_first: Vec<usize> = (0..n).collect();
        assert_eq!(
            DirectSolver::factor_nonzeros_ordered(&a, Some(&hub_last)).expect("analysis"),
            2 * n - 1
        );
        assert_eq!(
            DirectSolver::factor_nonzeros_ordered(&a, Some(&hub_first)).expect("analysis"),
            n * (n + 1) / 2
        );
        let mut d = DirectSolver::analyze_ordered(&a, &hub_last).expect("analysis");
        assert_eq!(d.nonzeros(), 2 * n - 1);
        d.factorize(&a).expect("factor");
        let (_, _, rel) = d.solve(&a, &vec![1.0; n], 1e-14).expect("solve");
        assert!(rel <= 1e-14);
    }

    #[test]
    fn an_ordering_must_be_a_permutation() {
        let a = laplacian_1d(6, 0.5);
        assert!(matches!(
            DirectSolver::analyze_ordered(&a, &[0, 1, 2]),
            Err(GlattError::LengthMismatch {
                expected: 6,
                got: 3,
                ..
            })
        ));
        for bad in [[0, 1, 2, 3, 4, 4], [0, 1, 2, 3, 4, 6]] {
            assert!(
                matches!(
                    DirectSolver::analyze_ordered(&a, &bad),
                    Err(GlattError::InvalidInput(_))
                ),
                "{bad:?}"
            );
        }
        let mut d = DirectSolver::analyze_ordered(&a, &[5, 0, 4, 1, 3, 2]).expect("a permutation");
        d.factorize(&a).expect("factor");
        let b = vec![1.0; 6];
        let (_, _, rel) = d.solve(&a, &b, 1e-14).expect("solve");
        assert!(rel <= 1e-14);
    }

    #[test]
    fn norms_do_not_overflow_and_overflowing_solves_are_input_errors() {
        assert!((norm(&[3e200, 4e200]) / 5e200 - 1.0).abs() < 1e-15);
        assert!((norm(&[3e-200, 4e-200]) / 5e-200 - 1.0).abs() < 1e-15);
        assert_eq!(norm(&[f64::INFINITY, 1.0]), f64::INFINITY);
        assert!(norm(&[f64::NAN, 1.0]).is_nan());
        // Data of 1e300, 1e150, 1e-200 and 1 solve alike (the right-hand side is scaled by a
        // power of two, exactly): the same iterations, the solutions scaled copies.
        let a = laplacian_1d(50, 1e4);
        let solve = |scale: f64| {
            let b: Vec<f64> = (0..50).map(|i| scale * (1.0 + (i as f64 * 0.37).sin())).collect();
            let mut x = vec![0.0; 50];
            let info = pcg(&a, &Jacobi::new(&a), &b, &mut x, 1e-8, 1000, &mut |_| true).expect("solves");
            assert!(info.relative_residual <= 1e-8, "{scale:e}: {info:?}");
            (info.iterations, x.iter().map(|v| v / scale).collect::<Vec<f64>>())
        };
        let (k1, x1) = solve(1.0);
        for scale in [1e300, 1e150, 1e-200, 1e-300] {
            let (k, x) = solve(scale);
            let d = x.iter().zip(&x1).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
            assert!(k == k1 && d <= 1e-12 * norm(&x1), "{scale:e}: {k} vs {k1}, {d:e}");
        }
        // A solution beyond f64 (1e300 / 1e-10): an input error, no endless restarts.
        let a = CsrMatrix::from_diagonal(&[1e-10; 5]);
        let mut x = vec![0.0; 5];
        let r = pcg(&a, &Jacobi::new(&a), &[1e300; 5], &mut x, 1e-8, 1000, &mut |_| true);
        assert!(
            matches!(r, Err(GlattError::InvalidInput(ref m)) if m.contains("exceeds f64's range")),
            "{r:?}"
        );
        assert_eq!(unit_scale(&[3.0, -1.0]), 1.0);
        assert!((0.5..1.0).contains(&(unit_scale(&[0.75e200]) * 0.75e200)));
        assert!((0.5..1.0).contains(&(unit_scale(&[-3e-200]) * 3e-200)));
        assert_eq!(unit_scale(&[0.0, f64::NAN]), 1.0);
        assert_eq!(unit_scale(&[1e-200, f64::NAN]), 1.0);
        for m in [2f64.powi(-300), 2f64.powi(300) * 0.999_999, 5e-324, f64::MAX] {
            let scaled = unit_scale(&[m]) * m;
            assert!(scaled > 0.0 && scaled < 2f64.powi(100), "{m:e}: {scaled:e}");
        }
        assert_eq!(unit_scale(&[2f64.powi(300)]) * 2f64.powi(300), 0.5);
    }

    #[test]
    fn the_floor_probe_estimates_per_decade_and_looks_at_the_estimate() {
        let lenient = StopRule {
            tol: 1e-8,
            accept_roundoff: true,
        };
        let mut p = FloorProbe::new(lenient);
        // Nothing is due above 1e-3; the first estimate at it.
        assert!(!p.estimate_due(2e-3) && !p.judge_due(2e-3));
        assert!(p.estimate_due(1e-3));
        p.record(8e-4, 1e-6);
        // The next estimate a decade below where the last was made; looks at the estimate.
        assert!(!p.estimate_due(1e-4) && p.estimate_due(8e-5));
        assert!(!p.judge_due(1.1e-6) && p.judge_due(1e-6));
        // Early looks within the judge's margin above the estimate, none at or below it; after
        // an early miss the next only below half its residual.
        assert!(!p.early_look_due(2.1e-6) && p.early_look_due(2e-6) && p.early_look_due(1.1e-6));
        assert!(!p.early_look_due(1e-6) && !p.early_look_due(5e-7));
        let mut q = p.clone();
        q.early_missed(1.9e-6);
        assert!(!q.early_look_due(1.8e-6) && !q.early_look_due(1.1e-6));
        // With a higher estimate later, its band lies above: looks again below 0.95e-6.
        q.record(1e-5, 6e-7);
        assert!(q.early_look_due(9e-7) && !q.early_look_due(9.6e-7));
        // The first miss restarts, later ones look a decade further down each.
        assert!(p.missed());
        assert!(p.judge_due(9e-7));
        assert!(!p.missed());
        assert!(!p.judge_due(9e-7) && p.judge_due(1e-7));
        assert!(p.early_look_due(1.5e-7) && !p.early_look_due(3e-7));
        assert!(!p.missed());
        assert!(!p.judge_due(1e-7) && p.judge_due(1e-8));
        // A floor below half the tolerance, or beyond the limit, is never looked at.
        for f in [4e-9, 2e-3, f64::NAN] {
            let mut q = FloorProbe::new(lenient);
            q.record(1e-3, f);
            assert!(!q.judge_due(1e-12) && !q.early_look_due(1e-12), "{f:e}");
        }
        // A strict rule never estimates nor looks.
        let mut strict = FloorProbe::new(StopRule::from(1e-8));
        assert!(!strict.estimate_due(1e-9));
        strict.record(1e-3, 1e-6);
        assert!(!strict.judge_due(1e-9) && !strict.early_look_due(1.5e-6));
    }

    #[test]
    fn a_floor_beyond_the_limit_is_never_accepted() {
        // x of 1e15 against b of 1: the floor is eps / (2 sqrt 3) 1e15, about 0.06.
        let a = CsrMatrix::from_diagonal(&[1.0; 10]);
        let (x, b) = (vec![1e15; 10], vec![1.0; 10]);
        let floor = roundoff_floor(&a, &x, &b);
        assert!(floor > ROUNDOFF_FLOOR_LIMIT);
        let lenient = StopRule {
            tol: 1e-8,
            accept_roundoff: true,
        };
        assert_eq!(
            lenient.judge(&a, &x, &b, floor),
            Verdict::Missed {
                roundoff_floor: Some(floor)
            }
        );
        let e = lenient.not_converged("direct", 1, floor, Some(floor)).to_string();
        assert!(e.contains("too ill-conditioned"), "{e}");
    }

    #[test]
    fn roundoff_floor_of_a_diagonal_system_and_the_suggested_tolerance() {
        // For a diagonal A, ||A (x o s)|| = ||A x|| = ||b||: the floor is eps / (2 sqrt 3).
        let d: Vec<f64> = (0..500).map(|i| 1.0 + (i % 7) as f64 * 1e3).collect();
        let a = CsrMatrix::from_diagonal(&d);
        let x: Vec<f64> = (0..500).map(|i| (i as f64 * 0.37).sin() + 2.0).collect();
        let b = a.mul_vec(&x);
        let floor = roundoff_floor(&a, &x, &b);
        let expected = f64::EPSILON / (2.0 * 3f64.sqrt());
        assert!(
            (floor - expected).abs() <= 1e-12 * expected,
            "{floor:e} vs {expected:e}"
        );
        assert_eq!(roundoff_floor(&a, &x, &vec![0.0; 500]), 0.0);
        // One significant digit, at or above ROUNDOFF_MARGIN times the floor.
        for (f, t) in [
            (1.153e-8, 3e-8),
            (1e-8, 2e-8),
            (4.9e-9, 1e-8),
            (2.6e-7, 6e-7),
            (4.7e-6, 1e-5),
        ] {
            let got = attainable_tolerance(f);
            assert!((got - t).abs() <= 1e-9 * t, "{f:e}: {got:e} != {t:e}");
            assert!(got >= ROUNDOFF_MARGIN * f);
        }
        // A rule judges: met, missed at the floor (named), missed above it (not named).
        let strict = StopRule::from(1e-20);
        assert_eq!(strict.judge(&a, &x, &b, 1e-21), Verdict::Met { roundoff_floor: None });
        assert_eq!(
            strict.judge(&a, &x, &b, floor),
            Verdict::Missed {
                roundoff_floor: Some(floor)
            }
        );
        assert_eq!(strict.judge(&a, &x, &b, 1e-3), Verdict::Missed { roundoff_floor: None });
        assert_eq!(
            strict.judge(&a, &x, &b, f64::NAN),
            Verdict::Missed { roundoff_floor: None }
        );
        let lenient = StopRule {
            accept_roundoff: true,
            ..strict
        };
        assert_eq!(
            lenient.judge(&a, &x, &b, floor),
            Verdict::Met {
                roundoff_floor: Some(floor)
            }
        );
        assert_eq!(
            lenient.judge(&a, &x, &b, 1e-3),
            Verdict::Missed { roundoff_floor: None }
        );
    }

    #[test]
    fn a_factor_of_other_values_preconditions_pcg() {
        // Factor shift 0.1, solve shift 0.12: the eigenvalues of B^-1 A lie in [1, 1.2], so PCG
        // converges in a few iterations where plain CG on this 1D Laplacian needs about n.
        let n = 400;
        let a = laplacian_1d(n, 0.0012);
        let b_mat = laplacian_1d(n, 0.001);
        let mut d = DirectSolver::analyze(&a).expect("analyze");
        let rhs: Vec<f64> = (0..n).map(|i| (i as f64 * 0.05).sin()).collect();
        let mut x = vec![0.0; n];
        let err = d.pcg_with_factor(&a, &rhs, &mut x, 1e-10, 50, &mut |_| true);
        assert!(matches!(err, Err(GlattError::Factorization(_))), "{err:?}");
        d.factorize(&b_mat).expect("factorize");
        let info = d
            .pcg_with_factor(&a, &rhs, &mut x, 1e-10, 50, &mut |_| true)
            .expect("converges");
        assert!(info.iterations <= 10, "{} iterations", info.iterations);
        assert!(relative_residual(&a, &x, &rhs) <= 1e-10);
        let plain = pcg(
            &a,
            &IdentityPreconditioner,
            &rhs,
            &mut vec![0.0; n],
            1e-10,
            50,
            &mut |_| true,
        );
        assert!(matches!(plain, Err(GlattError::NotConverged { .. })), "{plain:?}");
        assert!(d.factor_seconds() > 0.0 && d.apply_seconds() > 0.0);
        // A too small budget is an error with the figures, not an answer.
        let far = laplacian_1d(n, 0.5);
        let miss = d.pcg_with_factor(&far, &rhs, &mut vec![0.0; n], 1e-12, 3, &mut |_| true);
        assert!(
            matches!(miss, Err(GlattError::NotConverged { iterations: 3, .. })),
            "{miss:?}"
        );
        // Another pattern is rejected.
        let other = laplacian_1d(n - 1, 0.0);
        let mut y = vec![0.0; n - 1];
        assert!(d
            .pcg_with_factor(&other, &rhs[1..], &mut y, 1e-10, 50, &mut |_| true)
            .is_err());
    }

    #[test]
    fn refinement_continues_while_it_converges_and_keeps_the_best_iterate() {
        // Factor a perturbed matrix (same pattern), solve the original: each refinement step
        // contracts the error by about ||I - B^-1 A|| ~ 0.3, so 1e-10 needs more than 3 steps.
        let a = laplacian_1d(50, 0.1);
        let b_mat = laplacian_1d(50, 0.16);
        let mut d = DirectSolver::analyze(&a).expect("analyze");
        d.factorize(&b_mat).expect("factorize");
        let rhs: Vec<f64> = (0..50).map(|i| (i as f64 * 0.3).sin()).collect();
        let (u, steps, rel) = d.solve(&a, &rhs, 1e-10).expect("refinement converges");
        assert!(steps > 3 && steps <= MAX_REFINEMENT_STEPS, "{steps} steps");
        assert!(rel <= 1e-10 && relative_residual(&a, &u, &rhs) <= 1e-10);
        // A factor of a very different matrix: refinement contracts by only ~0.98 per step, so it
        // stops once a step no longer halves the residual and reports the best residual seen.
        let far = laplacian_1d(50, 5.0);
        d.factorize(&far).expect("factorize");
        match d.solve(&a, &rhs, 1e-10) {
            Err(GlattError::NotConverged {
                relative_residual: r, ..
            }) => assert!(r.is_finite() && r < 1.0, "{r}"),
            other => panic!("expected NotConverged, got {other:?}"),
        }
    }

    #[test]
    fn pcg_and_direct_agree() {
        let a = laplacian_1d(57, 0.01);
        let b: Vec<f64> = (0..57).map(|i| (i as f64 * 0.3).sin()).collect();
        let mut x = vec![0.0; 57];
        let info = pcg(&a, &Jacobi::new(&a), &b, &mut x, 1e-12, 1000, &mut |_| true).expect("converges");
        assert!(info.relative_residual <= 1e-12);
        assert!(relative_residual(&a, &x, &b) <= 1e-12);
        let mut d = DirectSolver::analyze(&a).expect("analysis");
        d.factorize(&a).expect("spd");
        let (u, _, rel) = d.solve(&a, &b, 1e-12).expect("solve");
        assert!(rel <= 1e-12);
        let diff: f64 = u.iter().zip(&x).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
        assert!(diff < 1e-8, "diff {diff}");
    }

    #[test]
    fn pcg_reports_non_convergence() {
        let a = laplacian_1d(200, 0.0);
        let b = vec![1.0; 200];
        let mut x = vec![0.0; 200];
        let err = pcg(&a, &IdentityPreconditioner, &b, &mut x, 1e-10, 5, &mut |_| true).unwrap_err();
        match err {
            GlattError::NotConverged {
                iterations,
                relative_residual,
                ..
            } => {
                assert_eq!(iterations, 5);
                assert!(relative_residual > 1e-10);
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn pcg_can_be_cancelled() {
        let a = laplacian_1d(300, 0.0);
        let b = vec![1.0; 300];
        let mut x = vec![0.0; 300];
        let err = pcg(&a, &IdentityPreconditioner, &b, &mut x, 1e-14, 10_000, &mut |p| {
            p.iterations < 20
        })
        .unwrap_err();
        assert_eq!(err, GlattError::Cancelled { iterations: 20 });
    }

    #[test]
    fn direct_rejects_indefinite() {
        let mut a = laplacian_1d(10, 0.0);
        let p = a.position(3, 3).expect("diagonal");
        a.values_mut()[p] = -5.0;
        let mut d = DirectSolver::analyze(&a).expect("analysis");
        let e = d.factorize(&a).expect_err("indefinite");
        assert!(matches!(e, GlattError::Factorization(_)), "{e}");
        // One plain sentence, not faer's Debug text.
        let text = e.to_string();
        assert!(
            text.contains("not positive definite") && text.contains("of 10 in elimination order"),
            "{text}"
        );
        assert!(!text.contains("NonPositivePivot") && !text.contains('{'), "{text}");
    }

    #[test]
    fn zero_rhs_gives_zero() {
        let a = laplacian_1d(5, 0.1);
        let mut x = vec![1.0; 5];
        let info = pcg(&a, &Jacobi::new(&a), &[0.0; 5], &mut x, 1e-8, 10, &mut |_| true).expect("ok");
        assert_eq!(info.iterations, 0);
        assert!(x.iter().all(|&v| v == 0.0));
    }
}
