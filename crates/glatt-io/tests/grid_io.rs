//! PNG, Matrix Market and text-value round trips and bad input.

use glatt_core::{CsrMatrix, GridDomain};
use glatt_io::image::decode_png_bytes;
use glatt_io::mtx::parse_mtx;
use glatt_io::values::{parse_fixed, parse_values};
use glatt_io::{read_mtx, read_png, write_mtx, write_png, write_values, IoError};
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("glatt-io-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn encode(width: u32, height: u32, color: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, width, height);
        e.set_color(color);
        e.set_depth(depth);
        let mut w = e.write_header().expect("header");
        w.write_image_data(data).expect("data");
    }
    out
}

#[test]
fn png_round_trip_keeps_mask_and_values_to_16_bits() {
    let g = GridDomain::from_fn(9, 7, 0.125, |x, y| (x - 0.4).hypot(y - 0.5) < 0.45).expect("disk");
    let values: Vec<f64> = (0..g.num_unknowns())
        .map(|k| (k as f64 * 0.37).sin() * 0.5 + 0.5)
        .collect();
    let path = tmp("round.png");
    write_png(&path, &g, &values).expect("writes");
    let img = read_png(&path).expect("reads");
    assert_eq!((img.rows, img.cols), (9, 7));
    assert_eq!(img.mask, g.mask());
    let back = img.data();
    assert_eq!(back.len(), values.len());
    for (a, b) in back.iter().zip(&values) {
        assert!((a - b).abs() <= 0.5 / 65535.0 + 1e-12, "{a} vs {b}");
    }
    let d = img.domain(None).expect("domain");
    assert!(
        (d.spacing() - 1.0 / 8.0).abs() < 1e-15,
        "default spacing 1/(max(rows, cols) - 1)"
    );
}

#[test]
fn png_colour_uses_rec709_luminance_and_alpha_mask() {
    // 2x1 RGBA 8-bit: pure red opaque, pure green transparent.
    let bytes = encode(
        2,
        1,
        png::ColorType::Rgba,
        png::BitDepth::Eight,
        &[255, 0, 0, 255, 0, 255, 0, 0],
    );
    let img = decode_png_bytes(&bytes, Path::new("mem.png")).expect("decodes");
    assert_eq!(img.mask, vec![true, false]);
    assert!((img.luminance[0] - 0.2126).abs() < 1e-12);
    assert!((img.luminance[1] - 0.7152).abs() < 1e-12);
    // Grey without alpha: every pixel is in the domain, value / 255.
    let bytes = encode(3, 1, png::ColorType::Grayscale, png::BitDepth::Eight, &[0, 51, 255]);
    let img = decode_png_bytes(&bytes, Path::new("mem.png")).expect("decodes");
    assert_eq!(img.mask, vec![true; 3]);
    assert_eq!(img.data(), vec![0.0, 0.2, 1.0]);
    // 16-bit grey: value / 65535.
    let bytes = encode(1, 1, png::ColorType::Grayscale, png::BitDepth::Sixteen, &[0x80, 0x00]);
    let img = decode_png_bytes(&bytes, Path::new("mem.png")).expect("decodes");
    assert!((img.luminance[0] - 32768.0 / 65535.0).abs() < 1e-15);
}

#[test]
fn garbage_and_truncated_png_are_errors() {
    let e = decode_png_bytes(b"not a png at all", Path::new("bad.png")).unwrap_err();
    assert!(matches!(e, IoError::Png { .. }), "{e}");
    assert!(e.to_string().starts_with("bad.png: "));
    let bytes = encode(4, 4, png::ColorType::Grayscale, png::BitDepth::Eight, &[7; 16]);
    let e = decode_png_bytes(&bytes[..bytes.len() / 2], Path::new("cut.png")).unwrap_err();
    assert!(matches!(e, IoError::Png { .. }), "{e}");
    let e = read_png(Path::new("/nonexistent/x.png")).unwrap_err();
    assert!(matches!(e, IoError::Io { .. }), "{e}");
}

#[test]
fn matrix_market_round_trips_exactly() {
    let a = CsrMatrix::from_triplets(3, 4, &[(0, 0, 1.0 / 3.0), (2, 3, -2.5e-17), (1, 1, 7.0), (0, 3, 1e300)])
        .expect("valid");
    let path = tmp("a.mtx");
    write_mtx(&path, &a).expect("writes");
    let text = std::fs::read_to_string(&path).expect("reads");
    assert!(text.starts_with("%%MatrixMarket matrix coordinate real general\n"));
    let b = read_mtx(&path).expect("parses");
    assert_eq!(a, b);
    // The fixture format parses.
    let fixture = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/grid24x20.fd_hessian.mtx");
    let h = read_mtx(&fixture).expect("fixture");
    assert_eq!((h.nrows(), h.ncols(), h.nnz()), (405, 231, 1350));
}

#[test]
fn malformed_matrix_market_is_an_error_with_a_line() {
    let p = Path::new("m.mtx");
    for (text, line) in [
        ("", 1),
        ("%%MatrixMarket matrix array real general\n2 2\n", 1),
        ("%%MatrixMarket matrix coordinate real general\n2 2 1\n3 1 1.0\n", 3),
        ("%%MatrixMarket matrix coordinate real general\n2 2 1\n1 1 abc\n", 3),
        ("%%MatrixMarket matrix coordinate real general\n2 x 1\n", 2),
    ] {
        match parse_mtx(text, p) {
            Err(IoError::Parse { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
            other => panic!("{text:?}: {other:?}"),
        }
    }
    let e = parse_mtx("%%MatrixMarket matrix coordinate real general\n2 2 2\n1 1 1.0\n", p).unwrap_err();
    assert!(matches!(e, IoError::Invalid { .. }), "{e}");
}

#[test]
fn values_and_fixed_files() {
    let p = Path::new("v.txt");
    assert_eq!(
        parse_values("1\n# comment\n\n-2.5e-3\n", p).expect("parses"),
        vec![1.0, -2.5e-3]
    );
    assert!(matches!(parse_values("1\nx\n", p), Err(IoError::Parse { line: 2, .. })));
    assert!(matches!(parse_values("1 2\n", p), Err(IoError::Parse { line: 1, .. })));
    assert!(matches!(parse_values("nan\n", p), Err(IoError::Parse { line: 1, .. })));
    assert_eq!(
        parse_fixed("3 0.5\n10 -1\n", p).expect("parses"),
        vec![(3, 0.5), (10, -1.0)]
    );
    assert!(matches!(
        parse_fixed("-1 0.5\n", p),
        Err(IoError::Parse { line: 1, .. })
    ));
    assert!(matches!(parse_fixed("3\n", p), Err(IoError::Parse { line: 1, .. })));
    assert!(matches!(parse_fixed("# nothing\n", p), Err(IoError::Invalid { .. })));
    let path = tmp("values.txt");
    let v = vec![0.1, 1.0 / 3.0, -1e-300, 12345.678];
    write_values(&path, &v).expect("writes");
    assert_eq!(glatt_io::read_values(&path).expect("reads"), v);
}

/// CRC-32 of PNG chunks (reflected polynomial 0xEDB88320).
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0xEDB8_8320 } else { c >> 1 };
        }
    }
    !c
}

#[test]
fn a_header_claiming_a_huge_image_is_refused_before_allocating() {
    // A 4x4 PNG whose header is rewritten to claim 8192 x 8192 (2^26 pixels, a few KB of file
    // could carry that): refused with a message, not an allocation abort.
    let mut bytes = encode(4, 4, png::ColorType::Grayscale, png::BitDepth::Eight, &[7; 16]);
    // Signature (8), IHDR length (4), "IHDR" (4), width and height (4 + 4), ... CRC after 13 bytes.
    bytes[16..20].copy_from_slice(&8192u32.to_be_bytes());
    bytes[20..24].copy_from_slice(&8192u32.to_be_bytes());
    let crc = crc32(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    let e = decode_png_bytes(&bytes, Path::new("bomb.png")).unwrap_err();
    assert!(e.to_string().contains("too large"), "{e}");
    const { assert!(8192 * 8192 > glatt_io::image::MAX_IMAGE_PIXELS) };
}
