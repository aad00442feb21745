//! Every kernel against its CPU twin on random inputs: sizes that are not multiples of the
//! workgroup size, single-element and empty systems, both precisions.

mod common;

use common::{context, random_spd, rel_max_diff, Rng};
use glatt_core::{CsrMatrix, Energy, GridDomain, LinearOperator};
use glatt_gpu::cpu::run_stage;
use glatt_gpu::{GpuContext, GpuSystem, PcgState, Precision, Stage};

fn precisions(ctx: &GpuContext) -> Vec<(Precision, f64)> {
    let mut v = vec![(Precision::F32Refined, 2e-5)];
    common::allow_missing_f64(ctx);
    if ctx.has_f64() {
        v.push((Precision::F64, 1e-12));
    }
    v
}

fn random_state(n: usize, m: usize, rng: &mut Rng) -> PcgState {
    PcgState {
        x: (0..m).map(|_| rng.vec(n)).collect(),
        r: (0..m).map(|_| rng.vec(n)).collect(),
        p: (0..m).map(|_| rng.vec(n)).collect(),
        q: (0..m).map(|_| rng.vec(n)).collect(),
        scalars: (0..m)
            .map(|_| {
                [
                    1.0 + rng.uniform().abs(),
                    0.3 * rng.uniform(),
                    0.5 * rng.uniform(),
                    0.0,
                    1e-30,
                    0.0,
                    0.0,
                    0.0,
                ]
            })
            .collect(),
        // The last right-hand side is inactive: every kernel must leave it untouched.
        status: (0..m).map(|j| [u32::from(j + 1 < m || m == 1), 7, 0, 0]).collect(),
    }
}

/// Runs `stages` on the device and on the CPU twin and compares everything; returns the twin's
/// state.
fn compare(sys: &GpuSystem, state: &PcgState, stages: &[Stage], tol: f64, what: &str) -> PcgState {
    let mut gpu = state.clone();
    sys.run_stages(&mut gpu, stages).expect("device stages");
    let mut cpu = state.clone();
    let inv = sys.inverse_diagonal();
    for &s in stages {
        run_stage(sys.host_operator(), &inv, &mut cpu, s);
    }
    assert_eq!(gpu.status, cpu.status, "{what} {stages:?}: status");
    for (name, g, c) in [
        ("x", &gpu.x, &cpu.x),
        ("r", &gpu.r, &cpu.r),
        ("p", &gpu.p, &cpu.p),
        ("q", &gpu.q, &cpu.q),
    ] {
        assert_eq!(g.len(), c.len(), "{what} {stages:?}: {name} right-hand sides");
        for j in 0..g.len() {
            let d = rel_max_diff(&g[j], &c[j]);
            assert!(d <= tol, "{what} {stages:?}: {name}[{j}] differs by {d:e}");
        }
    }
    assert_eq!(gpu.scalars.len(), cpu.scalars.len(), "{what}: scalars");
    for j in 0..gpu.scalars.len() {
        for k in 0..6 {
            let (a, b) = (gpu.scalars[j][k], cpu.scalars[j][k]);
            assert!(
                (a - b).abs() <= tol * 10.0 * b.abs().max(1e-300) || a == b,
                "{what} {stages:?}: scalar {k} of rhs {j}: gpu {a:e} cpu {b:e}"
            );
        }
    }
    cpu
}

fn check_all_stages(sys: &GpuSystem, tol: f64, what: &str, rng: &mut Rng) {
    let n = sys.unknowns();
    for m in [1usize, 3] {
        let s = random_state(n, m, rng);
        compare(sys, &s, &[Stage::Direction], tol, what);
        compare(sys, &s, &[Stage::Operator], tol, what);
        compare(sys, &s, &[Stage::Operator, Stage::Alpha], tol, what);
        compare(sys, &s, &[Stage::Update], tol, what);
        compare(sys, &s, &[Stage::Update, Stage::Beta], tol, what);
        // The stopping branch: a target every residual meets at once.
        let mut met = s.clone();
        met.scalars.iter_mut().for_each(|c| c[4] = 1e30);
        let after = compare(sys, &met, &[Stage::Update, Stage::Beta], tol, what);
        assert_ne!(
            after.status[0], met.status[0],
            "{what}: the met target changed no status"
        );
        // The breakdown branch: a vanishing direction, p . A p = 0.
        let mut flat = s.clone();
        flat.p.iter_mut().for_each(|p| p.fill(0.0));
        let after = compare(sys, &flat, &[Stage::Operator, Stage::Alpha], tol, what);
        assert_ne!(
            after.status[0], flat.status[0],
            "{what}: the breakdown changed no status"
        );
    }
}

#[test]
fn csr_kernels_match_cpu_twins() {
    let Some(ctx) = context() else { return };
    let mut rng = Rng::new(1);
    for n in [1usize, 5, 255, 257, 1030] {
        let a = random_spd(n, &mut rng);
        for (prec, tol) in precisions(&ctx) {
            let sys = GpuSystem::from_csr(&ctx, &a, prec).expect("system");
            check_all_stages(&sys, tol, &format!("csr n={n} {prec:?}"), &mut rng);
        }
    }
}

#[test]
fn empty_system_is_handled() {
    let Some(ctx) = context() else { return };
    let a = CsrMatrix::from_triplets(0, 0, &[]).expect("empty");
    let sys = GpuSystem::from_csr(&ctx, &a, Precision::Auto).expect("system");
    assert_eq!(sys.apply(&[vec![]]).expect("apply"), vec![Vec::<f64>::new()]);
    let (u, stats) = sys.solve(&[vec![]], 1e-8, 10, &mut |_| true).expect("solve");
    assert_eq!(u, vec![Vec::<f64>::new()]);
    assert_eq!(stats.iterations, 0);
    assert!(sys.solve(&[], 1e-8, 10, &mut |_| true).expect("no rhs").0.is_empty());
}

fn random_grid(rows: usize, cols: usize, rng: &mut Rng) -> GridDomain {
    // A disk with random holes punched in: irregular boundaries and isolated nodes.
    let mask = (0..rows * cols)
        .map(|k| {
            let (r, c) = ((k / cols) as f64, (k % cols) as f64);
            let (cr, cc) = (rows as f64 / 2.0, cols as f64 / 2.0);
            let inside = (r - cr).powi(2) / (cr * cr) + (c - cc).powi(2) / (cc * cc) < 0.95;
            inside && rng.below(10) != 0
        })
        .collect();
    GridDomain::new(rows, cols, 0.07, mask).expect("grid")
}

#[test]
fn grid_kernels_match_cpu_twins() {
    let Some(ctx) = context() else { return };
    let mut rng = Rng::new(2);
    // 37 x 29: neither dimension a multiple of the 16 x 16 tile; a 1 x 1 grid; a full 17 x 33 grid.
    let domains = [
        random_grid(37, 29, &mut rng),
        GridDomain::new(1, 1, 1.0, vec![true]).expect("single"),
        GridDomain::new(17, 33, 0.05, vec![true; 17 * 33]).expect("full"),
    ];
    for d in &domains {
        for e in Energy::ALL {
            for (prec, tol) in precisions(&ctx) {
                let sys = GpuSystem::grid_smoothing(&ctx, d, e, 0.3, prec).expect("system");
                check_all_stages(
                    &sys,
                    tol,
                    &format!("grid {}x{} {e} {prec:?}", d.rows(), d.cols()),
                    &mut rng,
                );
                let fixed: Vec<usize> = (0..d.num_unknowns()).filter(|k| k % 7 == 3).collect();
                let sys = GpuSystem::grid_interpolation(&ctx, d, e, &fixed, prec).expect("system");
                let s = random_state(d.num_unknowns(), 2, &mut rng);
                compare(
                    &sys,
                    &s,
                    &[Stage::Operator, Stage::Alpha],
                    tol,
                    &format!("interp {e} {prec:?}"),
                );
            }
        }
    }
}

#[test]
fn grid_twin_matches_the_assembled_fixture() {
    // The CPU twin itself against grid24x20.hessian_energy.mtx (h^2 H^T H), column by column.
    let d = common::grid24x20();
    let q = common::read_mtx("grid24x20.hessian_energy.mtx");
    let h = d.spacing();
    let op = glatt_gpu::GridOperator::new(&d, Energy::Hessian, 1.0 / (h * h), 0.0, &[]);
    let n = d.num_unknowns();
    let mut rng = Rng::new(3);
    for _ in 0..3 {
        let x = rng.vec(n);
        let mut y = vec![0.0; n];
        op.apply(&x, &mut y);
        let d = rel_max_diff(&y, &q.mul_vec(&x));
        assert!(d < 1e-12, "twin differs from fixture by {d:e}");
    }
    let diag = op.diagonal();
    assert!(rel_max_diff(&diag, &q.diagonal()) < 1e-12);
}

#[test]
fn laplacian_twins_match_assembled_k() {
    let mut rng = Rng::new(4);
    let d = random_grid(23, 31, &mut rng);
    let (k, keep) = common::assembled_k(&d);
    let h = d.spacing();
    for (e, w) in [
        (Energy::Laplacian, vec![1.0; keep.len()]),
        (Energy::LaplacianNatural, keep.clone()),
    ] {
        let q = k.transpose_weighted_product(&w).expect("KtWK").scaled(1.0 / (h * h));
        let a = q
            .scaled(0.4)
            .add_scaled(1.0, &CsrMatrix::identity(q.nrows()), 0.6 * h * h)
            .expect("A");
        let op = glatt_gpu::GridOperator::new(&d, e, 0.4 / (h * h), 0.6 * h * h, &[]);
        let x = rng.vec(d.num_unknowns());
        let mut y = vec![0.0; x.len()];
        op.apply(&x, &mut y);
        assert!(rel_max_diff(&y, &a.mul_vec(&x)) < 1e-12, "{e}");
        assert!(rel_max_diff(&op.diagonal(), &a.diagonal()) < 1e-12, "{e} diagonal");
    }
}

#[test]
fn device_reductions_are_deterministic() {
    let Some(ctx) = context() else { return };
    let mut rng = Rng::new(5);
    let d = random_grid(61, 47, &mut rng);
    let sys = GpuSystem::grid_smoothing(&ctx, &d, Energy::Hessian, 0.01, Precision::F32Refined).expect("system");
    let s = random_state(d.num_unknowns(), 2, &mut rng);
    let mut first = s.clone();
    sys.run_stages(&mut first, &[Stage::Operator, Stage::Alpha, Stage::Update, Stage::Beta])
        .expect("run");
    for _ in 0..3 {
        let mut again = s.clone();
        sys.run_stages(&mut again, &[Stage::Operator, Stage::Alpha, Stage::Update, Stage::Beta])
            .expect("run");
        assert_eq!(again.scalars, first.scalars, "reductions differ between runs");
    }
}

#[test]
fn grid_twin_matches_core_energy_matrices() {
    use glatt_core::Discretization;
    let mut rng = Rng::new(6);
    for d in [common::grid24x20(), random_grid(29, 41, &mut rng)] {
        let h = d.spacing();
        for e in Energy::ALL {
            let q = d.energy_matrix(e).expect("assembled energy");
            let a = q
                .scaled(0.25)
                .add_scaled(1.0, &CsrMatrix::identity(q.nrows()), 0.75 * h * h)
                .expect("A");
            let op = glatt_gpu::GridOperator::new(&d, e, 0.25 / (h * h), 0.75 * h * h, &[]);
            let x = rng.vec(d.num_unknowns());
            let mut y = vec![0.0; x.len()];
            op.apply(&x, &mut y);
            let diff = rel_max_diff(&y, &a.mul_vec(&x));
            assert!(diff < 1e-12, "{e}: twin differs from energy_matrix by {diff:e}");
            assert!(rel_max_diff(&op.diagonal(), &a.diagonal()) < 1e-12, "{e} diagonal");
        }
    }
}

#[test]
fn raster_code_twin_matches_grid_operator() {
    // The code words and the strip-sweep arithmetic of the grid kernels (CPU twin on the raster)
    // against the reference stencil twin, with and without fixed nodes; every raster position that
    // is not an unknown must come out 0 (the kernels write whole strips).
    use glatt_gpu::raster::{apply_codes, codes, Raster};
    let mut rng = Rng::new(7);
    let domains = [
        random_grid(37, 29, &mut rng),
        random_grid(5, 3, &mut rng),
        GridDomain::new(1, 1, 1.0, vec![true]).expect("single"),
        GridDomain::new(3, 9, 0.5, vec![true; 27]).expect("thin"),
        GridDomain::new(17, 33, 0.05, vec![true; 17 * 33]).expect("full"),
    ];
    for d in &domains {
        let n = d.num_unknowns();
        for e in Energy::ALL {
            for with_fixed in [false, true] {
                let fixed: Vec<bool> = if with_fixed {
                    (0..n).map(|k| k % 5 == 2).collect()
                } else {
                    Vec::new()
                };
                let op = glatt_gpu::GridOperator::new(d, e, 0.7, 0.2, &fixed);
                let g = Raster::new(&op);
                let cw = codes(&op, &g);
                let x = rng.vec(n);
                let mut px = vec![0.0; g.len()];
                g.scatter(&x, &mut px);
                let mut q = vec![0.0; g.len()];
                let free = with_fixed.then(|| g.free_mask(op.fixed()));
                apply_codes(e, &g, &cw, (0.7, 0.2), free.as_deref(), &px, &mut q);
                let mut y = vec![0.0; n];
                op.apply(&x, &mut y);
                let what = format!("{}x{} {e} fixed={with_fixed}", d.rows(), d.cols());
                assert!(rel_max_diff(&g.gather(&q), &y) < 1e-14, "{what}: raster twin differs");
                let mut back = vec![0.0; g.len()];
                g.scatter(&g.gather(&q), &mut back);
                assert_eq!(back, q, "{what}: non-zero outside the unknowns");
                // The vector kernels' work list covers each unknown's vec4 exactly once.
                let list = glatt_gpu::raster::work_list(Some(&g), g.len());
                let mut seen = vec![0u32; g.len() / 4];
                for item in list.chunks_exact(2) {
                    assert!(
                        item[1] >= 1 && item[1] <= glatt_gpu::layout::UPDATE_CHUNK,
                        "{what}: item size"
                    );
                    for v in item[0]..item[0] + item[1] {
                        seen[v as usize] += 1;
                    }
                }
                assert!(seen.iter().all(|&c| c <= 1), "{what}: work list overlaps");
                let mut ones = vec![0.0; g.len()];
                g.scatter(&vec![1.0; n], &mut ones);
                for (v, &c) in seen.iter().enumerate() {
                    let has = ones[4 * v..4 * v + 4].iter().any(|&x| x != 0.0);
                    assert!(!has || c == 1, "{what}: vec4 {v} with unknowns not in the work list");
                }
            }
        }
    }
}

/// `||a - b|| / ||b||` (every vector of the lists together).
fn rel_err(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        for (u, v) in x.iter().zip(y) {
            num += (u - v) * (u - v);
            den += v * v;
        }
    }
    (num / den).sqrt()
}

/// The device outer residual of the f32 path against the f64 twin on random x and b: ~1e-14 in
/// double-single (forced) and f64 (where the adapter has it); the f32 operator kernel does not
/// come close; the device's residual norms (f32 partial sums) to 1e-5.
fn check_refinement_residual(sys: &GpuSystem, what: &str, rng: &mut Rng) {
    use glatt_gpu::refine::{residual, Extended};
    let n = sys.unknowns();
    let x: Vec<Vec<f64>> = (0..2).map(|_| rng.vec(n).iter().map(|v| v - 0.5).collect()).collect();
    let b: Vec<Vec<f64>> = (0..2).map(|_| rng.vec(n)).collect();
    let twin: Vec<Vec<f64>> = x
        .iter()
        .zip(&b)
        .map(|(x, b)| residual(sys.host_operator(), x, b))
        .collect();
    // The mode asked for is the mode run: double-single only where asked, f64 otherwise.
    let expected = match sys.precision() {
        Precision::F32DoubleSingle => Extended::DoubleSingle,
        _ => Extended::F64,
    };
    assert_eq!(sys.outer_precision(), expected, "{what}: {:?}", sys.precision());
    let (r, rel) = sys.device_residual(&x, &b).expect("device residual");
    let err = rel_err(&r, &twin);
    let tol = match sys.outer_precision() {
        Extended::DoubleSingle => 1e-13,
        Extended::F64 => 1e-14,
    };
    assert!(err <= tol, "{what} {:?}: residual error {err:e}", sys.outer_precision());
    for j in 0..2 {
        let nr = twin[j].iter().map(|v| v * v).sum::<f64>().sqrt();
        let nb = b[j].iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(
            (rel[j] - nr / nb).abs() <= 1e-5 * nr / nb,
            "{what}: norm {} vs {}",
            rel[j],
            nr / nb
        );
    }
    // A plain f32 residual (the f32 operator kernel on x rounded to f32) misses the tolerance.
    let y = sys.apply(&x).expect("f32 operator");
    let plain: Vec<Vec<f64>> = y
        .iter()
        .zip(&b)
        .map(|(y, b)| b.iter().zip(y).map(|(b, y)| b - y).collect())
        .collect();
    let plain_err = rel_err(&plain, &twin);
    assert!(
        plain_err > 1e3 * tol,
        "{what}: the f32 residual is already accurate ({plain_err:e})"
    );
}

#[test]
fn refinement_residual_matches_f64_twin() {
    let Some(ctx) = context() else { return };
    let mut rng = Rng::new(11);
    let mut modes = vec![Precision::F32DoubleSingle];
    common::allow_missing_f64(&ctx);
    if ctx.has_f64() {
        modes.push(Precision::F32Refined);
    }
    let domains = [random_grid(37, 29, &mut rng), common::grid24x20()];
    for prec in modes {
        for d in &domains {
            for e in Energy::ALL {
                let sys = GpuSystem::grid_smoothing(&ctx, d, e, 0.01, prec).expect("grid");
                assert_eq!(sys.precision(), prec);
                check_refinement_residual(&sys, &format!("grid smoothing {e}"), &mut rng);
                let n = d.num_unknowns();
                let fixed: Vec<usize> = (0..n).filter(|k| k % 7 == 3).collect();
                let sys = GpuSystem::grid_interpolation(&ctx, d, e, &fixed, prec).expect("grid");
                check_refinement_residual(&sys, &format!("grid interpolation {e}"), &mut rng);
            }
        }
        let a = random_spd(301, &mut rng);
        let sys = GpuSystem::from_csr(&ctx, &a, prec).expect("csr");
        check_refinement_residual(&sys, "csr", &mut rng);
        let planexy = common::read_mtx("planexy.hessian_energy.mtx");
        let sys = GpuSystem::from_csr(&ctx, &planexy, prec).expect("csr");
        check_refinement_residual(&sys, "planexy", &mut rng);
    }
}
