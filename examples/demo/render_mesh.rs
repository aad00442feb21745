//! Mesh panes: an orbit camera, a lit surface coloured by a scalar with isolines and the boundary
//! edges, drawn by a WGSL vertex + fragment shader offscreen (with depth) in an egui_wgpu paint
//! callback and blitted into the pane; a painter's-algorithm egui mesh when no wgpu render state
//! exists.

use crate::render_grid::next_version;
use eframe::egui;
use eframe::egui_wgpu::{self, wgpu};
use std::collections::HashMap;
use std::sync::Arc;

/// A column-major 4x4 matrix.
pub type Mat4 = [[f32; 4]; 4];

fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut m = [[0.0; 4]; 4];
    for (c, col) in m.iter_mut().enumerate() {
        for (r, x) in col.iter_mut().enumerate() {
            *x = (0..4).map(|k| a[k][r] * b[c][k]).sum();
        }
    }
    m
}

/// Applies a column-major matrix to a point (returns clip coordinates).
pub fn transform(m: &Mat4, p: [f32; 3]) -> [f32; 4] {
    let mut out = [0.0; 4];
    for (r, o) in out.iter_mut().enumerate() {
        *o = m[0][r] * p[0] + m[1][r] * p[1] + m[2][r] * p[2] + m[3][r];
    }
    out
}

/// An orbit camera around the mesh's bounding sphere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitCamera {
    /// Rotation about the vertical axis (radians).
    pub yaw: f32,
    /// Elevation (radians).
    pub pitch: f32,
    /// Distance in bounding radii.
    pub distance: f32,
    /// Look-at point.
    pub center: [f32; 3],
    /// Bounding radius of the mesh.
    pub radius: f32,
}

impl Default for OrbitCamera {
    fn default() -> Self {
        Self {
            yaw: 0.5,
            pitch: 0.35,
            distance: 2.8,
            center: [0.0; 3],
            radius: 1.0,
        }
    }
}

impl OrbitCamera {
    /// Frames a mesh of the given bounds.
    pub fn frame(center: [f64; 3], radius: f64, planar: bool) -> Self {
        Self {
            center: [center[0] as f32, center[1] as f32, center[2] as f32],
            radius: radius as f32,
            yaw: if planar { 0.0 } else { 0.5 },
            pitch: if planar { 0.0 } else { 0.35 },
            ..Self::default()
        }
    }

    /// Rotates by a mouse drag (points).
    pub fn drag(&mut self, delta: egui::Vec2) {
        self.yaw -= delta.x * 0.01;
        self.pitch = (self.pitch + delta.y * 0.01).clamp(-1.5, 1.5);
    }

    /// Zooms by a scroll amount (points).
    pub fn zoom(&mut self, scroll: f32) {
        self.distance = (self.distance * (-scroll * 0.002).exp()).clamp(1.1, 20.0);
    }

    /// View (rotation + translation) and view-projection matrices for an aspect ratio.
    pub fn matrices(&self, aspect: f32) -> (Mat4, Mat4) {
        let d = self.distance * self.radius;
        let dir = [
            self.pitch.cos() * self.yaw.sin(),
            self.pitch.sin(),
            self.pitch.cos() * self.yaw.cos(),
        ];
        let eye = [
            self.center[0] + d * dir[0],
            self.center[1] + d * dir[1],
            self.center[2] + d * dir[2],
        ];
        // right-handed look-at, y up
        let f = [-dir[0], -dir[1], -dir[2]];
        let up = [0.0, 1.0, 0.0];
        let cross = |a: [f32; 3], b: [f32; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let norm = |a: [f32; 3]| {
            let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt().max(1e-12);
            [a[0] / l, a[1] / l, a[2] / l]
        };
        let s = norm(cross(f, up));
        let u = cross(s, f);
        let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let view: Mat4 = [
            [s[0], u[0], -f[0], 0.0],
            [s[1], u[1], -f[1], 0.0],
            [s[2], u[2], -f[2], 0.0],
            [-dot(s, eye), -dot(u, eye), dot(f, eye), 1.0],
        ];
        let near = (d - 1.5 * self.radius).max(0.01 * self.radius);
        let far = d + 1.5 * self.radius;
        let fov_y: f32 = 0.7;
        let t = 1.0 / (fov_y / 2.0).tan();
        let proj: Mat4 = [
            [t / aspect.max(1e-3), 0.0, 0.0, 0.0],
            [0.0, t, 0.0, 0.0],
            [0.0, 0.0, far / (near - far), -1.0],
            [0.0, 0.0, near * far / (near - far), 0.0],
        ];
        (view, mul(&proj, &view))
    }
}

/// Vertex data of one pane: positions, normals, values, triangles, boundary edges.
#[derive(Debug, Clone)]
pub struct MeshPicture {
    /// Per vertex: position, normal, value.
    pub vertices: Arc<Vec<[f32; 7]>>,
    /// Triangle indices.
    pub indices: Arc<Vec<u32>>,
    /// Boundary edges as vertex index pairs.
    pub lines: Arc<Vec<u32>>,
    /// Value range (None: grey surface).
    pub range: Option<(f64, f64)>,
    /// Content version.
    pub version: u64,
}

impl MeshPicture {
    /// The picture of a mesh with `positions` (possibly faired), its faces and boundary edges,
    /// coloured by `values` (or grey when `None`).
    pub fn new(positions: &[[f64; 3]], faces: &[[usize; 3]], boundary: &[[usize; 2]], values: Option<&[f64]>) -> Self {
        let normals = crate::scene::vertex_normals(positions, faces);
        let vertices = positions
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let v = values.and_then(|v| v.get(i)).copied().unwrap_or(0.0) as f32;
                let n = normals[i];
                [p[0] as f32, p[1] as f32, p[2] as f32, n[0], n[1], n[2], v]
            })
            .collect();
        let range = values.and_then(|v| {
            let (lo, hi) = v
                .iter()
                .filter(|x| x.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
                    (lo.min(x), hi.max(x))
                });
            (lo <= hi).then_some((lo, hi))
        });
        Self {
            vertices: Arc::new(vertices),
            indices: Arc::new(faces.iter().flat_map(|f| f.map(|i| i as u32)).collect()),
            lines: Arc::new(boundary.iter().flat_map(|e| e.map(|i| i as u32)).collect()),
            range,
            version: next_version(),
        }
    }
}

struct Target {
    size: [u32; 2],
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    blit_group: wgpu::BindGroup,
    blit_uniforms: wgpu::Buffer,
}

struct Pane {
    version: u64,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    n_indices: u32,
    lines: Option<wgpu::Buffer>,
    n_lines: u32,
    uniforms: wgpu::Buffer,
    group: wgpu::BindGroup,
    target: Option<Target>,
}

/// GPU objects of the mesh panes, kept in egui_wgpu's callback resources.
pub struct MeshResources {
    surface: wgpu::RenderPipeline,
    lines: wgpu::RenderPipeline,
    blit: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    blit_layout: wgpu::BindGroupLayout,
    srgb_target: bool,
    panes: HashMap<u64, Pane>,
}

const OFFSCREEN: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

fn uniform_entry(binding: u32, visibility: wgpu::ShaderStages) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl MeshResources {
    /// Compiles the shaders and registers the resources with the renderer.
    pub fn register(render_state: &egui_wgpu::RenderState) {
        let device = &render_state.device;
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("glatt-demo mesh"),
            source: wgpu::ShaderSource::Wgsl(include_str!("mesh.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("glatt-demo mesh layout"),
            entries: &[uniform_entry(0, wgpu::ShaderStages::VERTEX_FRAGMENT)],
        });
        let blit_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("glatt-demo blit layout"),
            entries: &[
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
                uniform_entry(2, wgpu::ShaderStages::FRAGMENT),
            ],
        });
        let mesh_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("glatt-demo mesh pipeline layout"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let blit_pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("glatt-demo blit pipeline layout"),
            bind_group_layouts: &[Some(&blit_layout)],
            immediate_size: 0,
        });
        let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32];
        let buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: 28,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &attributes,
        })];
        let make = |vs: &str, fs: &str, topology: wgpu::PrimitiveTopology| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("glatt-demo mesh pipeline"),
                layout: Some(&mesh_layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some(vs),
                    compilation_options: Default::default(),
                    buffers: &buffers,
                },
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(fs),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: OFFSCREEN,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                primitive: wgpu::PrimitiveState {
                    topology,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::LessEqual),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: wgpu::MultisampleState::default(),
                multiview_mask: None,
                cache: None,
            })
        };
        let surface = make("vs_surface", "fs_surface", wgpu::PrimitiveTopology::TriangleList);
        let lines = make("vs_line", "fs_line", wgpu::PrimitiveTopology::LineList);
        let blit = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("glatt-demo blit pipeline"),
            layout: Some(&blit_pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_blit"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_blit"),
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
        let resources = MeshResources {
            surface,
            lines,
            blit,
            layout,
            blit_layout,
            srgb_target: render_state.target_format.is_srgb(),
            panes: HashMap::new(),
        };
        render_state.renderer.write().callback_resources.insert(resources);
    }
}

fn f32_bytes(xs: impl IntoIterator<Item = f32>) -> Vec<u8> {
    xs.into_iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn buffer_init(device: &wgpu::Device, queue: &wgpu::Queue, bytes: &[u8], usage: wgpu::BufferUsages) -> wgpu::Buffer {
    let size = (bytes.len().max(4) as u64).div_ceil(4) * 4;
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("glatt-demo mesh buffer"),
        size,
        usage: usage | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut padded = bytes.to_vec();
    padded.resize(size as usize, 0);
    queue.write_buffer(&buffer, 0, &padded);
    buffer
}

struct MeshCallback {
    pane: u64,
    picture: MeshPicture,
    camera: OrbitCamera,
    size_points: egui::Vec2,
    background: [f32; 4],
}

impl egui_wgpu::CallbackTrait for MeshCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        screen: &egui_wgpu::ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let Some(res) = resources.get_mut::<MeshResources>() else {
            return Vec::new();
        };
        let size = [
            (self.size_points.x * screen.pixels_per_point).round().max(1.0) as u32,
            (self.size_points.y * screen.pixels_per_point).round().max(1.0) as u32,
        ];
        let pic = &self.picture;
        let needs_upload = res.panes.get(&self.pane).is_none_or(|p| p.version != pic.version);
        if needs_upload {
            let old_target = res.panes.remove(&self.pane).and_then(|p| p.target);
            let vertices = buffer_init(
                device,
                queue,
                &f32_bytes(pic.vertices.iter().flatten().copied()),
                wgpu::BufferUsages::VERTEX,
            );
            let idx: Vec<u8> = pic.indices.iter().flat_map(|i| i.to_le_bytes()).collect();
            let indices = buffer_init(device, queue, &idx, wgpu::BufferUsages::INDEX);
            let lines = (!pic.lines.is_empty()).then(|| {
                let l: Vec<u8> = pic.lines.iter().flat_map(|i| i.to_le_bytes()).collect();
                buffer_init(device, queue, &l, wgpu::BufferUsages::INDEX)
            });
            let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("glatt-demo mesh uniforms"),
                size: 160,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("glatt-demo mesh group"),
                layout: &res.layout,
                entries: &[wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniforms.as_entire_binding(),
                }],
            });
            res.panes.insert(
                self.pane,
                Pane {
                    version: pic.version,
                    vertices,
                    indices,
                    n_indices: pic.indices.len() as u32,
                    lines,
                    n_lines: pic.lines.len() as u32,
                    uniforms,
                    group,
                    target: old_target,
                },
            );
        }
        let srgb_target = res.srgb_target;
        let blit_layout = &res.blit_layout;
        let Some(pane) = res.panes.get_mut(&self.pane) else {
            return Vec::new();
        };
        if pane.target.as_ref().is_none_or(|t| t.size != size) {
            let extent = wgpu::Extent3d {
                width: size[0],
                height: size[1],
                depth_or_array_layers: 1,
            };
            let make = |format, usage| {
                device.create_texture(&wgpu::TextureDescriptor {
                    label: Some("glatt-demo mesh target"),
                    size: extent,
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage,
                    view_formats: &[],
                })
            };
            let color = make(
                OFFSCREEN,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            );
            let depth = make(DEPTH, wgpu::TextureUsages::RENDER_ATTACHMENT);
            let color_view = color.create_view(&wgpu::TextureViewDescriptor::default());
            let depth_view = depth.create_view(&wgpu::TextureViewDescriptor::default());
            let blit_uniforms = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("glatt-demo blit uniforms"),
                size: 16,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            let blit_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("glatt-demo blit group"),
                layout: blit_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&color_view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: blit_uniforms.as_entire_binding(),
                    },
                ],
            });
            pane.target = Some(Target {
                size,
                color_view,
                depth_view,
                blit_group,
                blit_uniforms,
            });
        }
        let Some(target) = &pane.target else {
            return Vec::new();
        };
        queue.write_buffer(
            &target.blit_uniforms,
            0,
            &f32_bytes([size[0] as f32, size[1] as f32, if srgb_target { 1.0 } else { 0.0 }, 0.0]),
        );
        let (view, mvp) = self.camera.matrices(size[0] as f32 / size[1] as f32);
        let (lo, hi, grey) = match pic.range {
            Some((lo, hi)) if hi > lo => (lo as f32, hi as f32, 0.0),
            Some((lo, _)) => (lo as f32 - 1.0, lo as f32 + 1.0, 0.0),
            None => (0.0, 1.0, 1.0),
        };
        let mut u: Vec<f32> = Vec::with_capacity(40);
        u.extend(mvp.iter().flatten());
        u.extend(view.iter().flatten());
        u.extend([lo, hi, 12.0, grey]);
        u.extend([0.85, 0.1, 0.1, 1.0]);
        queue.write_buffer(&pane.uniforms, 0, &f32_bytes(u));
        {
            let bg = self.background;
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("glatt-demo mesh pass"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &target.color_view,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: bg[0] as f64,
                            g: bg[1] as f64,
                            b: bg[2] as f64,
                            a: bg[3] as f64,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                    depth_slice: None,
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &target.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                ..Default::default()
            });
            pass.set_bind_group(0, &pane.group, &[]);
            pass.set_vertex_buffer(0, pane.vertices.slice(..));
            pass.set_pipeline(&res.surface);
            pass.set_index_buffer(pane.indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..pane.n_indices, 0, 0..1);
            if let Some(lines) = &pane.lines {
                pass.set_pipeline(&res.lines);
                pass.set_index_buffer(lines.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..pane.n_lines, 0, 0..1);
            }
        }
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        render_pass: &mut wgpu::RenderPass<'static>,
        resources: &egui_wgpu::CallbackResources,
    ) {
        let Some(res) = resources.get::<MeshResources>() else {
            return;
        };
        let Some(target) = res.panes.get(&self.pane).and_then(|p| p.target.as_ref()) else {
            return;
        };
        render_pass.set_pipeline(&res.blit);
        render_pass.set_bind_group(0, &target.blit_group, &[]);
        render_pass.draw(0..3, 0..1);
    }
}

/// Paints a mesh picture into `rect` with the camera: on the GPU when `gpu`, else with egui
/// triangles sorted back to front.
pub fn paint_mesh(
    ui: &mut egui::Ui,
    rect: egui::Rect,
    pane: u64,
    picture: &MeshPicture,
    camera: &OrbitCamera,
    gpu: bool,
) {
    let bg = ui.visuals().extreme_bg_color;
    if gpu {
        let to_f = |c: u8| c as f32 / 255.0;
        ui.painter().add(egui_wgpu::Callback::new_paint_callback(
            rect,
            MeshCallback {
                pane,
                picture: picture.clone(),
                camera: *camera,
                size_points: rect.size(),
                background: [to_f(bg.r()), to_f(bg.g()), to_f(bg.b()), 1.0],
            },
        ));
        return;
    }
    ui.painter().rect_filled(rect, 0.0, bg);
    ui.painter().add(cpu_mesh(rect, picture, camera));
}

/// The CPU fallback: flat-shaded, colour-mapped triangles sorted by depth.
pub fn cpu_mesh(rect: egui::Rect, picture: &MeshPicture, camera: &OrbitCamera) -> egui::Mesh {
    let (view, mvp) = camera.matrices(rect.width() / rect.height().max(1.0));
    let v = &picture.vertices;
    let screen: Vec<[f32; 3]> = v
        .iter()
        .map(|x| {
            let c = transform(&mvp, [x[0], x[1], x[2]]);
            let w = if c[3].abs() < 1e-9 { 1e-9 } else { c[3] };
            [
                rect.center().x + 0.5 * rect.width() * c[0] / w,
                rect.center().y - 0.5 * rect.height() * c[1] / w,
                c[2] / w,
            ]
        })
        .collect();
    let mut tris: Vec<(f32, usize)> = picture
        .indices
        .chunks_exact(3)
        .enumerate()
        .map(|(t, f)| (f.iter().map(|&i| screen[i as usize][2]).sum::<f32>(), t))
        .collect();
    tris.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (lo, hi) = picture.range.unwrap_or((0.0, 1.0));
    let span = (hi - lo).max(1e-12);
    let mut mesh = egui::Mesh::default();
    for (_, t) in tris {
        let f = &picture.indices[3 * t..3 * t + 3];
        let n = v[f[0] as usize];
        let nv = transform(&view, [n[3], n[4], n[5]]);
        let nv = [nv[0] - view[3][0], nv[1] - view[3][1], nv[2] - view[3][2]];
        let shade = 0.3 + 0.7 * ((nv[0] * 0.3 + nv[1] * 0.5 + nv[2]) / 1.16).abs().min(1.0);
        for &i in f {
            let x = v[i as usize];
            let rgb = if picture.range.is_some() {
                glatt::io::mesh::viridis((x[6] as f64 - lo) / span)
            } else {
                [0.75, 0.75, 0.78]
            };
            let px = |c: f64| (c * shade as f64 * 255.0).round().clamp(0.0, 255.0) as u8;
            let s = screen[i as usize];
            mesh.colored_vertex(
                egui::pos2(s[0], s[1]),
                egui::Color32::from_rgb(px(rgb[0]), px(rgb[1]), px(rgb[2])),
            );
        }
        let base = mesh.vertices.len() as u32 - 3;
        mesh.add_triangle(base, base + 1, base + 2);
    }
    mesh
}
