#![no_main]
//! Fuzzes the OFF parser and everything downstream of it.

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    common::exercise(glatt_io::mesh::parse_off(data, "fuzz.off"));
});
