//! Solves off the UI thread: one worker thread takes jobs from a channel, reports progress
//! through shared state and sends results back; stale jobs are skipped, running ones cancelled.

use glatt::prelude::*;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex};

/// The backend the user picked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BackendChoice {
    /// CPU sparse Cholesky (fast for these 4th-order systems): the default.
    Cpu,
    /// The GPU (the demo's own wgpu device when it has one): the device V-cycle for grid
    /// `hessian` and meshes, the screened Poisson V-cycles for `laplacian`, the Schur complement
    /// preconditioner with device inner solves for `laplacian-natural` (f32 V-cycles inside
    /// the host's f64 PCG where the device has no f64).
    Gpu,
    /// The GPU when an adapter exists, else the CPU.
    Auto,
}

impl BackendChoice {
    /// All choices, in UI order.
    pub const ALL: [BackendChoice; 3] = [BackendChoice::Cpu, BackendChoice::Gpu, BackendChoice::Auto];

    /// UI label.
    pub fn label(self) -> &'static str {
        match self {
            BackendChoice::Cpu => "cpu (direct)",
            BackendChoice::Gpu => "gpu (multigrid)",
            BackendChoice::Auto => "auto",
        }
    }
}

/// What to solve.
#[derive(Debug, Clone)]
pub enum Problem {
    /// Smoothing data on a grid.
    GridSmooth {
        /// The domain.
        domain: Arc<GridDomain>,
        /// One value per unknown.
        data: Arc<Vec<f64>>,
    },
    /// Interpolating fixed values on a grid.
    GridInterpolate {
        /// The domain.
        domain: Arc<GridDomain>,
        /// Fixed unknowns.
        fixed: Vec<usize>,
        /// Their values.
        values: Vec<f64>,
    },
    /// Smoothing one or more fields (three for fairing) on a mesh.
    MeshSmooth {
        /// The mesh.
        mesh: Arc<TriMesh>,
        /// Right-hand sides, one value per vertex each.
        data: Arc<Vec<Vec<f64>>>,
    },
}

/// A solve request.
#[derive(Debug, Clone)]
pub struct Job {
    /// Which pane (0: left energy, 1: right energy).
    pub slot: usize,
    /// The app's generation when the job was made; results of older generations are dropped.
    pub generation: u64,
    /// The problem.
    pub problem: Problem,
    /// The energy.
    pub energy: Energy,
    /// Smoothing weight.
    pub alpha: f64,
    /// The backend.
    pub backend: BackendChoice,
}

/// Values (one vector per right-hand side) and statistics of a solve.
pub type Solved = (Arc<Vec<Vec<f64>>>, SolveStats);

/// A finished (or failed) solve.
#[derive(Debug, Clone)]
pub struct JobResult {
    /// The pane.
    pub slot: usize,
    /// The job's generation.
    pub generation: u64,
    /// The energy solved with.
    pub energy: Energy,
    /// The values (one vector per right-hand side) and statistics, or the error's line.
    pub outcome: Result<Solved, String>,
    /// A note from the backend choice (for example: no GPU adapter, solved on the CPU).
    pub note: Option<String>,
}

/// The running job's progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Running {
    /// The pane.
    pub slot: usize,
    /// Iterations so far (0 for the direct solver until it is done).
    pub iterations: usize,
    /// The residual estimate.
    pub relative_residual: f64,
    /// Seconds since the job started.
    pub seconds: f64,
}

/// The GPU device the demo renders with, shared with the solver.
#[derive(Clone)]
pub struct SharedDevice {
    /// Device.
    pub device: eframe::wgpu::Device,
    /// Queue.
    pub queue: eframe::wgpu::Queue,
    /// Adapter information.
    pub info: eframe::wgpu::AdapterInfo,
}

/// The handle the UI keeps: submit jobs, poll results, read progress, cancel.
pub struct Worker {
    jobs: Sender<Job>,
    results: Receiver<JobResult>,
    current: Arc<AtomicU64>,
    cancel: Arc<AtomicBool>,
    running: Arc<Mutex<Option<Running>>>,
    pending: usize,
}

impl Worker {
    /// Starts the worker thread; `repaint` is called whenever something changed.
    pub fn start(shared: Option<SharedDevice>, repaint: impl Fn() + Send + 'static) -> Self {
        let (job_tx, job_rx) = channel::<Job>();
        let (res_tx, res_rx) = channel::<JobResult>();
        let current = Arc::new(AtomicU64::new(0));
        let cancel = Arc::new(AtomicBool::new(false));
        let running = Arc::new(Mutex::new(None));
        let (cur, can, run) = (current.clone(), cancel.clone(), running.clone());
        std::thread::Builder::new()
            .name("glatt-demo-solver".into())
            .spawn(move || worker_loop(job_rx, res_tx, cur, can, run, shared, repaint))
            .ok();
        Self {
            jobs: job_tx,
            results: res_rx,
            current,
            cancel,
            running,
            pending: 0,
        }
    }

    /// Starts a new generation: older queued jobs are skipped and a running one is cancelled.
    pub fn new_generation(&mut self, generation: u64) {
        self.current.store(generation, Ordering::SeqCst);
        self.cancel.store(true, Ordering::SeqCst);
    }

    /// Queues a job (of the current generation).
    pub fn submit(&mut self, job: Job) {
        if self.jobs.send(job).is_ok() {
            self.pending += 1;
        }
    }

    /// Cancels the running job and everything queued (until the next generation).
    pub fn cancel_all(&mut self) {
        self.current.fetch_add(1 << 40, Ordering::SeqCst);
        self.cancel.store(true, Ordering::SeqCst);
    }

    /// Results that arrived since the last call.
    pub fn poll(&mut self) -> Vec<JobResult> {
        let out: Vec<JobResult> = self.results.try_iter().collect();
        self.pending = self.pending.saturating_sub(out.len());
        out
    }

    /// Jobs submitted whose results have not been polled.
    pub fn pending(&self) -> usize {
        self.pending
    }

    /// The running job, if any.
    pub fn running(&self) -> Option<Running> {
        self.running.lock().ok().and_then(|r| *r)
    }
}

fn session_for<'a>(
    sessions: &'a mut HashMap<BackendChoice, Result<Session, String>>,
    choice: BackendChoice,
    shared: &Option<SharedDevice>,
) -> (Option<&'a Session>, Option<String>) {
    let entry = sessions.entry(choice).or_insert_with(|| match (choice, shared) {
        (BackendChoice::Cpu, _) => Session::new(Backend::Cpu).map_err(|e| e.to_string()),
        // glatt's PCG kernels bind more storage buffers than wgpu's default limits allow; a
        // render device created with the defaults cannot run them, so the solver gets its own.
        (_, Some(d)) if d.device.limits().max_storage_buffers_per_shader_stage >= 10 => {
            let ctx = glatt::gpu::GpuContext::from_device(d.device.clone(), d.queue.clone(), d.info.clone());
            Ok(if choice == BackendChoice::Gpu {
                Session::with_gpu(ctx)
            } else {
                Session::auto_with_gpu(ctx)
            })
        }
        (BackendChoice::Gpu, _) => Session::new(Backend::Gpu).map_err(|e| e.to_string()),
        (BackendChoice::Auto, _) => Session::new(Backend::Auto).map_err(|e| e.to_string()),
    });
    match entry {
        Ok(s) => (Some(&*s), s.warning().map(str::to_owned)),
        Err(e) => (None, Some(e.clone())),
    }
}

/// The options the worker solves with: the direct solver on the CPU, `auto` otherwise, the
/// default tolerance 1e-8. Large alphas on fine grids push the f64 round-off floor above it
/// (hessian at 256^2 from alpha 1e-2 on), so a solution at that floor is accepted and its
/// statistics say so, rather than an error for a slider position.
fn solve_options(backend: BackendChoice) -> SolveOptions {
    SolveOptions {
        solver: if backend == BackendChoice::Cpu {
            SolverKind::Direct
        } else {
            SolverKind::Auto
        },
        accept_roundoff: true,
        ..SolveOptions::default()
    }
}

fn worker_loop(
    jobs: Receiver<Job>,
    results: Sender<JobResult>,
    current: Arc<AtomicU64>,
    cancel: Arc<AtomicBool>,
    running: Arc<Mutex<Option<Running>>>,
    shared: Option<SharedDevice>,
    repaint: impl Fn(),
) {
    let mut sessions: HashMap<BackendChoice, Result<Session, String>> = HashMap::new();
    let mut cpu_fallback: HashMap<BackendChoice, Result<Session, String>> = HashMap::new();
    let mut cache = ProblemCache::default();
    loop {
        let job = match jobs.try_recv() {
            Ok(job) => job,
            Err(TryRecvError::Disconnected) => break,
            Err(TryRecvError::Empty) => {
                // Idle: prepare one pane's next alpha change, then wait for work.
                if cache.prepare_one(IDLE_WORK_MAX_SECONDS) {
                    continue;
                }
                match jobs.recv() {
                    Ok(job) => job,
                    Err(_) => break,
                }
            }
        };
        let stale = job.generation != current.load(Ordering::SeqCst);
        let result = if stale {
            JobResult {
                slot: job.slot,
                generation: job.generation,
                energy: job.energy,
                outcome: Err("cancelled".into()),
                note: None,
            }
        } else {
            cancel.store(false, Ordering::SeqCst);
            let start = std::time::Instant::now();
            if let Ok(mut r) = running.lock() {
                *r = Some(Running {
                    slot: job.slot,
                    iterations: 0,
                    relative_residual: f64::NAN,
                    seconds: 0.0,
                });
            }
            repaint();
            let (session, mut note) = session_for(&mut sessions, job.backend, &shared);
            let session = match session {
                Some(s) => Some(s),
                None => {
                    // No GPU: say so and use the CPU.
                    note = Some(format!("{}; solving on the CPU", note.unwrap_or_default()));
                    session_for(&mut cpu_fallback, BackendChoice::Cpu, &None).0
                }
            };
            let mut progress = |p: Progress| {
                if let Ok(mut r) = running.lock() {
                    *r = Some(Running {
                        slot: job.slot,
                        iterations: p.iterations,
                        relative_residual: p.relative_residual,
                        seconds: start.elapsed().as_secs_f64(),
                    });
                }
                if p.iterations % 50 == 0 {
                    repaint();
                }
                !cancel.load(Ordering::SeqCst)
            };
            let opts = solve_options(job.backend);
            let outcome = match session {
                None => Err("no solver backend could be created".to_owned()),
                Some(session) => run_problem(session, &mut cache, &job, &opts, &mut progress),
            };
            if let Ok(mut r) = running.lock() {
                *r = None;
            }
            JobResult {
                slot: job.slot,
                generation: job.generation,
                energy: job.energy,
                outcome,
                note,
            }
        };
        if results.send(result).is_err() {
            break;
        }
        repaint();
    }
}

/// The smoothing set-ups of the worker, one per pane, kept while the pane's domain and energy
/// stay the same ([`glatt::SmootherState`]): a new alpha then refills values on the kept
/// pattern (CPU: the factor of the earlier alpha preconditions the re-solve, or a refactorisation
/// on the kept symbolic analysis; GPU: the device system or V-cycle gets new values and the
/// previous solution as its initial guess) instead of assembling and uploading everything again.
#[derive(Default)]
pub struct ProblemCache {
    slots: HashMap<usize, (CacheKey, Energy, glatt::SmootherState)>,
}

/// The domain a kept set-up was built for (held, so that its address stays its identity).
#[derive(Clone)]
enum CacheKey {
    Grid(Arc<GridDomain>),
    Mesh(Arc<TriMesh>),
}

impl CacheKey {
    fn same(&self, other: &CacheKey) -> bool {
        match (self, other) {
            (CacheKey::Grid(a), CacheKey::Grid(b)) => Arc::ptr_eq(a, b),
            (CacheKey::Mesh(a), CacheKey::Mesh(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }

    fn domain(&self) -> Domain<'_> {
        match self {
            CacheKey::Grid(g) => Domain::Grid(g),
            CacheKey::Mesh(m) => Domain::Mesh(m),
        }
    }
}

/// The longest one call of the idle work may block the worker (growing the shifted Lanczos
/// bases stops after it; a refactorisation is done only when the last one took at most this
/// long): a 256^2 grid's factor (0.12-0.16 s on 2 cores with nested dissection, ordering and
/// analysis included, `gmg_bench`) is refreshed, a 512^2 one's (0.5-0.85 s) is not.
const IDLE_WORK_MAX_SECONDS: f64 = 0.25;

impl ProblemCache {
    /// Idle work for one pane's CPU direct solver ([`glatt::SmootherState::prepare_next_alpha`]):
    /// grows its shifted Lanczos basis around the current alpha, or refactorises far from the
    /// factor's alpha, so that the next slider step re-solves in milliseconds; returns whether
    /// there was work (the worker calls again while there is and no job waits). A failure is
    /// left to the next solve, which reports it.
    fn prepare_one(&mut self, max_seconds: f64) -> bool {
        self.slots
            .values_mut()
            .any(|(_, _, state)| state.prepare_next_alpha(max_seconds).unwrap_or(false))
    }

    /// Smooths through the pane's kept set-up (built on first use, or when the pane's domain or
    /// energy changed), and keeps it for the next job. A set-up made by another session (the
    /// user switched backends) keeps its CPU part only ([`Session::resume_smoother`]).
    fn smooth(
        &mut self,
        session: &Session,
        job: &Job,
        key: &CacheKey,
        data: &[Vec<f64>],
        opts: &SolveOptions,
        progress: &mut dyn FnMut(Progress) -> bool,
    ) -> glatt::Result<glatt::core::problem::Solution> {
        let kept = match self.slots.remove(&job.slot) {
            Some((k, e, state)) if k.same(key) && e == job.energy => Some(state),
            _ => None,
        };
        let mut smoother = match kept {
            Some(state) => session.resume_smoother(key.domain(), state)?,
            None => session.smoother(key.domain(), job.energy)?,
        };
        let solution = smoother.solve(job.alpha, data, opts, progress);
        self.slots
            .insert(job.slot, (key.clone(), job.energy, smoother.into_state()));
        solution
    }
}

fn run_problem(
    session: &Session,
    cache: &mut ProblemCache,
    job: &Job,
    opts: &SolveOptions,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<Solved, String> {
    let solution = match &job.problem {
        Problem::GridSmooth { domain, data } => {
            let key = CacheKey::Grid(domain.clone());
            cache.smooth(session, job, &key, std::slice::from_ref(data.as_ref()), opts, progress)
        }
        Problem::GridInterpolate { domain, fixed, values } => session.interpolate_with_progress(
            Domain::Grid(domain),
            job.energy,
            fixed,
            std::slice::from_ref(values),
            opts,
            progress,
        ),
        Problem::MeshSmooth { mesh, data } => {
            let key = CacheKey::Mesh(mesh.clone());
            cache.smooth(session, job, &key, data, opts, progress)
        }
    };
    solution
        .map(|s| (Arc::new(s.values), s.stats))
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(domain: &Arc<GridDomain>, data: &Arc<Vec<f64>>, alpha: f64) -> Job {
        Job {
            slot: 0,
            generation: 0,
            problem: Problem::GridSmooth {
                domain: domain.clone(),
                data: data.clone(),
            },
            energy: Energy::Hessian,
            alpha,
            backend: BackendChoice::Cpu,
        }
    }

    /// An n x n grid of the unit disk and smooth data with a ripple on it.
    fn disk_and_data(n: usize) -> (Arc<GridDomain>, Arc<Vec<f64>>) {
        let h = 1.0 / (n - 1) as f64;
        let g = Arc::new(GridDomain::from_fn(n, n, h, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45).expect("disk"));
        let f = g
            .positions()
            .iter()
            .map(|p| p[0] * p[1] + 0.1 * (20.0 * p[0]).sin())
            .collect();
        (g, Arc::new(f))
    }

    #[test]
    fn jobs_reuse_the_panes_set_up_until_the_domain_changes() {
        let session = Session::new(Backend::Cpu).expect("cpu");
        let (g, f) = disk_and_data(20);
        let opts = SolveOptions {
            solver: SolverKind::Direct,
            ..SolveOptions::default()
        };
        let mut cache = ProblemCache::default();
        for alpha in [1e-2, 1e-3] {
            let (values, stats) =
                run_problem(&session, &mut cache, &job(&g, &f, alpha), &opts, &mut |_| true).expect("solves");
            let fresh = session
                .smooth(
                    Domain::Grid(&g),
                    Energy::Hessian,
                    alpha,
                    std::slice::from_ref(f.as_ref()),
                    &opts,
                )
                .expect("fresh");
            assert!(stats.relative_residual <= 1e-8);
            let d = values[0]
                .iter()
                .zip(&fresh.values[0])
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            // The kept set-up re-solves by PCG with the earlier factor or refactorises: both meet
            // the residual, so they agree with a fresh solve to far below what a user sees.
            assert!(d < 1e-7, "cached vs fresh {d} ({})", stats.preconditioner);
            let (_, _, state) = cache.slots.get(&0).expect("kept");
            assert_eq!(state.alpha(), Some(alpha));
        }
        assert_eq!(cache.slots.len(), 1);
        // Another domain (equal content, another allocation): a new problem is built.
        let g2 = Arc::new((*g).clone());
        run_problem(&session, &mut cache, &job(&g2, &f, 1e-3), &opts, &mut |_| true).expect("solves");
        let (key, _, _) = cache.slots.get(&0).expect("kept");
        assert!(key.same(&CacheKey::Grid(g2.clone())) && !key.same(&CacheKey::Grid(g.clone())));
    }

    #[test]
    fn idle_time_prepares_the_next_slider_step() {
        let session = Session::new(Backend::Cpu).expect("cpu");
        let (g, f) = disk_and_data(40);
        let opts = solve_options(BackendChoice::Cpu);
        let mut cache = ProblemCache::default();
        assert!(!cache.prepare_one(IDLE_WORK_MAX_SECONDS), "nothing kept yet");
        run_problem(&session, &mut cache, &job(&g, &f, 1e-3), &opts, &mut |_| true).expect("first");
        // The worker's idle loop: work while there is some, a bounded number of calls.
        let mut calls = 0;
        while cache.prepare_one(IDLE_WORK_MAX_SECONDS) {
            calls += 1;
            assert!(calls < 50, "the idle work does not end");
        }
        assert!(calls >= 1, "a basis is built after the first solve");
        let (_, stats) =
            run_problem(&session, &mut cache, &job(&g, &f, 1.3e-3), &opts, &mut |_| true).expect("re-solve");
        assert_eq!(
            stats.preconditioner,
            glatt::core::problem::SHIFTED_LANCZOS_PRECONDITIONER
        );
        assert!(stats.relative_residual <= opts.tol, "{stats:?}");
    }

    #[test]
    fn the_largest_slider_alpha_solves_at_the_roundoff_floor() {
        // hessian on a 128^2 disk at alpha 0.5 (the slider's end): 1e-8 lies below the f64
        // floor, so a strict solve fails; the worker's options accept the floor and say so.
        let session = Session::new(Backend::Cpu).expect("cpu");
        let n = 128;
        let h = 1.0 / (n - 1) as f64;
        let g = Arc::new(GridDomain::from_fn(n, n, h, |x, y| (x - 0.5).hypot(y - 0.5) < 0.45).expect("disk"));
        let f = Arc::new(
            g.positions()
                .iter()
                .enumerate()
                .map(|(i, p)| (6.0 * p[0]).sin() * (4.0 * p[1]).cos() + 0.1 * ((i * 7919 % 13) as f64 - 6.0))
                .collect::<Vec<_>>(),
        );
        let strict = SolveOptions {
            solver: SolverKind::Direct,
            ..SolveOptions::default()
        };
        let err = run_problem(
            &session,
            &mut ProblemCache::default(),
            &job(&g, &f, 0.5),
            &strict,
            &mut |_| true,
        )
        .expect_err("below the floor");
        assert!(err.contains("round-off floor"), "{err}");
        let opts = solve_options(BackendChoice::Cpu);
        let (_, stats) = run_problem(
            &session,
            &mut ProblemCache::default(),
            &job(&g, &f, 0.5),
            &opts,
            &mut |_| true,
        )
        .expect("accepted at the floor");
        let floor = stats.roundoff_floor.expect("the floor is reported");
        assert!(
            stats.relative_residual > 1e-8 && stats.relative_residual <= 2.0 * floor,
            "{stats:?}"
        );
    }
}
