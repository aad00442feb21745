//! Host side of the device refinement kernels of the f32 path (`refine_grid.wgsl`,
//! `refine_csr.wgsl`, `refine_update.wgsl`): the extended precision the outer residual runs in
//! (native f64, or emulated double-single where the adapter has no `SHADER_F64`), its 8-byte
//! encodings, and the f64 CPU twins of the kernels.
//!
//! A double-single value is an unevaluated pair of f32 `hi + lo` with `|lo| <= ulp(hi) / 2`: about
//! 48 significant bits, so `b - A x` keeps ~1e-14 relative accuracy where an f32 residual loses
//! everything below ~1e-7 of `|A| |x|`.

use crate::shaders::Real;
use glatt_core::LinearOperator;

/// Bytes of the per-right-hand-side coefficients `struct RhsCoef` (`c: dd`, `sb: f32`, `f: f32`).
pub const RHS_COEF_BYTES: usize = 16;

/// The arithmetic of the outer residual and of the iterate `x` on the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Extended {
    /// Native f64 (`SHADER_F64`).
    F64,
    /// Emulated double-single: pairs of f32.
    DoubleSingle,
}

impl Extended {
    /// The `real` to compose the refinement kernels with (`// #import dd` follows it).
    pub fn compose_as(self) -> Real {
        match self {
            Extended::F64 => Real::F64,
            Extended::DoubleSingle => Real::F32,
        }
    }

    /// Bytes of `v` in this encoding (8 per value).
    pub fn encode(self, v: &[f64]) -> Vec<u8> {
        let mut out = Vec::with_capacity(8 * v.len());
        for &x in v {
            match self {
                Extended::F64 => out.extend_from_slice(&x.to_le_bytes()),
                Extended::DoubleSingle => {
                    let [hi, lo] = ds_split(x);
                    out.extend_from_slice(&hi.to_le_bytes());
                    out.extend_from_slice(&lo.to_le_bytes());
                }
            }
        }
        out
    }

    /// Values of `bytes` (8 per value) as f64.
    pub fn decode(self, bytes: &[u8]) -> Vec<f64> {
        bytes
            .chunks_exact(8)
            .map(|c| match self {
                Extended::F64 => f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]),
                Extended::DoubleSingle => {
                    let hi = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                    let lo = f32::from_le_bytes([c[4], c[5], c[6], c[7]]);
                    f64::from(hi) + f64::from(lo)
                }
            })
            .collect()
    }

    /// The bytes of `struct RhsCoef { c, sb, f }`.
    pub fn rhs_coef(self, c: f64, sb: f32, f: f32) -> [u8; RHS_COEF_BYTES] {
        let mut out = [0u8; RHS_COEF_BYTES];
        out[..8].copy_from_slice(&self.encode(&[c]));
        out[8..12].copy_from_slice(&sb.to_le_bytes());
        out[12..].copy_from_slice(&f.to_le_bytes());
        out
    }
}

/// `x` as a double-single pair `[hi, lo]`: `hi` the nearest f32, `lo` the rounded remainder.
pub fn ds_split(x: f64) -> [f32; 2] {
    let hi = x as f32;
    let lo = if hi.is_finite() {
        (x - f64::from(hi)) as f32
    } else {
        0.0
    };
    [hi, lo]
}

/// CPU twin of `refine_grid.wgsl` / `refine_csr.wgsl`: `r = b - A x` in f64, with `A` the f64 CPU
/// operator (`GridOperator` for grids, the `CsrMatrix` for meshes).
pub fn residual(a: &dyn LinearOperator, x: &[f64], b: &[f64]) -> Vec<f64> {
    let mut r = vec![0.0; a.dim()];
    a.apply(x, &mut r);
    r.iter_mut().zip(b).for_each(|(ri, bi)| *ri = bi - *ri);
    r
}

/// CPU twin of `refine_update.wgsl` with `STEP = 1`: `x += c d`.
pub fn update(x: &mut [f64], c: f64, d: &[f64]) {
    x.iter_mut().zip(d).for_each(|(xi, di)| *xi += c * di);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn double_single_round_trip_keeps_48_bits() {
        for &x in &[1.0 / 3.0, -std::f64::consts::PI * 1e-7, 12345.678901234567, 0.0] {
            let e = Extended::DoubleSingle;
            let back = e.decode(&e.encode(&[x]))[0];
            assert!((back - x).abs() <= x.abs() * 2f64.powi(-47), "{x} {back}");
            assert_eq!(Extended::F64.decode(&Extended::F64.encode(&[x]))[0], x);
        }
        // f32 alone would not do.
        let x = 1.0 / 3.0;
        assert!((f64::from(x as f32) - x).abs() > x * 1e-9);
    }

    #[test]
    fn rhs_coef_layout() {
        let b = Extended::DoubleSingle.rhs_coef(0.1, 2.0, 3.0);
        assert_eq!(f32::from_le_bytes([b[8], b[9], b[10], b[11]]), 2.0);
        assert_eq!(f32::from_le_bytes([b[12], b[13], b[14], b[15]]), 3.0);
        let c = Extended::DoubleSingle.decode(&b[..8])[0];
        assert!((c - 0.1).abs() < 1e-15 && c != f64::from(0.1f32), "{c}");
    }
}
