//! The device V-cycle against its CPU twin, and the PCG it preconditions against a direct solve.

mod common;

use common::{rel_l2, rel_max_diff, Rng};
use glatt_core::gmg::{GridMultigrid, MultigridOptions};
use glatt_core::solver::relative_residual;
use glatt_core::{CsrMatrix, DirectSolver, Discretization, Energy, GridDomain};
use glatt_gpu::multigrid::{GpuVcycle, VcycleOptions, VcyclePlan};

/// A disk with two round holes on an `n x n` grid (the multigrid benchmark domain).
fn disk_two_holes(n: usize) -> GridDomain {
    let h = 1.0 / (n - 1) as f64;
    GridDomain::from_fn(n, n, h, |x, y| {
        (x - 0.5).hypot(y - 0.5) < 0.45 && (x - 0.35).hypot(y - 0.6) > 0.08 && (x - 0.65).hypot(y - 0.4) > 0.06
    })
    .expect("domain")
}

/// `alpha Q + (1 - alpha) M` for the Hessian energy, and a smooth-plus-noise right-hand side.
fn hessian_system(g: &GridDomain, alpha: f64) -> (CsrMatrix, Vec<f64>) {
    let q = g.energy_matrix(Energy::Hessian).expect("Q");
    let m = CsrMatrix::from_diagonal(&g.mass_diagonal());
    let a = q.add_scaled(alpha, &m, 1.0 - alpha).expect("A");
    let mut rng = Rng::new(7);
    let b = g
        .positions()
        .iter()
        .map(|p| {
            (1.0 - alpha)
                * g.spacing().powi(2)
                * ((6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.3 * (rng.uniform() - 0.5))
        })
        .collect();
    (a, b)
}

fn hierarchy(g: &GridDomain, a: &CsrMatrix) -> GridMultigrid {
    GridMultigrid::new(g.rows(), g.cols(), g.nodes(), a, &MultigridOptions::default()).expect("hierarchy")
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[test]
fn cpu_twin_is_symmetric_positive_definite() {
    let g = disk_two_holes(64);
    let (a, _) = hessian_system(&g, 1e-3);
    let plan = VcyclePlan::from_multigrid(&a, &hierarchy(&g, &a), &VcycleOptions::default()).expect("plan");
    assert!(plan.num_levels() >= 3, "levels {:?}", plan.level_sizes());
    let n = a.nrows();
    let mut rng = Rng::new(3);
    for _ in 0..3 {
        let (u, v) = (rng.vec(n), rng.vec(n));
        let (mut bu, mut bv) = (vec![0.0; n], vec![0.0; n]);
        plan.apply(&u, &mut bu).expect("apply");
        plan.apply(&v, &mut bv).expect("apply");
        let (vbu, ubv) = (dot(&v, &bu), dot(&u, &bv));
        assert!(
            (vbu - ubv).abs() <= 1e-10 * vbu.abs().max(ubv.abs()),
            "asymmetric: {vbu} vs {ubv}"
        );
        assert!(dot(&u, &bu) > 0.0 && dot(&v, &bv) > 0.0, "not positive");
    }
}

#[test]
fn gpu_vcycle_equals_cpu_twin() {
    let Some(ctx) = common::context() else { return };
    if !ctx.has_f64() {
        eprintln!("note: skipping, adapter lacks SHADER_F64");
        return;
    }
    let g = disk_two_holes(64);
    let (a, _) = hessian_system(&g, 1e-3);
    let gpu = GpuVcycle::from_multigrid(&ctx, &a, &hierarchy(&g, &a), &VcycleOptions::default()).expect("upload");
    let n = a.nrows();
    let mut rng = Rng::new(11);
    for _ in 0..2 {
        let r: Vec<f64> = rng.vec(n).iter().map(|v| v - 0.5).collect();
        let z_gpu = gpu.apply(&r).expect("device V-cycle");
        let mut z_cpu = vec![0.0; n];
        gpu.plan().apply(&r, &mut z_cpu).expect("CPU twin");
        let d = rel_max_diff(&z_gpu, &z_cpu);
        eprintln!("GPU V-cycle vs CPU twin: max relative difference {d:e}");
        assert!(d <= 1e-10, "GPU V-cycle differs from the CPU twin by {d:e}");
        assert!(z_cpu.iter().any(|v| *v != 0.0));
    }
}

#[test]
fn gpu_multigrid_pcg_solves_hessian_smoothing() {
    let Some(ctx) = common::context() else { return };
    if !ctx.has_f64() {
        eprintln!("note: skipping, adapter lacks SHADER_F64");
        return;
    }
    let g = disk_two_holes(64);
    let (a, b) = hessian_system(&g, 1e-3);
    let gpu = GpuVcycle::from_multigrid(&ctx, &a, &hierarchy(&g, &a), &VcycleOptions::default()).expect("upload");
    let out = gpu.solve(&b, 1e-8, 200).expect("solve");
    let res = relative_residual(&a, &out.x, &b);
    eprintln!(
        "64x64 hessian alpha 1e-3: {} unknowns, levels {:?}, {} iterations, host residual {res:e} (reported {:e}), {} restarts",
        a.nrows(),
        gpu.plan().level_sizes(),
        out.iterations,
        out.relative_residual,
        out.restarts
    );
    assert!((res - out.relative_residual).abs() <= 1e-3 * res);
    assert!(res <= 1e-8, "host relative residual {res:e}");
    assert!(out.iterations <= 40, "{} iterations", out.iterations);
    let mut d = DirectSolver::analyze(&a).expect("analyze");
    d.factorize(&a).expect("factorize");
    let x_direct = d.solve(&a, &b, 1e-10).expect("direct").0;
    let e = rel_l2(&out.x, &x_direct);
    eprintln!("relative l2 difference to the direct solve: {e:e}");
    assert!(e <= 1e-6, "differs from the direct solve by {e:e}");
}

#[test]
fn mismatched_levels_are_errors() {
    let g = disk_two_holes(24);
    let (a, _) = hessian_system(&g, 1e-3);
    assert!(VcyclePlan::from_levels(vec![a.clone(), a.clone()], vec![], &VcycleOptions::default()).is_err());
    let p = CsrMatrix::identity(3);
    assert!(VcyclePlan::from_levels(
        vec![a.clone(), CsrMatrix::identity(3)],
        vec![p],
        &VcycleOptions::default()
    )
    .is_err());
}

#[test]
fn one_level_is_the_exact_inverse() {
    let Some(ctx) = common::context() else { return };
    if !ctx.has_f64() {
        eprintln!("note: skipping, adapter lacks SHADER_F64");
        return;
    }
    let g = disk_two_holes(20);
    let (a, b) = hessian_system(&g, 1e-2);
    assert!(a.nrows() <= 400, "{} unknowns", a.nrows());
    let plan = VcyclePlan::from_levels(vec![a.clone()], vec![], &VcycleOptions::default()).expect("plan");
    assert_eq!(plan.program().len(), 1);
    let gpu = GpuVcycle::new(&ctx, plan).expect("upload");
    let z = gpu.apply(&b).expect("apply");
    let res = relative_residual(&a, &z, &b);
    assert!(res <= 1e-9, "A V(b) - b: {res:e}");
    let out = gpu.solve(&b, 1e-10, 10).expect("solve");
    assert!(out.iterations <= 2, "{} iterations", out.iterations);
    assert!(out.relative_residual <= 1e-10);
}
