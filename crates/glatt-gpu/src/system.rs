//! [`GpuSystem`]: one SPD system `A u = b` resident on the GPU, solved by Jacobi-preconditioned
//! conjugate gradients that run entirely on the device.
//!
//! Per problem, pipelines, bind groups and buffers are built once; per solve only the right-hand
//! sides go up and the solutions come down. One PCG iteration is five dispatches (direction,
//! operator with partial `p . q`, `alpha`, update with partial `r . z` and `r . r`, `beta` and the
//! convergence test); the scalars never leave the device, many iterations go into one submission,
//! and the host reads back only the small status block between submissions.
//!
//! Precision: the contract is the f64 relative residual `||b - A u|| / ||b|| <= tol`, always
//! computed on the host in f64 against the CPU operator (the assembled [`CsrMatrix`] or the stencil
//! twin [`GridOperator`]). The device iterations run in f64 ([`Precision::F64`]) or in f32 inside an
//! iterative-refinement loop ([`Precision::F32Refined`], [`Precision::F32DoubleSingle`]) that also
//! runs on the device: `r = b - A u` in f64 or emulated double-single with `u` and `b` kept in that
//! precision on the device, the f32 PCG solves `A d = r / ||r||` to a modest relative accuracy,
//! `u += ||r|| d`, repeat (see `outer.rs`); `u` comes down for the host check only.

use crate::context::GpuContext;
use crate::cpu::{GridOperator, PcgState, Stage};
use crate::layout::{Params, S_STRIDE, T_STRIDE, WG};
use crate::raster::{self, Raster};
use crate::shaders::{self, KernelSource, Real};
// The 2-norm rescaled where the squares would underflow or overflow f64 (data of 1e-200 or
// 1e200; the device only ever sees residuals scaled to unit norm).
use glatt_core::solver::{norm, StopRule, Verdict};
use glatt_core::{CsrMatrix, Energy, GlattError, GridDomain, LinearOperator, Progress, SolveStats};
use std::sync::Mutex;
use std::time::Instant;

mod outer;

/// Which arithmetic the device iterations use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// f64 where the adapter has `SHADER_F64`, otherwise f32 with f64 refinement (for the device
    /// multigrid f32 on software adapters as well: [`crate::multigrid::vcycle_precision`]).
    #[default]
    Auto,
    /// f64 kernels (an error on adapters without `SHADER_F64`).
    F64,
    /// f32 kernels inside iterative refinement with the outer residual on the device, in f64 where
    /// the adapter has `SHADER_F64` and in emulated double-single otherwise (works on every
    /// adapter). For the device multigrid ([`crate::multigrid`]): the f32 V-cycle preconditioning
    /// an f64 PCG on the host.
    F32Refined,
    /// [`Precision::F32Refined`] with the outer residual in emulated double-single even where the
    /// adapter has f64 (what adapters without `SHADER_F64` run; for tests and comparisons).
    F32DoubleSingle,
}

impl Precision {
    /// The name reported in [`SolveStats::precision`]: `f64` or `f32+refinement`.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32Refined => "f32+refinement",
            Precision::F32DoubleSingle => "f32+double-single",
            Precision::Auto => "auto",
        }
    }
}

fn gpu_err(msg: impl Into<String>) -> GlattError {
    GlattError::Gpu(msg.into())
}

/// Bytes of `v` as `real`s.
pub(crate) fn to_bytes(v: &[f64], real: Real) -> Vec<u8> {
    match real {
        Real::F64 => bytemuck::cast_slice(v).to_vec(),
        Real::F32 => {
            let f: Vec<f32> = v.iter().map(|&x| x as f32).collect();
            bytemuck::cast_slice(&f).to_vec()
        }
    }
}

/// `real`s in `bytes` as f64 (unaligned-safe).
pub(crate) fn from_bytes(bytes: &[u8], real: Real) -> Vec<f64> {
    match real {
        Real::F64 => bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect(),
        Real::F32 => bytes
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
            .collect(),
    }
}

fn words(bytes: &[u8]) -> Vec<u32> {
    bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn inverse_diagonal(d: &[f64]) -> Vec<f64> {
    d.iter()
        .map(|&x| if x > 0.0 && x.is_finite() { 1.0 / x } else { 1.0 })
        .collect()
}

/// The device layout (length `n_pad`) of the unknown vector `v`: zero-padded, or scattered to the
/// raster of a grid system.
fn device_layout(raster: Option<&Raster>, v: &[f64], n_pad: usize) -> Vec<f64> {
    let mut out = vec![0.0; n_pad];
    match raster {
        Some(g) => g.scatter(v, &mut out),
        None => {
            let k = v.len().min(n_pad);
            out[..k].copy_from_slice(&v[..k]);
        }
    }
    out
}

/// Rows of the grid swept by one invocation of the grid operator kernels.
const SWEEP: u32 = 32;
/// Workgroup size of the grid operator kernels.
const OP_WG: u32 = 64;

/// The CPU operator used for the f64 residual.
#[derive(Debug, Clone)]
enum HostOp {
    Csr(CsrMatrix),
    Grid(GridOperator),
}

impl HostOp {
    fn op(&self) -> &dyn LinearOperator {
        match self {
            HostOp::Csr(a) => a,
            HostOp::Grid(g) => g,
        }
    }
}

/// Binding numbers: 0 params, 1 x, 2 r, 3 p, 4 q, 5 inv_diag, 6 partials, 7 scalars, 8 status,
/// 9-11 operator data (CSR row_ptr / col_idx / values, or the grid code words and free mask),
/// 12 coefficients, 13 and 14 the masked `p` of grid interpolation systems (`p` itself otherwise),
/// 15 the work list of the vector kernels.
const B_CSR: &[u32] = &[0, 3, 4, 6, 8, 9, 10, 11];
const B_GRID: &[u32] = &[0, 3, 4, 6, 8, 9, 12, 13, 14];
const B_MASK: &[u32] = &[0, 3, 8, 10, 13, 15];
const B_UPDATE: &[u32] = &[0, 1, 2, 3, 4, 5, 6, 7, 8, 15];
const B_BETA: &[u32] = &[0, 6, 7, 8];
const B_DIRECTION: &[u32] = &[0, 2, 3, 5, 7, 8, 15];
const B_ALPHA: &[u32] = &[0, 6, 7, 8];

struct Kernel {
    pipeline: wgpu::ComputePipeline,
    bindings: &'static [u32],
}

/// Buffers that depend on the number of right-hand sides `m`.
struct RhsBuffers {
    m: usize,
    params: wgpu::Buffer,
    x: wgpu::Buffer,
    r: wgpu::Buffer,
    p: wgpu::Buffer,
    q: wgpu::Buffer,
    partials: wgpu::Buffer,
    scalars: wgpu::Buffer,
    status: wgpu::Buffer,
    staging_small: wgpu::Buffer,
    staging_vec: wgpu::Buffer,
    /// `p` with the fixed nodes zeroed (grid interpolation systems).
    pm: Option<wgpu::Buffer>,
    /// Bind groups of direction, operator, alpha, update, beta.
    groups: Vec<wgpu::BindGroup>,
}

/// One SPD system resident on the GPU. See the module documentation.
pub struct GpuSystem {
    ctx: GpuContext,
    real: Real,
    precision: Precision,
    n: usize,
    /// Length of one device vector: `n` rounded up to 4, or the raster length of grid systems.
    n_pad: usize,
    /// The padded raster of grid systems.
    raster: Option<Raster>,
    host: HostOp,
    rows: u32,
    cols: u32,
    flags: u32,
    /// Operator dispatch per right-hand side (x, y) and the partial sums it writes.
    op_dispatch: (u32, u32),
    op_groups: u32,
    /// Items of the vector kernels' work list (`raster::work_list`).
    vec_groups: u32,
    work: wgpu::Buffer,
    kernels: Vec<Kernel>,
    inv_diag: wgpu::Buffer,
    op_a: wgpu::Buffer,
    op_b: wgpu::Buffer,
    op_c: wgpu::Buffer,
    coef: wgpu::Buffer,
    state: Mutex<Option<RhsBuffers>>,
    setup_seconds: f64,
    /// The device refinement kernels of the f32 path (built at its first solve).
    outer: Mutex<Option<outer::Outer>>,
    /// For grid interpolation: the fixed unknowns and an unmasked operator (`c_m = 0`) for the rhs.
    fixed: Vec<usize>,
    unmasked: Option<GridOperator>,
    /// `h^2` of grid systems (0 for matrices).
    h2: f64,
}

impl std::fmt::Debug for GpuSystem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuSystem")
            .field("adapter", &self.ctx.adapter_name())
            .field("precision", &self.precision)
            .field("unknowns", &self.n)
            .finish()
    }
}

pub(crate) fn resolve_precision(ctx: &GpuContext, precision: Precision) -> Result<(Precision, Real), GlattError> {
    match precision {
        Precision::Auto if ctx.has_f64() => Ok((Precision::F64, Real::F64)),
        Precision::Auto | Precision::F32Refined => Ok((Precision::F32Refined, Real::F32)),
        Precision::F32DoubleSingle => Ok((Precision::F32DoubleSingle, Real::F32)),
        Precision::F64 if ctx.has_f64() => Ok((Precision::F64, Real::F64)),
        Precision::F64 => Err(gpu_err(format!(
            "adapter {} has no SHADER_F64; use the f32+refinement precision (--precision f32)",
            ctx.adapter_name()
        ))),
    }
}

fn split_groups(groups: u32, max_dim: u32) -> (u32, u32) {
    if groups <= max_dim {
        (groups.max(1), 1)
    } else {
        (max_dim, groups.div_ceil(max_dim))
    }
}

impl GpuSystem {
    /// The system `A u = b` for an assembled symmetric positive definite `A` (mesh energies such as
    /// `alpha Q + (1 - alpha) M`, reduced interpolation systems): CSR kernel `csr_spmv.wgsl`.
    ///
    /// Errors if `A` is not square, exceeds the device limits (the message names the sizes), or
    /// `precision` is [`Precision::F64`] on an adapter without f64.
    pub fn from_csr(ctx: &GpuContext, a: &CsrMatrix, precision: Precision) -> Result<Self, GlattError> {
        let t0 = Instant::now();
        if a.nrows() != a.ncols() {
            return Err(GlattError::InvalidInput(format!(
                "GPU system needs a square matrix, got {}x{}",
                a.nrows(),
                a.ncols()
            )));
        }
        let (precision, real) = resolve_precision(ctx, precision)?;
        let n = a.nrows();
        // The kernels index non-zeros in u32 and rows in 31 bits.
        if a.nnz() >= u32::MAX as usize {
            return Err(ctx.too_large(
                "the CSR system",
                a.nnz() as u64,
                "non-zeros",
                "the most a 32-bit index reaches",
                u64::from(u32::MAX - 1),
            ));
        }
        if n >= (u32::MAX / 2) as usize {
            return Err(ctx.too_large(
                "the CSR system",
                n as u64,
                "rows",
                "the most a 31-bit index reaches",
                u64::from(u32::MAX / 2 - 1),
            ));
        }
        let row_ptr: Vec<u32> = a.row_ptr().iter().map(|&v| v as u32).collect();
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        // Staged a few MB at a time (`GpuContext::buffer_with`).
        let staged = std::cell::Cell::new(0u64);
        let op_a = ctx.buffer_with("csr row_ptr", bytemuck::cast_slice(&row_ptr), storage, &staged)?;
        let op_b = ctx.buffer_with("csr col_idx", bytemuck::cast_slice(a.col_idx()), storage, &staged)?;
        let op_c = ctx.buffer_with("csr values", &to_bytes(a.values(), real), storage, &staged)?;
        let op_groups = (n as u32).div_ceil(WG);
        let max_dim = ctx.device.limits().max_compute_workgroups_per_dimension;
        let op_dispatch = split_groups(op_groups, max_dim);
        let kernel = shaders::CSR_SPMV;
        let mut sys = Self::build(
            ctx,
            precision,
            real,
            n,
            HostOp::Csr(a.clone()),
            (0, 0, 0),
            (op_dispatch, op_groups),
            (kernel, B_CSR),
            [op_a, op_b, op_c],
            (1.0, 0.0),
            &a.diagonal(),
            None,
        )?;
        sys.setup_seconds = t0.elapsed().as_secs_f64();
        Ok(sys)
    }

    /// Matrix-free smoothing system on a masked grid: `A = alpha Q + (1 - alpha) M`, `M = h^2 I`,
    /// `Q` the energy of Appendix A (`hessian`: `h^2 H^T H`; `laplacian`: `K^T K / h^2`;
    /// `laplacian-natural`: `K_i^T K_i / h^2`), applied by `grid_hessian.wgsl` /
    /// `grid_laplacian.wgsl` from per-strip code words and `u` only (no assembled matrix). Solve it with
    /// `b = (1 - alpha) h^2 f`.
    pub fn grid_smoothing(
        ctx: &GpuContext,
        domain: &GridDomain,
        energy: Energy,
        alpha: f64,
        precision: Precision,
    ) -> Result<Self, GlattError> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(GlattError::InvalidAlpha(alpha));
        }
        let h = domain.spacing();
        Self::grid(
            ctx,
            domain,
            energy,
            (alpha / (h * h), (1.0 - alpha) * h * h),
            &[],
            precision,
        )
    }

    /// Matrix-free interpolation system on a masked grid: minimise `u^T Q u` subject to `u_k = g_k`
    /// at the `fixed` unknowns, solved on the operator `P Q P + (I - P)` (`P` keeps the free
    /// unknowns) whose free block is `Q_ff`. Use [`GpuSystem::solve_interpolation`] with the fixed
    /// values; the problem must be well posed (see conventions.md), otherwise PCG breaks down and
    /// the solve reports [`GlattError::NotConverged`].
    pub fn grid_interpolation(
        ctx: &GpuContext,
        domain: &GridDomain,
        energy: Energy,
        fixed: &[usize],
        precision: Precision,
    ) -> Result<Self, GlattError> {
        let n = domain.num_unknowns();
        let mut flags = vec![false; n];
        for &k in fixed {
            if k >= n {
                return Err(GlattError::IndexOutOfRange {
                    what: "fixed unknown".into(),
                    index: k,
                    len: n,
                });
            }
            flags[k] = true;
        }
        let h = domain.spacing();
        let mut sys = Self::grid(ctx, domain, energy, (1.0 / (h * h), 0.0), &flags, precision)?;
        sys.fixed = fixed.to_vec();
        sys.unmasked = Some(GridOperator::new(domain, energy, 1.0 / (h * h), 0.0, &[]));
        Ok(sys)
    }

    fn grid(
        ctx: &GpuContext,
        domain: &GridDomain,
        energy: Energy,
        (c_q, c_m): (f64, f64),
        fixed: &[bool],
        precision: Precision,
    ) -> Result<Self, GlattError> {
        let t0 = Instant::now();
        let (precision, real) = resolve_precision(ctx, precision)?;
        let n = domain.num_unknowns();
        if n >= 0x7fff_ffff {
            return Err(ctx.too_large(
                "the grid",
                n as u64,
                "unknowns",
                "the most a 31-bit index reaches",
                0x7fff_fffe,
            ));
        }
        let op = GridOperator::new(domain, energy, c_q, c_m, fixed);
        let grid = Raster::new(&op);
        if grid.len() >= 0x7fff_ffff || (grid.len() / 4).div_ceil(WG as usize) >= 1 << 31 {
            return Err(ctx.too_large(
                &format!("the padded raster of the {}x{} grid", domain.rows(), domain.cols()),
                grid.len() as u64,
                "entries",
                "the most a 31-bit index reaches",
                0x7fff_fffe,
            ));
        }
        let codes = raster::codes(&op, &grid);
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let op_a = ctx.buffer("grid codes", (codes.len() * 4) as u64, storage)?;
        ctx.queue.write_buffer(&op_a, 0, bytemuck::cast_slice(&codes));
        let has_fixed = op.fixed().iter().any(|&f| f);
        let op_b = if has_fixed {
            let free = grid.free_mask(op.fixed());
            let b = ctx.buffer("free mask", (free.len() * real.size()) as u64, storage)?;
            ctx.queue.write_buffer(&b, 0, &to_bytes(&free, real));
            b
        } else {
            ctx.buffer("unused", 16, storage)?
        };
        let op_c = ctx.buffer("unused", 16, storage)?;
        let (rows, cols) = (domain.rows() as u32, domain.cols() as u32);
        let invocations = (grid.strips() / grid.strips_per_invocation()) as u64 * u64::from(rows.div_ceil(SWEEP));
        let max_dim = ctx.device.limits().max_compute_workgroups_per_dimension;
        let op_dispatch = split_groups(invocations.div_ceil(u64::from(OP_WG)) as u32, max_dim);
        if invocations >= 1 << 31 || op_dispatch.1 > max_dim {
            let limit = (u64::from(max_dim) * u64::from(max_dim) * u64::from(OP_WG)).min((1 << 31) - 1);
            return Err(ctx.too_large(
                &format!("the operator of the {rows}x{cols} grid"),
                invocations,
                "invocations",
                "max_compute_workgroups_per_dimension^2 x workgroup size (or 2^31 - 1)",
                limit,
            ));
        }
        let kernel = match energy {
            Energy::Hessian => shaders::GRID_HESSIAN,
            _ => shaders::GRID_LAPLACIAN,
        };
        let flags = u32::from(energy == Energy::LaplacianNatural);
        let diag = op.diagonal();
        let mut sys = Self::build(
            ctx,
            precision,
            real,
            n,
            HostOp::Grid(op),
            (rows, cols, flags),
            (op_dispatch, invocations as u32),
            (kernel, B_GRID),
            [op_a, op_b, op_c],
            (c_q, c_m),
            &diag,
            Some((grid, has_fixed)),
        )?;
        sys.h2 = domain.spacing() * domain.spacing();
        sys.setup_seconds = t0.elapsed().as_secs_f64();
        Ok(sys)
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        ctx: &GpuContext,
        precision: Precision,
        real: Real,
        n: usize,
        host: HostOp,
        (rows, cols, flags): (u32, u32, u32),
        (op_dispatch, op_groups): ((u32, u32), u32),
        (op_kernel, op_bindings): (KernelSource, &'static [u32]),
        [op_a, op_b, op_c]: [wgpu::Buffer; 3],
        (c_q, c_m): (f64, f64),
        diag: &[f64],
        grid: Option<(Raster, bool)>,
    ) -> Result<Self, GlattError> {
        let has_fixed = grid.as_ref().is_some_and(|g| g.1);
        let raster = grid.map(|g| g.0);
        let n_pad = raster.as_ref().map_or(n.div_ceil(4) * 4, Raster::len);
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let list = raster::work_list(raster.as_ref(), n_pad);
        let vec_groups = (list.len() / 2) as u32;
        let work = ctx.buffer("work list", (list.len() * 4).max(8) as u64, storage)?;
        ctx.queue.write_buffer(&work, 0, bytemuck::cast_slice(&list));
        let inv_diag = ctx.buffer("inverse diagonal", (n_pad * real.size()) as u64, storage)?;
        let inv = device_layout(raster.as_ref(), &inverse_diagonal(diag), n_pad);
        ctx.queue.write_buffer(&inv_diag, 0, &to_bytes(&inv, real));
        let coef = ctx.buffer("coefficients", (2 * real.size()) as u64, storage)?;
        ctx.queue.write_buffer(&coef, 0, &to_bytes(&[c_q, c_m], real));
        let fixed_constant = [("FIXED", if has_fixed { 1.0 } else { 0.0 })];
        let mut list = vec![
            (shaders::PCG_DIRECTION, B_DIRECTION, &[][..]),
            (
                op_kernel,
                op_bindings,
                if raster.is_some() { &fixed_constant[..] } else { &[][..] },
            ),
            (shaders::PCG_ALPHA, B_ALPHA, &[][..]),
            (shaders::PCG_UPDATE, B_UPDATE, &[][..]),
            (shaders::PCG_BETA, B_BETA, &[][..]),
        ];
        if has_fixed {
            list.push((shaders::GRID_MASK, B_MASK, &[][..]));
        }
        let mut kernels = Vec::new();
        for (src, bindings, constants) in list {
            kernels.push(Kernel {
                pipeline: ctx.compute_pipeline(&src, real, constants)?,
                bindings,
            });
        }
        Ok(Self {
            ctx: ctx.clone(),
            real,
            precision,
            n,
            n_pad,
            raster,
            host,
            rows,
            cols,
            flags,
            op_dispatch,
            op_groups,
            vec_groups,
            work,
            kernels,
            inv_diag,
            op_a,
            op_b,
            op_c,
            coef,
            state: Mutex::new(None),
            outer: Mutex::new(None),
            setup_seconds: 0.0,
            fixed: Vec::new(),
            unmasked: None,
            h2: 0.0,
        })
    }

    /// Number of unknowns `n`.
    pub fn unknowns(&self) -> usize {
        self.n
    }

    /// The precision the device iterations use (never [`Precision::Auto`]).
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The context the system lives on.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// The CPU operator (f64) the residuals are checked against.
    pub fn host_operator(&self) -> &dyn LinearOperator {
        self.host.op()
    }

    /// The Jacobi preconditioner `D^-1` uploaded to the device (length `n`): `1 / A_ii`, or 1
    /// where `A_ii` is not positive and finite.
    pub fn inverse_diagonal(&self) -> Vec<f64> {
        let d = match &self.host {
            HostOp::Csr(a) => a.diagonal(),
            HostOp::Grid(g) => g.diagonal(),
        };
        inverse_diagonal(&d)
    }

    /// Seconds spent building the system (uploads, pipelines).
    pub fn setup_seconds(&self) -> f64 {
        self.setup_seconds
    }

    /// Bytes the operator kernel must at least move per application and right-hand side: read `u`
    /// and write `y` (`2 n` reals) plus the operator data (the domain mask at one byte per grid
    /// node, or the CSR arrays).
    pub fn operator_min_bytes(&self) -> u64 {
        let rs = self.real.size() as u64;
        let vec = 2 * self.n as u64 * rs;
        match &self.host {
            HostOp::Grid(_) => vec + u64::from(self.rows) * u64::from(self.cols),
            HostOp::Csr(a) => vec + (a.nnz() as u64) * (4 + rs) + (a.nrows() as u64 + 1) * 4,
        }
    }

    /// For grid smoothing systems: changes `alpha`, uploading only the two coefficients and the
    /// Jacobi diagonal. Errors on other systems or `alpha` outside (0, 1).
    pub fn update_alpha(&mut self, alpha: f64) -> Result<(), GlattError> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(GlattError::InvalidAlpha(alpha));
        }
        let HostOp::Grid(op) = &mut self.host else {
            return Err(GlattError::InvalidInput(
                "update_alpha applies to grid smoothing systems; use update_values for matrices".into(),
            ));
        };
        if self.unmasked.is_some() {
            return Err(GlattError::InvalidInput("interpolation systems have no alpha".into()));
        }
        let (c_q, c_m) = (alpha / self.h2, (1.0 - alpha) * self.h2);
        op.set_coefficients(c_q, c_m);
        let inv = device_layout(self.raster.as_ref(), &inverse_diagonal(&op.diagonal()), self.n_pad);
        self.ctx
            .queue
            .write_buffer(&self.coef, 0, &to_bytes(&[c_q, c_m], self.real));
        self.ctx
            .queue
            .write_buffer(&self.inv_diag, 0, &to_bytes(&inv, self.real));
        self.refresh_outer();
        Ok(())
    }
}

/// The round-off floor of the right-hand side with the largest residual `rel`, if that residual
/// lies at it (the note of [`GlattError::NotConverged`]).
fn worst_floor(op: &dyn LinearOperator, u: &[Vec<f64>], rhs: &[Vec<f64>], rel: &[f64]) -> Option<f64> {
    let j = (0..rel.len()).max_by(|&i, &k| rel[i].total_cmp(&rel[k]))?;
    // The strict rule's verdict on a missed residual carries the floor it lies at, if any.
    match StopRule::from(0.0).judge(op, u.get(j)?, rhs.get(j)?, rel[j]) {
        Verdict::Missed { roundoff_floor } => roundoff_floor,
        Verdict::Met { .. } => None,
    }
}

/// With [`StopRule::accept_roundoff`]: whether `rule` accepts every right-hand side's `u_j`, whose
/// relative residual is `rel[j]`, at its tolerance or its f64 round-off floor; the floors of
/// the accepted ones are noted in `stats`. Always `false` for a strict rule (its tolerance alone
/// is checked by the callers, without the floor's matrix product).
fn accepted_at_floor(
    rule: &StopRule,
    op: &dyn LinearOperator,
    u: &[Vec<f64>],
    rhs: &[Vec<f64>],
    rel: &[f64],
    stats: &mut SolveStats,
) -> bool {
    if !rule.accept_roundoff {
        return false;
    }
    let mut floors = Vec::with_capacity(rel.len());
    for j in 0..rel.len() {
        match rule.judge(op, &u[j], &rhs[j], rel[j]) {
            Verdict::Met { roundoff_floor } => floors.push(roundoff_floor),
            Verdict::Missed { .. } => return false,
        }
    }
    floors.into_iter().for_each(|f| stats.note_roundoff(f));
    true
}

/// Per right-hand side scalars and status words read back from the device.
type SmallState = (Vec<[f64; 8]>, Vec<[u32; 4]>);
/// Progress hook of the inner solve: (right-hand sides, iterations, residual-norm estimates).
type ReportFn<'a> = dyn FnMut(usize, &[usize], &[f64]) -> bool + 'a;

/// The outcome of the device iterations of one refinement step.
struct InnerOutcome {
    iterations: Vec<usize>,
    breakdown: Vec<bool>,
}

impl GpuSystem {
    /// For matrix systems: new values on the same sparsity pattern (e.g. a new alpha in
    /// `alpha Q + (1 - alpha) M`); uploads only the values and the Jacobi diagonal.
    pub fn update_values(&mut self, a: &CsrMatrix) -> Result<(), GlattError> {
        let HostOp::Csr(old) = &mut self.host else {
            return Err(GlattError::InvalidInput(
                "update_values applies to matrix systems; use update_alpha for grids".into(),
            ));
        };
        if old.nrows() != a.nrows() || old.row_ptr() != a.row_ptr() || old.col_idx() != a.col_idx() {
            return Err(GlattError::InvalidInput(
                "update_values needs the sparsity pattern the system was built with".into(),
            ));
        }
        *old = a.clone();
        let inv = device_layout(None, &inverse_diagonal(&a.diagonal()), self.n_pad);
        self.ctx
            .queue
            .write_buffer(&self.op_c, 0, &to_bytes(a.values(), self.real));
        self.ctx
            .queue
            .write_buffer(&self.inv_diag, 0, &to_bytes(&inv, self.real));
        self.refresh_outer();
        Ok(())
    }

    fn partial_stride(&self) -> u32 {
        self.op_groups.max(2 * self.vec_groups).max(1)
    }

    fn make_buffers(&self, m: usize) -> Result<RhsBuffers, GlattError> {
        let ctx = &self.ctx;
        let rs = self.real.size() as u64;
        let max_dim = ctx.device.limits().max_compute_workgroups_per_dimension;
        if m as u64 > u64::from(max_dim) {
            return Err(ctx.too_large(
                "a solve of several right-hand sides",
                m as u64,
                "right-hand sides",
                "max_compute_workgroups_per_dimension",
                u64::from(max_dim),
            ));
        }
        let vec_bytes = (m * self.n_pad) as u64 * rs;
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC;
        let stride = u64::from(self.partial_stride());
        let small = (m * S_STRIDE) as u64 * rs + (m * T_STRIDE * 4) as u64;
        let params = ctx.buffer(
            "params",
            std::mem::size_of::<Params>() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        )?;
        let p = Params {
            n: self.n as u32,
            n_pad: self.n_pad as u32,
            nrhs: m as u32,
            rows: self.rows,
            cols: self.cols,
            flags: self.flags,
            op_groups: self.op_groups,
            vec_groups: self.vec_groups,
            partial_stride: stride as u32,
            stride4: self.raster.as_ref().map_or(0, |g| g.stride4() as u32),
            strips: self.raster.as_ref().map_or(0, |g| g.strips() as u32),
            sweep: SWEEP,
        };
        ctx.queue.write_buffer(&params, 0, bytemuck::bytes_of(&p));
        let b = RhsBuffers {
            m,
            params,
            x: ctx.buffer("x", vec_bytes, storage)?,
            r: ctx.buffer("r", vec_bytes, storage)?,
            p: ctx.buffer("p", vec_bytes, storage)?,
            q: ctx.buffer("q", vec_bytes, storage)?,
            partials: ctx.buffer("partial sums", m as u64 * stride * rs, storage)?,
            scalars: ctx.buffer("scalars", (m * S_STRIDE) as u64 * rs, storage)?,
            status: ctx.buffer("status", (m * T_STRIDE * 4) as u64, storage)?,
            staging_small: ctx.buffer(
                "status readback",
                small,
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            )?,
            staging_vec: ctx.buffer(
                "vector readback",
                vec_bytes.max(small),
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            )?,
            pm: if self.kernels.len() > 5 {
                Some(ctx.buffer("masked p", vec_bytes, storage)?)
            } else {
                None
            },
            groups: Vec::new(),
        };
        let mut groups = Vec::new();
        for k in &self.kernels {
            let entries: Vec<wgpu::BindGroupEntry> = k
                .bindings
                .iter()
                .map(|&binding| {
                    let buf = match binding {
                        0 => &b.params,
                        1 => &b.x,
                        2 => &b.r,
                        3 => &b.p,
                        4 => &b.q,
                        5 => &self.inv_diag,
                        6 => &b.partials,
                        7 => &b.scalars,
                        8 => &b.status,
                        9 => &self.op_a,
                        10 => &self.op_b,
                        11 => &self.op_c,
                        13 | 14 => b.pm.as_ref().unwrap_or(&b.p),
                        15 => &self.work,
                        _ => &self.coef,
                    };
                    wgpu::BindGroupEntry {
                        binding,
                        resource: buf.as_entire_binding(),
                    }
                })
                .collect();
            let layout = k.pipeline.get_bind_group_layout(0);
            groups.push(ctx.scoped("creating bind groups", || {
                ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: None,
                    layout: &layout,
                    entries: &entries,
                })
            })?);
        }
        Ok(RhsBuffers { groups, ..b })
    }

    /// Runs `f` on the buffers for `m` right-hand sides, (re)building them only when `m` changes.
    fn with_buffers<T>(&self, m: usize, f: impl FnOnce(&RhsBuffers) -> Result<T, GlattError>) -> Result<T, GlattError> {
        let mut guard = self
            .state
            .lock()
            .map_err(|_| gpu_err("GPU system state lock poisoned"))?;
        if guard.as_ref().is_none_or(|b| b.m != m) {
            *guard = None;
            *guard = Some(self.make_buffers(m)?);
        }
        match guard.as_ref() {
            Some(b) => f(b),
            None => Err(gpu_err("GPU buffers missing")),
        }
    }

    fn dispatch(&self, pass: &mut wgpu::ComputePass<'_>, b: &RhsBuffers, stage: Stage) {
        if stage == Stage::Operator && self.kernels.len() > 5 {
            let (x, y) = self.vec_dispatch();
            pass.set_pipeline(&self.kernels[5].pipeline);
            pass.set_bind_group(0, &b.groups[5], &[]);
            pass.dispatch_workgroups(x, y, b.m as u32);
        }
        let (k, (x, y)) = match stage {
            Stage::Direction => (0, self.vec_dispatch()),
            Stage::Operator => (1, self.op_dispatch),
            Stage::Alpha => (2, (1, 1)),
            Stage::Update => (3, self.vec_dispatch()),
            Stage::Beta => (4, (1, 1)),
        };
        pass.set_pipeline(&self.kernels[k].pipeline);
        pass.set_bind_group(0, &b.groups[k], &[]);
        pass.dispatch_workgroups(x, y, b.m as u32);
    }

    fn vec_dispatch(&self) -> (u32, u32) {
        split_groups(
            self.vec_groups.div_ceil(WG),
            self.ctx.device.limits().max_compute_workgroups_per_dimension,
        )
    }

    fn encode(&self, b: &RhsBuffers, stages: &[Stage], repeat: usize) -> wgpu::CommandEncoder {
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("pcg") });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("pcg"),
                timestamp_writes: None,
            });
            for _ in 0..repeat {
                for &s in stages {
                    self.dispatch(&mut pass, b, s);
                }
            }
        }
        enc
    }

    fn pad_vectors(&self, v: &[Vec<f64>]) -> Vec<f64> {
        let mut out = Vec::with_capacity(v.len() * self.n_pad);
        for vj in v {
            out.extend(device_layout(
                self.raster.as_ref(),
                &vj[..vj.len().min(self.n)],
                self.n_pad,
            ));
        }
        out
    }

    fn unpad(&self, flat: &[f64], m: usize) -> Vec<Vec<f64>> {
        (0..m)
            .map(|j| {
                let v = &flat[j * self.n_pad..(j + 1) * self.n_pad];
                match &self.raster {
                    Some(g) => g.gather(v),
                    None => v[..self.n].to_vec(),
                }
            })
            .collect()
    }

    fn write_small(&self, b: &RhsBuffers, scalars: &[[f64; 8]], status: &[[u32; 4]]) {
        let sc: Vec<f64> = scalars.iter().flatten().copied().collect();
        let st: Vec<u32> = status.iter().flatten().copied().collect();
        self.ctx.queue.write_buffer(&b.scalars, 0, &to_bytes(&sc, self.real));
        self.ctx.queue.write_buffer(&b.status, 0, bytemuck::cast_slice(&st));
    }

    fn read_small(&self, b: &RhsBuffers, enc: wgpu::CommandEncoder) -> Result<SmallState, GlattError> {
        let rs = self.real.size() as u64;
        let sb = (b.m * S_STRIDE) as u64 * rs;
        let tb = (b.m * T_STRIDE * 4) as u64;
        let bytes = self
            .ctx
            .read_back(enc, &[(&b.scalars, 0, sb), (&b.status, 0, tb)], &b.staging_small)?;
        let sc = from_bytes(&bytes[..sb as usize], self.real);
        let st = words(&bytes[sb as usize..]);
        let scalars = sc
            .chunks_exact(S_STRIDE)
            .map(|c| std::array::from_fn(|i| c[i]))
            .collect();
        let status = st
            .chunks_exact(T_STRIDE)
            .map(|c| std::array::from_fn(|i| c[i]))
            .collect();
        Ok((scalars, status))
    }

    fn read_vectors(&self, b: &RhsBuffers, src: &wgpu::Buffer) -> Result<Vec<Vec<f64>>, GlattError> {
        let enc = self.ctx.device.create_command_encoder(&Default::default());
        let bytes = (b.m * self.n_pad * self.real.size()) as u64;
        let data = self.ctx.read_back(enc, &[(src, 0, bytes)], &b.staging_vec)?;
        Ok(self.unpad(&from_bytes(&data, self.real), b.m))
    }

    fn check_rhs(&self, v: &[Vec<f64>], what: &str) -> Result<(), GlattError> {
        for vj in v {
            if vj.len() != self.n {
                return Err(GlattError::LengthMismatch {
                    what: what.into(),
                    expected: self.n,
                    got: vj.len(),
                });
            }
            if let Some((i, &x)) = vj.iter().enumerate().find(|(_, x)| !x.is_finite()) {
                return Err(GlattError::NonFinite {
                    what: what.into(),
                    index: i,
                    value: x,
                });
            }
        }
        Ok(())
    }

    /// `y = A x` for each vector of `x` on the device (the operator kernel alone), in the
    /// system's precision.
    pub fn apply(&self, x: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, GlattError> {
        self.check_rhs(x, "operator input")?;
        if x.is_empty() || self.n == 0 {
            return Ok(vec![vec![0.0; self.n]; x.len()]);
        }
        let m = x.len();
        let mut s = PcgState {
            x: vec![vec![0.0; self.n]; m],
            r: vec![vec![0.0; self.n]; m],
            p: x.to_vec(),
            q: vec![vec![0.0; self.n]; m],
            scalars: vec![[0.0; 8]; m],
            status: vec![[1, 0, 0, 0]; m],
        };
        self.run_stages(&mut s, &[Stage::Operator])?;
        Ok(s.q)
    }

    /// Uploads `state`, runs the kernels of `stages` once each in order on the device, and
    /// downloads the state again: the hook the kernel tests use to compare every kernel with its
    /// CPU twin ([`crate::cpu::run_stage`]). Vectors must have length `n`.
    pub fn run_stages(&self, state: &mut PcgState, stages: &[Stage]) -> Result<(), GlattError> {
        let m = state.x.len();
        for v in [&state.x, &state.r, &state.p, &state.q] {
            if v.len() != m {
                return Err(GlattError::InvalidInput("PCG state vectors disagree in count".into()));
            }
            self.check_rhs(v, "PCG state vector")?;
        }
        if state.scalars.len() != m || state.status.len() != m {
            return Err(GlattError::InvalidInput("PCG state scalars disagree in count".into()));
        }
        if m == 0 || self.n == 0 {
            for s in stages {
                crate::cpu::run_stage(self.host.op(), &[], state, *s);
            }
            return Ok(());
        }
        self.with_buffers(m, |b| {
            let q = &self.ctx.queue;
            q.write_buffer(&b.x, 0, &to_bytes(&self.pad_vectors(&state.x), self.real));
            q.write_buffer(&b.r, 0, &to_bytes(&self.pad_vectors(&state.r), self.real));
            q.write_buffer(&b.p, 0, &to_bytes(&self.pad_vectors(&state.p), self.real));
            q.write_buffer(&b.q, 0, &to_bytes(&self.pad_vectors(&state.q), self.real));
            self.write_small(b, &state.scalars, &state.status);
            let enc = self.encode(b, stages, 1);
            let (sc, st) = self.read_small(b, enc)?;
            state.scalars = sc;
            state.status = st;
            state.x = self.read_vectors(b, &b.x)?;
            state.r = self.read_vectors(b, &b.r)?;
            state.p = self.read_vectors(b, &b.p)?;
            state.q = self.read_vectors(b, &b.q)?;
            Ok(())
        })
    }

    /// Device PCG on `A d = r` for the right-hand sides in `b` (already uploaded to `r`), from
    /// `d = 0`, until `||r_j|| <= eta_j ||r_j(0)||` or `budget[j]` iterations.
    #[allow(clippy::too_many_arguments)]
    fn inner_solve(
        &self,
        b: &RhsBuffers,
        targets: &[f64],
        active: &[bool],
        budget: usize,
        report: &mut ReportFn<'_>,
    ) -> Result<InnerOutcome, GlattError> {
        let m = b.m;
        let scalars: Vec<[f64; 8]> = targets
            .iter()
            .map(|&t| [0.0, 0.0, 0.0, 0.0, t, 0.0, 0.0, 0.0])
            .collect();
        let status: Vec<[u32; 4]> = active.iter().map(|&a| [u32::from(a), 0, 0, 0]).collect();
        self.write_small(b, &scalars, &status);
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        enc.clear_buffer(&b.x, 0, None);
        enc.clear_buffer(&b.p, 0, None);
        self.ctx
            .scoped("submitting PCG start", || self.ctx.queue.submit(Some(enc.finish())))?;
        let start = self.encode(b, &[Stage::Update, Stage::Beta], 1);
        let (_, mut st) = self.read_small(b, start)?;
        let mut done = 0usize;
        let mut chunk = 16usize;
        let iteration = [
            Stage::Direction,
            Stage::Operator,
            Stage::Alpha,
            Stage::Update,
            Stage::Beta,
        ];
        while st.iter().any(|s| s[0] != 0) && done < budget {
            let k = chunk.min(budget - done);
            let enc = self.encode(b, &iteration, k);
            let (sc, st_now) = self.read_small(b, enc)?;
            st = st_now;
            done += k;
            chunk = (chunk * 2).min(512);
            let its: Vec<usize> = st.iter().map(|s| s[1] as usize).collect();
            let rr: Vec<f64> = sc.iter().map(|s| s[3].max(0.0).sqrt()).collect();
            if !report(m, &its, &rr) {
                return Err(GlattError::Cancelled {
                    iterations: its.iter().sum(),
                });
            }
        }
        Ok(InnerOutcome {
            iterations: st.iter().map(|s| s[1] as usize).collect(),
            breakdown: st.iter().map(|s| s[2] != 0).collect(),
        })
    }

    /// Solves `A u_j = b_j` for every right-hand side `b_j` together on the device.
    ///
    /// Converged only when every f64 relative residual `||b_j - A u_j|| / ||b_j|| <= tol`, computed
    /// on the host in f64 against the CPU operator (`rule`: the tolerance, or a [`StopRule`] that
    /// also accepts a residual at the f64 round-off floor, noted as `roundoff_floor` in the
    /// statistics). `max_iterations` caps the device PCG
    /// iterations per right-hand side (summed over refinement steps). `progress` is called after
    /// every submission with the residual estimate of each right-hand side; returning `false`
    /// cancels ([`GlattError::Cancelled`]). Statistics: backend `gpu`, the adapter name, precision
    /// `f64` or `f32+refinement`, solver `pcg`, preconditioner `jacobi`, iterations summed over the
    /// right-hand sides, the largest relative residual.
    ///
    /// Errors: [`GlattError::NotConverged`] with the figures, [`GlattError::Gpu`] for device
    /// failures, input errors for wrong lengths or non-finite values.
    pub fn solve(
        &self,
        rhs: &[Vec<f64>],
        rule: impl Into<StopRule>,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<(Vec<Vec<f64>>, SolveStats), GlattError> {
        let rule: StopRule = rule.into();
        let tol = rule.tol;
        let t0 = Instant::now();
        if !(tol > 0.0 && tol.is_finite()) {
            return Err(GlattError::InvalidTolerance(tol));
        }
        self.check_rhs(rhs, "right-hand side")?;
        // Data far from 1 (1e-200, 1e200; for the f32 kernels, whose double-single residuals
        // lose their low words below 2^-126, already beyond 2^+-20): solve for `s_j b_j` with
        // powers of two `s_j`, exactly, and scale the solutions back.
        let window = if self.real == Real::F32 { 20 } else { 100 };
        let scales: Vec<f64> = rhs
            .iter()
            .map(|b| glatt_core::solver::unit_scale_within(b, window))
            .collect();
        if scales.iter().any(|&s| s != 1.0) {
            let scaled: Vec<Vec<f64>> = rhs
                .iter()
                .zip(&scales)
                .map(|(b, s)| b.iter().map(|v| v * s).collect())
                .collect();
            let (mut u, stats) = self.solve(&scaled, rule, max_iterations, progress)?;
            for (uj, &s) in u.iter_mut().zip(&scales) {
                glatt_core::solver::unscale(uj, s)?;
            }
            return Ok((u, stats));
        }
        let m = rhs.len();
        let mut stats = SolveStats {
            backend: "gpu".into(),
            adapter: Some(self.ctx.adapter_name().to_string()),
            precision: self.precision.name().into(),
            setup_seconds: self.setup_seconds,
            ..SolveStats::cpu("pcg", "jacobi", self.n)
        };
        let mut u = vec![vec![0.0; self.n]; m];
        if m == 0 || self.n == 0 {
            return Ok((u, stats));
        }
        if self.real == Real::F32 {
            let u = self.solve_outer(rhs, rule, max_iterations, progress, &mut stats, t0)?;
            stats.solve_seconds = t0.elapsed().as_secs_f64();
            return Ok((u, stats));
        }
        let nb: Vec<f64> = rhs.iter().map(|b| norm(b)).collect();
        let mut its = vec![0usize; m];
        let op = self.host.op();
        // Inner relative accuracy asked of an f32 solve: beyond ~1e-4 f32 round-off dominates.
        let eta_floor = match self.real {
            Real::F64 => 1e-15,
            Real::F32 => 1e-4,
        };
        let mut outer = 0usize;
        let mut last_rel = vec![f64::INFINITY; m];
        let mut stalled = 0usize;
        self.with_buffers(m, |b| loop {
            // f64 residual on the host.
            let mut r = vec![vec![0.0; self.n]; m];
            let mut rel = vec![0.0; m];
            let mut rn = vec![0.0; m];
            for j in 0..m {
                op.residual_into(&u[j], &rhs[j], &mut r[j]);
                rn[j] = norm(&r[j]);
                rel[j] = if nb[j] > 0.0 { rn[j] / nb[j] } else { rn[j] };
            }
            let worst = rel.iter().copied().fold(0.0, f64::max);
            stats.relative_residual = worst;
            stats.iterations = its.iter().sum();
            stats.solve_seconds = t0.elapsed().as_secs_f64();
            if worst <= tol || accepted_at_floor(&rule, op, &u, rhs, &rel, &mut stats) {
                return Ok(());
            }
            let improved = rel.iter().zip(&last_rel).any(|(a, b)| *a > tol && *a < 0.5 * b);
            stalled = if improved { 0 } else { stalled + 1 };
            let budget = (0..m)
                .filter(|&j| rel[j] > tol)
                .map(|j| max_iterations.saturating_sub(its[j]))
                .min()
                .unwrap_or(0);
            if budget == 0 || stalled >= 3 || outer >= 100 || !worst.is_finite() {
                return Err(GlattError::NotConverged {
                    solver: format!("gpu pcg (jacobi, {})", self.precision.name()),
                    iterations: stats.iterations,
                    relative_residual: worst,
                    tol,
                    roundoff_floor: worst_floor(op, &u, rhs, &rel),
                });
            }
            last_rel = rel.clone();
            outer += 1;
            let active: Vec<bool> = rel.iter().map(|&x| x > tol).collect();
            let scale: Vec<f64> = rn.iter().map(|&x| if x > 0.0 { 1.0 / x } else { 1.0 }).collect();
            let targets: Vec<f64> = (0..m)
                .map(|j| {
                    let eta = (0.5 * tol * nb[j] * scale[j]).max(eta_floor);
                    eta * eta
                })
                .collect();
            let mut scaled = r;
            for j in 0..m {
                if active[j] {
                    scaled[j].iter_mut().for_each(|v| *v *= scale[j]);
                } else {
                    scaled[j].iter_mut().for_each(|v| *v = 0.0);
                }
            }
            self.ctx
                .queue
                .write_buffer(&b.r, 0, &to_bytes(&self.pad_vectors(&scaled), self.real));
            let base = its.clone();
            let outcome = self.inner_solve(b, &targets, &active, budget, &mut |_, inner, rr| {
                (0..m).all(|j| {
                    progress(Progress {
                        rhs: j,
                        iterations: base[j] + inner[j],
                        relative_residual: if nb[j] > 0.0 { rr[j] * rn[j] / nb[j] } else { 0.0 },
                    })
                })
            })?;
            let d = self.read_vectors(b, &b.x)?;
            for j in 0..m {
                if active[j] {
                    its[j] += outcome.iterations[j];
                    for (ui, di) in u[j].iter_mut().zip(&d[j]) {
                        *ui += di * rn[j];
                    }
                }
            }
            if outcome.breakdown.iter().any(|&x| x) && outcome.iterations.iter().all(|&k| k == 0) {
                stalled = 3;
            }
        })?;
        stats.solve_seconds = t0.elapsed().as_secs_f64();
        Ok((u, stats))
    }

    /// Solves a grid interpolation system (see [`GpuSystem::grid_interpolation`]): `values[j]`
    /// holds `g` at the fixed unknowns (in the order they were given), the result is the full `u_j`
    /// with `u_k = g_k` at fixed nodes and `Q_ff u_f = -Q_fk g` on the free ones. The system solved
    /// is `(P Q P + I - P) u = b` with `b = g` at fixed and `-(Q g)` at free nodes.
    pub fn solve_interpolation(
        &self,
        values: &[Vec<f64>],
        rule: impl Into<StopRule>,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> Result<(Vec<Vec<f64>>, SolveStats), GlattError> {
        let Some(q) = &self.unmasked else {
            return Err(GlattError::InvalidInput("not a grid interpolation system".into()));
        };
        let mut rhs = Vec::with_capacity(values.len());
        for g in values {
            if g.len() != self.fixed.len() {
                return Err(GlattError::LengthMismatch {
                    what: "fixed values".into(),
                    expected: self.fixed.len(),
                    got: g.len(),
                });
            }
            let mut ext = vec![0.0; self.n];
            for (&k, &v) in self.fixed.iter().zip(g) {
                ext[k] = v;
            }
            let mut qg = vec![0.0; self.n];
            q.apply(&ext, &mut qg);
            let mut b: Vec<f64> = qg.iter().map(|v| -v).collect();
            for &k in &self.fixed {
                b[k] = ext[k];
            }
            rhs.push(b);
        }
        let (mut u, stats) = self.solve(&rhs, rule, max_iterations, progress)?;
        // Fixed rows are the identity: set them exactly (the f32 path reaches them to ~1e-9 only).
        for (uj, g) in u.iter_mut().zip(values) {
            for (&k, &v) in self.fixed.iter().zip(g) {
                uj[k] = v;
            }
        }
        Ok((u, stats))
    }

    /// Benchmark helper: seconds per operator application on `m` right-hand sides, averaged over
    /// `reps` dispatches in one submission (after one warm-up submission).
    pub fn time_operator(&self, m: usize, reps: usize) -> Result<f64, GlattError> {
        let m = m.max(1);
        self.with_buffers(m, |b| {
            self.write_small(b, &vec![[0.0; 8]; m], &vec![[1, 0, 0, 0]; m]);
            let ones = vec![vec![1.0; self.n]; m];
            self.ctx
                .queue
                .write_buffer(&b.p, 0, &to_bytes(&self.pad_vectors(&ones), self.real));
            let warm = self.encode(b, &[Stage::Operator], 1);
            self.ctx
                .scoped("operator warm-up", || self.ctx.queue.submit(Some(warm.finish())))?;
            self.ctx.wait()?;
            let enc = self.encode(b, &[Stage::Operator], reps.max(1));
            let t = Instant::now();
            self.ctx
                .scoped("operator timing", || self.ctx.queue.submit(Some(enc.finish())))?;
            self.ctx.wait()?;
            Ok(t.elapsed().as_secs_f64() / reps.max(1) as f64)
        })
    }

    /// Benchmark helper: seconds per PCG iteration (all five kernels) for one right-hand side of
    /// ones, timing `iterations` iterations in one submission with the stopping test disabled.
    pub fn time_iterations(&self, iterations: usize) -> Result<f64, GlattError> {
        self.with_buffers(1, |b| {
            let ones = vec![vec![1.0 / (self.n.max(1) as f64).sqrt(); self.n]];
            self.ctx
                .queue
                .write_buffer(&b.r, 0, &to_bytes(&self.pad_vectors(&ones), self.real));
            self.write_small(b, &[[0.0; 8]], &[[1, 0, 0, 0]]);
            let mut enc = self.ctx.device.create_command_encoder(&Default::default());
            enc.clear_buffer(&b.x, 0, None);
            enc.clear_buffer(&b.p, 0, None);
            self.ctx
                .scoped("iteration warm-up", || self.ctx.queue.submit(Some(enc.finish())))?;
            let start = self.encode(b, &[Stage::Update, Stage::Beta], 1);
            self.read_small(b, start)?;
            let iteration = [
                Stage::Direction,
                Stage::Operator,
                Stage::Alpha,
                Stage::Update,
                Stage::Beta,
            ];
            let enc = self.encode(b, &iteration, iterations.max(1));
            let t = Instant::now();
            let (_, st) = self.read_small(b, enc)?;
            let dt = t.elapsed().as_secs_f64();
            let done = st[0][1] as usize;
            if done == 0 {
                return Err(gpu_err("timing run performed no iteration"));
            }
            Ok(dt / iterations.max(1) as f64)
        })
    }
}
