//! PNG images as masked grids: alpha is the mask, luminance the data (conventions.md).
//!
//! Reading: a pixel is in the domain when its alpha is positive (no alpha channel: every pixel);
//! its luminance, scaled to `[0, 1]` (8-bit value / 255, 16-bit / 65535; Rec. 709 weights
//! `0.2126 R + 0.7152 G + 0.0722 B` for colour images), is the data. Image row 0 is grid row 0.
//! Writing: 16-bit grey + alpha, the value clamped to `[0, 1]`, alpha 0 outside the domain.

use crate::error::IoError;
use glatt_core::GridDomain;
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::Path;

/// A decoded PNG: its size, the mask (alpha > 0) and the luminance of every pixel, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GridImage {
    /// Image height = grid rows.
    pub rows: usize,
    /// Image width = grid columns.
    pub cols: usize,
    /// `alpha > 0` per pixel (all true without an alpha channel).
    pub mask: Vec<bool>,
    /// Luminance in `[0, 1]` per pixel.
    pub luminance: Vec<f64>,
}

impl GridImage {
    /// The grid domain of the mask with spacing `h` (default `1 / (max(rows, cols) - 1)`).
    pub fn domain(&self, spacing: Option<f64>) -> glatt_core::Result<GridDomain> {
        let h = spacing.unwrap_or_else(|| GridDomain::default_spacing(self.rows, self.cols));
        GridDomain::new(self.rows, self.cols, h, self.mask.clone())
    }

    /// The luminance at the domain nodes, in unknown (row-major) order: the default data.
    pub fn data(&self) -> Vec<f64> {
        self.mask
            .iter()
            .zip(&self.luminance)
            .filter(|(m, _)| **m)
            .map(|(_, l)| *l)
            .collect()
    }
}

/// Reads a PNG file as a [`GridImage`].
pub fn read_png(path: &Path) -> Result<GridImage, IoError> {
    let file = File::open(path).map_err(|e| IoError::io(path, e))?;
    decode_png(BufReader::new(file), path)
}

/// Decodes PNG bytes (for example from a drag and drop) as a [`GridImage`]; `path` names them in
/// messages.
pub fn decode_png_bytes(bytes: &[u8], path: &Path) -> Result<GridImage, IoError> {
    decode_png(std::io::Cursor::new(bytes), path)
}

fn decode_png<R: std::io::BufRead + std::io::Seek>(reader: R, path: &Path) -> Result<GridImage, IoError> {
    let png_err = |e: png::DecodingError| IoError::Png {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut decoder = png::Decoder::new(reader);
    // Palette -> RGB(A), low bit depths -> 8 bit, tRNS -> alpha; 16-bit stays 16-bit.
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(png_err)?;
    let size = reader.output_buffer_size();
    // Refuse absurd sizes before allocating (a corrupt header can claim gigapixels).
    let (width, height) = {
        let info = reader.info();
        (info.width as usize, info.height as usize)
    };
    if width == 0 || height == 0 {
        return Err(IoError::invalid(path, "image has no pixels"));
    }
    if width.saturating_mul(height) > MAX_IMAGE_PIXELS {
        return Err(IoError::invalid(
            path,
            format!(
                "image of {width}x{height} pixels is too large (at most {MAX_IMAGE_PIXELS} pixels: assembling a \
                 grid operator takes about 250 bytes per pixel, the solve more)"
            ),
        ));
    }
    let mut buf = vec![0u8; size];
    let frame = reader.next_frame(&mut buf).map_err(png_err)?;
    let (color, depth) = reader.output_color_type();
    let channels = color.samples();
    let sixteen = depth == png::BitDepth::Sixteen;
    let max = if sixteen { 65535.0 } else { 255.0 };
    let bytes_per_sample = if sixteen { 2 } else { 1 };
    let line = frame.line_size;
    let sample = |row: usize, col: usize, ch: usize| -> f64 {
        let i = row * line + (col * channels + ch) * bytes_per_sample;
        let v = if sixteen {
            u16::from_be_bytes([buf[i], buf[i + 1]]) as f64
        } else {
            buf[i] as f64
        };
        v / max
    };
    let (has_alpha, is_colour) = match color {
        png::ColorType::Grayscale => (false, false),
        png::ColorType::GrayscaleAlpha => (true, false),
        png::ColorType::Rgb => (false, true),
        png::ColorType::Rgba => (true, true),
        png::ColorType::Indexed => {
            return Err(IoError::invalid(path, "indexed colour was not expanded"));
        }
    };
    let mut mask = Vec::with_capacity(width * height);
    let mut luminance = Vec::with_capacity(width * height);
    for r in 0..height {
        for c in 0..width {
            let l = if is_colour {
                0.2126 * sample(r, c, 0) + 0.7152 * sample(r, c, 1) + 0.0722 * sample(r, c, 2)
            } else {
                sample(r, c, 0)
            };
            luminance.push(l);
            mask.push(!has_alpha || sample(r, c, channels - 1) > 0.0);
        }
    }
    Ok(GridImage {
        rows: height,
        cols: width,
        mask,
        luminance,
    })
}

/// Writes `values` (one per unknown of `domain`) as a 16-bit grey + alpha PNG: grey is the value
/// clamped to `[0, 1]`, alpha is opaque inside the domain and transparent outside.
pub fn write_png(path: &Path, domain: &GridDomain, values: &[f64]) -> Result<(), IoError> {
    if values.len() != domain.num_unknowns() {
        return Err(IoError::invalid(
            path,
            format!("{} values for {} domain pixels", values.len(), domain.num_unknowns()),
        ));
    }
    let raster = domain.to_raster(values, f64::NAN);
    let mut data = Vec::with_capacity(raster.len() * 4);
    for (v, inside) in raster.iter().zip(domain.mask()) {
        let g = if v.is_finite() {
            (v.clamp(0.0, 1.0) * 65535.0).round() as u16
        } else {
            0
        };
        let a: u16 = if *inside { 65535 } else { 0 };
        data.extend_from_slice(&g.to_be_bytes());
        data.extend_from_slice(&a.to_be_bytes());
    }
    let file = File::create(path).map_err(|e| IoError::io(path, e))?;
    let w = BufWriter::new(file);
    let mut encoder = png::Encoder::new(w, domain.cols() as u32, domain.rows() as u32);
    encoder.set_color(png::ColorType::GrayscaleAlpha);
    encoder.set_depth(png::BitDepth::Sixteen);
    let enc_err = |e: png::EncodingError| IoError::Png {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut writer = encoder.write_header().map_err(enc_err)?;
    writer.write_image_data(&data).map_err(enc_err)?;
    writer.finish().map_err(enc_err)?;
    Ok(())
}

/// The most pixels [`read_png`] accepts (2^25, e.g. 5792 x 5792): a few KB of PNG can claim a
/// gigapixel grid, whose operator assembly alone (about 250 bytes per node for `hessian`) would
/// exhaust memory and abort instead of failing with an error. 4096^2 fits; 2048^2, the largest
/// grid the benchmarks solve, takes 1.6 GB of multigrid hierarchy.
pub const MAX_IMAGE_PIXELS: usize = 1 << 25;

/// Writes an 8-bit RGBA PNG of `rows x cols` pixels (row-major `[r, g, b, a]`), for colour-mapped
/// pictures and screenshots.
pub fn write_rgba_png(path: &Path, cols: usize, rows: usize, rgba: &[u8]) -> Result<(), IoError> {
    if rgba.len() != rows * cols * 4 {
        return Err(IoError::invalid(path, "pixel buffer does not match the image size"));
    }
    let file = File::create(path).map_err(|e| IoError::io(path, e))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), cols as u32, rows as u32);
    encoder.set_color(png::ColorType::Rgba);
    encoder.set_depth(png::BitDepth::Eight);
    let enc_err = |e: png::EncodingError| IoError::Png {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut writer = encoder.write_header().map_err(enc_err)?;
    writer.write_image_data(rgba).map_err(enc_err)?;
    writer.finish().map_err(enc_err)?;
    Ok(())
}
