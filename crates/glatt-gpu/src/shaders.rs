//! The WGSL sources (`shaders/`, one kernel per file, entry point `main`) and their composition.
//!
//! Kernels are written against the type aliases `real`, `real2`, `real4` and pull shared snippets
//! from `shaders/shared/` with `// #import NAME` lines. [`compose`] prepends the precision prelude
//! (`real_f64.wgsl` or `real_f32.wgsl`) and replaces each import by the snippet, so the same file
//! gives the f64 and the f32 kernel. The naga test validates every kernel in both precisions.

/// Arithmetic precision of the compiled kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Real {
    /// `real = f64` (needs `Features::SHADER_F64`).
    F64,
    /// `real = f32`.
    F32,
}

impl Real {
    /// Bytes per scalar.
    pub fn size(self) -> usize {
        match self {
            Real::F64 => 8,
            Real::F32 => 4,
        }
    }
}

/// A kernel source file: its name (file stem) and text.
#[derive(Debug, Clone, Copy)]
pub struct KernelSource {
    /// File stem, e.g. `grid_hessian`.
    pub name: &'static str,
    /// The WGSL text as stored in `shaders/NAME.wgsl`.
    pub text: &'static str,
    /// Whether the kernel uses the `real` aliases (compiled once per precision).
    pub generic: bool,
}

macro_rules! kernel {
    ($name:literal, $generic:expr) => {
        KernelSource {
            name: $name,
            text: include_str!(concat!("../../../shaders/", $name, ".wgsl")),
            generic: $generic,
        }
    };
}

/// CSR sparse matrix-vector product `q = A p` with partial sums of `p . q`.
pub const CSR_SPMV: KernelSource = kernel!("csr_spmv", true);
/// Matrix-free Hessian energy operator on a masked grid.
pub const GRID_HESSIAN: KernelSource = kernel!("grid_hessian", true);
/// Matrix-free squared-Laplacian operators (Neumann and natural) on a masked grid.
pub const GRID_LAPLACIAN: KernelSource = kernel!("grid_laplacian", true);
/// Fixed-node masking `pm = free * p` of the grid operators of interpolation systems.
pub const GRID_MASK: KernelSource = kernel!("grid_mask", true);
/// PCG update `x += alpha p, r -= alpha q` with partial sums of `r . z`, `r . r`.
pub const PCG_UPDATE: KernelSource = kernel!("pcg_update", true);
/// PCG convergence test and `beta`.
pub const PCG_BETA: KernelSource = kernel!("pcg_beta", true);
/// PCG direction `p = D^-1 r + beta p`.
pub const PCG_DIRECTION: KernelSource = kernel!("pcg_direction", true);
/// PCG step length `alpha = rz / pq`.
pub const PCG_ALPHA: KernelSource = kernel!("pcg_alpha", true);
/// Outer residual `r = b - A x` of grid systems in extended precision (f32 + refinement path).
pub const REFINE_GRID: KernelSource = kernel!("refine_grid", false);
/// Outer residual `r = b - A x` of CSR systems in extended precision (f32 + refinement path).
pub const REFINE_CSR: KernelSource = kernel!("refine_csr", false);
/// Refinement vector steps: `r *= f` and `x += c d` with `x` in extended precision.
pub const REFINE_UPDATE: KernelSource = kernel!("refine_update", false);
/// Multigrid smoother step `out = c0 x + c1 xprev + c2 D (b - A x)` (CSR or stencil form).
pub const MG_SMOOTH: KernelSource = kernel!("mg_smooth", true);
/// Multigrid smoother step on the regular blocks of a grid level in block form
/// ([`crate::block::BlockForm`]): runs of up to four blocks of four nodes per invocation, a
/// uniform stencil.
pub const MG_BLOCK: KernelSource = kernel!("mg_block", true);
/// [`MG_BLOCK`] with tiles of two grid rows of runs per invocation
/// ([`crate::block::BlockForm::tiled`]; software adapters).
pub const MG_BLOCK2: KernelSource = kernel!("mg_block2", true);
/// Multigrid smoother step on the window blocks of a grid level in block form (the boundary
/// band; [`crate::block::BlockForm::windows`]): one block of four nodes per invocation, per-block
/// coefficients.
pub const MG_WINDOW: KernelSource = kernel!("mg_window", true);
/// Multigrid grid transfers `y = c0 y + c1 T x` (`T = P` or `P^T`) on the regular blocks of a
/// level pair in block form ([`crate::block::TransferForm`]).
pub const MG_TRANSFER: KernelSource = kernel!("mg_transfer", true);
/// Multigrid product `y = c0 y + c1 A x`, CSR or stencil form (transfers, coarsest solve, PCG
/// operator).
pub const MG_SPMV: KernelSource = kernel!("mg_spmv", true);
/// Multigrid PCG vector update `y = c0 y + c1 x`.
pub const MG_AXPY: KernelSource = kernel!("mg_axpy", true);
/// Multigrid PCG per-workgroup partial sums of `u . v`.
pub const MG_DOT: KernelSource = kernel!("mg_dot", true);
/// Benchmark probe `y = 2x + 1` over `vec4<f32>`.
pub const STREAM_VEC4: KernelSource = kernel!("stream_vec4", false);
/// Benchmark probe `y = 2x + 1` over scalar `f32`.
pub const STREAM_SCALAR: KernelSource = kernel!("stream_scalar", false);

/// Every kernel, for validation.
pub const ALL_KERNELS: [KernelSource; 21] = [
    CSR_SPMV,
    GRID_HESSIAN,
    GRID_LAPLACIAN,
    GRID_MASK,
    PCG_UPDATE,
    PCG_BETA,
    PCG_DIRECTION,
    PCG_ALPHA,
    STREAM_VEC4,
    STREAM_SCALAR,
    REFINE_GRID,
    REFINE_CSR,
    REFINE_UPDATE,
    MG_SMOOTH,
    MG_BLOCK,
    MG_BLOCK2,
    MG_WINDOW,
    MG_TRANSFER,
    MG_SPMV,
    MG_AXPY,
    MG_DOT,
];

/// Shared snippets by import name.
const SHARED: [(&str, &str); 7] = [
    ("params", include_str!("../../../shaders/shared/params.wgsl")),
    ("reduce", include_str!("../../../shaders/shared/reduce.wgsl")),
    ("refine", include_str!("../../../shaders/shared/refine.wgsl")),
    ("mg_params", include_str!("../../../shaders/shared/mg_params.wgsl")),
    ("mg_row", include_str!("../../../shaders/shared/mg_row.wgsl")),
    ("mg_block", include_str!("../../../shaders/shared/mg_block.wgsl")),
    ("strip", include_str!("../../../shaders/shared/strip.wgsl")),
];

/// The extended-precision type `dd` of the refinement kernels (`// #import dd`): native f64 when
/// composed with [`Real::F64`], emulated double-single (f32 pairs) with [`Real::F32`].
const DD_F64: &str = include_str!("../../../shaders/shared/dd_f64.wgsl");
const DD_DS: &str = include_str!("../../../shaders/shared/dd_ds.wgsl");

const PRELUDE_F64: &str = include_str!("../../../shaders/shared/real_f64.wgsl");
const PRELUDE_F32: &str = include_str!("../../../shaders/shared/real_f32.wgsl");

/// The complete WGSL module of `kernel` in precision `real`: prelude, imported snippets, kernel.
///
/// `// #import dd` gives the refinement kernels' extended type by `real`: f64, or double-single
/// for [`Real::F32`] (kernels that import it are not `generic`: their inner vectors are f32).
/// Errors name an unknown `// #import`.
pub fn compose(kernel: &KernelSource, real: Real) -> Result<String, String> {
    compose_specialised(kernel, real, "")
}

/// [`compose`] with the lines of `kernel` from `// #stencil` to `// #end stencil` replaced by
/// `statements` where they are not empty ([`MG_BLOCK2`] specialised to a stencil by
/// [`crate::block::BlockForm::specialised_rows`]); with empty statements, or for a kernel
/// without the lines, the kernel as it is. Errors name a kernel whose region is not closed.
pub fn compose_specialised(kernel: &KernelSource, real: Real, statements: &str) -> Result<String, String> {
    let mut out = String::new();
    if kernel.generic {
        out.push_str(match real {
            Real::F64 => PRELUDE_F64,
            Real::F32 => PRELUDE_F32,
        });
        out.push('\n');
    }
    let mut in_region = false;
    for line in kernel.text.lines() {
        if !statements.is_empty() && line.trim() == "// #stencil" {
            in_region = true;
            out.push_str(statements);
            continue;
        }
        if in_region {
            in_region = line.trim() != "// #end stencil";
            continue;
        }
        if let Some(name) = line.trim().strip_prefix("// #import ") {
            let name = name.trim();
            if name == "dd" {
                out.push_str(if real == Real::F64 { DD_F64 } else { DD_DS });
                out.push('\n');
                continue;
            }
            let snippet = SHARED
                .iter()
                .find(|(n, _)| *n == name)
                .map(|(_, s)| *s)
                .ok_or_else(|| format!("shader {}: unknown import '{name}'", kernel.name))?;
            out.push_str(snippet);
        } else {
            out.push_str(line);
        }
        out.push('\n');
    }
    if in_region {
        return Err(format!(
            "shader {}: '// #stencil' without '// #end stencil'",
            kernel.name
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The marked region gives way to the statements (markers included), empty statements keep
    /// the kernel as it is, and an unclosed region is an error naming the kernel.
    #[test]
    fn specialised_composition_replaces_the_marked_region() {
        let k = KernelSource {
            name: "k",
            text: "a\n// #stencil\nloop\n// #end stencil\nb\n",
            generic: false,
        };
        assert_eq!(compose_specialised(&k, Real::F32, "s\n").expect("compose"), "a\ns\nb\n");
        assert_eq!(compose(&k, Real::F32).expect("compose"), k.text);
        let open = KernelSource {
            text: "a\n// #stencil\nloop\n",
            ..k
        };
        let e = compose_specialised(&open, Real::F32, "s\n").expect_err("unclosed");
        assert!(e.contains("shader k") && e.contains("#end stencil"), "{e}");
    }
}
