//! The one error type of glatt's core.

use thiserror::Error;

/// Everything that can go wrong in glatt's core: bad input, ill-posed problems, failed solves.
///
/// Each variant carries the figures needed to print one clear line.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GlattError {
    /// The domain has no unknowns (empty mask, empty mesh).
    #[error("empty domain: {0}")]
    EmptyDomain(String),
    /// The smoothing weight must lie strictly between 0 and 1.
    #[error("alpha must lie in the open interval (0, 1), got {0}")]
    InvalidAlpha(f64),
    /// The tolerance must be positive and finite.
    #[error("tolerance must be positive and finite, got {0}")]
    InvalidTolerance(f64),
    /// A number that must be finite is NaN or infinite.
    #[error("{what} {index} is not finite ({value})")]
    NonFinite {
        /// What the number is (for example "data value", "x coordinate of vertex").
        what: String,
        /// Its index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// Two sizes that must agree do not.
    #[error("{what}: expected {expected}, got {got}")]
    LengthMismatch {
        /// What was counted.
        what: String,
        /// The size required.
        expected: usize,
        /// The size given.
        got: usize,
    },
    /// An index lies outside its range.
    #[error("{what} {index} is out of range (there are {len})")]
    IndexOutOfRange {
        /// What the index refers to.
        what: String,
        /// The offending index.
        index: usize,
        /// The number of valid indices.
        len: usize,
    },
    /// Malformed input that is none of the above.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// The problem has no unique solution (for example interpolation with too few constraints).
    #[error("ill-posed problem: {0}")]
    IllPosed(String),
    /// An iterative solver stopped before meeting the tolerance.
    #[error(
        "solver {solver} did not converge: relative residual {relative_residual:.3e} > tolerance {tol:.1e} after {iterations} iterations{}",
        roundoff_note(*.roundoff_floor)
    )]
    NotConverged {
        /// The solver that failed.
        solver: String,
        /// Iterations performed.
        iterations: usize,
        /// The f64 relative residual `||b - A u|| / ||b||` reached.
        relative_residual: f64,
        /// The tolerance asked for.
        tol: f64,
        /// `Some(floor)` when the solve stopped near the f64 round-off floor of its system:
        /// the residual reached is at most [`crate::solver::ROUNDOFF_MARGIN`] times the residual
        /// the rounding of the solution to f64 alone leaves ([`crate::solver::roundoff_floor`]),
        /// so `tol` is at or below what f64 can attain; a tolerance above the margin times the
        /// floor can be met.
        roundoff_floor: Option<f64>,
    },
    /// The direct factorisation failed (the matrix is not numerically positive definite).
    #[error("factorisation failed: {0}")]
    Factorization(String),
    /// A triangle mesh violates a requirement (which vertex, which face is in the message).
    #[error("invalid mesh: {0}")]
    InvalidMesh(String),
    /// The GPU path failed: no adapter, device loss, a validation error.
    #[error("gpu: {0}")]
    Gpu(String),
    /// The problem exceeds a limit of the device or of the GPU kernels (`limit_name`: a buffer
    /// limit such as `max_storage_buffer_binding_size`, the workgroups of one dispatch, or the
    /// kernels' 32-bit indices): the problem is too large for this adapter.
    #[error("gpu: problem too large for {adapter}: {what} needs {needs} {unit}, {limit_name} is {limit}")]
    DeviceLimit {
        /// The adapter's name.
        adapter: String,
        /// What exceeds the limit (a buffer, a dispatch, an index).
        what: String,
        /// How much of `unit` it needs.
        needs: u64,
        /// What `needs` and `limit` count: `bytes`, `rows`, `non-zeros`, ...
        unit: &'static str,
        /// The limit exceeded.
        limit_name: &'static str,
        /// The limit's value.
        limit: u64,
    },
    /// The caller cancelled the solve.
    #[error("solve cancelled after {iterations} iterations")]
    Cancelled {
        /// Iterations performed before the cancellation was seen.
        iterations: usize,
    },
}

/// Result alias used throughout glatt.
pub type Result<T, E = GlattError> = std::result::Result<T, E>;

/// The sentence [`GlattError::NotConverged`] adds when a solve stopped at the round-off floor.
fn roundoff_note(floor: Option<f64>) -> String {
    match floor {
        Some(f) if f > crate::solver::ROUNDOFF_FLOOR_LIMIT => format!(
            "; rounding the solution to f64 alone leaves a relative residual of about {f:.1e} on this \
             system: it is too ill-conditioned for f64 (alpha too close to 1, or extreme values)"
        ),
        Some(f) => format!(
            "; that is near the f64 round-off floor of this system (rounding the solution to f64 alone \
             leaves about {f:.1e}): ask for a tolerance of {:.0e} or more",
            crate::solver::attainable_tolerance(f)
        ),
        None => String::new(),
    }
}
