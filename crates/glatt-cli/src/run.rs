//! Argument parsing and the three commands.

use clap::{Args, Parser, Subcommand};
use glatt::core::mesh::TriMesh;
use glatt::core::problem::Solution;
use glatt::gpu::Precision;
use glatt::io::mesh::{read_trimesh, write_gltf_or_glb, GlbOptions, LoadedMesh};
use glatt::io::{GridImage, IoError};
use glatt::{Backend, CsrMatrix, Discretization, Domain, Energy, GlattError, GridDomain, Session, SolveOptions};
use glatt::{SolveStats, SolverKind};
use std::ffi::OsString;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(
    name = "glatt",
    version,
    about = "Smoothing and interpolation with the Hessian and Laplacian energies (Stein et al. 2018)",
    after_help = "Exit status: 0 success, 1 bad input, 2 bad command line, 3 ill-posed problem or no convergence."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Smooth data: solve (alpha Q + (1-alpha) M) u = (1-alpha) M f.
    Smooth(SmoothArgs),
    /// Interpolate fixed values: minimise u^T Q u subject to u_k = g_k.
    Interpolate(InterpolateArgs),
    /// Write the energy matrix Q (and the mass matrix M) as Matrix Market.
    Operator(OperatorArgs),
}

#[derive(Args, Debug)]
#[group(required = true, multiple = false)]
struct Input {
    /// Triangle mesh (.obj, .off, .gltf, .glb).
    #[arg(long, value_name = "FILE")]
    mesh: Option<PathBuf>,
    /// PNG image: alpha > 0 is the domain, luminance the data.
    #[arg(long, value_name = "FILE.png")]
    image: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct Common {
    /// hessian, laplacian or laplacian-natural.
    #[arg(long, value_name = "E")]
    energy: String,
    /// Where to solve: auto (GPU if an adapter exists), gpu or cpu.
    #[arg(long, default_value = "auto", value_name = "auto|gpu|cpu")]
    backend: String,
    /// Solver: auto, direct (sparse Cholesky, CPU), pcg (Jacobi) or multigrid (multigrid PCG: geometric on grids, aggregation AMG on meshes, screened Poisson V-cycles for laplacian).
    #[arg(long, default_value = "auto", value_name = "auto|direct|pcg|multigrid")]
    solver: String,
    /// GPU arithmetic: auto (f64 where the adapter has it; multigrid on software adapters such as lavapipe in f32), f64, or f32 (with f64 refinement).
    #[arg(long, default_value = "auto", value_name = "auto|f64|f32")]
    precision: String,
    /// Required relative residual ||b - A u|| / ||b||, measured in f64.
    #[arg(long, default_value_t = 1e-8, value_name = "T", allow_hyphen_values = true)]
    tol: f64,
    /// Iteration cap for iterative solvers.
    #[arg(long, value_name = "N")]
    max_iterations: Option<usize>,
    /// Accept a solution whose residual misses --tol only because --tol lies below the f64
    /// round-off floor of the system (large alpha on fine grids); the stats name the floor.
    #[arg(long)]
    accept_roundoff: bool,
    /// Grid spacing for images (default 1/(max(rows, cols) - 1)).
    #[arg(long, value_name = "H", allow_hyphen_values = true)]
    spacing: Option<f64>,
    /// Write solver statistics as one JSON object.
    #[arg(long, value_name = "FILE")]
    stats_json: Option<PathBuf>,
    /// No progress and no warnings on stderr.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Args, Debug)]
#[command(allow_hyphen_values = true)]
struct SmoothArgs {
    #[command(flatten)]
    input: Input,
    /// Smoothing weight in (0, 1).
    #[arg(long, value_name = "A", allow_hyphen_values = true)]
    alpha: f64,
    /// Data, one value per line per unknown (default for images: the luminance).
    #[arg(long, value_name = "FILE")]
    values: Option<PathBuf>,
    /// Result: text (one value per line), .png for images, .glb/.gltf for meshes; default stdout.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    #[command(flatten)]
    common: Common,
}

#[derive(Args, Debug)]
#[command(allow_hyphen_values = true)]
struct InterpolateArgs {
    #[command(flatten)]
    input: Input,
    /// Fixed values: lines 'index value' (0-based unknown / vertex index).
    #[arg(long, value_name = "FILE")]
    fixed: PathBuf,
    /// Result: text (one value per line), .png for images, .glb/.gltf for meshes; default stdout.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    #[command(flatten)]
    common: Common,
}

#[derive(Args, Debug)]
#[command(allow_hyphen_values = true)]
struct OperatorArgs {
    #[command(flatten)]
    input: Input,
    /// The energy matrix Q (Matrix Market).
    #[arg(long, value_name = "Q.mtx")]
    out: PathBuf,
    /// The lumped mass matrix M (Matrix Market).
    #[arg(long, value_name = "M.mtx")]
    mass: Option<PathBuf>,
    #[command(flatten)]
    common: Common,
}

/// A failure: the one line to print and the exit status.
#[derive(Debug)]
struct Failure {
    message: String,
    code: u8,
}

impl Failure {
    fn input(message: impl Into<String>) -> Self {
        Self {
            message: message.into(),
            code: 1,
        }
    }
}

impl From<GlattError> for Failure {
    fn from(e: GlattError) -> Self {
        let code = match e {
            GlattError::IllPosed(_)
            | GlattError::NotConverged { .. }
            | GlattError::Factorization(_)
            | GlattError::Cancelled { .. } => 3,
            _ => 1,
        };
        Self {
            message: e.to_string(),
            code,
        }
    }
}

impl From<IoError> for Failure {
    fn from(e: IoError) -> Self {
        Failure::input(e.to_string())
    }
}

impl From<glatt::io::mesh::MeshIoError> for Failure {
    fn from(e: glatt::io::mesh::MeshIoError) -> Self {
        Failure::input(e.to_string())
    }
}

/// Parses `args` (including the program name), runs the command and returns the exit status.
pub fn main_with_args(args: Vec<OsString>) -> ExitCode {
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                print!("{e}");
                return ExitCode::SUCCESS;
            }
            if matches!(e.kind(), ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand) {
                eprint!("{e}");
                return ExitCode::from(2);
            }
            // One line: clap's message without the usage block (the lines before "Usage:",
            // such as the names of missing arguments, joined).
            let text = e.to_string();
            let parts: Vec<&str> = text
                .lines()
                .take_while(|l| !l.trim_start().starts_with("Usage:"))
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .collect();
            // In glatt's own form: `glatt: error: ...`.
            let joined = parts.join(" ");
            let line = match joined.strip_prefix("error:") {
                Some(rest) => rest.trim_start(),
                None if joined.is_empty() => "bad command line",
                None => joined.as_str(),
            };
            eprintln!("glatt: error: {line} (see glatt --help)");
            return ExitCode::from(2);
        }
    };
    let result = run(cli);
    let warnings = std::mem::take(&mut *WARNINGS.lock().unwrap_or_else(|p| p.into_inner()));
    match result {
        Ok(()) => {
            for w in warnings {
                eprintln!("glatt: warning: {w}");
            }
            ExitCode::SUCCESS
        }
        Err(f) => {
            // A failure is one line: the warnings gathered on the way are dropped.
            let msg = f.message.lines().collect::<Vec<_>>().join(" ");
            eprintln!("glatt: error: {msg}");
            ExitCode::from(f.code)
        }
    }
}

/// Warnings of the running command, printed after it succeeds (a failure prints its one line
/// only).
static WARNINGS: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Smooth(a) => smooth(a),
        Command::Interpolate(a) => interpolate(a),
        Command::Operator(a) => operator(a),
    }
}

/// The loaded domain of a command.
enum Loaded {
    Image { image: GridImage, grid: GridDomain },
    Mesh { mesh: Box<TriMesh>, file: Box<LoadedMesh> },
}

impl Loaded {
    fn domain(&self) -> Domain<'_> {
        match self {
            Loaded::Image { grid, .. } => Domain::Grid(grid),
            Loaded::Mesh { mesh, .. } => Domain::Mesh(mesh.as_ref()),
        }
    }

    fn discretization(&self) -> &dyn Discretization {
        match self {
            Loaded::Image { grid, .. } => grid,
            Loaded::Mesh { mesh, .. } => mesh.as_ref(),
        }
    }

    /// Number of values a `--values` file must have: domain pixels, or the mesh's vertices.
    fn num_file_values(&self) -> usize {
        match self {
            Loaded::Image { grid, .. } => grid.num_unknowns(),
            Loaded::Mesh { mesh, .. } => mesh.num_file_vertices(),
        }
    }

    /// Per-file-vertex values -> unknowns.
    fn restrict(&self, values: &[f64]) -> Result<Vec<f64>, Failure> {
        match self {
            Loaded::Image { .. } => Ok(values.to_vec()),
            Loaded::Mesh { mesh, .. } => Ok(mesh.restrict(values)?),
        }
    }

    /// Values on the unknowns -> per-file-vertex values (`fill` where a vertex is unreferenced).
    fn expand(&self, values: &[f64], fill: &[f64]) -> Result<Vec<f64>, Failure> {
        match self {
            Loaded::Image { .. } => Ok(values.to_vec()),
            Loaded::Mesh { mesh, .. } => {
                let mut out = mesh.expand(values, f64::NAN)?;
                for v in mesh.unreferenced_vertices() {
                    out[v] = fill.get(v).copied().unwrap_or(f64::NAN);
                }
                Ok(out)
            }
        }
    }
}

fn load(input: &Input, common: &Common) -> Result<Loaded, Failure> {
    if let Some(path) = &input.image {
        let image = glatt::io::read_png(path)?;
        if let Some(h) = common.spacing {
            if !(h.is_finite() && h > 0.0) {
                return Err(Failure {
                    message: format!("--spacing must be positive and finite, got {h}"),
                    code: 2,
                });
            }
        }
        let grid = image
            .domain(common.spacing)
            .map_err(|e| Failure::input(format!("{}: {e}", path.display())))?;
        return Ok(Loaded::Image { image, grid });
    }
    if let Some(path) = &input.mesh {
        if common.spacing.is_some() {
            warn(common, "--spacing applies to images only; ignored for meshes");
        }
        let (mesh, file) = read_trimesh(path)?;
        for w in &file.warnings {
            warn(common, &format!("{}: {w}", path.display()));
        }
        for w in mesh.warnings() {
            warn(common, &format!("{}: {w}", path.display()));
        }
        return Ok(Loaded::Mesh {
            mesh: Box::new(mesh),
            file: Box::new(file),
        });
    }
    Err(Failure {
        message: "one of --mesh or --image is required".into(),
        code: 2,
    })
}

fn warn(common: &Common, message: &str) {
    if !common.quiet {
        WARNINGS
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(message.to_string());
    }
}

fn parse_energy(common: &Common) -> Result<Energy, Failure> {
    common.energy.parse::<Energy>().map_err(|e| Failure {
        message: e.to_string(),
        code: 2,
    })
}

fn options(common: &Common) -> Result<SolveOptions, Failure> {
    let solver: SolverKind = common.solver.parse().map_err(|e: GlattError| Failure {
        message: e.to_string(),
        code: 2,
    })?;
    let opts = SolveOptions {
        solver,
        tol: common.tol,
        max_iterations: common.max_iterations,
        accept_roundoff: common.accept_roundoff,
    };
    opts.validate().map_err(|e| Failure {
        message: e.to_string(),
        code: 2,
    })?;
    Ok(opts)
}

/// `--backend` and `--precision`, parsed (exit status 2 for unknown values).
fn backend_and_precision(common: &Common) -> Result<(Backend, Precision), Failure> {
    let backend: Backend = common.backend.parse().map_err(|e: GlattError| Failure {
        message: e.to_string(),
        code: 2,
    })?;
    let precision = match common.precision.as_str() {
        "auto" => Precision::Auto,
        "f64" => Precision::F64,
        "f32" => Precision::F32Refined,
        other => {
            return Err(Failure {
                message: format!("unknown precision '{other}' (expected auto, f64 or f32)"),
                code: 2,
            })
        }
    };
    Ok((backend, precision))
}

fn session(common: &Common, opts: &SolveOptions) -> Result<Session, Failure> {
    let (mut backend, precision) = backend_and_precision(common)?;
    // The direct solver runs on the CPU (no device needed); where the others run is
    // `Session::route`'s choice.
    if opts.solver == SolverKind::Direct {
        match backend {
            Backend::Gpu => {
                return Err(Failure {
                    message: format!(
                        "--solver {} runs on the CPU; use --backend cpu or --solver pcg",
                        opts.solver
                    ),
                    code: 2,
                })
            }
            Backend::Auto => backend = Backend::Cpu,
            Backend::Cpu => {}
        }
    }
    let mut s = Session::new(backend)?;
    s.set_precision(precision);
    if let Some(w) = s.warning() {
        warn(common, w);
    }
    Ok(s)
}

/// Progress on stderr: only when it is a terminal, not with `--quiet`, and only once a solve has
/// taken longer than a moment.
struct ProgressLine {
    enabled: bool,
    start: Instant,
    shown: bool,
}

impl ProgressLine {
    fn new(common: &Common) -> Self {
        Self {
            enabled: !common.quiet && std::io::stderr().is_terminal(),
            start: Instant::now(),
            shown: false,
        }
    }

    fn update(&mut self, p: glatt::Progress) -> bool {
        if self.enabled && self.start.elapsed() > Duration::from_millis(300) {
            let mut err = std::io::stderr();
            let _ = write!(
                err,
                "\rglatt: rhs {} iteration {} relative residual {:.3e}   ",
                p.rhs + 1,
                p.iterations,
                p.relative_residual
            );
            let _ = err.flush();
            self.shown = true;
        }
        true
    }

    /// Erases the progress line (on a terminal only), so that what follows, the warnings or
    /// the one line of a failure, stands alone.
    fn finish(&self) {
        if self.shown {
            let mut err = std::io::stderr();
            let _ = write!(err, "\r\x1b[2K");
            let _ = err.flush();
        }
    }
}

/// Warns when `auto` fell back to another solver or `--precision f32` did not apply, and writes
/// `--stats-json`.
fn write_stats(
    common: &Common,
    command: &str,
    energy: Energy,
    alpha: Option<f64>,
    stats: &SolveStats,
) -> Result<(), Failure> {
    if let Some(why) = &stats.fallback {
        warn(common, why);
    }
    if common.precision == "f32" && stats.precision == "f64" && command != "operator" {
        warn(
            common,
            &format!(
                "--precision f32 applies to the GPU's solvers only; this {} solve ran on the CPU in f64",
                stats.solver
            ),
        );
    }
    let Some(path) = &common.stats_json else {
        return Ok(());
    };
    let json = serde_json::json!({
        "command": command,
        "energy": energy.name(),
        "alpha": alpha,
        "backend": stats.backend,
        "adapter": stats.adapter,
        "precision": stats.precision,
        "solver": stats.solver,
        "preconditioner": stats.preconditioner,
        "iterations": stats.iterations,
        "relative_residual": stats.relative_residual,
        "setup_seconds": stats.setup_seconds,
        "solve_seconds": stats.solve_seconds,
        "unknowns": stats.unknowns,
        "levels": stats.levels,
        "roundoff_floor": stats.roundoff_floor,
        "inner_iterations": stats.inner_iterations,
        "fallback": stats.fallback,
    });
    let text = serde_json::to_string_pretty(&json).map_err(|e| Failure::input(e.to_string()))?;
    std::fs::write(path, text + "\n").map_err(|e| Failure::input(format!("{}: {e}", path.display())))
}

fn write_result(loaded: &Loaded, out: Option<&Path>, values: &[f64]) -> Result<(), Failure> {
    let Some(path) = out else {
        let mut stdout = std::io::BufWriter::new(std::io::stdout().lock());
        let written = values
            .iter()
            .try_for_each(|v| writeln!(stdout, "{v:?}"))
            .and_then(|()| stdout.flush());
        return match written {
            // A closed pipe (e.g. `| head`) is not an error worth a message.
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
            Err(e) => Err(Failure::input(format!("writing the result to stdout: {e}"))),
            Ok(()) => Ok(()),
        };
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    match (ext.as_str(), loaded) {
        ("png", Loaded::Image { grid, .. }) => Ok(glatt::io::write_png(path, grid, values)?),
        ("png", Loaded::Mesh { .. }) => Err(Failure::input(format!(
            "{}: PNG output is for images; write .glb, .gltf or text for meshes",
            path.display()
        ))),
        ("glb" | "gltf", Loaded::Mesh { file, .. }) => {
            let opts = GlbOptions::default();
            Ok(write_gltf_or_glb(path, &file.positions, &file.faces, values, &opts)?)
        }
        ("glb" | "gltf", Loaded::Image { .. }) => Err(Failure::input(format!(
            "{}: glTF output is for meshes; write .png or text for images",
            path.display()
        ))),
        _ => Ok(glatt::io::write_values(path, values)?),
    }
}

fn smooth(a: SmoothArgs) -> Result<(), Failure> {
    let energy = parse_energy(&a.common)?;
    let opts = options(&a.common)?;
    if !(a.alpha > 0.0 && a.alpha < 1.0) {
        return Err(Failure {
            message: GlattError::InvalidAlpha(a.alpha).to_string(),
            code: 2,
        });
    }
    let loaded = load(&a.input, &a.common)?;
    let file_values = match (&a.values, &loaded) {
        (Some(path), _) => glatt::io::read_values(path)?,
        (None, Loaded::Image { image, .. }) => image.data(),
        (None, Loaded::Mesh { .. }) => {
            return Err(Failure {
                message: "--values is required for meshes (one value per vertex)".into(),
                code: 2,
            })
        }
    };
    if file_values.len() != loaded.num_file_values() {
        return Err(Failure::input(format!(
            "{}: {} values, but the {} has {} {}",
            a.values.as_deref().unwrap_or(Path::new("data")).display(),
            file_values.len(),
            if matches!(loaded, Loaded::Image { .. }) {
                "image domain"
            } else {
                "mesh"
            },
            loaded.num_file_values(),
            if matches!(loaded, Loaded::Image { .. }) {
                "pixels"
            } else {
                "vertices"
            },
        )));
    }
    let data = loaded.restrict(&file_values)?;
    let session = session(&a.common, &opts)?;
    let mut progress = ProgressLine::new(&a.common);
    let result = session.smooth_with_progress(loaded.domain(), energy, a.alpha, &[data], &opts, &mut |p| {
        progress.update(p)
    });
    progress.finish();
    let Solution { values, stats } = result?;
    let u = values.into_iter().next().unwrap_or_default();
    let out = loaded.expand(&u, &file_values)?;
    write_result(&loaded, a.out.as_deref(), &out)?;
    write_stats(&a.common, "smooth", energy, Some(a.alpha), &stats)
}

fn interpolate(a: InterpolateArgs) -> Result<(), Failure> {
    let energy = parse_energy(&a.common)?;
    let opts = options(&a.common)?;
    let loaded = load(&a.input, &a.common)?;
    let pairs = glatt::io::read_fixed(&a.fixed)?;
    let n_file = loaded.num_file_values();
    let mut fixed = Vec::with_capacity(pairs.len());
    let mut values = Vec::with_capacity(pairs.len());
    let mut file_fixed = vec![f64::NAN; n_file];
    for &(k, v) in &pairs {
        // Fixed values are finite (read_fixed): a set one was given before.
        if file_fixed.get(k).is_some_and(|g| !g.is_nan()) {
            return Err(Failure::input(format!(
                "{}: fixed index {k} is given more than once",
                a.fixed.display()
            )));
        }
        if k >= n_file {
            return Err(Failure::input(format!(
                "{}: fixed index {k} is out of range (there are {n_file} {})",
                a.fixed.display(),
                if matches!(loaded, Loaded::Image { .. }) {
                    "domain pixels"
                } else {
                    "vertices"
                }
            )));
        }
        let unknown = match &loaded {
            Loaded::Image { .. } => k,
            Loaded::Mesh { mesh, .. } => mesh.system_index(k).ok_or_else(|| {
                Failure::input(format!(
                    "{}: fixed vertex {k} belongs to no triangle and takes no part in the system",
                    a.fixed.display()
                ))
            })?,
        };
        file_fixed[k] = v;
        fixed.push(unknown);
        values.push(v);
    }
    let session = session(&a.common, &opts)?;
    let mut progress = ProgressLine::new(&a.common);
    let result = session.interpolate_with_progress(loaded.domain(), energy, &fixed, &[values], &opts, &mut |p| {
        progress.update(p)
    });
    progress.finish();
    let Solution { values, stats } = result?;
    let u = values.into_iter().next().unwrap_or_default();
    let out = loaded.expand(&u, &file_fixed)?;
    let undetermined = out.iter().filter(|v| v.is_nan()).count();
    if undetermined > 0 {
        warn(
            &a.common,
            &format!("{undetermined} vertices belong to no triangle and are not fixed: their output value is NaN"),
        );
    }
    write_result(&loaded, a.out.as_deref(), &out)?;
    write_stats(&a.common, "interpolate", energy, None, &stats)
}

/// Expands a matrix on the unknowns to the mesh file's vertex numbering (zero rows and columns
/// at unreferenced vertices), as libigl would produce it.
fn expand_matrix(loaded: &Loaded, a: &CsrMatrix) -> Result<CsrMatrix, Failure> {
    match loaded {
        Loaded::Image { .. } => Ok(a.clone()),
        Loaded::Mesh { mesh, .. } => {
            let map = mesh.referenced_vertices();
            if map.len() == mesh.num_file_vertices() {
                return Ok(a.clone());
            }
            let mut t = Vec::with_capacity(a.nnz());
            for r in 0..a.nrows() {
                for (c, v) in a.row(r) {
                    t.push((map[r], map[c], v));
                }
            }
            let n = mesh.num_file_vertices();
            Ok(CsrMatrix::from_triplets(n, n, &t)?)
        }
    }
}

fn operator(a: OperatorArgs) -> Result<(), Failure> {
    let energy = parse_energy(&a.common)?;
    // The common options solve nothing here, but a malformed one is still a malformed command
    // line (exit status 2), as for the other commands.
    options(&a.common)?;
    backend_and_precision(&a.common)?;
    let absolute = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    if a.mass.as_deref().map(absolute) == Some(absolute(&a.out)) {
        return Err(Failure {
            message: format!("--mass and --out name the same file ({})", a.out.display()),
            code: 2,
        });
    }
    let t = Instant::now();
    let loaded = load(&a.input, &a.common)?;
    let d = loaded.discretization();
    let q = expand_matrix(&loaded, &d.energy_matrix(energy)?)?;
    let m = a
        .mass
        .as_ref()
        .map(|_| expand_matrix(&loaded, &CsrMatrix::from_diagonal(&d.mass_diagonal())))
        .transpose()?;
    // A spacing far outside f64's range (h^2 or 1 / h^2 overflows) would write NaN or inf.
    for (what, mat) in std::iter::once(("Q", &q)).chain(m.iter().map(|m| ("M", m))) {
        if let Some(v) = mat.values().iter().find(|v| !v.is_finite()) {
            return Err(Failure::input(format!(
                "{what} has a non-finite entry ({v}): the grid spacing is outside what f64 can represent here"
            )));
        }
        if what == "M" && mat.values().iter().any(|v| *v <= 0.0) {
            return Err(Failure::input(
                "the mass matrix has a zero entry: the grid spacing underflows f64".to_string(),
            ));
        }
    }
    let assembly = t.elapsed().as_secs_f64();
    glatt::io::write_mtx(&a.out, &q)?;
    if let (Some(path), Some(m)) = (&a.mass, &m) {
        glatt::io::write_mtx(path, m)?;
    }
    // `--stats-json`: no solve, so solver and preconditioner `none`; set-up is the assembly.
    let stats = SolveStats {
        setup_seconds: assembly,
        ..SolveStats::cpu("none", "none", q.nrows())
    };
    write_stats(&a.common, "operator", energy, None, &stats)
}
