//! Helpers shared by the facade's session tests.

#![allow(dead_code)]

use glatt::prelude::*;

/// `|a - b| / |b|` in the 2-norm.
pub fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

/// Whether `GLATT_REQUIRE_GPU` asks for the GPU tests to run (set to anything but `0` or empty,
/// the rule of glatt-gpu's tests too).
pub fn gpu_required() -> bool {
    std::env::var("GLATT_REQUIRE_GPU").is_ok_and(|v| !v.is_empty() && v != "0")
}

/// A session on `backend` that has a GPU (with `SHADER_F64` when `need_f64`), or `None` with a
/// note when there is none; with `GLATT_REQUIRE_GPU` set (as `scripts/test` does) a missing GPU
/// fails the test instead.
pub fn gpu_session(backend: Backend, need_f64: bool) -> Option<Session> {
    let what = if need_f64 {
        "a GPU adapter with SHADER_F64"
    } else {
        "a GPU adapter"
    };
    match Session::new(backend) {
        Ok(s) if s.gpu().is_some_and(|g| g.has_f64() || !need_f64) => Some(s),
        Ok(_) | Err(_) if !gpu_required() => {
            eprintln!("skipping: no {what}");
            None
        }
        Ok(_) => panic!("GPU required: no {what} ({backend:?})"),
        Err(e) => panic!("GPU required: {e}"),
    }
}
