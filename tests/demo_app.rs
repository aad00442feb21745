//! egui_kittest tests of the demo (examples/demo): drive the app by its labels and check its
//! state and solve results; small GPU snapshots of the grid and mesh panes; the `--screenshot`
//! path.

#![allow(dead_code)]

#[path = "../examples/demo/app.rs"]
mod app;
#[path = "../examples/demo/cli.rs"]
mod cli;
#[path = "../examples/demo/render_grid.rs"]
mod render_grid;
#[path = "../examples/demo/render_mesh.rs"]
mod render_mesh;
#[path = "../examples/demo/scene.rs"]
mod scene;
#[path = "../examples/demo/screenshot.rs"]
mod screenshot;
#[path = "../examples/demo/solver.rs"]
mod solver;

use app::{DemoApp, GridTask, MeshTask, Mode};
use eframe::egui;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use glatt::{Discretization, Energy};
use std::time::Duration;

/// A harness without a wgpu renderer (CPU panes): the logic tests.
fn cpu_harness() -> Harness<'static, DemoApp> {
    let mut h = Harness::builder()
        .with_size(egui::vec2(1500.0, 1000.0))
        .with_max_steps(1000)
        .build_eframe(|cc| DemoApp::new(cc));
    // a coarser grid keeps the tests fast
    h.state_mut().resolution = 64;
    h.state_mut().rebuild_grid();
    h
}

fn settle(h: &mut Harness<'_, DemoApp>) {
    screenshot::wait_until_idle(h, Duration::from_secs(120)).expect("solves finish");
}

/// Sum of squared differences between horizontally / vertically adjacent inside nodes.
fn roughness(grid: &glatt::GridDomain, u: &[f64]) -> f64 {
    let mut s = 0.0;
    for (k, &(r, c)) in grid.nodes().iter().enumerate() {
        for (dr, dc) in [(0, 1), (1, 0)] {
            if let Some(j) = grid.unknown(r as isize + dr, c as isize + dc) {
                s += (u[k] - u[j]).powi(2);
            }
        }
    }
    s
}

#[test]
fn demo_default_scene_solves_hessian_beside_laplacian() {
    let mut h = cpu_harness();
    settle(&mut h);
    let app = h.state();
    assert_eq!(app.mode, Mode::Grid);
    assert_eq!(app.energies(), vec![Energy::Hessian, Energy::Laplacian]);
    let n = app.grid.num_unknowns();
    let data_roughness = roughness(&app.grid, &app.grid_data);
    let mut results = Vec::new();
    for slot in 0..2 {
        let r = app.results[slot].as_ref().expect("both panes solved");
        assert_eq!(r.stats.backend, "cpu");
        assert_eq!(r.stats.unknowns, n);
        assert!(
            r.stats.relative_residual < 1e-8,
            "residual {}",
            r.stats.relative_residual
        );
        assert_eq!(r.values[0].len(), n);
        assert!(
            roughness(&app.grid, &r.values[0]) < 0.2 * data_roughness,
            "smoothing removes noise"
        );
        results.push(r.values[0].clone());
    }
    // the energies differ (mostly near the boundary)
    let diff = results[0]
        .iter()
        .zip(&results[1])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        diff > 1e-3,
        "hessian and laplacian results differ, max |difference| {diff}"
    );
    // the stats panel shows the backend
    h.get_by_label("Solver statistics");
    assert!(!h.query_all_by_label("cpu").collect::<Vec<_>>().is_empty());
    // and, under it, why `auto` left its first choice, when it did
    let why = "auto: the device AMG did not converge; solved by the direct solver instead";
    assert!(h.query_by_label_contains(why).is_none());
    if let Some(r) = h.state_mut().results[0].as_mut() {
        r.stats.fallback = Some(why.into());
    }
    h.run_steps(1);
    h.get_by_label(&format!("hessian: {why}"));
}

#[test]
fn demo_energy_radio_and_alpha_slider_resolve() {
    let mut h = cpu_harness();
    settle(&mut h);
    let before = h.state().results[0].as_ref().expect("solved").values[0].clone();

    h.get_by_label("laplacian-natural").click();
    h.run_steps(2);
    assert_eq!(h.state().energy, Energy::LaplacianNatural);
    settle(&mut h);
    let natural = h.state().results[0].as_ref().expect("solved");
    assert_eq!(natural.energy, Energy::LaplacianNatural);
    assert!(natural.values[0].iter().zip(&before).any(|(a, b)| (a - b).abs() > 1e-4));
    let misfit = |u: &[f64], f: &[f64]| u.iter().zip(f).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
    let data = h.state().grid_data.clone();
    let natural_values = natural.values[0].clone();
    let misfit_small_alpha = misfit(&natural.values[0], &data);

    h.get_by_role_and_label(egui::accesskit::Role::Slider, "alpha")
        .set_value_accesskit(0.05);
    h.run_steps(2);
    let alpha = h.state().alpha;
    assert!((alpha - 0.05).abs() < 1e-3 * 0.05 + 1e-9, "alpha {alpha}");
    settle(&mut h);
    let smoother = h.state().results[0].as_ref().expect("solved");
    assert_eq!(smoother.energy, Energy::LaplacianNatural);
    // Tikhonov: the distance to the data grows with the smoothing weight
    let misfit_large_alpha = misfit(&smoother.values[0], &data);
    assert!(
        misfit_large_alpha > misfit_small_alpha,
        "{misfit_large_alpha} vs {misfit_small_alpha}"
    );
    let change = smoother.values[0]
        .iter()
        .zip(&natural_values)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(change > 1e-3, "the result changed with alpha ({change})");

    h.get_by_label("no comparison").click();
    h.run_steps(2);
    settle(&mut h);
    assert_eq!(h.state().energies(), vec![Energy::LaplacianNatural]);
    assert!(h.state().results[1].is_none());
}

#[test]
fn demo_interpolation_click_adds_a_constraint() {
    let mut h = cpu_harness();
    h.get_by_label("interpolation").click();
    h.run_steps(2);
    assert_eq!(h.state().grid_task, GridTask::Interpolation);
    settle(&mut h);
    let check = |app: &DemoApp| {
        for slot in 0..2 {
            let r = app.results[slot].as_ref().expect("interpolated");
            for c in &app.constraints {
                let k = app.grid.unknown(c.row as isize, c.col as isize).expect("inside");
                assert!((r.values[0][k] - c.value).abs() < 1e-8, "constraint met");
            }
        }
    };
    check(h.state());
    let count = h.state().constraints.len();
    // click an inside node of the hessian pane that has no point yet
    let (row, col) = h.state().grid.nodes()[h.state().grid.num_unknowns() / 2 + 7];
    let pos = h.state().node_screen_pos(1, row, col).expect("pane drawn");
    h.hover_at(pos);
    h.run_steps(1);
    h.drag_at(pos);
    h.run_steps(1);
    h.drop_at(pos);
    h.run_steps(2);
    assert_eq!(h.state().constraints.len(), count + 1);
    let added = h.state().constraints[count];
    assert!((added.row as isize - row as isize).abs() <= 1 && (added.col as isize - col as isize).abs() <= 1);
    settle(&mut h);
    check(h.state());
}

#[test]
fn demo_mesh_mode_samples_fairing_and_export() {
    let mut h = cpu_harness();
    h.get_by_label("Mesh").click();
    h.run_steps(2);
    assert_eq!(h.state().mode, Mode::Mesh);
    settle(&mut h);
    let n = h.state().mesh.as_ref().expect("a sample is loaded").mesh.num_vertices();
    assert_eq!(n, 502, "the knight is the default sample");
    let r = h.state().results[0].as_ref().expect("solved on the mesh");
    assert_eq!(r.stats.unknowns, n);
    assert!(r.stats.relative_residual < 1e-8);

    h.get_by_label("snail").click();
    h.run_steps(2);
    settle(&mut h);
    let asset = h.state().mesh.clone().expect("snail");
    assert_eq!(asset.mesh.num_vertices(), 871);

    h.get_by_label("fairing").click();
    h.run_steps(2);
    assert_eq!(h.state().mesh_task, MeshTask::Fairing);
    settle(&mut h);
    let app = h.state();
    let noisy = app.mesh_data.clone();
    assert_eq!(noisy.len(), 3);
    for slot in 0..2 {
        let r = app.results[slot].as_ref().expect("faired");
        assert_eq!(r.values.len(), 3, "three right-hand sides");
        // Fairing lowers the pane's energy of the coordinate functions well below the noisy
        // vertices' (smoothing minimises alpha u^T Q u + (1 - alpha) |u - f|_M^2).
        let q = asset.mesh.energy_matrix(r.energy).expect("energy");
        let energy = |x: &[Vec<f64>]| -> f64 {
            x.iter()
                .map(|v| v.iter().zip(q.mul_vec(v)).map(|(a, b)| a * b).sum::<f64>())
                .sum()
        };
        let (before, after) = (energy(&noisy), energy(&r.values));
        assert!(
            after.is_finite() && after < 0.5 * before,
            "{}: energy {before:e} -> {after:e}",
            r.energy
        );
    }
    let dir = std::env::temp_dir().join(format!("glatt-demo-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let out = dir.join("faired.glb");
    app.export_glb(&out).expect("export");
    let bytes = std::fs::read(&out).expect("written");
    assert_eq!(&bytes[..4], b"glTF");
    let back = glatt::io::mesh::load_mesh(&out).expect("readable");
    assert_eq!(back.positions.len(), 871);
}

#[test]
fn demo_bad_files_show_a_message() {
    let mut h = cpu_harness();
    h.state_mut()
        .open_path(std::path::Path::new("/nonexistent/missing.obj"));
    h.run_steps(1);
    assert!(h.state().message_is_error);
    let msg = h.state().message.clone().unwrap_or_default();
    assert!(msg.contains("missing.obj"), "{msg}");
    h.get_by_label(msg.as_str());

    h.state_mut().load_png_bytes("broken.png", b"not a png");
    assert!(h.state().message_is_error);
    assert!(h.state().message.as_deref().unwrap_or_default().contains("broken.png"));

    let mesh = scene::load_mesh_bytes("bad.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n");
    assert!(mesh.is_err());
    assert_eq!(h.state().mode, Mode::Grid, "nothing changed");
}

#[test]
fn demo_png_image_becomes_the_domain() {
    let mut h = cpu_harness();
    // a 24x20 RGBA image: transparent border, a gradient inside
    let (w, hgt) = (24usize, 20usize);
    let mut rgba = Vec::new();
    for r in 0..hgt {
        for c in 0..w {
            let inside = (2..hgt - 2).contains(&r) && (2..w - 2).contains(&c);
            let l = (c * 10) as u8;
            rgba.extend([l, l, l, if inside { 255 } else { 0 }]);
        }
    }
    let dir = std::env::temp_dir().join(format!("glatt-demo-png-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("domain.png");
    glatt::io::image::write_rgba_png(&path, w, hgt, &rgba).expect("png");
    h.state_mut().open_path(&path);
    h.run_steps(2);
    settle(&mut h);
    let app = h.state();
    assert_eq!(app.shape, scene::Shape::Image);
    assert_eq!((app.grid.rows(), app.grid.cols()), (hgt, w));
    assert_eq!(app.grid.num_unknowns(), (hgt - 4) * (w - 4));
    assert!(app.results[0].is_some());
}

/// A wgpu harness that shows one pane drawn by the app's paint callbacks.
fn pane_harness(draw: impl FnMut(&mut egui::Ui) + 'static, size: [f32; 2]) -> Harness<'static> {
    let rs = egui_kittest::wgpu::create_render_state(
        egui_kittest::wgpu::default_wgpu_setup(),
        eframe::egui_wgpu::RendererOptions::PREDICTABLE,
    );
    render_grid::GridResources::register(&rs);
    render_mesh::MeshResources::register(&rs);
    Harness::builder()
        .with_size(egui::vec2(size[0], size[1]))
        .with_pixels_per_point(1.0)
        .renderer(egui_kittest::wgpu::WgpuTestRenderer::from_render_state(rs))
        .build_ui(draw)
}

#[test]
fn demo_snapshot_grid_pane_gpu_colormap() {
    let grid = scene::Shape::DiskWithHoles.domain(48).expect("grid");
    let data = scene::grid_data(&grid, 0.0, 1);
    let field = render_grid::Field::new(&grid, &data);
    let range = field.range().expect("range");
    let mut h = pane_harness(
        move |ui| {
            let rect = egui::Rect::from_min_size(egui::pos2(8.0, 8.0), egui::vec2(176.0, 176.0));
            let mut cache = Default::default();
            render_grid::paint_field(ui, rect, 0, &field, range, 8, true, &mut cache);
        },
        [192.0, 192.0],
    );
    let image = h.render().expect("render");
    // the centre is inside the disk (coloured), a corner outside (background)
    let centre = image.get_pixel(96, 30).0;
    let corner = image.get_pixel(10, 10).0;
    assert_ne!(centre, corner);
    h.snapshot("demo_grid_pane");
}

#[test]
fn demo_snapshot_mesh_pane_gpu_surface() {
    let asset = scene::load_mesh_file(&scene::assets_dir().join("decimated-knight.off")).expect("knight");
    let values = scene::mesh_scalar_data(&asset.mesh, 0.0, 1);
    let picture = render_mesh::MeshPicture::new(
        asset.mesh.positions(),
        asset.mesh.faces(),
        &asset.mesh.boundary_edges(),
        Some(&values),
    );
    let (c, r) = scene::bounds(asset.mesh.positions());
    let camera = render_mesh::OrbitCamera::frame(c, r, false);
    let mut h = pane_harness(
        move |ui| {
            let rect = egui::Rect::from_min_size(egui::pos2(0.0, 0.0), egui::vec2(192.0, 192.0));
            render_mesh::paint_mesh(ui, rect, 0, &picture, &camera, true);
        },
        [192.0, 192.0],
    );
    let image = h.render().expect("render");
    let bg = image.get_pixel(2, 2).0;
    let covered = image.pixels().filter(|p| p.0 != bg).count();
    assert!(
        covered > 192 * 192 / 20,
        "the surface covers part of the pane ({covered} pixels)"
    );
    h.snapshot("demo_mesh_pane");
}

#[test]
fn demo_screenshot_flag_writes_png() {
    assert_eq!(
        main_args(&["--screenshot", "x.png", "--size", "1280x720"]),
        Ok((Some("x.png".into()), Some([1280, 720])))
    );
    let dir = std::env::temp_dir().join(format!("glatt-demo-shot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("shot.png");
    screenshot::write_screenshot(&path, [1280, 720]).expect("screenshot");
    let img = glatt::io::read_png(&path).expect("png readable");
    assert_eq!((img.cols, img.rows), (1280, 720));
    // the picture is not blank: many distinct luminances (colour map, text)
    let mut levels: Vec<u64> = img.luminance.iter().map(|l| (l * 255.0).round() as u64).collect();
    levels.sort_unstable();
    levels.dedup();
    assert!(levels.len() > 50, "{} distinct grey levels", levels.len());
    assert!(
        screenshot::write_screenshot(&path, [640, 480]).is_err(),
        "below 1280x720 is refused"
    );
}

fn main_args(args: &[&str]) -> Result<(Option<std::path::PathBuf>, Option<[u32; 2]>), String> {
    cli::parse_args(args.iter().map(|s| s.to_string())).map(|a| (a.screenshot, a.size))
}

#[test]
fn demo_gpu_backend_solves_on_a_gpu_adapter() {
    let mut h = screenshot::harness([1280, 720]);
    h.state_mut().resolution = 32;
    h.state_mut().rebuild_grid();
    h.get_by_label("gpu (multigrid)").click();
    h.run_steps(2);
    settle(&mut h);
    let app = h.state();
    let r = app.results[0]
        .as_ref()
        .unwrap_or_else(|| panic!("no GPU result: {:?} / {:?}", app.slot_errors, app.message));
    assert_eq!(r.stats.backend, "gpu");
    assert!(r.stats.adapter.is_some(), "the stats name the adapter");
    assert!(
        r.stats.relative_residual < 1e-6,
        "residual {}",
        r.stats.relative_residual
    );
}

/// A file dropped on the window, as the native integration delivers it.
#[derive(Debug)]
struct Dropped(std::path::PathBuf);

impl egui::DroppedFile for Dropped {
    fn path(&self) -> &std::path::Path {
        &self.0
    }
    fn bytes(&self) -> Result<Vec<u8>, String> {
        std::fs::read(&self.0).map_err(|e| e.to_string())
    }
}

#[test]
fn demo_drag_and_drop_loads_meshes_and_reports_bad_files() {
    let mut h = cpu_harness();
    h.get_by_label("Mesh").click();
    h.run_steps(2);
    settle(&mut h);
    let face = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/meshes/face.obj");
    let expected = glatt::io::mesh::read_trimesh(&face).expect("face.obj").0.num_vertices();
    h.input_mut().dropped_files.push(std::sync::Arc::new(Dropped(face)));
    h.run_steps(2);
    settle(&mut h);
    let asset = h.state().mesh.clone().expect("dropped mesh loaded");
    assert_eq!(asset.mesh.num_vertices(), expected);
    assert!(!h.state().message_is_error, "{:?}", h.state().message);
    // A broken file dropped on the window: a message, the previous mesh kept, no panic.
    let bad = std::env::temp_dir().join(format!("glatt-demo-bad-{}.off", std::process::id()));
    std::fs::write(&bad, "OFF\n3 1 0\n0 0 0\n1 0 0\n").expect("write");
    h.input_mut().dropped_files.push(std::sync::Arc::new(Dropped(bad)));
    h.run_steps(2);
    assert!(h.state().message_is_error);
    assert_eq!(h.state().mesh.as_ref().expect("kept").mesh.num_vertices(), expected);
}
