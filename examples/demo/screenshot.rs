//! `--screenshot FILE`: renders the default scene headless (egui_kittest's wgpu renderer, no
//! window or display needed: lavapipe works) after its solves complete, and writes a PNG.

use crate::app::DemoApp;
use eframe::egui;
use egui_kittest::Harness;
use std::path::Path;
use std::time::{Duration, Instant};

/// The default screenshot size.
pub const DEFAULT_SIZE: [u32; 2] = [1600, 900];

/// A harness running the demo app with a wgpu renderer of `size` pixels.
pub fn harness(size: [u32; 2]) -> Harness<'static, DemoApp> {
    Harness::builder()
        .with_size(egui::vec2(size[0] as f32, size[1] as f32))
        .with_pixels_per_point(1.0)
        .with_max_steps(1000)
        .wgpu()
        .build_eframe(|cc| DemoApp::new(cc))
}

/// Steps the harness until the app's solves are all in (or `timeout` passes).
pub fn wait_until_idle(harness: &mut Harness<'_, DemoApp>, timeout: Duration) -> Result<(), String> {
    let start = Instant::now();
    loop {
        harness.step();
        if harness.state().is_idle() {
            // a few more frames so that the results are laid out and uploaded
            harness.run_steps(3);
            return Ok(());
        }
        if start.elapsed() > timeout {
            return Err(format!("solves did not finish within {} s", timeout.as_secs()));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Renders the default scene (disk with holes, noisy data, hessian beside laplacian) and writes
/// it to `path` as an RGBA PNG of `size` pixels.
pub fn write_screenshot(path: &Path, size: [u32; 2]) -> Result<(), String> {
    if size[0] < 1280 || size[1] < 720 {
        return Err(format!("screenshot size {}x{} is below 1280x720", size[0], size[1]));
    }
    let mut harness = harness(size);
    wait_until_idle(&mut harness, Duration::from_secs(300))?;
    let image = harness.render()?;
    let (w, h) = (image.width() as usize, image.height() as usize);
    glatt::io::image::write_rgba_png(path, w, h, image.as_raw()).map_err(|e| e.to_string())
}
