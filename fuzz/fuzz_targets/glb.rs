#![no_main]
//! Fuzzes the glTF / GLB reader (no file system access: `base` is `None`) and everything
//! downstream of it.

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    common::exercise(glatt_io::mesh::parse_gltf(data, "fuzz.glb", None));
});
