//! CPU twin of shaders/measure.wgsl: h = L·S/(d + L), XYZ = X0 + h·V, pixels in parallel.

use rayon::prelude::*;

// The mask reasons the twin writes, named as in shaders/measure.wgsl (tests/shaders.rs compares
// them with the kernel's and with `MEASURE_REASONS`).
/// Reason: a valid measurement.
pub const VALID: u32 = 0;
/// Reason: the decode did not give the pixel a code.
pub const DECODE_INVALID: u32 = 1;
/// Reason: the calibration is invalid at the pixel.
pub const CALIB_INVALID: u32 = 2;
/// Reason: a non-finite height or point.
pub const NON_FINITE: u32 = 3;

/// One pixel, as the shader computes it: (X, Y, h, reason bits).
pub fn measure_pixel(code: f32, cal: [f32; 4], ev: Option<[f32; 4]>) -> [f32; 4] {
    let mut reason = VALID;
    let (mut h, mut x, mut y) = (f32::NAN, f32::NAN, f32::NAN);
    if !code.is_finite() {
        reason = DECODE_INVALID;
    } else if cal[3] != 1.0 {
        reason = CALIB_INVALID;
    } else {
        let l = code - cal[2];
        h = l * cal[1] / (cal[0] + l);
        if !h.is_finite() {
            reason = NON_FINITE;
            h = f32::NAN;
        } else if let Some(e) = ev {
            x = e[0] + h * e[2];
            y = e[1] + h * e[3];
        }
    }
    [x, y, h, f32::from_bits(reason)]
}

/// Measures every pixel (see `crate::measure::gpu::measure`).
pub fn measure(code: &[f32], calib: &[[f32; 4]], ev: Option<&[[f32; 4]]>) -> Vec<[f32; 4]> {
    (0..code.len())
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| measure_pixel(code[i], calib[i], ev.map(|e| e[i])))
        .collect()
}
