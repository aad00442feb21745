//! Smoothed-aggregation algebraic multigrid (SA-AMG) for the mesh systems
//! `A = alpha Q + (1 - alpha) M`, used as a symmetric [`Preconditioner`] for [`crate::solver::pcg`].
//!
//! # Construction (Vaněk, Mandel, Brezina 1996)
//! Level `l` holds an SPD matrix `A_l` (`A_0 = A`) and `k` near-null-space vectors `B_l`
//! (`n_l x k`, columns of `A_l`'s near kernel; for `hessian` these are the affine functions
//! `1, x, y (, z)`, see [`affine_near_null_space`]). Going from level `l` to `l + 1`:
//! 1. **Strength of connection.** Unknowns are grouped into *nodes* (one unknown per node on the
//!    finest level, the up-to-`k` coarse unknowns of one aggregate on coarser levels). With
//!    `N_ab = ||A_l[a, b]||_F` the block norm and `m_a = max_{b != a} N_ab`, nodes `a != b` are
//!    strongly connected when `N_ab >= theta sqrt(m_a m_b)` (`theta = 0` keeps the whole pattern).
//!    The test ignores the diagonal, so on the finest level of `alpha Q + (1 - alpha) M` (`M`
//!    diagonal) it does not depend on alpha: the aggregates are those of `Q`.
//!    If a level would then coarsen by less than 20% (no strong connections: `A ~ M` for tiny
//!    alpha), it is aggregated again with `theta = 0`.
//! 2. **Aggregation** (the three passes of standard aggregation): (i) every node whose strong
//!    neighbours are all free forms an aggregate with them; (ii) the remaining nodes join an
//!    aggregate of a strong neighbour; (iii) what is left forms aggregates with its free neighbours.
//! 3. **Tentative prolongator.** For aggregate `J` with rows `B_J` of `B_l`, a modified Gram-Schmidt
//!    QR `B_J = Q_J R_J` that drops columns whose residual falls below `1e-10` of their norm (so an
//!    aggregate with fewer unknowns than vectors, or collinear points, gets fewer coarse unknowns).
//!    `T` is block diagonal with the blocks `Q_J` (orthonormal columns) and the coarse vectors are
//!    `B_{l+1} = R`, so `T B_{l+1} = B_l` exactly: the near-null space is reproduced on every level.
//! 4. **Prolongator smoothing** with damped Jacobi: `P = (I - omega / rho D^-1 A_l) T`, with
//!    `D = diag(A_l)`, `rho` a power-iteration estimate of the spectral radius of `D^-1 A_l` and
//!    `omega = 4/3` by default.
//! 5. **Galerkin coarse operator** `A_{l+1} = P^T A_l P` (SPD because `P` has full column rank).
//!
//! Coarsening stops at [`AmgOptions::max_coarse`] unknowns or [`AmgOptions::max_levels`] levels; the
//! coarsest level is factorised with [`DirectSolver`].
//!
//! # The V-cycle
//! [`AggregationAmg::apply`] runs one V-cycle from a zero initial guess: pre-smoothing `S`,
//! restriction of the residual with `P^T`, recursion, prolongation, post-smoothing `S^*` (the
//! `A`-adjoint of `S`). Both smoothers are self-adjoint sweeps (symmetric Gauss-Seidel: a forward
//! and a backward sweep; Chebyshev: a polynomial in `D^-1 A`), so the cycle is a symmetric
//! positive definite operator `B ≈ A^-1`, as conjugate gradients requires.
//!
//! # Cost of a new alpha
//! [`AggregationAmg::rebuild`] keeps the strength graph, the aggregates and the tentative
//! prolongators (the symbolic part: it depends on the values of `A` only through the strength
//! test) and redoes the numeric part: diagonals, spectral radii, `P = (I - w D^-1 A) T`, the
//! Galerkin products and the coarse numeric Cholesky factor (its symbolic analysis is kept).
//! Aggregates chosen for one alpha serve another (tested: from alpha 1e-4 to 1e-2 on bump-domain
//! the rebuilt hierarchy needs the same 31 iterations as a fresh one). The saving is small: on
//! bump-domain (4k) and face (26k) a rebuild took 0.65-1.0x the time of a fresh set-up, because
//! the Galerkin products dominate (`rebuild_s` against `setup_s` in `amg_bench`, 2 shared cores).

use crate::error::{GlattError, Result};
use crate::solver::{dot, Preconditioner};
use crate::sparse::CsrMatrix;
use crate::DirectSolver;

/// The relaxation used on every level but the coarsest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AmgSmoother {
    /// `sweeps` symmetric Gauss-Seidel sweeps (forward then backward) before and after the
    /// coarse correction. Sequential; the CPU default.
    SymmetricGaussSeidel {
        /// Number of symmetric sweeps on each side of the coarse correction.
        sweeps: usize,
    },
    /// The Chebyshev polynomial of `degree` in `D^-1 A` that minimises over
    /// `[rho / 30, 1.1 rho]` (`rho` as for prolongator smoothing), before and after the coarse
    /// correction. Only matrix-vector products and diagonal scalings: the GPU-friendly choice.
    Chebyshev {
        /// Polynomial degree (matrix-vector products per application).
        degree: usize,
    },
}

/// Parameters of [`AggregationAmg::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct AmgOptions {
    /// Strength threshold `theta` in `N_ab >= theta sqrt(m_a m_b)` on the finest level; `0`
    /// keeps every connection. Default `0.2`: with `0` the aggregates of the two-ring stencils of
    /// the mesh energies hold about 40 vertices and PCG needs 60-90 iterations on bump-domain and
    /// face at alpha 1e-2; `0.2` (with coarse `0.3`) gives 33 and 28 (measured with `amg_bench`).
    pub strength_theta: f64,
    /// Strength threshold on the coarser levels, whose Galerkin operators are denser and need
    /// a different threshold than the finite-element stencil of the finest level. Default `0.3`
    /// (`0` or `0.05` coarsen the second level too aggressively: 49-87 iterations on bump-domain).
    pub coarse_strength_theta: f64,
    /// Stop coarsening once a level has at most this many unknowns (it is solved directly).
    pub max_coarse: usize,
    /// Largest number of levels, the finest included.
    pub max_levels: usize,
    /// Prolongator damping `omega` in `P = (I - omega / rho D^-1 A) T`.
    pub prolongator_omega: f64,
    /// Relaxation on each level.
    pub smoother: AmgSmoother,
    /// Power iterations used to estimate `rho(D^-1 A)` on each level.
    pub power_iterations: usize,
}

impl Default for AmgOptions {
    fn default() -> Self {
        Self {
            strength_theta: 0.2,
            coarse_strength_theta: 0.3,
            max_coarse: 300,
            max_levels: 10,
            prolongator_omega: 4.0 / 3.0,
            smoother: AmgSmoother::SymmetricGaussSeidel { sweeps: 2 },
            power_iterations: 30,
        }
    }
}

/// One level of the hierarchy: `A_l`, its smoother data and the transfer to level `l + 1`.
#[derive(Debug, Clone)]
struct Level {
    a: CsrMatrix,
    inv_diag: Vec<f64>,
    /// Estimate of `rho(D^-1 A_l)`.
    rho: f64,
    /// Tentative prolongator `T_l` (pattern-only data: kept by [`AggregationAmg::rebuild`]).
    tentative: Option<CsrMatrix>,
    /// Smoothed prolongator `P_l` and restriction `P_l^T`.
    p: Option<CsrMatrix>,
    r: Option<CsrMatrix>,
}

/// Smoothed-aggregation AMG hierarchy; one application of [`Preconditioner::apply`] is a V-cycle.
#[derive(Debug, Clone)]
pub struct AggregationAmg {
    levels: Vec<Level>,
    coarse: DirectSolver,
    options: AmgOptions,
    num_aggregates: Vec<usize>,
}

/// The affine functions `1, x, y` (planar meshes) or `1, x, y, z` (surfaces) at the unknowns, the
/// null space of the `hessian` energy on planar domains and its near null space on surfaces.
///
/// Coordinates are centred at the bounding-box centre and divided by the half-diagonal, which
/// spans the same space and keeps the columns of comparable size for the QR of the aggregates.
pub fn affine_near_null_space(positions: &[[f64; 3]], planar: bool) -> Vec<Vec<f64>> {
    let dims = if planar { 2 } else { 3 };
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in positions {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    let half_diag = (0..dims).map(|d| (hi[d] - lo[d]).powi(2)).sum::<f64>().sqrt() * 0.5;
    let scale = if half_diag > 0.0 && half_diag.is_finite() {
        1.0 / half_diag
    } else {
        1.0
    };
    let mut out = vec![vec![1.0; positions.len()]];
    for d in 0..dims {
        let c = 0.5 * (lo[d] + hi[d]);
        out.push(positions.iter().map(|p| (p[d] - c) * scale).collect());
    }
    out
}

/// Deterministic pseudo-random start vector in `[-1, 1)` (xorshift), for power iterations.
fn start_vector(n: usize) -> Vec<f64> {
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
        .collect()
}

/// Power-iteration estimate of `rho(D^-1 A)`, run on the similar symmetric matrix
/// `D^-1/2 A D^-1/2`; the Rayleigh quotient of the last iterate is returned.
fn spectral_radius(a: &CsrMatrix, inv_diag: &[f64], iterations: usize) -> f64 {
    let n = a.nrows();
    if n == 0 {
        return 1.0;
    }
    let sq: Vec<f64> = inv_diag.iter().map(|d| d.sqrt()).collect();
    let mut x = start_vector(n);
    let mut y = vec![0.0; n];
    let mut tmp = vec![0.0; n];
    let mut lambda = 0.0;
    for _ in 0..iterations.max(1) {
        let nx = dot(&x, &x).sqrt();
        if nx == 0.0 {
            break;
        }
        x.iter_mut().for_each(|v| *v /= nx);
        for i in 0..n {
            tmp[i] = sq[i] * x[i];
        }
        a.mul_vec_into(&tmp, &mut y);
        for i in 0..n {
            y[i] *= sq[i];
        }
        lambda = dot(&x, &y);
        std::mem::swap(&mut x, &mut y);
    }
    if lambda > 0.0 && lambda.is_finite() {
        lambda
    } else {
        1.0
    }
}

fn inverse_diagonal(a: &CsrMatrix) -> Result<Vec<f64>> {
    a.positive_inverse_diagonal()
        .map_err(|(i, d)| GlattError::InvalidInput(format!("AMG needs a positive diagonal, A[{i},{i}] = {d}")))
}

/// Standard aggregation of the nodes of the strength graph `(ptr, adj)` (no self loops).
/// Returns the aggregate of every node and the number of aggregates.
fn aggregate(ptr: &[usize], adj: &[usize]) -> (Vec<usize>, usize) {
    let n = ptr.len() - 1;
    let free = usize::MAX;
    let mut agg = vec![free; n];
    let mut count = 0;
    // Pass 1: nodes whose whole strong neighbourhood is free seed an aggregate.
    for i in 0..n {
        if agg[i] != free {
            continue;
        }
        let nbrs = &adj[ptr[i]..ptr[i + 1]];
        if nbrs.iter().all(|&j| agg[j] == free) {
            agg[i] = count;
            for &j in nbrs {
                agg[j] = count;
            }
            count += 1;
        }
    }
    // Pass 2: free nodes join the aggregate of a strong neighbour aggregated in pass 1.
    let pass1 = agg.clone();
    for i in 0..n {
        if agg[i] != free {
            continue;
        }
        if let Some(&j) = adj[ptr[i]..ptr[i + 1]].iter().find(|&&j| pass1[j] != free) {
            agg[i] = pass1[j];
        }
    }
    // Pass 3: whatever is left (only possible when pass 2 found no aggregated neighbour).
    for i in 0..n {
        if agg[i] != free {
            continue;
        }
        agg[i] = count;
        for &j in &adj[ptr[i]..ptr[i + 1]] {
            if agg[j] == free {
                agg[j] = count;
            }
        }
        count += 1;
    }
    (agg, count)
}

/// The strength graph on nodes: `node_of[i]` is the node of unknown `i`.
fn strength_graph(a: &CsrMatrix, node_of: &[usize], num_nodes: usize, theta: f64) -> Result<(Vec<usize>, Vec<usize>)> {
    let mut trip = Vec::with_capacity(a.nnz());
    for i in 0..a.nrows() {
        for (j, v) in a.row(i) {
            trip.push((node_of[i], node_of[j], v * v));
        }
    }
    let nrm = CsrMatrix::from_triplets(num_nodes, num_nodes, &trip)?;
    // Largest off-diagonal block norm of every node row.
    let rowmax: Vec<f64> = (0..num_nodes)
        .map(|a| {
            nrm.row(a)
                .filter(|&(b, _)| b != a)
                .fold(0.0f64, |m, (_, v2)| m.max(v2.sqrt()))
        })
        .collect();
    let mut ptr = Vec::with_capacity(num_nodes + 1);
    ptr.push(0);
    let mut adj = Vec::new();
    for a_node in 0..num_nodes {
        for (b_node, v2) in nrm.row(a_node) {
            if b_node != a_node && v2.sqrt() >= theta * (rowmax[a_node] * rowmax[b_node]).sqrt() && v2 > 0.0 {
                adj.push(b_node);
            }
        }
        ptr.push(adj.len());
    }
    Ok((ptr, adj))
}

/// Tentative prolongator of the aggregates: returns `T` (n x nc), the coarse near-null vectors
/// `B_c` (nc x k, row-major per column: `b_c[j][coarse]`) and the node of every coarse unknown.
fn tentative_prolongator(
    node_of: &[usize],
    agg_of_node: &[usize],
    num_aggs: usize,
    b: &[Vec<f64>],
) -> Result<(CsrMatrix, Vec<Vec<f64>>, Vec<usize>)> {
    let n = node_of.len();
    let k = b.len();
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); num_aggs];
    for i in 0..n {
        members[agg_of_node[node_of[i]]].push(i);
    }
    let mut trip = Vec::with_capacity(n * k);
    let mut bc: Vec<Vec<f64>> = vec![Vec::new(); k];
    let mut coarse_node = Vec::new();
    let mut next = 0usize;
    for (agg, rows) in members.iter().enumerate() {
        if rows.is_empty() {
            continue;
        }
        let m = rows.len();
        // Modified Gram-Schmidt with column dropping.
        let mut q: Vec<Vec<f64>> = Vec::new();
        let mut r: Vec<Vec<f64>> = Vec::new(); // r[kept][j]
        for (j, bj) in b.iter().enumerate() {
            let mut v: Vec<f64> = rows.iter().map(|&i| bj[i]).collect();
            let orig = dot(&v, &v).sqrt();
            let mut coeffs = Vec::with_capacity(q.len());
            for qq in &q {
                let c = dot(qq, &v);
                for t in 0..m {
                    v[t] -= c * qq[t];
                }
                coeffs.push(c);
            }
            for (row, c) in r.iter_mut().zip(&coeffs) {
                row[j] = *c;
            }
            let nv = dot(&v, &v).sqrt();
            if orig > 0.0 && nv > 1e-10 * orig {
                v.iter_mut().for_each(|x| *x /= nv);
                q.push(v);
                let mut row = vec![0.0; k];
                row[j] = nv;
                r.push(row);
            }
        }
        for (qi, qq) in q.iter().enumerate() {
            for (t, &i) in rows.iter().enumerate() {
                trip.push((i, next + qi, qq[t]));
            }
        }
        for row in &r {
            for j in 0..k {
                bc[j].push(row[j]);
            }
            coarse_node.push(agg);
        }
        next += q.len();
    }
    let t = CsrMatrix::from_triplets(n, next, &trip)?;
    Ok((t, bc, coarse_node))
}

/// `P = T - (omega / rho) D^-1 A T` and `P^T`.
fn smooth_prolongator(a: &CsrMatrix, inv_diag: &[f64], rho: f64, omega: f64, t: &CsrMatrix) -> Result<CsrMatrix> {
    let mut at = a.matmul(t)?;
    let w = omega / rho;
    let row_ptr = at.row_ptr().to_vec();
    let vals = at.values_mut();
    for i in 0..inv_diag.len() {
        for v in &mut vals[row_ptr[i]..row_ptr[i + 1]] {
            *v *= w * inv_diag[i];
        }
    }
    t.add_scaled(1.0, &at, -1.0)
}

impl AggregationAmg {
    /// Builds the hierarchy for the SPD matrix `a` with near-null-space vectors `near_null`
    /// (each of length `n`; e.g. [`affine_near_null_space`]).
    ///
    /// Errors on a non-square matrix, a non-positive diagonal, wrong vector lengths, no vectors,
    /// or a coarsest matrix that Cholesky rejects (`a` not positive definite).
    pub fn new(a: &CsrMatrix, near_null: &[Vec<f64>], options: &AmgOptions) -> Result<Self> {
        let n = a.square_dim("AMG")?;
        if near_null.is_empty() {
            return Err(GlattError::InvalidInput(
                "AMG needs at least one near-null-space vector".into(),
            ));
        }
        for v in near_null {
            if v.len() != n {
                return Err(GlattError::LengthMismatch {
                    what: "near-null-space vector".into(),
                    expected: n,
                    got: v.len(),
                });
            }
        }
        if !(options.strength_theta >= 0.0
            && options.coarse_strength_theta >= 0.0
            && options.prolongator_omega > 0.0
            && options.max_levels >= 1)
        {
            return Err(GlattError::InvalidInput(format!("invalid AMG options {options:?}")));
        }
        let mut levels = Vec::new();
        let mut num_aggregates = Vec::new();
        let mut cur = a.clone();
        let mut b: Vec<Vec<f64>> = near_null.to_vec();
        let mut node_of: Vec<usize> = (0..n).collect();
        let mut num_nodes = n;
        loop {
            let inv_diag = inverse_diagonal(&cur)?;
            let rho = spectral_radius(&cur, &inv_diag, options.power_iterations);
            let nl = cur.nrows();
            if nl <= options.max_coarse || levels.len() + 1 >= options.max_levels {
                levels.push(Level {
                    a: cur,
                    inv_diag,
                    rho,
                    tentative: None,
                    p: None,
                    r: None,
                });
                break;
            }
            let theta = if levels.is_empty() {
                options.strength_theta
            } else {
                options.coarse_strength_theta
            };
            let (ptr, adj) = strength_graph(&cur, &node_of, num_nodes, theta)?;
            let (mut agg, mut naggs) = aggregate(&ptr, &adj);
            let (mut t, mut bc, mut coarse_node) = tentative_prolongator(&node_of, &agg, naggs, &b)?;
            if 5 * t.ncols() > 4 * nl && theta > 0.0 {
                // Nearly diagonal matrices (tiny alpha: A ~ M) have no strong connections at
                // `theta > 0`; aggregate the whole pattern instead (the smoother does the rest).
                let (ptr, adj) = strength_graph(&cur, &node_of, num_nodes, 0.0)?;
                (agg, naggs) = aggregate(&ptr, &adj);
                (t, bc, coarse_node) = tentative_prolongator(&node_of, &agg, naggs, &b)?;
            }
            if 5 * t.ncols() > 4 * nl {
                // Coarsening stalls (fewer than 20% fewer unknowns): this is the coarsest level.
                levels.push(Level {
                    a: cur,
                    inv_diag,
                    rho,
                    tentative: None,
                    p: None,
                    r: None,
                });
                break;
            }
            let p = smooth_prolongator(&cur, &inv_diag, rho, options.prolongator_omega, &t)?;
            let r = p.transpose();
            let next = r.matmul(&cur.matmul(&p)?)?;
            num_aggregates.push(naggs);
            levels.push(Level {
                a: cur,
                inv_diag,
                rho,
                tentative: Some(t),
                p: Some(p),
                r: Some(r),
            });
            cur = next;
            b = bc;
            node_of = coarse_node;
            num_nodes = naggs;
        }
        let last = levels
            .last()
            .ok_or_else(|| GlattError::InvalidInput("empty AMG hierarchy".into()))?;
        let mut coarse = DirectSolver::analyze(&last.a)?;
        coarse.factorize(&last.a)?;
        Ok(Self {
            levels,
            coarse,
            options: options.clone(),
            num_aggregates,
        })
    }

    /// Numeric rebuild for new values of `a` on the pattern of the matrix given to
    /// [`AggregationAmg::new`] (a new alpha): keeps the aggregates, tentative prolongators and the
    /// coarse symbolic factorisation; recomputes diagonals, `rho`, `P`, `P^T A P` and the coarse
    /// numeric factor. Errors if the pattern differs.
    pub fn rebuild(&mut self, a: &CsrMatrix) -> Result<()> {
        let fine = &self.levels[0].a;
        if a.nrows() != fine.nrows() || a.row_ptr() != fine.row_ptr() || a.col_idx() != fine.col_idx() {
            return Err(GlattError::InvalidInput(
                "AMG rebuild needs the sparsity pattern of the original matrix".into(),
            ));
        }
        let mut cur = a.clone();
        let nlev = self.levels.len();
        for l in 0..nlev {
            let inv_diag = inverse_diagonal(&cur)?;
            let rho = spectral_radius(&cur, &inv_diag, self.options.power_iterations);
            let level = &mut self.levels[l];
            level.inv_diag = inv_diag;
            level.rho = rho;
            if let Some(t) = &level.tentative {
                let p = smooth_prolongator(&cur, &level.inv_diag, rho, self.options.prolongator_omega, t)?;
                let r = p.transpose();
                let next = r.matmul(&cur.matmul(&p)?)?;
                level.p = Some(p);
                level.r = Some(r);
                level.a = std::mem::replace(&mut cur, next);
            } else {
                level.a = std::mem::replace(&mut cur, CsrMatrix::identity(0));
            }
        }
        let last = &self.levels[nlev - 1].a;
        self.coarse.factorize(last)?;
        Ok(())
    }

    /// Number of levels, the finest included.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// Unknowns on every level, finest first.
    pub fn level_sizes(&self) -> Vec<usize> {
        self.levels.iter().map(|l| l.a.nrows()).collect()
    }

    /// Number of aggregates formed on every level but the coarsest.
    pub fn aggregate_counts(&self) -> &[usize] {
        &self.num_aggregates
    }

    /// Operator complexity `sum_l nnz(A_l) / nnz(A_0)` (memory and work per cycle relative to `A`).
    pub fn operator_complexity(&self) -> f64 {
        let total: usize = self.levels.iter().map(|l| l.a.nnz()).sum();
        total as f64 / self.levels[0].a.nnz().max(1) as f64
    }

    /// The level matrices `A_0 = A, A_1 = P_0^T A_0 P_0, ...` (the last one is factorised directly).
    pub fn level_matrices(&self) -> Vec<&CsrMatrix> {
        self.levels.iter().map(|l| &l.a).collect()
    }

    /// The smoothed prolongators `P_l` (`n_l x n_{l+1}`), one per level but the coarsest; the
    /// restriction is `P_l^T`.
    pub fn prolongators(&self) -> Vec<&CsrMatrix> {
        self.levels.iter().filter_map(|l| l.p.as_ref()).collect()
    }

    /// The smoother data of every level: `diag(A_l)^-1` and the estimate `rho_l` of
    /// `rho(D_l^-1 A_l)` (Chebyshev interval `[rho/30, 1.1 rho]`).
    pub fn smoother_diagonals(&self) -> Vec<(&[f64], f64)> {
        self.levels.iter().map(|l| (l.inv_diag.as_slice(), l.rho)).collect()
    }

    /// The options the hierarchy was built with.
    pub fn options(&self) -> &AmgOptions {
        &self.options
    }

    /// One smoothing application on level `l` for `A x = b`, updating `x` (self-adjoint).
    fn smooth(&self, l: usize, b: &[f64], x: &mut [f64], scratch: &mut [f64]) {
        let lev = &self.levels[l];
        let a = &lev.a;
        let n = a.nrows();
        match self.options.smoother {
            AmgSmoother::SymmetricGaussSeidel { sweeps } => {
                let (rp, ci, va) = (a.row_ptr(), a.col_idx(), a.values());
                let relax = |i: usize, x: &mut [f64]| {
                    let mut s = b[i];
                    for k in rp[i]..rp[i + 1] {
                        let j = ci[k] as usize;
                        if j != i {
                            s -= va[k] * x[j];
                        }
                    }
                    x[i] = s * lev.inv_diag[i];
                };
                for _ in 0..sweeps {
                    for i in 0..n {
                        relax(i, x);
                    }
                    for i in (0..n).rev() {
                        relax(i, x);
                    }
                }
            }
            AmgSmoother::Chebyshev { degree } => {
                // Chebyshev iteration for D^-1 A on [lo, hi] (Saad, Alg. 12.1), x updated in place.
                let hi = 1.1 * lev.rho;
                let lo = lev.rho / 30.0;
                let theta = 0.5 * (hi + lo);
                let delta = 0.5 * (hi - lo);
                let sigma = theta / delta;
                let mut rho_k = 1.0 / sigma;
                let mut d = vec![0.0; n];
                let res = scratch;
                a.mul_vec_into(x, res);
                for i in 0..n {
                    res[i] = b[i] - res[i];
                    d[i] = res[i] * lev.inv_diag[i] / theta;
                }
                for step in 0..degree {
                    for i in 0..n {
                        x[i] += d[i];
                    }
                    if step + 1 == degree {
                        break;
                    }
                    a.mul_vec_into(x, res);
                    let rho_next = 1.0 / (2.0 * sigma - rho_k);
                    for i in 0..n {
                        let ri = (b[i] - res[i]) * lev.inv_diag[i];
                        d[i] = rho_next * rho_k * d[i] + 2.0 * rho_next / delta * ri;
                    }
                    rho_k = rho_next;
                }
            }
        }
    }

    fn cycle(&self, l: usize, b: &[f64], x: &mut [f64]) {
        let lev = &self.levels[l];
        let (Some(p), Some(r)) = (&lev.p, &lev.r) else {
            x.copy_from_slice(b);
            if self.coarse.apply_inverse(x).is_err() {
                // Unreachable: the coarse factor exists after `new` and `rebuild`.
                x.iter_mut().for_each(|v| *v = 0.0);
            }
            return;
        };
        let n = lev.a.nrows();
        let mut scratch = vec![0.0; n];
        x.iter_mut().for_each(|v| *v = 0.0);
        self.smooth(l, b, x, &mut scratch);
        lev.a.mul_vec_into(x, &mut scratch);
        for i in 0..n {
            scratch[i] = b[i] - scratch[i];
        }
        let bc = r.mul_vec(&scratch);
        let mut xc = vec![0.0; bc.len()];
        self.cycle(l + 1, &bc, &mut xc);
        p.mul_vec_into(&xc, &mut scratch);
        for i in 0..n {
            x[i] += scratch[i];
        }
        self.smooth(l, b, x, &mut scratch);
    }
}

impl Preconditioner for AggregationAmg {
    fn name(&self) -> &str {
        "amg"
    }

    /// One V-cycle for `A z = r` from `z = 0`.
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        self.cycle(0, r, z);
    }
}

/// Parameters of [`amg_trial`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialOptions {
    /// PCG iterations the trial may spend (rounded up to a multiple of 10, at least 20).
    pub iterations: usize,
    /// AMG is recommended when the predicted iteration count to `tol` is at most this.
    pub max_predicted_iterations: f64,
    /// AMG is refused without a trial when [`AggregationAmg::operator_complexity`] exceeds this.
    pub max_operator_complexity: f64,
}

impl Default for TrialOptions {
    fn default() -> Self {
        Self {
            iterations: 30,
            max_predicted_iterations: 150.0,
            max_operator_complexity: 6.0,
        }
    }
}

/// Outcome of [`amg_trial`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialVerdict {
    /// PCG iterations the trial ran.
    pub iterations: usize,
    /// Whether the trial already reached `tol` (then `predicted_iterations == iterations`).
    pub converged: bool,
    /// Measured residual reduction per iteration over the second part of the trial.
    pub convergence_factor: f64,
    /// Predicted iterations to `tol`: trial iterations plus `ln(tol / r) / ln(factor)`.
    pub predicted_iterations: f64,
    /// `predicted_iterations <= max_predicted_iterations`: use AMG-PCG, else the direct solver.
    pub recommended: bool,
}

/// Decides between AMG-preconditioned CG and the direct solver for `A u = b` by a bounded trial.
///
/// Runs PCG with `amg` from `u = 0` for [`TrialOptions::iterations`] iterations and measures the
/// residual reduction factor `q = (r_k / r_10)^(1 / (k - 10))` after the first 10 iterations (the
/// first ones drop fast on smooth error and would predict too optimistically), predicts the
/// iterations to the relative residual `tol` as `k + ln(tol / r_k) / ln q`, and recommends AMG
/// when that is at most [`TrialOptions::max_predicted_iterations`].
///
/// Measured (`amg_bench`, alpha 1e-6..1e-2, `tol = 1e-8`): on bump-domain and face all three
/// energies need 6-48 iterations (trial predictions within 2 of the truth) except
/// `laplacian-natural` on bump-domain at alpha 1e-2 (445 iterations, predicted 679: refused), whose
/// null space (harmonic functions) the affine vectors do not capture; beetle (sliver triangles)
/// needs hundreds at alpha >= 1e-4. The default threshold 150 leaves a wide margin on both sides.
/// The trial costs at most `iterations` V-cycles plus matrix products.
///
/// **The trial alone is not enough:** on beetle at alpha 1e-4 the 30-iteration trial predicted 80
/// iterations, PCG then needed 804 (fast early reduction, then stagnation). Hence the first test:
/// AMG is refused outright when the operator complexity exceeds
/// [`TrialOptions::max_operator_complexity`] (default 6). Measured complexities: bump-domain
/// 2.7-3.3, face 3.6-4.7, beetle 8.7 (its slivers make the coarse operators dense). This rests on
/// three meshes; a mesh-quality test (minimum angle) would be the next thing to measure.
pub fn amg_trial(
    a: &CsrMatrix,
    amg: &AggregationAmg,
    b: &[f64],
    tol: f64,
    options: &TrialOptions,
) -> Result<TrialVerdict> {
    if amg.operator_complexity() > options.max_operator_complexity {
        return Ok(TrialVerdict {
            iterations: 0,
            converged: false,
            convergence_factor: f64::NAN,
            predicted_iterations: f64::INFINITY,
            recommended: false,
        });
    }
    let k = options.iterations.max(20).div_ceil(10) * 10;
    let mut x = vec![0.0; a.nrows()];
    let mut history: Vec<(usize, f64)> = Vec::new();
    let res = crate::solver::pcg(a, amg, b, &mut x, tol, k, &mut |p| {
        history.push((p.iterations, p.relative_residual));
        true
    });
    match res {
        Ok(info) => Ok(TrialVerdict {
            iterations: info.iterations,
            converged: true,
            convergence_factor: if info.iterations > 0 {
                info.relative_residual.powf(1.0 / info.iterations as f64)
            } else {
                0.0
            },
            predicted_iterations: info.iterations as f64,
            recommended: (info.iterations as f64) <= options.max_predicted_iterations,
        }),
        Err(GlattError::NotConverged {
            iterations,
            relative_residual,
            ..
        }) => {
            let first = history.iter().find(|h| h.0 == 10).map_or(1.0, |h| h.1);
            let span = iterations.saturating_sub(10).max(1) as f64;
            let q = (relative_residual / first).powf(1.0 / span);
            let predicted = if q > 0.0 && q < 1.0 && relative_residual.is_finite() {
                iterations as f64 + (tol / relative_residual).ln() / q.ln()
            } else {
                f64::INFINITY
            };
            Ok(TrialVerdict {
                iterations,
                converged: false,
                convergence_factor: q,
                predicted_iterations: predicted,
                recommended: predicted <= options.max_predicted_iterations,
            })
        }
        Err(e) => Err(e),
    }
}
