#![no_main]
//! Fuzzes the OBJ parser and everything downstream of it.

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    common::exercise(glatt_io::mesh::parse_obj(data, "fuzz.obj"));
});
