//! What the decoded displacements can mean: checks of a calibration's plane heights that do not
//! trust the fit they judge.
//!
//! Per pixel the model is `h = L·S/(d + L)`: S (mm) is the height at which the displacement L
//! diverges, where the camera ray meets the projector's focal plane, so the sensor side of the
//! planes. Heights are measured from the reference towards the sensor, so every plane lies below
//! S. Any two non-reference planes fit the model exactly, whatever their heights, but a wrong
//! height moves S: a plane entered at 900 mm that lies at 90 mm puts S below the reference
//! plane ([`sensor_finding`]). With three or more non-reference planes each plane's height is
//! also predicted from the others alone ([`leave_one_out_finding`]), which names the plane
//! whose height the others contradict. Neither bound is scaled by the fit under test.

use rayon::prelude::*;

use std::path::Path;

/// A calibration plane as the checks see it: its height (mm) and its stack (named in messages).
pub struct PlaneAt<'a> {
    /// The plane's height above the reference (mm).
    pub height_mm: f64,
    /// The plane's stack.
    pub stack: &'a Path,
}

/// The fit as the checks see it, per camera pixel: its reason (0 = fitted) and S (mm).
pub struct FitMaps<'a> {
    /// Why each pixel's fit failed (0: it did not).
    pub reason: &'a [u8],
    /// The fitted S (mm).
    pub s_mm: &'a [f32],
}

/// A calibration is refused when fewer than this many pixels get a valid fit.
pub const MIN_VALID_PIXELS: usize = 100;
/// A calibration is refused when fewer than this fraction of the pixels that decoded on the
/// reference and on at least two other planes (reasons valid, singular and non-finite) get a
/// valid fit.
pub const MIN_VALID_FRACTION: f64 = 0.5;
/// A pole S below the lowest plane is accepted as a near-orthographic rig only when it lies at
/// least this many times the planes' height span below it.
pub const ORTHOGRAPHIC_SPANS: f64 = 10.0;
/// Leave-one-out: a plane whose height the other planes predict (median over the pixels) more
/// than `max(LOO_FLOOR_MM, LOO_RELATIVE·|height_mm|)` away from its height_mm is named.
pub const LOO_FLOOR_MM: f64 = 1.0;
/// See [`LOO_FLOOR_MM`].
pub const LOO_RELATIVE: f64 = 0.05;
/// Pixels sampled by the geometry checks (evenly spread over the image).
const MAX_SAMPLES: usize = 40_000;
/// Fewer usable samples than this and a check says nothing.
const MIN_SAMPLES: usize = 100;

/// Refuses a fit with too few valid pixels ([`MIN_VALID_PIXELS`], [`MIN_VALID_FRACTION`]);
/// the message says how many pixels fitted and why the others did not.
pub fn valid_pixels_error(cal: &FitMaps) -> Option<String> {
    let mut counts = [0usize; 5];
    for &r in cal.reason {
        counts[(r as usize).min(4)] += 1;
    }
    let valid = counts[0];
    let attempted = counts[0] + counts[3] + counts[4];
    let enough = valid >= MIN_VALID_PIXELS && valid as f64 >= MIN_VALID_FRACTION * attempted as f64;
    if enough {
        return None;
    }
    Some(format!(
        "the fit is valid at {valid} of {} pixels ({} decoded on the reference and at least two \
         other planes; {} singular, {} non-finite, e.g. from a height_mm far beyond the scanned \
         volume); at least {MIN_VALID_PIXELS} pixels and {:.0} % of those decoded must fit",
        cal.reason.len(),
        attempted,
        counts[3],
        counts[4],
        100.0 * MIN_VALID_FRACTION
    ))
}

/// Least squares of `[h, −L]·[d, S]ᵀ = −h·L` in f64; `None` when singular.
fn fit2(planes: impl Iterator<Item = (f64, f64)> + Clone) -> Option<(f64, f64)> {
    let (mut hh, mut hl, mut ll, mut b1, mut b2) = (0f64, 0f64, 0f64, 0f64, 0f64);
    for (h, l) in planes {
        hh += h * h;
        hl += h * l;
        ll += l * l;
        b1 -= h * h * l;
        b2 += h * l * l;
    }
    // [hh, −hl; −hl, ll]·[d, S] = [b1, b2]
    let det = hh * ll - hl * hl;
    if !(det > 1e-12 * hh * ll) {
        return None;
    }
    let d = (b1 * ll + hl * b2) / det;
    let s = (hh * b2 + hl * b1) / det;
    (d.is_finite() && s.is_finite()).then_some((d, s))
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.len() < MIN_SAMPLES {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Why a pole at `1/q` mm (q = 1/S, 1/mm) cannot be the sensor side of planes at heights
/// `lo..=hi` mm; `None` when it can.
fn pole_problem(q: f64, lo: f64, hi: f64) -> Option<String> {
    let span = hi - lo;
    if q > 0.0 && 1.0 / q <= hi {
        Some(format!("at or below the highest plane ({hi} mm)"))
    } else if q < 0.0 && 1.0 / q >= lo - ORTHOGRAPHIC_SPANS * span {
        Some(format!(
            "below the reference (within {ORTHOGRAPHIC_SPANS}× the planes' {span} mm span of the lowest plane at {lo} mm)"
        ))
    } else {
        None
    }
}

fn sample_stride(n: usize) -> usize {
    n.div_ceil(MAX_SAMPLES).max(1)
}

fn plane_list(planes: &[PlaneAt]) -> String {
    planes
        .iter()
        .enumerate()
        .map(|(k, p)| format!("plane {} at {} mm", k + 1, p.height_mm))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The fitted pole S (median over the valid pixels) must lie beyond the highest plane, on the
/// sensor side (or, for a near-orthographic rig, far below the lowest one).
pub fn sensor_finding(planes: &[PlaneAt], cal: &FitMaps) -> Option<String> {
    let qs: Vec<f64> = (0..cal.reason.len())
        .step_by(sample_stride(cal.reason.len()))
        .filter(|&i| cal.reason[i] == 0 && cal.s_mm[i] != 0.0)
        .map(|i| 1.0 / cal.s_mm[i] as f64)
        .filter(|q| q.is_finite())
        .collect();
    let used = qs.len();
    let q = median(qs)?;
    let lo = planes
        .iter()
        .map(|p| p.height_mm)
        .fold(f64::INFINITY, f64::min);
    let hi = planes
        .iter()
        .map(|p| p.height_mm)
        .fold(f64::NEG_INFINITY, f64::max);
    let problem = pole_problem(q, lo, hi)?;
    Some(format!(
        "the heights do not fit the displacements: with {} the fit puts the sensor (S, the height where the displacement diverges; median over {used} pixels) at {:.1} mm, {problem}, but every plane lies between the reference and the sensor; a wrong height_mm?",
        plane_list(planes),
        1.0 / q
    ))
}

/// With at least three non-reference planes: each plane's height predicted from the other
/// planes alone (per pixel, median over the pixels decoded on every plane). Names the plane
/// the others contradict most, preferring one whose leave-one-out fit puts the sensor beyond
/// the planes.
pub fn leave_one_out_finding(
    planes: &[PlaneAt],
    codes: &[Vec<f32>],
    ref_plane: usize,
) -> Option<String> {
    let others: Vec<usize> = (0..planes.len()).filter(|&k| k != ref_plane).collect();
    if others.len() < 3 {
        return None;
    }
    let n = codes[ref_plane].len();
    let heights: Vec<f64> = planes.iter().map(|p| p.height_mm).collect();
    // Per pixel and left-out plane: (predicted height, 1/S of the others' fit).
    let per_pixel: Vec<Vec<Option<(f64, f64)>>> = (0..n)
        .into_par_iter()
        .step_by(sample_stride(n))
        .filter_map(|i| {
            let r = codes[ref_plane][i] as f64;
            let ls: Vec<f64> = others.iter().map(|&k| codes[k][i] as f64 - r).collect();
            if !r.is_finite() || ls.iter().any(|l| !l.is_finite()) {
                return None;
            }
            Some(
                (0..others.len())
                    .map(|j| {
                        let rest = (0..others.len())
                            .filter(move |&m| m != j)
                            .map(|m| (heights[others[m]], ls[m]));
                        let (d, s) = fit2(rest)?;
                        let pred = ls[j] * s / (d + ls[j]);
                        (pred.is_finite() && s != 0.0).then(|| (pred, 1.0 / s))
                    })
                    .collect(),
            )
        })
        .collect();
    let mut worst: Option<(bool, f64, String)> = None;
    for (j, &k) in others.iter().enumerate() {
        let vals: Vec<(f64, f64)> = per_pixel.iter().filter_map(|p| p[j]).collect();
        let used = vals.len();
        let (Some(pred), Some(q)) = (
            median(vals.iter().map(|v| v.0).collect()),
            median(vals.iter().map(|v| v.1).collect()),
        ) else {
            continue;
        };
        let h = heights[k];
        let err = (pred - h).abs();
        let tol = LOO_FLOOR_MM.max(LOO_RELATIVE * h.abs());
        if err <= tol {
            continue;
        }
        let rest = heights
            .iter()
            .enumerate()
            .filter(|&(m, _)| m != k)
            .map(|(_, &x)| x)
            .chain([pred]);
        let lo = rest.clone().fold(f64::INFINITY, f64::min);
        let hi = rest.fold(f64::NEG_INFINITY, f64::max);
        let plausible = pole_problem(q, lo, hi).is_none();
        let better = match &worst {
            None => true,
            Some((p, e, _)) => (plausible, err) > (*p, *e),
        };
        if better {
            let msg = format!(
                "plane {} ({}) at height_mm {h} does not fit the other planes: their fit puts it at {pred:.2} mm (median over {used} pixels; at most {tol:.2} mm off is accepted)",
                k + 1,
                planes[k].stack.display(),
            );
            worst = Some((plausible, err, msg));
        }
    }
    worst.map(|w| w.2)
}

/// The geometry findings of [`super::sanity_checks`]: the leave-one-out prediction first (it
/// names the plane), then the pole S of the fit.
pub fn geometry_findings(
    planes: &[PlaneAt],
    codes: &[Vec<f32>],
    cal: &FitMaps,
    ref_plane: usize,
) -> Vec<String> {
    leave_one_out_finding(planes, codes, ref_plane)
        .into_iter()
        .chain(sensor_finding(planes, cal))
        .collect()
}

/// The height change per displacement at one pixel from the plane heights and codes alone, not
/// from a fit: the smallest |Δh/ΔL| between planes adjacent in height (mm per projector px), with the
/// reference at (0, 0). `planes` holds (h, L) of the planes decoded at the pixel.
pub fn secant_slope(planes: &mut [(f64, f64)]) -> f64 {
    planes.sort_by(|a, b| a.0.total_cmp(&b.0));
    planes
        .windows(2)
        .map(|w| ((w[1].0 - w[0].0) / (w[1].1 - w[0].1)).abs())
        .filter(|s| s.is_finite())
        .fold(f64::INFINITY, f64::min)
}
