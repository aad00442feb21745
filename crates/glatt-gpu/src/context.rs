//! Device and queue: adapter choice, feature detection, error scopes, readback.

use glatt_core::GlattError;
use std::sync::{Arc, Mutex};

/// How to pick the adapter when glatt creates its own device.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GpuOptions {
    /// Case-insensitive substring of the adapter name (e.g. `llvmpipe`). `None`: take
    /// `WGPU_ADAPTER_NAME` from the environment, and if that is unset prefer a discrete GPU, then
    /// an integrated one, then anything else. Backends follow `WGPU_BACKEND` (e.g. `vulkan`).
    pub adapter_name: Option<String>,
    /// Caps the device's `max_buffer_size` and `max_storage_buffer_binding_size` at this many
    /// bytes (`None`: the adapter's own limits), for example to leave memory to other work on a
    /// shared GPU, or to exercise the too-large path ([`GlattError::DeviceLimit`]) in tests.
    pub max_buffer_bytes: Option<u64>,
    /// Caps the device's `max_compute_workgroups_per_dimension` (`None`: the adapter's own), to
    /// exercise the dispatch limits ([`GlattError::DeviceLimit`]) in tests.
    pub max_workgroups_per_dimension: Option<u32>,
    /// Leaves `SHADER_F64` off even where the adapter has it, so that the device behaves as one
    /// without f64 (f32 kernels: Jacobi-PCG with double-single refinement, the multigrid
    /// V-cycle inside the host's f64 PCG), for example to exercise those routes on a software
    /// adapter in tests.
    pub without_f64: bool,
}

/// Bytes of queue writes an upload stages before it submits them ([`GpuContext::buffer_with`]).
pub(crate) const STAGING_FLUSH_BYTES: u64 = 8 << 20;

/// A wgpu device and queue with what glatt needs to know about them.
///
/// Cheap to clone (wgpu handles are reference counted). Build one with [`GpuContext::new`], or
/// wrap a device the application already has (e.g. eframe's) with [`GpuContext::from_device`].
#[derive(Clone)]
pub struct GpuContext {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    has_f64: bool,
    has_subgroups: bool,
    lost: Arc<Mutex<Option<String>>>,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.info.name)
            .field("backend", &self.info.backend)
            .field("has_f64", &self.has_f64)
            .field("has_subgroups", &self.has_subgroups)
            .finish()
    }
}

/// The environment variable Mesa's software rasteriser (llvmpipe, which runs lavapipe's
/// compute kernels) reads for its number of worker threads (Mesa's default: one per core).
pub const SOFTWARE_THREADS_VAR: &str = "LP_NUM_THREADS";

/// Worker threads per core that [`configure_software_threads`] asks lavapipe for.
pub const SOFTWARE_THREADS_PER_CORE: usize = 2;

/// Asks Mesa's software Vulkan driver (lavapipe) for [`SOFTWARE_THREADS_PER_CORE`] worker
/// threads per core by setting [`SOFTWARE_THREADS_VAR`] (`LP_NUM_THREADS`) where it is unset or
/// empty, and returns the value then in effect (`None` where it is set to something that is no
/// number). Hardware drivers do not read the variable.
///
/// Why: lavapipe hands each worker thread an equal share of a dispatch's workgroups in one piece
/// (Mesa's compute thread pool), and the dispatch ends with its slowest share; with one thread
/// per core any pre-emption of a worker (by the host's own work, by another process) stalls
/// the whole dispatch, and the multigrid V-cycles run thousands of dispatches. With two threads
/// per core the system's scheduler evens the shares out. Measured on a 2-core machine
/// (`examples/mg_bench.rs --only device --precision f32 --accept-roundoff`, disk with two holes,
/// alternating runs, solve seconds, 2 threads / 4 threads): `laplacian` 512^2 (medians of three)
/// 3.18 / 2.22, 2.62 / 2.42, 3.37 / 2.48; `hessian` 512^2 1.63 / 1.39, 1.61 / 1.41, 1.52 / 1.33;
/// `hessian` 1024^2 6.64 / 5.40, 5.90 / 5.37; alpha re-solves of the device route at 256^2
/// (`examples/interactive_bench.rs`) `laplacian` 0.84-1.36 s / 0.70-0.89 s.
///
/// Call it at the start of `main`, before the program starts threads (it changes the process's
/// environment, which other threads may read at the same time: [`std::env::set_var`]) and
/// before a GPU instance is created (lavapipe reads the variable when it enumerates its
/// device). The glatt command line, demo and benchmark programs do; a library cannot know
/// whether its process has threads yet, so [`GpuContext::new`] does not.
pub fn configure_software_threads() -> Option<usize> {
    let set = std::env::var_os(SOFTWARE_THREADS_VAR).filter(|v| !v.is_empty());
    if set.is_none() {
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        std::env::set_var(SOFTWARE_THREADS_VAR, (SOFTWARE_THREADS_PER_CORE * cores).to_string());
    }
    software_threads()
}

/// The worker threads [`SOFTWARE_THREADS_VAR`] (`LP_NUM_THREADS`) asks lavapipe for: `None`
/// where it is unset (Mesa's default, one per core) or no number.
pub fn software_threads() -> Option<usize> {
    std::env::var(SOFTWARE_THREADS_VAR).ok()?.trim().parse().ok()
}

fn gpu_err(msg: impl Into<String>) -> GlattError {
    GlattError::Gpu(msg.into())
}

fn rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

impl GpuContext {
    /// Creates a device on the chosen adapter (see [`GpuOptions`]), requesting `SHADER_F64` and
    /// subgroups where the adapter has them and the adapter's own buffer limits.
    ///
    /// Errors ([`GlattError::Gpu`]) when no adapter exists, when the requested name matches none
    /// (the message lists those found), or when the device cannot be created.
    pub fn new(options: &GpuOptions) -> Result<Self, GlattError> {
        // Compute-capable backends (Vulkan, Metal, DX12) unless WGPU_BACKEND names others: the GL
        // backend lacks f64 and storage-buffer limits, and probing it prints EGL noise.
        let desc = wgpu::InstanceDescriptor {
            backends: wgpu::Backends::PRIMARY,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        }
        .with_env();
        let backends = desc.backends;
        let instance = wgpu::Instance::new(desc);
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        let wanted = options
            .adapter_name
            .clone()
            .or_else(|| std::env::var("WGPU_ADAPTER_NAME").ok())
            .filter(|s| !s.is_empty())
            .map(|s| s.to_lowercase());
        let names: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?})", i.name, i.backend)
            })
            .collect();
        let adapter = match &wanted {
            Some(w) => adapters
                .into_iter()
                .find(|a| a.get_info().name.to_lowercase().contains(w.as_str()))
                .ok_or_else(|| {
                    gpu_err(format!(
                        "no GPU adapter named like '{w}' (found: {})",
                        if names.is_empty() {
                            "none".to_string()
                        } else {
                            names.join(", ")
                        }
                    ))
                })?,
            None => adapters
                .into_iter()
                .min_by_key(|a| rank(a.get_info().device_type))
                .ok_or_else(|| gpu_err("no GPU adapter found (check WGPU_BACKEND and the installed drivers)"))?,
        };
        let info = adapter.get_info();
        let mut features = wgpu::Features::empty();
        for f in [wgpu::Features::SHADER_F64, wgpu::Features::SUBGROUP] {
            if adapter.features().contains(f) && !(options.without_f64 && f == wgpu::Features::SHADER_F64) {
                features |= f;
            }
        }
        let mut limits = adapter.limits();
        if let Some(cap) = options.max_buffer_bytes {
            limits.max_buffer_size = limits.max_buffer_size.min(cap);
            limits.max_storage_buffer_binding_size = limits.max_storage_buffer_binding_size.min(cap);
        }
        if let Some(cap) = options.max_workgroups_per_dimension {
            limits.max_compute_workgroups_per_dimension = limits.max_compute_workgroups_per_dimension.min(cap);
        }
        let desc = wgpu::DeviceDescriptor {
            label: Some("glatt"),
            required_features: features,
            required_limits: limits,
            // Memory blocks of 8-64 MB instead of 128-256 MB: the buffers are sized to the
            // problem, and on software adapters (lavapipe) device memory is host memory that
            // smaller blocks let the allocator take from memory the set-up freed (the 1024^2
            // `laplacian` solve's peak resident set: median 0.21 GB instead of 0.24 GB).
            memory_hints: wgpu::MemoryHints::MemoryUsage,
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc))
            .map_err(|e| gpu_err(format!("cannot create a device on {}: {e}", info.name)))?;
        let lost = Arc::new(Mutex::new(None));
        {
            let lost = lost.clone();
            device.set_device_lost_callback(move |reason, msg| {
                if let Ok(mut l) = lost.lock() {
                    *l = Some(format!("device lost ({reason:?}): {msg}"));
                }
            });
        }
        {
            let lost = lost.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut l) = lost.lock() {
                    if l.is_none() {
                        *l = Some(format!("uncaptured GPU error: {e}"));
                    }
                }
            }));
        }
        Ok(Self::with_parts(device, queue, info, lost))
    }

    /// Wraps a device and queue created elsewhere (e.g. by eframe). `SHADER_F64` and subgroup
    /// support are read from the device's enabled features. The caller's device-lost and
    /// uncaptured-error handlers are left untouched; glatt checks its own work with error scopes.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, adapter_info: wgpu::AdapterInfo) -> Self {
        Self::with_parts(device, queue, adapter_info, Arc::new(Mutex::new(None)))
    }

    fn with_parts(
        device: wgpu::Device,
        queue: wgpu::Queue,
        info: wgpu::AdapterInfo,
        lost: Arc<Mutex<Option<String>>>,
    ) -> Self {
        let f = device.features();
        Self {
            has_f64: f.contains(wgpu::Features::SHADER_F64),
            has_subgroups: f.contains(wgpu::Features::SUBGROUP),
            device,
            queue,
            info,
            lost,
        }
    }

    /// The adapter's name, as reported in [`glatt_core::SolveStats::adapter`].
    pub fn adapter_name(&self) -> &str {
        &self.info.name
    }

    /// The adapter's full description.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// Whether the adapter is a software rasteriser running on the CPU (lavapipe, WARP, SwiftShader:
    /// `wgpu::DeviceType::Cpu`), where the CPU solvers are faster than the GPU kernels.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Whether f64 kernels can run (`Features::SHADER_F64` enabled on the device).
    pub fn has_f64(&self) -> bool {
        self.has_f64
    }

    /// Whether subgroup operations are enabled on the device (detected; the kernels do not need them).
    pub fn has_subgroups(&self) -> bool {
        self.has_subgroups
    }

    /// The device.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// Errors if the device was lost or reported an uncaptured error.
    pub(crate) fn check_lost(&self) -> Result<(), GlattError> {
        match self.lost.lock() {
            Ok(l) => match &*l {
                Some(msg) => Err(gpu_err(msg.clone())),
                None => Ok(()),
            },
            Err(_) => Err(gpu_err("device state lock poisoned")),
        }
    }

    /// Runs `f` inside validation and out-of-memory error scopes; any error becomes
    /// [`GlattError::Gpu`] naming `what`.
    pub(crate) fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T, GlattError> {
        self.check_lost()?;
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(val.pop());
        let m = pollster::block_on(oom.pop());
        if let Some(e) = v {
            return Err(gpu_err(format!("{what}: validation error: {e}")));
        }
        if let Some(e) = m {
            return Err(gpu_err(format!("{what}: out of GPU memory: {e}")));
        }
        self.check_lost()?;
        Ok(out)
    }

    /// The compute pipeline of kernel `src` (entry point `main`) in the arithmetic `real`, its
    /// override constants set to `constants`; a compilation or validation error of the composed
    /// WGSL is a [`GlattError::Gpu`] naming the kernel.
    pub(crate) fn compute_pipeline(
        &self,
        src: &crate::shaders::KernelSource,
        real: crate::shaders::Real,
        constants: &[(&str, f64)],
    ) -> Result<wgpu::ComputePipeline, GlattError> {
        self.compute_pipeline_specialised(src, real, "", constants)
    }

    /// [`GpuContext::compute_pipeline`] of `src` with its region from `// #stencil` to
    /// `// #end stencil` replaced by `statements` where they are not empty
    /// ([`crate::shaders::compose_specialised`]).
    pub(crate) fn compute_pipeline_specialised(
        &self,
        src: &crate::shaders::KernelSource,
        real: crate::shaders::Real,
        statements: &str,
        constants: &[(&str, f64)],
    ) -> Result<wgpu::ComputePipeline, GlattError> {
        let text = crate::shaders::compose_specialised(src, real, statements).map_err(gpu_err)?;
        self.scoped(&format!("compiling shader {}", src.name), || {
            let module = self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(src.name),
                source: wgpu::ShaderSource::Wgsl(std::borrow::Cow::Owned(text)),
            });
            self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(src.name),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    ..Default::default()
                },
                cache: None,
            })
        })
    }

    /// [`GlattError::DeviceLimit`] on this adapter: `what` needs `needs` `unit`, beyond
    /// `limit_name` = `limit`.
    pub(crate) fn too_large(
        &self,
        what: &str,
        needs: u64,
        unit: &'static str,
        limit_name: &'static str,
        limit: u64,
    ) -> GlattError {
        GlattError::DeviceLimit {
            adapter: self.info.name.clone(),
            what: what.to_string(),
            needs,
            unit,
            limit_name,
            limit,
        }
    }

    /// Checks that a buffer of `bytes` fits the device limits (`max_buffer_size`, and
    /// `max_storage_buffer_binding_size` when bound as storage); the error names both sizes.
    pub(crate) fn check_buffer_size(&self, what: &str, bytes: u64, storage: bool) -> Result<(), GlattError> {
        let l = self.device.limits();
        let too_large = |limit_name: &'static str, limit: u64| self.too_large(what, bytes, "bytes", limit_name, limit);
        if bytes > l.max_buffer_size {
            return Err(too_large("max_buffer_size", l.max_buffer_size));
        }
        if storage && bytes > l.max_storage_buffer_binding_size {
            return Err(too_large(
                "max_storage_buffer_binding_size",
                l.max_storage_buffer_binding_size,
            ));
        }
        Ok(())
    }

    /// Creates a buffer after [`Self::check_buffer_size`] (at least 16 bytes, rounded up to 4).
    pub(crate) fn buffer(
        &self,
        label: &str,
        bytes: u64,
        usage: wgpu::BufferUsages,
    ) -> Result<wgpu::Buffer, GlattError> {
        let size = bytes.max(16).div_ceil(16) * 16;
        self.check_buffer_size(label, size, usage.contains(wgpu::BufferUsages::STORAGE))?;
        self.scoped(label, || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        })
    }

    /// Creates a buffer holding `bytes` ([`Self::buffer`], then `write_buffer`) through `staged`,
    /// the bytes written since the last flush: once they pass [`STAGING_FLUSH_BYTES`] the writes
    /// are submitted and waited for, so that the queue's staging copies of an upload of many
    /// buffers stay within about that size instead of the upload's whole size (on a software
    /// adapter they are host memory beside the buffers; with the zero vectors left unwritten,
    /// the peak of a one-shot 1024^2 `laplacian` V-cycle solve fell from 0.41 to 0.35 GB).
    pub(crate) fn buffer_with(
        &self,
        label: &str,
        bytes: &[u8],
        usage: wgpu::BufferUsages,
        staged: &std::cell::Cell<u64>,
    ) -> Result<wgpu::Buffer, GlattError> {
        let b = self.buffer(label, bytes.len() as u64, usage | wgpu::BufferUsages::COPY_DST)?;
        self.write_with(&b, bytes, staged)?;
        Ok(b)
    }

    /// Writes `bytes` to the start of `buffer` through `staged` ([`Self::buffer_with`]), in
    /// pieces of at most [`STAGING_FLUSH_BYTES`], so that a buffer larger than that stages no
    /// more of itself at once either.
    pub(crate) fn write_with(
        &self,
        buffer: &wgpu::Buffer,
        bytes: &[u8],
        staged: &std::cell::Cell<u64>,
    ) -> Result<(), GlattError> {
        let piece = STAGING_FLUSH_BYTES as usize;
        for (k, chunk) in bytes.chunks(piece).enumerate() {
            self.queue.write_buffer(buffer, (k * piece) as u64, chunk);
            staged.set(staged.get() + chunk.len() as u64);
            if staged.get() >= STAGING_FLUSH_BYTES {
                self.flush_writes(staged)?;
            }
        }
        Ok(())
    }

    /// Submits the queue's pending writes and waits for them ([`Self::buffer_with`]).
    pub(crate) fn flush_writes(&self, staged: &std::cell::Cell<u64>) -> Result<(), GlattError> {
        if staged.get() > 0 {
            self.queue.submit([]);
            self.wait()?;
            staged.set(0);
        }
        Ok(())
    }

    /// Waits for all submitted work; a poll failure (device lost, timeout) is an error.
    pub(crate) fn wait(&self) -> Result<(), GlattError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| gpu_err(format!("waiting for the GPU failed: {e}")))?;
        self.check_lost()
    }

    /// Copies `bytes` from the start of `src` into `staging` (a `MAP_READ | COPY_DST` buffer),
    /// maps it and returns the bytes: copy -> map_async -> poll, as in wgpu's compute examples.
    pub(crate) fn read_back(
        &self,
        encoder: wgpu::CommandEncoder,
        copies: &[(&wgpu::Buffer, u64, u64)],
        staging: &wgpu::Buffer,
    ) -> Result<Vec<u8>, GlattError> {
        self.read_back_with(encoder, copies, staging, <[u8]>::to_vec)
    }

    /// [`Self::read_back`], handing the mapped bytes to `read` instead of copying them (a
    /// caller that converts them anyway saves the copy).
    pub(crate) fn read_back_with<T>(
        &self,
        mut encoder: wgpu::CommandEncoder,
        copies: &[(&wgpu::Buffer, u64, u64)],
        staging: &wgpu::Buffer,
        read: impl FnOnce(&[u8]) -> T,
    ) -> Result<T, GlattError> {
        let mut total = 0u64;
        for &(src, offset, bytes) in copies {
            encoder.copy_buffer_to_buffer(src, offset, staging, total, bytes);
            total += bytes;
        }
        self.scoped("submit", || {
            self.queue.submit(Some(encoder.finish()));
        })?;
        if total == 0 {
            self.wait()?;
            return Ok(read(&[]));
        }
        let slice = staging.slice(0..total);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(gpu_err(format!("mapping the readback buffer failed: {e}"))),
            Err(_) => return Err(gpu_err("mapping the readback buffer never completed")),
        }
        let data = {
            let view = slice
                .get_mapped_range()
                .map_err(|e| gpu_err(format!("reading the mapped buffer failed: {e}")))?;
            read(&view)
        };
        staging.unmap();
        Ok(data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    /// Writes through `buffer_with` submit once the staged bytes pass the threshold (the count
    /// starts over), a buffer larger than the threshold is written in pieces, and every buffer
    /// holds what was written, flushed or not.
    #[test]
    fn staged_uploads_flush_past_the_threshold_and_keep_their_contents() {
        let ctx = match GpuContext::new(&crate::GpuOptions::default()) {
            Ok(c) => c,
            Err(e) => {
                let required = std::env::var("GLATT_REQUIRE_GPU").is_ok_and(|v| !v.is_empty() && v != "0");
                assert!(!required, "GLATT_REQUIRE_GPU is set but no GPU adapter is usable: {e}");
                return;
            }
        };
        let quarter = (STAGING_FLUSH_BYTES / 4) as usize;
        let staged = Cell::new(0u64);
        let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC;
        // Five quarters of the threshold, then one of two and a half thresholds.
        let sizes = [quarter, quarter, quarter, quarter, quarter, 10 * quarter];
        let contents: Vec<Vec<u8>> = sizes
            .iter()
            .zip(0u8..)
            .map(|(&len, k)| (0..len).map(|i| ((i / 4099) as u8) ^ (i as u8) ^ k).collect())
            .collect();
        let mut buffers = Vec::new();
        let mut counts = Vec::new();
        for c in &contents {
            buffers.push(ctx.buffer_with("staged", c, usage, &staged).expect("buffer"));
            counts.push(staged.get());
        }
        let q = quarter as u64;
        // The large buffer in pieces of 4, 4 and 2 quarters: the first two flush (the first with
        // the quarter before it), 2 quarters stay.
        assert_eq!(counts, [q, 2 * q, 3 * q, 0, q, 2 * q]);
        let staging = ctx
            .buffer(
                "readback",
                10 * q,
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            )
            .expect("staging");
        for (b, c) in buffers.iter().zip(&contents) {
            let enc = ctx.device.create_command_encoder(&Default::default());
            let data = ctx
                .read_back(enc, &[(b, 0, c.len() as u64)], &staging)
                .expect("read back");
            assert!(data == *c);
        }
        ctx.flush_writes(&staged).expect("flush");
        assert_eq!(staged.get(), 0);
    }
}
