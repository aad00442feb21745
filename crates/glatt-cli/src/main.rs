//! The `glatt` command line: smoothing, interpolation and operator export on images and meshes.
//!
//! ```text
//! glatt smooth      (--mesh FILE | --image FILE.png) --energy E --alpha A [--values FILE] [--out FILE]
//! glatt interpolate (--mesh FILE | --image FILE.png) --energy E --fixed FILE [--out FILE]
//! glatt operator    (--mesh FILE | --image FILE.png) --energy E --out Q.mtx [--mass M.mtx]
//! common options:   [--backend auto|gpu|cpu] [--tol T] [--spacing H] [--stats-json FILE]
//! ```
//!
//! Exit status: 0 on success, 2 for a malformed command line, 1 for bad input (files, values,
//! indices), 3 when the problem is ill-posed or the solver cannot meet the tolerance. Every failure
//! prints one line on stderr.

mod run;

use std::process::ExitCode;

fn main() -> ExitCode {
    // Before any thread and GPU instance: two lavapipe worker threads per core where
    // LP_NUM_THREADS is unset (`glatt::gpu::configure_software_threads`).
    glatt::gpu::configure_software_threads();
    run::main_with_args(std::env::args_os().collect())
}
