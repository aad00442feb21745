//! The multigrid V-cycle applied on the device, as the preconditioner of a PCG whose vectors stay
//! on the device (in f64; with f32 kernels the PCG runs on the host, "f32" below): geometric
//! multigrid for grids, smoothed-aggregation AMG for meshes.
//!
//! # V-cycle
//! [`VcyclePlan`] holds the hierarchy of a [`GridMultigrid`] ([`VcyclePlan::from_multigrid`]),
//! of an [`AggregationAmg`] ([`VcyclePlan::from_amg`]), or any list of CSR level operators `A_l`
//! and prolongations `P_l`: per level `A_l`, `D_l^-1`, `P_l` and `P_l^T`, the Chebyshev
//! coefficients of the smoother, and the dense inverse of the coarsest operator (stored as CSR).
//! On every level but the coarsest, `z = V(b)`:
//! 1. pre-smoothing: `degree` Chebyshev steps for `D^-1 A` on `[lambda_max / 30, 1.1 lambda_max]`
//!    (grid V-cycles, [`VcycleOptions::grid`]: `lambda_max / 10`) from `x = 0` (`lambda_max` by
//!    Lanczos steps on the host);
//! 2. residual `r = b - A x`, restricted by `P^T`;
//! 3. the coarse correction (recursively; on the coarsest level the dense inverse) prolongated by
//!    `P` and added to `x`;
//! 4. post-smoothing: the same Chebyshev polynomial from the current `x`.
//!
//! By default ([`VcycleOptions::coarse_cycles`] 2) the coarse correction of every level below
//! level 1 cycles its coarse level twice, the second visit continuing from the first's iterate
//! (a W-cycle below level 1, as the CPU's [`GridMultigrid`]); the AMG hierarchies of meshes run
//! so, and so does the f64 V-cycle of the Schur complement's `Sigma` ([`VcycleOptions::schur`]).
//! The library's grid hierarchies otherwise run a V-cycle ([`VcycleOptions::grid`]: each level
//! corrects with its coarse level once): more PCG iterations, but less time on the device, whose
//! coarse levels cost nearly as much per row as the fine one. Measured (`examples/mg_bench.rs --cycle v|w`, `hessian`, disk with two holes,
//! alpha 1e-3, lavapipe, one run each): 15 / 20 / 22 V-cycle iterations in 2.4 / 13.3 / 54.4 s
//! at 256^2 / 512^2 / 1024^2 against 13 / 17 / 21 W-cycle iterations in 2.9 / 16.6 / 76.2 s (to
//! 1e-8 at 256^2, to the round-off floor, 3e-8 and 6e-7 to 1e-6, beyond; the "f32" section's
//! f64 figures are a separate run that stops at the floor; both before the block form). A W-cycle
//! also cost 161 dispatches per application at 512^2 against 51 (then), which on a GPU is launch
//! latency. The
//! name "V-cycle" covers both shapes.
//!
//! The error propagation of the smoother is a polynomial in `D^-1 A`, self-adjoint in the `A`
//! inner product, and pre- and post-smoothing use the same polynomial, so the V-cycle is symmetric;
//! it is positive definite while the polynomial contracts on the spectrum (the `1.1` margin over
//! the estimated `lambda_max`).
//!
//! The plan is a list of [`Op`]s on named level vectors. [`VcyclePlan::apply`] runs it on the host
//! (the CPU twin); [`GpuVcycle`] runs the same list with the kernels `mg_smooth.wgsl`,
//! `mg_block.wgsl` (`mg_block2.wgsl` on software adapters), `mg_window.wgsl`,
//! `mg_transfer.wgsl` and `mg_spmv.wgsl`, one dispatch per op
//! (up to three for a smoothing step of a level in block form: its regular blocks, its window
//! blocks and its other rows; two or three for a transfer between levels in block form), all in
//! one compute pass.
//!
//! # Storage
//! The device stores the level operators (but the coarsest, which the dense inverse solves),
//! `P_l`, `P_l^T` and the screened Poisson system in stencil form where it saves a quarter of
//! their bytes ([`crate::stencil`]: the stencils the rows share, stored once; per such row the
//! first column of each run; the other rows in CSR; an exact re-encoding, so the device V-cycle
//! equals the CSR one bit for bit), the rest in CSR (the coarsest inverse, `M`). Grid hierarchies
//! have such forms; AMG hierarchies of meshes rarely repeat a row and stay CSR
//! ([`VcycleOptions::stencil_form`] `false`: all CSR). Levels in block form (below) store their
//! irregular rows only, in CSR. Measured before the block form with `examples/mg_bench.rs
//! --storage both` (today `--storage stencil` against `--storage csr`; hessian, disk with two holes, alpha 1e-3, lavapipe, with the W-cycle below
//! level 1 that grids ran then; the same iterations and residuals in both storages): at 256^2 / 512^2 / 1024^2 the device holds 14 / 46 / 152 MB
//! instead of 35 / 135 / 531 MB (the faer factor's values: 55 MB / 315 MB / 1.70 GB), at
//! 0.22 / 1.10 / 4.23 s per PCG iteration instead of 0.24 / 1.32 / 4.96 s; `laplacian` 9 / 33 /
//! 128 MB instead of 19 / 73 / 292 MB, but at 0.22 / 0.71 / 2.15 s per iteration instead of
//! 0.17 / 0.54 / 2.18 s (its short 5- and 9-point rows pay the stencil lookup without much to
//! save per row); `laplacian-natural` (the Schur complement's `Sigma`) 13 / 43 MB instead of
//! 34 / 131 MB at 256^2 / 512^2, 9.3 / 31.9 s per solve instead of 8.6 / 35.8 s. On lavapipe
//! a kernel's cost is its loads (gathers) rather than bytes; on a GPU, where these products are
//! bound by memory traffic, the stencil form moves a fraction of the bytes (not measured here:
//! no hardware GPU was available).
//!
//! # Block form
//! Grid hierarchies ([`VcyclePlan::from_multigrid`], which keeps each level's grid) store every
//! level whose operator has a block form ([`crate::block`], [`VcycleOptions::block_form`],
//! default on) in a padded layout: the level's vectors have a position per node of a padded
//! grid (zeros off the domain), its smoothing steps run `mg_block.wgsl` over the blocks of four
//! nodes of a grid row whose rows all equal the level's interior stencil (four to sixteen rows
//! per invocation, aligned `vec4` loads, the stencil's coefficients uniform), `mg_window.wgsl`
//! over the other blocks of the Galerkin levels' boundary band (one block of four rows per
//! invocation, the same `vec4` loads of `x`, per-block coefficients;
//! [`crate::block::BlockForm::windows`]) and the row kernel over the remaining rows (a list,
//! CSR: the fine level's 13-point boundary rows, where CSR takes fewer loads), and the transfers between two such levels run
//! `mg_transfer.wgsl` on the blocks of four output rows that are the interior cubic tensor
//! stencil, or the linear one of the screened Poisson hierarchies ([`crate::block::TransferForm`];
//! `laplacian` at 1024^2 on lavapipe: f32 solve 17.6 / 17.2 s with those transfers in CSR, 13.5
//! / 16.3 s in blocks, two alternating runs of `mg_bench --energy laplacian`) and the row kernel on the other rows (transfers
//! with one padded level are re-indexed and re-encoded in stencil form). Levels without a block form (small ones,
//! whose boundary band leaves too few regular blocks, and the coarsest) keep the unknowns'
//! order; so do meshes. Screened Poisson plans on grids ([`VcyclePlan::from_screened`]) pad their
//! smoothing system and `M` with level 0. PCG sees the unknowns' order: level 0's
//! vectors are embedded and extracted on the host, and in f64 `q = A p` runs through the
//! smoothing kernels (`-(0 - A p)`; screened Poisson plans multiply by their padded system). The block kernel sums each row in its CSR columns' order
//! (bit for bit the CSR product on the CPU, [`crate::block::BlockForm::spmv`]; on lavapipe the
//! device V-cycle equals its twin bit for bit in f64).
//!
//! Why: on lavapipe every load with a per-invocation address costs about 9-15 ns however few
//! bytes it moves, so the row kernels' cost was their loads (a value, a column index and an `x`
//! per non-zero). Measured by one-off per-dispatch timing at 1024^2 (`hessian`, f32, lavapipe;
//! the machine's speed varied by up to a quarter between runs): level 0's smoothing step 113 ms
//! in stencil form, 18 ms in block form (plus 1.7 ms for its irregular rows); level 1's 95 ms,
//! 7.3 ms (plus 6.5 ms); `P_0` 65-83 ms, 16.5 ms; `P_0^T` and `P_1` 35-40 ms each, 8.3 ms; the
//! whole V-cycle 2.0-2.5 s, 0.45 s. What remained: the block kernels (0.23 s) and the irregular
//! rows of levels 1 to 5 (0.16 s: their boundary bands are a large share of the small levels).
//! Window blocks then took levels 1 and 2's boundary bands from 7.8 and 6.9 ms per step (CSR)
//! to 4.6-5.4 and 4.3-4.9 ms (f32, two runs; the truncated f32 cycle visits levels 0-2 at
//! 1024^2); level 0's
//! 13-point boundary rows took 2.2 ms in CSR and 3.2 ms in window blocks, so they stay in CSR.
//! `examples/mg_bench.rs --storage all` compares the storages in one run (the issue note has
//! the figures). On a GPU the same layout gives coalesced `vec4` loads and no index or value
//! traffic for interior rows (not measured: no hardware GPU was available).
//!
//! On software adapters the regular blocks run in tiles of two grid rows per invocation
//! (`mg_block2.wgsl`, [`BlockForm::tiled`], [`VcycleOptions::block_tile_rows`]), which load
//! each padded row the two rows' stencils reach once: `hessian` at 1024^2 (f32, lavapipe,
//! `examples/mg_bench.rs --only device --precision f32`, two alternating runs) solved in 6.87 /
//! 6.52 s against 8.79 / 7.60 s with one row per invocation (the same 18 iterations, bit for
//! bit; medians of three in two later runs 6.9-7.1 s against 8.3-8.7 s); `laplacian`'s
//! radius-1 stencils gain less (three alternating runs: 10.77 / 10.40 / 10.91 s against 12.49 /
//! 10.98 / 13.15 s). The kernel writes its two rows out: the same code with
//! per-row arrays indexed in loops took 2-3x the time of the one-row kernel on lavapipe.
//!
//! Levels whose stencil radius is at most [`SPECIALISED_MAX_RADIUS`] (the fine 13- and
//! 25-point operators, the screened Poisson levels) run `mg_block2.wgsl` specialised to their
//! stencil ([`VcycleOptions::specialise_blocks`]): its loop over the padded rows replaced by
//! the statements of [`BlockForm::specialised_rows`], straight-line code that adds only the
//! stencil's non-zero terms with constant masks (the generic kernel adds five rows of nine
//! terms for a 13-point stencil and branches on each row's mask), bit for bit the generic
//! kernel's result. The
//! restriction of `mg_transfer.wgsl` takes its taps with constant vec4 components where the
//! level's shift makes them the same for every block (both even shifts) instead of gathering
//! them one lane at a time. Per-dispatch timings of the f32 V-cycle of `laplacian-natural`'s
//! `Sigma` at 1024^2 (lavapipe, each dispatch submitted and waited for alone, a throwaway
//! probe): level 0's smoothing steps 5.5 -> 3.0 ms each, the restriction from level 0 7.8 ->
//! 2.6 ms and from level 1 2.0 -> 0.7 ms, the V-cycle 82 -> 69 ms. `examples/mg_bench.rs
//! --jacobi-cap 0 --precision f32 --accept-roundoff --only device 1024`, two rounds alternating
//! with the previous build: `hessian` solve 1.46 / 1.27 s against 1.56 / 1.59 s (12 iterations,
//! the same residual), `laplacian` 2.05 / 1.82 s against 3.02 / 2.79 s (17), time to solution
//! 2.73 / 2.49 s against 3.66 / 3.47 s (faer 3.99 s in the same run).
//!
//! # Screened Poisson programs (`laplacian`)
//! [`VcyclePlan::from_screened`] holds the hierarchy of the screened Poisson operator
//! `S = sqrt(1 - alpha) M - sqrt(alpha) L` of a [`ScreenedPoisson`] preconditioner
//! ([`glatt_core::screened`]) and the smoothing system `A` separately: the program is
//! `z = V(M V(r))` (a V-cycle from `B` into `X`, `Y = M X` with `M` stored as a diagonal CSR
//! matrix, a V-cycle from `Y` into `X`) and PCG multiplies by `A`
//! ([`VcyclePlan::pcg_operator`]), not by the V-cycle's finest operator. On grids `M = h^2 I`:
//! the first cycle's last smoothing step writes `h^2` times its output into `Y` (its
//! coefficients scaled), and the program has no product with `M`. Their degree-4 smoothing
//! from `X` ends in `X` without a copy (the steps write `T1`, `T2`, `R`, `X`).
//!
//! # New values
//! For a new alpha the hierarchy keeps its structure: [`VcyclePlan::with_operators`] (grids,
//! re-encoding each stencil form with its old structure where the rows still agree) or a fresh
//! [`VcyclePlan::from_amg`] of the rebuilt AMG gives the plan of the new values, and
//! [`GpuVcycle::update`] rewrites the value buffers and the smoother uniforms only (pipelines,
//! bind groups and index buffers stay); where the structure changed ([`GpuVcycle::fits`] is
//! false: a pattern of a rebuilt AMG, a stencil form whose rows no longer agree, or a level that
//! gains or loses its block form) the plan is uploaded anew, and so does [`GpuVcycle::update`]
//! itself where a level's regular blocks change with the values. [`GpuVcycle::solve_from`] warm-starts from the previous solution.
//!
//! The smoother's `lambda_max` per level comes from [`VcycleOptions::lanczos_steps`] (12) Lanczos
//! steps on `D^-1/2 A D^-1/2` from a fixed start vector, afresh for every plan, so a plan's
//! bits depend on its values only (test `lanczos_estimates_lie_just_below_lambda_max`). It
//! replaced 30 power iterations, which new values continued from the previous plan's iterate
//! (at least 5): at 256^2 (`hessian` disk) Lanczos' estimates of levels 0 / 1 / 2 lie 1.1 /
//! 0.3 / 0.0% below `lambda_max`, the 30 power iterations' 1.6 / 2.1 / 0.02%; at 1024^2 the power
//! iterations took 0.83 s of the plan's 1.17 s. Before that change, measured at 256^2 (one-off
//! timing of `with_operators` on this 2-core CPU): 35-55 ms per alpha change (the warm power
//! iterations 12-20 ms, the coarsest dense inverse 14-20 ms, the stencil re-encoding 6-9 ms);
//! `interactive_bench`'s GPU route reported a host set-up of 0.05-0.09 s per alpha change.
//!
//! # PCG
//! [`GpuVcycle::solve`] is a host-driven PCG for `A_0 u = b`: `q = A_0 p`, the vector updates and
//! the V-cycle run on the device (`mg_spmv`, or on a level 0 in block form `mg_block` and
//! `mg_smooth` as `q = -(0 - A_0 p)`, and for a screened Poisson plan `mg_spmv` over its
//! smoothing system, padded with level 0; `mg_axpy`, `mg_dot`); per iteration only the
//! per-workgroup partial sums of the three dot products come back (two readbacks).
//!
//! # f32
//! On adapters without `SHADER_F64` (most consumer GPUs, and every Metal device), on software
//! adapters (below), or when f32 is asked for ([`GpuVcycle::with_precision`], `--precision
//! f32`), the same kernels run composed
//! with `real = f32`: the level operators, transfers, diagonals, coarsest inverse and vectors of
//! the V-cycle are f32 on the device. PCG then runs on the host in f64
//! ([`glatt_core::solver::pcg`] with `A_0` from the CPU matrix), and the device applies the
//! V-cycle `V` to residuals (each scaled by a power of two that brings its largest entry into
//! `[0.5, 1)`, exactly); the inner solves of [`GpuNaturalSchur`] run the same recurrence on the
//! host without restarts ([`GpuVcycle::solve_recursive`]). The residual contract is the f64 one. Statistics name this
//! [`Precision::F32Refined`] (`f32+refinement`).
//!
//! f32 cannot see the smoothest error. The `hessian` operators' eigenvalues span about
//! `alpha h^-4` to `h^2`, and a product with a matrix rounded to f32 errs by about 1e-7 of the
//! largest, so the device's residuals carry no information about modes whose eigenvalue lies
//! below that: wavelengths beyond some tens of fine cells, a set that grows with the grid. So
//! the host adds an f64 coarse correction `C = P A_k^-1 P^T` (`P = P_0 ... P_(k-1)` applied level
//! by level, `A_k` the first level with at most [`VcycleOptions::host_coarse_max_rows`] rows
//! (default [`HOST_COARSE_MAX_ROWS`]), factored by
//! Cholesky once and refactored for new values by [`GpuVcycle::update`]) in a symmetric product:
//! `x = C r`, `x += V(r - A_0 x)`, `x += C (r - A_0 x)`; per application one device V-cycle,
//! two host products with `A_0` and two coarse solves (one of each in the deflated form below;
//! screened Poisson plans, whose second-order
//! operators lose little, and one-level plans go without). Measured on lavapipe (`hessian`, disk
//! with two holes, alpha 1e-3, to 1e-8 or the round-off floor), first with the W-cycle below
//! level 1: iterations f32 with the correction / f32 without / f64: 12 / 13 / 13 at 256^2,
//! 15 / 21 / 16 at 512^2 (corrected on level 2), 18 / 66 / 18 at 1024^2 (level 3; level 4 gave
//! 18 too). With the grid V-cycle ([`VcycleOptions::grid`]), f32 with the correction / f64:
//! 12 / 15 iterations in 1.7 / 2.5 s at 256^2, 15 / 19 in 7.9 / 12.2 s at 512^2, 18 / 22 in
//! 36.0 / 53.9 s at 1024^2: the host's exact coarse level makes up for the V-cycle's single
//! coarse visit. With the block form (below; `examples/mg_bench.rs --accept-roundoff`, one run):
//! f32 / f64 12 / 15 iterations in 0.93 / 1.16 s at 256^2, 16 / 19 in 2.9 / 4.6 s at 512^2,
//! 18 / 22 in 9.2 / 16.6 s at 1024^2. The f32 V-cycle differs from its f64 twin by about 2e-4
//! (relative l2, 96^2).
//!
//! With the host's exact level `k`, the device's levels `k` and below add little: by default
//! ([`VcycleOptions::truncate_f32`]) the device cycle visits levels `0..k` only, the last of
//! them smoothed without a coarse correction ([`VcyclePlan::truncated`]), so the preconditioner
//! is a two-level method whose smoother is the device's (k-1)-level cycle. Measured on lavapipe
//! (`hessian` disk, alpha 1e-3, one process per size): per application 0.47 s -> 0.37 s at
//! 1024^2 (corrected on level 3, 18 iterations either way), the solve 3.41 s -> 1.87 s at
//! 512^2 (level 2, 16 iterations; visiting level 2 as well: 15 iterations, 2.55 s).
//!
//! The symmetric product costs two coarse solves and two products with `A_0` per application,
//! and at 256^2 the two solves with the host level's factor (10,738 rows, 3.7 million factor
//! non-zeros; about 7 ms each) took longer than the device cycle (about 12 ms). PCG does not
//! need the first: started from `x_0 + C (b - A_0 x_0)`, whose residual restricts to zero on
//! the host level (`P^T r = 0`), it keeps `P^T r = 0` when each application is
//! `x = V r`, `x += C (r - A_0 x)`, which equals the symmetric product for such residuals and
//! costs one coarse solve and one product with `A_0` (the deflated form A-DEF2 of Tang, Nabben,
//! Vuik and Erlangga 2009; [`VcycleOptions::deflate_f32`], the default; the inner solves of
//! [`GpuNaturalSchur`] solve for `x - C b` from zero, which keeps them linear in `b`). Measured
//! on lavapipe (`examples/mg_bench.rs --accept-roundoff --precision f32`, against
//! `--symmetric-coarse`, alternating runs, solve seconds): `hessian` 9 / 9 iterations, medians
//! of three 0.14, 0.13 / 0.22, 0.17 s at 256^2; 13 / 14 iterations, 0.69, 0.55 / 0.86, 0.88 s at
//! 512^2; 16 / 18 iterations, 2.08, 3.06 / 3.50, 3.10 s at 1024^2; `laplacian-natural` 26 / 25
//! and 30 / 30 inner iterations in 0.34, 0.37 / 0.44, 0.43 s and 1.19, 1.23 / 1.53, 1.37 s at
//! 256^2 and 512^2. Meshes (`examples/mesh_multigrid_bench.rs --paths gpu-amg --alphas 1e-2
//! --precision f32`, one run each): the same iterations, `hessian` on `face` 0.41 / 0.48 s,
//! `laplacian-natural` 0.85 / 1.23 s. Screened Poisson plans have no host level; deflating
//! theirs with `P^T A_0 P` of the screened hierarchy's linear transfers (tried, not kept) took
//! 13 / 21 / 24 iterations at 256^2 / 512^2 / 1024^2 against 15 / 19 / 22. (These counts ran
//! the recurrence to the tolerance; under `accept_roundoff` the solves now stop where it
//! reaches the round-off floor, [`glatt_core::solver::FloorProbe`], which the f64 device loop of
//! [`GpuVcycle::solve_from`] applies too: at 1024^2 `hessian` 12 instead of 16 iterations,
//! `laplacian` 17 instead of 22.)
//!
//! Why not PCG itself on the device in f32 with refinement on the host, as the Jacobi path
//! does: the assembled operators are not positive definite once rounded to f32 (the rows of the
//! `hessian` system cancel to its mass term `(1 - alpha) h^2`, far below the rounding of its
//! entries from 256^2 on at alpha 1e-3). An f32 PCG on the stored matrix broke down
//! (`p . A p < 0`) in its first iteration at 256^2 and 512^2, and needed 57 iterations in 8
//! refinement steps at 128^2 against 12 in f64 (tried in this crate's development, not kept).
//!
//! On a software adapter (lavapipe, [`GpuContext::is_software`]) [`Precision::Auto`] picks f32
//! even where `SHADER_F64` is: the kernels are bound by the CPU's memory traffic, which f32
//! halves, and the host's exact coarse level saves iterations. Measured on lavapipe to 1e-8 or
//! the round-off floor (`examples/mg_bench.rs --accept-roundoff --precision both`, f32 / f64):
//! `hessian` disk 9 / 15, 14 / 18, 18 / 21 iterations in 0.55 / 1.21, 2.15 / 4.14, 12.75 / 19.14 s
//! at 256^2, 512^2, 1024^2; `laplacian` 0.86 / 1.31, 2.70 / 5.02, 14.90 / 21.87 s;
//! `laplacian-natural` 25 / 32 and 30 / 32 inner iterations in 0.61 / 3.6 and 3.17 / 11.1 s at
//! 256^2 and 512^2 ([`VcycleOptions::schur`]). Meshes
//! (`examples/mesh_multigrid_bench.rs --paths gpu-amg --alphas 1e-2`, AMG): `hessian` 19 / 35
//! iterations, 0.25 / 1.02 s on `bump-domain`, 21 / 28, 0.82 / 5.82 s on `face`; `laplacian`
//! 13 / 13 and 14 / 14 (0.46 / 0.36 s, 1.85 / 1.84 s); `laplacian-natural` 21 / 38 and 64 / 81
//! inner iterations (0.16 / 0.82 s, 2.20 / 8.44 s). On hardware GPUs `Auto` stays f64 where the
//! adapter has it: there the f32 path's host work per iteration (the host PCG's products with
//! `A_0`, the coarse solves, a vector each way) weighs against a device cycle of milliseconds,
//! which no measurement here has compared.
//!
//! # Host memory
//! A plan shares the hierarchy's coarse operators and prolongations and, passed shared
//! ([`FineOperator`]), the system matrix; it holds its own `P^T` (for the CPU twin and the
//! device layout's transfer forms). After the upload the device needs none of the host copies
//! of what its layout stores in its own form (the padded levels' operators, the re-indexed
//! transfers and screened system), and an f32 solve needs on the host only `A_0`, the
//! prolongations down to its host level (restrictions by [`CsrMatrix::mul_transpose_vec`]) and
//! that level's factor. [`VcycleOptions::keep_host_copies`] `false` drops the others before the
//! uploads; with the hierarchy dropped after [`VcyclePlan::from_multigrid`], a one-shot solve
//! then peaks well below a direct solve. Measured as the rise of the process's peak resident
//! set over the whole solve (`examples/mg_bench.rs` `peak_bytes`, one line per process; on
//! lavapipe the device's buffers are host memory and count too), `hessian` disk, alpha 1e-3,
//! f32: at 1024^2 0.42-0.46 GB (five runs) against the direct solve's 1.93 GB in faer's
//! ordering (22-24%) and 1.28 GB in nested dissection (33-36%), 0.68 GB keeping the copies; at
//! 2048^2 1.68 GB against 9.53 and 5.85 GB. The peak is the hierarchy's set-up (its levels in
//! CSR, 0.31 GB at 1024^2, and the Galerkin products' chunks) or the solve (the plan's
//! prolongations, 0.07 GB, the layout, the host level's factor, the device buffers and PCG's
//! vectors), whichever the allocator's reuse of freed memory makes larger. Holding the
//! correction's prolongations in stencil form instead of CSR (0.05 GB less in the solve)
//! measured no lower peak (0.45 / 0.46 GB against 0.42 / 0.42 GB, alternating runs; the
//! forms' detection adds to the set-up) and 3-6% more solve time, and was not kept.
//! `laplacian` at 1024^2 0.52 GB (0.66 before the screened plans shared the system) against
//! 1.12 / 0.82 GB; 0.49 GB once the plan dropped `S`, its prolongations and `M` at the upload
//! (its plan, layout and device buffers 0.20 GB instead of 0.30 GB, against faer's factor of
//! 0.92 GB), 0.42 GB with the one-shot screened hierarchy
//! ([`glatt_core::screened::ScreenedPoisson::one_shot`]: 0.18 instead of 0.26 GB at its set-up).
//!
//! The upload itself held three copies of what the device stores on a software adapter: the
//! host's, the queue's staging copies of every `write_buffer` until the first submission, and
//! the buffers. It now submits and waits every 8 MB of writes and writes nothing into the
//! vectors that start at zero (wgpu zero-initialises buffers); a screened plan that drops its
//! host copies drops them (`S` among them) before the layout re-indexes the smoothing system,
//! whose padded CSR copy is a 100 MB transient at 1024^2; and after the upload such a plan
//! drops its diagonals and its stencil, block and transfer forms, the layout its re-indexed
//! matrices, stencil forms and row lists (only the CPU twin and new values read them, and both
//! refuse the plan). The first two took the peak of `laplacian` 1024^2 f32 from 0.41 to 0.35
//! GB, the others to 0.22-0.30 GB, median 0.25 GB over 30 runs (`mg_bench --only device`; the
//! previous build 0.41 GB in every run) against faer's 1.14 GB (19-26%, median 22%; the
//! allocator's placement of freed memory varies the process's peak between runs); plan 50 ->
//! 21 MB, layout 65 -> 4.8 MB, the device's 82 MB unchanged (0.11 GB in all against the
//! factor's 0.92 GB); at 2048^2 1.00 instead of 1.42 GB against faer's 5.48 GB. `hessian`,
//! whose peak is the hierarchy's set-up, keeps its 0.42 GB (plan 103 -> 92 MB, layout and host
//! level's factor 94 -> 62 MB).

use crate::block::{reindex, reindex_pattern, BlockForm, PaddedLevel, TransferForm};
use crate::context::GpuContext;
use crate::layout::{MgParams, MG_DIAG, MG_ROW_LIST, MG_STENCIL, MG_WG, MG_X_ZERO};
use crate::shaders::{self, Real};
use crate::stencil::StencilForm;
use crate::system::{from_bytes as from_real_bytes, to_bytes as to_real_bytes, Precision};
use glatt_core::amg::AggregationAmg;
use glatt_core::gmg::{GridMultigrid, LevelGrid};
use glatt_core::schur::NaturalSchur;
use glatt_core::screened::ScreenedPoisson;
use glatt_core::solver::{roundoff_floor, FloorProbe, StopRule, Verdict};
use glatt_core::{CsrMatrix, DirectSolver, GlattError, Preconditioner, Progress};
use std::borrow::Cow;
use std::sync::Arc;

fn gpu_err(msg: impl Into<String>) -> GlattError {
    GlattError::Gpu(msg.into())
}

/// Options of the V-cycle's smoother.
#[derive(Debug, Clone, PartialEq)]
pub struct VcycleOptions {
    /// Chebyshev steps per pre- and per post-smoothing (default 3).
    pub degree: usize,
    /// The smoothed interval is `[lambda_max / lower_ratio, upper_factor * lambda_max]` (default 30).
    pub lower_ratio: f64,
    /// Safety factor over the estimated `lambda_max` (default 1.1).
    pub upper_factor: f64,
    /// Lanczos steps for the estimate of `lambda_max` of `D^-1 A` per level (default 12, at
    /// least 1 taken, at most the level's rows; the estimate never exceeds `lambda_max` and rises
    /// with the steps; module docs, "New values"). Every plan estimates afresh from the same
    /// start vector, so a plan's bits depend on its values only.
    pub lanczos_steps: usize,
    /// Coarse-grid corrections per visit of a level below the first `single_visit_levels`
    /// (1: V-cycle; 2: W-cycle below them, the second visit continuing from the first's
    /// iterate, which keeps the cycle symmetric). Default 2, as the CPU's
    /// [`glatt_core::gmg::MultigridOptions::coarse_cycles`]; [`VcycleOptions::grid`] 1.
    pub coarse_cycles: usize,
    /// The first this many levels correct with their coarse level once per visit (default 1).
    pub single_visit_levels: usize,
    /// Store the level operators, transfers and screened system in stencil form where that
    /// saves a quarter of their bytes ([`crate::stencil`]; default true), else every matrix in
    /// CSR.
    pub stencil_form: bool,
    /// Grid hierarchies ([`VcyclePlan::from_multigrid`], and [`VcyclePlan::from_screened`] on
    /// grids): store each level whose operator has a block form in the padded layout of
    /// [`crate::block`] and smooth its regular blocks with `mg_block.wgsl` (default true); else
    /// every level in the unknowns' order.
    pub block_form: bool,
    /// f32 V-cycles: the host's f64 coarse correction uses the first level below the finest with
    /// at most this many rows (module docs, "f32"; default [`HOST_COARSE_MAX_ROWS`]). Fixed at
    /// the upload: [`GpuVcycle::update`] keeps the corrected level.
    pub host_coarse_max_rows: usize,
    /// f32 V-cycles with the host's f64 coarse correction on level `k`: the device cycle visits
    /// levels `0..k` only ([`VcyclePlan::truncated`]; default true), the host's exact level
    /// taking the place of the device's coarse levels.
    pub truncate_f32: bool,
    /// f32 V-cycles with the host's f64 coarse correction: [`GpuVcycle::solve`] and
    /// [`GpuVcycle::solve_recursive`] start their PCG from a residual that restricts to zero on
    /// the corrected level and apply the deflated product `x = V r`, `x += C (r - A_0 x)`, one
    /// coarse solve and one product with `A_0` fewer than the symmetric product (default true;
    /// module docs, "f32"). `false`: the symmetric product from any start.
    pub deflate_f32: bool,
    /// Keep the plan's host copies of every matrix once the device holds them (default true).
    /// `false`: [`GpuVcycle::new`] drops, before its uploads, the copies of the matrices its
    /// device layout stores in a form of its own (the operators of the padded levels below the
    /// finest, but the host's coarse level, and the finest too in screened Poisson plans, whose
    /// PCG operator is the system, not `S`; the transfers re-indexed to padded levels, but the
    /// prolongations above the host's coarse level, whose correction multiplies by them:
    /// [`crate::block`]; a screened plan's `M` where its program folds it into a smoothing
    /// step, and the layout's re-indexed copy of its smoothing system where its stencil form
    /// holds the upload), which frees them where the plan is their only holder (the hierarchy
    /// dropped after [`VcyclePlan::from_multigrid`]). For one-shot solves of large grids: the
    /// solve's peak memory falls by those matrices (at 1024^2, `hessian`, 0.29 GB: levels 1
    /// and 2 and the three largest `P^T`). After the upload the plan also drops its diagonals
    /// and its stencil, block and transfer forms, the layout its re-indexed matrices, stencil
    /// forms and row lists (module docs, "Host memory"): the plan's bytes after the upload at
    /// 1024^2 in f32 `hessian` 92 MB, `laplacian` 21 MB (119 MB before `S`, the prolongations
    /// and `M` went, 50 MB before the forms did; the layout's 4.8 MB), while the plan's CPU
    /// twin ([`VcyclePlan::apply`]), new values ([`VcyclePlan::with_operators`],
    /// [`VcyclePlan::with_screened`], [`GpuVcycle::update`]) return an error: upload a plan for
    /// new values anew.
    pub keep_host_copies: bool,
    /// Grid rows per invocation of the block kernel ([`BlockForm::tiled`]; 1: `mg_block.wgsl`, 2
    /// ([`crate::block::MAX_TILE_ROWS`]): `mg_block2.wgsl`). `None` (the default): by the adapter,
    /// [`SOFTWARE_TILE_ROWS`] on software adapters ([`GpuContext::is_software`]), whose kernels
    /// cost their loads, 1 on GPUs, which need the invocations.
    pub block_tile_rows: Option<usize>,
    /// Levels in two-row block form whose stencil radius is at most
    /// [`SPECIALISED_MAX_RADIUS`] (the fine operators: 13- and 25-point, and the screened
    /// Poisson systems) smooth with `mg_block2.wgsl` specialised to their stencil
    /// ([`BlockForm::specialised_rows`] in place of its loop: no branch on a mask, only the
    /// stencil's non-zero terms; default true). `false`: every level runs the generic kernel.
    pub specialise_blocks: bool,
}

/// The largest stencil radius whose levels get a specialised block kernel
/// ([`VcycleOptions::specialise_blocks`]). Measured on lavapipe (`examples/mg_bench.rs --energy
/// laplacian-natural --precision f32 --accept-roundoff --only device 1024`, the device
/// V-cycle of `Sigma`, levels 0-2 of radius 2, 4 and 5): 91 ms per application with the generic
/// kernel, 72.5 ms with level 0 specialised, 71.7 ms with all three, whose dense 81- and
/// 121-point stencils have no zeros to skip; their kernels took 3.5 s more to compile the first
/// time (Mesa's shader cache keeps them after) and 0.27 s more to create in every run.
pub const SPECIALISED_MAX_RADIUS: usize = 2;

/// The block kernel's grid rows per invocation on software adapters
/// ([`VcycleOptions::block_tile_rows`]).
pub const SOFTWARE_TILE_ROWS: usize = 2;

impl Default for VcycleOptions {
    fn default() -> Self {
        Self {
            degree: 3,
            lower_ratio: 30.0,
            upper_factor: 1.1,
            lanczos_steps: 12,
            coarse_cycles: 2,
            single_visit_levels: 1,
            stencil_form: true,
            block_form: true,
            host_coarse_max_rows: HOST_COARSE_MAX_ROWS,
            truncate_f32: true,
            deflate_f32: true,
            keep_host_copies: true,
            block_tile_rows: None,
            specialise_blocks: true,
        }
    }
}

impl VcycleOptions {
    /// The options for geometric grid hierarchies ([`VcyclePlan::from_multigrid`]): a V-cycle
    /// (`coarse_cycles` 1), which on the device takes less time than the default W-cycle below
    /// level 1 (module docs), smoothing on `[lambda_max / 10, 1.1 lambda_max]`. Measured with
    /// `examples/mg_bench.rs --accept-roundoff` on lavapipe (`hessian` disk, alpha 1e-3;
    /// iterations at 256^2 / 512^2 / 1024^2): the truncated f32 cycle 9 / 14 / 18 with
    /// `lower_ratio` 8 or 11, 12 / 16 / 19 with 30, 12 / 21 / 23 with 60; the f64 V-cycle 15 /
    /// 19 / 21 with 11, 15 / 19 / 22 with 30; the f32 Schur complement solves of
    /// `laplacian-natural` 25 / 30 inner iterations at 256^2 / 512^2 with 10, 32 / 32 with 30.
    pub fn grid() -> Self {
        Self {
            coarse_cycles: 1,
            lower_ratio: 10.0,
            ..Self::default()
        }
    }

    /// The options for the grid V-cycle of the Schur complement `Sigma` of `laplacian-natural`
    /// ([`GpuNaturalSchur`], inner solves to 1e-14) in `precision` (resolved: f64 or f32): the
    /// default W-cycle below level 1 in f64, [`VcycleOptions::grid`] in f32, whose host coarse
    /// correction does the W-cycle's work. Measured (`examples/mg_bench.rs --energy laplacian-natural
    /// --precision both`, lavapipe, inner iterations and solve time at 256^2 / 512^2, before the
    /// block form): f64 W-cycle 32 / 32 in 6.6 / 26.1 s, f64 V-cycle 47 / 66 in 6.9 / 35.9 s;
    /// f32 V-cycle 32 / 32 in 4.5 / 15.8 s, f32 W-cycle 32 / 32 in 6.0 / 22.6 s. Since (block
    /// form, the truncated f32 cycle, [`VcycleOptions::grid`]'s `lambda_max / 10`; one run): f64
    /// W-cycle 32 / 32 in 3.6 / 11.1 s, f32 V-cycle 25 / 30 in 0.61 / 3.17 s.
    pub fn schur(precision: Precision) -> Self {
        match precision {
            Precision::F32Refined | Precision::F32DoubleSingle => Self::grid(),
            // F64, and an unresolved Auto: the W-cycle, which converges well either way.
            Precision::F64 | Precision::Auto => Self::default(),
        }
    }

    /// The smoother for the second-order screened Poisson operators of
    /// [`VcyclePlan::from_screened`]: degree 4 on `[lambda_max / 4, 1.1 lambda_max]` (measured
    /// with `examples/mg_bench.rs --energy laplacian` at 256^2 on lavapipe: 15 PCG iterations,
    /// where the default's `[lambda_max / 30, ...]`, tuned for the fourth-order `hessian`
    /// operators, needs 39 and degree 3 on `[lambda_max / 4, ...]` 18).
    pub fn screened() -> Self {
        Self {
            degree: 4,
            lower_ratio: 4.0,
            coarse_cycles: 1,
            ..Self::default()
        }
    }
}

/// A vector of the V-cycle: level and slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Vector {
    /// Level (0 finest).
    pub level: usize,
    /// Which vector of the level.
    pub slot: Slot,
}

/// The vectors of one level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// Right-hand side (level 0: the input `r`).
    B,
    /// Solution (level 0: the output `z`).
    X,
    /// Chebyshev scratch.
    T1,
    /// Chebyshev scratch.
    T2,
    /// Residual `b - A x`.
    R,
    /// Level 0 only, screened Poisson programs: `M V(r)`, the second V-cycle's right-hand side.
    Y,
}

/// Vectors per level ([`Slot`]).
const SLOTS: usize = 6;

fn slot_index(s: Slot) -> usize {
    match s {
        Slot::B => 0,
        Slot::X => 1,
        Slot::T1 => 2,
        Slot::T2 => 3,
        Slot::R => 4,
        Slot::Y => 5,
    }
}

/// A matrix of the V-cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Matrix {
    /// `A_l`.
    A(usize),
    /// `P_l` (level `l + 1` into level `l`).
    P(usize),
    /// `P_l^T`.
    Pt(usize),
    /// Dense inverse of the coarsest operator.
    CoarseInverse,
    /// The mass matrix `M` as a diagonal CSR matrix (screened Poisson programs).
    Mass,
}

/// One step of the V-cycle (see `mg_smooth.wgsl`, `mg_spmv.wgsl`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Op {
    /// `out = c[0] x + c[1] xprev + c[2] D (b - A_level x)`; `x = None` is zero, a zero
    /// coefficient skips its term, `D = D_level^-1` when `diag`, else `I`.
    Smooth {
        /// Level of `A` and `D`.
        level: usize,
        /// Current iterate (`None`: zero).
        x: Option<Vector>,
        /// Previous iterate.
        xprev: Option<Vector>,
        /// Right-hand side.
        b: Vector,
        /// Output.
        out: Vector,
        /// Coefficients.
        c: [f64; 3],
        /// Scale the residual by the inverse diagonal.
        diag: bool,
    },
    /// `y = c0 y + c1 M x`.
    Spmv {
        /// The matrix.
        m: Matrix,
        /// Input.
        x: Vector,
        /// Output (read when `c0 != 0`).
        y: Vector,
        /// Factor of the old `y`.
        c0: f64,
        /// Factor of `M x`.
        c1: f64,
    },
}

/// A finest operator handed to a plan ([`VcyclePlan::from_multigrid`],
/// [`VcyclePlan::with_operators`]; the smoothing system of [`VcyclePlan::from_screened`] and
/// [`VcyclePlan::with_screened`]): a borrowed matrix, which the plan copies, or a shared one
/// (`Arc<CsrMatrix>` or `&Arc<CsrMatrix>`, for example
/// [`glatt_core::problem::SmoothingProblem::shared_system_matrix`]), which it holds without a copy (at
/// 1024^2 the system matrix is 0.1 GB).
pub trait FineOperator {
    /// The operator as the plan holds it.
    fn into_shared(self) -> Arc<CsrMatrix>;
}

impl FineOperator for &CsrMatrix {
    fn into_shared(self) -> Arc<CsrMatrix> {
        Arc::new(self.clone())
    }
}

impl FineOperator for Arc<CsrMatrix> {
    fn into_shared(self) -> Arc<CsrMatrix> {
        self
    }
}

impl FineOperator for &Arc<CsrMatrix> {
    fn into_shared(self) -> Arc<CsrMatrix> {
        Arc::clone(self)
    }
}

/// Where a [`VcyclePlan`]'s hierarchy comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VcycleKind {
    /// Geometric multigrid of a grid ([`GridMultigrid`]) or levels given directly.
    Geometric,
    /// Smoothed-aggregation AMG of a mesh ([`AggregationAmg`]).
    Aggregation,
}

/// The host side of the V-cycle: matrices, diagonals, smoother coefficients and the op list; its
/// [`VcyclePlan::apply`] is the CPU twin of [`GpuVcycle::apply`].
#[derive(Debug, Clone)]
pub struct VcyclePlan {
    kind: VcycleKind,
    /// Level operators and transfers, shared with the hierarchy they come from (a grid
    /// hierarchy's coarse operators and prolongations are not copied).
    ops: Vec<Arc<CsrMatrix>>,
    inv_diag: Vec<Vec<f64>>,
    lambda_max: Vec<f64>,
    p: Vec<Arc<CsrMatrix>>,
    pt: Vec<Arc<CsrMatrix>>,
    coarse_inverse: CsrMatrix,
    program: Vec<Op>,
    /// The levels the cycle visits (`ops.len()`, or fewer after [`VcyclePlan::truncated`]).
    cycle_levels: usize,
    options: VcycleOptions,
    /// Screened Poisson programs: the PCG operator `A` and the diagonal `M`.
    screened: Option<ScreenedParts>,
    /// The matrices the device stores in stencil form ([`crate::stencil`]).
    forms: Forms,
    /// Grid hierarchies: the grid of each level's unknowns (for the device's block form).
    grids: Option<Vec<LevelGrid>>,
    /// Per level its padded layout and block form ([`crate::block`]), where it has one.
    blocks: Vec<Option<(PaddedLevel, BlockForm)>>,
    /// Per level pair the block forms of `P_l` and `P_l^T`, where both levels have one.
    transfers: Vec<(Option<TransferForm>, Option<TransferForm>)>,
    /// Whether the host copies of matrices the device holds in its own form were dropped
    /// ([`VcycleOptions::keep_host_copies`]; their places hold empty matrices of their shape).
    released: bool,
}

/// The stencil forms of a plan's matrices, where they have one ([`crate::stencil`]): the level
/// operators but the coarsest (which the dense inverse solves) and those of levels in block
/// form, the transfers that touch no level in block form, and the smoothing system of a
/// screened Poisson plan. Empty when [`VcycleOptions::stencil_form`] is off.
#[derive(Debug, Clone, Default)]
struct Forms {
    a: Vec<Option<StencilForm>>,
    p: Vec<Option<StencilForm>>,
    pt: Vec<Option<StencilForm>>,
    system: Option<StencilForm>,
}

impl Forms {
    /// The forms of a plan's matrices; with `previous` (the forms of the same hierarchy with
    /// other values: the same transfers, whose forms are kept as they are) each level operator
    /// and the system first try their previous form's structure
    /// ([`StencilForm::with_values`]), which keeps the device's index buffers.
    ///
    /// Levels with a block form (`blocked[l]`) get none for `A_l` nor for the transfers into
    /// and out of them: the device stores those re-indexed to its padded layouts
    /// ([`DeviceLayout`]), and the CPU twin's CSR products equal the forms' bit for bit.
    fn detect(
        ops: &[Arc<CsrMatrix>],
        (p, pt): (&[Arc<CsrMatrix>], &[Arc<CsrMatrix>]),
        system: Option<&CsrMatrix>,
        previous: Option<&Forms>,
        blocked: &[bool],
    ) -> Self {
        let form = |m: &CsrMatrix, old: Option<&StencilForm>| {
            old.and_then(|f| f.with_values(m)).or_else(|| StencilForm::detect(m))
        };
        let coarsest = ops.len().saturating_sub(1);
        let padded = |l: usize| blocked.get(l).copied().unwrap_or(false);
        let transfers = |ms: &[Arc<CsrMatrix>]| -> Vec<Option<StencilForm>> {
            ms.iter()
                .enumerate()
                .map(|(l, m)| (!padded(l) && !padded(l + 1)).then(|| StencilForm::detect(m)).flatten())
                .collect()
        };
        Self {
            a: ops
                .iter()
                .enumerate()
                .map(|(l, a)| {
                    let old = previous.and_then(|f| f.a.get(l)).and_then(Option::as_ref);
                    (l < coarsest && !padded(l)).then(|| form(a, old)).flatten()
                })
                .collect(),
            p: previous.map_or_else(|| transfers(p), |f| f.p.clone()),
            pt: previous.map_or_else(|| transfers(pt), |f| f.pt.clone()),
            system: system.and_then(|m| form(m, previous.and_then(|f| f.system.as_ref()))),
        }
    }

    /// The form of `m`, if the device stores it so.
    fn of(&self, m: Matrix) -> Option<&StencilForm> {
        let (v, l) = match m {
            Matrix::A(l) => (&self.a, l),
            Matrix::P(l) => (&self.p, l),
            Matrix::Pt(l) => (&self.pt, l),
            Matrix::CoarseInverse | Matrix::Mass => return None,
        };
        v.get(l).and_then(Option::as_ref)
    }

    /// Whether both encode their matrices with the same structure (values may differ).
    fn same_structure(&self, other: &Forms) -> bool {
        let same = |a: &Option<StencilForm>, b: &Option<StencilForm>| match (a, b) {
            (None, None) => true,
            (Some(a), Some(b)) => a.same_structure(b),
            _ => false,
        };
        let all = |a: &[Option<StencilForm>], b: &[Option<StencilForm>]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| same(x, y))
        };
        all(&self.a, &other.a)
            && all(&self.p, &other.p)
            && all(&self.pt, &other.pt)
            && same(&self.system, &other.system)
    }
}

/// The values the device holds for `m`: its stencil form's, or the CSR values.
fn device_values<'a>(m: &'a CsrMatrix, form: Option<&'a StencilForm>) -> &'a [f64] {
    form.map_or(m.values(), StencilForm::values)
}

/// How the device stores one matrix of a plan: the plan's own (in CSR or its stencil form) or,
/// where a level it maps from or into is padded ([`crate::block`]), re-indexed to the padded
/// layouts, with the list of the rows its kernels visit.
#[derive(Debug, Clone)]
struct DeviceMatrix {
    /// The re-indexed matrix (`None`: the plan's); shared with the storage of new values that
    /// keep the same matrix (a grid's transfers).
    csr: Option<Arc<CsrMatrix>>,
    /// The stencil form the device holds (of `csr`, or the plan's).
    form: Option<StencilForm>,
    /// The rows the kernels visit (`None`: all, in order).
    list: Option<Arc<[u32]>>,
    /// A transfer between levels in block form: its regular blocks (`mg_transfer.wgsl`); `csr`
    /// and `list` hold the other rows.
    transfer: Option<TransferForm>,
}

impl DeviceMatrix {
    /// The plan's matrix as it is.
    fn plain(form: Option<&StencilForm>) -> Self {
        Self {
            csr: None,
            form: form.cloned(),
            list: None,
            transfer: None,
        }
    }

    /// `m` re-indexed (rows in `rows`, columns in `cols`), its stencil form (when `stencil`;
    /// `previous`'s structure first), visiting the rows of `rows`' unknowns.
    fn padded(
        m: &CsrMatrix,
        rows: Option<&PaddedLevel>,
        cols: Option<&PaddedLevel>,
        stencil: bool,
        previous: Option<&DeviceMatrix>,
    ) -> Result<Self, GlattError> {
        let csr = reindex(m, rows, cols)?;
        let form = if stencil {
            previous
                .and_then(|p| p.form.as_ref())
                .and_then(|f| f.with_values(&csr))
                .or_else(|| StencilForm::detect(&csr))
        } else {
            None
        };
        let list = rows.map(|r| Arc::from(r.map()));
        Ok(Self {
            csr: Some(Arc::new(csr)),
            form,
            list,
            transfer: None,
        })
    }

    /// [`DeviceMatrix::padded`] (rows and columns in `level`, a stencil form tried) for a
    /// matrix whose re-indexed copy is not kept where its stencil form and row list hold all
    /// the device uploads (an empty matrix of its shape stays;
    /// [`VcycleOptions::keep_host_copies`]): the form is detected on the re-indexed pattern with
    /// `m`'s values, which keep their order, so that no copy of them is made.
    fn padded_lean(m: &CsrMatrix, level: &PaddedLevel) -> Result<Self, GlattError> {
        let (nrows, ncols, row_ptr, col_idx) = reindex_pattern(m, Some(level), Some(level))?;
        let form = StencilForm::detect_parts(ncols, &row_ptr, &col_idx, m.values());
        let csr = match form {
            Some(_) => empty_shaped(nrows, ncols)?,
            // No form: the device multiplies by the re-indexed copy.
            None => Arc::new(CsrMatrix::from_csr(
                nrows,
                ncols,
                row_ptr,
                col_idx,
                m.values().to_vec(),
            )?),
        };
        Ok(Self {
            csr: Some(csr),
            form,
            list: Some(Arc::from(level.map())),
            transfer: None,
        })
    }

    /// The matrix the device multiplies by (`plan_m`: the plan's).
    fn matrix<'a>(&'a self, plan_m: &'a CsrMatrix) -> &'a CsrMatrix {
        self.csr.as_deref().unwrap_or(plan_m)
    }

    /// The device's `row_ptr` binding: CSR row pointers or the stencil pattern, then the row list.
    fn pattern(&self, plan_m: &CsrMatrix) -> Vec<u32> {
        let m = self.matrix(plan_m);
        // Indices fit in u32 (checked at the upload).
        let mut out: Vec<u32> = match &self.form {
            Some(f) => f.pattern().to_vec(),
            None => m.row_ptr().iter().map(|&i| i as u32).collect(),
        };
        if let Some(l) = &self.list {
            out.extend_from_slice(l);
        }
        out
    }

    /// Where the row list starts in [`DeviceMatrix::pattern`].
    fn list_offset(&self, plan_m: &CsrMatrix) -> u32 {
        match (&self.list, &self.form) {
            (None, _) => 0,
            (Some(_), Some(f)) => f.pattern().len() as u32,
            (Some(_), None) => (self.matrix(plan_m).nrows() + 1) as u32,
        }
    }

    /// The device's `col_idx` binding.
    fn columns(&self, plan_m: &CsrMatrix) -> Vec<u32> {
        match &self.form {
            Some(f) => f.columns().to_vec(),
            None => self.matrix(plan_m).col_idx().to_vec(),
        }
    }

    /// The device's values.
    fn values<'a>(&'a self, plan_m: &'a CsrMatrix) -> &'a [f64] {
        device_values(self.matrix(plan_m), self.form.as_ref())
    }

    /// Rows the kernels visit.
    fn visited(&self, plan_m: &CsrMatrix) -> usize {
        self.list.as_ref().map_or(self.matrix(plan_m).nrows(), |l| l.len())
    }

    /// Flags of the kernels' uniform for this storage.
    fn flags(&self) -> u32 {
        (if self.form.is_some() { MG_STENCIL } else { 0 }) | (if self.list.is_some() { MG_ROW_LIST } else { 0 })
    }

    /// Whether both have the same index buffers (values may differ).
    fn same_structure(&self, other: &Self, plan_m: &CsrMatrix, other_m: &CsrMatrix) -> bool {
        let (a, b) = (self.matrix(plan_m), other.matrix(other_m));
        let forms = match (&self.form, &other.form) {
            (None, None) => a.row_ptr() == b.row_ptr() && a.col_idx() == b.col_idx(),
            (Some(f), Some(g)) => f.same_structure(g),
            _ => false,
        };
        forms && self.list == other.list && a.nrows() == b.nrows() && self.transfer == other.transfer
    }
}

/// The device's storage of a plan (module docs, "Block form"): per level its padded layout and
/// block form where it has one, and how each matrix is stored.
#[derive(Debug, Clone)]
struct DeviceLayout {
    levels: Vec<Option<PaddedLevel>>,
    blocks: Vec<Option<BlockForm>>,
    a: Vec<DeviceMatrix>,
    p: Vec<DeviceMatrix>,
    pt: Vec<DeviceMatrix>,
    /// Screened Poisson plans: the smoothing system PCG multiplies by, and `M`.
    system: Option<DeviceMatrix>,
    mass: Option<DeviceMatrix>,
}

/// Threads per workgroup of `mg_block.wgsl`.
const BLOCK_WG: usize = crate::layout::MG_BLOCK_WG as usize;

impl DeviceLayout {
    /// Host bytes of this layout: re-indexed matrices, stencil forms, row lists, padded maps
    /// and block and transfer forms' lists.
    fn memory_bytes(&self) -> usize {
        let matrix = |m: &DeviceMatrix| {
            m.csr.as_deref().map_or(0, CsrMatrix::memory_bytes)
                + m.form.as_ref().map_or(0, StencilForm::bytes)
                + m.list.as_ref().map_or(0, |l| 4 * l.len())
                + m.transfer.as_ref().map_or(0, TransferForm::bytes)
        };
        self.levels.iter().flatten().map(|l| 4 * l.map().len()).sum::<usize>()
            + self.blocks.iter().flatten().map(BlockForm::bytes).sum::<usize>()
            + self
                .a
                .iter()
                .chain(&self.p)
                .chain(&self.pt)
                .chain(&self.system)
                .chain(&self.mass)
                .map(matrix)
                .sum::<usize>()
    }

    /// The storage of `plan` (`previous`: that of the same hierarchy with other values and its
    /// plan, whose stencil forms are tried first and whose storage of a transfer the plan shares
    /// is kept as it is): the plan's block and transfer forms
    /// ([`VcyclePlan`] detects them) where they stay within `max_groups` workgroups.
    /// `max_groups`: workgroups per dispatch; `max_reals`: reals per storage binding (the
    /// window coefficients of a level beyond it go to the row kernel).
    fn new(
        plan: &VcyclePlan,
        previous: Option<(&DeviceLayout, &VcyclePlan)>,
        limits: (usize, usize, usize),
    ) -> Result<Self, GlattError> {
        let mut layout = Self::without_system(plan, previous, limits)?;
        layout.add_system(plan, previous.map(|p| p.0))?;
        Ok(layout)
    }

    /// [`DeviceLayout::new`] but for a screened Poisson plan's smoothing system and `M`
    /// ([`DeviceLayout::add_system`]), so that a plan that drops its host copies can drop them
    /// (`S` among them) before the layout re-indexes the system (at 1024^2 `laplacian` a
    /// 100 MB transient beside the plan's 57 MB of `S` and stencil form).
    fn without_system(
        plan: &VcyclePlan,
        previous: Option<(&DeviceLayout, &VcyclePlan)>,
        (max_groups, max_reals, tile_rows): (usize, usize, usize),
    ) -> Result<Self, GlattError> {
        let (previous, previous_plan) = (previous.map(|p| p.0), previous.map(|p| p.1));
        let n = plan.ops.len();
        let coarsest = n - 1;
        let mut levels: Vec<Option<PaddedLevel>> = vec![None; n];
        let mut blocks: Vec<Option<BlockForm>> = vec![None; n];
        let mut a_padded: Vec<Option<CsrMatrix>> = vec![None; n];
        for (l, b) in plan.blocks.iter().enumerate().take(coarsest) {
            // A level past one dispatch stays in the unknowns' order (whose own size the upload
            // then checks; its operator in CSR, as the plan made no stencil form for it).
            let Some((level, f)) = b.as_ref().filter(|(level, f)| {
                level.len() <= max_groups * MG_WG as usize && f.runs().len().div_ceil(BLOCK_WG) <= max_groups
            }) else {
                continue;
            };
            let f = if f.windows().len().div_ceil(BLOCK_WG) > max_groups || f.window_reals() > max_reals {
                f.without_windows(level)
            } else {
                f.clone()
            };
            let f = if tile_rows > 1 { f.tiled(tile_rows) } else { f };
            // The row kernel multiplies by the rows in no block only (in CSR: they rarely share
            // a stencil).
            a_padded[l] = Some(f.irregular_matrix(&plan.ops[l], level)?);
            levels[l] = Some(level.clone());
            blocks[l] = Some(f);
        }
        let stencil = plan.options.stencil_form;
        fn prev(v: Option<&Vec<DeviceMatrix>>, l: usize) -> Option<&DeviceMatrix> {
            v.and_then(|v| v.get(l))
        }
        let mut a = Vec::with_capacity(n);
        for l in 0..n {
            a.push(match (&blocks[l], a_padded[l].take()) {
                (Some(f), Some(irregular)) => DeviceMatrix {
                    csr: Some(Arc::new(irregular)),
                    form: None,
                    list: Some(Arc::from(f.rows())),
                    transfer: None,
                },
                _ => DeviceMatrix::plain(plan.forms.a.get(l).and_then(Option::as_ref)),
            });
        }
        // Transfers between two padded levels in block form where they have one.
        let keep = |t: &Option<TransferForm>| {
            t.clone()
                .filter(|t| t.lists().iter().all(|b| b.len().div_ceil(BLOCK_WG) <= max_groups))
        };
        let pairs: Vec<(Option<TransferForm>, Option<TransferForm>)> = (0..coarsest)
            .map(|l| match (&levels[l], &levels[l + 1], plan.transfers.get(l)) {
                (Some(_), Some(_), Some((a, b))) => (keep(a), keep(b)),
                _ => (None, None),
            })
            .collect();
        let transfers = |mats: &[Arc<CsrMatrix>],
                         forms: &[Option<StencilForm>],
                         (old, old_mats): (Option<&Vec<DeviceMatrix>>, Option<&Vec<Arc<CsrMatrix>>>),
                         fine_rows: bool| {
            mats.iter()
                .enumerate()
                .map(|(l, m)| {
                    let (r, c) = if fine_rows { (l, l + 1) } else { (l + 1, l) };
                    let (rows, cols) = (levels[r].as_ref(), levels[c].as_ref());
                    if rows.is_none() && cols.is_none() {
                        return Ok(DeviceMatrix::plain(forms.get(l).and_then(Option::as_ref)));
                    }
                    let form = pairs
                        .get(l)
                        .and_then(|(a, b)| if fine_rows { a.clone() } else { b.clone() });
                    // The same matrix between the same layouts in the same form: as it was.
                    let kept = old_mats.and_then(|o| o.get(l)).is_some_and(|o| Arc::ptr_eq(o, m))
                        && previous.is_some_and(|p| p.levels[r].as_ref() == rows && p.levels[c].as_ref() == cols);
                    if let Some(dm) = prev(old, l).filter(|dm| kept && dm.transfer == form) {
                        return Ok(dm.clone());
                    }
                    if let (Some(t), Some(out), Some(inp)) = (form, rows, cols) {
                        return Ok(DeviceMatrix {
                            csr: Some(Arc::new(t.irregular_matrix(m, out, inp)?)),
                            form: None,
                            list: Some(Arc::from(t.rows())),
                            transfer: Some(t),
                        });
                    }
                    DeviceMatrix::padded(m, rows, cols, stencil, prev(old, l))
                })
                .collect::<Result<Vec<_>, GlattError>>()
        };
        let p = transfers(
            &plan.p,
            &plan.forms.p,
            (previous.map(|p| &p.p), previous_plan.map(|p| &p.p)),
            true,
        )?;
        let pt = transfers(
            &plan.pt,
            &plan.forms.pt,
            (previous.map(|p| &p.pt), previous_plan.map(|p| &p.pt)),
            false,
        )?;
        Ok(Self {
            levels,
            blocks,
            a,
            p,
            pt,
            system: None,
            mass: None,
        })
    }

    /// Screened Poisson plans: the storage of the smoothing system and `M` on level 0's layout
    /// (no `M` where the program folds a uniform one into a smoothing step); `previous` as for
    /// [`DeviceLayout::new`]. Nothing for other plans.
    fn add_system(&mut self, plan: &VcyclePlan, previous: Option<&DeviceLayout>) -> Result<(), GlattError> {
        (self.system, self.mass) = self.system_parts(plan, previous)?;
        Ok(())
    }

    /// What [`DeviceLayout::add_system`] adds: the screened Poisson plan's smoothing system and
    /// `M` as the device stores them (`None` for other plans).
    fn system_parts(&self, plan: &VcyclePlan, previous: Option<&DeviceLayout>) -> Result<SystemParts, GlattError> {
        let stencil = plan.options.stencil_form;
        let with_mass = uses_mass(&plan.program);
        // A plan that drops its host copies keeps no re-indexed copy of the system either.
        let lean = stencil && previous.is_none() && !plan.options.keep_host_copies;
        Ok(match (&plan.screened, &self.levels[0]) {
            (Some(sc), Some(l0)) => (
                Some(if lean {
                    DeviceMatrix::padded_lean(&sc.system, l0)?
                } else {
                    DeviceMatrix::padded(
                        &sc.system,
                        Some(l0),
                        Some(l0),
                        stencil,
                        previous.and_then(|p| p.system.as_ref()),
                    )?
                }),
                with_mass
                    .then(|| DeviceMatrix::padded(&sc.mass, Some(l0), Some(l0), false, None))
                    .transpose()?,
            ),
            (Some(_), None) => (
                Some(DeviceMatrix::plain(plan.forms.system.as_ref())),
                with_mass.then(|| DeviceMatrix::plain(None)),
            ),
            _ => (None, None),
        })
    }

    /// After the upload of a plan that dropped its host copies ([`VcyclePlan::drop_uploaded`]):
    /// drops the re-indexed matrices, stencil forms and row lists, keeping the padded levels
    /// (which embed and extract the solve's vectors) and the block and transfer forms' lists
    /// (which [`GpuVcycle::block_rows`] and its siblings count).
    fn drop_uploaded(&mut self) {
        let matrices = self.a.iter_mut().chain(&mut self.p).chain(&mut self.pt);
        for dm in matrices.chain(self.system.iter_mut()).chain(self.mass.iter_mut()) {
            (dm.csr, dm.form, dm.list) = (None, None, None);
        }
    }

    /// Length of level `l`'s device vectors.
    fn len(&self, plan: &VcyclePlan, l: usize) -> usize {
        self.levels[l].as_ref().map_or(plan.ops[l].nrows(), PaddedLevel::len)
    }

    /// The storage of `m` (`None`: the coarsest inverse, always the plan's CSR).
    fn matrix(&self, m: Matrix) -> Option<&DeviceMatrix> {
        match m {
            Matrix::A(l) => self.a.get(l),
            Matrix::P(l) => self.p.get(l),
            Matrix::Pt(l) => self.pt.get(l),
            Matrix::Mass => self.mass.as_ref(),
            Matrix::CoarseInverse => None,
        }
    }

    /// Whether both have the same index buffers, lists and layouts.
    fn same_structure(&self, plan: &VcyclePlan, other: &DeviceLayout, other_plan: &VcyclePlan) -> bool {
        let all = |a: &[DeviceMatrix], b: &[DeviceMatrix], ma: &[Arc<CsrMatrix>], mb: &[Arc<CsrMatrix>]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .zip(ma.iter().zip(mb))
                    .all(|((x, y), (m, n))| x.same_structure(y, m, n))
        };
        let blocks = self.blocks.len() == other.blocks.len()
            && self.blocks.iter().zip(&other.blocks).all(|(a, b)| match (a, b) {
                (None, None) => true,
                (Some(a), Some(b)) => a.same_structure(b),
                _ => false,
            });
        let system = match (&self.system, &other.system, &plan.screened, &other_plan.screened) {
            (None, None, _, _) => true,
            (Some(a), Some(b), Some(sa), Some(sb)) => {
                a.same_structure(b, &sa.system, &sb.system)
                    && match (&self.mass, &other.mass) {
                        (None, None) => true,
                        (Some(m), Some(n)) => m.same_structure(n, &sa.mass, &sb.mass),
                        _ => false,
                    }
            }
            _ => false,
        };
        self.levels == other.levels
            && blocks
            && all(&self.a, &other.a, &plan.ops, &other_plan.ops)
            && all(&self.p, &other.p, &plan.p, &other_plan.p)
            && all(&self.pt, &other.pt, &plan.pt, &other_plan.pt)
            && system
    }

    /// `s v` as level 0's device vector (in its padded layout) in `real`'s bytes, in one pass:
    /// what `real_bytes(&level.embed(s v))` gives, without the scaled, padded and f32 copies. With
    /// [`DeviceLayout::extract0_bytes`] on the mapped read-back, a V-cycle of the f32 host PCG
    /// at 1024^2 copies about 9 MB on the host instead of about 40 MB (seven vectors of 4-9 MB
    /// before: scaled, padded f64, f32, its bytes, the read-back's copy, padded f64, extracted).
    /// `what` names the vector in the error for a value beyond f32's range.
    fn embed0_bytes(&self, v: &[f64], s: f64, real: Real, what: &str) -> Result<Vec<u8>, GlattError> {
        let len = self.levels[0].as_ref().map_or(v.len(), PaddedLevel::len);
        let map = self.levels[0].as_ref().map(PaddedLevel::map);
        let mut out = vec![0u8; len * real.size()];
        // Through a typed view of the bytes (native-endian: little-endian on every target wgpu
        // runs on), one store per unknown; where the allocation is not aligned, a typed copy.
        match real {
            Real::F64 => scatter(&mut out, map, v, |x| Ok(x * s))?,
            Real::F32 => scatter(&mut out, map, v, |x| {
                let x = x * s;
                let f = x as f32;
                if x.is_finite() && !f.is_finite() {
                    return Err(beyond_f32(what, x));
                }
                Ok(f)
            })?,
        }
        Ok(out)
    }

    /// The unknowns of level 0's device vector held in `bytes` (`real`s), divided by `s`: what
    /// `level.extract(from_bytes(bytes))` divided by `s` gives, in one pass.
    fn extract0_bytes(&self, bytes: &[u8], s: f64, real: Real) -> Vec<f64> {
        let map = self.levels[0].as_ref().map(PaddedLevel::map);
        // A typed view where the bytes are aligned (mapped buffers are), else their f64 copy.
        match real {
            Real::F64 => {
                if let Ok(t) = bytemuck::try_cast_slice::<u8, f64>(bytes) {
                    return gather(t, map, |x| x / s);
                }
            }
            Real::F32 => {
                if let Ok(t) = bytemuck::try_cast_slice::<u8, f32>(bytes) {
                    return gather(t, map, |x| f64::from(x) / s);
                }
            }
        }
        gather(&from_real_bytes(bytes, real), map, |x| x / s)
    }
}

/// `conv(t[map[i]])` for every entry of `map` (0 past `t`'s end), or `conv` of every entry of
/// `t` without a map.
fn gather<T: Copy>(t: &[T], map: Option<&[u32]>, conv: impl Fn(T) -> f64) -> Vec<f64> {
    match map {
        Some(map) => map
            .iter()
            .map(|&p| t.get(p as usize).map_or(0.0, |&x| conv(x)))
            .collect(),
        None => t.iter().map(|&x| conv(x)).collect(),
    }
}

/// A screened Poisson plan's smoothing system and `M` in a [`DeviceLayout`].
type SystemParts = (Option<DeviceMatrix>, Option<DeviceMatrix>);

/// What a screened Poisson plan holds beyond the V-cycle of `S`.
#[derive(Debug, Clone)]
struct ScreenedParts {
    /// The smoothing system `A` PCG multiplies by (shared with the caller where it passed it
    /// shared, [`FineOperator`]).
    system: Arc<CsrMatrix>,
    /// `M` as a diagonal CSR matrix.
    mass: CsrMatrix,
    /// `m` where `M = m I` (grids: `h^2`), bit for bit: the program scales the first cycle's
    /// last step by `m` instead of multiplying by `M`.
    uniform_mass: Option<f64>,
}

/// Whether `program` multiplies by the mass matrix (a screened Poisson program whose `M` is not
/// folded into a smoothing step).
fn uses_mass(program: &[Op]) -> bool {
    program.iter().any(|op| matches!(op, Op::Spmv { m: Matrix::Mass, .. }))
}

/// An empty matrix of `m`'s shape: the place of a host copy that was dropped
/// ([`VcycleOptions::keep_host_copies`]).
fn empty(m: &CsrMatrix) -> Result<Arc<CsrMatrix>, GlattError> {
    empty_shaped(m.nrows(), m.ncols())
}

/// An empty `nrows x ncols` matrix ([`empty`]).
fn empty_shaped(nrows: usize, ncols: usize) -> Result<Arc<CsrMatrix>, GlattError> {
    CsrMatrix::from_csr(nrows, ncols, vec![0; nrows + 1], Vec::new(), Vec::new()).map(Arc::new)
}

/// `y = A x` in the row order of the kernels.
fn spmv(a: &CsrMatrix, x: &[f64], y: &mut [f64]) {
    let (rp, ci, v) = (a.row_ptr(), a.col_idx(), a.values());
    for (i, yi) in y.iter_mut().enumerate() {
        let mut s = 0.0;
        for k in rp[i]..rp[i + 1] {
            s += v[k] * x[ci[k] as usize];
        }
        *yi = s;
    }
}

/// Largest eigenvalue of `D^-1 A` (`D = diag A`, `inv_diag` its inverse) by `steps` Lanczos
/// steps on the symmetric `B = D^-1/2 A D^-1/2`, which has the same eigenvalues, from a fixed
/// start vector: the largest eigenvalue of the Lanczos tridiagonal `T_k` (by bisection), which
/// never exceeds `lambda_max` and rises with `k` (interlacing). Lanczos converges to the extreme
/// eigenvalues far faster than the power iteration: on the `hessian` disk at 256^2 the estimates
/// of levels 0 / 1 / 2 after 12 steps lie 1.1 / 0.3 / 0.0% below `lambda_max`, those of 30 power
/// iterations (the estimate before) 1.6 / 2.1 / 0.02%; at 1024^2 the plan's estimates took 0.83 s
/// of its 1.17 s with 30 power iterations. Stops early at an invariant subspace (`beta` zero);
/// with one unknown it is `a_00 / a_00 = 1`.
fn lambda_max(a: &CsrMatrix, inv_diag: &[f64], steps: usize) -> f64 {
    let n = a.nrows();
    let s: Vec<f64> = inv_diag.iter().map(|d| d.sqrt()).collect();
    let mut q: Vec<f64> = (0..n).map(|i| 1.0 + 0.5 * ((i as f64) * 0.7391).sin()).collect();
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let q_norm = norm(&q);
    q.iter_mut().for_each(|v| *v /= q_norm);
    let mut q_prev = vec![0.0; n];
    let (mut t, mut w) = (vec![0.0; n], vec![0.0; n]);
    let (mut alphas, mut betas) = (Vec::new(), Vec::new());
    let mut beta = 0.0;
    for _ in 0..steps.clamp(1, n.max(1)) {
        // w = B q - beta q_prev, B q = S A (S q); the product parallel over row blocks.
        t.iter_mut().zip(&s).zip(&q).for_each(|((t, s), q)| *t = s * q);
        a.mul_vec_into(&t, &mut w);
        w.iter_mut()
            .zip(&s)
            .zip(&q_prev)
            .for_each(|((w, s), qp)| *w = s * *w - beta * qp);
        let alpha: f64 = w.iter().zip(&q).map(|(w, q)| w * q).sum();
        w.iter_mut().zip(&q).for_each(|(w, q)| *w -= alpha * q);
        alphas.push(alpha);
        beta = norm(&w);
        if !(beta > 1e-12 * alpha.abs() && beta.is_finite()) {
            break;
        }
        betas.push(beta);
        std::mem::swap(&mut q_prev, &mut q);
        q.iter_mut().zip(&w).for_each(|(q, w)| *q = w / beta);
    }
    tridiagonal_max_eigenvalue(&alphas, &betas)
}

/// Largest eigenvalue of the symmetric tridiagonal matrix with diagonal `d` and off-diagonal
/// `e` (`e.len() >= d.len() - 1`; extra entries ignored): bisection on the Sturm count within
/// Gershgorin's bounds, to a relative width of 1e-14.
fn tridiagonal_max_eigenvalue(d: &[f64], e: &[f64]) -> f64 {
    let m = d.len();
    if m == 0 {
        return f64::NAN;
    }
    let off = |i: usize| if i < m - 1 { e[i].abs() } else { 0.0 };
    let radius = |i: usize| off(i) + if i > 0 { off(i - 1) } else { 0.0 };
    let mut lo = (0..m).map(|i| d[i] - radius(i)).fold(f64::INFINITY, f64::min);
    let mut hi = (0..m).map(|i| d[i] + radius(i)).fold(f64::NEG_INFINITY, f64::max);
    if !(lo.is_finite() && hi.is_finite()) {
        return f64::NAN;
    }
    // The number of eigenvalues below x: the negative pivots of T - x I (Sturm).
    let below = |x: f64| -> usize {
        let mut count = 0;
        let mut pivot = 1.0;
        for (i, &di) in d.iter().enumerate() {
            let coupling = if i > 0 { off(i - 1) * off(i - 1) / pivot } else { 0.0 };
            pivot = di - x - coupling;
            if pivot == 0.0 {
                pivot = f64::MIN_POSITIVE;
            }
            if pivot < 0.0 {
                count += 1;
            }
        }
        count
    };
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if below(mid) == m {
            hi = mid;
        } else {
            lo = mid;
        }
        if hi - lo <= 1e-14 * hi.abs().max(lo.abs()) {
            break;
        }
    }
    hi
}

/// Dense inverse of the SPD `a` as a full CSR matrix: Cholesky of the Jacobi-scaled
/// `S^-1/2 A S^-1/2` (`S = diag A`; coarse Galerkin operators of masked grids have rows with tiny
/// diagonals), then `A^-1 = S^-1/2 (S^-1/2 A S^-1/2)^-1 S^-1/2`.
fn dense_inverse(a: &CsrMatrix) -> Result<CsrMatrix, GlattError> {
    let n = a.nrows();
    let s: Vec<f64> = a.diagonal().iter().map(|d| 1.0 / d.sqrt()).collect();
    let mut l = vec![0.0; n * n];
    for (i, j, v) in (0..n).flat_map(|i| a.row(i).map(move |(j, v)| (i, j, v))) {
        l[i * n + j] = s[i] * v * s[j];
    }
    // In-place Cholesky, lower triangle.
    for j in 0..n {
        let mut d = l[j * n + j];
        for k in 0..j {
            d -= l[j * n + k] * l[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return Err(GlattError::Factorization(format!(
                "GPU multigrid: the coarsest operator is not positive definite (pivot {j} is {d})"
            )));
        }
        let d = d.sqrt();
        l[j * n + j] = d;
        for i in j + 1..n {
            let mut s = l[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            l[i * n + j] = s / d;
        }
    }
    // W = L^-1 column by column (column c is zero above row c), stored column-major, then
    // A^-1 = W^T W: entry (i, j) is the dot product of columns i and j of W from row max(i, j)
    // on. Every inner loop runs over contiguous memory (about n^3 / 3 multiply-adds).
    let mut w = vec![0.0; n * n];
    for c in 0..n {
        let wc = &mut w[c * n..(c + 1) * n];
        for i in c..n {
            let row = &l[i * n..i * n + i];
            let dot: f64 = row[c..i].iter().zip(&wc[c..i]).map(|(a, b)| a * b).sum();
            wc[i] = (f64::from(u8::from(i == c)) - dot) / l[i * n + i];
        }
    }
    let mut inv = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let d: f64 = w[i * n + i..(i + 1) * n]
                .iter()
                .zip(&w[j * n + i..(j + 1) * n])
                .map(|(a, b)| a * b)
                .sum();
            inv[i * n + j] = d;
            inv[j * n + i] = d;
        }
    }
    // Undo the scaling.
    for (k, v) in inv.iter_mut().enumerate() {
        *v *= s[k / n] * s[k % n];
    }
    let row_ptr = (0..=n).map(|i| i * n).collect();
    // n is a coarsest level's size (a few hundred), so k % n fits u32.
    let col_idx = (0..n * n).map(|k| (k % n) as u32).collect();
    CsrMatrix::from_csr(n, n, row_ptr, col_idx, inv)
}

/// Level operators (finest: `S`), prolongations and kind of a screened Poisson preconditioner's
/// hierarchy (a grid hierarchy's and `S` shared, an AMG's copied).
type Levels = (Vec<Arc<CsrMatrix>>, Vec<Arc<CsrMatrix>>, VcycleKind);

fn screened_levels(sp: &ScreenedPoisson) -> Result<Levels, GlattError> {
    if let Some(mg) = sp.grid_multigrid() {
        let mut ops = vec![sp.shared_operator()];
        ops.extend(mg.shared_coarse_operators());
        return Ok((ops, mg.shared_prolongations().collect(), VcycleKind::Geometric));
    }
    let amg = sp
        .amg()
        .ok_or_else(|| gpu_err("screened Poisson preconditioner without a hierarchy"))?;
    Ok((
        amg.level_matrices().into_iter().map(|m| Arc::new(m.clone())).collect(),
        amg.prolongators().into_iter().map(|m| Arc::new(m.clone())).collect(),
        VcycleKind::Aggregation,
    ))
}

fn screened_parts(system: Arc<CsrMatrix>, sp: &ScreenedPoisson) -> Result<ScreenedParts, GlattError> {
    if sp.is_natural() {
        return Err(GlattError::InvalidInput(
            "the device runs the screened Poisson preconditioner of `laplacian`; `laplacian-natural` uses \
             the Schur complement one (GpuNaturalSchur)"
                .into(),
        ));
    }
    let n = sp.operator().nrows();
    if system.nrows() != n || system.ncols() != n {
        return Err(GlattError::LengthMismatch {
            what: "GPU screened Poisson: smoothing system (one row per unknown of S)".into(),
            expected: n,
            got: system.nrows(),
        });
    }
    let m = sp.mass();
    let uniform_mass = m
        .first()
        .copied()
        .filter(|&m0| m.iter().all(|v| v.to_bits() == m0.to_bits()));
    Ok(ScreenedParts {
        system,
        mass: CsrMatrix::from_diagonal(m),
        uniform_mass,
    })
}

impl VcyclePlan {
    /// The plan for the hierarchy of `mg` with finest operator `a0` (the system matrix; copied
    /// unless shared, [`FineOperator`]).
    pub fn from_multigrid(
        a0: impl FineOperator,
        mg: &GridMultigrid,
        options: &VcycleOptions,
    ) -> Result<Self, GlattError> {
        let mut ops = vec![a0.into_shared()];
        ops.extend(mg.shared_coarse_operators());
        let p: Vec<Arc<CsrMatrix>> = mg.shared_prolongations().collect();
        Self::check_levels(&ops, &p, options)?;
        let grids = Some(mg.level_grids().cloned().collect());
        Self::assemble(ops, (p, None), options, (None, grids), None)
    }

    /// The plan for the same hierarchy with new numeric values (a new alpha): the level operators
    /// of `mg` and `a0` with this plan's prolongations, restrictions and options (the transposes
    /// are not recomputed; `a0` copied unless shared, [`FineOperator`]). Errors when the levels
    /// do not match this plan's.
    pub fn with_operators(&self, a0: impl FineOperator, mg: &GridMultigrid) -> Result<Self, GlattError> {
        let mut ops = vec![a0.into_shared()];
        ops.extend(mg.shared_coarse_operators());
        self.with_levels(ops, None)
    }

    /// The plan of an aggregation AMG hierarchy (meshes): its level matrices, smoothed
    /// prolongators and their transposes, with the Chebyshev smoother of `options` (the same
    /// degree-3 polynomial on `[rho / 30, 1.1 rho]` as the CPU AMG's Chebyshev option).
    pub fn from_amg(amg: &AggregationAmg, options: &VcycleOptions) -> Result<Self, GlattError> {
        let mut plan = Self::from_levels(
            amg.level_matrices().into_iter().cloned().collect(),
            amg.prolongators().into_iter().cloned().collect(),
            options,
        )?;
        plan.kind = VcycleKind::Aggregation;
        Ok(plan)
    }

    /// The plan of a screened Poisson preconditioner for the `laplacian` smoothing system
    /// `system` (module docs): the hierarchy of `S` (grid multigrid or mesh AMG, as `sp` holds),
    /// the program `z = V(M V(r))`, and `system` as the PCG operator.
    pub fn from_screened(
        system: impl FineOperator,
        sp: &ScreenedPoisson,
        options: &VcycleOptions,
    ) -> Result<Self, GlattError> {
        let (ops, p, kind) = screened_levels(sp)?;
        let parts = screened_parts(system.into_shared(), sp)?;
        Self::check_levels(&ops, &p, options)?;
        // Grids: the levels' grids, for the block form.
        let grids = sp.grid_multigrid().map(|mg| mg.level_grids().cloned().collect());
        let mut plan = Self::assemble(ops, (p, None), options, (Some(parts), grids), None)?;
        plan.kind = kind;
        Ok(plan)
    }

    /// [`VcyclePlan::from_screened`] for new values (a new alpha) of the same hierarchy: grids
    /// keep this plan's transfers; meshes (whose AMG re-smooths its prolongators) take a fresh plan.
    pub fn with_screened(&self, system: impl FineOperator, sp: &ScreenedPoisson) -> Result<Self, GlattError> {
        if self.kind == VcycleKind::Aggregation {
            return Self::from_screened(system, sp, &self.options);
        }
        let (ops, _, _) = screened_levels(sp)?;
        self.with_levels(ops, Some(screened_parts(system.into_shared(), sp)?))
    }

    /// Where the hierarchy comes from.
    pub fn kind(&self) -> VcycleKind {
        self.kind
    }

    /// Whether the program is the screened Poisson one, `z = V(M V(r))`.
    pub fn is_screened(&self) -> bool {
        self.screened.is_some()
    }

    /// The operator PCG multiplies by: the smoothing system of a screened Poisson plan, else the
    /// finest level operator `A_0`.
    pub fn pcg_operator(&self) -> &CsrMatrix {
        self.screened.as_ref().map_or(&self.ops[0], |s| &s.system)
    }

    /// This plan's transfers with new level operators `ops` (finest first, the same sizes).
    fn with_levels(&self, ops: Vec<Arc<CsrMatrix>>, screened: Option<ScreenedParts>) -> Result<Self, GlattError> {
        self.check_kept("new values")?;
        if ops.len() != self.ops.len() || ops.iter().zip(&self.ops).any(|(a, b)| a.nrows() != b.nrows()) {
            return Err(GlattError::InvalidInput(format!(
                "GPU multigrid: levels {:?} do not match the plan's {:?}",
                ops.iter().map(|m| m.nrows()).collect::<Vec<_>>(),
                self.level_sizes()
            )));
        }
        let (p, pt) = (self.p.clone(), Some(self.pt.clone()));
        let mut plan = Self::assemble(ops, (p, pt), &self.options, (screened, self.grids.clone()), Some(self))?;
        plan.kind = self.kind;
        Ok(plan)
    }

    /// The plan for level operators `ops` (finest first) and prolongations `p` (`p[l]` maps level
    /// `l + 1` into level `l`, `ops.len() - 1` of them).
    pub fn from_levels(ops: Vec<CsrMatrix>, p: Vec<CsrMatrix>, options: &VcycleOptions) -> Result<Self, GlattError> {
        let ops: Vec<Arc<CsrMatrix>> = ops.into_iter().map(Arc::new).collect();
        let p: Vec<Arc<CsrMatrix>> = p.into_iter().map(Arc::new).collect();
        Self::check_levels(&ops, &p, options)?;
        Self::assemble(ops, (p, None), options, (None, None), None)
    }

    /// Level operators and prolongations that fit together, and valid smoother options.
    fn check_levels(ops: &[Arc<CsrMatrix>], p: &[Arc<CsrMatrix>], options: &VcycleOptions) -> Result<(), GlattError> {
        if ops.is_empty() || p.len() + 1 != ops.len() {
            return Err(GlattError::InvalidInput(format!(
                "GPU multigrid: {} level operators need {} prolongations, got {}",
                ops.len(),
                ops.len().saturating_sub(1),
                p.len()
            )));
        }
        for (l, pl) in p.iter().enumerate() {
            if pl.nrows() != ops[l].nrows() || pl.ncols() != ops[l + 1].nrows() {
                return Err(GlattError::InvalidInput(format!(
                    "GPU multigrid: prolongation {l} is {}x{}, levels have {} and {} unknowns",
                    pl.nrows(),
                    pl.ncols(),
                    ops[l].nrows(),
                    ops[l + 1].nrows()
                )));
            }
        }
        if options.degree == 0 || options.lower_ratio <= 1.0 || options.upper_factor < 1.0 {
            return Err(GlattError::InvalidInput(format!(
                "GPU multigrid: invalid smoother options {options:?}"
            )));
        }
        Ok(())
    }

    /// Diagonals, smoother bounds, coarsest inverse and op list for checked levels, with the
    /// restrictions `pt` (`None`: the transposes of `p`, made here).
    /// `previous`: the plan of the same hierarchy with other values (the same `p` and `pt`),
    /// whose stencil forms' structure the new forms keep where they can.
    fn assemble(
        ops: Vec<Arc<CsrMatrix>>,
        (p, pt): (Vec<Arc<CsrMatrix>>, Option<Vec<Arc<CsrMatrix>>>),
        options: &VcycleOptions,
        (screened, grids): (Option<ScreenedParts>, Option<Vec<LevelGrid>>),
        previous: Option<&Self>,
    ) -> Result<Self, GlattError> {
        if let Some(sc) = &screened {
            let n0 = ops[0].nrows();
            if sc.system.nrows() != n0 || sc.system.ncols() != n0 || sc.mass.nrows() != n0 {
                return Err(GlattError::InvalidInput(format!(
                    "GPU multigrid: a screened Poisson system of {} unknowns for a V-cycle of {n0}",
                    sc.system.nrows()
                )));
            }
        }
        let mut inv_diag = Vec::with_capacity(ops.len());
        for (l, a) in ops.iter().enumerate() {
            if a.nrows() != a.ncols() {
                return Err(GlattError::InvalidInput(format!(
                    "GPU multigrid: operator {l} is not square"
                )));
            }
            let d = a
                .diagonal()
                .into_iter()
                .map(|d| {
                    if d > 0.0 && d.is_finite() {
                        Ok(1.0 / d)
                    } else {
                        Err(GlattError::Factorization(format!(
                            "GPU multigrid: operator {l} has the diagonal entry {d}"
                        )))
                    }
                })
                .collect::<Result<Vec<f64>, GlattError>>()?;
            inv_diag.push(d);
        }
        let coarsest = ops.len() - 1;
        // Block forms of grid levels (the previous plan's first; the coarsest level has none)
        // and the transfers between two levels in block form (a grid's P stays with new values).
        let detect_blocks = |pt: Option<Vec<Arc<CsrMatrix>>>| {
            let pt: Vec<Arc<CsrMatrix>> = pt.unwrap_or_else(|| p.iter().map(|m| Arc::new(m.transpose())).collect());
            let mut blocks: Vec<Option<(PaddedLevel, BlockForm)>> = vec![None; ops.len()];
            if let Some(g) = grids.as_ref().filter(|g| options.block_form && g.len() == ops.len()) {
                for l in 0..coarsest {
                    let Some(level) = PaddedLevel::new(&g[l]).filter(|p| p.map().len() == ops[l].nrows()) else {
                        continue;
                    };
                    let old = previous.and_then(|p| p.blocks.get(l)).and_then(Option::as_ref);
                    blocks[l] = old
                        .and_then(|(_, f)| f.with_values(&ops[l], &level))
                        .or_else(|| BlockForm::detect(&ops[l], &level))
                        .map(|f| (level, f));
                }
            }
            let transfers = match previous {
                Some(prev)
                    if prev
                        .blocks
                        .iter()
                        .map(Option::is_some)
                        .eq(blocks.iter().map(Option::is_some)) =>
                {
                    prev.transfers.clone()
                }
                _ => (0..coarsest)
                    .map(|l| match (&blocks[l], &blocks[l + 1], &grids) {
                        (Some((fl, _)), Some((cl, _)), Some(g)) => {
                            TransferForm::detect_pair(&p[l], &pt[l], (&g[l], fl), (&g[l + 1], cl))
                        }
                        _ => (None, None),
                    })
                    .collect(),
            };
            (pt, blocks, transfers)
        };
        // The transposes and the detection (serial) run on a thread of its own beside Lanczos'
        // products (which run on the machine's cores): hessian's 1024^2 plan 0.48 -> 0.35 s on
        // two cores with the detection there, 0.33-0.34 s with the transposes too. Where no thread
        // starts, they run after the products.
        let ((pt, blocks, transfers), (lambda_max, coarse_inverse)) = beside(
            // The side's own list of the given restrictions (shared matrices).
            || detect_blocks(pt.clone()),
            || {
                let lambda_max: Vec<f64> = ops[..coarsest]
                    .iter()
                    .zip(&inv_diag)
                    .map(|(a, d)| lambda_max(a, d, options.lanczos_steps))
                    .collect();
                (lambda_max, dense_inverse(&ops[coarsest]))
            },
        );
        let coarse_inverse = coarse_inverse?;
        let blocked: Vec<bool> = blocks.iter().map(Option::is_some).collect();
        let forms = if options.stencil_form {
            Forms::detect(
                &ops,
                (&p, &pt),
                screened.as_ref().map(|s| &*s.system),
                previous.map(|p| &p.forms).filter(|_| {
                    // The previous forms skipped the same levels.
                    previous.is_some_and(|p| p.blocks.iter().map(Option::is_some).eq(blocked.iter().copied()))
                }),
                &blocked,
            )
        } else {
            Forms::default()
        };
        let mut plan = Self {
            kind: VcycleKind::Geometric,
            ops,
            inv_diag,
            lambda_max,
            p,
            pt,
            coarse_inverse,
            program: Vec::new(),
            cycle_levels: 0,
            options: options.clone(),
            screened,
            forms,
            grids,
            blocks,
            transfers,
            released: false,
        };
        plan.cycle_levels = previous.map_or(plan.ops.len(), |p| p.cycle_levels.min(plan.ops.len()));
        plan.program = plan.build_program();
        Ok(plan)
    }

    /// This plan with a cycle that visits only the first `levels` levels (at least 1, at most
    /// all): the last visited level, unless it is the coarsest, is smoothed (pre- and
    /// post-smoothing, no coarse correction; visited once however many
    /// [`VcycleOptions::coarse_cycles`]). New values of a grid hierarchy
    /// ([`VcyclePlan::with_operators`], [`VcyclePlan::with_screened`]) keep the truncation (a
    /// mesh's [`VcyclePlan::with_screened`] is a fresh plan; [`GpuVcycle::update`] truncates a
    /// plan like the uploaded one either way). The f32 device V-cycle is truncated
    /// below the host's coarse level (module docs, "f32"; [`VcycleOptions::truncate_f32`]).
    pub fn truncated(mut self, levels: usize) -> Self {
        self.cycle_levels = levels.clamp(1, self.ops.len());
        self.program = self.build_program();
        self
    }

    /// Whether this plan dropped the host copies of the matrices its device holds in its own
    /// form ([`VcycleOptions::keep_host_copies`]).
    pub fn released_host_copies(&self) -> bool {
        self.released
    }

    /// An error naming `what` where this plan dropped its host copies.
    fn check_kept(&self, what: &str) -> Result<(), GlattError> {
        if self.released {
            return Err(GlattError::InvalidInput(format!(
                "GPU multigrid: {what} needs the plan's host copies of its matrices, which it dropped \
                 at the upload (VcycleOptions::keep_host_copies is false); build the plan anew"
            )));
        }
        Ok(())
    }

    /// Drops the host copies of the matrices `layout` stores in a form of its own (the
    /// operators of its padded levels below the finest but `keep`, the transfers it
    /// re-indexed), leaving empty matrices of their shape ([`VcycleOptions::keep_host_copies`]).
    fn release(&mut self, layout: &DeviceLayout, keep: Option<usize>) -> Result<(), GlattError> {
        // The finest operator is the PCG operator, except in screened Poisson plans (`S`).
        let first = if self.screened.is_some() { 0 } else { 1 };
        for l in first..self.ops.len() {
            if layout.blocks.get(l).is_some_and(Option::is_some) && Some(l) != keep {
                self.ops[l] = empty(&self.ops[l])?;
            }
        }
        for (pt, dm) in self.pt.iter_mut().zip(&layout.pt) {
            if dm.csr.is_some() {
                *pt = empty(pt)?;
            }
        }
        // The host's coarse correction multiplies by the prolongations above its level.
        for (l, (p, dm)) in self.p.iter_mut().zip(&layout.p).enumerate() {
            if dm.csr.is_some() && keep.is_none_or(|k| l >= k) {
                *p = empty(p)?;
            }
        }
        if let Some(sc) = self.screened.as_mut().filter(|_| !uses_mass(&self.program)) {
            sc.mass = Arc::unwrap_or_clone(empty(&sc.mass)?);
        }
        // On a padded level 0 the device stores the smoothing system in a form of its own.
        if layout.levels.first().is_some_and(Option::is_some) {
            self.forms.system = None;
        }
        self.released = true;
        Ok(())
    }

    /// After the upload of a plan that dropped its host copies: drops what only the CPU twin,
    /// new values and the device layout's construction read (the diagonals `D^-1`, the stencil,
    /// block and transfer forms, of which the layout made the device's own), keeping the
    /// shapes, the PCG operator and what the host's coarse correction multiplies by.
    fn drop_uploaded(&mut self) {
        self.inv_diag.iter_mut().for_each(|d| *d = Vec::new());
        self.forms = Forms::default();
        self.blocks.iter_mut().for_each(|b| *b = None);
        self.transfers.iter_mut().for_each(|t| *t = (None, None));
    }

    /// The number of levels the cycle visits.
    pub fn cycle_levels(&self) -> usize {
        self.cycle_levels
    }

    /// Host bytes this plan holds: its matrices ([`CsrMatrix::memory_bytes`]), each counted
    /// only while this plan is its only holder (a grid hierarchy's coarse operators and
    /// prolongations, which [`GridMultigrid::memory_bytes`] counts, count 0 here, and so does
    /// every matrix while a clone of this plan, or a plan for new values of it, is alive),
    /// diagonals, stencil forms, padded maps and the block and transfer forms'
    /// lists.
    pub fn memory_bytes(&self) -> usize {
        let csr = CsrMatrix::memory_bytes;
        let own = |m: &Arc<CsrMatrix>| if Arc::strong_count(m) == 1 { csr(m) } else { 0 };
        let vectors = |v: &[Vec<f64>]| v.iter().map(|x| x.len() * 8).sum::<usize>();
        let forms = |f: &[Option<StencilForm>]| f.iter().flatten().map(StencilForm::bytes).sum::<usize>();
        self.ops.iter().chain(&self.p).chain(&self.pt).map(own).sum::<usize>()
            + csr(&self.coarse_inverse)
            + vectors(&self.inv_diag)
            + self.screened.as_ref().map_or(0, |s| own(&s.system) + csr(&s.mass))
            + forms(&self.forms.a)
            + forms(&self.forms.p)
            + forms(&self.forms.pt)
            + self.forms.system.as_ref().map_or(0, StencilForm::bytes)
            + self
                .blocks
                .iter()
                .flatten()
                .map(|(l, f)| 4 * l.map().len() + f.bytes())
                .sum::<usize>()
            + self
                .transfers
                .iter()
                .flat_map(|(a, b)| [a, b])
                .flatten()
                .map(TransferForm::bytes)
                .sum::<usize>()
    }

    /// Chebyshev coefficients `(c0, c1, c2)` of the smoothing steps of `level`.
    fn chebyshev(&self, level: usize) -> Vec<[f64; 3]> {
        let lmax = self.options.upper_factor * self.lambda_max[level];
        let lmin = self.lambda_max[level] / self.options.lower_ratio;
        let theta = 0.5 * (lmax + lmin);
        let delta = 0.5 * (lmax - lmin);
        let sigma = theta / delta;
        let mut out = vec![[1.0, 0.0, 1.0 / theta]];
        let mut rho_prev = 1.0 / sigma;
        for _ in 1..self.options.degree {
            let rho = 1.0 / (2.0 * sigma - rho_prev);
            let m = rho * rho_prev;
            out.push([1.0 + m, -m, 2.0 * rho / delta]);
            rho_prev = rho;
        }
        out
    }

    /// Chebyshev smoothing of level `l` for the right-hand side `b` from `x` (`None`: zero)
    /// into `X`.
    fn smooth(&self, l: usize, b: Vector, from_zero: bool, prog: &mut Vec<Op>) {
        let v = |slot| Vector { level: l, slot };
        let mut cur = if from_zero { None } else { Some(v(Slot::X)) };
        let mut prev: Option<Vector> = None;
        let coefs = self.chebyshev(l);
        // Outputs that rotate through X, T1, T2 backwards from the last step's X, so that each
        // differs from the step's two inputs and no copy into X follows: from zero always, from
        // X when X itself is the rotation's slot before the first step (degree a multiple of
        // 3). Else the steps but the last write the first of T1, T2 and R (free until the
        // level's next residual: no smoothing step reads it) that is neither input, and the
        // last X where neither input is X (from X: degree 3 and more), else a copy follows.
        let d = coefs.len();
        let rotation = |i: usize| v([Slot::X, Slot::T2, Slot::T1][(d - 1 - i) % 3]);
        let rotate = from_zero || d % 3 == 0;
        for (i, c) in coefs.into_iter().enumerate() {
            let free = |o: &Vector| Some(*o) != cur && Some(*o) != prev;
            let out = if rotate {
                rotation(i)
            } else if i + 1 == d && free(&v(Slot::X)) {
                v(Slot::X)
            } else {
                [Slot::T1, Slot::T2, Slot::R]
                    .into_iter()
                    .map(v)
                    .find(free)
                    .unwrap_or(v(Slot::T1))
            };
            // With a zero previous iterate its term vanishes.
            let c = if prev.is_none() { [c[0], 0.0, c[2]] } else { c };
            prog.push(Op::Smooth {
                level: l,
                x: cur,
                xprev: prev,
                b,
                out,
                c,
                diag: true,
            });
            prev = cur;
            cur = Some(out);
        }
        if let Some(c) = cur.filter(|c| *c != v(Slot::X)) {
            prog.push(Op::Smooth {
                level: l,
                x: Some(c),
                xprev: None,
                b,
                out: v(Slot::X),
                c: [1.0, 0.0, 0.0],
                diag: false,
            });
        }
    }

    /// The op list: one V-cycle from level 0's `B`, or for screened Poisson plans
    /// `X = V(B)`, `Y = M X`, `X = V(Y)`.
    fn build_program(&self) -> Vec<Op> {
        self.program_for(self.cycle_levels)
    }

    /// The op list of a cycle that visits the first `levels` levels ([`VcyclePlan::truncated`]).
    fn program_for(&self, levels: usize) -> Vec<Op> {
        let mut prog = Vec::new();
        let x0 = Vector {
            level: 0,
            slot: Slot::X,
        };
        let y0 = Vector {
            level: 0,
            slot: Slot::Y,
        };
        self.vcycle_program(Slot::B, levels, &mut prog);
        if let Some(sc) = &self.screened {
            // `M = m I`: the first cycle's last step writes `m` times its output into `Y`
            // (`V` is linear), which saves the product with `M` (on lavapipe at 1024^2 a CSR
            // product of 18 ms, 4% of the two cycles).
            let folded = match (sc.uniform_mass, prog.last_mut()) {
                (Some(m), Some(Op::Smooth { level: 0, out, c, .. })) if *out == x0 => {
                    *out = y0;
                    *c = c.map(|v| v * m);
                    true
                }
                _ => false,
            };
            if !folded {
                prog.push(Op::Spmv {
                    m: Matrix::Mass,
                    x: x0,
                    y: y0,
                    c0: 0.0,
                    c1: 1.0,
                });
            }
            self.vcycle_program(Slot::Y, levels, &mut prog);
        }
        prog
    }

    /// One cycle from level 0's `rhs0` into level 0's `X`.
    fn vcycle_program(&self, rhs0: Slot, levels: usize, prog: &mut Vec<Op>) {
        self.cycle_program(0, Vector { level: 0, slot: rhs0 }, (true, levels), prog);
    }

    /// The cycle of level `l` for the right-hand side `rhs`, from zero or from the current `X`
    /// of the level: smoothing, residual restricted by `P^T`, the coarse level's cycle once (or
    /// [`VcycleOptions::coarse_cycles`] times below the first
    /// [`VcycleOptions::single_visit_levels`] levels, each later visit continuing from the
    /// previous one's iterate), its correction prolongated by `P`, smoothing; the coarsest level
    /// is the dense inverse. A cycle that visits `levels` levels only smoothes the last.
    fn cycle_program(&self, l: usize, rhs: Vector, (from_zero, levels): (bool, usize), prog: &mut Vec<Op>) {
        let coarsest = self.ops.len() - 1;
        let v = |level, slot| Vector { level, slot };
        if l + 1 == levels && l < coarsest {
            // The last level a truncated cycle visits: smoothing only.
            self.smooth(l, rhs, from_zero, prog);
            self.smooth(l, rhs, false, prog);
            return;
        }
        if l == coarsest {
            prog.push(Op::Spmv {
                m: Matrix::CoarseInverse,
                x: rhs,
                y: v(l, Slot::X),
                c0: 0.0,
                c1: 1.0,
            });
            return;
        }
        self.smooth(l, rhs, from_zero, prog);
        prog.push(Op::Smooth {
            level: l,
            x: Some(v(l, Slot::X)),
            xprev: None,
            b: rhs,
            out: v(l, Slot::R),
            c: [0.0, 0.0, 1.0],
            diag: false,
        });
        prog.push(Op::Spmv {
            m: Matrix::Pt(l),
            x: v(l, Slot::R),
            y: v(l + 1, Slot::B),
            c0: 0.0,
            c1: 1.0,
        });
        // The coarsest level is solved exactly: one visit suffices; so does the last level of a
        // truncated cycle (smoothing only, below it the host's exact level).
        let visits = if l >= self.options.single_visit_levels && l + 1 < coarsest.min(levels - 1) {
            self.options.coarse_cycles.max(1)
        } else {
            1
        };
        for k in 0..visits {
            self.cycle_program(l + 1, v(l + 1, Slot::B), (k == 0, levels), prog);
        }
        prog.push(Op::Spmv {
            m: Matrix::P(l),
            x: v(l + 1, Slot::X),
            y: v(l, Slot::X),
            c0: 1.0,
            c1: 1.0,
        });
        self.smooth(l, rhs, false, prog);
    }

    /// Number of levels, the finest included.
    pub fn num_levels(&self) -> usize {
        self.ops.len()
    }

    /// Unknowns per level, finest first.
    pub fn level_sizes(&self) -> Vec<usize> {
        self.ops.iter().map(|a| a.nrows()).collect()
    }

    /// The estimated `lambda_max` of `D^-1 A` per level (all but the coarsest).
    pub fn lambda_max(&self) -> &[f64] {
        &self.lambda_max
    }

    /// The op list of one V-cycle.
    pub fn program(&self) -> &[Op] {
        &self.program
    }

    /// The finest operator `A_0` (`S` in screened Poisson plans: there an empty matrix of its
    /// shape once the plan dropped its host copies, [`VcycleOptions::keep_host_copies`]).
    pub fn fine_operator(&self) -> &CsrMatrix {
        &self.ops[0]
    }

    /// The plan's stencil form of `m` ([`crate::stencil`]), which the CPU twin multiplies by and
    /// the device stores where neither level of `m` is in block form (beside one, the device
    /// re-encodes the re-indexed matrix itself). `None` once a plan that dropped its host copies
    /// is uploaded ([`VcycleOptions::keep_host_copies`]).
    pub fn stencil_form(&self, m: Matrix) -> Option<&StencilForm> {
        self.forms.of(m)
    }

    /// `y = M x` for the matrix `m` (`mat`) as the device multiplies it: in its stencil form where
    /// it has one, else in CSR (the CPU twin's products).
    fn product(&self, m: Matrix, mat: &CsrMatrix, x: &[f64], y: &mut [f64]) {
        match self.stencil_form(m) {
            Some(f) => f.spmv(x, y),
            None => spmv(mat, x, y),
        }
    }

    /// The plan's stencil form of [`VcyclePlan::pcg_operator`] (the device's where level 0 is
    /// not in block form; `None` as for [`VcyclePlan::stencil_form`]).
    pub fn pcg_operator_form(&self) -> Option<&StencilForm> {
        match &self.screened {
            Some(_) => self.forms.system.as_ref(),
            None => self.forms.of(Matrix::A(0)),
        }
    }

    /// The matrix `m` (`None`: [`Matrix::Mass`] of a plan that is not a screened Poisson one).
    fn matrix(&self, m: Matrix) -> Option<&CsrMatrix> {
        match m {
            Matrix::A(l) => self.ops.get(l).map(|m| &**m),
            Matrix::P(l) => self.p.get(l).map(|m| &**m),
            Matrix::Pt(l) => self.pt.get(l).map(|m| &**m),
            Matrix::CoarseInverse => Some(&self.coarse_inverse),
            Matrix::Mass => self.screened.as_ref().map(|s| &s.mass),
        }
    }

    /// The CPU twin: `z = V(r)` with the same ops, in the same order, as the device.
    pub fn apply(&self, r: &[f64], z: &mut [f64]) -> Result<(), GlattError> {
        self.check_kept("the CPU V-cycle")?;
        let n0 = self.ops[0].nrows();
        if r.len() != n0 || z.len() != n0 {
            return Err(GlattError::LengthMismatch {
                what: "V-cycle vectors".into(),
                expected: n0,
                got: r.len().min(z.len()),
            });
        }
        let mut vecs: Vec<[Vec<f64>; SLOTS]> = self
            .ops
            .iter()
            .map(|a| std::array::from_fn(|_| vec![0.0; a.nrows()]))
            .collect();
        vecs[0][0].copy_from_slice(r);
        let get = |vecs: &[[Vec<f64>; SLOTS]], v: Vector| vecs[v.level][slot_index(v.slot)].clone();
        for op in &self.program {
            match *op {
                Op::Smooth {
                    level,
                    x,
                    xprev,
                    b,
                    out,
                    c,
                    diag,
                } => {
                    let x = x.map(|x| get(&vecs, x));
                    let xp = xprev.map(|x| get(&vecs, x));
                    let b = get(&vecs, b);
                    let a = &self.ops[level];
                    let mut ax = vec![0.0; a.nrows()];
                    if let Some(x) = &x {
                        self.product(Matrix::A(level), a, x, &mut ax);
                    }
                    let o = &mut vecs[out.level][slot_index(out.slot)];
                    for (i, oi) in o.iter_mut().enumerate() {
                        let mut s = 0.0;
                        if c[0] != 0.0 {
                            if let Some(x) = &x {
                                s = c[0] * x[i];
                            }
                        }
                        if c[1] != 0.0 {
                            if let Some(xp) = &xp {
                                s += c[1] * xp[i];
                            }
                        }
                        if c[2] != 0.0 {
                            let mut res = b[i] - ax[i];
                            if diag {
                                res *= self.inv_diag[level][i];
                            }
                            s += c[2] * res;
                        }
                        *oi = s;
                    }
                }
                Op::Spmv { m, x, y, c0, c1 } => {
                    let x = get(&vecs, x);
                    let mat = self
                        .matrix(m)
                        .ok_or_else(|| gpu_err(format!("V-cycle program names {m:?}, which the plan lacks")))?;
                    let mut mx = vec![0.0; mat.nrows()];
                    self.product(m, mat, &x, &mut mx);
                    let yv = &mut vecs[y.level][slot_index(y.slot)];
                    for (yi, mi) in yv.iter_mut().zip(&mx) {
                        let mut o = c1 * mi;
                        if c0 != 0.0 {
                            o += c0 * *yi;
                        }
                        *yi = o;
                    }
                }
            }
        }
        z.copy_from_slice(&vecs[0][1]);
        Ok(())
    }
}

/// A CSR matrix on the device (u32 indices, f64 values).
struct DeviceCsr {
    row_ptr: wgpu::Buffer,
    col_idx: wgpu::Buffer,
    values: wgpu::Buffer,
    nrows: usize,
}

/// The device buffers holding numeric values that depend on the level operators.
struct NumericBuffers {
    a_values: Vec<wgpu::Buffer>,
    p_values: Vec<wgpu::Buffer>,
    pt_values: Vec<wgpu::Buffer>,
    diag: Vec<wgpu::Buffer>,
    coarse_values: wgpu::Buffer,
    op_uniforms: Vec<wgpu::Buffer>,
    /// The smoothing system of a screened Poisson plan.
    system_values: Option<wgpu::Buffer>,
    /// Per level in block form, its `MgBlock` uniform (the stencil's coefficients).
    block_uniforms: Vec<Option<wgpu::Buffer>>,
    /// Per level with window blocks, their coefficients (`mg_window.wgsl`).
    window_coefs: Vec<Option<wgpu::Buffer>>,
}

/// One prepared dispatch.
struct Dispatch {
    pipeline: usize,
    bind_group: wgpu::BindGroup,
    groups: u32,
}

const STORAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_DST)
    .union(wgpu::BufferUsages::COPY_SRC);
const UNIFORM: wgpu::BufferUsages = wgpu::BufferUsages::UNIFORM.union(wgpu::BufferUsages::COPY_DST);

const P_SMOOTH: usize = 0;
const P_SPMV: usize = 1;
const P_AXPY: usize = 2;
const P_DOT: usize = 3;
const P_BLOCK: usize = 4;
const P_TRANSFER: usize = 5;
const P_WINDOW: usize = 6;
/// `mg_block2.wgsl`, compiled where a level's block form has tiles of two rows.
const P_BLOCK2: usize = 7;

/// Whether two ops read and write the same vectors and matrices (their coefficients may differ).
fn same_shape(a: &Op, b: &Op) -> bool {
    match (a, b) {
        (
            Op::Smooth {
                level,
                x,
                xprev,
                b: rhs,
                out,
                diag,
                ..
            },
            Op::Smooth {
                level: l2,
                x: x2,
                xprev: p2,
                b: b2,
                out: o2,
                diag: d2,
                ..
            },
        ) => level == l2 && x == x2 && xprev == p2 && rhs == b2 && out == o2 && diag == d2,
        (
            Op::Spmv { m, x, y, .. },
            Op::Spmv {
                m: m2, x: x2, y: y2, ..
            },
        ) => m == m2 && x == x2 && y == y2,
        _ => false,
    }
}

/// The uniform parameters of one V-cycle op for the device storage `layout` (one uniform per
/// op: the block kernel reads its coefficients and flags, the row kernel all of it).
fn op_params(plan: &VcyclePlan, layout: &DeviceLayout, op: &Op) -> MgParams {
    // n, list and storage flags of the rows `m`'s kernel visits.
    let rows = |m: Matrix| -> (u32, u32, u32) {
        let plan_m = plan.matrix(m);
        match (layout.matrix(m), plan_m) {
            (Some(d), Some(pm)) => (d.visited(pm) as u32, d.list_offset(pm), d.flags()),
            (None, Some(pm)) => (pm.nrows() as u32, 0, 0),
            _ => (0, 0, 0),
        }
    };
    match *op {
        Op::Smooth {
            level,
            x,
            xprev,
            c,
            diag,
            ..
        } => {
            let (n, list, flags) = rows(Matrix::A(level));
            MgParams {
                n,
                list,
                flags: if x.is_none() { MG_X_ZERO } else { 0 } | if diag { MG_DIAG } else { 0 } | flags,
                c0: c[0],
                c1: if xprev.is_some() { c[1] } else { 0.0 },
                c2: c[2],
                ..Default::default()
            }
        }
        Op::Spmv { m, c0, c1, .. } => {
            let (n, list, flags) = rows(m);
            MgParams {
                n,
                list,
                flags,
                c0,
                c1,
                ..Default::default()
            }
        }
    }
}

fn groups(n: usize) -> u32 {
    n.div_ceil(MG_WG as usize) as u32
}

/// PCG vectors beyond the V-cycle's (`r` is level 0's `B`, `z` its `X`).
struct PcgBuffers {
    x: wgpu::Buffer,
    partials: [wgpu::Buffer; 2],
    staging: wgpu::Buffer,
    /// Uniforms rewritten per iteration: `x += alpha p`, `r -= alpha q`, `p = beta p + z`.
    u_x: wgpu::Buffer,
    u_r: wgpu::Buffer,
    u_p: wgpu::Buffer,
    /// `q = A p`: one product, or on a level in block form the block and row kernels.
    op_q: Vec<Dispatch>,
    dot_pq: Dispatch,
    dot_rz: Dispatch,
    dot_rr: Dispatch,
    axpy_x: Dispatch,
    axpy_r: Dispatch,
    axpy_p: Dispatch,
}

/// The outcome of [`GpuVcycle::solve`].
#[derive(Debug, Clone)]
pub struct VcycleSolve {
    /// The solution.
    pub x: Vec<f64>,
    /// PCG iterations.
    pub iterations: usize,
    /// `|b - A_0 x| / |b|`, recomputed on the host in f64.
    pub relative_residual: f64,
    /// Restarts from the true residual (see [`GpuVcycle::solve`]).
    pub restarts: usize,
    /// `Some(floor)` when `x` was accepted at the f64 round-off floor
    /// ([`glatt_core::solver::StopRule::accept_roundoff`]).
    pub roundoff_floor: Option<f64>,
    /// Seconds of the solve (uploads, iterations, readback of `x`, host residual checks).
    pub seconds: f64,
}

/// The V-cycle of a [`VcyclePlan`] on the device, and a PCG preconditioned by it.
pub struct GpuVcycle {
    ctx: GpuContext,
    plan: VcyclePlan,
    /// How the device stores the plan (padded levels, block forms).
    layout: DeviceLayout,
    pipelines: Vec<wgpu::ComputePipeline>,
    vectors: Vec<[wgpu::Buffer; SLOTS]>,
    program: Vec<Dispatch>,
    /// What a new alpha rewrites: the level operators' values, the inverse diagonals, the
    /// coarsest inverse and one uniform per op of the program.
    values: NumericBuffers,
    pcg: PcgBuffers,
    /// Every device buffer (the bind groups reference them), for [`GpuVcycle::device_bytes`].
    resident: Vec<wgpu::Buffer>,
    /// The kernels' arithmetic.
    real: Real,
    /// [`Precision::F64`] or [`Precision::F32Refined`].
    precision: Precision,
    /// f32: the host's f64 coarse correction, where the plan has one.
    host_coarse: Option<HostCoarse>,
    /// The levels whose block kernel is specialised to their stencil
    /// ([`VcycleOptions::specialise_blocks`]).
    specialised_levels: Vec<usize>,
    setup_seconds: f64,
}

impl std::fmt::Debug for GpuVcycle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuVcycle")
            .field("levels", &self.plan.level_sizes())
            .field("dispatches", &self.program.len())
            .finish()
    }
}

/// The block kernel's grid rows per invocation for `options` on `ctx`'s adapter.
fn tile_rows(ctx: &GpuContext, options: &VcycleOptions) -> usize {
    let rows = options
        .block_tile_rows
        .unwrap_or(if ctx.is_software() { SOFTWARE_TILE_ROWS } else { 1 });
    rows.clamp(1, crate::block::MAX_TILE_ROWS)
}

/// `v` in the kernels' arithmetic `real`; an error naming `what` when a finite value lies
/// beyond f32's range (an f32 V-cycle of a matrix with entries beyond 3.4e38).
fn real_bytes(v: &[f64], real: Real, what: &str) -> Result<Vec<u8>, GlattError> {
    if real == Real::F32 {
        if let Some(&x) = v.iter().find(|x| x.is_finite() && !(**x as f32).is_finite()) {
            return Err(beyond_f32(what, x));
        }
    }
    Ok(to_real_bytes(v, real))
}

/// `(side(), main())`, `side` on a thread of its own while `main` runs here (where no thread
/// starts, after `main`); a panic in `side` is re-raised here.
fn beside<A: Send, B>(side: impl Fn() -> A + Sync, main: impl FnOnce() -> B) -> (A, B) {
    std::thread::scope(|scope| {
        let handle = std::thread::Builder::new().spawn_scoped(scope, &side).ok();
        let b = main();
        let a = match handle.map(|h| h.join()) {
            Some(Ok(a)) => a,
            Some(Err(panic)) => std::panic::resume_unwind(panic),
            None => side(),
        };
        (a, b)
    })
}

/// `conv(v[i])` stored at `map[i]` (or at `i` without a map) of the `T`s that `bytes` (zeros)
/// hold.
fn scatter<T: bytemuck::Pod>(
    bytes: &mut [u8],
    map: Option<&[u32]>,
    v: &[f64],
    conv: impl Fn(f64) -> Result<T, GlattError>,
) -> Result<(), GlattError> {
    let store = |out: &mut [T]| -> Result<(), GlattError> {
        match map {
            Some(map) => {
                for (&p, &x) in map.iter().zip(v) {
                    if let Some(slot) = out.get_mut(p as usize) {
                        *slot = conv(x)?;
                    }
                }
            }
            None => {
                for (slot, &x) in out.iter_mut().zip(v) {
                    *slot = conv(x)?;
                }
            }
        }
        Ok(())
    };
    match bytemuck::try_cast_slice_mut::<u8, T>(bytes) {
        Ok(out) => store(out),
        Err(_) => {
            let mut out = vec![T::zeroed(); bytes.len() / std::mem::size_of::<T>()];
            store(&mut out)?;
            bytes.copy_from_slice(bytemuck::cast_slice(&out));
            Ok(())
        }
    }
}

/// The error for a finite value `x` of `what` that f32 cannot hold.
fn beyond_f32(what: &str, x: f64) -> GlattError {
    GlattError::InvalidInput(format!(
        "{what}: the value {x:e} lies beyond f32's range; solve in f64 (--precision f64)"
    ))
}

/// The arithmetic of a device V-cycle for `precision` on `ctx`: f64 for [`Precision::F64`]
/// (an error without `SHADER_F64`) and for [`Precision::Auto`] on a hardware adapter that has
/// it, f32 otherwise (both f32 precisions: the refinement's residual is formed on the host in
/// f64). On a software adapter ([`GpuContext::is_software`]) `Auto` is f32 even with
/// `SHADER_F64`: there the f32 cycle is faster and needs no more iterations (module docs, "f32");
/// a plan with a value beyond f32's range (about 3.4e38) then fails its upload with an input
/// error that names [`Precision::F64`] (`--precision f64`).
pub fn vcycle_precision(ctx: &GpuContext, precision: Precision) -> Result<(Precision, Real), GlattError> {
    let precision = match precision {
        Precision::Auto if ctx.is_software() => Precision::F32Refined,
        p => p,
    };
    Ok(match crate::system::resolve_precision(ctx, precision)? {
        (_, Real::F32) => (Precision::F32Refined, Real::F32),
        f64 => f64,
    })
}

/// The default [`VcycleOptions::host_coarse_max_rows`]: the host's f64 correction of an f32
/// V-cycle (module docs, "f32") uses the first level below the finest with at most this many
/// rows (level 2 at 512^2, 3 at 1024^2, 4 at 2048^2 for the `hessian` disk; spacing 4, 8 and
/// 16 fine cells). Its Cholesky factor is the f32 path's largest host item after the hierarchy:
/// at 1024^2 level 3 (11,454 rows) has 5.9 million non-zeros, 47 MB (nested dissection: 5.3
/// million). With at most 4,000 rows (level 4, `mg_bench --host-rows 4000`, one run on lavapipe)
/// the factor takes 8 MB, but the solve 20 iterations and 9.5 s instead of 18 in 8.9 s.
pub const HOST_COARSE_MAX_ROWS: usize = 12_000;

/// The host's f64 coarse correction of an f32 V-cycle: a level of the plan and the Cholesky
/// factor of its operator.
#[derive(Debug, Clone)]
struct HostCoarse {
    level: usize,
    factor: DirectSolver,
}

impl HostCoarse {
    /// The correction for `plan`, factored on a thread of its own so that the factorisation runs
    /// while the device's buffers are written and its pipelines made
    /// ([`GpuVcycle::with_precision`]; the thread holds the level's operator, shared). `None`
    /// for screened Poisson plans, whose hierarchy is not that of the PCG operator, and for
    /// one-level plans, whose V-cycle is the exact inverse.
    fn spawn(plan: &VcyclePlan) -> Option<PendingHostCoarse> {
        let level = Self::level(plan)?;
        let a = Arc::clone(&plan.ops[level]);
        let thread_a = Arc::clone(&a);
        // A thread that cannot be started only costs the overlap: `join` factors here then.
        let handle = std::thread::Builder::new()
            .name("glatt host coarse level".into())
            .spawn(move || factored(&thread_a))
            .ok();
        Some(PendingHostCoarse { level, a, handle })
    }

    /// The level of the correction for `plan` (see [`HostCoarse::spawn`]).
    fn level(plan: &VcyclePlan) -> Option<usize> {
        if plan.screened.is_some() {
            return None;
        }
        let max_rows = plan.options.host_coarse_max_rows;
        (1..plan.ops.len()).find(|&l| plan.ops[l].nrows() <= max_rows)
    }

    /// The same level refactored for the values of `plan` (same structure).
    fn refactored(&self, plan: &VcyclePlan) -> Result<Self, GlattError> {
        let mut factor = self.factor.clone();
        factor.factorize(&plan.ops[self.level])?;
        Ok(Self {
            level: self.level,
            factor,
        })
    }

    /// `P A_k^-1 P^T r` in f64, `P = P_0 ... P_(k-1)` applied level by level (`P^T` by
    /// [`CsrMatrix::mul_transpose_vec`], equal to the product with the plan's `P^T`: the plan
    /// may have released that, [`VcycleOptions::keep_host_copies`]).
    fn correction(&self, plan: &VcyclePlan, r: &[f64]) -> Result<Vec<f64>, GlattError> {
        let mut y = r.to_vec();
        for p in &plan.p[..self.level] {
            y = p.mul_transpose_vec(&y);
        }
        self.factor.apply_inverse(&mut y)?;
        for p in plan.p[..self.level].iter().rev() {
            y = p.mul_vec(&y);
        }
        Ok(y)
    }

    /// `x += C (r - A_0 x)` with `A_0` the plan's PCG operator ([`plain_residual`]).
    fn correct(&self, plan: &VcyclePlan, r: &[f64], x: &mut [f64]) -> Result<(), GlattError> {
        let t = plain_residual(plan.pcg_operator(), x, r);
        for (xi, yi) in x.iter_mut().zip(self.correction(plan, &t)?) {
            *xi += yi;
        }
        Ok(())
    }
}

/// The Cholesky factorisation of `a`.
fn factored(a: &CsrMatrix) -> Result<DirectSolver, GlattError> {
    let mut factor = DirectSolver::analyze(a)?;
    factor.factorize(a)?;
    Ok(factor)
}

/// A host coarse level being factored ([`HostCoarse::spawn`]).
struct PendingHostCoarse {
    level: usize,
    /// The level's operator.
    a: Arc<CsrMatrix>,
    /// The thread factoring it (`None`: none could be started).
    handle: Option<std::thread::JoinHandle<Result<DirectSolver, GlattError>>>,
}

impl PendingHostCoarse {
    /// The factored level (the factorisation's error as such; a thread that panicked is an
    /// error naming it; without a thread the level is factored here).
    fn join(self) -> Result<HostCoarse, GlattError> {
        let factor = match self.handle {
            Some(h) => h
                .join()
                .map_err(|_| GlattError::Factorization("the host coarse level's factorisation panicked".into()))??,
            None => factored(&self.a)?,
        };
        Ok(HostCoarse {
            level: self.level,
            factor,
        })
    }
}

/// `r - A x` by the plain f64 product: its rounding is far below the f32 V-cycle's (the solves'
/// own residuals are the compensated ones, [`CsrMatrix::residual_into`]).
fn plain_residual(a: &CsrMatrix, x: &[f64], r: &[f64]) -> Vec<f64> {
    let mut t = vec![0.0; r.len()];
    a.mul_vec_into(x, &mut t);
    t.iter_mut().zip(r).for_each(|(ti, ri)| *ti = ri - *ti);
    t
}

impl GpuVcycle {
    /// Uploads the hierarchy of `mg` (finest operator `a0`) and builds the V-cycle and PCG
    /// dispatches, in f64 on a hardware adapter with `SHADER_F64`, else in f32 ([`GpuVcycle::new`]).
    pub fn from_multigrid(
        ctx: &GpuContext,
        a0: impl FineOperator,
        mg: &GridMultigrid,
        options: &VcycleOptions,
    ) -> Result<Self, GlattError> {
        Self::new(ctx, VcyclePlan::from_multigrid(a0, mg, options)?)
    }

    /// Uploads `plan` and builds the V-cycle and PCG dispatches: [`GpuVcycle::with_precision`]
    /// with [`Precision::Auto`] (f64 on a hardware adapter with `SHADER_F64`, else f32 with f64
    /// refinement: [`vcycle_precision`]).
    pub fn new(ctx: &GpuContext, plan: VcyclePlan) -> Result<Self, GlattError> {
        Self::with_precision(ctx, plan, Precision::Auto)
    }

    /// Uploads `plan` and builds the V-cycle and PCG dispatches in the arithmetic of
    /// `precision` ([`vcycle_precision`]). In f32 the V-cycle's matrices and vectors on the
    /// device are f32 and [`GpuVcycle::solve`] runs its PCG on the host in f64 (module docs,
    /// "f32").
    pub fn with_precision(ctx: &GpuContext, plan: VcyclePlan, precision: Precision) -> Result<Self, GlattError> {
        let t = std::time::Instant::now();
        let (precision, real) = vcycle_precision(ctx, precision)?;
        let size = real.size();
        let plan = match HostCoarse::level(&plan) {
            Some(k) if real == Real::F32 && plan.options.truncate_f32 => {
                let levels = k.min(plan.cycle_levels);
                plan.truncated(levels)
            }
            _ => plan,
        };
        // f32: the host's coarse level is factored meanwhile (on a thread of its own).
        let pending_coarse = if real == Real::F32 {
            HostCoarse::spawn(&plan)
        } else {
            None
        };
        let max_groups = ctx.device.limits().max_compute_workgroups_per_dimension as usize;
        let max_reals = (ctx.device.limits().max_storage_buffer_binding_size / size as u64) as usize;
        let tile_rows = tile_rows(ctx, &plan.options);
        let mut layout = DeviceLayout::without_system(&plan, None, (max_groups, max_reals, tile_rows))?;
        // The window blocks' coefficients (from the level operators, which the plan may drop).
        let window_coefs: Vec<Option<Vec<f64>>> = layout
            .blocks
            .iter()
            .zip(&layout.levels)
            .enumerate()
            .map(|(l, (f, level))| match (f, level) {
                (Some(f), Some(level)) if !f.windows().is_empty() => {
                    f.window_coefficients(&plan.ops[l], level).map(Some)
                }
                _ => Ok(None),
            })
            .collect::<Result<_, _>>()?;
        let mut plan = plan;
        // A plan that drops its host copies drops them before the layout encodes a screened
        // Poisson plan's smoothing system (which it then does without a re-indexed copy).
        if !plan.options.keep_host_copies {
            let keep = HostCoarse::level(&plan).filter(|_| real == Real::F32);
            plan.release(&layout, keep)?;
        }
        // The smoothing system of a screened Poisson plan is encoded (re-indexed, its stencil
        // form found: 0.13 s at 1024^2) on a thread of its own while the pipelines are made
        // (where no thread starts, after them).
        let (system_parts, made) = beside(
            || layout.system_parts(&plan, None),
            || -> Result<_, GlattError> {
                let max_rows = max_groups * MG_WG as usize;
                if let Some(n) = (0..plan.ops.len())
                    .map(|l| layout.len(&plan, l))
                    .find(|&n| n > max_rows)
                {
                    // One row per invocation, dispatched in x only.
                    return Err(ctx.too_large(
                        "a multigrid level",
                        n as u64,
                        "rows",
                        "max_compute_workgroups_per_dimension x 256",
                        max_rows as u64,
                    ));
                }
                // The two-row block kernel where a level's form has tiles of two rows.
                let tiled = layout.blocks.iter().flatten().any(|f| f.tile_rows() == 2);
                let pipelines = [
                    shaders::MG_SMOOTH,
                    shaders::MG_SPMV,
                    shaders::MG_AXPY,
                    shaders::MG_DOT,
                    shaders::MG_BLOCK,
                    shaders::MG_TRANSFER,
                    shaders::MG_WINDOW,
                ]
                .iter()
                .chain(tiled.then_some(&shaders::MG_BLOCK2))
                .map(|k| ctx.compute_pipeline(k, real, &[]))
                .collect::<Result<Vec<_>, _>>()?;
                // Each tiled level's stencil gets `mg_block2.wgsl` specialised to it (levels of one
                // stencil pattern share theirs): its pipeline index per level.
                let mut pipelines = pipelines;
                let mut specialised: Vec<(String, usize)> = Vec::new();
                let mut block2_pipeline = vec![P_BLOCK2; layout.blocks.len()];
                let mut specialised_levels = Vec::new();
                let specialise = |f: &&BlockForm| {
                    plan.options.specialise_blocks && f.tile_rows() == 2 && f.radius() <= SPECIALISED_MAX_RADIUS
                };
                for (level, f) in layout.blocks.iter().enumerate() {
                    let Some(f) = f.as_ref().filter(specialise) else {
                        continue;
                    };
                    let statements = f.specialised_rows();
                    specialised_levels.push(level);
                    block2_pipeline[level] = match specialised.iter().find(|(c, _)| *c == statements) {
                        Some(&(_, i)) => i,
                        None => {
                            pipelines.push(ctx.compute_pipeline_specialised(
                                &shaders::MG_BLOCK2,
                                real,
                                &statements,
                                &[],
                            )?);
                            specialised.push((statements, pipelines.len() - 1));
                            pipelines.len() - 1
                        }
                    };
                }
                Ok((pipelines, block2_pipeline, specialised_levels))
            },
        );
        // The pipelines' errors first (as before the encoding ran beside them).
        let (pipelines, block2_pipeline, specialised_levels) = made?;
        (layout.system, layout.mass) = system_parts?;
        // Uploads flush their staging copies every few MB (`GpuContext::buffer_with`); vectors
        // that start at zero are not written at all (wgpu zero-initialises every buffer).
        let staged = std::cell::Cell::new(0u64);
        let storage = |label: &str, bytes: &[u8]| ctx.buffer_with(label, bytes, STORAGE, &staged);
        let zeroed = |label: &str, reals: usize| ctx.buffer(label, (reals * size) as u64, STORAGE);
        // A matrix as the device stores it (`dm`; `m` the plan's).
        let upload = |label: &str, m: &CsrMatrix, dm: &DeviceMatrix| -> Result<DeviceCsr, GlattError> {
            let dev = dm.matrix(m);
            if dev.nnz() > u32::MAX as usize || dev.ncols() > u32::MAX as usize || dev.nrows() >= u32::MAX as usize {
                return Err(ctx.too_large(
                    label,
                    dev.nnz().max(dev.ncols()) as u64,
                    "non-zeros or columns",
                    "the most a 32-bit index reaches",
                    u64::from(u32::MAX),
                ));
            }
            Ok(DeviceCsr {
                row_ptr: storage(label, bytemuck::cast_slice(&dm.pattern(m)))?,
                col_idx: storage(label, bytemuck::cast_slice(&dm.columns(m)))?,
                values: storage(label, &real_bytes(dm.values(m), real, label)?)?,
                nrows: dm.visited(m),
            })
        };
        let csr = |label: &str, m: &CsrMatrix| upload(label, m, &DeviceMatrix::plain(None));
        let level_matrices = |label: &str, ms: &[Arc<CsrMatrix>], dms: &[DeviceMatrix]| {
            ms.iter()
                .zip(dms)
                .map(|(m, dm)| upload(label, m, dm))
                .collect::<Result<Vec<_>, GlattError>>()
        };
        let a = level_matrices("multigrid A", &plan.ops, &layout.a)?;
        let p = level_matrices("multigrid P", &plan.p, &layout.p)?;
        let pt = level_matrices("multigrid P^T", &plan.pt, &layout.pt)?;
        let coarse = csr("multigrid coarsest inverse", &plan.coarse_inverse)?;
        let diag: Vec<wgpu::Buffer> = plan
            .inv_diag
            .iter()
            .zip(&layout.levels)
            .map(|(d, lv)| {
                let d = lv
                    .as_ref()
                    .map_or(Cow::Borrowed(d.as_slice()), |lv| Cow::Owned(lv.embed(d)));
                storage("multigrid D^-1", &real_bytes(&d, real, "multigrid D^-1")?)
            })
            .collect::<Result<_, _>>()?;
        // Screened Poisson plans: the smoothing system PCG multiplies by, and the diagonal M.
        let system = match (&plan.screened, &layout.system) {
            (Some(sc), Some(dm)) => Some(upload("screened Poisson system", &sc.system, dm)?),
            _ => None,
        };
        let mass = match (&plan.screened, &layout.mass) {
            (Some(sc), Some(dm)) => Some(upload("screened Poisson mass", &sc.mass, dm)?),
            _ => None,
        };
        let uniform = |bytes: &[u8]| -> Result<wgpu::Buffer, GlattError> {
            let b = ctx.buffer("multigrid params", bytes.len() as u64, UNIFORM)?;
            ctx.queue.write_buffer(&b, 0, bytes);
            Ok(b)
        };
        // Levels in block form: the stencil uniform and the list of regular blocks.
        let mut block_uniforms = Vec::new();
        let mut block_lists = Vec::new();
        // Levels with window blocks: their `MgWindow` uniform, list and coefficients.
        let mut windows: Vec<Option<[wgpu::Buffer; 3]>> = Vec::new();
        for (l, f) in layout.blocks.iter().enumerate() {
            match f {
                Some(f) => {
                    block_uniforms.push(Some(uniform(&f.uniform_bytes(real))?));
                    block_lists.push(Some(storage("multigrid blocks", bytemuck::cast_slice(f.runs()))?));
                    windows.push(match (&layout.levels[l], &window_coefs[l]) {
                        (Some(level), Some(coefs)) => Some([
                            uniform(&f.window_uniform_bytes(level.len()))?,
                            storage("multigrid windows", bytemuck::cast_slice(f.windows()))?,
                            storage(
                                "multigrid window coefficients",
                                &real_bytes(coefs, real, "multigrid window coefficients")?,
                            )?,
                        ]),
                        _ => None,
                    });
                }
                None => {
                    block_uniforms.push(None);
                    block_lists.push(None);
                    windows.push(None);
                }
            }
        }
        let vectors: Vec<[wgpu::Buffer; SLOTS]> = (0..plan.ops.len())
            .map(|l| {
                let z = layout.len(&plan, l);
                // `Y` is used on level 0 of screened Poisson plans only (8 bytes elsewhere).
                let y = if l == 0 && plan.screened.is_some() { z } else { 8 / size };
                Ok([
                    zeroed("multigrid b", z)?,
                    zeroed("multigrid x", z)?,
                    zeroed("multigrid t1", z)?,
                    zeroed("multigrid t2", z)?,
                    zeroed("multigrid r", z)?,
                    zeroed("multigrid y", y)?,
                ])
            })
            .collect::<Result<_, GlattError>>()?;
        let buf = |v: Vector| &vectors[v.level][slot_index(v.slot)];
        let bind = |pipe: usize, entries: &[&wgpu::Buffer]| -> wgpu::BindGroup {
            let layout = pipelines[pipe].get_bind_group_layout(0);
            let e: Vec<wgpu::BindGroupEntry<'_>> = entries
                .iter()
                .enumerate()
                .map(|(i, b)| wgpu::BindGroupEntry {
                    binding: i as u32,
                    resource: b.as_entire_binding(),
                })
                .collect();
            ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("multigrid"),
                layout: &layout,
                entries: &e,
            })
        };
        let matrix = |m: Matrix| -> Result<&DeviceCsr, GlattError> {
            let found = match m {
                Matrix::A(l) => a.get(l),
                Matrix::P(l) => p.get(l),
                Matrix::Pt(l) => pt.get(l),
                Matrix::CoarseInverse => Some(&coarse),
                Matrix::Mass => mass.as_ref(),
            };
            found.ok_or_else(|| gpu_err(format!("V-cycle program names {m:?}, which the plan lacks")))
        };
        let spmv_dispatch = |m: &DeviceCsr, x: &wgpu::Buffer, y: &wgpu::Buffer, u: &wgpu::Buffer| Dispatch {
            pipeline: P_SPMV,
            bind_group: bind(P_SPMV, &[u, &m.row_ptr, &m.col_idx, &m.values, x, y]),
            groups: groups(m.nrows),
        };
        // `out = c0 x + c1 xprev + c2 D (b - A_level x)`: on a level in block form the block
        // kernel over the regular blocks and the row kernel over the listed rows, else the row
        // kernel over all rows.
        let smooth_dispatches = |level: usize, u: &wgpu::Buffer, bufs: [&wgpu::Buffer; 4]| {
            let [bb, xb, xpb, ob] = bufs;
            let m = &a[level];
            let mut out = Vec::new();
            if let (Some(bu), Some(bl), Some(f)) = (&block_uniforms[level], &block_lists[level], &layout.blocks[level])
            {
                let kernel = if f.tile_rows() == 2 {
                    block2_pipeline[level]
                } else {
                    P_BLOCK
                };
                out.push(Dispatch {
                    pipeline: kernel,
                    bind_group: bind(kernel, &[u, bu, bl, bb, xb, xpb, ob]),
                    groups: f.invocations().div_ceil(BLOCK_WG) as u32,
                });
                if let Some([wu, wl, wc]) = &windows[level] {
                    out.push(Dispatch {
                        pipeline: P_WINDOW,
                        bind_group: bind(P_WINDOW, &[u, wu, wl, wc, &diag[level], bb, xb, xpb, ob]),
                        groups: f.windows().len().div_ceil(BLOCK_WG) as u32,
                    });
                }
            }
            if m.nrows > 0 {
                out.push(Dispatch {
                    pipeline: P_SMOOTH,
                    bind_group: bind(
                        P_SMOOTH,
                        &[u, &m.row_ptr, &m.col_idx, &m.values, &diag[level], bb, xb, xpb, ob],
                    ),
                    groups: groups(m.nrows),
                });
            }
            out
        };
        // Transfers in block form: per list its `MgTransfer` uniform and blocks, uploaded once
        // per matrix (a W-cycle or a screened program visits a transfer more than once).
        let transfer_lists = [&layout.p, &layout.pt].map(|ms| {
            ms.iter()
                .map(|dm| {
                    let Some(t) = &dm.transfer else {
                        return Ok(Vec::new());
                    };
                    t.lists()
                        .iter()
                        .enumerate()
                        .filter(|(_, b)| !b.is_empty())
                        .map(|(list, blocks)| {
                            Ok((
                                uniform(&t.uniform_bytes(list))?,
                                storage("multigrid transfer blocks", bytemuck::cast_slice(blocks))?,
                                blocks.len().div_ceil(BLOCK_WG) as u32,
                            ))
                        })
                        .collect::<Result<Vec<_>, GlattError>>()
                })
                .collect::<Result<Vec<_>, GlattError>>()
        });
        let [tp, tpt] = transfer_lists;
        let transfer_lists = [tp?, tpt?];
        let mut uniforms = Vec::new();
        let program = ctx.scoped("multigrid bind groups", || -> Result<Vec<Dispatch>, GlattError> {
            let mut out = Vec::new();
            for op in &plan.program {
                let u = uniform(&op_params(&plan, &layout, op).bytes(real))?;
                match *op {
                    Op::Smooth {
                        level,
                        x,
                        xprev,
                        b,
                        out: o,
                        ..
                    } => {
                        let bb = buf(b);
                        let xb = x.map_or(bb, buf);
                        let xpb = xprev.map_or(xb, buf);
                        out.extend(smooth_dispatches(level, &u, [bb, xb, xpb, buf(o)]));
                    }
                    Op::Spmv { m, x, y, .. } => {
                        let lists = match m {
                            Matrix::P(l) => transfer_lists[0].get(l),
                            Matrix::Pt(l) => transfer_lists[1].get(l),
                            _ => None,
                        };
                        for (tu, tl, groups) in lists.into_iter().flatten() {
                            out.push(Dispatch {
                                pipeline: P_TRANSFER,
                                bind_group: bind(P_TRANSFER, &[&u, tu, tl, buf(x), buf(y)]),
                                groups: *groups,
                            });
                        }
                        let mm = matrix(m)?;
                        if mm.nrows > 0 {
                            out.push(spmv_dispatch(mm, buf(x), buf(y), &u));
                        }
                    }
                }
                uniforms.push(u);
            }
            Ok(out)
        })??;
        // PCG (f32: on the host, so its device vectors are placeholders of one value).
        let n0 = layout.len(&plan, 0);
        let g0 = groups(n0) as usize;
        let (pcg_len, partial_len) = if real == Real::F32 { (1, 1) } else { (n0, g0) };
        let xv = zeroed("pcg x", pcg_len)?;
        let pv = zeroed("pcg p", pcg_len)?;
        let qv = zeroed("pcg q", pcg_len)?;
        // PCG on a level 0 in block form: q = -(0 - A p) by the smoothing kernels (the f32
        // PCG runs on the host, but its placeholders are bound the same way).
        let block_q = layout.blocks[0].is_some() && plan.screened.is_none();
        // The zero right-hand side of `q = -(0 - A p)` through the smoothing kernels.
        let zv = zeroed("pcg zero", if block_q { pcg_len } else { 16 / size })?;
        let partials = [
            zeroed("pcg partials", partial_len)?,
            zeroed("pcg partials", partial_len)?,
        ];
        let staging = ctx.buffer(
            "pcg staging",
            ((2 * g0).max(n0) * size) as u64,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        )?;
        let vec_params = |c0: f64, c1: f64| MgParams {
            n: n0 as u32,
            c0,
            c1,
            ..Default::default()
        };
        let q_params = match (&plan.screened, &layout.system) {
            (Some(sc), Some(dm)) => MgParams {
                n: dm.visited(&sc.system) as u32,
                list: dm.list_offset(&sc.system),
                flags: dm.flags(),
                c0: 0.0,
                c1: 1.0,
                ..Default::default()
            },
            _ => {
                let dm = &layout.a[0];
                let a0 = &plan.ops[0];
                let block = block_q;
                MgParams {
                    n: dm.visited(a0) as u32,
                    list: dm.list_offset(a0),
                    flags: dm.flags(),
                    c0: 0.0,
                    c1: if block { 0.0 } else { 1.0 },
                    c2: if block { -1.0 } else { 0.0 },
                    ..Default::default()
                }
            }
        };
        let u_q = uniform(&q_params.bytes(real))?;
        let vec_uniform = |c0: f64, c1: f64| uniform(&vec_params(c0, c1).bytes(real));
        let u_dot = vec_uniform(0.0, 0.0)?;
        let u_x = vec_uniform(1.0, 0.0)?;
        let u_r = vec_uniform(1.0, 0.0)?;
        let u_p = vec_uniform(0.0, 1.0)?;
        let r = &vectors[0][slot_index(Slot::B)];
        let z = &vectors[0][slot_index(Slot::X)];
        let pcg = ctx.scoped("multigrid PCG bind groups", || {
            let dot = |u: &wgpu::Buffer, v: &wgpu::Buffer, part: &wgpu::Buffer| Dispatch {
                pipeline: P_DOT,
                bind_group: bind(P_DOT, &[&u_dot, u, v, part]),
                groups: g0 as u32,
            };
            let axpy = |u: &wgpu::Buffer, x: &wgpu::Buffer, y: &wgpu::Buffer| Dispatch {
                pipeline: P_AXPY,
                bind_group: bind(P_AXPY, &[u, x, y]),
                groups: g0 as u32,
            };
            let op_q = match &system {
                Some(s) => vec![spmv_dispatch(s, &pv, &qv, &u_q)],
                None if block_q => smooth_dispatches(0, &u_q, [&zv, &pv, &pv, &qv]),
                None => vec![spmv_dispatch(&a[0], &pv, &qv, &u_q)],
            };
            PcgBuffers {
                op_q,
                dot_pq: dot(&pv, &qv, &partials[0]),
                dot_rz: dot(r, z, &partials[0]),
                dot_rr: dot(r, r, &partials[1]),
                axpy_x: axpy(&u_x, &pv, &xv),
                axpy_r: axpy(&u_r, &qv, r),
                axpy_p: axpy(&u_p, z, &pv),
                x: xv.clone(),
                partials: partials.clone(),
                staging: staging.clone(),
                u_x: u_x.clone(),
                u_r: u_r.clone(),
                u_p: u_p.clone(),
            }
        })?;
        ctx.wait()?;
        // Joined after the uploads, so that a device limit is met before a factorisation error.
        let host_coarse = pending_coarse.map(PendingHostCoarse::join).transpose()?;
        let values = NumericBuffers {
            a_values: a.iter().map(|m| m.values.clone()).collect(),
            p_values: p.iter().map(|m| m.values.clone()).collect(),
            pt_values: pt.iter().map(|m| m.values.clone()).collect(),
            diag: diag.clone(),
            coarse_values: coarse.values.clone(),
            op_uniforms: uniforms.clone(),
            system_values: system.as_ref().map(|m| m.values.clone()),
            block_uniforms: block_uniforms.clone(),
            window_coefs: windows.iter().map(|w| w.as_ref().map(|w| w[2].clone())).collect(),
        };
        let mut resident = Vec::new();
        for m in a
            .into_iter()
            .chain(p)
            .chain(pt)
            .chain(std::iter::once(coarse))
            .chain(system)
            .chain(mass)
        {
            resident.extend([m.row_ptr, m.col_idx, m.values]);
        }
        resident.extend(diag);
        resident.extend(vectors.iter().flatten().cloned());
        resident.extend(uniforms);
        resident.extend(block_uniforms.into_iter().flatten());
        resident.extend(block_lists.into_iter().flatten());
        resident.extend(windows.into_iter().flatten().flatten());
        resident.extend(
            transfer_lists
                .into_iter()
                .flatten()
                .flatten()
                .flat_map(|(tu, tl, _)| [tu, tl]),
        );
        resident.extend([xv, pv, qv, zv, u_q, u_dot, u_x, u_r, u_p, staging]);
        resident.extend(partials);
        // Nothing the device holds is read from the host again once the plan dropped its host
        // copies (the CPU twin and new values refuse such a plan).
        if plan.released {
            plan.drop_uploaded();
            layout.drop_uploaded();
        }
        Ok(Self {
            ctx: ctx.clone(),
            plan,
            layout,
            pipelines,
            vectors,
            program,
            values,
            pcg,
            resident,
            real,
            precision,
            host_coarse,
            specialised_levels,
            setup_seconds: t.elapsed().as_secs_f64(),
        })
    }

    /// Whether `plan` has the structure of the uploaded plan (levels, sparsity patterns, the
    /// structure of each stencil form, op list), so that [`GpuVcycle::update`] can take it. A
    /// level that gains or loses its block form with the new values changes which stencil forms
    /// the plan has, so such a plan does not fit (upload it anew).
    pub fn fits(&self, plan: &VcyclePlan) -> bool {
        if self.plan.released || plan.released {
            return false;
        }
        let same_pattern = |a: &CsrMatrix, b: &CsrMatrix| {
            a.nrows() == b.nrows() && a.row_ptr() == b.row_ptr() && a.col_idx() == b.col_idx()
        };
        let old = &self.plan;
        // A plan with other levels visited is truncated like the uploaded one (`update`).
        let program = if plan.cycle_levels == old.cycle_levels {
            Cow::Borrowed(&plan.program)
        } else {
            Cow::Owned(plan.program_for(old.cycle_levels))
        };
        plan.ops.len() == old.ops.len()
            && plan.ops.iter().zip(&old.ops).all(|(a, b)| same_pattern(a, b))
            && plan.forms.same_structure(&old.forms)
            && plan.p.iter().zip(&old.p).all(|(a, b)| same_pattern(a, b))
            && plan.pt.iter().zip(&old.pt).all(|(a, b)| same_pattern(a, b))
            && same_pattern(&plan.coarse_inverse, &old.coarse_inverse)
            && match (&plan.screened, &old.screened) {
                (None, None) => true,
                (Some(a), Some(b)) => same_pattern(&a.system, &b.system) && a.mass.values() == b.mass.values(),
                _ => false,
            }
            && program.len() == old.program.len()
            && program.iter().zip(&old.program).all(|(a, b)| same_shape(a, b))
    }

    /// Replaces the numeric values by those of `plan` (a new alpha: level operators, transfers,
    /// diagonals, Chebyshev coefficients, coarsest inverse) without rebuilding pipelines, bind
    /// groups or index buffers. `plan` must have the structure of the current plan
    /// ([`GpuVcycle::fits`]: the same hierarchy with other values), else this is an error and
    /// nothing changes. Where the new values change a level's block form (a row that leaves or
    /// joins the interior stencil), the plan is uploaded anew instead.
    pub fn update(&mut self, plan: VcyclePlan) -> Result<(), GlattError> {
        self.plan.check_kept("GpuVcycle::update")?;
        plan.check_kept("GpuVcycle::update")?;
        if !self.fits(&plan) {
            return Err(GlattError::InvalidInput(
                "GPU multigrid update: the new hierarchy differs in structure from the uploaded one".into(),
            ));
        }
        let plan = if plan.cycle_levels == self.plan.cycle_levels {
            plan
        } else {
            plan.truncated(self.plan.cycle_levels)
        };
        let max_groups = self.ctx.device.limits().max_compute_workgroups_per_dimension as usize;
        let max_reals = (self.ctx.device.limits().max_storage_buffer_binding_size / self.real.size() as u64) as usize;
        let tile_rows = tile_rows(&self.ctx, &plan.options);
        let layout = DeviceLayout::new(
            &plan,
            Some((&self.layout, &self.plan)),
            (max_groups, max_reals, tile_rows),
        )?;
        if !layout.same_structure(&plan, &self.layout, &self.plan) {
            // A block form whose rows no longer agree (or a stencil form of a padded level):
            // other index buffers, so upload anew.
            *self = Self::with_precision(&self.ctx.clone(), plan, self.precision)?;
            return Ok(());
        }
        // Every value is converted before the first write, so an error changes nothing (at the
        // price of holding a host copy of every value buffer's new contents meanwhile).
        let real = self.real;
        let bytes = |v: &[f64], what: &str| real_bytes(v, real, what);
        let mut writes: Vec<(&wgpu::Buffer, Vec<u8>)> = Vec::new();
        for ((buf, m), dm) in self.values.a_values.iter().zip(&plan.ops).zip(&layout.a) {
            writes.push((buf, bytes(dm.values(m), "multigrid A")?));
        }
        // Transfers change only when the hierarchy re-smooths them (AMG); a grid's P stays.
        let transfers = [
            (&self.values.p_values, &plan.p, &self.plan.p, &layout.p, &self.layout.p),
            (
                &self.values.pt_values,
                &plan.pt,
                &self.plan.pt,
                &layout.pt,
                &self.layout.pt,
            ),
        ];
        for (bufs, new, old, new_dm, old_dm) in transfers {
            for (buf, ((m, o), (dm, odm))) in bufs.iter().zip(new.iter().zip(old).zip(new_dm.iter().zip(old_dm))) {
                let (values, old) = (dm.values(m), odm.values(o));
                // Kept storage (the same matrix): the same values, no comparison needed.
                if !std::ptr::eq(values, old) && values != old {
                    writes.push((buf, bytes(values, "multigrid transfer")?));
                }
            }
        }
        for ((buf, d), lv) in self.values.diag.iter().zip(&plan.inv_diag).zip(&layout.levels) {
            let d = lv
                .as_ref()
                .map_or(Cow::Borrowed(d.as_slice()), |lv| Cow::Owned(lv.embed(d)));
            writes.push((buf, bytes(&d, "multigrid D^-1")?));
        }
        for (buf, f) in self.values.block_uniforms.iter().zip(&layout.blocks) {
            if let (Some(buf), Some(f)) = (buf, f) {
                writes.push((buf, f.uniform_bytes(real)));
            }
        }
        for (l, buf) in self.values.window_coefs.iter().enumerate() {
            if let (Some(buf), Some(f), Some(level)) = (buf, &layout.blocks[l], &layout.levels[l]) {
                let c = f.window_coefficients(&plan.ops[l], level)?;
                writes.push((buf, bytes(&c, "multigrid window coefficients")?));
            }
        }
        writes.push((
            &self.values.coarse_values,
            bytes(plan.coarse_inverse.values(), "multigrid coarsest inverse")?,
        ));
        if let (Some(buf), Some(sc), Some(dm)) = (&self.values.system_values, &plan.screened, &layout.system) {
            writes.push((buf, bytes(dm.values(&sc.system), "screened Poisson system")?));
        }
        for (buf, op) in self.values.op_uniforms.iter().zip(&plan.program) {
            writes.push((buf, op_params(&plan, &layout, op).bytes(real)));
        }
        let host_coarse = self.host_coarse.as_ref().map(|h| h.refactored(&plan)).transpose()?;
        // Staged a few MB at a time, each host copy freed once written (only losing the device
        // can fail a write now).
        let staged = std::cell::Cell::new(0u64);
        for (buf, data) in writes {
            self.ctx.write_with(buf, &data, &staged)?;
        }
        self.host_coarse = host_coarse;
        self.ctx.scoped("multigrid update", || ())?;
        self.plan = plan;
        self.layout = layout;
        Ok(())
    }

    /// Where the hierarchy comes from (grid multigrid or mesh AMG).
    pub fn kind(&self) -> VcycleKind {
        self.plan.kind
    }

    /// The arithmetic: [`Precision::F64`], or [`Precision::F32Refined`] (f32 kernels, the
    /// solution refined on the host in f64); [`Precision::name`] is what statistics report.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The level whose f64 correction the host adds to the f32 V-cycle (module docs, "f32";
    /// [`VcycleOptions::host_coarse_max_rows`]), `None` in f64, for screened Poisson plans and
    /// one-level plans.
    pub fn host_coarse_level(&self) -> Option<usize> {
        self.host_coarse.as_ref().map(|h| h.level)
    }

    /// Whether the solves deflate the host's coarse level ([`VcycleOptions::deflate_f32`]: an
    /// f32 V-cycle with a host coarse level, the option on).
    pub fn is_deflated(&self) -> bool {
        self.deflation().is_some()
    }

    /// The host level the solves deflate ([`GpuVcycle::is_deflated`]).
    fn deflation(&self) -> Option<&HostCoarse> {
        self.host_coarse.as_ref().filter(|_| self.plan.options.deflate_f32)
    }

    /// The levels whose regular blocks run a kernel specialised to their stencil
    /// ([`VcycleOptions::specialise_blocks`], [`SPECIALISED_MAX_RADIUS`]).
    pub fn specialised_levels(&self) -> &[usize] {
        &self.specialised_levels
    }

    /// Per level, the rows the device smooths in regular blocks ([`crate::block`]; 0 for a level
    /// stored in the unknowns' order).
    pub fn block_rows(&self) -> Vec<usize> {
        self.layout
            .blocks
            .iter()
            .map(|f| f.as_ref().map_or(0, |f| 4 * f.blocks().len()))
            .collect()
    }

    /// Per level, the rows the device smooths in window blocks (`mg_window.wgsl`,
    /// [`crate::block::BlockForm::windows`]; 0 where it has none).
    pub fn window_rows(&self) -> Vec<usize> {
        self.layout
            .blocks
            .iter()
            .map(|f| f.as_ref().map_or(0, |f| f.window_unknowns().len()))
            .collect()
    }

    /// Per level pair `(l, l + 1)`, the rows of `P_l` and of `P_l^T` the device multiplies in
    /// regular transfer blocks ([`crate::block::TransferForm`]; 0 where it has none).
    pub fn transfer_rows(&self) -> Vec<(usize, usize)> {
        let rows = |d: &DeviceMatrix| {
            d.transfer
                .as_ref()
                .map_or(0, |t| 4 * t.lists().iter().map(|b| b.len()).sum::<usize>())
        };
        self.layout
            .p
            .iter()
            .zip(&self.layout.pt)
            .map(|(p, pt)| (rows(p), rows(pt)))
            .collect()
    }

    /// The adapter the V-cycle runs on.
    pub fn adapter_name(&self) -> &str {
        self.ctx.adapter_name()
    }

    /// The host plan (whose [`VcyclePlan::apply`] is the CPU twin of [`GpuVcycle::apply`]; in f32
    /// with a host coarse level, truncated above it: [`VcyclePlan::truncated`]).
    pub fn plan(&self) -> &VcyclePlan {
        &self.plan
    }

    /// Bytes of all device buffers (matrices, diagonals, vectors, uniforms, staging).
    pub fn device_bytes(&self) -> u64 {
        self.resident.iter().map(|b| b.size()).sum()
    }

    /// Host bytes this V-cycle holds beyond its plan ([`VcyclePlan::memory_bytes`]): the
    /// device layout's host side (the rows of padded levels outside the block forms, re-indexed,
    /// row lists, padded maps) and, in f32, the host coarse level's Cholesky factor and pattern
    /// ([`glatt_core::solver::DirectSolver::memory_bytes`]).
    pub fn host_bytes(&self) -> usize {
        self.layout.memory_bytes() + self.host_coarse.as_ref().map_or(0, |h| h.factor.memory_bytes())
    }

    /// Seconds of [`GpuVcycle::new`] (uploads, pipelines, bind groups).
    pub fn setup_seconds(&self) -> f64 {
        self.setup_seconds
    }

    fn run(&self, pass: &mut wgpu::ComputePass<'_>, d: &Dispatch) {
        pass.set_pipeline(&self.pipelines[d.pipeline]);
        pass.set_bind_group(0, &d.bind_group, &[]);
        pass.dispatch_workgroups(d.groups, 1, 1);
    }

    /// One compute pass: `dispatches` in order, with the V-cycle before `dispatches[i]` for
    /// `vcycle_before = Some(i)` (`i = len`: at the end).
    fn encode(&self, dispatches: &[&Dispatch], vcycle_before: Option<usize>) -> wgpu::CommandEncoder {
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            for i in 0..=dispatches.len() {
                if vcycle_before == Some(i) {
                    self.program.iter().for_each(|v| self.run(&mut pass, v));
                }
                if let Some(d) = dispatches.get(i) {
                    self.run(&mut pass, d);
                }
            }
        }
        enc
    }

    fn check_len(&self, v: &[f64]) -> Result<(), GlattError> {
        let n0 = self.plan.ops[0].nrows();
        if v.len() != n0 {
            return Err(GlattError::LengthMismatch {
                what: "GPU multigrid vector".into(),
                expected: n0,
                got: v.len(),
            });
        }
        Ok(())
    }

    /// `z = V(r)` on the device (uploads `r`, reads back `z`): the plan's cycle alone. In f32 with
    /// a host coarse level ([`GpuVcycle::host_coarse_level`]) that is the cycle truncated above
    /// it, a smoother without the coarse levels; [`GpuVcycle::precondition`] adds the host's
    /// coarse correction (what the solves apply).
    pub fn apply(&self, r: &[f64]) -> Result<Vec<f64>, GlattError> {
        self.apply_scaled(r, 1.0)
    }

    /// `V(s r) / s` ([`GpuVcycle::apply`] of `s r`, divided by `s`), converting and padding
    /// `r` and the result in one pass each (`s`: a power of two, so that both scalings are
    /// exact).
    fn apply_scaled(&self, r: &[f64], s: f64) -> Result<Vec<f64>, GlattError> {
        self.check_len(r)?;
        let r_buf = &self.vectors[0][slot_index(Slot::B)];
        let up = self.layout.embed0_bytes(r, s, self.real, "multigrid input")?;
        self.ctx.queue.write_buffer(r_buf, 0, &up);
        let enc = self.encode(&[], Some(0));
        let z = &self.vectors[0][slot_index(Slot::X)];
        let bytes = up.len() as u64;
        drop(up);
        let real = self.real;
        self.ctx
            .read_back_with(enc, &[(z, 0, bytes)], &self.pcg.staging, |data| {
                self.layout.extract0_bytes(data, s, real)
            })
    }

    /// The preconditioner [`GpuVcycle::solve`] applies: `V(r)` on the device in f64, or in f32
    /// the device V-cycle inside the host's f64 coarse correction (module docs, "f32").
    pub fn precondition(&self, r: &[f64]) -> Result<Vec<f64>, GlattError> {
        self.check_len(r)?;
        if self.real == Real::F64 {
            return self.apply(r);
        }
        DeviceVcycle {
            vcycle: self,
            error: std::cell::RefCell::new(None),
            deflated: false,
        }
        .hybrid(r)
    }

    /// Length of level 0's device vectors.
    fn device_len0(&self) -> usize {
        self.layout.len(&self.plan, 0)
    }

    fn write_params(&self, u: &wgpu::Buffer, c0: f64, c1: f64) {
        let p = MgParams {
            n: self.device_len0() as u32,
            c0,
            c1,
            ..Default::default()
        };
        self.ctx.queue.write_buffer(u, 0, &p.bytes(self.real));
    }

    /// Submits `enc` and sums the partials of the dots (one or two).
    fn read_dots(&self, enc: wgpu::CommandEncoder, count: usize) -> Result<Vec<f64>, GlattError> {
        let bytes = (groups(self.device_len0()) as u64) * self.real.size() as u64;
        let copies: Vec<(&wgpu::Buffer, u64, u64)> = self.pcg.partials[..count].iter().map(|b| (b, 0, bytes)).collect();
        let data = self.ctx.read_back(enc, &copies, &self.pcg.staging)?;
        Ok(data
            .chunks_exact(bytes as usize)
            .map(|c| from_real_bytes(c, self.real).iter().sum())
            .collect())
    }

    /// PCG for `A_0 x = b` from `x = 0`, preconditioned by the device V-cycle, to an f64
    /// relative residual `|b - A_0 x| / |b| <= tol` recomputed on the host from the CPU matrix.
    /// The device iterates until its recursive residual meets `tol`; if the true residual misses
    /// it (round-off drift), PCG restarts from `x` with the true residual (at most 3 restarts).
    /// Errors on a breakdown (`p . A p <= 0` or a non-finite value) and with
    /// [`GlattError::NotConverged`] after `max_iterations` in all. With an f32 V-cycle the PCG
    /// runs on the host in f64 (module docs, "f32"; [`glatt_core::solver::pcg`], whose restart
    /// and stall rules apply and whose restarts are not counted in `restarts`), the device
    /// applying the V-cycle.
    pub fn solve(&self, b: &[f64], tol: f64, max_iterations: usize) -> Result<VcycleSolve, GlattError> {
        self.solve_from(b, None, tol, max_iterations, &mut |_| true)
    }

    /// [`GpuVcycle::solve`] from the initial guess `x0` (`None`: zero; for example the previous
    /// alpha's solution), reporting each iteration to `progress` (return `false` to cancel:
    /// [`GlattError::Cancelled`]). `rule` is the tolerance (an `f64`) or a [`StopRule`] that
    /// may accept a solution at the f64 round-off floor; a restart whose true residual is not
    /// below half the previous one's stops the solve (the floor is reached).
    pub fn solve_from(
        &self,
        b: &[f64],
        x0: Option<&[f64]>,
        rule: impl Into<StopRule>,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<VcycleSolve, GlattError> {
        self.pcg(b, x0, rule.into(), max_iterations, progress, false)
    }

    /// PCG for `A_0 x = b` from zero until the device's recursive residual is at most
    /// `tol |b|` or `max_iterations` are done, with no check of the true residual and no error
    /// when the cap is reached: an inner solve of a nested preconditioner (the Schur complement
    /// one of `laplacian-natural`, [`GpuNaturalSchur`]) whose outer solve judges the result.
    /// `relative_residual` is the recursive one. Errors on a breakdown or a device failure. With
    /// an f32 V-cycle the same recurrence runs on the host in f64.
    pub fn solve_recursive(&self, b: &[f64], tol: f64, max_iterations: usize) -> Result<VcycleSolve, GlattError> {
        self.pcg(b, None, StopRule::from(tol), max_iterations, &mut |_| true, true)
    }

    fn pcg(
        &self,
        b: &[f64],
        x0: Option<&[f64]>,
        rule: StopRule,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
        recursive_only: bool,
    ) -> Result<VcycleSolve, GlattError> {
        // Data far from 1 (1e-200, 1e200): solve for `s b` with a power of two `s`, exactly, so
        // that the device's dot products neither underflow nor overflow.
        let s = glatt_core::solver::unit_scale(b);
        if s != 1.0 && b.len() == self.plan.ops[0].nrows() {
            let bs: Vec<f64> = b.iter().map(|v| v * s).collect();
            let x0s: Option<Vec<f64>> = x0.map(|x| x.iter().map(|v| v * s).collect());
            let mut out = self.pcg(&bs, x0s.as_deref(), rule, max_iterations, progress, recursive_only)?;
            glatt_core::solver::unscale(&mut out.x, s)?;
            return Ok(out);
        }
        if self.real == Real::F32 {
            return self.host_pcg(b, x0, rule, max_iterations, progress, recursive_only);
        }
        let tol = rule.tol;
        self.check_len(b)?;
        if let Some(x0) = x0 {
            self.check_len(x0)?;
        }
        let t = std::time::Instant::now();
        let n0 = b.len();
        let b_norm = glatt_core::solver::norm(b);
        let mut x = vec![0.0; n0];
        if b_norm == 0.0 {
            return Ok(VcycleSolve {
                x,
                iterations: 0,
                relative_residual: 0.0,
                restarts: 0,
                seconds: t.elapsed().as_secs_f64(),
                roundoff_floor: None,
            });
        }
        let pc = &self.pcg;
        let r_buf = &self.vectors[0][slot_index(Slot::B)];
        let a0 = self.plan.pcg_operator();
        let mut r = b.to_vec();
        if let Some(x0) = x0.filter(|v| v.iter().all(|e| e.is_finite())) {
            x.copy_from_slice(x0);
            a0.residual_into(&x, b, &mut r);
        }
        let mut iterations = 0;
        let mut restarts = 0;
        let mut last_res = f64::INFINITY;
        let read_x = || -> Result<Vec<f64>, GlattError> {
            let enc = self.ctx.device.create_command_encoder(&Default::default());
            let bytes = (self.device_len0() * self.real.size()) as u64;
            let real = self.real;
            self.ctx.read_back_with(enc, &[(&pc.x, 0, bytes)], &pc.staging, |data| {
                self.layout.extract0_bytes(data, 1.0, real)
            })
        };
        // The round-off floor's early look (as in `glatt_core::solver::pcg`); `probed`: the
        // last cycle stopped for it, so its restart is no stall.
        let mut probe = FloorProbe::new(rule);
        let mut probed = false;
        let mut looks = 0;
        loop {
            let embed = |v: &[f64], what: &str| self.layout.embed0_bytes(v, 1.0, self.real, what);
            self.ctx.queue.write_buffer(r_buf, 0, &embed(&r, "pcg residual")?);
            self.ctx.queue.write_buffer(&pc.x, 0, &embed(&x, "pcg x")?);
            // z = V(r), rz, rr; the first direction is p = 0 p + z.
            let enc = self.encode(&[&pc.dot_rz, &pc.dot_rr], Some(0));
            let d = self.read_dots(enc, 2)?;
            let (mut rz, mut rr) = (d[0], d[1]);
            self.write_params(&pc.u_p, 0.0, 1.0);
            while rr.sqrt() > tol * b_norm && iterations < max_iterations {
                // p = beta p + z, q = A p, p . q.
                let q: Vec<&Dispatch> = std::iter::once(&pc.axpy_p)
                    .chain(&pc.op_q)
                    .chain(std::iter::once(&pc.dot_pq))
                    .collect();
                let enc = self.encode(&q, None);
                let pq = self.read_dots(enc, 1)?[0];
                if !(pq > 0.0 && pq.is_finite() && rz.is_finite()) {
                    return Err(gpu_err(format!(
                        "GPU multigrid PCG broke down at iteration {iterations}: p . A p = {pq}, r . z = {rz}"
                    )));
                }
                let alpha = rz / pq;
                self.write_params(&pc.u_x, 1.0, alpha);
                self.write_params(&pc.u_r, 1.0, -alpha);
                let enc = self.encode(&[&pc.axpy_x, &pc.axpy_r, &pc.dot_rz, &pc.dot_rr], Some(2));
                let d = self.read_dots(enc, 2)?;
                iterations += 1;
                if !progress(Progress {
                    rhs: 0,
                    iterations,
                    relative_residual: d[1].sqrt() / b_norm,
                }) {
                    return Err(GlattError::Cancelled { iterations });
                }
                let beta = d[0] / rz;
                (rz, rr) = (d[0], d[1]);
                self.write_params(&pc.u_p, beta, 1.0);
                let rel = rr.sqrt() / b_norm;
                if !recursive_only && probe.estimate_due(rel) {
                    probe.record(rel, roundoff_floor(a0, &read_x()?, b));
                }
                if !recursive_only && probe.judge_due(rel) {
                    probed = true;
                    break;
                }
            }
            x = read_x()?;
            if recursive_only {
                return Ok(VcycleSolve {
                    x,
                    iterations,
                    relative_residual: rr.sqrt() / b_norm,
                    restarts: 0,
                    seconds: t.elapsed().as_secs_f64(),
                    roundoff_floor: None,
                });
            }
            a0.residual_into(&x, b, &mut r);
            let res = glatt_core::solver::norm(&r) / b_norm;
            let floor = match rule.judge(a0, &x, b, res) {
                Verdict::Met { roundoff_floor } => {
                    return Ok(VcycleSolve {
                        x,
                        iterations,
                        relative_residual: res,
                        restarts,
                        seconds: t.elapsed().as_secs_f64(),
                        roundoff_floor,
                    })
                }
                Verdict::Missed { roundoff_floor } => roundoff_floor,
            };
            // A look at the floor that missed restarts the solve, as neither a stall nor one of
            // the three restarts (the looks after the first come a decade lower each).
            let stalled = res > 0.5 * last_res && !probed;
            let capped = restarts - looks >= 3 && !probed;
            if probed {
                probe.missed();
                looks += 1;
            }
            restarts += 1;
            probed = false;
            last_res = last_res.min(res);
            if iterations >= max_iterations || capped || stalled || !res.is_finite() {
                return Err(rule.not_converged("gpu multigrid pcg", iterations, res, floor));
            }
        }
    }

    /// The f32 V-cycle's solve: PCG on the host in f64 ([`glatt_core::solver::pcg`], with
    /// `A_0` from the CPU matrix), preconditioned by the device V-cycle ([`DeviceVcycle`]).
    fn host_pcg(
        &self,
        b: &[f64],
        x0: Option<&[f64]>,
        rule: StopRule,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
        recursive_only: bool,
    ) -> Result<VcycleSolve, GlattError> {
        self.check_len(b)?;
        let t = std::time::Instant::now();
        let a0 = self.plan.pcg_operator();
        // An inner solve (recursive_only) starts from zero, as `solve_recursive` does.
        let mut x = match x0.filter(|_| !recursive_only) {
            Some(x0) => {
                self.check_len(x0)?;
                if x0.iter().all(|v| v.is_finite()) {
                    x0.to_vec()
                } else {
                    vec![0.0; b.len()]
                }
            }
            None => vec![0.0; b.len()],
        };
        let m = DeviceVcycle {
            vcycle: self,
            error: std::cell::RefCell::new(None),
            deflated: self.is_deflated(),
        };
        if recursive_only {
            // The CPU's inner recurrence (no true residual, no restarts). With the host's coarse
            // level, deflated as the outer solve below: `x = C b + y`, where PCG from zero solves
            // `A_0 y = b - A_0 C b` (a residual that restricts to zero on the host level) to the
            // same absolute target; the solution stays linear in `b`.
            let mut offset = None;
            let mut rhs = Cow::Borrowed(b);
            if let Some(hc) = self.deflation() {
                let c = hc.correction(&self.plan, b)?;
                rhs = Cow::Owned(plain_residual(a0, &c, b));
                offset = Some(c);
            }
            let norm = glatt_core::solver::norm;
            let (nb, nr) = (norm(b), norm(&rhs));
            // Where `C b` alone meets the target, no iteration (and no tolerance beyond 1).
            let (iterations, relative) = if offset.is_some() && nr <= rule.tol * nb {
                (0, if nr > 0.0 { 1.0 } else { 0.0 })
            } else {
                let tol = if nr > 0.0 { rule.tol * nb / nr } else { rule.tol };
                glatt_core::solver::pcg_recursive(a0, &mut |r, z| m.apply(r, z), &rhs, &mut x, tol, max_iterations)
            };
            if let Some(e) = m.error.borrow_mut().take() {
                return Err(e);
            }
            if let Some(c) = offset {
                x.iter_mut().zip(c).for_each(|(xi, ci)| *xi += ci);
            }
            let relative_residual = if nb > 0.0 { relative * nr / nb } else { relative };
            return Ok(VcycleSolve {
                x,
                iterations,
                relative_residual,
                restarts: 0,
                seconds: t.elapsed().as_secs_f64(),
                roundoff_floor: None,
            });
        }
        // With the host's coarse level: start from `x + C (b - A_0 x)`, whose residual restricts
        // to zero on that level, and apply the deflated product ([`DeviceVcycle::deflated`]).
        if let Some(hc) = self.deflation() {
            hc.correct(&self.plan, b, &mut x)?;
        }
        let out = glatt_core::solver::pcg(a0, &m, b, &mut x, rule, max_iterations, progress);
        if let Some(e) = m.error.borrow_mut().take() {
            return Err(e);
        }
        let info = out?;
        Ok(VcycleSolve {
            x,
            iterations: info.iterations,
            relative_residual: info.relative_residual,
            restarts: 0,
            seconds: t.elapsed().as_secs_f64(),
            roundoff_floor: info.roundoff_floor,
        })
    }
}

/// The f32 device V-cycle as a host [`Preconditioner`] (module docs, "f32"): `V(r) = V32(s r) / s`,
/// `s` a power of two that brings `r`'s largest entry into `[0.5, 1)` (exact; keeps f32 clear
/// of underflow). With the host's coarse correction `C = P A_k^-1 P^T` (f64) the application is
/// the symmetric product `x = C r`, `x += V(r - A_0 x)`, `x += C (r - A_0 x)`, or, `deflated`,
/// `x = V r`, `x += C (r - A_0 x)` ([`DeviceVcycle::deflated`]). The first error is kept (a
/// preconditioner cannot return one) and makes `z` NaN, which stops the PCG at once.
struct DeviceVcycle<'a> {
    vcycle: &'a GpuVcycle,
    error: std::cell::RefCell<Option<GlattError>>,
    /// Apply [`DeviceVcycle::deflated`] rather than [`DeviceVcycle::hybrid`].
    deflated: bool,
}

impl DeviceVcycle<'_> {
    fn device(&self, r: &[f64]) -> Result<Vec<f64>, GlattError> {
        let s = glatt_core::solver::unit_scale_within(r, 0);
        self.vcycle.apply_scaled(r, s)
    }

    fn hybrid(&self, r: &[f64]) -> Result<Vec<f64>, GlattError> {
        let Some(hc) = &self.vcycle.host_coarse else {
            return self.device(r);
        };
        let plan = &self.vcycle.plan;
        let mut x = hc.correction(plan, r)?;
        let t = plain_residual(plan.pcg_operator(), &x, r);
        for (xi, yi) in x.iter_mut().zip(self.device(&t)?) {
            *xi += yi;
        }
        hc.correct(plan, r, &mut x)?;
        Ok(x)
    }

    /// The symmetric product of [`DeviceVcycle::hybrid`] for residuals whose restriction to the
    /// host level vanishes (`P^T r = 0`, `P = P_0 ... P_(k-1)`): then `C r = 0`, the product is
    /// `x = V r`, `x += C (r - A_0 x)` (one coarse solve and one product with `A_0` less), and
    /// PCG keeps the property when it starts from such a residual.
    ///
    /// Why (`A_k = P^T A_0 P`, so `C A_0 C = C` and `P^T (I - A_0 C) = 0`): the symmetric product
    /// is `C r + (I - C A_0) V (I - A_0 C) r`, which for `C r = 0` is `z = (I - C A_0) V r`, the
    /// product here; its `A_0 z = (I - A_0 C) A_0 V r` has `P^T A_0 z = 0`, so each search
    /// direction's `P^T A_0 p = 0` and each new residual keeps `P^T r = 0`. This is the A-DEF2
    /// two-level preconditioner of Tang, Nabben, Vuik and Erlangga (2009, "Comparison of
    /// two-level preconditioners derived from deflation, domain decomposition and multigrid
    /// methods"), equal in exact arithmetic to the symmetric (balancing) one from such a start,
    /// with its rounding corrected at every application: for a residual with `C r != 0` it
    /// gives `C r + (I - C A_0) V r`. [`GpuVcycle::solve`] starts its PCG from
    /// `x_0 + C (b - A_0 x_0)`, whose residual has `P^T r = 0`.
    fn deflated(&self, r: &[f64]) -> Result<Vec<f64>, GlattError> {
        let Some(hc) = &self.vcycle.host_coarse else {
            return self.device(r);
        };
        let mut x = self.device(r)?;
        hc.correct(&self.vcycle.plan, r, &mut x)?;
        Ok(x)
    }
}

impl Preconditioner for DeviceVcycle<'_> {
    fn name(&self) -> &str {
        "device v-cycle (chebyshev, f32)"
    }

    /// Every iteration (each runs a device V-cycle).
    fn report_every(&self) -> usize {
        1
    }

    fn apply(&self, r: &[f64], z: &mut [f64]) {
        if self.error.borrow().is_some() {
            z.fill(f64::NAN);
            return;
        }
        let v = if self.deflated {
            self.deflated(r)
        } else {
            self.hybrid(r)
        };
        match v {
            Ok(v) => z.copy_from_slice(&v),
            Err(e) => {
                *self.error.borrow_mut() = Some(e);
                z.fill(f64::NAN);
            }
        }
    }
}

/// The Schur complement preconditioner of `laplacian-natural` smoothing
/// ([`glatt_core::schur::NaturalSchur`]) with its inner solves on the device: the Woodbury
/// transforms (products with `L_i`, `L_i^T` and the diagonal `C^-1`) on the host in f64, the
/// solve of `Sigma y = g` by the device's V-cycle PCG ([`GpuVcycle::solve_recursive`], the
/// V-cycle of `Sigma`'s hierarchy: [`VcyclePlan::from_multigrid`] on grids,
/// [`VcyclePlan::from_amg`] on meshes) to the same inner tolerance as the CPU's. The outer PCG
/// ([`GpuNaturalSchur::solve_each`]) runs on the host with the f64 system matrix and judges the true
/// residual.
pub struct GpuNaturalSchur<'a> {
    schur: &'a NaturalSchur,
    vcycle: &'a GpuVcycle,
    /// The first device error of an inner solve (a [`Preconditioner`] cannot return one).
    error: std::cell::RefCell<Option<GlattError>>,
}

impl<'a> GpuNaturalSchur<'a> {
    /// The name statistics report.
    pub const NAME: &'static str = "schur-complement multigrid (chebyshev, gpu)";

    /// Pairs the host parts with the device V-cycle of `schur.sigma()`; errors when the V-cycle
    /// is for another operator size.
    pub fn new(schur: &'a NaturalSchur, vcycle: &'a GpuVcycle) -> Result<Self, GlattError> {
        let n = vcycle.plan().fine_operator().nrows();
        if n != schur.sigma().nrows() {
            return Err(GlattError::LengthMismatch {
                what: "device V-cycle of the Schur complement (one unknown per interior unknown)".into(),
                expected: schur.sigma().nrows(),
                got: n,
            });
        }
        Ok(Self {
            schur,
            vcycle,
            error: std::cell::RefCell::new(None),
        })
    }

    /// [`NaturalSchur::solve_each`] preconditioned by this: the outer PCG on `a` for every
    /// right-hand side, its statistics added to `stats`; a device error in an inner solve is
    /// returned as such, an inner solve that failed ([`NaturalSchur::INNER_FAILURE`]) as the
    /// outer error with the inner figures.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_each(
        &self,
        a: &CsrMatrix,
        rhs: &[Vec<f64>],
        guesses: Option<&[Vec<f64>]>,
        rule: StopRule,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
        stats: &mut glatt_core::SolveStats,
    ) -> Result<Vec<Vec<f64>>, GlattError> {
        let out = self
            .schur
            .solve_each(self, a, rhs, guesses, rule, max_iterations, progress, stats);
        match self.error.borrow_mut().take() {
            Some(e) => Err(e),
            None => out,
        }
    }
}

impl Preconditioner for GpuNaturalSchur<'_> {
    fn name(&self) -> &str {
        Self::NAME
    }

    /// Every outer iteration (each is a whole inner solve on the device).
    fn report_every(&self) -> usize {
        1
    }

    fn apply(&self, r: &[f64], z: &mut [f64]) {
        let (tol, cap) = self.schur.inner();
        self.schur.woodbury(r, z, &mut |g, y| {
            if self.error.borrow().is_some() {
                return (0, f64::NAN);
            }
            match self.vcycle.solve_recursive(g, tol, cap) {
                Ok(s) => {
                    y.copy_from_slice(&s.x);
                    (s.iterations, s.relative_residual)
                }
                Err(e) => {
                    // A NaN residual fails the application, which stops the outer PCG at once;
                    // `solve` returns the device error.
                    *self.error.borrow_mut() = Some(e);
                    (0, f64::NAN)
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The typed stores and loads of level 0's bytes equal the little-endian bytes element by
    /// element (aligned: the typed views; one byte off: the typed copies), with and without a
    /// padded map, and an f32 overflow is an error.
    #[test]
    fn typed_scatter_and_gather_equal_the_bytewise_layout() {
        let v: Vec<f64> = (0..37).map(|i| (i as f64 - 11.5) * 0.37).collect();
        let map: Vec<u32> = (0..37).map(|i| 3 + 2 * i).collect();
        let len = 80;
        for mapped in [false, true] {
            let m = mapped.then_some(map.as_slice());
            let at = |i: usize| if mapped { map[i] as usize } else { i };
            let mut want64 = vec![0u8; len * 8];
            let mut want32 = vec![0u8; len * 4];
            for (i, &x) in v.iter().enumerate() {
                want64[at(i) * 8..at(i) * 8 + 8].copy_from_slice(&(2.0 * x).to_le_bytes());
                want32[at(i) * 4..at(i) * 4 + 4].copy_from_slice(&((2.0 * x) as f32).to_le_bytes());
            }
            for offset in [0, 1] {
                let mut buf = vec![0u8; len * 8 + 1];
                let bytes = &mut buf[offset..offset + len * 8];
                scatter(bytes, m, &v, |x| Ok(2.0 * x)).expect("f64");
                assert_eq!(bytes, &want64[..], "f64, mapped {mapped}, offset {offset}");
                let mut buf = vec![0u8; len * 4 + 1];
                let bytes = &mut buf[offset..offset + len * 4];
                scatter(bytes, m, &v, |x| Ok((2.0 * x) as f32)).expect("f32");
                assert_eq!(bytes, &want32[..], "f32, mapped {mapped}, offset {offset}");
            }
            let t: Vec<f64> = want64
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8")))
                .collect();
            let back = gather(&t, m, |x| x / 2.0);
            let want: Vec<f64> = if mapped {
                v.clone()
            } else {
                (0..len).map(|i| v.get(i).copied().unwrap_or(0.0)).collect()
            };
            assert_eq!(back, want, "mapped {mapped}");
        }
        let err = scatter(&mut [0u8; 8], None, &[1e300], |x| {
            let f = x as f32;
            if x.is_finite() && !f.is_finite() {
                return Err(beyond_f32("test", x));
            }
            Ok(f)
        });
        assert!(matches!(err, Err(GlattError::InvalidInput(m)) if m.contains("f32")));
    }
}
