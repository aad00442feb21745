//! The device V-cycle against its CPU twin, and the PCG it preconditions against a direct solve.

mod common;

use common::{rel_l2, rel_max_diff, Rng};
use glatt_core::gmg::{GridMultigrid, MultigridOptions};
use glatt_core::solver::relative_residual;
use glatt_core::{CsrMatrix, DirectSolver, Discretization, Energy, GlattError, GridDomain};
use glatt_gpu::multigrid::{FineOperator, GpuVcycle, Matrix, Op, VcycleOptions, VcyclePlan};
use glatt_gpu::{GpuContext, Precision};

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

/// The f64 V-cycle of `plan`, which these tests compare with the CPU twin (`Precision::Auto`
/// is f32 on software adapters such as lavapipe: [`glatt_gpu::multigrid::vcycle_precision`]).
fn f64_vcycle(ctx: &GpuContext, plan: VcyclePlan) -> Result<GpuVcycle, GlattError> {
    GpuVcycle::with_precision(ctx, plan, Precision::F64)
}

/// [`f64_vcycle`] of the plan of `mg` with finest operator `a0` under `options`.
fn f64_from_multigrid(
    ctx: &GpuContext,
    a0: impl FineOperator,
    mg: &GridMultigrid,
    options: &VcycleOptions,
) -> Result<GpuVcycle, GlattError> {
    f64_vcycle(ctx, VcyclePlan::from_multigrid(a0, mg, options)?)
}

fn hierarchy(g: &GridDomain, a: &CsrMatrix) -> GridMultigrid {
    GridMultigrid::new(g.rows(), g.cols(), g.nodes(), a, &MultigridOptions::default()).expect("hierarchy")
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// A plan given a shared finest operator holds it without a copy (`memory_bytes` then leaves it
/// out), and applies the same cycle as a plan that copied it; the next alpha's plan shares the
/// new operator likewise.
#[test]
fn a_plan_shares_a_shared_finest_operator() {
    use std::sync::Arc;
    let g = disk_two_holes(64);
    let (a, b) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let copied = VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::grid()).expect("plan");
    let shared_a = Arc::new(a.clone());
    let shared = VcyclePlan::from_multigrid(&shared_a, &mg, &VcycleOptions::grid()).expect("plan");
    assert_eq!(Arc::strong_count(&shared_a), 2);
    assert_eq!(shared.memory_bytes() + a.memory_bytes(), copied.memory_bytes());
    let (mut z1, mut z2) = (vec![0.0; b.len()], vec![0.0; b.len()]);
    shared.apply(&b, &mut z1).expect("cycle");
    copied.apply(&b, &mut z2).expect("cycle");
    assert_eq!(z1, z2);
    let (a2, _) = hessian_system(&g, 2e-3);
    let mut mg2 = mg;
    mg2.rebuild(&a2).expect("rebuild");
    let shared_a2 = Arc::new(a2);
    let next = shared.with_operators(Arc::clone(&shared_a2), &mg2).expect("plan");
    assert_eq!(Arc::strong_count(&shared_a2), 2);
    drop(shared);
    assert_eq!(Arc::strong_count(&shared_a), 1, "the old plan let go of it");
    assert!(next.memory_bytes() < copied.memory_bytes());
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

/// Whatever the smoother's degree, no step of a program writes a vector it reads (the device
/// refuses such a dispatch), the whole and the truncated cycles stay symmetric, and a truncated
/// cycle smoothes its last level once per visit of the level above it (W-cycles too).
#[test]
fn no_program_step_writes_what_it_reads() {
    use glatt_gpu::multigrid::Op;
    let g = disk_two_holes(96);
    let (a, _) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let n = a.nrows();
    let mut rng = Rng::new(5);
    let (u, v) = (rng.vec(n), rng.vec(n));
    for degree in 1..=7 {
        let options = VcycleOptions {
            degree,
            ..VcycleOptions::default()
        };
        let plan = VcyclePlan::from_multigrid(&a, &mg, &options).expect("plan");
        assert!(plan.num_levels() >= 4, "levels {:?}", plan.level_sizes());
        for plan in [
            plan.clone(),
            plan.clone().truncated(3),
            plan.clone().truncated(2),
            plan.truncated(1),
        ] {
            for op in plan.program() {
                match *op {
                    Op::Smooth { x, xprev, b, out, .. } => {
                        assert!(
                            Some(out) != x && Some(out) != xprev && out != b,
                            "degree {degree}: {op:?}"
                        );
                    }
                    Op::Spmv { x, y, .. } => assert_ne!(x, y, "degree {degree}: {op:?}"),
                }
            }
            // The last level of a truncated cycle is visited once (pre- and post-smoothing),
            // also below the W-cycle's first level.
            let last = plan.cycle_levels() - 1;
            if degree == 3 && last + 1 < plan.num_levels() {
                let steps = plan
                    .program()
                    .iter()
                    .filter(|op| matches!(op, Op::Smooth { level, .. } if *level == last))
                    .count();
                assert_eq!(steps, 2 * degree, "{} levels visited", plan.cycle_levels());
            }
            let (mut bu, mut bv) = (vec![0.0; n], vec![0.0; n]);
            plan.apply(&u, &mut bu).expect("apply");
            plan.apply(&v, &mut bv).expect("apply");
            let (vbu, ubv) = (dot(&v, &bu), dot(&u, &bv));
            assert!(
                (vbu - ubv).abs() <= 1e-10 * vbu.abs().max(ubv.abs()) && dot(&u, &bu) > 0.0,
                "degree {degree}, {} levels: {vbu} vs {ubv}",
                plan.cycle_levels()
            );
        }
    }
}

/// The device V-cycle equals its CPU twin, with the level operators and transfers in stencil
/// form (checked to be in use; without the block form) and all in CSR; the two storages give
/// the same V-cycle.
#[test]
fn gpu_vcycle_equals_cpu_twin() {
    let Some(ctx) = common::f64_context() else { return };
    let g = disk_two_holes(128);
    let (a, _) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    // Without the block form (tested on its own), which takes the stencil forms' place.
    let stencil_only = VcycleOptions {
        block_form: false,
        ..VcycleOptions::default()
    };
    let gpu = f64_from_multigrid(&ctx, &a, &mg, &stencil_only).expect("upload");
    let csr_options = VcycleOptions {
        stencil_form: false,
        ..stencil_only.clone()
    };
    let csr = f64_from_multigrid(&ctx, &a, &mg, &csr_options).expect("upload");
    let stencil_levels: Vec<usize> = (0..gpu.plan().num_levels())
        .filter(|&l| gpu.plan().stencil_form(Matrix::A(l)).is_some())
        .collect();
    eprintln!(
        "levels {:?}, in stencil form: {stencil_levels:?}",
        gpu.plan().level_sizes()
    );
    assert!(stencil_levels.starts_with(&[0, 1]), "stencil levels {stencil_levels:?}");
    assert!(gpu.plan().stencil_form(Matrix::P(0)).is_some() && gpu.plan().stencil_form(Matrix::Pt(0)).is_some());
    assert!((0..csr.plan().num_levels()).all(|l| csr.plan().stencil_form(Matrix::A(l)).is_none()));
    assert!(gpu.device_bytes() < csr.device_bytes());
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
        let mut z_csr_cpu = vec![0.0; n];
        csr.plan().apply(&r, &mut z_csr_cpu).expect("CPU twin");
        assert_eq!(z_csr_cpu, z_cpu, "the stencil form changed the CPU V-cycle");
        let d = rel_max_diff(&csr.apply(&r).expect("device V-cycle"), &z_gpu);
        assert!(d <= 1e-12, "stencil and CSR device V-cycles differ by {d:e}");
    }
}

/// Without a device: the CPU twin with the matrices in stencil form (checked to be in use for
/// operators and transfers) equals the all-CSR twin bit for bit, for a grid hierarchy and for
/// a screened Poisson one.
#[test]
fn stencil_form_cpu_twin_equals_the_csr_twin() {
    let g = disk_two_holes(96);
    let (a, _) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    // Without the block form, which takes the stencil forms' place on the levels it covers.
    let stencil_only = VcycleOptions {
        block_form: false,
        ..VcycleOptions::default()
    };
    let csr = VcycleOptions {
        stencil_form: false,
        ..stencil_only.clone()
    };
    let (sp_a, _, sp) = screened_system(&g, 1e-3);
    let screened_stencil = VcycleOptions {
        block_form: false,
        ..VcycleOptions::screened()
    };
    let screened_csr = VcycleOptions {
        stencil_form: false,
        ..screened_stencil.clone()
    };
    let pairs = [
        (
            VcyclePlan::from_multigrid(&a, &mg, &stencil_only).expect("plan"),
            VcyclePlan::from_multigrid(&a, &mg, &csr).expect("plan"),
        ),
        (
            VcyclePlan::from_screened(&sp_a, &sp, &screened_stencil).expect("plan"),
            VcyclePlan::from_screened(&sp_a, &sp, &screened_csr).expect("plan"),
        ),
    ];
    for (stencil, plain) in &pairs {
        assert!(stencil.stencil_form(Matrix::A(0)).is_some() && stencil.stencil_form(Matrix::P(0)).is_some());
        assert!(plain.stencil_form(Matrix::A(0)).is_none());
        let n = stencil.level_sizes()[0];
        let r: Vec<f64> = Rng::new(13).vec(n).iter().map(|v| v - 0.5).collect();
        let (mut z1, mut z2) = (vec![0.0; n], vec![0.0; n]);
        stencil.apply(&r, &mut z1).expect("apply");
        plain.apply(&r, &mut z2).expect("apply");
        assert_eq!(z1, z2);
    }
}

#[test]
fn gpu_multigrid_pcg_solves_hessian_smoothing() {
    let Some(ctx) = common::f64_context() else { return };
    let g = disk_two_holes(64);
    let (a, b) = hessian_system(&g, 1e-3);
    let gpu = f64_from_multigrid(&ctx, &a, &hierarchy(&g, &a), &VcycleOptions::default()).expect("upload");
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

/// A level with more rows than one dispatch reaches (a device capped at 4 workgroups per
/// dimension: 1,024 rows) is the typed DeviceLimit, naming the rows and the limit.
#[test]
fn levels_beyond_the_dispatch_limit_are_device_limits() {
    if common::f64_context().is_none() {
        return;
    }
    let small = glatt_gpu::GpuContext::new(&glatt_gpu::GpuOptions {
        max_workgroups_per_dimension: Some(4),
        ..Default::default()
    })
    .expect("a device with a small dispatch limit");
    let g = disk_two_holes(64);
    let (a, _) = hessian_system(&g, 1e-3);
    assert!(a.nrows() > 1024);
    let e = GpuVcycle::from_multigrid(&small, &a, &hierarchy(&g, &a), &VcycleOptions::default())
        .expect_err("too many rows for one dispatch");
    match &e {
        glatt_core::GlattError::DeviceLimit { needs, unit, limit, .. } => {
            assert_eq!((*needs, *unit, *limit), (a.nrows() as u64, "rows", 1024), "{e}");
        }
        other => panic!("not a DeviceLimit: {other}"),
    }
    assert!(e.to_string().contains("problem too large"), "{e}");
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
    let Some(ctx) = common::f64_context() else { return };
    let g = disk_two_holes(20);
    let (a, b) = hessian_system(&g, 1e-2);
    assert!(a.nrows() <= 400, "{} unknowns", a.nrows());
    let plan = VcyclePlan::from_levels(vec![a.clone()], vec![], &VcycleOptions::default()).expect("plan");
    assert_eq!(plan.program().len(), 1);
    let gpu = f64_vcycle(&ctx, plan).expect("upload");
    let z = gpu.apply(&b).expect("apply");
    let res = relative_residual(&a, &z, &b);
    assert!(res <= 1e-9, "A V(b) - b: {res:e}");
    let out = gpu.solve(&b, 1e-10, 10).expect("solve");
    assert!(out.iterations <= 2, "{} iterations", out.iterations);
    assert!(out.relative_residual <= 1e-10);
}

/// Without a device: every level's `lambda_max` estimate (12 Lanczos steps) lies at most 3%
/// below, and never above, that of 150 steps (converged: the largest eigenvalue of `D^-1 A`),
/// for grid hierarchies at alphas far apart and the screened Poisson levels; a plan for new
/// values estimates afresh (the same bits as a fresh plan of those values).
#[test]
fn lanczos_estimates_lie_just_below_lambda_max() {
    let g = disk_two_holes(96);
    let mut prob = glatt_core::problem::SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
    let long_options = VcycleOptions {
        lanczos_steps: 150,
        ..VcycleOptions::default()
    };
    let check = |est: &VcyclePlan, long: &VcyclePlan, what: &str| {
        assert!(!est.lambda_max().is_empty());
        for (l, (e, t)) in est.lambda_max().iter().zip(long.lambda_max()).enumerate() {
            assert!(
                *e <= t * (1.0 + 1e-9) && *e >= 0.97 * t,
                "{what} level {l}: 12 steps {e}, 150 steps {t}"
            );
        }
    };
    let plan = |prob: &glatt_core::problem::SmoothingProblem, options: &VcycleOptions| {
        VcyclePlan::from_multigrid(prob.system_matrix(), prob.multigrid().expect("built"), options).expect("plan")
    };
    prob.grid_multigrid_at(1e-3).expect("hierarchy");
    let mut previous = plan(&prob, &VcycleOptions::default());
    let long = plan(&prob, &long_options);
    check(&previous, &long, "alpha 1e-3");
    // The converged estimate against an independent one: 4,000 power iterations (Rayleigh
    // quotients of D^-1 A in the D inner product, from below) on the small coarse levels.
    let mg = prob.multigrid().expect("built");
    let mut checked = 0;
    for (l, a) in mg.coarse_operators().enumerate().map(|(l, a)| (l + 1, a)) {
        if a.nrows() > 1500 || l + 1 >= long.num_levels() {
            continue;
        }
        let d = a.diagonal();
        let mut x: Vec<f64> = (0..a.nrows()).map(|i| 1.0 + ((i * 7) % 13) as f64).collect();
        let mut rayleigh = 0.0;
        for _ in 0..4000 {
            let y = a.mul_vec(&x);
            rayleigh = dot(&x, &y) / x.iter().zip(&d).map(|(x, d)| x * x * d).sum::<f64>();
            let z: Vec<f64> = y.iter().zip(&d).map(|(y, d)| y / d).collect();
            let n = dot(&z, &z).sqrt();
            x = z.iter().map(|v| v / n).collect();
        }
        let t = long.lambda_max()[l];
        assert!(
            rayleigh <= t * (1.0 + 1e-9) && rayleigh >= t * (1.0 - 1e-3),
            "level {l}: power {rayleigh}, Lanczos {t}"
        );
        checked += 1;
    }
    assert!(checked >= 1, "levels {:?}", long.level_sizes());
    for alpha in [0.3, 1e-6, 0.5, 1.2e-3] {
        prob.grid_multigrid_at(alpha).expect("hierarchy");
        let next = previous
            .with_operators(prob.system_matrix(), prob.multigrid().expect("built"))
            .expect("with_operators");
        let fresh = plan(&prob, &VcycleOptions::default());
        assert_eq!(next.lambda_max(), fresh.lambda_max(), "alpha {alpha}: estimated afresh");
        check(&next, &plan(&prob, &long_options), &format!("alpha {alpha}"));
        previous = next;
    }
    // The screened Poisson levels (second order, spectra near those of M for small alpha).
    for alpha in [1e-3, 1e-6] {
        let (a, _, sp) = screened_system(&g, alpha);
        let est = VcyclePlan::from_screened(&a, &sp, &VcycleOptions::screened()).expect("plan");
        let long = VcyclePlan::from_screened(
            &a,
            &sp,
            &VcycleOptions {
                lanczos_steps: 150,
                ..VcycleOptions::screened()
            },
        )
        .expect("plan");
        check(&est, &long, &format!("screened {alpha}"));
    }
}

#[test]
fn update_for_a_new_alpha_equals_a_fresh_upload_and_rejects_other_hierarchies() {
    let Some(ctx) = common::f64_context() else { return };
    let g = disk_two_holes(96);
    let mut prob = glatt_core::problem::SmoothingProblem::new(&g, Energy::Hessian).expect("problem");
    // Every plan estimates lambda_max afresh, so the plan of the new values equals a fresh plan
    // bit for bit.
    let options = VcycleOptions::default();
    let plan_at = |prob: &mut glatt_core::problem::SmoothingProblem, alpha: f64| {
        prob.grid_multigrid_at(alpha).expect("hierarchy");
        VcyclePlan::from_multigrid(prob.system_matrix(), prob.multigrid().expect("built"), &options).expect("plan")
    };
    let plan1 = plan_at(&mut prob, 1e-3);
    let mut gpu = f64_vcycle(&ctx, plan1).expect("upload");
    assert!(gpu.block_rows()[0] > 0, "level 0 not in block form");
    // The update rewrites window blocks' coefficients too.
    assert!(gpu.window_rows().iter().any(|&r| r > 0), "no window blocks");
    let plan2 = plan_at(&mut prob, 0.2);
    // The plan of the new values from the old plan (prolongations reused) is the fresh plan.
    let via = gpu
        .plan()
        .with_operators(prob.system_matrix(), prob.multigrid().expect("built"))
        .expect("with_operators");
    let probe = Rng::new(9).vec(g.num_unknowns());
    let (mut z1, mut z2) = (vec![0.0; probe.len()], vec![0.0; probe.len()]);
    via.apply(&probe, &mut z1).expect("apply");
    plan2.apply(&probe, &mut z2).expect("apply");
    assert_eq!(z1, z2);
    // The old structure fits: the update rewrites values only.
    assert!(gpu.fits(&via), "the re-encoded plan does not fit the upload");
    let fresh = f64_vcycle(&ctx, plan2.clone()).expect("fresh upload");
    gpu.update(via).expect("update");
    let n = g.num_unknowns();
    let r = Rng::new(5).vec(n);
    let (updated, reference) = (gpu.apply(&r).expect("apply"), fresh.apply(&r).expect("apply"));
    assert_eq!(updated, reference, "updated V-cycle differs from a fresh upload");
    let mut twin = vec![0.0; n];
    plan2.apply(&r, &mut twin).expect("twin");
    let d = rel_max_diff(&updated, &twin);
    assert!(d <= 1e-10, "updated V-cycle vs CPU twin: {d}");
    // The old alpha's V-cycle is a different operator (the update did something).
    let old = f64_vcycle(&ctx, plan_at(&mut prob, 1e-3)).expect("upload");
    assert!(rel_l2(&old.apply(&r).expect("apply"), &updated) > 1e-3);

    // Another grid's hierarchy does not fit: an error, and the V-cycle is unchanged.
    let other = disk_two_holes(40);
    let mut p2 = glatt_core::problem::SmoothingProblem::new(&other, Energy::Hessian).expect("problem");
    let e = gpu.update(plan_at(&mut p2, 0.2)).expect_err("structure differs");
    assert!(e.to_string().contains("structure"), "{e}");
    assert_eq!(gpu.apply(&r).expect("apply"), reference);
}

#[test]
fn warm_started_solve_from_the_previous_alpha_converges_in_fewer_iterations_and_cancels() {
    let Some(ctx) = common::f64_context() else { return };
    let g = disk_two_holes(48);
    let (a1, b) = hessian_system(&g, 1e-3);
    let (a2, _) = hessian_system(&g, 1.2e-3);
    let v1 = f64_from_multigrid(&ctx, &a1, &hierarchy(&g, &a1), &VcycleOptions::default()).expect("upload");
    let s1 = v1.solve(&b, 1e-9, 100).expect("first solve");
    let v2 = f64_from_multigrid(&ctx, &a2, &hierarchy(&g, &a2), &VcycleOptions::default()).expect("upload");
    let cold = v2.solve(&b, 1e-9, 100).expect("cold");
    let mut seen = Vec::new();
    let warm = v2
        .solve_from(&b, Some(&s1.x), 1e-9, 100, &mut |p| {
            seen.push(p.iterations);
            true
        })
        .expect("warm");
    assert!(warm.relative_residual <= 1e-9);
    assert!(relative_residual(&a2, &warm.x, &b) <= 1e-9);
    assert!(
        warm.iterations < cold.iterations,
        "warm {} vs cold {}",
        warm.iterations,
        cold.iterations
    );
    assert_eq!(seen, (1..=warm.iterations).collect::<Vec<_>>());
    let e = v2
        .solve_from(&b, None, 1e-9, 100, &mut |p| p.iterations < 3)
        .expect_err("cancelled");
    assert!(matches!(e, glatt_core::GlattError::Cancelled { iterations: 3 }), "{e}");
}

/// A planar disk mesh: a jittered triangulated grid clipped to a disk, `n x n` vertices before
/// clipping.
fn disk_mesh(n: usize) -> glatt_core::TriMesh {
    let mut rng = Rng::new(21);
    let mut index = vec![usize::MAX; n * n];
    let mut pos = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (i as f64 / (n - 1) as f64, j as f64 / (n - 1) as f64);
            if (x - 0.5).hypot(y - 0.5) < 0.48 {
                index[j * n + i] = pos.len();
                let h = 0.2 / (n - 1) as f64;
                pos.push([x + h * (rng.uniform() - 0.5), y + h * (rng.uniform() - 0.5)]);
            }
        }
    }
    let mut faces = Vec::new();
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let [a, b, c, d] = [j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i].map(|k| index[k]);
            if [a, b, c].iter().all(|&k| k != usize::MAX) {
                faces.push([a, b, c]);
            }
            if [a, c, d].iter().all(|&k| k != usize::MAX) {
                faces.push([a, c, d]);
            }
        }
    }
    glatt_core::TriMesh::new_planar(&pos, &faces).expect("mesh")
}

#[test]
fn gpu_amg_vcycle_equals_its_cpu_twin_and_preconditions_mesh_smoothing() {
    use glatt_core::amg::{affine_near_null_space, AggregationAmg, AmgOptions};
    let Some(ctx) = common::f64_context() else { return };
    let mesh = disk_mesh(40);
    let alpha = 1e-2;
    let q = mesh.energy_matrix(Energy::Hessian).expect("Q");
    let m = mesh.mass_diagonal();
    let a = q
        .add_scaled(alpha, &CsrMatrix::from_diagonal(&m), 1.0 - alpha)
        .expect("A");
    let near_null = affine_near_null_space(mesh.positions(), true);
    let amg = AggregationAmg::new(&a, &near_null, &AmgOptions::default()).expect("AMG");
    assert!(amg.levels() >= 2, "levels {:?}", amg.level_sizes());
    let plan = VcyclePlan::from_amg(&amg, &VcycleOptions::default()).expect("plan");
    assert_eq!(plan.kind(), glatt_gpu::multigrid::VcycleKind::Aggregation);
    let gpu = f64_vcycle(&ctx, plan.clone()).expect("upload");
    let n = a.nrows();
    let mut rng = Rng::new(4);
    let r = rng.vec(n);
    let mut twin = vec![0.0; n];
    plan.apply(&r, &mut twin).expect("twin");
    let d = rel_max_diff(&gpu.apply(&r).expect("apply"), &twin);
    assert!(d <= 1e-10, "GPU AMG V-cycle vs CPU twin: {d}");
    // PCG with it: converges fast and agrees with the direct solve.
    let b: Vec<f64> = mesh
        .positions()
        .iter()
        .zip(&m)
        .map(|(p, mi)| (1.0 - alpha) * mi * ((5.0 * p[0]).sin() + 0.2 * (rng.uniform() - 0.5)))
        .collect();
    let s = gpu.solve(&b, 1e-8, 200).expect("solve");
    assert!(s.iterations <= 60, "{} iterations", s.iterations);
    assert!(relative_residual(&a, &s.x, &b) <= 1e-8);
    let mut direct = DirectSolver::analyze(&a).expect("analyze");
    direct.factorize(&a).expect("factorize");
    let (u, _, _) = direct.solve(&a, &b, 1e-10).expect("direct");
    assert!(rel_l2(&s.x, &u) < 1e-6);
}

/// `alpha Q_L + (1 - alpha) M` (`laplacian`), a right-hand side, and the screened Poisson
/// preconditioner of the system on the grid.
fn screened_system(g: &GridDomain, alpha: f64) -> (CsrMatrix, Vec<f64>, glatt_core::screened::ScreenedPoisson) {
    use glatt_core::screened::{ScreenedLayout, ScreenedPoisson};
    let q = g.energy_matrix(Energy::Laplacian).expect("Q");
    let mass = g.mass_diagonal();
    let a = q
        .add_scaled(alpha, &CsrMatrix::from_diagonal(&mass), 1.0 - alpha)
        .expect("A");
    let (_, b) = hessian_system(g, alpha);
    let l = g.laplacian().expect("grids have one").expect("K");
    let layout = ScreenedLayout::Grid {
        rows: g.rows(),
        cols: g.cols(),
        nodes: g.nodes(),
    };
    let sp = ScreenedPoisson::new(&l, &mass, alpha, &layout).expect("screened Poisson");
    (a, b, sp)
}

#[test]
fn gpu_screened_poisson_equals_its_cpu_twin_solves_laplacian_smoothing_and_updates() {
    let g = disk_two_holes(96);
    let (a, b, mut sp) = screened_system(&g, 1e-3);
    let plan = VcyclePlan::from_screened(&a, &sp, &VcycleOptions::screened()).expect("plan");
    assert!(
        plan.is_screened() && plan.num_levels() >= 3,
        "levels {:?}",
        plan.level_sizes()
    );
    assert_eq!(plan.pcg_operator(), &a);
    // The CPU twin z = V(M V(r)) is symmetric positive definite.
    let n = a.nrows();
    let mut rng = Rng::new(5);
    let (u, v) = (rng.vec(n), rng.vec(n));
    let (mut bu, mut bv) = (vec![0.0; n], vec![0.0; n]);
    plan.apply(&u, &mut bu).expect("apply");
    plan.apply(&v, &mut bv).expect("apply");
    let (vbu, ubv) = (dot(&v, &bu), dot(&u, &bv));
    assert!((vbu - ubv).abs() <= 1e-10 * vbu.abs(), "asymmetric: {vbu} vs {ubv}");
    assert!(dot(&u, &bu) > 0.0);
    // M = h^2 I on grids: the program has no product with M (the first cycle's last step
    // writes h^2 times its output), and equals h^2 V(V(r)) of the plain V-cycle of S's levels.
    assert!(!plan
        .program()
        .iter()
        .any(|op| matches!(op, Op::Spmv { m: Matrix::Mass, .. })));
    let mg_s = sp.grid_multigrid().expect("grid hierarchy");
    let mut ops = vec![sp.operator().clone()];
    ops.extend(mg_s.shared_coarse_operators().map(|m| (*m).clone()));
    let p = mg_s.shared_prolongations().map(|m| (*m).clone()).collect();
    let single = VcyclePlan::from_levels(ops, p, &VcycleOptions::screened()).expect("plan");
    let (mut w1, mut w2) = (vec![0.0; n], vec![0.0; n]);
    single.apply(&u, &mut w1).expect("apply");
    single.apply(&w1, &mut w2).expect("apply");
    let h2 = g.spacing().powi(2);
    let want: Vec<f64> = w2.iter().map(|v| v * h2).collect();
    let d = rel_max_diff(&bu, &want);
    assert!(d <= 1e-12, "V(M V(r)) vs h^2 V(V(r)): {d:e}");
    // The mismatched system is rejected.
    let small = disk_two_holes(40);
    let (a_small, _, _) = screened_system(&small, 1e-3);
    assert!(VcyclePlan::from_screened(&a_small, &sp, &VcycleOptions::default()).is_err());

    let Some(ctx) = common::f64_context() else { return };
    let mut gpu = f64_vcycle(&ctx, plan.clone()).expect("upload");
    // Its levels in block form, the smoothing system and M padded with level 0, and the linear
    // transfers between the padded levels in transfer blocks.
    assert!(gpu.block_rows()[0] > n / 2, "block rows {:?}", gpu.block_rows());
    let transfers = gpu.transfer_rows();
    assert!(
        transfers[0].0 > n / 2 && transfers[0].1 > 0,
        "transfer rows {transfers:?}"
    );
    let d = rel_max_diff(&gpu.apply(&u).expect("device"), &bu);
    assert!(d <= 1e-10, "GPU screened Poisson vs CPU twin: {d:e}");
    let direct = |a: &CsrMatrix| {
        let mut d = DirectSolver::analyze(a).expect("analyze");
        d.factorize(a).expect("factorize");
        d.solve(a, &b, 1e-9).expect("direct").0
    };
    let out = gpu.solve(&b, 1e-8, 100).expect("solve");
    let res = relative_residual(&a, &out.x, &b);
    eprintln!(
        "96x96 laplacian alpha 1e-3, screened Poisson on the device: {} unknowns, levels {:?}, {} iterations, residual {res:e}",
        n,
        gpu.plan().level_sizes(),
        out.iterations
    );
    assert!(
        res <= 1e-8 && out.iterations <= 20,
        "{} iterations, {res:e}",
        out.iterations
    );
    assert!(rel_l2(&out.x, &direct(&a)) <= 1e-6);
    // A new alpha: values rewritten, the result equals a fresh upload and the direct solve.
    sp.set_alpha(4e-3).expect("new alpha");
    let (a2, _, _) = screened_system(&g, 4e-3);
    let next = plan.with_screened(&a2, &sp).expect("plan");
    assert!(gpu.fits(&next));
    gpu.update(next.clone()).expect("update");
    let fresh = f64_vcycle(&ctx, next).expect("upload");
    let d = rel_max_diff(&gpu.apply(&u).expect("updated"), &fresh.apply(&u).expect("fresh"));
    assert!(d <= 1e-12, "updated vs fresh: {d:e}");
    let out2 = gpu.solve(&b, 1e-8, 100).expect("solve at the new alpha");
    assert!(relative_residual(&a2, &out2.x, &b) <= 1e-8);
    assert!(rel_l2(&out2.x, &direct(&a2)) <= 1e-6);
    // A plan of the plain V-cycle has another structure.
    let plain = VcyclePlan::from_multigrid(&a, &hierarchy(&g, &a), &VcycleOptions::default()).expect("plan");
    assert!(!gpu.fits(&plain));
}

/// Data of 1e-200 and 1e200 solve like data of 1 on the device V-cycle (the right-hand side is
/// scaled by a power of two, exactly): the same iterations, the solution scaled back.
#[test]
fn gpu_multigrid_pcg_solves_extreme_data_scales_like_unit_data() {
    let Some(ctx) = common::f64_context() else { return };
    let g = disk_two_holes(32);
    let (a, b) = hessian_system(&g, 1e-3);
    let gpu = f64_from_multigrid(&ctx, &a, &hierarchy(&g, &a), &VcycleOptions::default()).expect("upload");
    let unit = gpu.solve(&b, 1e-8, 200).expect("solve");
    for scale in [1e-200, 1e200] {
        let bs: Vec<f64> = b.iter().map(|v| v * scale).collect();
        let out = gpu.solve(&bs, 1e-8, 200).expect("solve");
        assert_eq!(out.iterations, unit.iterations, "{scale:e}");
        assert!(relative_residual(&a, &out.x, &bs) <= 1e-8, "{scale:e}");
        let back: Vec<f64> = out.x.iter().map(|v| v / scale).collect();
        assert!(rel_l2(&back, &unit.x) <= 1e-12, "{scale:e}");
    }
}

/// The f32 V-cycle ([`Precision::F32Refined`], and what [`Precision::Auto`] gives a device
/// without f64): it matches the f64 CPU twin to f32 accuracy, and the host's f64 PCG with it
/// meets the f64 residual of hessian grid smoothing (as many iterations as the f64 V-cycle, give
/// or take a few), screened Poisson laplacian smoothing, mesh smoothing with AMG, and new values
/// (an update); on a device without f64, Auto is f32 and F64 is refused with the reason; with
/// f64, Auto is f32 on a software adapter and f64 on a hardware one.
#[test]
fn f32_vcycle_matches_its_twin_to_f32_accuracy_and_the_f64_pcg_meets_the_residual() {
    use glatt_core::amg::{affine_near_null_space, AggregationAmg, AmgOptions};
    use glatt_gpu::multigrid::vcycle_precision;
    use glatt_gpu::Precision;
    let Some(ctx) = common::context() else { return };
    // Hessian grid.
    let g = disk_two_holes(96);
    let (a, b) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let plan = VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::default()).expect("plan");
    let gpu = GpuVcycle::with_precision(&ctx, plan.clone(), Precision::F32Refined).expect("upload");
    assert_eq!(gpu.precision(), Precision::F32Refined);
    assert_eq!(gpu.host_coarse_level(), Some(1), "levels {:?}", plan.level_sizes());
    // Its host bytes count the host level's factor (8 per non-zero), which f64 has not.
    let a1 = mg.coarse_operators().next().expect("level 1");
    let factor = 8 * glatt_core::solver::DirectSolver::factor_nonzeros(a1).expect("analysis");
    let f64_gpu = GpuVcycle::with_precision(&ctx, plan.clone(), Precision::F64);
    if let Ok(f64_gpu) = f64_gpu {
        assert_eq!(
            gpu.host_bytes(),
            f64_gpu.host_bytes() + factor + 8 * (a1.nrows() + 1 + a1.nnz())
        );
    }
    assert!(gpu.host_bytes() > factor);
    // The device cycle stops above the host's level: level 0 only.
    assert_eq!(gpu.plan().cycle_levels(), 1);
    assert_eq!(plan.cycle_levels(), plan.num_levels());
    assert!(gpu.plan().program().len() < plan.program().len());
    let n = a.nrows();
    let mut rng = Rng::new(21);
    let r: Vec<f64> = rng.vec(n).iter().map(|v| v - 0.5).collect();
    let full = GpuVcycle::with_precision(
        &ctx,
        VcyclePlan::from_multigrid(
            &a,
            &mg,
            &VcycleOptions {
                truncate_f32: false,
                ..VcycleOptions::default()
            },
        )
        .expect("plan"),
        Precision::F32Refined,
    )
    .expect("upload");
    assert_eq!(full.plan().cycle_levels(), plan.num_levels());
    for (device, twin_plan) in [(&gpu, gpu.plan()), (&full, &plan)] {
        let mut twin = vec![0.0; n];
        twin_plan.apply(&r, &mut twin).expect("twin");
        let d = rel_l2(&device.apply(&r).expect("device"), &twin);
        eprintln!(
            "f32 V-cycle ({} levels) vs the f64 CPU twin: relative l2 difference {d:e}",
            twin_plan.cycle_levels()
        );
        assert!(d <= 1e-3 && d > 0.0, "f32 V-cycle vs twin: {d:e}");
    }
    let full_its = full.solve(&b, 1e-8, 200).expect("f32 solve").iterations;
    let out = gpu.solve(&b, 1e-8, 200).expect("f32 solve");
    let res = relative_residual(&a, &out.x, &b);
    assert!(
        res <= 1e-8 && (res - out.relative_residual).abs() <= 1e-3 * res,
        "{res:e}"
    );
    eprintln!(
        "96x96 hessian f32: {} iterations with the truncated cycle, {full_its} with all levels",
        out.iterations
    );
    assert!(out.iterations <= full_its + 2, "{} vs {full_its}", out.iterations);
    if ctx.has_f64() {
        let f64_its = f64_vcycle(&ctx, plan.clone())
            .expect("upload")
            .solve(&b, 1e-8, 200)
            .expect("f64 solve")
            .iterations;
        eprintln!(
            "96x96 hessian: {} iterations with the f32 V-cycle, {f64_its} with f64",
            out.iterations
        );
        assert!(out.iterations <= f64_its + 4, "{} vs {f64_its}", out.iterations);
    }
    // A new alpha: the values are rewritten in f32 and the host's coarse level refactored, so
    // the preconditioner equals a fresh upload's bit for bit.
    let (a2, _) = hessian_system(&g, 3e-3);
    let next = plan.with_operators(&a2, &hierarchy(&g, &a2)).expect("plan");
    let before = gpu.precondition(&r).expect("precondition");
    let mut updated = gpu;
    assert!(updated.fits(&next));
    updated.update(next.clone()).expect("update");
    let fresh = GpuVcycle::with_precision(&ctx, next, Precision::F32Refined).expect("upload");
    let after = updated.precondition(&r).expect("precondition");
    assert_eq!(after, fresh.precondition(&r).expect("precondition"));
    assert!(rel_l2(&after, &before) > 1e-3, "the update changed nothing");
    let out2 = updated
        .solve_from(&b, Some(&out.x), 1e-8, 200, &mut |_| true)
        .expect("solve");
    assert!(relative_residual(&a2, &out2.x, &b) <= 1e-8);
    // Screened Poisson (laplacian).
    let (al, bl, sp) = screened_system(&g, 1e-3);
    let plan = VcyclePlan::from_screened(&al, &sp, &VcycleOptions::screened()).expect("plan");
    let screened = GpuVcycle::with_precision(&ctx, plan, Precision::F32Refined).expect("upload");
    assert_eq!(screened.host_coarse_level(), None);
    let s = screened.solve(&bl, 1e-8, 100).expect("screened solve");
    assert!(
        relative_residual(&al, &s.x, &bl) <= 1e-8 && s.iterations <= 25,
        "{}",
        s.iterations
    );
    // Mesh AMG.
    let mesh = disk_mesh(40);
    let q = mesh.energy_matrix(Energy::Hessian).expect("Q");
    let m = mesh.mass_diagonal();
    let am = q.add_scaled(1e-2, &CsrMatrix::from_diagonal(&m), 0.99).expect("A");
    let amg = AggregationAmg::new(
        &am,
        &affine_near_null_space(mesh.positions(), true),
        &AmgOptions::default(),
    )
    .expect("AMG");
    let bm: Vec<f64> = mesh
        .positions()
        .iter()
        .zip(&m)
        .map(|(p, mi)| mi * (5.0 * p[0]).sin())
        .collect();
    let plan = VcyclePlan::from_amg(&amg, &VcycleOptions::default()).expect("plan");
    let s = GpuVcycle::with_precision(&ctx, plan, Precision::F32Refined)
        .expect("upload")
        .solve(&bm, 1e-8, 200)
        .expect("mesh solve");
    assert!(
        relative_residual(&am, &s.x, &bm) <= 1e-8 && s.iterations <= 60,
        "{}",
        s.iterations
    );
    // A device without f64.
    let no_f64 = glatt_gpu::GpuContext::new(&glatt_gpu::GpuOptions {
        without_f64: true,
        ..Default::default()
    })
    .expect("a device");
    assert_eq!(
        vcycle_precision(&no_f64, Precision::Auto).expect("auto").0,
        Precision::F32Refined
    );
    // Auto where the device has f64: f64 on a hardware adapter, f32 on a software one (lavapipe).
    let auto = if ctx.has_f64() && !ctx.is_software() {
        Precision::F64
    } else {
        Precision::F32Refined
    };
    assert_eq!(vcycle_precision(&ctx, Precision::Auto).expect("auto").0, auto);
    assert_eq!(
        GpuVcycle::new(
            &ctx,
            VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::default()).expect("plan")
        )
        .expect("auto upload")
        .precision(),
        auto
    );
    let e = GpuVcycle::with_precision(
        &no_f64,
        VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::default()).expect("plan"),
        Precision::F64,
    )
    .expect_err("no f64");
    assert!(e.to_string().contains("SHADER_F64"), "{e}");
    let s = GpuVcycle::new(
        &no_f64,
        VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::default()).expect("plan"),
    )
    .expect("f32 upload")
    .solve(&b, 1e-8, 200)
    .expect("f32 solve");
    assert!(relative_residual(&a, &s.x, &b) <= 1e-8);
}

/// An f32 V-cycle of a matrix beyond f32's range is an input error naming the precision, not
/// an infinite preconditioner.
#[test]
fn an_f32_vcycle_refuses_values_beyond_f32() {
    let Some(ctx) = common::context() else { return };
    let g = disk_two_holes(32);
    let (a, _) = hessian_system(&g, 1e-3);
    let big = a.add_scaled(1e40, &a, 0.0).expect("scaled");
    let plan = VcyclePlan::from_multigrid(&big, &hierarchy(&g, &big), &VcycleOptions::default()).expect("plan");
    let e = GpuVcycle::with_precision(&ctx, plan, glatt_gpu::Precision::F32Refined).expect_err("beyond f32");
    assert!(e.to_string().contains("beyond f32's range"), "{e}");
    // So is an input vector beyond it; one within it cycles, and a scaled one scales back.
    let plan = VcyclePlan::from_multigrid(&a, &hierarchy(&g, &a), &VcycleOptions::default()).expect("plan");
    let v = GpuVcycle::with_precision(&ctx, plan, glatt_gpu::Precision::F32Refined).expect("upload");
    let mut r = vec![0.5; a.nrows()];
    let z = v.apply(&r).expect("within f32");
    r[a.nrows() / 2] = 1e300;
    let e = v.apply(&r).expect_err("beyond f32");
    assert!(
        e.to_string().contains("multigrid input") && e.to_string().contains("beyond f32's range"),
        "{e}"
    );
    let big: Vec<f64> = vec![0.5 * 2f64.powi(60); a.nrows()];
    let zb = v.apply(&big).expect("within f32");
    assert!(zb.iter().zip(&z).all(|(p, q)| *p == q * 2f64.powi(60)));
}

/// The f32 grid V-cycle with the host's coarse correction on an intermediate level (the
/// second coarsest, through a small `host_coarse_max_rows`, so that the correction composes
/// several transfers and the device cycle continues below it) is a symmetric positive definite
/// preconditioner up to f32 rounding, and the f64 PCG with it meets 1e-8.
#[test]
fn the_f32_hybrid_preconditioner_is_symmetric_through_several_levels() {
    use glatt_gpu::Precision;
    let Some(ctx) = common::context() else { return };
    let g = disk_two_holes(96);
    let (a, b) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let sizes = VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::grid())
        .expect("plan")
        .level_sizes();
    let levels = sizes.len();
    assert!(levels >= 4, "levels {sizes:?}");
    let options = VcycleOptions {
        host_coarse_max_rows: sizes[levels - 2],
        ..VcycleOptions::grid()
    };
    let plan = VcyclePlan::from_multigrid(&a, &mg, &options).expect("plan");
    let gpu = GpuVcycle::with_precision(&ctx, plan, Precision::F32Refined).expect("upload");
    assert_eq!(gpu.host_coarse_level(), Some(levels - 2), "levels {sizes:?}");
    let mut rng = Rng::new(9);
    let n = a.nrows();
    for _ in 0..3 {
        let (u, v) = (rng.vec(n), rng.vec(n));
        let (mu, mv) = (gpu.precondition(&u).expect("M u"), gpu.precondition(&v).expect("M v"));
        let (vmu, umv) = (dot(&v, &mu), dot(&u, &mv));
        let scale = dot(&v, &v).sqrt() * dot(&mu, &mu).sqrt();
        assert!(
            (vmu - umv).abs() <= 1e-5 * scale,
            "asymmetric: {vmu} vs {umv} (scale {scale})"
        );
        assert!(dot(&u, &mu) > 0.0 && dot(&v, &mv) > 0.0);
    }
    let s = gpu.solve(&b, 1e-8, 200).expect("solve");
    assert!(
        relative_residual(&a, &s.x, &b) <= 1e-8 && s.iterations <= 20,
        "{}",
        s.iterations
    );
}

/// The deflated f32 solve (`VcycleOptions::deflate_f32`, the default: PCG from a residual that
/// restricts to zero on the host's coarse level, one coarse solve per iteration) meets the f64
/// residual in no more iterations than the symmetric product (plus one), from zero, from a warm
/// start and in the recursive inner form, and gives the same solution to the tolerance; plans
/// without a host level (f64, screened Poisson) are never deflated.
#[test]
fn the_deflated_f32_solve_meets_the_residual_like_the_symmetric_product() {
    use glatt_gpu::Precision;
    let Some(ctx) = common::context() else { return };
    let g = disk_two_holes(96);
    let (a, b) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let upload = |deflate_f32| {
        let o = VcycleOptions {
            deflate_f32,
            ..VcycleOptions::grid()
        };
        let plan = VcyclePlan::from_multigrid(&a, &mg, &o).expect("plan");
        GpuVcycle::with_precision(&ctx, plan, Precision::F32Refined).expect("upload")
    };
    let (def, sym) = (upload(true), upload(false));
    assert!(def.host_coarse_level().is_some());
    assert!(def.is_deflated() && !sym.is_deflated());
    let norm = |v: &[f64]| dot(v, v).sqrt();
    let diff = |x: &[f64], y: &[f64]| {
        let d: Vec<f64> = x.iter().zip(y).map(|(p, q)| p - q).collect();
        norm(&d) / norm(y)
    };
    // From zero.
    let (d, s) = (
        def.solve(&b, 1e-9, 200).expect("deflated"),
        sym.solve(&b, 1e-9, 200).expect("symmetric"),
    );
    eprintln!(
        "96x96 hessian f32: {} iterations deflated, {} symmetric",
        d.iterations, s.iterations
    );
    for x in [&d.x, &s.x] {
        assert!(relative_residual(&a, x, &b) <= 1e-9);
    }
    assert!(d.iterations <= s.iterations + 1, "{} vs {}", d.iterations, s.iterations);
    assert!(diff(&d.x, &s.x) <= 1e-6, "{:e}", diff(&d.x, &s.x));
    // From a warm start that is off in every component (its residual does not restrict to zero).
    let mut rng = Rng::new(5);
    let guess: Vec<f64> =
        d.x.iter()
            .zip(rng.vec(b.len()))
            .map(|(x, e)| x + 1e-3 * (e - 0.5))
            .collect();
    let cold_iterations = d.iterations;
    let (d, s) = (
        def.solve_from(&b, Some(&guess), 1e-9, 200, &mut |_| true)
            .expect("deflated"),
        sym.solve_from(&b, Some(&guess), 1e-9, 200, &mut |_| true)
            .expect("symmetric"),
    );
    for x in [&d.x, &s.x] {
        assert!(relative_residual(&a, x, &b) <= 1e-9);
    }
    eprintln!(
        "from a perturbed solution: {} iterations deflated, {} symmetric ({cold_iterations} from zero)",
        d.iterations, s.iterations
    );
    assert!(
        d.iterations <= s.iterations + 1,
        "warm {} vs {}",
        d.iterations,
        s.iterations
    );
    // The recursive inner form: its recursive residual is the true one, as without deflation.
    let (d, s) = (
        def.solve_recursive(&b, 1e-10, 200).expect("deflated"),
        sym.solve_recursive(&b, 1e-10, 200).expect("symmetric"),
    );
    assert!(d.relative_residual <= 1e-10 && d.iterations <= s.iterations + 1);
    let true_res = relative_residual(&a, &d.x, &b);
    assert!(
        true_res <= 1e-8 && true_res >= 0.5 * d.relative_residual,
        "{true_res:e}"
    );
    assert!(diff(&d.x, &s.x) <= 1e-6, "{:e}", diff(&d.x, &s.x));
    // No host level, no deflation.
    let one = VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::grid()).expect("plan");
    if ctx.has_f64() {
        assert!(!f64_vcycle(&ctx, one).expect("upload").is_deflated());
    }
}

/// The f32 inner solve (`solve_recursive`, the Schur complement's `Sigma` solves): a zero
/// right-hand side gives zero at once; a reachable tolerance is met by the recursive residual
/// (and the true one follows); a cap is no error and reports the residual reached.
#[test]
fn the_f32_inner_solve_stops_on_its_recursive_residual() {
    use glatt_gpu::Precision;
    let Some(ctx) = common::context() else { return };
    let g = disk_two_holes(64);
    let (a, b) = hessian_system(&g, 1e-3);
    let plan = VcyclePlan::from_multigrid(&a, &hierarchy(&g, &a), &VcycleOptions::grid()).expect("plan");
    let gpu = GpuVcycle::with_precision(&ctx, plan, Precision::F32Refined).expect("upload");
    let zero = gpu.solve_recursive(&vec![0.0; a.nrows()], 1e-10, 50).expect("zero");
    assert!(zero.iterations == 0 && zero.x.iter().all(|v| *v == 0.0));
    let s = gpu.solve_recursive(&b, 1e-10, 100).expect("inner solve");
    assert!(s.relative_residual <= 1e-10, "{:e}", s.relative_residual);
    let true_res = relative_residual(&a, &s.x, &b);
    assert!(true_res <= 1e-8, "true residual {true_res:e}");
    let capped = gpu.solve_recursive(&b, 1e-14, 3).expect("capped, no error");
    assert_eq!(capped.iterations, 3);
    assert!(capped.relative_residual > 1e-14 && capped.relative_residual < 1.0);
    let reached = relative_residual(&a, &capped.x, &b);
    assert!(
        (reached - capped.relative_residual).abs() <= 1e-3 * reached,
        "{reached:e}"
    );
}

/// The Schur complement's options: the W-cycle in f64 (and for an unresolved Auto), the grid
/// V-cycle in f32.
#[test]
fn schur_options_take_the_cycle_of_their_precision() {
    use glatt_gpu::Precision;
    assert_eq!(VcycleOptions::schur(Precision::F64).coarse_cycles, 2);
    assert_eq!(VcycleOptions::schur(Precision::Auto).coarse_cycles, 2);
    assert_eq!(VcycleOptions::schur(Precision::F32Refined), VcycleOptions::grid());
    assert_eq!(VcycleOptions::grid().coarse_cycles, 1);
}

/// The grid options' V-cycle (one coarse correction per level) has fewer dispatches than the
/// default W-cycle below level 1 (31 against 41 at 96^2, 51 against 161 at 512^2), stays
/// symmetric positive definite (its CPU twin), and its device PCG (f64, or f32 without
/// SHADER_F64) meets 1e-8 in a few more iterations.
#[test]
fn the_grid_v_cycle_is_shorter_and_still_converges() {
    let g = disk_two_holes(96);
    let (a, b) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let v = VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::grid()).expect("plan");
    let w = VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::default()).expect("plan");
    assert!(v.num_levels() >= 4, "levels {:?}", v.level_sizes());
    assert!(
        v.program().len() < w.program().len(),
        "{} vs {} ops",
        v.program().len(),
        w.program().len()
    );
    let n = a.nrows();
    let mut rng = Rng::new(13);
    let (x, y) = (rng.vec(n), rng.vec(n));
    let (mut vx, mut vy) = (vec![0.0; n], vec![0.0; n]);
    v.apply(&x, &mut vx).expect("twin");
    v.apply(&y, &mut vy).expect("twin");
    let (yvx, xvy) = (dot(&y, &vx), dot(&x, &vy));
    assert!((yvx - xvy).abs() <= 1e-10 * yvx.abs() && dot(&x, &vx) > 0.0);
    let Some(ctx) = common::context() else { return };
    let its = |plan: VcyclePlan| {
        let s = f64_vcycle(&ctx, plan)
            .expect("upload")
            .solve(&b, 1e-8, 200)
            .expect("solve");
        assert!(relative_residual(&a, &s.x, &b) <= 1e-8);
        s.iterations
    };
    let (iv, iw) = (its(v), its(w));
    eprintln!("96x96 hessian: V-cycle {iv} iterations, W-cycle {iw}");
    assert!(iv <= iw + 6, "V {iv} vs W {iw}");
}

/// The block form (padded levels, regular blocks by `mg_block.wgsl`) is in use on the first
/// levels of a 96^2 hierarchy, and its V-cycle equals the CPU twin and the V-cycle without it,
/// in f64 and in f32; the device PCG (whose `q = A p` then runs through the block kernel)
/// converges as without it.
#[test]
fn the_block_form_is_used_and_equals_the_twin_in_both_precisions() {
    let Some(ctx) = common::context() else { return };
    let g = disk_two_holes(96);
    let (a, b) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let n = a.nrows();
    // Every level's kernels run in f32 too (the truncated f32 cycle smoothes level 0 only here).
    let with = VcycleOptions {
        truncate_f32: false,
        ..VcycleOptions::grid()
    };
    let without = VcycleOptions {
        block_form: false,
        ..with.clone()
    };
    let r: Vec<f64> = Rng::new(21).vec(n).iter().map(|v| v - 0.5).collect();
    let mut twin = vec![0.0; n];
    for precision in [Precision::F64, Precision::F32Refined] {
        if precision == Precision::F64 && !ctx.has_f64() {
            common::allow_missing_f64(&ctx);
            continue;
        }
        let plan = VcyclePlan::from_multigrid(&a, &mg, &with).expect("plan");
        plan.apply(&r, &mut twin).expect("twin");
        let blocked = GpuVcycle::with_precision(&ctx, plan.clone(), precision).expect("upload");
        let rows = blocked.block_rows();
        eprintln!(
            "{precision:?}: levels {:?}, rows in regular blocks {rows:?}",
            plan.level_sizes()
        );
        assert!(rows[0] * 4 > 3 * n && rows[1] > 0, "block rows {rows:?}");
        // Level 1's boundary band in window blocks, level 0's (13-point rows) for the row kernel.
        let windows = blocked.window_rows();
        eprintln!("{precision:?}: rows in window blocks {windows:?}");
        assert!(windows[0] == 0 && windows[1] > 0, "window rows {windows:?}");
        let transfers = blocked.transfer_rows();
        eprintln!("{precision:?}: rows of P_l, P_l^T in transfer blocks {transfers:?}");
        assert!(
            transfers[0].0 * 4 > 3 * n && transfers[0].1 > 0,
            "transfer rows {transfers:?}"
        );
        let plain = GpuVcycle::with_precision(
            &ctx,
            VcyclePlan::from_multigrid(&a, &mg, &without).expect("plan"),
            precision,
        )
        .expect("upload");
        assert!(plain.block_rows().iter().all(|&r| r == 0));
        let (zb, zp) = (blocked.apply(&r).expect("apply"), plain.apply(&r).expect("apply"));
        let (d_twin, d_plain) = (rel_l2(&zb, &twin), rel_l2(&zb, &zp));
        eprintln!("{precision:?}: block form vs twin {d_twin:e}, vs the unknowns' order {d_plain:e}");
        let tol = if precision == Precision::F64 { 1e-12 } else { 1e-3 };
        assert!(d_twin <= tol && d_plain <= tol, "{d_twin:e} {d_plain:e}");
        let (sb, sp) = (
            blocked.solve(&b, 1e-8, 100).expect("block form solve"),
            plain.solve(&b, 1e-8, 100).expect("solve"),
        );
        assert!(relative_residual(&a, &sb.x, &b) <= 1e-8);
        assert!(
            sb.iterations.abs_diff(sp.iterations) <= 1,
            "{} vs {}",
            sb.iterations,
            sp.iterations
        );
    }
}

/// The block kernel with tiles of two grid rows per invocation (`mg_block2.wgsl`, the default on
/// software adapters) gives the V-cycle of the one-row kernel (`mg_block.wgsl`, GPUs) bit for
/// bit, in f64 (where it equals the CPU twin to round-off) and in f32, on the hessian hierarchy
/// (its levels 0 to 2 in block form at 192^2: stencil radii 2, 4 and 5) and on the screened
/// Poisson one of `laplacian` (radius 1); so does it with its fine levels' kernels specialised
/// to their stencils (the default) and without.
#[test]
fn two_row_block_tiles_equal_the_one_row_kernel_bit_for_bit() {
    let Some(ctx) = common::context() else { return };
    let g = disk_two_holes(192);
    let (a, _) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let n = a.nrows();
    let r: Vec<f64> = Rng::new(29).vec(n).iter().map(|v| v - 0.5).collect();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let (al, _, sp) = screened_system(&g, 1e-3);
    for precision in [Precision::F64, Precision::F32Refined] {
        if precision == Precision::F64 && !ctx.has_f64() {
            common::allow_missing_f64(&ctx);
            continue;
        }
        let plans = |rows: usize, specialise_blocks: bool| {
            let options = VcycleOptions {
                truncate_f32: false,
                block_tile_rows: Some(rows),
                specialise_blocks,
                ..VcycleOptions::grid()
            };
            let screened = VcycleOptions {
                block_tile_rows: Some(rows),
                specialise_blocks,
                ..VcycleOptions::screened()
            };
            [
                VcyclePlan::from_multigrid(&a, &mg, &options).expect("plan"),
                VcyclePlan::from_screened(&al, &sp, &screened).expect("screened plan"),
            ]
        };
        let pairs = plans(1, true).into_iter().zip(plans(2, true)).zip(plans(2, false));
        for (((one, two), generic), screened) in pairs.zip([false, true]) {
            let mut twin = vec![0.0; n];
            one.apply(&r, &mut twin).expect("twin");
            let v1 = GpuVcycle::with_precision(&ctx, one, precision).expect("upload");
            let v2 = GpuVcycle::with_precision(&ctx, two, precision).expect("upload");
            let v3 = GpuVcycle::with_precision(&ctx, generic, precision).expect("upload");
            eprintln!("{precision:?}: rows in regular blocks {:?}", v2.block_rows());
            assert!(v2.block_rows()[..3].iter().all(|&r| r > 0) && v2.block_rows() == v1.block_rows());
            // The hessian plan's fine level (radius 2) only, every block level of the screened
            // one (radius 1).
            let radius_at_most_2: Vec<usize> = if screened {
                (0..v2.block_rows().len()).filter(|&l| v2.block_rows()[l] > 0).collect()
            } else {
                vec![0]
            };
            assert_eq!(v2.specialised_levels(), &radius_at_most_2[..]);
            assert!(v1.specialised_levels().is_empty() && v3.specialised_levels().is_empty());
            let (z1, z2) = (v1.apply(&r).expect("apply"), v2.apply(&r).expect("apply"));
            assert_eq!(bits(&z1), bits(&z2), "{precision:?}");
            assert_eq!(
                bits(&z2),
                bits(&v3.apply(&r).expect("apply")),
                "{precision:?}: specialised"
            );
            let d = rel_l2(&z2, &twin);
            eprintln!("{precision:?}: two-row tiles vs twin {d:e}");
            assert!(d <= if precision == Precision::F64 { 1e-12 } else { 1e-3 }, "{d:e}");
        }
    }
}

/// `lean`'s V-cycle of `r` and solve of `a x = b` equal `kept`'s bit for bit, and the solve
/// meets 1e-8.
fn assert_same_cycle_and_solve(lean: &GpuVcycle, kept: &GpuVcycle, a: &CsrMatrix, (r, b): (&[f64], &[f64])) {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&lean.apply(r).expect("apply")),
        bits(&kept.apply(r).expect("apply"))
    );
    let (sl, sk) = (
        lean.solve(b, 1e-8, 100).expect("solve"),
        kept.solve(b, 1e-8, 100).expect("solve"),
    );
    assert!(relative_residual(a, &sl.x, b) <= 1e-8);
    assert_eq!((sl.iterations, bits(&sl.x)), (sk.iterations, bits(&sk.x)));
}

/// A plan that drops its host copies at the upload (`keep_host_copies` false; its hierarchy
/// dropped, so that it holds them alone) frees them, and its device V-cycle and solve equal, bit
/// for bit, those of a plan that keeps them, in both precisions; what needs the copies (the CPU
/// twin, new values, `update`) is an error.
#[test]
fn a_plan_that_drops_its_host_copies_frees_them_and_solves_alike() {
    let Some(ctx) = common::context() else { return };
    let g = disk_two_holes(96);
    let (a, b) = hessian_system(&g, 1e-3);
    let mg = hierarchy(&g, &a);
    let n = a.nrows();
    let r: Vec<f64> = Rng::new(23).vec(n).iter().map(|v| v - 0.5).collect();
    let lean_options = VcycleOptions {
        keep_host_copies: false,
        ..VcycleOptions::grid()
    };
    for precision in [Precision::F64, Precision::F32Refined] {
        if precision == Precision::F64 && !ctx.has_f64() {
            common::allow_missing_f64(&ctx);
            continue;
        }
        let kept = GpuVcycle::with_precision(
            &ctx,
            VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::grid()).expect("plan"),
            precision,
        )
        .expect("upload");
        let own = hierarchy(&g, &a);
        let plan = VcyclePlan::from_multigrid(&a, &own, &lean_options).expect("plan");
        drop(own);
        let held = plan.memory_bytes();
        let lean = GpuVcycle::with_precision(&ctx, plan, precision).expect("upload");
        let released = lean.plan().memory_bytes();
        eprintln!(
            "{precision:?}: plan bytes {held} before the upload, {released} after; host bytes {} (kept {})",
            lean.host_bytes(),
            kept.host_bytes()
        );
        assert!(lean.plan().released_host_copies() && !kept.plan().released_host_copies());
        // At 96^2 the f32 cycle's host level is level 1, which stays with P_0 (only P_0^T
        // goes); in f64 the coarse operators and the re-indexed transfers go.
        let most = if precision == Precision::F64 {
            held * 50 / 100
        } else {
            held * 90 / 100
        };
        assert!(released < most, "{released} of {held} bytes left");
        // After the upload the layout keeps its padded maps and block lists only (in f32 beside
        // the host level's factor, which both hold: 3.4 of 4.4 MB kept).
        let (lean_host, kept_host) = (lean.host_bytes(), kept.host_bytes());
        let fraction = if precision == Precision::F64 { 10 } else { 85 };
        assert!(
            lean_host * 100 < kept_host * fraction,
            "host bytes {lean_host} of {kept_host}"
        );
        assert_eq!(lean.device_bytes(), kept.device_bytes());
        assert_same_cycle_and_solve(&lean, &kept, &a, (&r, &b));
        let mut z = vec![0.0; n];
        let twin = lean.plan().apply(&r, &mut z).expect_err("the twin needs the copies");
        assert!(twin.to_string().contains("keep_host_copies"), "{twin}");
        assert!(lean.plan().with_operators(&a, &mg).is_err());
        let mut lean = lean;
        let fresh = VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::grid()).expect("plan");
        assert!(!lean.fits(&fresh));
        assert!(lean.update(fresh).is_err());
    }
}

/// A screened Poisson plan (`laplacian`) shares a shared smoothing system, and dropping its
/// host copies at the upload drops the layout's re-indexed system too (its stencil form holds
/// what the device uploads) and the plan's `S`, prolongations and `M` (folded into the first
/// cycle: no product with it), with the same V-cycle and solve bit for bit.
#[test]
fn a_screened_plan_shares_its_system_and_drops_the_padded_copy() {
    use std::sync::Arc;
    let g = disk_two_holes(96);
    let (a, b, sp) = screened_system(&g, 1e-3);
    let shared = Arc::new(a.clone());
    let copied = VcyclePlan::from_screened(&a, &sp, &VcycleOptions::screened()).expect("plan");
    let plan = VcyclePlan::from_screened(&shared, &sp, &VcycleOptions::screened()).expect("plan");
    assert_eq!(plan.memory_bytes() + a.memory_bytes(), copied.memory_bytes());
    let Some(ctx) = common::context() else { return };
    assert!(!plan
        .program()
        .iter()
        .any(|op| matches!(op, Op::Spmv { m: Matrix::Mass, .. })));
    // The lean plan alone holds its hierarchy's matrices (its own hierarchy, dropped).
    let own = screened_system(&g, 1e-3).2;
    let lean = VcyclePlan::from_screened(
        &shared,
        &own,
        &VcycleOptions {
            keep_host_copies: false,
            ..VcycleOptions::screened()
        },
    )
    .expect("plan");
    drop(own);
    let held = lean.memory_bytes();
    let (kept, lean) = (
        f64_vcycle(&ctx, plan).expect("upload"),
        f64_vcycle(&ctx, lean).expect("upload"),
    );
    let released = lean.plan().memory_bytes();
    eprintln!(
        "host bytes: kept {}, dropped {}; lean plan {held} before the upload, {released} after",
        kept.host_bytes(),
        lean.host_bytes()
    );
    // After the upload the layout keeps its padded maps and block lists, the plan no diagonals
    // and no stencil, block or transfer forms.
    assert!(lean.host_bytes() * 10 < kept.host_bytes());
    assert!(released * 10 < held * 3, "{released} of {held} bytes left");
    assert!(lean.plan().pcg_operator_form().is_none() && kept.plan().pcg_operator_form().is_some());
    assert_eq!(lean.device_bytes(), kept.device_bytes());
    let r: Vec<f64> = Rng::new(29).vec(a.nrows()).iter().map(|v| v - 0.5).collect();
    assert_same_cycle_and_solve(&lean, &kept, &a, (&r, &b));
    // Without block forms level 0 is not padded: the device stores the plan's stencil form of
    // the system, which the lean plan keeps until the upload and drops after it.
    let plain = VcycleOptions {
        block_form: false,
        ..VcycleOptions::screened()
    };
    let kept = f64_vcycle(&ctx, VcyclePlan::from_screened(&shared, &sp, &plain).expect("plan")).expect("upload");
    let lean_plan = VcyclePlan::from_screened(
        &shared,
        &sp,
        &VcycleOptions {
            keep_host_copies: false,
            ..plain
        },
    )
    .expect("plan");
    assert!(lean_plan.pcg_operator_form().is_some());
    let lean = f64_vcycle(&ctx, lean_plan).expect("upload");
    assert!(lean.plan().pcg_operator_form().is_none() && kept.plan().pcg_operator_form().is_some());
    assert!(lean.host_bytes() <= kept.host_bytes() && lean.plan().memory_bytes() < kept.plan().memory_bytes());
    assert_eq!(lean.device_bytes(), kept.device_bytes());
    assert_same_cycle_and_solve(&lean, &kept, &a, (&r, &b));
}

/// New values that break a level's block form (one row of the fine operator perturbed, so
/// that rows near it leave the interior stencil on every level) make `update` upload anew: the
/// result equals a fresh upload bit for bit in f64 and f32, the regular blocks follow the new
/// values, and the f64 cycle equals the twin. (Without stencil forms, so that the plan itself
/// still fits: with them the perturbed rows change the plan's stencil forms too and `fits` sends
/// the caller to a fresh upload.)
#[test]
fn an_update_that_breaks_a_block_form_uploads_anew() {
    let Some(ctx) = common::context() else { return };
    let g = disk_two_holes(64);
    let (a, _) = hessian_system(&g, 1e-3);
    // Scale one interior row and column symmetrically (the system stays SPD).
    let mid = g.unknown(32, 32).expect("an interior node");
    let mut a2 = a.clone();
    let rp = a2.row_ptr().to_vec();
    let ci: Vec<usize> = a2.col_idx().iter().map(|&c| c as usize).collect();
    for row in 0..a2.nrows() {
        for (k, &col) in ci.iter().enumerate().take(rp[row + 1]).skip(rp[row]) {
            if row == mid || col == mid {
                a2.values_mut()[k] *= if row == mid && col == mid { 1.21 } else { 1.1 };
            }
        }
    }
    let options = VcycleOptions {
        stencil_form: false,
        ..VcycleOptions::grid()
    };
    for precision in [Precision::F64, Precision::F32Refined] {
        let mut mg = hierarchy(&g, &a);
        let plan = VcyclePlan::from_multigrid(&a, &mg, &options).expect("plan");
        let mut gpu = GpuVcycle::with_precision(&ctx, plan.clone(), precision).expect("upload");
        let before = gpu.block_rows();
        mg.rebuild(&a2).expect("rebuild");
        let plan2 = plan.with_operators(&a2, &mg).expect("plan of the new values");
        assert!(gpu.fits(&plan2));
        gpu.update(plan2.clone()).expect("update");
        let after = gpu.block_rows();
        assert!(
            after[0] < before[0],
            "{precision:?}: block rows {before:?} -> {after:?}"
        );
        let fresh = GpuVcycle::with_precision(&ctx, plan2.clone(), precision).expect("fresh upload");
        assert_eq!(fresh.block_rows(), after);
        let r = Rng::new(4).vec(a.nrows());
        assert_eq!(
            gpu.apply(&r).expect("apply"),
            fresh.apply(&r).expect("apply"),
            "{precision:?}"
        );
        if precision == Precision::F64 {
            let mut twin = vec![0.0; r.len()];
            plan2.apply(&r, &mut twin).expect("twin");
            assert!(rel_l2(&gpu.apply(&r).expect("apply"), &twin) <= 1e-10);
        }
    }
}

/// Under `accept_roundoff`, a tolerance far below the f64 round-off floor: the device solve (its
/// own PCG loop in f64, the host's `glatt_core::solver::pcg` in f32) stops at the floor,
/// iterations before the recurrence meets the tolerance, with a residual within the margin of
/// the floor and the deeper iterate's values.
#[test]
fn a_device_solve_stops_at_the_roundoff_floor_before_the_recurrence_meets_the_tolerance() {
    use glatt_core::solver::{roundoff_floor, StopRule, ROUNDOFF_MARGIN};
    let Some(ctx) = common::f64_context() else { return };
    // hessian at 128^2 and alpha 0.5: a floor of several 1e-8 against a tolerance of 1e-11.
    let g = disk_two_holes(128);
    let (a, b) = hessian_system(&g, 0.5);
    let mg = hierarchy(&g, &a);
    let rule = StopRule {
        tol: 1e-11,
        accept_roundoff: true,
    };
    for precision in [Precision::F64, Precision::F32Refined] {
        let plan = VcyclePlan::from_multigrid(&a, &mg, &VcycleOptions::grid()).expect("plan");
        let gpu = GpuVcycle::with_precision(&ctx, plan, precision).expect("upload");
        // The recurrence alone to the tolerance (no look at the floor).
        let deep = gpu.solve_recursive(&b, rule.tol, 200).expect("recursive solve");
        let out = gpu
            .solve_from(&b, None, rule, 200, &mut |_| true)
            .expect("accepted at the floor");
        let floor = out.roundoff_floor.expect("accepted at the floor, and said so");
        assert!(floor > 1000.0 * rule.tol, "{precision:?}: floor {floor:e}");
        let res = relative_residual(&a, &out.x, &b);
        assert!(
            res <= ROUNDOFF_MARGIN * roundoff_floor(&a, &out.x, &b),
            "{precision:?}: {res:e} against {floor:e}"
        );
        assert!(
            out.iterations + 2 <= deep.iterations,
            "{precision:?}: {} iterations against the recurrence's {}",
            out.iterations,
            deep.iterations
        );
        let diff = rel_max_diff(&out.x, &deep.x);
        eprintln!(
            "{precision:?}: {} iterations at the floor {floor:.2e} (residual {res:.2e}), the recurrence {} to {:.0e}, values {diff:.1e} apart",
            out.iterations, deep.iterations, rule.tol
        );
        assert!(diff <= 1e-7, "{precision:?}: {diff:e}");
    }
}
