//! The glatt demo: smoothing and interpolation with the Hessian and Laplacian energies on masked
//! grids and triangle meshes (Stein, Grinspun, Wardetzky, Jacobson 2018).
//!
//! `cargo run --release --example demo` opens a window; `-- --screenshot FILE [--size WxH]`
//! renders the default scene headless and writes a PNG.

mod app;
mod cli;
mod render_grid;
mod render_mesh;
mod scene;
mod screenshot;
mod solver;

use std::process::ExitCode;

fn main() -> ExitCode {
    let args = match cli::parse_args(std::env::args().skip(1)) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    if let Some(path) = args.screenshot {
        let size = args.size.unwrap_or(screenshot::DEFAULT_SIZE);
        return match screenshot::write_screenshot(&path, size) {
            Ok(()) => {
                println!("wrote {} ({}x{})", path.display(), size[0], size[1]);
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("screenshot failed: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let options = eframe::NativeOptions {
        renderer: eframe::Renderer::Wgpu,
        viewport: eframe::egui::ViewportBuilder::default()
            .with_title("glatt demo")
            .with_inner_size([1500.0, 860.0]),
        ..Default::default()
    };
    match eframe::run_native(
        "glatt demo",
        options,
        Box::new(|cc| Ok(Box::new(app::DemoApp::new(cc)))),
    ) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("could not open a window ({e}); without a display use --screenshot FILE.png");
            ExitCode::FAILURE
        }
    }
}
