//! Bandwidth limits measured on the same device, for the benchmark: a `copy_buffer_to_buffer`
//! and the trivial streaming kernels `y = 2x + 1` (`stream_vec4.wgsl`, `stream_scalar.wgsl`).

use crate::context::GpuContext;
use crate::layout::{Stream, WG};
use crate::shaders::{self, Real};
use glatt_core::GlattError;
use std::time::Instant;

/// Seconds per pass over `bytes` bytes moved (read + written) by each probe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandwidthProbe {
    /// Bytes moved per pass (half read, half written).
    pub bytes: u64,
    /// `copy_buffer_to_buffer` of `bytes / 2`.
    pub copy_seconds: f64,
    /// `y = 2x + 1` over `vec4<f32>`.
    pub stream_vec4_seconds: f64,
    /// `y = 2x + 1` over scalar `f32`.
    pub stream_scalar_seconds: f64,
}

/// Measures the three probes over `bytes_moved` bytes, averaging `reps` passes recorded in one
/// submission (after a warm-up submission).
pub fn bandwidth_probe(ctx: &GpuContext, bytes_moved: u64, reps: usize) -> Result<BandwidthProbe, GlattError> {
    let half = (bytes_moved / 2).max(16).div_ceil(16) * 16;
    let reps = reps.max(1);
    let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST;
    let src = ctx.buffer("probe src", half, usage)?;
    let dst = ctx.buffer("probe dst", half, usage)?;
    let time = |enc: wgpu::CommandEncoder| -> Result<f64, GlattError> {
        let t = Instant::now();
        ctx.scoped("probe", || ctx.queue.submit(Some(enc.finish())))?;
        ctx.wait()?;
        Ok(t.elapsed().as_secs_f64() / reps as f64)
    };
    let copies = |k: usize| {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        for _ in 0..k {
            enc.copy_buffer_to_buffer(&src, 0, &dst, 0, half);
        }
        enc
    };
    time(copies(1))?;
    let copy_seconds = time(copies(reps))?;
    let max_dim = ctx.device.limits().max_compute_workgroups_per_dimension;
    let stream = |k: &shaders::KernelSource, item: u64| -> Result<f64, GlattError> {
        let p = ctx.compute_pipeline(k, Real::F32, &[])?;
        let len = (half / item) as u32;
        let cfg = ctx.buffer(
            "probe cfg",
            16,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        )?;
        ctx.queue.write_buffer(
            &cfg,
            0,
            bytemuck::bytes_of(&Stream {
                len,
                ..Default::default()
            }),
        );
        let layout = p.get_bind_group_layout(0);
        let bg = ctx.scoped("probe bind group", || {
            ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout: &layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: cfg.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: src.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: dst.as_entire_binding(),
                    },
                ],
            })
        })?;
        let groups = len.div_ceil(WG).max(1);
        let (gx, gy) = if groups <= max_dim {
            (groups, 1)
        } else {
            (max_dim, groups.div_ceil(max_dim))
        };
        let enc_for = |n: usize| {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(&p);
                pass.set_bind_group(0, &bg, &[]);
                for _ in 0..n {
                    pass.dispatch_workgroups(gx, gy, 1);
                }
            }
            enc
        };
        time(enc_for(1))?;
        time(enc_for(reps))
    };
    let stream_vec4_seconds = stream(&shaders::STREAM_VEC4, 16)?;
    let stream_scalar_seconds = stream(&shaders::STREAM_SCALAR, 4)?;
    Ok(BandwidthProbe {
        bytes: 2 * half,
        copy_seconds,
        stream_vec4_seconds,
        stream_scalar_seconds,
    })
}
