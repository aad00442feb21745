//! The `glatt` command line as users script it: round trips, statistics, bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn glatt(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_glatt"))
        .args(args)
        .env(
            "WGPU_BACKEND",
            std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "vulkan".into()),
        )
        .output()
        .expect("runs the binary")
}

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data")
        .join(name)
}

fn mesh(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/meshes")
        .join(name)
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("glatt-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `||a - b|| / ||b||`.
fn rel_l2(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    num / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

fn read_values(p: &Path) -> Vec<f64> {
    std::fs::read_to_string(p)
        .expect("output")
        .lines()
        .map(|l| l.trim().parse::<f64>().expect("number"))
        .collect()
}

/// The 24x20 fixture mask as a PNG (grey 0.5 inside, transparent outside), written once (tests
/// run in parallel: a file rewritten under a reader would be read half-written).
fn fixture_png() -> PathBuf {
    static PNG: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PNG.get_or_init(write_fixture_png).clone()
}

fn write_fixture_png() -> PathBuf {
    let path = tmp("grid24x20.png");
    let mask: Vec<bool> = std::fs::read_to_string(data("grid24x20.mask.txt"))
        .expect("mask")
        .split_whitespace()
        .map(|t| t == "1")
        .collect();
    let grid = glatt::GridDomain::new(24, 20, 1.0 / 19.0, mask).expect("mask");
    glatt::io::write_png(&path, &grid, &vec![0.5; grid.num_unknowns()]).expect("png");
    path
}

fn assert_one_line_failure(o: &Output, needle: &str) {
    assert!(!o.status.success(), "should fail");
    let err = stderr(o);
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err:?}");
    assert!(err.starts_with("glatt: error: "), "not glatt's form: {err:?}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(needle), "expected '{needle}' in {err:?}");
}

#[test]
fn smooth_image_matches_the_cholmod_fixture_and_writes_stats() {
    let png = fixture_png();
    let out = tmp("smooth.txt");
    let stats = tmp("stats.json");
    let o = glatt(&[
        "smooth",
        "--image",
        s(&png),
        "--energy",
        "hessian",
        "--alpha",
        "0.001",
        "--values",
        s(&data("grid24x20.data.txt")),
        "--spacing",
        &format!("{}", 1.0 / 19.0),
        "--backend",
        "cpu",
        "--tol",
        "1e-12",
        "--out",
        s(&out),
        "--stats-json",
        s(&stats),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let u = read_values(&out);
    let reference: Vec<f64> = std::fs::read_to_string(data("grid24x20.smooth.hessian.alpha0.001.txt"))
        .expect("fixture")
        .split_whitespace()
        .map(|t| t.parse().expect("number"))
        .collect();
    assert_eq!(u.len(), reference.len());
    let d = rel_l2(&u, &reference);
    assert!(d < 1e-10, "relative difference {d}");
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats).expect("stats")).expect("json");
    for field in [
        "backend",
        "adapter",
        "solver",
        "preconditioner",
        "iterations",
        "relative_residual",
        "setup_seconds",
        "solve_seconds",
        "unknowns",
    ] {
        assert!(json.get(field).is_some(), "missing {field} in {json}");
    }
    assert_eq!(json["backend"], "cpu");
    assert_eq!(json["solver"], "direct");
    assert_eq!(json["unknowns"], 231);
    assert!(json["relative_residual"].as_f64().expect("number") <= 1e-12);
    // Piped stderr: no progress output.
    assert!(stderr(&o).is_empty(), "{}", stderr(&o));
}

#[test]
fn png_in_png_out_and_default_luminance_data() {
    // A disk image whose luminance is a ramp; smoothing with the Hessian keeps a ramp.
    let n = 33;
    let h = 1.0 / 32.0;
    let grid = glatt::GridDomain::from_fn(n, n, h, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45).expect("disk");
    let ramp: Vec<f64> = grid.positions().iter().map(|p| 0.2 + 0.6 * p[0]).collect();
    let png = tmp("ramp.png");
    glatt::io::write_png(&png, &grid, &ramp).expect("png");
    let out = tmp("ramp-out.png");
    let o = glatt(&[
        "smooth",
        "--image",
        s(&png),
        "--energy",
        "hessian",
        "--alpha",
        "0.5",
        "--backend",
        "cpu",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = glatt::io::read_png(&out).expect("output png");
    assert_eq!(img.mask, grid.mask());
    for (a, b) in img.data().iter().zip(&ramp) {
        assert!(
            (a - b).abs() < 2e-4,
            "affine data is in the Hessian's null space: {a} vs {b}"
        );
    }
    // Text to stdout when --out is absent.
    let o = glatt(&[
        "smooth",
        "--image",
        s(&png),
        "--energy",
        "laplacian",
        "--alpha",
        "0.1",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let lines = String::from_utf8_lossy(&o.stdout).lines().count();
    assert_eq!(lines, grid.num_unknowns());
}

#[test]
fn interpolate_and_operator_on_an_image() {
    let png = fixture_png();
    let fixed = tmp("fixed.txt");
    // Three non-collinear nodes with the values of an affine function: the Hessian energy's null
    // space holds the affine functions, so its interpolant is that function at every node.
    let mask: Vec<bool> = std::fs::read_to_string(data("grid24x20.mask.txt"))
        .expect("mask")
        .split_whitespace()
        .map(|t| t == "1")
        .collect();
    let grid = glatt::GridDomain::new(24, 20, 1.0, mask).expect("mask");
    let affine: Vec<f64> = grid
        .nodes()
        .iter()
        .map(|&(r, c)| 0.5 + 0.25 * r as f64 - 0.125 * c as f64)
        .collect();
    assert_eq!(affine.len(), 231);
    let lines: String = [0usize, 115, 230]
        .iter()
        .map(|&k| format!("{k} {:?}\n", affine[k]))
        .collect();
    std::fs::write(&fixed, lines).expect("write");
    let out = tmp("interp.txt");
    let o = glatt(&[
        "interpolate",
        "--image",
        s(&png),
        "--energy",
        "hessian",
        "--fixed",
        s(&fixed),
        "--backend",
        "cpu",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let u = read_values(&out);
    assert_eq!(u.len(), 231);
    assert_eq!((u[0], u[115], u[230]), (affine[0], affine[115], affine[230]));
    let d = u.iter().zip(&affine).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(
        d < 1e-8,
        "the hessian interpolant differs from the affine function by {d:e}"
    );
    let q = tmp("q.mtx");
    let m = tmp("m.mtx");
    let o = glatt(&[
        "operator",
        "--image",
        s(&png),
        "--energy",
        "hessian",
        "--spacing",
        &format!("{}", 1.0 / 19.0),
        "--out",
        s(&q),
        "--mass",
        s(&m),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let qm = glatt::io::read_mtx(&q).expect("mtx");
    let reference = glatt::io::read_mtx(&data("grid24x20.hessian_energy.mtx")).expect("fixture");
    let d = qm.frobenius_distance(&reference).expect("same shape") / reference.frobenius_norm();
    assert!(d < 1e-12, "{d}");
    let mm = glatt::io::read_mtx(&m).expect("mtx");
    assert!((mm.get(3, 3) - 1.0 / 361.0).abs() < 1e-15);
}

#[test]
fn mesh_smoothing_writes_text_and_glb() {
    let values = data("planexy.data.txt");
    let out = tmp("planexy.txt");
    let o = glatt(&[
        "smooth",
        "--mesh",
        s(&mesh("planexy.off")),
        "--energy",
        "laplacian-natural",
        "--alpha",
        "0.01",
        "--values",
        s(&values),
        "--backend",
        "cpu",
        "--tol",
        "1e-12",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let u = read_values(&out);
    let reference = read_values(&data("planexy.smooth.laplacian-natural.alpha0.01.txt"));
    let err = u.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(err < 1e-9, "{err}");
    let glb = tmp("planexy.glb");
    let o = glatt(&[
        "smooth",
        "--mesh",
        s(&mesh("planexy.off")),
        "--energy",
        "hessian",
        "--alpha",
        "0.01",
        "--values",
        s(&values),
        "--backend",
        "cpu",
        "--out",
        s(&glb),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (doc, _, _) = gltf::import(&glb).expect("valid glb");
    let prim = doc
        .meshes()
        .next()
        .expect("mesh")
        .primitives()
        .next()
        .expect("primitive");
    assert!(prim.attributes().any(|(s, _)| s == gltf::Semantic::Colors(0)));
    assert!(prim
        .attributes()
        .any(|(s, _)| matches!(s, gltf::Semantic::Extras(ref n) if n == "_VALUE" || n == "VALUE")));
}

#[test]
fn bad_input_gives_one_clear_line_and_nonzero_exit() {
    let png = fixture_png();
    let garbage = tmp("garbage.png");
    std::fs::write(&garbage, b"this is not a png").expect("write");
    let short = tmp("short.txt");
    std::fs::write(&short, "1\n2\n3\n").expect("write");
    let bad_fixed = tmp("bad-fixed.txt");
    std::fs::write(&bad_fixed, "0 1\n9999 2\n").expect("write");
    let twice_fixed = tmp("twice-fixed.txt");
    std::fs::write(&twice_fixed, "0 1\n2 2\n2 3\n").expect("write");
    let collinear = tmp("collinear.txt");
    std::fs::write(&collinear, "100 1\n101 2\n102 3\n").expect("write");
    let planexy = mesh("planexy.off");
    let cases: Vec<(Vec<&str>, &str, i32)> = vec![
        (
            vec![
                "smooth",
                "--image",
                "/nonexistent/file.png",
                "--energy",
                "hessian",
                "--alpha",
                "0.1",
            ],
            "/nonexistent/file.png",
            1,
        ),
        (
            vec![
                "smooth",
                "--image",
                s(&garbage),
                "--energy",
                "hessian",
                "--alpha",
                "0.1",
            ],
            "not a readable PNG",
            1,
        ),
        (
            vec![
                "smooth",
                "--image",
                s(&png),
                "--energy",
                "hessian",
                "--alpha",
                "0.1",
                "--values",
                s(&short),
            ],
            "3 values",
            1,
        ),
        (
            vec![
                "interpolate",
                "--image",
                s(&png),
                "--energy",
                "hessian",
                "--fixed",
                s(&bad_fixed),
            ],
            "9999",
            1,
        ),
        (
            vec![
                "interpolate",
                "--mesh",
                s(&planexy),
                "--energy",
                "laplacian",
                "--fixed",
                s(&twice_fixed),
            ],
            "fixed index 2 is given more than once",
            1,
        ),
        (
            vec![
                "interpolate",
                "--image",
                s(&png),
                "--energy",
                "hessian",
                "--fixed",
                s(&collinear),
                "--backend",
                "cpu",
            ],
            "collinear",
            3,
        ),
        (
            vec!["smooth", "--image", s(&png), "--energy", "hessian", "--alpha", "1.5"],
            "alpha",
            2,
        ),
        (
            vec!["smooth", "--image", s(&png), "--energy", "biharmonic", "--alpha", "0.1"],
            "unknown energy",
            2,
        ),
        (
            vec![
                "smooth",
                "--image",
                s(&png),
                "--mesh",
                "x.obj",
                "--energy",
                "hessian",
                "--alpha",
                "0.1",
            ],
            "cannot be used with",
            2,
        ),
        (vec!["smooth", "--energy", "hessian", "--alpha", "0.1"], "required", 2),
        (
            vec![
                "smooth",
                "--image",
                s(&png),
                "--energy",
                "hessian",
                "--alpha",
                "0.1",
                "--backend",
                "tpu",
            ],
            "unknown backend",
            2,
        ),
        (
            vec![
                "smooth",
                "--image",
                s(&png),
                "--energy",
                "hessian",
                "--alpha",
                "0.1",
                "--tol",
                "-1",
            ],
            "tolerance",
            2,
        ),
        (
            vec!["smooth", "--mesh", s(&planexy), "--energy", "hessian", "--alpha", "0.1"],
            "--values",
            2,
        ),
        (
            vec![
                "operator",
                "--mesh",
                "/nonexistent/m.obj",
                "--energy",
                "hessian",
                "--out",
                "q.mtx",
            ],
            "/nonexistent/m.obj",
            1,
        ),
    ];
    for (args, needle, code) in cases {
        let o = glatt(&args);
        assert_one_line_failure(&o, needle);
        assert_eq!(o.status.code(), Some(code), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn gpu_backend_agrees_with_the_cpu_and_names_its_adapter() {
    let png = fixture_png();
    let spacing = format!("{}", 1.0 / 19.0);
    let values = data("grid24x20.data.txt");
    let run = |backend: &str, out: &Path, stats: &Path| {
        glatt(&[
            "smooth",
            "--image",
            s(&png),
            "--energy",
            "hessian",
            "--alpha",
            "0.01",
            "--values",
            s(&values),
            "--spacing",
            &spacing,
            "--backend",
            backend,
            "--out",
            s(out),
            "--stats-json",
            s(stats),
        ])
    };
    let (gpu_out, gpu_stats) = (tmp("gpu.txt"), tmp("gpu.json"));
    let o = run("gpu", &gpu_out, &gpu_stats);
    if !o.status.success() {
        let err = stderr(&o);
        assert!(!gpu_required(), "GPU required but: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains("gpu"), "{err}");
        eprintln!("skipping: no GPU adapter ({err})");
        return;
    }
    let (cpu_out, cpu_stats) = (tmp("cpu.txt"), tmp("cpu.json"));
    assert!(run("cpu", &cpu_out, &cpu_stats).status.success());
    let (g, c) = (read_values(&gpu_out), read_values(&cpu_out));
    let d = rel_l2(&g, &c);
    assert!(d < 1e-6, "gpu vs cpu {d}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&gpu_stats).expect("stats")).expect("json");
    assert_eq!(json["backend"], "gpu");
    assert!(json["adapter"].as_str().is_some_and(|a| !a.is_empty()), "{json}");
    assert!(json["relative_residual"].as_f64().expect("number") <= 1e-8);
}

#[test]
fn gpu_multigrid_agrees_with_cpu_multigrid() {
    // A 48x48 disk with a hole, Hessian smoothing through the GPU V-cycle (f64, and f32 inside
    // the host's f64 PCG) and the CPU one; laplacian-natural through the Schur complement
    // preconditioner, its inner solves on either.
    let n = 48;
    let grid = glatt::GridDomain::from_fn(n, n, 1.0 / 47.0, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.46 && (x - 0.62).hypot(y - 0.45) > 0.1
    })
    .expect("disk");
    let data: Vec<f64> = (0..grid.num_unknowns())
        .map(|k| ((k * 7919) % 97) as f64 / 97.0)
        .collect();
    let png = tmp("mg-disk.png");
    glatt::io::write_png(&png, &grid, &data).expect("png");
    for energy in ["hessian", "laplacian-natural"] {
        let run_with = |backend: &str, out: &Path, stats: &Path, extra: &[&str]| {
            let args = [
                "smooth",
                "--image",
                s(&png),
                "--energy",
                energy,
                "--alpha",
                "0.001",
                "--solver",
                "multigrid",
                "--backend",
                backend,
                "--out",
                s(out),
                "--stats-json",
                s(stats),
            ];
            glatt(&[&args[..], extra].concat())
        };
        let run = |backend: &str, out: &Path, stats: &Path| run_with(backend, out, stats, &[]);
        let (gpu_out, gpu_stats) = (
            tmp(&format!("mg-gpu-{energy}.txt")),
            tmp(&format!("mg-gpu-{energy}.json")),
        );
        let o = run("gpu", &gpu_out, &gpu_stats);
        if !o.status.success() {
            let err = stderr(&o);
            // No usable GPU shows on the first energy; a later failure is a failure.
            assert!(!gpu_required() && energy == "hessian", "GPU run failed: {err}");
            eprintln!("skipping: {err}");
            return;
        }
        let (cpu_out, cpu_stats) = (
            tmp(&format!("mg-cpu-{energy}.txt")),
            tmp(&format!("mg-cpu-{energy}.json")),
        );
        let o = run("cpu", &cpu_out, &cpu_stats);
        assert!(o.status.success(), "{}", stderr(&o));
        // The other arithmetic than `auto`'s: on lavapipe (GLATT_REQUIRE_GPU; it has SHADER_F64)
        // `auto` is the f32 V-cycle inside the host's f64 PCG, so f64 here; elsewhere f32 (what
        // adapters without f64 run).
        let other = if gpu_required() { "f64" } else { "f32" };
        let (other_out, other_stats) = (
            tmp(&format!("mg-gpu-{other}-{energy}.txt")),
            tmp(&format!("mg-gpu-{other}-{energy}.json")),
        );
        let o = run_with("gpu", &other_out, &other_stats, &["--precision", other]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
        let (g, c) = (read_values(&gpu_out), read_values(&cpu_out));
        let d = rel_l2(&g, &c);
        assert!(d < 1e-6, "gpu vs cpu multigrid {d}");
        let d = rel_l2(&read_values(&other_out), &c);
        assert!(d < 1e-6, "gpu {other} vs cpu multigrid {d}");
        // `--precision auto` on the GPU: f64 on a hardware adapter with SHADER_F64, else f32
        // (software adapters such as lavapipe, which GLATT_REQUIRE_GPU runs on).
        let (auto_gpu, other_gpu): (&[&str], &[&str]) = if gpu_required() {
            (&["f32+refinement"], &["f64"])
        } else {
            (&["f64", "f32+refinement"], &["f32+refinement"])
        };
        for (path, backend, precisions) in [
            (&gpu_stats, "gpu", auto_gpu),
            (&other_stats, "gpu", other_gpu),
            (&cpu_stats, "cpu", &["f64"][..]),
        ] {
            let json: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(path).expect("stats")).expect("json");
            assert_eq!(json["backend"], backend);
            assert!(
                json["precision"].as_str().is_some_and(|p| precisions.contains(&p)),
                "{json}"
            );
            assert_eq!(json["solver"], "multigrid");
            assert!(json["levels"].as_u64().is_some_and(|l| l >= 2), "{json}");
            assert!(
                json["iterations"].as_u64().is_some_and(|i| (1..=40).contains(&i)),
                "{json}"
            );
            assert!(json["relative_residual"].as_f64().expect("number") <= 1e-8);
            if energy == "laplacian-natural" {
                assert!(
                    json["preconditioner"]
                        .as_str()
                        .is_some_and(|p| p.starts_with("schur-complement")),
                    "{json}"
                );
                assert!(json["inner_iterations"].as_u64().is_some_and(|k| k >= 1), "{json}");
            } else {
                assert!(json["inner_iterations"].is_null(), "{json}");
            }
            assert!(json["fallback"].is_null(), "{json}");
        }
    }
}

/// `--backend gpu` with the default `--solver auto` on beetle, whose sliver triangles make the
/// device AMG too slow: the direct solve answers, a warning and `fallback` in the stats say why.
#[test]
fn requested_gpu_auto_falls_back_to_the_direct_solver_on_sliver_meshes() {
    let beetle = mesh("beetle.off");
    let text = std::fs::read_to_string(&beetle).expect("beetle");
    let values = tmp("beetle-values.txt");
    // OFF: the header, the vertex and face counts, then x y z per vertex.
    let words: Vec<&str> = text.split_whitespace().collect();
    let vertices: usize = words[1].parse().expect("vertex count");
    let coords: Vec<f64> = words[4..4 + 3 * vertices]
        .iter()
        .map(|t| t.parse().expect("coordinate"))
        .collect();
    let f: Vec<String> = coords.chunks(3).map(|p| format!("{}", p[2] + 0.5 * p[1])).collect();
    std::fs::write(&values, f.join("\n") + "\n").expect("values");
    let (out, stats) = (tmp("beetle-out.txt"), tmp("beetle-stats.json"));
    let o = glatt(&[
        "smooth",
        "--mesh",
        s(&beetle),
        "--values",
        s(&values),
        "--energy",
        "hessian",
        "--alpha",
        "1e-2",
        "--backend",
        "gpu",
        "--accept-roundoff",
        "--out",
        s(&out),
        "--stats-json",
        s(&stats),
    ]);
    let err = stderr(&o);
    if !o.status.success() && !gpu_required() && err.contains("no GPU adapter") {
        eprintln!("skipping: {err}");
        return;
    }
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("glatt: warning: auto: the device AMG") && err.contains("direct solver"),
        "{err}"
    );
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats).expect("stats")).expect("json");
    assert_eq!(
        (json["backend"].as_str(), json["solver"].as_str()),
        (Some("cpu"), Some("direct")),
        "{json}"
    );
    assert!(
        json["fallback"].as_str().is_some_and(|w| w.contains("predicts")),
        "{json}"
    );
    assert_eq!(read_values(&out).len(), vertices);
}

#[test]
fn a_tolerance_below_the_roundoff_floor_fails_naming_it_or_is_accepted_on_request() {
    // 1e-17 lies below what rounding the solution to f64 leaves on any of these systems.
    let png = fixture_png();
    let stats = tmp("roundoff.json");
    let strict = ["--tol", "1e-17", "--out", "/dev/null"];
    let o = glatt(&smooth_image(&png, &strict));
    assert_one_line_failure(&o, "round-off floor");
    assert_eq!(o.status.code(), Some(3));
    let lenient = [&strict[..], &["--accept-roundoff", "--stats-json", s(&stats)]].concat();
    let o = glatt(&smooth_image(&png, &lenient));
    assert!(o.status.success(), "{}", stderr(&o));
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats).expect("stats")).expect("json");
    let floor = json["roundoff_floor"].as_f64().expect("the floor is reported");
    let residual = json["relative_residual"].as_f64().expect("number");
    assert!(residual > 1e-17 && residual <= 2.0 * floor, "{json}");
}

/// Whether `GLATT_REQUIRE_GPU` asks for the GPU tests to run (set to anything but `0` or empty, as
/// in glatt-gpu's and the facade's tests).
fn gpu_required() -> bool {
    std::env::var("GLATT_REQUIRE_GPU").is_ok_and(|v| !v.is_empty() && v != "0")
}

#[test]
fn failures_found_by_fuzzing_stay_one_clear_line() {
    let png = fixture_png();
    // A mesh with an isolated vertex (a warning) and a values file of the wrong length (the
    // error): the failure is the error line alone.
    let obj = tmp("isolated.obj");
    std::fs::write(
        &obj,
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 0.5 0\nv 5 5 5\nf 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\n",
    )
    .expect("write");
    let vals = tmp("isolated-values.txt");
    std::fs::write(&vals, "1\n2\n3\n").expect("write");
    let o = glatt(&smooth_mesh_values(&obj, &vals, "0.1", &[]));
    assert_one_line_failure(&o, "3 values");
    assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
    // Negative numbers reach the range checks (exit 2, bad command line).
    let o = glatt(&[
        "smooth",
        "--image",
        s(&png),
        "--energy",
        "hessian",
        "--alpha",
        "-1e-3",
        "--backend",
        "cpu",
    ]);
    assert_one_line_failure(&o, "open interval (0, 1)");
    assert_eq!(o.status.code(), Some(2));
    // Missing options are named.
    let o = glatt(&["smooth", "--energy", "hessian"]);
    assert_one_line_failure(&o, "--alpha");
    assert_eq!(o.status.code(), Some(2));
    // A bad --spacing is a bad command line; one outside f64's range writes no NaN matrix.
    let o = glatt(&operator_with_spacing(&png, "0", "/dev/null"));
    assert_one_line_failure(&o, "--spacing");
    assert_eq!(o.status.code(), Some(2));
    let q = tmp("q-huge-spacing.mtx");
    let o = glatt(&operator_with_spacing(&png, "1e300", s(&q)));
    assert_one_line_failure(&o, "non-finite");
    assert_eq!(o.status.code(), Some(1));
    // Data values whose products overflow f64 (the iterative solver used to restart forever,
    // then failed at once): the right-hand side is scaled by a power of two, so they solve.
    let big = tmp("big-values.txt");
    std::fs::write(&big, "1e308\n-1e308\n1e308\n-1e308\n1e308\n0\n").expect("write");
    let big_out = tmp("big-values-out.txt");
    let o = glatt(
        &[
            &smooth_mesh_values(&obj, &big, "0.01", &["--solver", "pcg"])[..],
            &["--out", s(&big_out)],
        ]
        .concat(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let u = read_values(&big_out);
    assert!(
        u.len() == 6 && u.iter().all(|v| v.is_finite() && v.abs() <= 1e308),
        "{u:?}"
    );
    // A result that cannot be written is a failure, not a silent success.
    if Path::new("/dev/full").exists() {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_glatt"))
            .args(smooth_image(&png, &[]))
            .stdout(std::fs::File::create("/dev/full").expect("/dev/full"))
            .output()
            .expect("runs");
        assert_one_line_failure(&out, "writing the result");
        assert_eq!(out.status.code(), Some(1));
    }
}

/// `smooth --mesh obj --energy hessian --alpha alpha --values values --backend cpu` and `extra`.
fn smooth_mesh_values<'a>(obj: &'a Path, values: &'a Path, alpha: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "smooth",
        "--mesh",
        s(obj),
        "--energy",
        "hessian",
        "--alpha",
        alpha,
        "--values",
        s(values),
        "--backend",
        "cpu",
    ];
    a.extend_from_slice(extra);
    a
}

/// `operator --image png --energy hessian --spacing spacing --out out`.
fn operator_with_spacing<'a>(png: &'a Path, spacing: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "operator",
        "--image",
        s(png),
        "--energy",
        "hessian",
        "--spacing",
        spacing,
        "--out",
        out,
    ]
}

/// `smooth --image png --energy hessian --alpha 0.1 --backend cpu` and `extra`.
fn smooth_image<'a>(png: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "smooth",
        "--image",
        s(png),
        "--energy",
        "hessian",
        "--alpha",
        "0.1",
        "--backend",
        "cpu",
    ];
    a.extend_from_slice(extra);
    a
}

/// Data of 1e-200 and 1e200 (whose squares leave f64) give the scaled fixture on every solver and
/// backend, never zeros reported as converged.
#[test]
fn extreme_data_scales_give_the_scaled_solution() {
    let f = read_values(&data("planexy.data.txt"));
    let reference = read_values(&data("planexy.smooth.hessian.alpha0.01.txt"));
    for scale in [1e-200, 1e200] {
        let values = tmp(&format!("planexy-{scale:e}.txt"));
        let text: Vec<String> = f.iter().map(|v| format!("{:e}", v * scale)).collect();
        std::fs::write(&values, text.join("\n") + "\n").expect("values");
        for (backend, solver) in [
            ("cpu", "direct"),
            ("cpu", "pcg"),
            ("cpu", "multigrid"),
            ("gpu", "pcg"),
            ("gpu", "multigrid"),
        ] {
            let out = tmp(&format!("planexy-{scale:e}-{backend}-{solver}.txt"));
            let o = glatt(&[
                "smooth",
                "--mesh",
                s(&mesh("planexy.off")),
                "--energy",
                "hessian",
                "--alpha",
                "0.01",
                "--values",
                s(&values),
                "--backend",
                backend,
                "--solver",
                solver,
                "--out",
                s(&out),
            ]);
            let err = stderr(&o);
            let no_gpu = err.contains("no GPU adapter") || err.contains("SHADER_F64");
            if backend == "gpu" && !o.status.success() && !gpu_required() && no_gpu {
                continue;
            }
            assert!(o.status.success(), "{scale:e} {backend} {solver}: {err}");
            let u: Vec<f64> = read_values(&out).iter().map(|v| v / scale).collect();
            let d = u.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(d < 1e-7, "{scale:e} {backend} {solver}: {d:e}");
        }
    }
}

/// `--precision f32` names what it applies to when the solve ran in f64 (on the CPU: `auto`
/// takes the direct solver for this image, on lavapipe too).
#[test]
fn an_unused_precision_is_a_warning() {
    let png = fixture_png();
    let o = glatt(&smooth_image(&png, &["--precision", "f32", "--out", "/dev/null"]));
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning: --precision f32 applies to the GPU's solvers only"),
        "{err}"
    );
}

/// `operator` checks the common options like the other commands (a malformed one exits 2),
/// writes `--stats-json` (no solve: solver `none`, the assembly as set-up) and refuses `--mass`
/// naming the `--out` file.
#[test]
fn operator_checks_common_options_and_writes_stats() {
    let png = fixture_png();
    let q = tmp("op-q.mtx");
    let base = operator_with_spacing(&png, "0.05", s(&q));
    for bad in [
        ["--backend", "bogus"],
        ["--solver", "bogus"],
        ["--precision", "f16"],
        ["--tol", "-1"],
    ] {
        let o = glatt(&[&base[..], &bad[..]].concat());
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", stderr(&o));
    }
    let o = glatt(&[&base[..], &["--mass", s(&q)]].concat());
    assert_one_line_failure(&o, "same file");
    assert_eq!(o.status.code(), Some(2));
    let stats = tmp("op-stats.json");
    let o = glatt(&[&base[..], &["--stats-json", s(&stats)]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats).expect("stats")).expect("json");
    assert_eq!(
        (json["command"].as_str(), json["solver"].as_str()),
        (Some("operator"), Some("none")),
        "{json}"
    );
    let n = glatt::io::read_mtx(&q).expect("mtx").nrows();
    assert_eq!(json["unknowns"].as_u64(), Some(n as u64));
}
