//! CPU twin of shaders/calibrate.wgsl: the same per-pixel least-squares fit, with the same f32
//! operations in the same order, pixels in parallel.

use rayon::prelude::*;

use super::params::{CalibrateParams, RawFit};

// The reason codes the twin writes, named as in shaders/calibrate.wgsl (tests/shaders.rs
// compares them with the kernel's and with `CAL_REASONS`, `XYZ_REASONS`).
/// Reason: a valid fit.
pub const VALID: u32 = 0;
/// Reason: the reference plane did not decode the pixel.
pub const REF_INVALID: u32 = 1;
/// Reason: fewer valid planes than the fit needs.
pub const TOO_FEW_PLANES: u32 = 2;
/// Reason: a singular system.
pub const SINGULAR: u32 = 3;
/// Reason: a non-finite d, S or residual.
pub const NON_FINITE: u32 = 4;
/// Exploding-vector reason: fewer than 2 planes with a known XYZ.
pub const XYZ_TOO_FEW: u32 = 1;

fn height(p: &CalibrateParams, k: u32) -> f32 {
    p.heights[(k / 4) as usize][(k % 4) as usize]
}

/// One pixel: `codes(k)` is plane k's code, `xy(k)` its known (X, Y). Returns (fit, ev, info)
/// as the shader writes them.
pub fn fit_pixel(
    params: &CalibrateParams,
    codes: impl Fn(u32) -> f32,
    xy: impl Fn(u32) -> (f32, f32),
) -> ([f32; 4], [f32; 4], u32) {
    let code_ref = codes(params.ref_plane);
    let mut reason = VALID;
    let mut used = 0u32;
    let (mut d, mut s, mut residual) = (f32::NAN, f32::NAN, f32::NAN);
    if !code_ref.is_finite() {
        reason = REF_INVALID;
    } else {
        let (mut aa, mut ab, mut bb_full, mut ar) = (0f32, 0f32, 0f32, 0f32);
        for k in 0..params.planes {
            let c = codes(k);
            if k == params.ref_plane || !c.is_finite() {
                continue;
            }
            let h = height(params, k);
            let l = c - code_ref;
            aa += h * h;
            ab += h * (-l);
            bb_full += l * l;
            ar += h * (-h * l);
            used += 1;
        }
        if used < params.min_planes {
            reason = TOO_FEW_PLANES;
        } else {
            let mu = ab / aa;
            let (mut bb, mut br) = (0f32, 0f32);
            for k in 0..params.planes {
                let c = codes(k);
                if k == params.ref_plane || !c.is_finite() {
                    continue;
                }
                let h = height(params, k);
                let l = c - code_ref;
                let bp = -l - mu * h;
                bb += bp * bp;
                br += bp * (-h * l);
            }
            // NaN-safe: a NaN comparison is singular, as in the shader's `!(bb > ...)`.
            if bb.partial_cmp(&(params.singular_ratio * bb_full))
                != Some(std::cmp::Ordering::Greater)
            {
                reason = SINGULAR;
            } else {
                s = br / bb;
                d = ar / aa - mu * s;
                let mut se = 0f32;
                for k in 0..params.planes {
                    let c = codes(k);
                    if k == params.ref_plane || !c.is_finite() {
                        continue;
                    }
                    let l = c - code_ref;
                    let e = l * s / (d + l) - height(params, k);
                    se += e * e;
                }
                residual = (se / used as f32).sqrt();
                if !(d.is_finite() && s.is_finite() && residual.is_finite()) {
                    reason = NON_FINITE;
                }
            }
        }
    }
    if reason != VALID {
        (d, s, residual) = (f32::NAN, f32::NAN, f32::NAN);
    }

    let mut ev = [f32::NAN; 4];
    let mut xyz_reason = XYZ_TOO_FEW;
    let mut xyz_used = 0u32;
    if params.has_xyz == 1 {
        let (mut sh, mut sx, mut sy) = (0f32, 0f32, 0f32);
        for k in 0..params.planes {
            let (x, y) = xy(k);
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            sh += height(params, k);
            sx += x;
            sy += y;
            xyz_used += 1;
        }
        if xyz_used >= 2 {
            let m = xyz_used as f32;
            let (hm, xm, ym) = (sh / m, sx / m, sy / m);
            let (mut shh, mut shx, mut shy) = (0f32, 0f32, 0f32);
            for k in 0..params.planes {
                let (x, y) = xy(k);
                if !(x.is_finite() && y.is_finite()) {
                    continue;
                }
                let dh = height(params, k) - hm;
                shh += dh * dh;
                shx += dh * (x - xm);
                shy += dh * (y - ym);
            }
            if shh > 0.0 {
                let (vx, vy) = (shx / shh, shy / shh);
                ev = [xm - vx * hm, ym - vy * hm, vx, vy];
                xyz_reason = VALID;
            }
        }
    }
    (
        [d, s, code_ref, residual],
        ev,
        reason | (used << 8) | (xyz_reason << 16) | (xyz_used << 24),
    )
}

/// Fits every pixel: `codes[k]` is plane k's code map, `xy[k]` its X, Y interleaved.
pub fn fit(
    pixels: usize,
    heights_mm: &[f32],
    ref_plane: usize,
    codes: &[&[f32]],
    xy: Option<&[&[f32]]>,
) -> RawFit {
    let mut params = CalibrateParams::new(heights_mm, ref_plane, xy.is_some());
    params.band_pixels = pixels as u32;
    let out: Vec<([f32; 4], [f32; 4], u32)> = (0..pixels)
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            fit_pixel(
                &params,
                |k| codes[k as usize][i],
                |k| match xy {
                    Some(xy) => (xy[k as usize][2 * i], xy[k as usize][2 * i + 1]),
                    None => (f32::NAN, f32::NAN),
                },
            )
        })
        .collect();
    let mut raw = RawFit {
        fit: Vec::with_capacity(pixels),
        ev: Vec::with_capacity(pixels),
        info: Vec::with_capacity(pixels),
    };
    for (f, e, i) in out {
        raw.fit.push(f);
        raw.ev.push(e);
        raw.info.push(i);
    }
    raw
}
