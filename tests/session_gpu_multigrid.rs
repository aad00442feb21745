//! `Session` with the GPU backend and `SolverKind::Multigrid`: the V-cycle on the device for grid
//! smoothing and interpolation agrees with the CPU direct solver; `--solver auto` on a requested
//! GPU takes it for grid `laplacian` too.

mod common;

use common::rel;
use glatt::prelude::*;

fn gpu_session() -> Option<Session> {
    common::gpu_session(Backend::Gpu, true)
}

/// The stats of a solve by the device V-cycle (Chebyshev smoothing) PCG.
fn assert_device_vcycle(stats: &SolveStats) {
    assert_eq!(stats.backend, "gpu");
    assert_eq!(stats.solver, "multigrid");
    assert!(
        stats.preconditioner.ends_with("(chebyshev, gpu)"),
        "{}",
        stats.preconditioner
    );
}

fn disk(n: usize) -> GridDomain {
    GridDomain::from_fn(n, n, 1.0 / (n - 1) as f64, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.46 && (x - 0.35).hypot(y - 0.55) > 0.08
    })
    .expect("disk")
}

/// Smooth data with a little oscillation on `g`'s nodes.
fn smooth_data(g: &GridDomain) -> Vec<f64> {
    g.positions()
        .iter()
        .map(|p| (5.0 * p[0]).sin() * p[1] + 0.1 * (37.0 * p[0]).cos())
        .collect()
}

#[test]
fn gpu_multigrid_smoothing_and_interpolation_match_the_direct_solver() {
    let Some(gpu) = gpu_session() else { return };
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let g = disk(40);
    let f = smooth_data(&g);
    let mg = SolveOptions {
        solver: SolverKind::Multigrid,
        ..SolveOptions::default()
    };
    let direct = SolveOptions {
        solver: SolverKind::Direct,
        ..SolveOptions::default()
    };
    let a = gpu
        .smooth(Domain::Grid(&g), Energy::Hessian, 1e-3, std::slice::from_ref(&f), &mg)
        .expect("gpu mg");
    assert_device_vcycle(&a.stats);
    assert!(a.stats.levels.is_some_and(|l| l >= 2));
    assert!(a.stats.relative_residual <= 1e-8);
    let b = cpu
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            1e-3,
            std::slice::from_ref(&f),
            &direct,
        )
        .expect("direct");
    assert!(rel(&a.values[0], &b.values[0]) < 1e-6);

    let fixed: Vec<usize> = (0..g.num_unknowns()).filter(|&k| !g.is_hessian_interior(k)).collect();
    let vals: Vec<f64> = fixed.iter().map(|&k| f[k]).collect();
    let a = gpu
        .interpolate(
            Domain::Grid(&g),
            Energy::Hessian,
            &fixed,
            std::slice::from_ref(&vals),
            &mg,
        )
        .expect("gpu mg interpolation");
    assert_device_vcycle(&a.stats);
    let b = cpu
        .interpolate(
            Domain::Grid(&g),
            Energy::Hessian,
            &fixed,
            std::slice::from_ref(&vals),
            &direct,
        )
        .expect("direct");
    assert!(rel(&a.values[0], &b.values[0]) < 1e-6);
    for &k in &fixed {
        assert_eq!(a.values[0][k], f[k], "fixed values are kept");
    }
}

#[test]
fn gpu_amg_smooths_and_interpolates_meshes_like_the_direct_solver() {
    let Some(gpu) = gpu_session() else { return };
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/meshes/bump-domain.obj");
    let (mesh, _) = glatt::io::mesh::read_trimesh(&path).expect("bump-domain.obj");
    let f: Vec<f64> = mesh
        .positions()
        .iter()
        .map(|p| p[2] + 0.3 * (17.0 * p[0]).sin())
        .collect();
    let mg = SolveOptions {
        solver: SolverKind::Multigrid,
        ..SolveOptions::default()
    };
    let direct = SolveOptions {
        solver: SolverKind::Direct,
        ..SolveOptions::default()
    };
    // A smoother across two alphas: the device AMG is rebuilt in place, answers match direct.
    let mut smoother = gpu.smoother(Domain::Mesh(&mesh), Energy::Hessian).expect("set up");
    for alpha in [1e-2, 2e-2] {
        let a = smoother
            .solve(alpha, std::slice::from_ref(&f), &mg, &mut |_| true)
            .expect("gpu amg");
        assert_eq!(a.stats.backend, "gpu");
        assert_eq!(a.stats.solver, "multigrid");
        assert!(a.stats.preconditioner.starts_with("amg"), "{}", a.stats.preconditioner);
        assert!(a.stats.iterations <= 60, "{} iterations", a.stats.iterations);
        assert!(a.stats.relative_residual <= 1e-8);
        let b = cpu
            .smooth(
                Domain::Mesh(&mesh),
                Energy::Hessian,
                alpha,
                std::slice::from_ref(&f),
                &direct,
            )
            .expect("direct");
        assert!(rel(&a.values[0], &b.values[0]) < 1e-6, "alpha {alpha}");
    }
    // `laplacian`: the screened Poisson preconditioner with device AMG V-cycles of
    // sqrt(1 - alpha) M - sqrt(alpha) L, refilled in place for a new alpha.
    let mut smoother = gpu.smoother(Domain::Mesh(&mesh), Energy::Laplacian).expect("set up");
    for alpha in [1e-2, 2e-2] {
        let a = smoother
            .solve(alpha, std::slice::from_ref(&f), &mg, &mut |_| true)
            .expect("gpu screened Poisson");
        assert_eq!(
            (a.stats.backend.as_str(), a.stats.preconditioner.as_str()),
            ("gpu", "screened-poisson amg (chebyshev, gpu)")
        );
        assert!(a.stats.iterations <= 40, "{} iterations", a.stats.iterations);
        assert!(a.stats.relative_residual <= 1e-8);
        let b = cpu
            .smooth(
                Domain::Mesh(&mesh),
                Energy::Laplacian,
                alpha,
                std::slice::from_ref(&f),
                &direct,
            )
            .expect("direct");
        assert!(rel(&a.values[0], &b.values[0]) < 1e-6, "alpha {alpha}");
    }
    // Interpolation: boundary values fixed, the reduced system on the device.
    let fixed: Vec<usize> = mesh.boundary_vertices();
    let vals: Vec<f64> = fixed.iter().map(|&k| f[k]).collect();
    let a = gpu
        .interpolate(
            Domain::Mesh(&mesh),
            Energy::Hessian,
            &fixed,
            std::slice::from_ref(&vals),
            &mg,
        )
        .expect("gpu amg interpolation");
    assert_device_vcycle(&a.stats);
    let b = cpu
        .interpolate(
            Domain::Mesh(&mesh),
            Energy::Hessian,
            &fixed,
            std::slice::from_ref(&vals),
            &direct,
        )
        .expect("direct interpolation");
    assert!(rel(&a.values[0], &b.values[0]) < 1e-6);
}

#[test]
fn requested_gpu_smooths_grid_laplacian_with_the_device_vcycle() {
    // `--backend gpu --solver auto` on a grid `laplacian` system: the device multigrid (the
    // screened Poisson preconditioner, two V-cycles of sqrt(1 - alpha) M - sqrt(alpha) K per
    // iteration), not Jacobi-PCG; same answer as the direct solve.
    let Some(gpu) = gpu_session() else { return };
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let g = disk(48);
    let f: Vec<f64> = g.positions().iter().map(|p| (4.0 * p[0]).cos() + p[1] * p[1]).collect();
    let data = std::slice::from_ref(&f);
    let a = gpu
        .smooth(
            Domain::Grid(&g),
            Energy::Laplacian,
            1e-3,
            data,
            &SolveOptions::default(),
        )
        .expect("gpu auto");
    assert_eq!(
        (a.stats.backend.as_str(), a.stats.solver.as_str()),
        ("gpu", "multigrid")
    );
    assert_eq!(a.stats.preconditioner, "screened-poisson multigrid (chebyshev, gpu)");
    assert!(
        a.stats.relative_residual <= 1e-8 && a.stats.iterations <= 30,
        "{:?}",
        a.stats
    );
    let direct = SolveOptions {
        solver: SolverKind::Direct,
        ..SolveOptions::default()
    };
    let b = cpu
        .smooth(Domain::Grid(&g), Energy::Laplacian, 1e-3, data, &direct)
        .expect("direct");
    assert!(rel(&a.values[0], &b.values[0]) < 1e-6);
}

#[test]
fn gpu_multigrid_names_and_on_request_accepts_the_roundoff_floor() {
    // hessian at 128^2 and alpha 0.5: the f64 floor lies above 1e-8 (see glatt-core's
    // multigrid tests). Strict: NotConverged naming the floor, after a few restarts at most;
    // accept_roundoff: the device V-cycle's solution at the floor, reported.
    let Some(gpu) = gpu_session() else { return };
    let g = disk(128);
    let f = smooth_data(&g);
    let strict = SolveOptions {
        solver: SolverKind::Multigrid,
        ..SolveOptions::default()
    };
    let err = gpu
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            0.5,
            std::slice::from_ref(&f),
            &strict,
        )
        .expect_err("1e-8 lies below the floor");
    let GlattError::NotConverged {
        roundoff_floor: Some(floor),
        relative_residual,
        ..
    } = err
    else {
        panic!("expected NotConverged at the floor, got {err:?}");
    };
    assert!(
        floor > 1e-8 && relative_residual <= 2.0 * floor,
        "{relative_residual:e} {floor:e}"
    );
    let lenient = SolveOptions {
        accept_roundoff: true,
        ..strict
    };
    let s = gpu
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            0.5,
            std::slice::from_ref(&f),
            &lenient,
        )
        .expect("accepted at the floor");
    assert_device_vcycle(&s.stats);
    let at = s.stats.roundoff_floor.expect("the floor is reported");
    assert!(
        s.stats.relative_residual > 1e-8 && s.stats.relative_residual <= 2.0 * at,
        "{:?}",
        s.stats
    );
}

/// `laplacian-natural` on the device (`--backend gpu`, auto and multigrid): the Schur complement
/// preconditioner, its inner solves by the device V-cycle of `Sigma`, on a grid and on a mesh,
/// across two alphas of one smoother (the device values rewritten in place); a few outer
/// iterations, the same answer as the direct solve.
#[test]
fn gpu_smooths_laplacian_natural_with_the_device_schur_complement() {
    let Some(gpu) = gpu_session() else { return };
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let g = disk(48);
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/meshes/bump-domain.obj");
    let (mesh, _) = glatt::io::mesh::read_trimesh(&path).expect("bump-domain.obj");
    let grid_f: Vec<f64> = g
        .positions()
        .iter()
        .map(|p| (4.0 * p[0]).cos() + p[1] * p[1] + 0.2 * (31.0 * p[0] * p[1]).sin())
        .collect();
    let mesh_f: Vec<f64> = mesh
        .positions()
        .iter()
        .map(|p| p[2] + 0.3 * (17.0 * p[0]).sin())
        .collect();
    let direct = SolveOptions {
        solver: SolverKind::Direct,
        ..SolveOptions::default()
    };
    for (domain, f, solver) in [
        (Domain::Grid(&g), &grid_f, SolverKind::Auto),
        (Domain::Mesh(&mesh), &mesh_f, SolverKind::Multigrid),
    ] {
        let opts = SolveOptions {
            solver,
            ..SolveOptions::default()
        };
        let mut smoother = gpu.smoother(domain, Energy::LaplacianNatural).expect("set up");
        for alpha in [1e-3, 1e-2] {
            let a = smoother
                .solve(alpha, std::slice::from_ref(f), &opts, &mut |_| true)
                .expect("device schur complement");
            assert_device_vcycle(&a.stats);
            assert!(a.stats.preconditioner.starts_with("schur-complement"), "{:?}", a.stats);
            let inner = a.stats.inner_iterations.expect("inner iterations");
            assert!(
                a.stats.relative_residual <= 1e-8
                    && a.stats.iterations <= 3
                    && (1..=60 * a.stats.iterations.max(1)).contains(&inner),
                "alpha {alpha}: {:?}",
                a.stats
            );
            let b = cpu
                .smooth(
                    domain,
                    Energy::LaplacianNatural,
                    alpha,
                    std::slice::from_ref(f),
                    &direct,
                )
                .expect("direct");
            let d = rel(&a.values[0], &b.values[0]);
            assert!(d < 1e-6, "alpha {alpha}: {d:e}");
        }
    }
}

/// A `laplacian-natural` grid without interior unknowns (two rows: `Q_Ln = 0`, the system is
/// `(1 - alpha) M`): auto on a requested GPU solves it (Jacobi-PCG) instead of failing in the
/// Schur complement, which needs interior unknowns; the answer is the data itself.
#[test]
fn gpu_auto_smooths_laplacian_natural_without_interior_unknowns() {
    let Some(gpu) = gpu_session() else { return };
    let g = GridDomain::new(2, 30, 1.0 / 29.0, vec![true; 60]).expect("strip");
    assert!(g.laplacian_interior().is_empty());
    let f: Vec<f64> = g.positions().iter().map(|p| (5.0 * p[0]).sin() + p[1]).collect();
    let s = gpu
        .smooth(
            Domain::Grid(&g),
            Energy::LaplacianNatural,
            1e-2,
            std::slice::from_ref(&f),
            &SolveOptions::default(),
        )
        .expect("auto on the gpu");
    assert_eq!(s.stats.backend, "gpu");
    assert!(rel(&s.values[0], &f) < 1e-6, "{:?}", s.stats);
}

/// `auto` on a requested GPU keeps a mesh on the device AMG only while it converges fast
/// (`glatt::AUTO_MESH_MAX_CYCLES`): bump-domain stays there; on beetle, whose sliver triangles
/// defeat aggregation, the reduction over iterations 10-20 predicts more than the budget, so
/// the smoother solves directly, says why, and goes direct at once for the next alpha.
#[test]
fn requested_gpu_auto_solves_sliver_meshes_directly() {
    let Some(gpu) = gpu_session() else { return };
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let auto = SolveOptions {
        accept_roundoff: true,
        ..SolveOptions::default()
    };
    let direct = SolveOptions {
        solver: SolverKind::Direct,
        ..auto
    };
    let load = |name: &str| {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("assets/meshes")
            .join(name);
        glatt::io::mesh::read_trimesh(&path).expect(name).0
    };
    let data = |mesh: &TriMesh| -> Vec<f64> {
        mesh.positions()
            .iter()
            .map(|p| p[2] + 0.5 * p[1] + 0.05 * (31.0 * p[0]).sin())
            .collect()
    };
    let bump = load("bump-domain.obj");
    let f = data(&bump);
    let a = gpu
        .smooth(
            Domain::Mesh(&bump),
            Energy::Hessian,
            1e-2,
            std::slice::from_ref(&f),
            &auto,
        )
        .expect("bump");
    assert_device_vcycle(&a.stats);
    assert_eq!(a.stats.fallback, None);
    // A cancel by the caller under the watch is the caller's: no fallback.
    let cancelled = gpu.smooth_with_progress(
        Domain::Mesh(&bump),
        Energy::Hessian,
        1e-2,
        std::slice::from_ref(&f),
        &auto,
        &mut |p| p.iterations < 5,
    );
    assert!(
        matches!(cancelled, Err(GlattError::Cancelled { iterations: 5 })),
        "{cancelled:?}"
    );

    let beetle = load("beetle.off");
    let f = data(&beetle);
    let mut smoother = gpu.smoother(Domain::Mesh(&beetle), Energy::Hessian).expect("set up");
    let mut first: Option<String> = None;
    for alpha in [1e-2, 2e-2] {
        let mut device_iterations = 0;
        let a = smoother
            .solve(alpha, std::slice::from_ref(&f), &auto, &mut |p| {
                device_iterations = device_iterations.max(p.iterations);
                true
            })
            .expect("beetle");
        assert_eq!((a.stats.backend.as_str(), a.stats.solver.as_str()), ("cpu", "direct"));
        let why = a.stats.fallback.clone().expect("a fallback");
        assert!(why.contains("predicts") && why.contains("direct solver"), "{why}");
        // The first alpha tries the device for 20 iterations (the watch stops the 20th before
        // the caller hears of it); the next one goes direct at once with the same reason (the
        // direct solve reports no iterations beyond its refinement).
        match &first {
            None => assert_eq!(device_iterations, 19),
            Some(reason) => assert!(device_iterations < 10 && why == *reason, "{device_iterations} {why}"),
        }
        first.get_or_insert(why);
        let b = cpu
            .smooth(
                Domain::Mesh(&beetle),
                Energy::Hessian,
                alpha,
                std::slice::from_ref(&f),
                &direct,
            )
            .expect("direct");
        assert!(rel(&a.values[0], &b.values[0]) < 1e-6, "alpha {alpha}");
        // The device V-cycle is dropped, and the next alpha does not try it again.
        let state = format!("{smoother:?}");
        assert!(
            state.contains("auto_cpu: Some(\"auto: the device AMG reduced"),
            "{state}"
        );
        assert!(state.contains("gpu_vcycle: false"), "{state}");
    }
}

/// A grid with more unknowns than one dispatch reaches (a device capped at 4 workgroups per
/// dimension): an explicit device multigrid is the typed DeviceLimit, `auto` solves on the CPU
/// and says why.
#[test]
fn requested_gpu_auto_solves_problems_beyond_the_dispatch_limits_on_the_cpu() {
    let Some(_) = gpu_session() else { return };
    let small = glatt::gpu::GpuContext::new(&glatt::gpu::GpuOptions {
        max_workgroups_per_dimension: Some(4),
        ..Default::default()
    })
    .expect("a device with a small dispatch limit");
    let gpu = Session::with_gpu(small);
    let g = disk(64);
    let f: Vec<f64> = (0..g.num_unknowns()).map(|k| g.position(k)[1]).collect();
    let mg = SolveOptions {
        solver: SolverKind::Multigrid,
        ..SolveOptions::default()
    };
    let e = gpu
        .smooth(Domain::Grid(&g), Energy::Hessian, 1e-3, std::slice::from_ref(&f), &mg)
        .expect_err("too many rows per dispatch");
    assert!(matches!(e, GlattError::DeviceLimit { unit: "rows", .. }), "{e}");
    let a = gpu
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            1e-3,
            std::slice::from_ref(&f),
            &SolveOptions::default(),
        )
        .expect("solved on the CPU");
    assert_eq!(a.stats.backend, "cpu");
    let why = a.stats.fallback.as_deref().expect("the reason");
    assert!(why.contains("problem too large"), "{why}");
    assert!(a.stats.relative_residual <= 1e-8);
}

/// A problem beyond the device's limits (here a device capped at 64 KiB per buffer): `auto`
/// solves it on the CPU and says why (a smoother then stays there); an explicit GPU solver
/// returns the typed error.
#[test]
fn requested_gpu_auto_solves_problems_beyond_the_device_limits_on_the_cpu() {
    let Some(_) = gpu_session() else { return };
    let small = glatt::gpu::GpuContext::new(&glatt::gpu::GpuOptions {
        max_buffer_bytes: Some(64 << 10),
        ..Default::default()
    })
    .expect("a device with small limits");
    let gpu = Session::with_gpu(small);
    let g = disk(64);
    let f: Vec<f64> = (0..g.num_unknowns())
        .map(|k| g.position(k)[0] + 0.1 * (k % 7) as f64)
        .collect();
    let mut smoother = gpu.smoother(Domain::Grid(&g), Energy::Hessian).expect("set up");
    for alpha in [1e-3, 2e-3] {
        let a = smoother
            .solve(alpha, std::slice::from_ref(&f), &SolveOptions::default(), &mut |_| true)
            .expect("solved on the CPU");
        assert_eq!(a.stats.backend, "cpu");
        let why = a.stats.fallback.as_deref().expect("the reason");
        assert!(
            why.contains("problem too large") && why.contains("solved on the CPU"),
            "{why}"
        );
        assert!(a.stats.relative_residual <= 1e-8);
        assert!(format!("{smoother:?}").contains("auto_cpu: Some"), "stays on the CPU");
    }
    let mg = SolveOptions {
        solver: SolverKind::Multigrid,
        ..SolveOptions::default()
    };
    let e = gpu
        .smooth(Domain::Grid(&g), Energy::Hessian, 1e-3, std::slice::from_ref(&f), &mg)
        .expect_err("too large");
    assert!(matches!(e, GlattError::DeviceLimit { .. }), "{e}");
    // Interpolation likewise.
    let fixed: Vec<usize> = (0..g.num_unknowns()).filter(|&k| !g.is_hessian_interior(k)).collect();
    let vals: Vec<f64> = fixed.iter().map(|&k| f[k]).collect();
    let a = gpu
        .interpolate(
            Domain::Grid(&g),
            Energy::Hessian,
            &fixed,
            &[vals],
            &SolveOptions::default(),
        )
        .expect("interpolated on the CPU");
    assert!(a.stats.backend == "cpu" && a.stats.fallback.is_some(), "{:?}", a.stats);
}

/// A solve beyond the device's limits (a device capped at 16 KiB per buffer, below the device
/// V-cycle's coarsest inverse): `auto` solves it on the CPU and says why, and the smoother's later
/// `auto` solves go there at once.
#[test]
fn a_solve_beyond_the_device_limits_falls_back_to_the_cpu_under_auto() {
    let Some(_) = common::gpu_session(Backend::Gpu, false) else {
        return;
    };
    let small = glatt::gpu::GpuContext::new(&glatt::gpu::GpuOptions {
        max_buffer_bytes: Some(16 << 10),
        ..Default::default()
    })
    .expect("a device with small limits");
    let gpu = Session::with_gpu(small);
    let g = disk(48);
    let data: Vec<Vec<f64>> = (0..4)
        .map(|s| {
            (0..g.num_unknowns())
                .map(|k| g.position(k)[0] + 0.1 * ((k + s) % 7) as f64)
                .collect()
        })
        .collect();
    let mut smoother = gpu.smoother(Domain::Grid(&g), Energy::Laplacian).expect("set up");
    let four = smoother
        .solve(1e-3, &data, &SolveOptions::default(), &mut |_| true)
        .expect("solved on the CPU");
    assert_eq!(four.stats.backend, "cpu");
    let why = four.stats.fallback.as_deref().expect("the reason");
    assert!(why.contains("problem too large"), "{why}");
    assert!(four.stats.relative_residual <= 1e-8);
    let again = smoother
        .solve(2e-3, &data, &SolveOptions::default(), &mut |_| true)
        .expect("solved on the CPU");
    assert_eq!(again.stats.backend, "cpu");
    assert!(again
        .stats
        .fallback
        .as_deref()
        .is_some_and(|w| w.contains("problem too large")));
    // Named explicitly, the device multigrid reports the limit as the error it is.
    let mg = SolveOptions {
        solver: SolverKind::Multigrid,
        ..SolveOptions::default()
    };
    let e = gpu
        .smooth(Domain::Grid(&g), Energy::Laplacian, 1e-3, &data[..1], &mg)
        .expect_err("beyond the limits");
    assert!(matches!(e, glatt::GlattError::DeviceLimit { .. }), "{e}");
}

/// A device without f64: `auto` and `multigrid` take the device multigrid with the f32 V-cycle
/// inside the host's f64 PCG (statistics: `f32+refinement`) and meet the f64 residual, for
/// `laplacian` (screened Poisson) and `hessian`; Jacobi-PCG still runs in f32 with double-single
/// refinement; asking for f64 is refused with the reason.
#[test]
fn a_device_without_f64_runs_the_device_multigrid_in_f32_and_meets_the_f64_residual() {
    let Some(_) = common::gpu_session(Backend::Gpu, false) else {
        return;
    };
    let ctx = glatt::gpu::GpuContext::new(&glatt::gpu::GpuOptions {
        without_f64: true,
        ..Default::default()
    })
    .expect("a device");
    assert!(!ctx.has_f64());
    let mut gpu = Session::with_gpu(ctx);
    let g = disk(32);
    assert_eq!(
        gpu.route(Domain::Grid(&g), Energy::Laplacian, SolverKind::Auto)
            .expect("route"),
        Route::GpuMultigrid
    );
    let f: Vec<f64> = (0..g.num_unknowns()).map(|k| g.position(k)[0].sin()).collect();
    let direct = Session::new(Backend::Cpu).expect("cpu session");
    let opts = |solver| SolveOptions {
        solver,
        ..SolveOptions::default()
    };
    for (energy, solver) in [
        (Energy::Laplacian, SolverKind::Auto),
        (Energy::Hessian, SolverKind::Multigrid),
        (Energy::Hessian, SolverKind::Pcg),
    ] {
        let a = gpu
            .smooth(Domain::Grid(&g), energy, 1e-3, std::slice::from_ref(&f), &opts(solver))
            .expect("solved on the device");
        assert_eq!(
            (a.stats.backend.as_str(), a.stats.precision.as_str()),
            ("gpu", "f32+refinement"),
            "{energy:?} {solver:?}: {:?}",
            a.stats
        );
        let want = if solver == SolverKind::Pcg { "pcg" } else { "multigrid" };
        assert_eq!(a.stats.solver, want, "{:?}", a.stats);
        assert!(a.stats.relative_residual <= 1e-8, "{:?}", a.stats);
        let d = direct
            .smooth(
                Domain::Grid(&g),
                energy,
                1e-3,
                std::slice::from_ref(&f),
                &opts(SolverKind::Direct),
            )
            .expect("direct");
        let diff = a.values[0]
            .iter()
            .zip(&d.values[0])
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(diff <= 1e-6, "{energy:?} {solver:?}: {diff:e} from the direct solve");
    }
    gpu.set_precision(glatt::gpu::Precision::F64);
    let e = gpu
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            1e-3,
            std::slice::from_ref(&f),
            &opts(SolverKind::Multigrid),
        )
        .expect_err("no f64");
    assert!(e.to_string().contains("SHADER_F64"), "{e}");
}

/// `Session::smooth` is a one-shot solve (a hierarchy without components; on the device a plan
/// that drops its host copies, the hierarchy dropped before the upload): its `hessian` multigrid
/// solutions equal those of a `Smoother` kept for further alphas bit for bit, on the device and
/// on the CPU, and its `laplacian` ones agree to the solves' accuracy.
#[test]
fn one_shot_multigrid_smoothing_equals_the_kept_smoother_bit_for_bit() {
    let bits = |s: &Solution| s.values[0].iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    let g = disk(48);
    let f = smooth_data(&g);
    let mg = SolveOptions {
        solver: SolverKind::Multigrid,
        ..SolveOptions::default()
    };
    let mut sessions = vec![Session::new(Backend::Cpu).expect("cpu")];
    sessions.extend(gpu_session());
    for session in &sessions {
        let once = session
            .smooth(Domain::Grid(&g), Energy::Hessian, 1e-3, std::slice::from_ref(&f), &mg)
            .expect("one-shot");
        let mut smoother = session.smoother(Domain::Grid(&g), Energy::Hessian).expect("smoother");
        let kept = smoother
            .solve(1e-3, std::slice::from_ref(&f), &mg, &mut |_| true)
            .expect("kept");
        assert_eq!(once.stats.backend, kept.stats.backend);
        assert!(once.stats.relative_residual <= 1e-8, "{}", once.stats.relative_residual);
        assert_eq!(once.stats.iterations, kept.stats.iterations, "{}", once.stats.backend);
        assert!(bits(&once) == bits(&kept), "{}", once.stats.backend);
        // The kept smoother still re-solves at a new alpha.
        let next = smoother
            .solve(2e-3, std::slice::from_ref(&f), &mg, &mut |_| true)
            .expect("re-solve");
        assert!(next.stats.relative_residual <= 1e-8);
        // `laplacian` and `laplacian-natural`: the one-shot screened Poisson and Schur
        // complement hierarchies sum their Galerkin products otherwise (no components), so the
        // solutions agree to the solves' accuracy (on the device the one-shot natural solve
        // also gives the hierarchy of Sigma up to its plan, which drops its host copies).
        for energy in [Energy::Laplacian, Energy::LaplacianNatural] {
            let once = session
                .smooth(Domain::Grid(&g), energy, 1e-3, std::slice::from_ref(&f), &mg)
                .expect("one-shot");
            let mut smoother = session.smoother(Domain::Grid(&g), energy).expect("smoother");
            let kept = smoother
                .solve(1e-3, std::slice::from_ref(&f), &mg, &mut |_| true)
                .expect("kept");
            assert_eq!(once.stats.preconditioner, kept.stats.preconditioner);
            assert!(once.stats.relative_residual <= 1e-8, "{}", once.stats.relative_residual);
            assert!(
                once.stats.iterations.abs_diff(kept.stats.iterations) <= 1,
                "{energy}, {}",
                once.stats.backend
            );
            let scale = kept.values[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let diff = once.values[0]
                .iter()
                .zip(&kept.values[0])
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
            assert!(
                diff <= 1e-6 * scale,
                "{energy}, {}: {diff:e} of {scale:e}",
                once.stats.backend
            );
        }
    }
}
