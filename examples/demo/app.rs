//! The demo application: state, controls, panes, solves.

use crate::render_grid::{self, Field, GridResources};
use crate::render_mesh::{self, MeshPicture, MeshResources, OrbitCamera};
use crate::scene::{self, MeshAsset, Shape, SAMPLE_MESHES};
use crate::solver::{BackendChoice, Job, JobResult, Problem, SharedDevice, Worker};
use eframe::egui;
use glatt::prelude::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;

/// Grid or mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Masked grids.
    Grid,
    /// Triangle meshes.
    Mesh,
}

/// What is solved on the grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GridTask {
    /// Smooth the (noisy) data.
    Smoothing,
    /// Interpolate the user's constraint points.
    Interpolation,
}

/// What is solved on the mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshTask {
    /// Smooth a noisy scalar field on the surface.
    Scalar,
    /// Smooth the vertex positions (three right-hand sides).
    Fairing,
}

/// An interpolation constraint at a grid node.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Constraint {
    /// Row of the node.
    pub row: usize,
    /// Column of the node.
    pub col: usize,
    /// Prescribed value.
    pub value: f64,
}

/// A finished solve of one pane.
#[derive(Debug, Clone)]
pub struct SlotResult {
    /// The energy.
    pub energy: Energy,
    /// The values (one vector per right-hand side).
    pub values: Arc<Vec<Vec<f64>>>,
    /// Statistics.
    pub stats: SolveStats,
    /// The grid picture (grid mode).
    pub field: Option<Field>,
    /// The mesh picture (mesh mode).
    pub picture: Option<MeshPicture>,
}

/// One row of the statistics table: name and how to print it.
type StatRow = (&'static str, fn(&SolveStats) -> String);

/// Things the window reads back from other threads.
enum Notice {
    Info(String),
    Error(String),
}

/// The demo app.
pub struct DemoApp {
    /// Grid or mesh.
    pub mode: Mode,
    /// Energy of the left result pane.
    pub energy: Energy,
    /// Energy of the right result pane (`None`: no comparison).
    pub compare: Option<Energy>,
    /// Smoothing weight.
    pub alpha: f64,
    /// Backend for the solves.
    pub backend: BackendChoice,
    /// Show the data pane.
    pub show_data: bool,
    /// Isoline steps over the value range.
    pub isolines: u32,

    /// Built-in grid shape or image.
    pub shape: Shape,
    /// Nodes per side of the built-in shapes.
    pub resolution: usize,
    /// Noise standard deviation.
    pub noise: f64,
    /// Smoothing or interpolation.
    pub grid_task: GridTask,
    /// Interpolation constraints.
    pub constraints: Vec<Constraint>,
    /// The selected constraint (its value is edited in the panel).
    pub selected: Option<usize>,
    /// The loaded PNG (mask and luminance) and its name.
    pub image: Option<(String, glatt::io::GridImage)>,
    /// The grid domain.
    pub grid: Arc<GridDomain>,
    /// The grid data (one value per unknown).
    pub grid_data: Arc<Vec<f64>>,
    data_field: Field,

    /// The mesh (sample or loaded).
    pub mesh: Option<Arc<MeshAsset>>,
    /// Scalar smoothing or fairing.
    pub mesh_task: MeshTask,
    /// Mesh right-hand sides.
    pub mesh_data: Arc<Vec<Vec<f64>>>,
    mesh_data_picture: Option<MeshPicture>,
    /// Camera of the mesh panes.
    pub camera: OrbitCamera,

    /// Results of the two panes.
    pub results: [Option<SlotResult>; 2],
    /// Last error of each pane.
    pub slot_errors: [Option<String>; 2],
    /// Messages for the user (file errors, backend notes).
    pub message: Option<String>,
    /// Whether the last message is an error.
    pub message_is_error: bool,
    /// Whether a wgpu render state exists (GPU panes), else CPU pictures.
    pub gpu_panes: bool,
    /// The adapter of the render state.
    pub render_adapter: Option<String>,

    generation: u64,
    needs_solve: bool,
    worker: Worker,
    cpu_textures: HashMap<u64, (u64, egui::TextureHandle)>,
    notices: (Sender<Notice>, Receiver<Notice>),
    view_rect: Option<egui::Rect>,
    /// Where each pane's picture was drawn last frame (pane id, rectangle).
    pub pane_rects: Vec<(u64, egui::Rect)>,
    drag: Option<usize>,
}

impl DemoApp {
    /// The app for an eframe creation context (uses its wgpu render state when there is one).
    pub fn new(cc: &eframe::CreationContext<'_>) -> Self {
        let shared = cc.wgpu_render_state.as_ref().map(|rs| {
            GridResources::register(rs);
            MeshResources::register(rs);
            SharedDevice {
                device: rs.device.clone(),
                queue: rs.queue.clone(),
                info: rs.adapter.get_info(),
            }
        });
        let render_adapter = shared.as_ref().map(|s| s.info.name.clone());
        let ctx = cc.egui_ctx.clone();
        let worker = Worker::start(shared, move || ctx.request_repaint());
        Self::with_worker(worker, cc.wgpu_render_state.is_some(), render_adapter)
    }

    fn with_worker(worker: Worker, gpu_panes: bool, render_adapter: Option<String>) -> Self {
        let shape = Shape::DiskWithHoles;
        let resolution = 128;
        let noise = 0.15;
        let grid = shape
            .domain(resolution)
            .or_else(|_| Shape::Square.domain(resolution))
            .map(Arc::new)
            .unwrap_or_else(|_| Arc::new(fallback_grid()));
        let data = Arc::new(scene::grid_data(&grid, noise, 1));
        let data_field = Field::new(&grid, &data);
        let mut app = Self {
            mode: Mode::Grid,
            energy: Energy::Hessian,
            compare: Some(Energy::Laplacian),
            alpha: 1e-3,
            backend: BackendChoice::Cpu,
            show_data: true,
            isolines: 16,
            shape,
            resolution,
            noise,
            grid_task: GridTask::Smoothing,
            constraints: Vec::new(),
            selected: None,
            image: None,
            grid,
            grid_data: data,
            data_field,
            mesh: None,
            mesh_task: MeshTask::Scalar,
            mesh_data: Arc::new(Vec::new()),
            mesh_data_picture: None,
            camera: OrbitCamera::default(),
            results: [None, None],
            slot_errors: [None, None],
            message: render_adapter
                .is_none()
                .then(|| "no wgpu render state: panes are drawn on the CPU".to_owned()),
            message_is_error: false,
            gpu_panes,
            render_adapter,
            generation: 0,
            needs_solve: true,
            worker,
            cpu_textures: HashMap::new(),
            notices: channel(),
            view_rect: None,
            pane_rects: Vec::new(),
            drag: None,
        };
        app.default_constraints();
        app
    }

    /// The screen position of grid node `(row, col)` in pane `pane` (as drawn last frame; for tests).
    #[allow(dead_code)]
    pub fn node_screen_pos(&self, pane: u64, row: usize, col: usize) -> Option<egui::Pos2> {
        let rect = self.pane_rects.iter().find(|(p, _)| *p == pane)?.1;
        let (rows, cols) = (self.grid.rows() as f32, self.grid.cols() as f32);
        Some(egui::pos2(
            rect.min.x + (col as f32 + 0.5) / cols * rect.width(),
            rect.min.y + (row as f32 + 0.5) / rows * rect.height(),
        ))
    }

    /// Whether no solve is queued or running (all results are in).
    pub fn is_idle(&self) -> bool {
        !self.needs_solve && self.worker.pending() == 0
    }

    /// The energies of the panes.
    pub fn energies(&self) -> Vec<Energy> {
        std::iter::once(self.energy).chain(self.compare).collect()
    }

    fn invalidate(&mut self) {
        self.generation += 1;
        self.needs_solve = true;
    }

    fn set_error(&mut self, message: String) {
        self.message = Some(message);
        self.message_is_error = true;
    }

    fn set_info(&mut self, message: String) {
        self.message = Some(message);
        self.message_is_error = false;
    }

    /// Rebuilds the grid domain and data from the shape / image, resolution and noise.
    pub fn rebuild_grid(&mut self) {
        let domain = match (&self.image, self.shape) {
            (Some((_, img)), Shape::Image) => img.domain(None),
            _ => self.shape.domain(self.resolution),
        };
        match domain {
            Ok(g) => {
                let data = match (&self.image, self.shape) {
                    (Some((_, img)), Shape::Image) => {
                        let mut rng = scene::Rng::new(7);
                        img.data().iter().map(|v| v + self.noise * rng.normal()).collect()
                    }
                    _ => scene::grid_data(&g, self.noise, 1),
                };
                self.data_field = Field::new(&g, &data);
                self.grid = Arc::new(g);
                self.grid_data = Arc::new(data);
                self.cpu_textures.clear();
                self.results = [None, None];
                self.default_constraints();
                self.invalidate();
            }
            Err(e) => self.set_error(format!("domain: {e}")),
        }
    }

    fn nearest_inside(&self, row: f64, col: f64) -> Option<(usize, usize)> {
        let g = &self.grid;
        let (r, c) = (row.round(), col.round());
        if r >= 0.0 && c >= 0.0 {
            if let Some(_k) = g.unknown(r as isize, c as isize) {
                return Some((r as usize, c as usize));
            }
        }
        g.nodes()
            .iter()
            .min_by(|a, b| {
                let da = (a.0 as f64 - row).powi(2) + (a.1 as f64 - col).powi(2);
                let db = (b.0 as f64 - row).powi(2) + (b.1 as f64 - col).powi(2);
                da.total_cmp(&db)
            })
            .copied()
    }

    fn data_at(&self, row: usize, col: usize) -> f64 {
        let g = &self.grid;
        let scale = 1.0 / ((g.rows().max(g.cols()) - 1).max(1) as f64);
        match (&self.image, self.shape) {
            (Some((_, img)), Shape::Image) => img.luminance.get(row * img.cols + col).copied().unwrap_or(0.0),
            _ => scene::smooth_function(col as f64 * scale, row as f64 * scale),
        }
    }

    fn default_constraints(&mut self) {
        let (rows, cols) = (self.grid.rows() as f64, self.grid.cols() as f64);
        let spots = [(0.5, 0.22), (0.5, 0.8), (0.2, 0.5), (0.84, 0.55), (0.3, 0.3)];
        let mut out: Vec<Constraint> = Vec::new();
        for (y, x) in spots {
            if let Some((row, col)) = self.nearest_inside(y * (rows - 1.0), x * (cols - 1.0)) {
                if !out.iter().any(|c| c.row == row && c.col == col) {
                    out.push(Constraint {
                        row,
                        col,
                        value: self.data_at(row, col),
                    });
                }
            }
        }
        self.constraints = out;
        self.selected = None;
    }

    /// Loads a PNG as the grid (alpha: mask, luminance: data).
    pub fn load_png_bytes(&mut self, name: &str, bytes: &[u8]) {
        match glatt::io::image::decode_png_bytes(bytes, Path::new(name)) {
            Ok(img) => {
                if let Err(e) = img.domain(None) {
                    self.set_error(format!("{name}: {e}"));
                    return;
                }
                self.image = Some((name.to_owned(), img));
                self.shape = Shape::Image;
                self.mode = Mode::Grid;
                self.rebuild_grid();
                self.set_info(format!("loaded {name}"));
            }
            Err(e) => self.set_error(e.to_string()),
        }
    }

    /// Loads a sample mesh by its UI name.
    pub fn load_sample(&mut self, name: &str) {
        let Some(sample) = SAMPLE_MESHES.iter().find(|s| s.name == name) else {
            self.set_error(format!("no sample mesh '{name}'"));
            return;
        };
        let path = scene::assets_dir().join(sample.file);
        match scene::load_mesh_file(&path) {
            Ok(asset) => self.set_mesh(asset),
            Err(e) => self.set_error(e),
        }
    }

    /// Uses a loaded mesh.
    pub fn set_mesh(&mut self, asset: MeshAsset) {
        let (c, r) = scene::bounds(asset.mesh.positions());
        self.camera = OrbitCamera::frame(c, r, asset.mesh.is_planar());
        let mut note = format!(
            "{}: {} vertices, {} faces",
            asset.name,
            asset.mesh.num_vertices(),
            asset.mesh.num_faces()
        );
        for w in &asset.loaded.warnings {
            note.push_str("; ");
            note.push_str(w);
        }
        self.mesh = Some(Arc::new(asset));
        self.mode = Mode::Mesh;
        self.rebuild_mesh();
        self.set_info(note);
    }

    /// Loads a mesh or PNG file (by extension); errors go to the message line.
    pub fn open_path(&mut self, path: &Path) {
        let is_png = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("png"));
        if is_png {
            match std::fs::read(path) {
                Ok(bytes) => self.load_png_bytes(&path.display().to_string(), &bytes),
                Err(e) => self.set_error(format!("{}: {e}", path.display())),
            }
            return;
        }
        match scene::load_mesh_file(path) {
            Ok(asset) => self.set_mesh(asset),
            Err(e) => self.set_error(e),
        }
    }

    /// Rebuilds the mesh right-hand sides from the task and noise.
    pub fn rebuild_mesh(&mut self) {
        let Some(asset) = self.mesh.clone() else {
            return;
        };
        let mesh = &asset.mesh;
        let boundary = mesh.boundary_edges();
        match self.mesh_task {
            MeshTask::Scalar => {
                let data = scene::mesh_scalar_data(mesh, self.noise, 3);
                self.mesh_data_picture = Some(MeshPicture::new(mesh.positions(), mesh.faces(), &boundary, Some(&data)));
                self.mesh_data = Arc::new(vec![data]);
            }
            MeshTask::Fairing => {
                let xyz = scene::mesh_noisy_positions(mesh, self.noise, 5);
                let pos: Vec<[f64; 3]> = (0..mesh.num_vertices())
                    .map(|i| [xyz[0][i], xyz[1][i], xyz[2][i]])
                    .collect();
                self.mesh_data_picture = Some(MeshPicture::new(&pos, mesh.faces(), &boundary, None));
                self.mesh_data = Arc::new(xyz);
            }
        }
        self.results = [None, None];
        self.invalidate();
    }

    fn problem(&self) -> Option<Problem> {
        match self.mode {
            Mode::Grid => Some(match self.grid_task {
                GridTask::Smoothing => Problem::GridSmooth {
                    domain: self.grid.clone(),
                    data: self.grid_data.clone(),
                },
                GridTask::Interpolation => {
                    let mut fixed = Vec::new();
                    let mut values = Vec::new();
                    for c in &self.constraints {
                        if let Some(k) = self.grid.unknown(c.row as isize, c.col as isize) {
                            if !fixed.contains(&k) {
                                fixed.push(k);
                                values.push(c.value);
                            }
                        }
                    }
                    Problem::GridInterpolate {
                        domain: self.grid.clone(),
                        fixed,
                        values,
                    }
                }
            }),
            Mode::Mesh => self.mesh.as_ref().map(|m| Problem::MeshSmooth {
                mesh: Arc::new(m.mesh.clone()),
                data: self.mesh_data.clone(),
            }),
        }
    }

    fn submit_solves(&mut self) {
        if !self.needs_solve {
            return;
        }
        self.needs_solve = false;
        self.worker.new_generation(self.generation);
        let Some(problem) = self.problem() else {
            return;
        };
        for (slot, energy) in self.energies().into_iter().enumerate() {
            self.worker.submit(Job {
                slot,
                generation: self.generation,
                problem: problem.clone(),
                energy,
                alpha: self.alpha,
                backend: self.backend,
            });
        }
        if self.compare.is_none() {
            self.results[1] = None;
        }
    }

    fn receive(&mut self, result: JobResult) {
        if result.generation != self.generation {
            return;
        }
        if let Some(note) = result.note {
            self.set_info(note);
        }
        match result.outcome {
            Ok((values, stats)) => {
                let (field, picture) = match self.mode {
                    Mode::Grid => (values.first().map(|v| Field::new(&self.grid, v)), None),
                    Mode::Mesh => (None, self.mesh_result_picture(&values)),
                };
                self.results[result.slot] = Some(SlotResult {
                    energy: result.energy,
                    values,
                    stats,
                    field,
                    picture,
                });
                self.slot_errors[result.slot] = None;
            }
            Err(e) => {
                self.results[result.slot] = None;
                self.slot_errors[result.slot] = Some(e);
            }
        }
    }

    fn mesh_result_picture(&self, values: &[Vec<f64>]) -> Option<MeshPicture> {
        let asset = self.mesh.as_ref()?;
        let mesh = &asset.mesh;
        let boundary = mesh.boundary_edges();
        match self.mesh_task {
            MeshTask::Scalar => Some(MeshPicture::new(
                mesh.positions(),
                mesh.faces(),
                &boundary,
                values.first().map(|v| v.as_slice()),
            )),
            MeshTask::Fairing => {
                if values.len() != 3 {
                    return None;
                }
                let pos: Vec<[f64; 3]> = (0..mesh.num_vertices())
                    .map(|i| [values[0][i], values[1][i], values[2][i]])
                    .collect();
                // colour: distance moved from the original surface
                let moved: Vec<f64> = pos
                    .iter()
                    .zip(mesh.positions())
                    .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
                    .collect();
                Some(MeshPicture::new(&pos, mesh.faces(), &boundary, Some(&moved)))
            }
        }
    }

    /// Writes the left (or only) mesh result as a glTF binary with colours.
    pub fn export_glb(&self, path: &Path) -> Result<(), String> {
        let asset = self.mesh.as_ref().ok_or("no mesh loaded")?;
        let result = self.results[0].as_ref().ok_or("no result yet")?;
        let mesh = &asset.mesh;
        let (positions, values): (Vec<[f64; 3]>, Vec<f64>) = match self.mesh_task {
            MeshTask::Scalar => (
                mesh.positions().to_vec(),
                result.values.first().cloned().unwrap_or_default(),
            ),
            MeshTask::Fairing => {
                let v = &result.values;
                if v.len() != 3 {
                    return Err("fairing result needs three coordinates".into());
                }
                let pos: Vec<[f64; 3]> = (0..mesh.num_vertices()).map(|i| [v[0][i], v[1][i], v[2][i]]).collect();
                let moved = pos
                    .iter()
                    .zip(mesh.positions())
                    .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
                    .collect();
                (pos, moved)
            }
        };
        glatt::io::mesh::write_glb(
            path,
            &positions,
            mesh.faces(),
            &values,
            &glatt::io::mesh::GlbOptions::default(),
        )
        .map_err(|e| e.to_string())
    }

    /// Asks the integration for a screenshot and writes the result panes' region as a PNG.
    fn export_view_png(&self, ctx: &egui::Context, path: PathBuf) {
        let region = self.view_rect;
        let tx = self.notices.0.clone();
        let ppp = ctx.pixels_per_point();
        let repaint = ctx.clone();
        ctx.request_screenshot(move |image| {
            let image = match region {
                Some(r) => image.region(&r, Some(ppp)),
                None => (*image).clone(),
            };
            let rgba: Vec<u8> = image.pixels.iter().flat_map(|c| c.to_array()).collect();
            let [w, h] = image.size;
            let notice = match glatt::io::image::write_rgba_png(&path, w, h, &rgba) {
                Ok(()) => Notice::Info(format!("wrote {}", path.display())),
                Err(e) => Notice::Error(e.to_string()),
            };
            tx.send(notice).ok();
            repaint.request_repaint();
        });
    }

    fn handle_dropped_files(&mut self, ctx: &egui::Context) {
        let dropped = ctx.input(|i| i.raw.dropped_files.clone());
        for file in dropped {
            let path = file.path().to_path_buf();
            let name = path.display().to_string();
            match file.bytes() {
                Ok(bytes) => {
                    let is_png = name.to_ascii_lowercase().ends_with(".png");
                    if is_png {
                        self.load_png_bytes(&name, &bytes);
                    } else {
                        match scene::load_mesh_bytes(&name, &bytes) {
                            Ok(asset) => self.set_mesh(asset),
                            Err(e) => self.set_error(e),
                        }
                    }
                }
                Err(e) => self.set_error(format!("{name}: {e}")),
            }
        }
    }

    fn controls(&mut self, ui: &mut egui::Ui) {
        ui.heading("glatt");
        ui.label("Natural boundary conditions for smoothing (Stein et al. 2018)");
        ui.separator();
        ui.horizontal(|ui| {
            let before = self.mode;
            ui.selectable_value(&mut self.mode, Mode::Grid, "Grid");
            ui.selectable_value(&mut self.mode, Mode::Mesh, "Mesh");
            if self.mode != before {
                if self.mode == Mode::Mesh && self.mesh.is_none() {
                    self.load_sample("knight");
                }
                self.results = [None, None];
                self.invalidate();
            }
        });
        ui.separator();

        let (energy, compare, alpha, backend) = (self.energy, self.compare, self.alpha, self.backend);
        ui.label("Energy");
        ui.horizontal_wrapped(|ui| {
            for e in Energy::ALL {
                ui.radio_value(&mut self.energy, e, e.name());
            }
        });
        ui.label("Compare with");
        ui.horizontal_wrapped(|ui| {
            for e in Energy::ALL {
                ui.radio_value(&mut self.compare, Some(e), format!("vs {}", e.name()));
            }
            ui.radio_value(&mut self.compare, None, "no comparison");
        });
        ui.add(
            egui::Slider::new(&mut self.alpha, 1e-7..=0.5)
                .logarithmic(true)
                .text("alpha"),
        );
        ui.label("Backend");
        ui.horizontal_wrapped(|ui| {
            for b in BackendChoice::ALL {
                ui.radio_value(&mut self.backend, b, b.label());
            }
        });
        if (energy, compare, backend) != (self.energy, self.compare, self.backend) || alpha != self.alpha {
            self.invalidate();
        }
        ui.add(egui::Slider::new(&mut self.isolines, 0..=40).text("isolines"));
        ui.checkbox(&mut self.show_data, "show data");
        ui.separator();
        match self.mode {
            Mode::Grid => self.grid_controls(ui),
            Mode::Mesh => self.mesh_controls(ui),
        }
        ui.separator();
        self.progress_ui(ui);
        ui.separator();
        self.stats_ui(ui);
        if let Some(m) = &self.message {
            ui.separator();
            if self.message_is_error {
                ui.colored_label(ui.visuals().error_fg_color, m);
            } else {
                ui.label(m);
            }
        }
    }

    fn grid_controls(&mut self, ui: &mut egui::Ui) {
        ui.label("Domain");
        let before = self.shape;
        ui.horizontal_wrapped(|ui| {
            for s in Shape::BUILT_IN {
                ui.radio_value(&mut self.shape, s, s.label());
            }
            if let Some((name, _)) = &self.image {
                let short = Path::new(name)
                    .file_name()
                    .map_or(name.clone(), |n| n.to_string_lossy().into_owned());
                ui.radio_value(&mut self.shape, Shape::Image, short);
            }
        });
        if ui.button("Open PNG…").clicked() {
            if let Some(path) = rfd::FileDialog::new().add_filter("PNG", &["png"]).pick_file() {
                self.open_path(&path);
            }
        }
        let mut rebuild = self.shape != before;
        if self.shape != Shape::Image {
            rebuild |= ui
                .add(egui::Slider::new(&mut self.resolution, 32..=256).text("resolution"))
                .changed();
        }
        rebuild |= ui
            .add(egui::Slider::new(&mut self.noise, 0.0..=0.5).text("noise"))
            .changed();
        if rebuild {
            self.rebuild_grid();
        }
        ui.label("Task");
        let task = self.grid_task;
        ui.horizontal(|ui| {
            ui.radio_value(&mut self.grid_task, GridTask::Smoothing, "smoothing");
            ui.radio_value(&mut self.grid_task, GridTask::Interpolation, "interpolation");
        });
        if task != self.grid_task {
            self.results = [None, None];
            self.invalidate();
        }
        if self.grid_task == GridTask::Interpolation {
            ui.label("Click a pane to add a point, drag to move, right-click to remove.");
            ui.label(format!("{} constraint points", self.constraints.len()));
            if let Some(i) = self.selected.filter(|&i| i < self.constraints.len()) {
                let mut v = self.constraints[i].value;
                if ui
                    .add(egui::Slider::new(&mut v, -2.0..=2.0).text("point value"))
                    .changed()
                {
                    self.constraints[i].value = v;
                    self.invalidate();
                }
            }
            ui.horizontal(|ui| {
                if ui.button("clear points").clicked() {
                    self.constraints.clear();
                    self.selected = None;
                    self.invalidate();
                }
                if ui.button("default points").clicked() {
                    self.default_constraints();
                    self.invalidate();
                }
            });
        }
    }

    fn mesh_controls(&mut self, ui: &mut egui::Ui) {
        ui.label("Sample meshes");
        let mut chosen = None;
        ui.horizontal_wrapped(|ui| {
            for s in SAMPLE_MESHES {
                if ui.button(s.name).clicked() {
                    chosen = Some(s.name);
                }
            }
        });
        if let Some(name) = chosen {
            self.load_sample(name);
        }
        if ui.button("Open mesh…").clicked() {
            if let Some(path) = rfd::FileDialog::new()
                .add_filter("meshes", &["obj", "off", "gltf", "glb"])
                .pick_file()
            {
                self.open_path(&path);
            }
        }
        ui.label("(or drop a .obj / .off / .gltf / .glb / .png file on the window)");
        let task = self.mesh_task;
        ui.horizontal(|ui| {
            ui.radio_value(&mut self.mesh_task, MeshTask::Scalar, "scalar field");
            ui.radio_value(&mut self.mesh_task, MeshTask::Fairing, "fairing");
        });
        let noise_changed = ui
            .add(egui::Slider::new(&mut self.noise, 0.0..=0.5).text("noise"))
            .changed();
        if task != self.mesh_task || noise_changed {
            self.rebuild_mesh();
        }
        ui.horizontal(|ui| {
            if ui.button("Export glTF…").clicked() {
                if let Some(path) = rfd::FileDialog::new()
                    .add_filter("glTF binary", &["glb"])
                    .set_file_name("result.glb")
                    .save_file()
                {
                    match self.export_glb(&path) {
                        Ok(()) => self.set_info(format!("wrote {}", path.display())),
                        Err(e) => self.set_error(e),
                    }
                }
            }
            if ui.button("Export PNG…").clicked() {
                if let Some(path) = rfd::FileDialog::new()
                    .add_filter("PNG", &["png"])
                    .set_file_name("view.png")
                    .save_file()
                {
                    self.export_view_png(ui.ctx(), path);
                }
            }
        });
    }

    fn progress_ui(&mut self, ui: &mut egui::Ui) {
        if let Some(r) = self.worker.running() {
            ui.horizontal(|ui| {
                ui.spinner();
                let energy = self.energies().get(r.slot).map_or("?", |e| e.name());
                if r.iterations > 0 {
                    ui.label(format!(
                        "solving {energy}: {} iterations, residual {:.2e}, {:.1} s",
                        r.iterations, r.relative_residual, r.seconds
                    ));
                } else {
                    ui.label(format!("solving {energy}…"));
                }
            });
            if ui.button("Cancel").clicked() {
                self.worker.cancel_all();
                self.set_info("solve cancelled".into());
            }
        } else if self.worker.pending() > 0 {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("queued");
            });
        } else {
            ui.label("idle");
        }
    }

    fn stats_ui(&self, ui: &mut egui::Ui) {
        ui.label("Solver statistics");
        egui::Grid::new("stats").striped(true).show(ui, |ui| {
            ui.label("");
            for r in self.results.iter().flatten() {
                ui.strong(r.energy.name());
            }
            ui.end_row();
            let rows: [StatRow; 9] = [
                ("backend", |s| s.backend.clone()),
                ("adapter", |s| s.adapter.clone().unwrap_or_else(|| "-".into())),
                ("precision", |s| s.precision.clone()),
                ("unknowns", |s| s.unknowns.to_string()),
                ("solver", |s| format!("{} / {}", s.solver, s.preconditioner)),
                ("iterations", |s| s.iterations.to_string()),
                ("residual", |s| match s.roundoff_floor {
                    Some(f) => format!("{:.2e} (f64 round-off floor {f:.1e})", s.relative_residual),
                    None => format!("{:.2e}", s.relative_residual),
                }),
                ("set-up", |s| format!("{:.3} s", s.setup_seconds)),
                ("solve", |s| format!("{:.3} s", s.solve_seconds)),
            ];
            for (name, f) in rows {
                ui.label(name);
                for r in self.results.iter().flatten() {
                    ui.label(f(&r.stats));
                }
                ui.end_row();
            }
        });
        // `auto` left the GPU for the CPU (a mesh's AMG too slow, a problem too large): say why.
        for r in self.results.iter().flatten() {
            if let Some(why) = &r.stats.fallback {
                ui.colored_label(ui.visuals().warn_fg_color, format!("{}: {why}", r.energy.name()));
            }
        }
        for e in self.slot_errors.iter().flatten() {
            ui.colored_label(ui.visuals().error_fg_color, e);
        }
        if let Some(a) = &self.render_adapter {
            ui.label(format!("render adapter: {a}"));
        }
    }

    fn value_range(&self) -> (f64, f64) {
        let mut ranges: Vec<(f64, f64)> = Vec::new();
        if self.grid_task == GridTask::Smoothing {
            ranges.extend(self.data_field.range());
        } else {
            for c in &self.constraints {
                ranges.push((c.value, c.value));
            }
            for r in self.results.iter().flatten() {
                ranges.extend(r.field.as_ref().and_then(|f| f.range()));
            }
        }
        let lo = ranges.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
        let hi = ranges.iter().map(|r| r.1).fold(f64::NEG_INFINITY, f64::max);
        if lo < hi {
            (lo, hi)
        } else if lo.is_finite() {
            (lo - 1.0, lo + 1.0)
        } else {
            (0.0, 1.0)
        }
    }

    fn panes(&mut self, ui: &mut egui::Ui) {
        let mut titles: Vec<(u64, String)> = Vec::new();
        let base = if self.mode == Mode::Grid { 0 } else { 10 };
        if self.show_data {
            titles.push((base, "data".into()));
        }
        for (slot, e) in self.energies().into_iter().enumerate() {
            titles.push((base + 1 + slot as u64, e.name().to_owned()));
        }
        let full = ui.available_rect_before_wrap();
        self.view_rect = Some(full);
        self.pane_rects.clear();
        let n = titles.len().max(1) as f32;
        let gap = 8.0;
        let w = (full.width() - gap * (n - 1.0)) / n;
        let range = self.value_range();
        for (i, (pane, title)) in titles.into_iter().enumerate() {
            let x0 = full.min.x + i as f32 * (w + gap);
            let cell = egui::Rect::from_min_size(egui::pos2(x0, full.min.y), egui::vec2(w, full.height()));
            let title_rect = egui::Rect::from_min_size(cell.min, egui::vec2(w, 22.0));
            let body = egui::Rect::from_min_max(egui::pos2(cell.min.x, cell.min.y + 24.0), cell.max);
            let slot = (pane - base).checked_sub(1).map(|s| s as usize);
            let mut heading = title.clone();
            if let Some(s) = slot {
                if self.results[s].is_none() && self.slot_errors[s].is_none() {
                    heading.push_str(" (solving…)");
                }
                if let Some(e) = &self.slot_errors[s] {
                    heading = format!("{title}: {e}");
                }
            }
            ui.put(
                title_rect,
                egui::Label::new(egui::RichText::new(heading).strong()).truncate(),
            );
            match self.mode {
                Mode::Grid => self.grid_pane(ui, pane, slot, body, range),
                Mode::Mesh => self.mesh_pane(ui, pane, slot, body),
            }
        }
    }

    fn grid_pane(&mut self, ui: &mut egui::Ui, pane: u64, slot: Option<usize>, body: egui::Rect, range: (f64, f64)) {
        let field = match slot {
            None => Some(self.data_field.clone()),
            Some(s) => self.results[s].as_ref().and_then(|r| r.field.clone()),
        };
        let shown = field.unwrap_or_else(|| self.data_field.clone());
        let rect = render_grid::pane_rect(body, &shown);
        self.pane_rects.push((pane, rect));
        let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
        if slot.is_none() || self.results[slot.unwrap_or(0)].is_some() {
            render_grid::paint_field(
                ui,
                rect,
                pane,
                &shown,
                range,
                self.isolines,
                self.gpu_panes,
                &mut self.cpu_textures,
            );
        } else {
            ui.painter().rect_filled(rect, 4.0, ui.visuals().faint_bg_color);
        }
        if self.grid_task != GridTask::Interpolation {
            return;
        }
        let (rows, cols) = (self.grid.rows() as f32, self.grid.cols() as f32);
        let to_screen = |row: usize, col: usize| {
            egui::pos2(
                rect.min.x + (col as f32 + 0.5) / cols * rect.width(),
                rect.min.y + (row as f32 + 0.5) / rows * rect.height(),
            )
        };
        let to_node = |p: egui::Pos2| {
            (
                ((p.y - rect.min.y) / rect.height() * rows - 0.5) as f64,
                ((p.x - rect.min.x) / rect.width() * cols - 0.5) as f64,
            )
        };
        let hit = |app: &Self, p: egui::Pos2| {
            app.constraints
                .iter()
                .position(|c| to_screen(c.row, c.col).distance(p) < 9.0)
        };
        if response.drag_started() {
            if let Some(p) = response.interact_pointer_pos() {
                self.drag = hit(self, p);
                self.selected = self.drag.or(self.selected);
            }
        }
        if response.dragged() {
            if let (Some(i), Some(p)) = (self.drag, response.interact_pointer_pos()) {
                let (r, c) = to_node(p);
                if let Some((row, col)) = self.nearest_inside(r, c) {
                    if let Some(k) = self.constraints.get_mut(i) {
                        if (k.row, k.col) != (row, col) {
                            k.row = row;
                            k.col = col;
                            self.invalidate();
                        }
                    }
                }
            }
        }
        if response.drag_stopped() {
            self.drag = None;
        }
        if response.clicked() {
            if let Some(p) = response.interact_pointer_pos() {
                if let Some(i) = hit(self, p) {
                    self.selected = Some(i);
                } else {
                    let (r, c) = to_node(p);
                    if let Some((row, col)) = self.nearest_inside(r, c) {
                        let value = self.data_at(row, col);
                        self.constraints.push(Constraint { row, col, value });
                        self.selected = Some(self.constraints.len() - 1);
                        self.invalidate();
                    }
                }
            }
        }
        if response.secondary_clicked() {
            if let Some(i) = response.interact_pointer_pos().and_then(|p| hit(self, p)) {
                self.constraints.remove(i);
                self.selected = None;
                self.invalidate();
            }
        }
        let span = (range.1 - range.0).max(1e-12);
        for (i, c) in self.constraints.iter().enumerate() {
            let rgb = glatt::io::mesh::viridis((c.value - range.0) / span);
            let col = egui::Color32::from_rgb((rgb[0] * 255.0) as u8, (rgb[1] * 255.0) as u8, (rgb[2] * 255.0) as u8);
            let p = to_screen(c.row, c.col);
            let stroke = if self.selected == Some(i) {
                egui::Color32::RED
            } else {
                egui::Color32::WHITE
            };
            ui.painter().circle(p, 6.0, col, egui::Stroke::new(2.0, stroke));
        }
    }

    fn mesh_pane(&mut self, ui: &mut egui::Ui, pane: u64, slot: Option<usize>, body: egui::Rect) {
        let response = ui.allocate_rect(body, egui::Sense::click_and_drag());
        self.pane_rects.push((pane, body));
        if response.dragged() {
            self.camera.drag(response.drag_delta());
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.camera.zoom(scroll);
            }
        }
        let picture = match slot {
            None => self.mesh_data_picture.clone(),
            Some(s) => self.results[s].as_ref().and_then(|r| r.picture.clone()),
        };
        match picture {
            Some(p) => render_mesh::paint_mesh(ui, body, pane, &p, &self.camera, self.gpu_panes),
            None => {
                ui.painter().rect_filled(body, 4.0, ui.visuals().faint_bg_color);
                if self.mesh.is_none() {
                    ui.put(body, egui::Label::new("choose a sample mesh or open a file"));
                }
            }
        }
    }
}

fn fallback_grid() -> GridDomain {
    // a tiny full square; only used if the built-in shapes fail to build
    match GridDomain::from_fn(16, 16, 1.0 / 15.0, |_, _| true) {
        Ok(g) => g,
        Err(e) => panic!("a full 16x16 grid is always valid: {e}"),
    }
}

impl eframe::App for DemoApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        for r in self.worker.poll() {
            self.receive(r);
        }
        while let Ok(n) = self.notices.1.try_recv() {
            match n {
                Notice::Info(m) => self.set_info(m),
                Notice::Error(m) => self.set_error(m),
            }
        }
        self.handle_dropped_files(&ctx);
        egui::Panel::left("controls").default_size(330.0).show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| self.controls(ui));
        });
        egui::CentralPanel::default_margins().show(ui, |ui| self.panes(ui));
        self.submit_solves();
        if !self.is_idle() {
            ctx.request_repaint_after(std::time::Duration::from_millis(50));
        }
    }
}
