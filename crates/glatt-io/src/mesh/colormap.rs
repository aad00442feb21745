//! Colours for results on meshes: the perceptual colour map viridis (van der Walt and Smith,
//! matplotlib) and dark isolines at regular value steps.

/// Viridis at `t` in `[0, 1]` (clamped), as sRGB components in `[0, 1]`.
///
/// A degree-6 polynomial fit of matplotlib's table (maximum error about 0.01 per channel).
pub fn viridis(t: f64) -> [f64; 3] {
    const C: [[f64; 3]; 7] = [
        [
            0.277_727_327_223_417_7,
            0.005_407_344_544_966_578,
            0.334_099_805_335_306_1,
        ],
        [0.105_093_043_108_577_4, 1.404_613_529_898_575, 1.384_590_162_594_685],
        [
            -0.330_861_828_725_556_3,
            0.214_847_559_468_213,
            0.095_095_163_028_236_59,
        ],
        [-4.634_230_498_983_486, -5.799_100_973_351_585, -19.332_440_956_279_87],
        [6.228_269_936_347_081, 14.179_933_366_805_09, 56.690_552_600_681_05],
        [4.776_384_997_670_288, -13.745_145_377_746_01, -65.353_032_633_372_34],
        [-5.435_455_855_934_631, 4.645_852_612_178_535, 26.312_435_249_583_2],
    ];
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let mut out = [0.0; 3];
    for (ch, o) in out.iter_mut().enumerate() {
        let mut acc = C[6][ch];
        for k in (0..6).rev() {
            acc = C[k][ch] + t * acc;
        }
        *o = acc.clamp(0.0, 1.0);
    }
    out
}

/// sRGB component to linear light (glTF `COLOR_0` is linear).
pub fn srgb_to_linear(c: f64) -> f64 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Per-vertex darkening factors in `[1 - strength, 1]` that draw isolines at the `levels`.
///
/// A vertex is darkened when one of its edges crosses a level, the more the closer the level
/// lies to it along that edge: with `t = |u_v - c| / |u_v - u_w|` the fraction of the edge `vw`
/// from `v` to the crossing of level `c`, the factor is `1 - strength (1 - t)` for the closest
/// crossing. Lines are thus about one ring wide whatever the gradient, and interpolated vertex
/// colours draw them through the triangles. Non-finite values are never darkened.
pub fn isoline_darkening(values: &[f64], faces: &[[usize; 3]], levels: &[f64], strength: f64) -> Vec<f64> {
    let mut closest = vec![f64::INFINITY; values.len()];
    let mut sorted: Vec<f64> = levels.iter().copied().filter(|c| c.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    let mut visit = |v: usize, w: usize| {
        let (a, b) = (values[v], values[w]);
        if !(a.is_finite() && b.is_finite()) || a == b {
            return;
        }
        let (lo, hi) = if a < b { (a, b) } else { (b, a) };
        // Levels in [lo, hi]: the one closest to a.
        let start = sorted.partition_point(|&c| c < lo);
        let end = sorted.partition_point(|&c| c <= hi);
        for &c in &sorted[start..end] {
            let t = (a - c).abs() / (hi - lo);
            if t < closest[v] {
                closest[v] = t;
            }
        }
    };
    for f in faces {
        if f.iter().any(|&i| i >= values.len()) {
            continue;
        }
        for (a, b) in [(0usize, 1usize), (1, 2), (2, 0)] {
            visit(f[a], f[b]);
            visit(f[b], f[a]);
        }
    }
    closest
        .iter()
        .map(|&t| {
            if t.is_finite() {
                1.0 - strength * (1.0 - t.min(1.0))
            } else {
                1.0
            }
        })
        .collect()
}

/// Linear-light vertex colours for `values`: viridis over `[lo, hi]` (the finite range of the
/// values when `range` is `None`) with `isolines - 1` dark isolines at equal steps in between
/// (none when `isolines < 2`). Non-finite values are mid grey.
pub fn value_colors(
    values: &[f64],
    faces: &[[usize; 3]],
    range: Option<(f64, f64)>,
    isolines: usize,
    strength: f64,
) -> Vec<[f32; 3]> {
    let (lo, hi) = range.unwrap_or_else(|| {
        values
            .iter()
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)))
    });
    let span = if hi > lo { hi - lo } else { 1.0 };
    let levels: Vec<f64> = if isolines >= 2 && hi > lo {
        (1..isolines).map(|k| lo + span * k as f64 / isolines as f64).collect()
    } else {
        Vec::new()
    };
    let dark = isoline_darkening(values, faces, &levels, strength);
    values
        .iter()
        .zip(&dark)
        .map(|(&v, &d)| {
            if !v.is_finite() {
                let g = srgb_to_linear(0.5) as f32;
                return [g, g, g];
            }
            let c = viridis((v - lo) / span);
            [
                (srgb_to_linear(c[0]) * d) as f32,
                (srgb_to_linear(c[1]) * d) as f32,
                (srgb_to_linear(c[2]) * d) as f32,
            ]
        })
        .collect()
}
