//! Settling the stripe of `inconsistent` pixels from their neighbours.
//!
//! A line-shift axis gives each pixel its phase in the period exactly; the Gray code only says
//! which period. Where the Gray code and the phase disagree, or where the boundary rule
//! (docs/algorithms.md, "Stripe boundaries") cannot tell which edge a weak bit
//! belongs to, the kernel leaves the axis `inconsistent`: its stripe is the Gray code's, flagged
//! with [`UNSETTLED_STRIPE`], and its coordinate is that stripe's with the line-shift phase.
//! The pixel's candidates are that coordinate and the one a period below or above it (the
//! Gray stripe one off, as at a washed-out edge).
//!
//! The neighbours decide. The valid pixels (mask 0 from the kernel) of the `(2r + 1)²` window
//! about the pixel (`DecodeConfig::settle_radius_px`) are fitted by a plane in the camera
//! offsets, `c ≈ c₀ + a·dx + b·dy` (least squares), which predicts `c₀` at the pixel. The
//! candidate nearest to it is taken when it lies within `settle_tolerance_px` of it, the fit
//! rests on at least [`MIN_NEIGHBOURS`] pixels that span both directions, and the plane holds
//! them within [`MAX_RESIDUAL_PX`] RMS; where any of that fails, as at a depth edge or where
//! too few neighbours are valid, the pixel stays `inconsistent`. A pixel is made valid only when
//! every inconsistent axis settles; a mixed pixel is never left to settle (the kernel reports
//! it `mixed`). Decisions read only the kernel's output, so the result does not depend on the
//! order in which pixels are visited, and a settled pixel does not vouch for another.
//!
//! How many pixels it settles under spread light: docs/robustness.md, "Subsurface scattering".
//!
//! The pass runs on the host's CPU after either twin's kernel, over the whole output (a
//! window can reach across bands): one scan of the mask, a window fit for each inconsistent
//! pixel, and one byte a pixel for the decisions (counted in `Manifest::decode_peak_bytes`).

use rayon::prelude::*;

use crate::decode::params::{
    DecodeConfig, DecodeOutput, DecodeParams, INCONSISTENT, NO_SIGNAL, NO_STRIPE, OUT_OF_RANGE,
    SATURATED, UNSETTLED_STRIPE, VALID,
};

// The reasons set before any axis is decoded are the lowest codes (the scan below skips them).
const _: () = assert!(VALID < NO_SIGNAL && NO_SIGNAL < SATURATED && SATURATED < OUT_OF_RANGE);

/// Fewest valid neighbours a fit rests on.
pub const MIN_NEIGHBOURS: u32 = 8;

/// Largest RMS residual (projector px) of the neighbours about their plane: a smooth surface
/// decodes to within a few hundredths of a pixel, a depth edge or a wrong stripe inside the
/// window to a pixel or more.
pub const MAX_RESIDUAL_PX: f64 = 0.5;

/// Whether the kernel left `stripe` to be settled.
#[inline]
pub fn unsettled(stripe: u32) -> bool {
    stripe != NO_STRIPE && stripe & UNSETTLED_STRIPE != 0
}

/// The pass's decision at one pixel, one byte of a map the size of the camera: [`TOUCHED`]
/// where some axis is flagged, [`SETTLED`] where the pixel becomes valid, [`WAS_INCONSISTENT`]
/// where the kernel said so, and per axis slot `s` the move in periods plus one in bits
/// `2 + 2s ..= 3 + 2s`.
const TOUCHED: u8 = 1;
const SETTLED: u8 = 2;
const WAS_INCONSISTENT: u8 = 64;

fn move_of(d: u8, slot: usize) -> i64 {
    ((d >> (2 + 2 * slot)) & 3) as i64 - 1
}

/// The neighbours' plane at pixel `(x, y)` of axis map `coord`, as the offset of its
/// prediction from `coord[i]`; `None` where the fit fails one of the module's conditions.
fn predict(out: &DecodeOutput, coord: &[f32], x: usize, y: usize, r: usize) -> Option<f64> {
    let (w, h) = (out.width as usize, out.height as usize);
    let c0 = coord[y * w + x] as f64;
    // Sums over the valid neighbours of 1, dx, dy, dx², dy², dx·dy, v, dx·v, dy·v, v².
    let mut s = [0f64; 10];
    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
        let dy = yy as f64 - y as f64;
        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
            let j = yy * w + xx;
            if out.mask[j] != VALID as u8 || !coord[j].is_finite() {
                continue;
            }
            let dx = xx as f64 - x as f64;
            let v = coord[j] as f64 - c0;
            s[0] += 1.0;
            s[1] += dx;
            s[2] += dy;
            s[3] += dx * dx;
            s[4] += dy * dy;
            s[5] += dx * dy;
            s[6] += v;
            s[7] += dx * v;
            s[8] += dy * v;
            s[9] += v * v;
        }
    }
    if s[0] < MIN_NEIGHBOURS as f64 {
        return None;
    }
    // Normal equations [n sx sy; sx sxx sxy; sy sxy syy] (c0, a, b) = (sv, sxv, syv), by
    // Cramer's rule. The entries are integers, so a plane the offsets determine has det ≥ 1.
    let m = [[s[0], s[1], s[2]], [s[1], s[3], s[5]], [s[2], s[5], s[4]]];
    let rhs = [s[6], s[7], s[8]];
    let det3 = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let det = det3(&m);
    if det < 0.5 {
        return None;
    }
    let mut beta = [0f64; 3];
    for (k, b) in beta.iter_mut().enumerate() {
        let mut mk = m;
        for row in 0..3 {
            mk[row][k] = rhs[row];
        }
        *b = det3(&mk) / det;
    }
    // Residual sum of squares of the least-squares plane: Σv² − βᵀ Xᵀv.
    let ss = (s[9] - beta[0] * rhs[0] - beta[1] * rhs[1] - beta[2] * rhs[2]).max(0.0);
    if ss / s[0] > MAX_RESIDUAL_PX * MAX_RESIDUAL_PX {
        return None;
    }
    Some(beta[0])
}

/// Settles the `inconsistent` pixels of `out` (the kernel's output for the whole camera, on
/// either device) and clears every flag it left; returns the pixels made valid, also added to
/// `out.settled_pixels`. With `config.settle_radius_px == 0` no pixel is settled, and the
/// flagged axes of every masked pixel are cleared to NaN.
pub fn settle(out: &mut DecodeOutput, params: &DecodeParams, config: &DecodeConfig) -> u64 {
    let (w, h) = (out.width as usize, out.height as usize);
    let r = config.settle_radius_px as usize;
    let tol = config.settle_tolerance_px as f64;
    // Per axis slot: the stripe unit (projector px) and the stripe count.
    let axes: Vec<(f64, u32)> = out
        .axes
        .iter()
        .map(|m| {
            let ax = &params.axis[m.axis.index()];
            (ax.unit_px as f64, ax.stripes)
        })
        .collect();
    // One byte a pixel (module docs: at most W·H bytes besides the maps), rows in parallel,
    // reading only the kernel's output.
    let mut decisions = vec![0u8; w * h];
    let view = &*out;
    let touched: usize = decisions
        .par_chunks_mut(w.max(1))
        .enumerate()
        .map(|(y, row)| {
            let mut touched = 0;
            for (x, d) in row.iter_mut().enumerate() {
                let i = y * w + x;
                let mask = view.mask[i];
                // Flags sit only where an axis was decoded and inconsistent: never on a pixel
                // that is valid or was masked before the axes (no signal, saturated).
                if mask <= SATURATED as u8 {
                    continue;
                }
                let mut flagged = [false; 2];
                for (slot, m) in view.axes.iter().enumerate() {
                    flagged[slot] = unsettled(m.stripe[i]);
                }
                if !flagged.iter().any(|&f| f) {
                    continue;
                }
                let inconsistent = mask == INCONSISTENT as u8;
                let mut settles = inconsistent && r > 0;
                let mut code = TOUCHED | if inconsistent { WAS_INCONSISTENT } else { 0 };
                for (slot, m) in view.axes.iter().enumerate() {
                    code |= 1 << (2 + 2 * slot); // no move
                    if !settles || !flagged[slot] {
                        continue;
                    }
                    let (unit, stripes) = axes[slot];
                    let gray = (m.stripe[i] & !UNSETTLED_STRIPE) as i64;
                    let best = predict(view, &m.coord_px, x, y, r).and_then(|p| {
                        (-1i64..=1)
                            .filter(|j| (0..stripes as i64).contains(&(gray + j)))
                            .map(|j| (j, (j as f64 * unit - p).abs()))
                            .min_by(|a, b| a.1.total_cmp(&b.1))
                            .filter(|&(_, e)| e <= tol)
                    });
                    match best {
                        Some((j, _)) => {
                            code &= !(3 << (2 + 2 * slot));
                            code |= ((j + 1) as u8) << (2 + 2 * slot);
                        }
                        None => settles = false,
                    }
                }
                *d = code | if settles { SETTLED } else { 0 };
                touched += 1;
            }
            touched
        })
        .sum();
    if touched == 0 {
        return 0;
    }
    const CHUNK: usize = 1 << 16;
    let settled: u64 = out
        .mask
        .par_chunks_mut(CHUNK)
        .zip(decisions.par_chunks(CHUNK))
        .map(|(mask, dec)| {
            let mut n = 0;
            for (m, &d) in mask.iter_mut().zip(dec) {
                if d & SETTLED != 0 {
                    *m = VALID as u8;
                    n += 1;
                }
            }
            n
        })
        .sum();
    for (slot, m) in out.axes.iter_mut().enumerate() {
        let unit = axes[slot].0 as f32;
        m.coord_px
            .par_chunks_mut(CHUNK)
            .zip(m.sigma_px.par_chunks_mut(CHUNK))
            .zip(m.stripe.par_chunks_mut(CHUNK))
            .zip(decisions.par_chunks(CHUNK))
            .for_each(|(((coord, sigma), stripe), dec)| {
                for k in 0..dec.len() {
                    let d = dec[k];
                    if d & TOUCHED == 0 {
                        continue;
                    }
                    let flagged = unsettled(stripe[k]);
                    if flagged {
                        stripe[k] &= !UNSETTLED_STRIPE;
                    }
                    if d & SETTLED != 0 {
                        if flagged {
                            let j = move_of(d, slot);
                            coord[k] += j as f32 * unit;
                            stripe[k] = (stripe[k] as i64 + j) as u32;
                        }
                    } else if flagged || d & WAS_INCONSISTENT != 0 {
                        coord[k] = f32::NAN;
                        sigma[k] = f32::NAN;
                    }
                }
            });
    }
    out.settled_pixels += settled;
    settled
}
