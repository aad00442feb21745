//! Benchmark of multigrid on meshes (prints JSON lines): smoothing `(alpha Q + (1 - alpha) M) u =
//! (1 - alpha) M f` on the shared meshes, per energy and alpha, side by side in one run:
//! - `gpu-amg`: aggregation AMG (affine near-null space) set up on the CPU, V-cycle (Chebyshev
//!   degree 3) and PCG on the GPU (`--backend gpu --solver multigrid`; on a device without f64
//!   the f32 V-cycle on the GPU and the PCG on the host in f64);
//! - `cpu-amg`: the same hierarchy with symmetric Gauss-Seidel on the CPU;
//! - `cpu-direct`: the faer sparse Cholesky factorisation;
//! - `gpu-auto`: what `--backend gpu --solver auto` does: the device AMG while it converges fast
//!   (`glatt::AUTO_MESH_MAX_CYCLES`), else the direct solve, with the reason as `fallback`.
//!
//! Each to an f64 relative residual of 1e-8 (iteration cap 1000); a path that misses it prints
//! `"converged":false` with the error. Data: `f = z + y / 2 + y^2 + z^3` plus deterministic noise.
//!
//! `cargo run --release --example mesh_multigrid_bench -- [MESH ...] [--energies hessian,...] [--alphas 1e-2,1e-4] [--paths gpu-auto,...] [--precision auto|f64|f32]`
//! (default bump-domain.obj face.obj beetle.off, all three energies, alphas 1e-2 and 1e-4).

use glatt::prelude::*;
use std::time::Instant;

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn data(mesh: &TriMesh) -> Vec<f64> {
    let mut s: u64 = 5;
    mesh.positions()
        .iter()
        .map(|p| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let u = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            p[2] + 0.5 * p[1] + p[1] * p[1] + p[2].powi(3) + 0.1 * u
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Two lavapipe worker threads per core (where LP_NUM_THREADS is unset), as the glatt programs.
    glatt::gpu::configure_software_threads();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let energies: Vec<Energy> = arg(&args, "--energies")
        .unwrap_or_else(|| "hessian,laplacian,laplacian-natural".into())
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let alphas: Vec<f64> = arg(&args, "--alphas")
        .unwrap_or_else(|| "1e-2,1e-4".into())
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let wanted: Option<Vec<String>> = arg(&args, "--paths").map(|p| p.split(',').map(String::from).collect());
    let mut meshes: Vec<String> = Vec::new();
    let mut skip = false;
    for a in &args {
        if skip {
            skip = false;
        } else if a.starts_with("--") {
            skip = true;
        } else {
            meshes.push(a.clone());
        }
    }
    if meshes.is_empty() {
        meshes = vec!["bump-domain.obj".into(), "face.obj".into(), "beetle.off".into()];
    }
    let cpu = Session::new(Backend::Cpu)?;
    // `--precision f32`: the device V-cycle in f32 under the host's f64 PCG (also on devices
    // with f64); default: the adapter's (f64 where it has it).
    let precision = match arg(&args, "--precision").as_deref() {
        None | Some("auto") => glatt::gpu::Precision::Auto,
        Some("f64") => glatt::gpu::Precision::F64,
        Some("f32") => glatt::gpu::Precision::F32Refined,
        Some(p) => return Err(format!("--precision needs auto, f64 or f32, not {p}").into()),
    };
    let gpu = match Session::new(Backend::Gpu) {
        Ok(mut s) => {
            s.set_precision(precision);
            Some(s)
        }
        Err(e) => {
            eprintln!("mesh_multigrid_bench: no GPU path ({e})");
            None
        }
    };
    if let Some(name) = gpu.as_ref().and_then(Session::adapter_name) {
        let threads = glatt::gpu::software_threads().map_or("null".into(), |t| t.to_string());
        println!("{{\"adapter\":\"{name}\",\"lp_num_threads\":{threads}}}");
    }
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/meshes");
    for name in &meshes {
        let (mesh, _) = glatt::io::mesh::read_trimesh(&dir.join(name))?;
        let f = data(&mesh);
        for &energy in &energies {
            for &alpha in &alphas {
                let mut paths: Vec<(&str, &Session, SolverKind)> = vec![
                    ("cpu-direct", &cpu, SolverKind::Direct),
                    ("cpu-amg", &cpu, SolverKind::Multigrid),
                ];
                if let Some(g) = &gpu {
                    paths.push(("gpu-amg", g, SolverKind::Multigrid));
                    paths.push(("gpu-auto", g, SolverKind::Auto));
                }
                paths.retain(|(p, _, _)| wanted.as_ref().is_none_or(|w| w.iter().any(|x| x == p)));
                for (path, session, solver) in paths {
                    let opts = SolveOptions {
                        solver,
                        max_iterations: Some(1000),
                        ..SolveOptions::default()
                    };
                    let t = Instant::now();
                    let r = session.smooth(Domain::Mesh(&mesh), energy, alpha, std::slice::from_ref(&f), &opts);
                    let wall = t.elapsed().as_secs_f64();
                    let head = format!(
                        "{{\"mesh\":\"{name}\",\"vertices\":{},\"energy\":\"{energy}\",\"alpha\":{alpha:e},\"path\":\"{path}\",\"wall_s\":{wall:.4}",
                        mesh.num_vertices()
                    );
                    match r {
                        Ok(s) => {
                            let st = &s.stats;
                            println!(
                                "{head},\"converged\":true,\"preconditioner\":\"{}\",\"levels\":{},\"iterations\":{},\"inner_iterations\":{},\"relative_residual\":{:.3e},\"setup_s\":{:.4},\"solve_s\":{:.4},\"fallback\":{}}}",
                                st.preconditioner,
                                st.levels.map_or("null".into(), |l| l.to_string()),
                                st.iterations,
                                st.inner_iterations.map_or("null".into(), |k| k.to_string()),
                                st.relative_residual,
                                st.setup_seconds,
                                st.solve_seconds,
                                st.fallback
                                    .as_ref()
                                    .map_or("null".into(), |f| format!("\"{}\"", f.replace('"', "'")))
                            );
                        }
                        Err(e) => {
                            let msg = e.to_string().replace('"', "'");
                            println!("{head},\"converged\":false,\"error\":\"{msg}\"}}");
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
