//! `Session::route`: where each solver choice runs, and that `SolverKind::Auto` on a GPU session
//! never falls to Jacobi-PCG where a faster solver exists.

mod common;

use common::gpu_session;
use glatt::prelude::*;

fn disk(n: usize) -> GridDomain {
    GridDomain::from_fn(n, n, 1.0 / (n - 1) as f64, |x, y| (x - 0.5).hypot(y - 0.5) < 0.46).expect("disk")
}

fn strip_mesh() -> TriMesh {
    // A 4x3 vertex grid in the plane, two triangles per cell.
    let (nx, ny) = (4, 3);
    let v: Vec<[f64; 2]> = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| [i as f64, j as f64]))
        .collect();
    let mut f = Vec::new();
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let a = j * nx + i;
            f.push([a, a + 1, a + nx + 1]);
            f.push([a, a + nx + 1, a + nx]);
        }
    }
    TriMesh::new_planar(&v, &f).expect("mesh")
}

#[test]
fn cpu_session_routes_follow_solver_resolve() {
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let small = disk(40);
    let mesh = strip_mesh();
    let r = |d: Domain<'_>, e: Energy, s: SolverKind| cpu.route(d, e, s).expect("route");
    assert_eq!(
        r(Domain::Grid(&small), Energy::Hessian, SolverKind::Auto),
        Route::Cpu(SolverKind::Direct)
    );
    assert_eq!(
        r(Domain::Grid(&small), Energy::Hessian, SolverKind::Pcg),
        Route::Cpu(SolverKind::Pcg)
    );
    assert_eq!(
        r(Domain::Mesh(&mesh), Energy::Hessian, SolverKind::Multigrid),
        Route::Cpu(SolverKind::Multigrid)
    );
    // 1000^2 * pi * 0.46^2 ~ 665k unknowns: below both multigrid thresholds; 1300^2: ~1.12M,
    // above the screened Poisson one only; 1800^2: ~2.15M, above both.
    let below = disk(1000);
    let middle = disk(1300);
    let large = disk(1800);
    use glatt::core::solver::{AUTO_MULTIGRID_MIN_UNKNOWNS, AUTO_SCREENED_MIN_UNKNOWNS};
    assert!(below.num_unknowns() < AUTO_SCREENED_MIN_UNKNOWNS);
    assert!((AUTO_SCREENED_MIN_UNKNOWNS..AUTO_MULTIGRID_MIN_UNKNOWNS).contains(&middle.num_unknowns()));
    assert!(large.num_unknowns() >= AUTO_MULTIGRID_MIN_UNKNOWNS);
    for (grid, hessian, laplacian) in [
        (&below, SolverKind::Direct, SolverKind::Direct),
        (&middle, SolverKind::Direct, SolverKind::Multigrid),
        (&large, SolverKind::Multigrid, SolverKind::Multigrid),
    ] {
        assert_eq!(
            r(Domain::Grid(grid), Energy::Hessian, SolverKind::Auto),
            Route::Cpu(hessian)
        );
        assert_eq!(
            r(Domain::Grid(grid), Energy::Laplacian, SolverKind::Auto),
            Route::Cpu(laplacian)
        );
    }
    // Interpolation counts free nodes and takes multigrid only for hessian: a laplacian one on
    // the grid whose smoothing takes the screened Poisson multigrid is solved directly.
    let fixed: Vec<usize> = (0..middle.num_unknowns()).step_by(97).collect();
    let p = glatt::core::problem::InterpolationProblem::new(&middle, Energy::Laplacian, &fixed).expect("problem");
    assert_eq!(
        cpu.interpolation_route(Domain::Grid(&middle), Energy::Laplacian, SolverKind::Auto, &p)
            .expect("route"),
        Route::Cpu(SolverKind::Direct)
    );
    assert_eq!(
        cpu.interpolation_route(Domain::Grid(&middle), Energy::Laplacian, SolverKind::Multigrid, &p)
            .expect("route"),
        Route::Cpu(SolverKind::Multigrid)
    );
    // laplacian-natural has no multigrid that beats the direct solve: auto keeps it.
    assert_eq!(
        r(Domain::Grid(&large), Energy::LaplacianNatural, SolverKind::Auto),
        Route::Cpu(SolverKind::Direct)
    );
}

#[test]
fn requested_gpu_keeps_auto_on_the_gpu_without_jacobi_for_grid_hessian_and_meshes() {
    let Some(gpu) = gpu_session(Backend::Gpu, false) else {
        return;
    };
    let g = disk(40);
    let mesh = strip_mesh();
    let r = |d: Domain<'_>, e: Energy, s: SolverKind| gpu.route(d, e, s);
    assert_eq!(
        r(Domain::Grid(&g), Energy::Hessian, SolverKind::Auto).expect("route"),
        Route::GpuMultigrid
    );
    // Grid laplacian: the device V-cycle converges (Jacobi-PCG needs thousands of iterations);
    // laplacian-natural: the Schur complement preconditioner with its inner solves on the device.
    assert_eq!(
        r(Domain::Grid(&g), Energy::Laplacian, SolverKind::Auto).expect("route"),
        Route::GpuMultigrid
    );
    assert_eq!(
        r(Domain::Grid(&g), Energy::LaplacianNatural, SolverKind::Auto).expect("route"),
        Route::GpuMultigrid
    );
    assert_eq!(
        r(Domain::Mesh(&mesh), Energy::Hessian, SolverKind::Auto).expect("route"),
        Route::GpuMultigrid
    );
    assert_eq!(
        r(Domain::Grid(&g), Energy::Hessian, SolverKind::Direct).expect("route"),
        Route::Cpu(SolverKind::Direct)
    );
    assert_eq!(
        r(Domain::Grid(&g), Energy::Hessian, SolverKind::Multigrid).expect("route"),
        Route::GpuMultigrid
    );
    // Meshes: the aggregation AMG V-cycle on the device.
    assert_eq!(
        r(Domain::Mesh(&mesh), Energy::LaplacianNatural, SolverKind::Multigrid).expect("route"),
        Route::GpuMultigrid
    );

    // And the automatic choice solves: the V-cycle (f64, or f32 inside the host's f64 PCG), to
    // the tolerance, equal to the direct solve.
    let f: Vec<f64> = g.positions().iter().map(|p| (4.0 * p[0]).sin() + p[1] * p[1]).collect();
    let a = gpu
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            1e-3,
            std::slice::from_ref(&f),
            &SolveOptions::default(),
        )
        .expect("auto on the gpu");
    assert_eq!(a.stats.backend, "gpu");
    assert_eq!(a.stats.solver, "multigrid");
    assert!(a.stats.iterations < 60, "{} iterations", a.stats.iterations);
    assert!(a.stats.relative_residual <= 1e-8);
    let cpu = Session::new(Backend::Cpu).expect("cpu");
    let b = cpu
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            1e-3,
            std::slice::from_ref(&f),
            &SolveOptions::default(),
        )
        .expect("direct");
    let d = common::rel(&a.values[0], &b.values[0]);
    assert!(d < 1e-6, "relative difference {d}");
}

#[test]
fn found_software_gpu_leaves_auto_and_multigrid_on_the_cpu() {
    let Some(auto) = gpu_session(Backend::Auto, false) else {
        return;
    };
    let software = auto.gpu().is_some_and(|c| c.is_software());
    let g = disk(40);
    let r = |s: SolverKind| auto.route(Domain::Grid(&g), Energy::Hessian, s).expect("route");
    assert_eq!(r(SolverKind::Auto), Route::Cpu(SolverKind::Direct));
    assert_eq!(r(SolverKind::Pcg), Route::GpuPcg);
    let expected = if software {
        Route::Cpu(SolverKind::Multigrid)
    } else {
        Route::GpuMultigrid
    };
    assert_eq!(r(SolverKind::Multigrid), expected);
    let s = auto
        .smooth(
            Domain::Grid(&g),
            Energy::Hessian,
            1e-3,
            &[g.positions().iter().map(|p| p[0]).collect()],
            &SolveOptions::default(),
        )
        .expect("auto");
    assert_eq!(s.stats.backend, "cpu");
    assert_eq!(s.stats.solver, "direct");
}

/// A device on the configured adapter without `SHADER_F64` (as most consumer GPUs are).
fn device_without_f64() -> Option<glatt::gpu::GpuContext> {
    use eframe::wgpu;
    let probe = glatt::gpu::GpuContext::new(&glatt::gpu::GpuOptions::default()).ok()?;
    let name = probe.adapter_name().to_string();
    let desc = wgpu::InstanceDescriptor {
        backends: wgpu::Backends::PRIMARY,
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    }
    .with_env();
    let backends = desc.backends;
    let instance = wgpu::Instance::new(desc);
    let adapter = pollster::block_on(instance.enumerate_adapters(backends))
        .into_iter()
        .find(|a| a.get_info().name == name)?;
    let desc = wgpu::DeviceDescriptor {
        label: Some("no f64"),
        required_features: wgpu::Features::empty(),
        required_limits: adapter.limits(),
        ..Default::default()
    };
    let (device, queue) = pollster::block_on(adapter.request_device(&desc)).ok()?;
    Some(glatt::gpu::GpuContext::from_device(device, queue, adapter.get_info()))
}

#[test]
fn without_shader_f64_the_device_multigrid_runs_in_f32() {
    let Some(ctx) = device_without_f64() else {
        assert!(!common::gpu_required(), "GPU required");
        eprintln!("skipping: no GPU adapter");
        return;
    };
    assert!(!ctx.has_f64());
    let g = disk(24);
    let requested = Session::with_gpu(ctx.clone());
    let r = |s: &Session, k: SolverKind| s.route(Domain::Grid(&g), Energy::Hessian, k);
    assert_eq!(r(&requested, SolverKind::Auto).expect("route"), Route::GpuMultigrid);
    assert_eq!(
        r(&requested, SolverKind::Multigrid).expect("route"),
        Route::GpuMultigrid
    );
    // Merely found: on a software adapter the CPU multigrid, as with f64; on a hardware one the
    // f32 V-cycle, unless f64 is asked for.
    let mut found = Session::auto_with_gpu(ctx.clone());
    let expected = if ctx.is_software() {
        Route::Cpu(SolverKind::Multigrid)
    } else {
        Route::GpuMultigrid
    };
    assert_eq!(r(&found, SolverKind::Multigrid).expect("route"), expected);
    found.set_precision(glatt::gpu::Precision::F64);
    assert_eq!(
        r(&found, SolverKind::Multigrid).expect("route"),
        Route::Cpu(SolverKind::Multigrid)
    );
    // And auto on the requested f32 device solves (the f32 V-cycle in the host's f64 PCG).
    let f: Vec<f64> = g.positions().iter().map(|p| p[0] * p[1]).collect();
    let s = requested
        .smooth(Domain::Grid(&g), Energy::Hessian, 1e-2, &[f], &SolveOptions::default())
        .expect("f32 solve");
    assert_eq!(
        (
            s.stats.backend.as_str(),
            s.stats.solver.as_str(),
            s.stats.precision.as_str()
        ),
        ("gpu", "multigrid", "f32+refinement")
    );
    assert!(s.stats.relative_residual <= 1e-8);
}
