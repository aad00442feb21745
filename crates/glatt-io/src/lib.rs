//! glatt's file formats: PNG images as masked grids, Matrix Market matrices, text values, and
//! triangle meshes (OBJ, OFF, glTF / GLB).
//!
//! Every reader returns a typed error naming the file (and line) instead of panicking on bad
//! input.

pub mod error;
pub mod image;
pub mod mesh;
pub mod mtx;
pub mod values;

pub use error::IoError;
pub use image::{read_png, write_png, GridImage};
pub use mtx::{read_mtx, write_mtx};
pub use values::{read_fixed, read_values, write_values};
