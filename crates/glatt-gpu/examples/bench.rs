//! Benchmark (prints JSON lines): bytes moved, GB/s and time per operator application and per
//! PCG iteration, GPU (f32 and f64 kernels) and CPU (glatt-core, f64), beside two limits measured
//! on the same device in the same run (`copy_buffer_to_buffer` of the same bytes, and `y = 2x + 1`
//! over `vec4<f32>` / `f32`).
//!
//! Problems: the disk with two holes of `solver-evidence.md` on n x n grids (smoothing with the
//! Hessian energy, or those of `--energies`; alpha = 1e-3, matrix-free) and the shared meshes
//! (`alpha Q_H + (1 - alpha) M`, CSR).
//! Bytes are counted as the minimum each operation must move: read `u` and write `y` plus the
//! operator data (the domain mask at one byte per grid node, or the CSR arrays); per PCG iteration
//! add the 11 vector reads/writes of the direction and update kernels.
//!
//! `cargo run -p glatt-gpu --release --example bench -- [--rounds R] [--grids-only]
//! [--energies hessian,laplacian,laplacian-natural] [n ...]` (default 15 rounds, grids 256 512
//! 1024 with the Hessian energy, and the meshes).

use glatt_core::fd::GridStencil;
use glatt_core::solver::pcg;
use glatt_core::{CsrMatrix, Energy, GlattError, GridDomain, Jacobi, LinearOperator};
use glatt_gpu::probe::bandwidth_probe;
use glatt_gpu::{GpuContext, GpuOptions, GpuSystem, Precision};
use std::time::Instant;

fn disk_with_two_holes(n: usize) -> Result<GridDomain, GlattError> {
    let h = 1.0 / (n as f64 - 1.0);
    GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).powi(2) + (y - 0.5).powi(2) < 0.45f64.powi(2)
            && (x - 0.35).powi(2) + (y - 0.6).powi(2) > 0.08f64.powi(2)
            && (x - 0.65).powi(2) + (y - 0.4).powi(2) > 0.06f64.powi(2)
    })
}

fn read_mtx(path: &str) -> Result<CsrMatrix, GlattError> {
    let text = std::fs::read_to_string(path).map_err(|e| GlattError::InvalidInput(format!("{path}: {e}")))?;
    let symmetric = text.lines().next().is_some_and(|l| l.contains("symmetric"));
    let bad = || GlattError::InvalidInput(format!("{path}: malformed Matrix Market"));
    let mut lines = text.lines().filter(|l| !l.starts_with('%') && !l.trim().is_empty());
    let head: Vec<usize> = lines
        .next()
        .ok_or_else(bad)?
        .split_whitespace()
        .map(|t| t.parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    let mut t = Vec::new();
    for l in lines {
        let v: Vec<&str> = l.split_whitespace().collect();
        if v.len() < 3 {
            return Err(bad());
        }
        let r: usize = v[0].parse().map_err(|_| bad())?;
        let c: usize = v[1].parse().map_err(|_| bad())?;
        let x: f64 = v[2].parse().map_err(|_| bad())?;
        t.push((r - 1, c - 1, x));
        if symmetric && r != c {
            t.push((c - 1, r - 1, x));
        }
    }
    CsrMatrix::from_triplets(head[0], head[1], &t)
}

fn json(fields: &[(&str, String)]) {
    let body: Vec<String> = fields.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
    println!("{{{}}}", body.join(","));
}

fn s(v: &str) -> String {
    format!("\"{v}\"")
}

fn gbs(bytes: u64, seconds: f64) -> String {
    format!("{:.3}", bytes as f64 / seconds / 1e9)
}

fn time_cpu(op: &dyn LinearOperator, reps: usize) -> f64 {
    let x = vec![1.0; op.dim()];
    let mut y = vec![0.0; op.dim()];
    op.apply(&x, &mut y);
    let t = Instant::now();
    for _ in 0..reps {
        op.apply(&x, &mut y);
    }
    t.elapsed().as_secs_f64() / reps as f64
}

fn time_cpu_pcg(op: &dyn LinearOperator, diag: &[f64], iterations: usize) -> f64 {
    let b = vec![1.0; op.dim()];
    let mut x = vec![0.0; op.dim()];
    let pre = Jacobi::from_diagonal(diag);
    let t = Instant::now();
    // Stopped by the iteration cap (tolerance unreachable in so few iterations).
    let r = pcg(op, &pre, &b, &mut x, 1e-300, iterations, &mut |_| true);
    let dt = t.elapsed().as_secs_f64();
    let done = match r {
        Err(GlattError::NotConverged { iterations, .. }) => iterations,
        Ok(info) => info.iterations,
        Err(_) => iterations,
    };
    dt / done.max(1) as f64
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// GPU rows for one system: operator and PCG iteration in each precision the device offers,
/// beside the device's copy and streaming limits over the bytes of the f32 operator. The operator
/// and the limits are timed alternately in `rounds` rounds (the machine's load drifts between
/// runs); each row gives the median over the rounds, and `of_stream_vec4` is the median of the
/// per-round ratios of the operator's GB/s to the streaming kernel's.
fn gpu_rows(
    ctx: &GpuContext,
    name: &str,
    build: &dyn Fn(Precision) -> Result<GpuSystem, GlattError>,
    reps: usize,
    iterations: usize,
    rounds: usize,
) -> Result<(), GlattError> {
    let mut precs = vec![Precision::F32Refined];
    if ctx.has_f64() {
        precs.push(Precision::F64);
    }
    let systems = precs.iter().map(|&p| build(p)).collect::<Result<Vec<_>, _>>()?;
    let f32_bytes = systems[0].operator_min_bytes();
    let mut op_t = vec![Vec::new(); systems.len()];
    let mut ratio = vec![Vec::new(); systems.len()];
    let (mut copy, mut vec4, mut scalar) = (Vec::new(), Vec::new(), Vec::new());
    // Bytes the probes move (the f32 operator's, rounded to their buffer granularity).
    let mut bytes = f32_bytes;
    for _ in 0..rounds.max(1) {
        let probe = bandwidth_probe(ctx, f32_bytes, reps)?;
        bytes = probe.bytes;
        copy.push(probe.copy_seconds);
        vec4.push(probe.stream_vec4_seconds);
        scalar.push(probe.stream_scalar_seconds);
        let stream_gbs = probe.bytes as f64 / probe.stream_vec4_seconds;
        for (k, sys) in systems.iter().enumerate() {
            let t = sys.time_operator(1, reps)?;
            op_t[k].push(t);
            ratio[k].push(sys.operator_min_bytes() as f64 / t / stream_gbs);
        }
    }
    for (k, (sys, prec)) in systems.iter().zip(&precs).enumerate() {
        let n = sys.unknowns() as u64;
        let rs = if *prec == Precision::F64 { 8 } else { 4 };
        let op_bytes = sys.operator_min_bytes();
        let t = median(&mut op_t[k]);
        json(&[
            ("problem", s(name)),
            ("path", s("gpu")),
            ("what", s("operator")),
            ("precision", s(prec.name())),
            ("unknowns", n.to_string()),
            ("bytes", op_bytes.to_string()),
            ("seconds", format!("{t:.6e}")),
            ("gb_per_s", gbs(op_bytes, t)),
            ("of_stream_vec4", format!("{:.3}", median(&mut ratio[k]))),
            ("rounds", rounds.to_string()),
        ]);
        let it_bytes = op_bytes + 11 * n * rs;
        let t = sys.time_iterations(iterations)?;
        json(&[
            ("problem", s(name)),
            ("path", s("gpu")),
            ("what", s("pcg_iteration")),
            ("precision", s(prec.name())),
            ("unknowns", n.to_string()),
            ("bytes", it_bytes.to_string()),
            ("seconds", format!("{t:.6e}")),
            ("gb_per_s", gbs(it_bytes, t)),
        ]);
    }
    for (what, v) in [
        ("copy_buffer_to_buffer", &mut copy),
        ("stream_vec4_f32", &mut vec4),
        ("stream_scalar_f32", &mut scalar),
    ] {
        let t = median(v);
        json(&[
            ("problem", s(name)),
            ("path", s("gpu")),
            ("what", s(what)),
            ("bytes", bytes.to_string()),
            ("seconds", format!("{t:.6e}")),
            ("gb_per_s", gbs(bytes, t)),
            ("rounds", rounds.to_string()),
        ]);
    }
    Ok(())
}

fn cpu_rows(name: &str, op: &dyn LinearOperator, diag: &[f64], op_bytes: u64, reps: usize, iterations: usize) {
    let n = op.dim() as u64;
    let t = time_cpu(op, reps);
    json(&[
        ("problem", s(name)),
        ("path", s("cpu")),
        ("what", s("operator")),
        ("precision", s("f64")),
        ("unknowns", n.to_string()),
        ("bytes", op_bytes.to_string()),
        ("seconds", format!("{t:.6e}")),
        ("gb_per_s", gbs(op_bytes, t)),
    ]);
    let it_bytes = op_bytes + 11 * n * 8;
    let t = time_cpu_pcg(op, diag, iterations);
    json(&[
        ("problem", s(name)),
        ("path", s("cpu")),
        ("what", s("pcg_iteration")),
        ("precision", s("f64")),
        ("unknowns", n.to_string()),
        ("bytes", it_bytes.to_string()),
        ("seconds", format!("{t:.6e}")),
        ("gb_per_s", gbs(it_bytes, t)),
    ]);
}

fn run() -> Result<(), GlattError> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut sizes = Vec::new();
    let mut rounds = 15;
    let mut meshes = true;
    let mut energies = vec![Energy::Hessian];
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--rounds" => {
                i += 1;
                rounds = args
                    .get(i)
                    .and_then(|a| a.parse().ok())
                    .ok_or_else(|| GlattError::InvalidInput("--rounds needs a positive integer".into()))?;
            }
            "--grids-only" => meshes = false,
            "--energies" => {
                i += 1;
                energies = args
                    .get(i)
                    .ok_or_else(|| GlattError::InvalidInput("--energies needs a list".into()))?
                    .split(',')
                    .map(str::parse)
                    .collect::<Result<_, _>>()?;
            }
            a => sizes.push(
                a.parse()
                    .map_err(|_| GlattError::InvalidInput(format!("unknown argument {a:?}")))?,
            ),
        }
        i += 1;
    }
    let sizes = if sizes.is_empty() { vec![256, 512, 1024] } else { sizes };
    let ctx = GpuContext::new(&GpuOptions::default())?;
    json(&[
        ("adapter", s(ctx.adapter_name())),
        (
            "lp_num_threads",
            glatt_gpu::software_threads().map_or("null".into(), |t| t.to_string()),
        ),
        ("backend", s(&format!("{:?}", ctx.adapter_info().backend))),
        ("shader_f64", ctx.has_f64().to_string()),
        ("subgroups", ctx.has_subgroups().to_string()),
    ]);
    let alpha = 1e-3;
    for &n in &sizes {
        let d = disk_with_two_holes(n)?;
        let reps = (60_000_000 / d.num_unknowns()).clamp(5, 500);
        for &energy in &energies {
            // The Hessian rows keep their historical names; the others name their energy.
            let name = match energy {
                Energy::Hessian => format!("grid{n}-disk-two-holes"),
                e => format!("grid{n}-disk-two-holes-{e}"),
            };
            gpu_rows(
                &ctx,
                &name,
                &|p| GpuSystem::grid_smoothing(&ctx, &d, energy, alpha, p),
                reps,
                reps,
                rounds,
            )?;
            let op = GridStencil::new(&d, energy, alpha, 1.0 - alpha);
            let diag = op.diagonal();
            // f64 CPU bytes: u and y in f64 plus the mask (1 byte per node).
            let cpu_bytes = 16 * d.num_unknowns() as u64 + (d.rows() * d.cols()) as u64;
            cpu_rows(&name, &op, &diag, cpu_bytes, reps.min(50), reps.min(50));
        }
    }
    if !meshes {
        return Ok(());
    }
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data");
    for stem in ["bump-domain", "decimated-knight", "snail", "grid", "planexy"] {
        let q = read_mtx(&format!("{data}/{stem}.hessian_energy.mtx"))?;
        let m = read_mtx(&format!("{data}/{stem}.mass_voronoi.mtx"))?;
        let a = q.add_scaled(alpha, &m, 1.0 - alpha)?;
        let name = format!("mesh-{stem}");
        let reps = (5_000_000 / a.nnz().max(1)).clamp(10, 500);
        gpu_rows(&ctx, &name, &|p| GpuSystem::from_csr(&ctx, &a, p), reps, reps, rounds)?;
        let cpu_bytes = 16 * a.nrows() as u64 + 12 * a.nnz() as u64 + 8 * (a.nrows() as u64 + 1);
        cpu_rows(&name, &a, &a.diagonal(), cpu_bytes, reps, reps);
    }
    Ok(())
}

fn main() {
    // Two lavapipe worker threads per core (where LP_NUM_THREADS is unset), as the glatt programs.
    glatt_gpu::configure_software_threads();
    if let Err(e) = run() {
        eprintln!("bench: {e}");
        std::process::exit(1);
    }
}
