//! The outer loop of the f32 path ([`Precision::F32Refined`], [`Precision::F32DoubleSingle`]) on
//! the device: the iterate `x` and the right-hand sides `b` stay on the device in extended
//! precision (`dd`: f64 with `SHADER_F64`, emulated double-single otherwise or when forced), and per
//! refinement step
//!
//! 1. `refine_grid.wgsl` / `refine_csr.wgsl`: `rd = b - A x` in `dd`, per workgroup `sum (rd / ||b||)^2`
//!    (read back: a few floats per right-hand side);
//! 2. `refine_update.wgsl` (STEP 0): the inner solver's f32 right-hand side `r = rd / ||rd||`;
//! 3. the f32 device PCG on `A d = r` to a modest relative accuracy;
//! 4. `refine_update.wgsl` (STEP 1): `x += ||rd|| d` in `dd`.
//!
//! Only when the device residual says converged does `x` come down; the f64 residual is then
//! checked on the host against the CPU operator, and only that check reports convergence.

use super::{gpu_err, norm, split_groups, GpuSystem, HostOp, Precision, RhsBuffers};
use crate::layout::Refine;
use crate::refine::{Extended, RHS_COEF_BYTES};
use crate::shaders::{self, Real};
use glatt_core::{GlattError, Progress, SolveStats};
use std::time::Instant;

/// Workgroup size of the refinement kernels.
const RWG: u32 = 256;

/// Pipelines and operator data of the refinement kernels, and their per-`m` buffers.
pub(super) struct Outer {
    ext: Extended,
    residual: wgpu::ComputePipeline,
    scale: wgpu::ComputePipeline,
    update: wgpu::ComputePipeline,
    /// Grid systems: raster position of each unknown, bit 31 for fixed ones (unused for CSR).
    slots: wgpu::Buffer,
    /// Grid systems: `c_q, c_m`; CSR: the matrix values; in `ext`.
    data: wgpu::Buffer,
    /// Residual workgroups per right-hand side.
    groups: u32,
    bufs: Option<OuterBuffers>,
}

struct OuterBuffers {
    m: usize,
    params: wgpu::Buffer,
    xd: wgpu::Buffer,
    bd: wgpu::Buffer,
    rd: wgpu::Buffer,
    part: wgpu::Buffer,
    rc: wgpu::Buffer,
    staging: wgpu::Buffer,
}

/// Bind groups of residual, scale and update (built per call: the inner buffers may change).
struct Binds([wgpu::BindGroup; 3]);

impl GpuSystem {
    /// The arithmetic of the device outer residual: double-single when forced
    /// ([`Precision::F32DoubleSingle`]) or when the adapter lacks `SHADER_F64`, else f64.
    pub fn outer_precision(&self) -> Extended {
        if self.precision == Precision::F32DoubleSingle || !self.ctx.has_f64() {
            Extended::DoubleSingle
        } else {
            Extended::F64
        }
    }

    fn outer_data_bytes(&self, ext: Extended) -> Vec<u8> {
        match &self.host {
            HostOp::Grid(g) => {
                let (c_q, c_m) = g.coefficients();
                ext.encode(&[c_q, c_m])
            }
            HostOp::Csr(a) => ext.encode(a.values()),
        }
    }

    fn build_outer(&self) -> Result<Outer, GlattError> {
        let ctx = &self.ctx;
        let ext = self.outer_precision();
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let slot_words: Vec<u32> = match (&self.host, &self.raster) {
            (HostOp::Grid(g), Some(r)) => r
                .slots()
                .iter()
                .zip(g.fixed())
                .map(|(&s, &f)| s as u32 | if f { crate::layout::FIXED_BIT } else { 0 })
                .collect(),
            _ => Vec::new(),
        };
        let slots = ctx.buffer("refine slots", (slot_words.len() * 4) as u64, storage)?;
        ctx.queue.write_buffer(&slots, 0, bytemuck::cast_slice(&slot_words));
        let bytes = self.outer_data_bytes(ext);
        let data = ctx.buffer("refine operator data", bytes.len() as u64, storage)?;
        ctx.queue.write_buffer(&data, 0, &bytes);
        let real = ext.compose_as();
        let residual = match &self.host {
            HostOp::Grid(g) => {
                let energy = if g.energy() == glatt_core::Energy::Hessian {
                    0.0
                } else {
                    1.0
                };
                let fixed = if self.kernels.len() > 5 { 1.0 } else { 0.0 };
                ctx.compute_pipeline(&shaders::REFINE_GRID, real, &[("FIXED", fixed), ("ENERGY", energy)])?
            }
            HostOp::Csr(_) => ctx.compute_pipeline(&shaders::REFINE_CSR, real, &[])?,
        };
        let scale = ctx.compute_pipeline(&shaders::REFINE_UPDATE, real, &[("STEP", 0.0)])?;
        let update = ctx.compute_pipeline(&shaders::REFINE_UPDATE, real, &[("STEP", 1.0)])?;
        Ok(Outer {
            ext,
            residual,
            scale,
            update,
            slots,
            data,
            groups: (self.n as u32).div_ceil(RWG).max(1),
            bufs: None,
        })
    }

    /// Re-uploads the operator data of the refinement kernels (after `update_alpha` /
    /// `update_values`).
    pub(super) fn refresh_outer(&mut self) {
        let bytes = self.outer_data_bytes(self.outer_precision());
        if let Ok(Some(o)) = self.outer.get_mut().map(|o| o.as_mut()) {
            self.ctx.queue.write_buffer(&o.data, 0, &bytes);
        }
    }

    fn outer_buffers(&self, o: &Outer, m: usize) -> Result<OuterBuffers, GlattError> {
        let ctx = &self.ctx;
        let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC;
        let vec_bytes = (m * self.n_pad * 8) as u64;
        let params = ctx.buffer(
            "refine params",
            std::mem::size_of::<Refine>() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        )?;
        let p = Refine {
            n: self.n as u32,
            n_pad: self.n_pad as u32,
            stride4: self.raster.as_ref().map_or(0, |g| g.stride4() as u32),
            strips: self.raster.as_ref().map_or(0, |g| g.strips() as u32),
            groups: o.groups,
            one_bits: 1.0f32.to_bits(),
            ..Default::default()
        };
        ctx.queue.write_buffer(&params, 0, bytemuck::bytes_of(&p));
        let part_bytes = (m as u64) * u64::from(o.groups) * 4;
        Ok(OuterBuffers {
            m,
            params,
            xd: ctx.buffer("x (extended)", vec_bytes, usage)?,
            bd: ctx.buffer("b (extended)", vec_bytes, usage)?,
            rd: ctx.buffer("r (extended)", vec_bytes, usage)?,
            part: ctx.buffer("refine partial sums", part_bytes, usage)?,
            rc: ctx.buffer("refine coefficients", (m * RHS_COEF_BYTES) as u64, usage)?,
            staging: ctx.buffer(
                "refine readback",
                vec_bytes.max(part_bytes),
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            )?,
        })
    }

    fn binds(&self, o: &Outer, ob: &OuterBuffers, b: &RhsBuffers) -> Result<Binds, GlattError> {
        let ctx = &self.ctx;
        let mut res = vec![
            (0, &ob.params),
            (1, &ob.xd),
            (2, &ob.bd),
            (3, &ob.rd),
            (4, &ob.part),
            (5, &ob.rc),
        ];
        match &self.host {
            HostOp::Grid(_) => res.extend([(6, &o.slots), (7, &self.op_a), (8, &self.op_b), (9, &o.data)]),
            HostOp::Csr(_) => res.extend([(6, &self.op_a), (7, &self.op_b), (8, &o.data)]),
        }
        let vec = [
            (0, &ob.params),
            (1, &ob.xd),
            (3, &ob.rd),
            (5, &ob.rc),
            (10, &b.x),
            (11, &b.r),
        ];
        let make = |p: &wgpu::ComputePipeline, list: &[(u32, &wgpu::Buffer)]| {
            let layout = p.get_bind_group_layout(0);
            let entries: Vec<wgpu::BindGroupEntry> = list
                .iter()
                .map(|&(binding, buf)| wgpu::BindGroupEntry {
                    binding,
                    resource: buf.as_entire_binding(),
                })
                .collect();
            ctx.scoped("creating refinement bind groups", || {
                ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("refine"),
                    layout: &layout,
                    entries: &entries,
                })
            })
        };
        Ok(Binds([
            make(&o.residual, &res)?,
            make(&o.scale, &vec)?,
            make(&o.update, &vec)?,
        ]))
    }

    fn dispatch_outer(
        &self,
        enc: &mut wgpu::CommandEncoder,
        p: &wgpu::ComputePipeline,
        g: &wgpu::BindGroup,
        groups: u32,
        m: usize,
    ) {
        let max_dim = self.ctx.device.limits().max_compute_workgroups_per_dimension;
        let (x, y) = split_groups(groups, max_dim);
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("refine"),
            timestamp_writes: None,
        });
        pass.set_pipeline(p);
        pass.set_bind_group(0, g, &[]);
        pass.dispatch_workgroups(x, y, m as u32);
    }

    fn write_coefs(&self, o: &Outer, ob: &OuterBuffers, coefs: &[(f64, f32, f32)]) {
        let bytes: Vec<u8> = coefs.iter().flat_map(|&(c, sb, f)| o.ext.rhs_coef(c, sb, f)).collect();
        self.ctx.queue.write_buffer(&ob.rc, 0, &bytes);
    }

    /// Runs the residual kernel: `rd = b - A x` on the device; returns `||rd_j|| * sb_j` per side.
    fn device_residual_norms(
        &self,
        o: &Outer,
        ob: &OuterBuffers,
        binds: &Binds,
        sb: &[f32],
    ) -> Result<Vec<f64>, GlattError> {
        let coefs: Vec<(f64, f32, f32)> = sb.iter().map(|&s| (0.0, s, 0.0)).collect();
        self.write_coefs(o, ob, &coefs);
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        self.dispatch_outer(&mut enc, &o.residual, &binds.0[0], o.groups, ob.m);
        let bytes = u64::from(o.groups) * ob.m as u64 * 4;
        let data = self.ctx.read_back(enc, &[(&ob.part, 0, bytes)], &ob.staging)?;
        let part: Vec<f64> = data
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
            .collect();
        Ok(part
            .chunks_exact(o.groups as usize)
            .map(|c| c.iter().sum::<f64>().sqrt())
            .collect())
    }

    fn read_extended(&self, o: &Outer, ob: &OuterBuffers, src: &wgpu::Buffer) -> Result<Vec<Vec<f64>>, GlattError> {
        let enc = self.ctx.device.create_command_encoder(&Default::default());
        let bytes = (ob.m * self.n_pad * 8) as u64;
        let data = self.ctx.read_back(enc, &[(src, 0, bytes)], &ob.staging)?;
        Ok(self.unpad(&o.ext.decode(&data), ob.m))
    }

    /// Runs `f` with the refinement kernels and their buffers for `m` right-hand sides and the
    /// inner PCG buffers.
    fn with_outer<T>(
        &self,
        m: usize,
        f: impl FnOnce(&Outer, &OuterBuffers, &RhsBuffers, &Binds) -> Result<T, GlattError>,
    ) -> Result<T, GlattError> {
        let mut guard = self
            .outer
            .lock()
            .map_err(|_| gpu_err("GPU refinement state lock poisoned"))?;
        if guard.is_none() {
            *guard = Some(self.build_outer()?);
        }
        let Some(o) = guard.as_mut() else {
            return Err(gpu_err("GPU refinement state missing"));
        };
        if o.bufs.as_ref().is_none_or(|b| b.m != m) {
            o.bufs = None;
            o.bufs = Some(self.outer_buffers(o, m)?);
        }
        let o = &*o;
        let Some(ob) = o.bufs.as_ref() else {
            return Err(gpu_err("GPU refinement buffers missing"));
        };
        self.with_buffers(m, |b| {
            let binds = self.binds(o, ob, b)?;
            f(o, ob, b, &binds)
        })
    }

    /// Test hook: `r_j = b_j - A x_j` computed by the device refinement kernel in its extended
    /// precision ([`GpuSystem::outer_precision`]), and the device's `||r_j|| / ||b_j||` (from its
    /// f32 partial sums). Only for f32 systems.
    pub fn device_residual(&self, x: &[Vec<f64>], b: &[Vec<f64>]) -> Result<(Vec<Vec<f64>>, Vec<f64>), GlattError> {
        if self.real != Real::F32 {
            return Err(GlattError::InvalidInput(
                "device residual kernels belong to the f32 path".into(),
            ));
        }
        self.check_rhs(x, "iterate")?;
        self.check_rhs(b, "right-hand side")?;
        if x.len() != b.len() {
            return Err(GlattError::InvalidInput(
                "iterates and right-hand sides disagree in count".into(),
            ));
        }
        if x.is_empty() || self.n == 0 {
            return Ok((vec![vec![0.0; self.n]; x.len()], vec![0.0; x.len()]));
        }
        self.with_outer(x.len(), |o, ob, _, binds| {
            let q = &self.ctx.queue;
            q.write_buffer(&ob.xd, 0, &o.ext.encode(&self.pad_vectors(x)));
            q.write_buffer(&ob.bd, 0, &o.ext.encode(&self.pad_vectors(b)));
            let sb: Vec<f32> = b.iter().map(|v| inverse_norm(norm(v)) as f32).collect();
            let rel = self.device_residual_norms(o, ob, binds, &sb)?;
            Ok((self.read_extended(o, ob, &ob.rd)?, rel))
        })
    }

    /// The refinement loop of [`GpuSystem::solve`] for the f32 path; see the module documentation.
    pub(super) fn solve_outer(
        &self,
        rhs: &[Vec<f64>],
        rule: glatt_core::solver::StopRule,
        max_iterations: usize,
        progress: &mut dyn FnMut(Progress) -> bool,
        stats: &mut SolveStats,
        t0: Instant,
    ) -> Result<Vec<Vec<f64>>, GlattError> {
        let tol = rule.tol;
        let m = rhs.len();
        let nb: Vec<f64> = rhs.iter().map(|b| norm(b)).collect();
        let sb: Vec<f32> = nb.iter().map(|&x| inverse_norm(x) as f32).collect();
        let op = self.host.op();
        // Inner relative accuracy asked of an f32 solve: beyond ~1e-4 f32 round-off dominates.
        let eta_floor = 1e-4;
        self.with_outer(m, |o, ob, b, binds| {
            let q = &self.ctx.queue;
            q.write_buffer(&ob.bd, 0, &o.ext.encode(&self.pad_vectors(rhs)));
            let mut enc = self.ctx.device.create_command_encoder(&Default::default());
            enc.clear_buffer(&ob.xd, 0, None);
            self.ctx
                .scoped("clearing the iterate", || q.submit(Some(enc.finish())))?;
            let mut its = vec![0usize; m];
            let mut last_rel = vec![f64::INFINITY; m];
            let (mut outer, mut stalled, mut host_checks) = (0usize, 0usize, 0usize);
            // Device convergence threshold: tol, tightened when the host check disagrees.
            let mut target = tol;
            let host_rels = |u: &[Vec<f64>]| -> Vec<f64> {
                (0..m)
                    .map(|j| {
                        let rn = norm(&crate::refine::residual(op, &u[j], &rhs[j]));
                        if nb[j] > 0.0 {
                            rn / nb[j]
                        } else {
                            rn
                        }
                    })
                    .collect()
            };
            loop {
                let rel = self.device_residual_norms(o, ob, binds, &sb)?;
                let worst = rel.iter().copied().fold(0.0, f64::max);
                stats.relative_residual = worst;
                stats.iterations = its.iter().sum();
                if worst <= target {
                    let u = self.read_extended(o, ob, &ob.xd)?;
                    let rels = host_rels(&u);
                    let host = rels.iter().copied().fold(0.0, f64::max);
                    stats.relative_residual = host;
                    if host <= tol || super::accepted_at_floor(&rule, op, &u, rhs, &rels, stats) {
                        return Ok(u);
                    }
                    host_checks += 1;
                    target = (target * 0.25).min(worst * tol / host * 0.5);
                }
                let improved = rel.iter().zip(&last_rel).any(|(a, b)| *a > target && *a < 0.5 * b);
                stalled = if improved { 0 } else { stalled + 1 };
                let budget = (0..m)
                    .filter(|&j| rel[j] > target)
                    .map(|j| max_iterations.saturating_sub(its[j]))
                    .min()
                    .unwrap_or(0);
                if budget == 0 || stalled >= 3 || outer >= 100 || host_checks > 4 || !worst.is_finite() {
                    let u = self.read_extended(o, ob, &ob.xd)?;
                    let host = host_rels(&u);
                    if super::accepted_at_floor(&rule, op, &u, rhs, &host, stats) {
                        stats.relative_residual = host.iter().copied().fold(0.0, f64::max);
                        return Ok(u);
                    }
                    // Refinement that stopped improving (not the iteration cap): the f32
                    // iterations cannot take this system further; say what can.
                    let limit = if budget > 0 && worst.is_finite() {
                        ": its f32 iterations stopped improving on this system, --backend cpu solves it in f64"
                    } else {
                        ""
                    };
                    return Err(GlattError::NotConverged {
                        solver: format!("gpu pcg (jacobi, {}{limit})", self.precision.name()),
                        iterations: its.iter().sum(),
                        relative_residual: host.iter().copied().fold(0.0, f64::max),
                        tol,
                        roundoff_floor: super::worst_floor(op, &u, rhs, &host),
                    });
                }
                last_rel = rel.clone();
                outer += 1;
                let active: Vec<bool> = rel.iter().map(|&x| x > target).collect();
                // ||rd_j|| = rel_j / sb_j.
                let rn: Vec<f64> = (0..m).map(|j| rel[j] / f64::from(sb[j])).collect();
                let coefs: Vec<(f64, f32, f32)> = (0..m)
                    .map(|j| {
                        let f = if active[j] { inverse_norm(rn[j]) as f32 } else { 0.0 };
                        (0.0, sb[j], f)
                    })
                    .collect();
                self.write_coefs(o, ob, &coefs);
                let mut enc = self.ctx.device.create_command_encoder(&Default::default());
                self.dispatch_outer(&mut enc, &o.scale, &binds.0[1], self.vec_groups_outer(), m);
                self.ctx.scoped("refinement scale", || q.submit(Some(enc.finish())))?;
                let targets: Vec<f64> = (0..m)
                    .map(|j| {
                        let eta = (0.5 * target / rel[j].max(f64::MIN_POSITIVE)).max(eta_floor);
                        eta * eta
                    })
                    .collect();
                let base = its.clone();
                let outcome = self.inner_solve(b, &targets, &active, budget, &mut |_, inner, rr| {
                    (0..m).all(|j| {
                        progress(Progress {
                            rhs: j,
                            iterations: base[j] + inner[j],
                            relative_residual: rr[j] * rel[j],
                        })
                    })
                })?;
                let coefs: Vec<(f64, f32, f32)> = (0..m)
                    .map(|j| (if active[j] { rn[j] } else { 0.0 }, sb[j], 0.0))
                    .collect();
                self.write_coefs(o, ob, &coefs);
                let mut enc = self.ctx.device.create_command_encoder(&Default::default());
                self.dispatch_outer(&mut enc, &o.update, &binds.0[2], self.vec_groups_outer(), m);
                self.ctx.scoped("refinement update", || q.submit(Some(enc.finish())))?;
                for j in 0..m {
                    if active[j] {
                        its[j] += outcome.iterations[j];
                    }
                }
                stats.solve_seconds = t0.elapsed().as_secs_f64();
                if outcome.breakdown.iter().any(|&x| x) && outcome.iterations.iter().all(|&k| k == 0) {
                    stalled = 3;
                }
            }
        })
    }

    /// Workgroups of `refine_update.wgsl` per right-hand side (one invocation per vector element).
    fn vec_groups_outer(&self) -> u32 {
        (self.n_pad as u32).div_ceil(RWG).max(1)
    }
}

/// `1 / x` for positive finite `x`, else 1.
fn inverse_norm(x: f64) -> f64 {
    if x > 0.0 && x.is_finite() {
        1.0 / x
    } else {
        1.0
    }
}
