//! Times the assembly of the mesh operators on a mesh (default `assets/meshes/beetle.off`) and
//! prints one JSON line per operator: `{"mesh", "vertices", "faces", "operator", "seconds", "runs"}`,
//! with `seconds` the best of `runs` timings (construction, i.e. validation and connectivity, is
//! timed separately as operator `trimesh`).
//!
//! Usage: `cargo run -p glatt-core --release --example mesh_assembly_bench [-- FILE.off [RUNS]]`.
//! Compare with `scripts/bench-libigl-assembly.py` (libigl's Python `hessian_energy`).

use glatt_core::{MassType, TriMesh};
use std::time::Instant;

/// Positions and triangles.
type RawMesh = (Vec<[f64; 3]>, Vec<[usize; 3]>);

/// Reads an ASCII OFF file (triangles only): enough for the benchmark, without glatt-io.
fn read_off(path: &str) -> Result<RawMesh, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let mut tok = text
        .lines()
        .map(|l| l.split('#').next().unwrap_or(""))
        .flat_map(str::split_whitespace);
    if tok.next() != Some("OFF") {
        return Err(format!("{path}: not an OFF file"));
    }
    let mut next = || tok.next().ok_or_else(|| format!("{path}: truncated"));
    let nv: usize = next()?.parse().map_err(|e| format!("{e}"))?;
    let nf: usize = next()?.parse().map_err(|e| format!("{e}"))?;
    next()?;
    let mut v = Vec::with_capacity(nv);
    for _ in 0..nv {
        let mut p = [0.0; 3];
        for x in &mut p {
            *x = next()?.parse().map_err(|e| format!("{e}"))?;
        }
        v.push(p);
    }
    let mut f = Vec::with_capacity(nf);
    for _ in 0..nf {
        if next()? != "3" {
            return Err(format!("{path}: only triangles are supported here"));
        }
        let mut t = [0usize; 3];
        for x in &mut t {
            *x = next()?.parse().map_err(|e| format!("{e}"))?;
        }
        f.push(t);
    }
    Ok((v, f))
}

fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..runs {
        let t = Instant::now();
        let out = f();
        best = best.min(t.elapsed().as_secs_f64());
        drop(out);
    }
    best
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let default = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/meshes/beetle.off");
    let path = args.get(1).map_or(default, String::as_str);
    let runs: usize = args.get(2).map_or(Ok(10), |s| s.parse()).map_err(|e| format!("{e}"))?;
    let (v, f) = read_off(path)?;
    let name = std::path::Path::new(path)
        .file_name()
        .map_or_else(|| path.to_string(), |s| s.to_string_lossy().into_owned());
    let mesh = TriMesh::from_xyz(&v, &f).map_err(|e| e.to_string())?;
    let print = |op: &str, s: f64| {
        println!(
            "{{\"mesh\": \"{name}\", \"vertices\": {}, \"faces\": {}, \"operator\": \"{op}\", \"seconds\": {s:.6}, \"runs\": {runs}}}",
            mesh.num_vertices(),
            mesh.num_faces()
        );
    };
    print("trimesh", best_of(runs, || TriMesh::from_xyz(&v, &f)));
    print("hessian_energy", best_of(runs, || mesh.hessian_energy()));
    print(
        "trimesh+hessian_energy",
        best_of(runs, || TriMesh::from_xyz(&v, &f).and_then(|m| m.hessian_energy())),
    );
    print("fem_hessian", best_of(runs, || mesh.fem_hessian()));
    print("cotmatrix", best_of(runs, || mesh.cotmatrix()));
    print(
        "massmatrix_voronoi",
        best_of(runs, || mesh.massmatrix(MassType::Voronoi)),
    );
    print("grad", best_of(runs, || mesh.grad()));
    print(
        "laplacian_energy_neumann",
        best_of(runs, || mesh.laplacian_energy_neumann()),
    );
    print(
        "laplacian_energy_natural",
        best_of(runs, || mesh.laplacian_energy_natural()),
    );
    Ok(())
}
