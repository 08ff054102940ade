//! Settling the stripe of `inconsistent` pixels from their neighbours.
//!
//! A line-shift axis gives each pixel its phase in the period exactly; the Gray code only says
//! which period. Where the Gray code and the phase disagree, or where the boundary rule
//! (module docs of [`crate::decode`], "Stripe boundaries") cannot tell which edge a weak bit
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
//! (Measured in `tests/robustness.rs`, `subsurface_scattering`: with 60 % of the light spread
//! over σ = 2 mm the kernel leaves about a quarter of an 8-px GCLS plane `inconsistent`, the
//! Gray stripe one off at the stripe edges; docs/robustness.md has the table.)
//!
//! The pass runs on the host's CPU after either twin's kernel, over the whole output (a
//! window can reach across bands): one scan of the mask, and a window fit for each
//! inconsistent pixel.

use rayon::prelude::*;

use super::params::{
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

/// What the pass does at one pixel whose stripe the kernel flagged.
struct Decision {
    pixel: usize,
    /// Per axis slot: the number of periods to move the flagged coordinate by.
    moves: [i32; 2],
    settled: bool,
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
    let axes: Vec<(usize, f64, u32)> = out
        .axes
        .iter()
        .map(|m| {
            let ax = &params.axis[m.axis.index()];
            (m.axis.index(), ax.unit_px as f64, ax.stripes)
        })
        .collect();
    let view = &*out;
    let decisions: Vec<Decision> = (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            let axes = &axes;
            (0..w).filter_map(move |x| {
                let i = y * w + x;
                let mask = view.mask[i];
                // Flags sit only where an axis was decoded and inconsistent: never on a pixel
                // that is valid or was masked before the axes (no signal, saturated).
                if mask <= SATURATED as u8 {
                    return None;
                }
                let mut flagged = [false; 2];
                for (slot, m) in view.axes.iter().enumerate() {
                    flagged[slot] = unsettled(m.stripe[i]);
                }
                if !flagged.iter().any(|&f| f) {
                    return None;
                }
                let mut d = Decision {
                    pixel: i,
                    moves: [0; 2],
                    settled: mask == INCONSISTENT as u8 && r > 0,
                };
                for (slot, m) in view.axes.iter().enumerate() {
                    if !d.settled || !flagged[slot] {
                        continue;
                    }
                    let (_, unit, stripes) = axes[slot];
                    let gray = (m.stripe[i] & !UNSETTLED_STRIPE) as i64;
                    let best = predict(view, &m.coord_px, x, y, r).and_then(|p| {
                        (-1i64..=1)
                            .filter(|j| (0..stripes as i64).contains(&(gray + j)))
                            .map(|j| (j, (j as f64 * unit - p).abs()))
                            .min_by(|a, b| a.1.total_cmp(&b.1))
                            .filter(|&(_, e)| e <= tol)
                    });
                    match best {
                        Some((j, _)) => d.moves[slot] = j as i32,
                        None => d.settled = false,
                    }
                }
                Some(d)
            })
        })
        .collect();
    let mut settled = 0u64;
    for d in &decisions {
        let i = d.pixel;
        let inconsistent = out.mask[i] == INCONSISTENT as u8;
        if d.settled {
            out.mask[i] = VALID as u8;
            settled += 1;
        }
        for (slot, m) in out.axes.iter_mut().enumerate() {
            let flagged = unsettled(m.stripe[i]);
            if flagged {
                m.stripe[i] &= !UNSETTLED_STRIPE;
            }
            if d.settled {
                if flagged {
                    let unit = axes[slot].1 as f32;
                    m.coord_px[i] += d.moves[slot] as f32 * unit;
                    m.stripe[i] = (m.stripe[i] as i64 + d.moves[slot] as i64) as u32;
                }
            } else if flagged || inconsistent {
                m.coord_px[i] = f32::NAN;
                m.sigma_px[i] = f32::NAN;
            }
        }
    }
    out.settled_pixels += settled;
    settled
}
