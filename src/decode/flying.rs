//! Flying pixels by the neighbourhood jump test.
//!
//! A camera pixel on a depth edge sees two surfaces, and a line-shift axis decodes it to a
//! coordinate between theirs: a point in mid-air. The kernel's harmonic test
//! ([`DecodeConfig::mixed_max_chi2`], module docs of [`crate::decode`], "Mixed pixels") catches
//! a mix whose harmonics disagree; an even mix of two lines a short way apart keeps a line
//! profile of one line and passes it. The neighbours still show it: across the pixel the
//! coordinate jumps, and the pixel lies on neither side.
//!
//! Along each row and each column the valid pixels two and one away on each side are
//! extrapolated linearly to the pixel, `l = 2 c₋₁ − c₋₂` and `r = 2 c₊₁ − c₊₂` (projector px).
//! On a smooth surface the two agree to the noise; across a depth edge they differ by the
//! jump. The pixel is masked `mixed` (reason 7) where, in either direction, `|l − r|` exceeds
//! [`DecodeConfig::edge_jump_px`] and the pixel's own coordinate lies more than a quarter of
//! that from both `l` and `r`. Where the decode is noisy both thresholds grow with it:
//! `|l − r|` must also exceed [`JUMP_SIGMAS`] times its σ, and each distance [`OFF_SIDE_SIGMAS`]
//! times its own, from the pixels' σ maps scaled by the noise the map itself shows
//! ([`noise_scale`]: the decode's σ rests on an assumed camera noise, which a real camera may
//! exceed). A pixel on one side of the edge, with the
//! coordinate of its own surface, lies on its side's extrapolation and is kept. Pixels without
//! two valid neighbours on each side in a direction are not judged in it.
//!
//! Only line-shift axes are tested: a pure Gray axis steps by its unit from stripe to stripe.
//! The pass runs on the host after the settling pass ([`super::settle`]), for either device;
//! its decisions read only that pass's output, so they do not depend on the order of the
//! pixels, one byte a pixel besides the maps.

use rayon::prelude::*;

use super::params::{DecodeConfig, DecodeOutput, DecodeParams, MIXED, VALID};

/// The fraction of [`DecodeConfig::edge_jump_px`] by which a flying pixel lies off both sides'
/// extrapolations.
pub const OFF_SIDE_FRACTION: f32 = 0.25;

/// The least jump `|l − r|` in units of its own σ (from the four neighbours' σ: the variance
/// of `l − r` is `4σ₋₁² + σ₋₂² + 4σ₊₁² + σ₊₂²`): noise alone exceeds 5σ about once in 1.7 M.
pub const JUMP_SIGMAS: f32 = 5.0;

/// The least distance of a flying pixel from a side's extrapolation in units of its σ (the
/// pixel's and that side's two neighbours': `σ² + 4σ₁² + σ₂²`).
pub const OFF_SIDE_SIGMAS: f32 = 3.0;

/// Rows apart of the samples of [`noise_scale`].
pub const NOISE_ROW_STRIDE: usize = 4;

/// The factor (at least 1) by which the variances of a σ map understate the noise of its
/// coordinate map `c`: on every [`NOISE_ROW_STRIDE`]-th row, each valid pixel with valid left
/// and right neighbours gives the second difference `c₋₁ − 2c + c₊₁` over its σ,
/// `(σ₋₁² + 4σ² + σ₊₁²)^½`, which is a unit normal where σ is right (the surface's own
/// curvature is far below the noise a pixel apart); the square of the normal scale estimate
/// `1.4826 · median |z|` of those values is the factor (depth edges, a few pixels in a
/// thousand, do not move a median).
pub fn noise_scale(mask: &[u8], c: &[f32], s: &[f32], w: usize, h: usize) -> f32 {
    let ok = |j: usize| mask[j] == VALID as u8 && c[j].is_finite() && s[j].is_finite();
    let mut z: Vec<f32> = (0..h)
        .into_par_iter()
        .step_by(NOISE_ROW_STRIDE)
        .flat_map_iter(|y| {
            (1..w.saturating_sub(1)).filter_map(move |x| {
                let i = y * w + x;
                if !(ok(i - 1) && ok(i) && ok(i + 1)) {
                    return None;
                }
                let var = s[i - 1] * s[i - 1] + 4.0 * s[i] * s[i] + s[i + 1] * s[i + 1];
                (var > 0.0).then(|| (c[i - 1] - 2.0 * c[i] + c[i + 1]).abs() / var.sqrt())
            })
        })
        .collect();
    if z.is_empty() {
        return 1.0;
    }
    let mid = z.len() / 2;
    let (_, m, _) = z.select_nth_unstable_by(mid, f32::total_cmp);
    (1.4826 * *m).powi(2).max(1.0)
}

/// Masks the flying pixels of `out` as `mixed` (their coordinates and σ NaN on every axis);
/// returns how many. With `config.edge_jump_px == 0` nothing is tested.
pub fn mask_jumps(out: &mut DecodeOutput, params: &DecodeParams, config: &DecodeConfig) -> u64 {
    let jump = config.edge_jump_px;
    if jump <= 0.0 || !jump.is_finite() {
        return 0;
    }
    let off = OFF_SIDE_FRACTION * jump;
    let (w, h) = (out.width as usize, out.height as usize);
    let view = &*out;
    // Per tested axis: its coordinates, σ and the noise factor of its σ map.
    let tested: Vec<(&[f32], &[f32], f32)> = view
        .axes
        .iter()
        .filter(|m| params.axis[m.axis.index()].shifts > 0)
        .map(|m| {
            let f = noise_scale(&view.mask, &m.coord_px, &m.sigma_px, w, h);
            (&m.coord_px[..], &m.sigma_px[..], f)
        })
        .collect();
    if tested.is_empty() {
        return 0;
    }
    let valid = |j: usize| view.mask[j] == VALID as u8;
    // Whether pixel (x, y) is flying in axis maps (c, σ) along the step (dx, dy).
    let flies = |(c, s, f): (&[f32], &[f32], f32), x: usize, y: usize, dx: isize, dy: isize| {
        // The coordinate and variance k steps away, where valid.
        let at = |k: isize| -> Option<(f32, f32)> {
            let (xx, yy) = (x as isize + k * dx, y as isize + k * dy);
            if xx < 0 || yy < 0 || xx as usize >= w || yy as usize >= h {
                return None;
            }
            let j = yy as usize * w + xx as usize;
            let var = if s[j].is_finite() {
                f * s[j] * s[j]
            } else {
                0.0
            };
            (valid(j) && c[j].is_finite()).then_some((c[j], var))
        };
        let (Some(l2), Some(l1), Some(r1), Some(r2)) = (at(-2), at(-1), at(1), at(2)) else {
            return false;
        };
        let (l, r) = (2.0 * l1.0 - l2.0, 2.0 * r1.0 - r2.0);
        let (var_l, var_r) = (4.0 * l1.1 + l2.1, 4.0 * r1.1 + r2.1);
        let i = y * w + x;
        let (v, var_v) = (
            c[i],
            if s[i].is_finite() {
                f * s[i] * s[i]
            } else {
                0.0
            },
        );
        let beyond =
            |d: f32, least: f32, sigmas: f32, var: f32| d > least && d * d > sigmas * sigmas * var;
        beyond((l - r).abs(), jump, JUMP_SIGMAS, var_l + var_r)
            && beyond((v - l).abs(), off, OFF_SIDE_SIGMAS, var_v + var_l)
            && beyond((v - r).abs(), off, OFF_SIDE_SIGMAS, var_v + var_r)
    };
    let mut flying = vec![0u8; w * h];
    let n: u64 = flying
        .par_chunks_mut(w.max(1))
        .enumerate()
        .map(|(y, row)| {
            let mut n = 0;
            for (x, f) in row.iter_mut().enumerate() {
                let i = y * w + x;
                if !valid(i) {
                    continue;
                }
                if tested
                    .iter()
                    .any(|&m| m.0[i].is_finite() && (flies(m, x, y, 1, 0) || flies(m, x, y, 0, 1)))
                {
                    *f = 1;
                    n += 1;
                }
            }
            n
        })
        .sum();
    if n == 0 {
        return 0;
    }
    for (m, &f) in out.mask.iter_mut().zip(&flying) {
        if f != 0 {
            *m = MIXED as u8;
        }
    }
    for a in out.axes.iter_mut() {
        for ((c, s), &f) in a
            .coord_px
            .iter_mut()
            .zip(a.sigma_px.iter_mut())
            .zip(&flying)
        {
            if f != 0 {
                *c = f32::NAN;
                *s = f32::NAN;
            }
        }
    }
    n
}
