//! Grid panes: a scalar field colour-mapped (viridis) with isolines by a small WGSL fragment
//! shader in an egui_wgpu paint callback; a CPU-rendered texture when no wgpu render state exists.

use eframe::egui;
use eframe::egui_wgpu::{self, wgpu};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

static NEXT_VERSION: AtomicU64 = AtomicU64::new(1);

/// A fresh content version (textures are re-uploaded when the version changes).
pub fn next_version() -> u64 {
    NEXT_VERSION.fetch_add(1, Ordering::Relaxed)
}

/// A scalar field on the full raster: `[value, inside]` per node, row-major.
#[derive(Debug, Clone)]
pub struct Field {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// `[value, 1 inside / 0 outside]`.
    pub texels: Arc<Vec<[f32; 2]>>,
    /// Content version.
    pub version: u64,
}

impl Field {
    /// The field of `values` (one per unknown) on `grid`.
    pub fn new(grid: &glatt::GridDomain, values: &[f64]) -> Self {
        let raster = grid.to_raster(values, f64::NAN);
        let texels = raster
            .iter()
            .zip(grid.mask())
            .map(|(v, &m)| {
                if m && v.is_finite() {
                    [*v as f32, 1.0]
                } else {
                    [0.0, 0.0]
                }
            })
            .collect();
        Self {
            rows: grid.rows(),
            cols: grid.cols(),
            texels: Arc::new(texels),
            version: next_version(),
        }
    }

    /// The finite value range of the inside nodes.
    pub fn range(&self) -> Option<(f64, f64)> {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for t in self.texels.iter().filter(|t| t[1] > 0.5) {
            lo = lo.min(t[0] as f64);
            hi = hi.max(t[0] as f64);
        }
        (lo <= hi).then_some((lo, hi))
    }
}

#[repr(C)]
#[derive(Clone, Copy)]
struct Params {
    vmin: f32,
    vmax: f32,
    steps: f32,
    srgb_target: f32,
    size: [f32; 2],
    pad: [f32; 2],
}

impl Params {
    fn bytes(&self) -> Vec<u8> {
        [
            self.vmin,
            self.vmax,
            self.steps,
            self.srgb_target,
            self.size[0],
            self.size[1],
            0.0,
            0.0,
        ]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect()
    }
}

struct Pane {
    version: u64,
    size: (usize, usize),
    texture: wgpu::Texture,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
}

/// GPU objects of the grid panes, kept in egui_wgpu's callback resources.
pub struct GridResources {
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    srgb_target: bool,
    panes: HashMap<u64, Pane>,
}

impl GridResources {
    /// Compiles the shader and registers the resources with the renderer.
    pub fn register(render_state: &egui_wgpu::RenderState) {
        let device = &render_state.device;
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("glatt-demo colormap"),
            source: wgpu::ShaderSource::Wgsl(include_str!("colormap.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("glatt-demo colormap layout"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("glatt-demo colormap pipeline layout"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("glatt-demo colormap pipeline"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: render_state.target_format,
                    blend: Some(wgpu::BlendState::PREMULTIPLIED_ALPHA_BLENDING),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            multiview_mask: None,
            cache: None,
        });
        let resources = GridResources {
            pipeline,
            layout,
            srgb_target: render_state.target_format.is_srgb(),
            panes: HashMap::new(),
        };
        render_state.renderer.write().callback_resources.insert(resources);
    }
}

/// One pane's draw call.
struct GridCallback {
    pane: u64,
    field: Field,
    range: (f64, f64),
    steps: u32,
}

impl egui_wgpu::CallbackTrait for GridCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        _encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let Some(res) = resources.get_mut::<GridResources>() else {
            return Vec::new();
        };
        let size = (self.field.cols, self.field.rows);
        let stale = res.panes.get(&self.pane).is_none_or(|p| p.size != size);
        if stale {
            let texture = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("glatt-demo field"),
                size: wgpu::Extent3d {
                    width: size.0 as u32,
                    height: size.1 as u32,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Rg32Float,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("glatt-demo colormap params"),
                size: 32,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
            let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("glatt-demo colormap bind group"),
                layout: &res.layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: uniforms.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&view),
                    },
                ],
            });
            res.panes.insert(
                self.pane,
                Pane {
                    version: 0,
                    size,
                    texture,
                    uniforms,
                    bind_group,
                },
            );
        }
        let srgb_target = res.srgb_target;
        let Some(pane) = res.panes.get_mut(&self.pane) else {
            return Vec::new();
        };
        if pane.version != self.field.version {
            let bytes: Vec<u8> = self
                .field
                .texels
                .iter()
                .flat_map(|t| [t[0].to_le_bytes(), t[1].to_le_bytes()])
                .flatten()
                .collect();
            queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &pane.texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                &bytes,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(8 * size.0 as u32),
                    rows_per_image: Some(size.1 as u32),
                },
                wgpu::Extent3d {
                    width: size.0 as u32,
                    height: size.1 as u32,
                    depth_or_array_layers: 1,
                },
            );
            pane.version = self.field.version;
        }
        let params = Params {
            vmin: self.range.0 as f32,
            vmax: self.range.1 as f32,
            steps: self.steps as f32,
            srgb_target: if srgb_target { 1.0 } else { 0.0 },
            size: [size.0 as f32, size.1 as f32],
            pad: [0.0; 2],
        };
        queue.write_buffer(&pane.uniforms, 0, &params.bytes());
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        render_pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        let Some(res) = resources.get::<GridResources>() else {
            return;
        };
        let Some(pane) = res.panes.get(&self.pane) else {
            return;
        };
        render_pass.set_pipeline(&res.pipeline);
        render_pass.set_bind_group(0, &pane.bind_group, &[]);
        render_pass.draw(0..3, 0..1);
    }
}

/// The pane's rectangle for a field in `available` space (keeping the grid's aspect).
pub fn pane_rect(available: egui::Rect, field: &Field) -> egui::Rect {
    let aspect = field.cols as f32 / field.rows.max(1) as f32;
    let mut size = available.size();
    if size.x / size.y.max(1.0) > aspect {
        size.x = size.y * aspect;
    } else {
        size.y = size.x / aspect;
    }
    egui::Rect::from_center_size(available.center(), size)
}

/// Paints a field into `rect`: on the GPU when `gpu` (the resources were registered), else as a
/// CPU-coloured texture cached in `cpu_cache`.
#[allow(clippy::too_many_arguments)]
pub fn paint_field(
    ui: &mut egui::Ui,
    rect: egui::Rect,
    pane: u64,
    field: &Field,
    range: (f64, f64),
    steps: u32,
    gpu: bool,
    cpu_cache: &mut HashMap<u64, (u64, egui::TextureHandle)>,
) {
    if gpu {
        ui.painter().add(egui_wgpu::Callback::new_paint_callback(
            rect,
            GridCallback {
                pane,
                field: field.clone(),
                range,
                steps,
            },
        ));
        return;
    }
    let entry = cpu_cache.get(&pane);
    let texture = match entry {
        Some((v, tex)) if *v == field.version => tex.clone(),
        _ => {
            let image = cpu_image(field, range, steps);
            let tex = ui
                .ctx()
                .load_texture(format!("glatt-demo-pane-{pane}"), image, egui::TextureOptions::LINEAR);
            cpu_cache.insert(pane, (field.version, tex.clone()));
            tex
        }
    };
    ui.painter().image(
        texture.id(),
        rect,
        egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0)),
        egui::Color32::WHITE,
    );
}

/// The CPU picture of a field: viridis with isolines (where neighbouring nodes straddle a level),
/// transparent outside.
pub fn cpu_image(field: &Field, range: (f64, f64), steps: u32) -> egui::ColorImage {
    let span = (range.1 - range.0).max(1e-12);
    let level = |v: f32| (((v as f64 - range.0) / span) * steps as f64).floor() as i64;
    let (rows, cols) = (field.rows, field.cols);
    let mut pixels = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            let t = field.texels[r * cols + c];
            if t[1] < 0.5 {
                pixels.push(egui::Color32::TRANSPARENT);
                continue;
            }
            let rgb = glatt::io::mesh::viridis((t[0] as f64 - range.0) / span);
            let mut k = 1.0;
            if steps >= 2 {
                let l = level(t[0]);
                let crosses = [(0isize, 1isize), (1, 0)].iter().any(|&(dr, dc)| {
                    let (rr, cc) = (r as isize + dr, c as isize + dc);
                    rr < rows as isize
                        && cc < cols as isize
                        && field.texels[rr as usize * cols + cc as usize][1] > 0.5
                        && level(field.texels[rr as usize * cols + cc as usize][0]) != l
                });
                if crosses {
                    k = 0.3;
                }
            }
            let px = |x: f64| (x * k * 255.0).round().clamp(0.0, 255.0) as u8;
            pixels.push(egui::Color32::from_rgb(px(rgb[0]), px(rgb[1]), px(rgb[2])));
        }
    }
    egui::ColorImage::new([cols, rows], pixels)
}
