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
    // Before any thread and GPU instance: two lavapipe worker threads per core where
    // LP_NUM_THREADS is unset (`glatt::gpu::configure_software_threads`).
    glatt::gpu::configure_software_threads();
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
        wgpu_options: shared_device_configuration(),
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

/// eframe's wgpu device, created with the adapter's own limits and (where present) `SHADER_F64`
/// and subgroups, so that glatt's solver kernels (which bind more storage buffers than wgpu's
/// default limits allow) can run on the very device that draws the UI.
fn shared_device_configuration() -> eframe::egui_wgpu::WgpuConfiguration {
    use eframe::egui_wgpu::{wgpu, WgpuConfiguration, WgpuSetup, WgpuSetupCreateNew};
    let mut setup = WgpuSetupCreateNew::without_display_handle();
    setup.device_descriptor = std::sync::Arc::new(|adapter: &wgpu::Adapter| {
        let mut features = wgpu::Features::empty();
        for f in [wgpu::Features::SHADER_F64, wgpu::Features::SUBGROUP] {
            if adapter.features().contains(f) {
                features |= f;
            }
        }
        let limits = adapter.limits();
        wgpu::DeviceDescriptor {
            label: Some("glatt demo device (UI and solver)"),
            required_features: features,
            required_limits: limits,
            ..Default::default()
        }
    });
    WgpuConfiguration {
        wgpu_setup: WgpuSetup::CreateNew(setup),
        ..Default::default()
    }
}
