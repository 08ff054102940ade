//! Flying pixels by the neighbourhood jump test.
//!
//! A camera pixel on a depth edge sees two surfaces, and a line-shift axis decodes it to a
//! coordinate between theirs: a point in mid-air. The kernel's harmonic test
//! ([`DecodeConfig::mixed_max_chi2`], docs/algorithms.md, "Mixed pixels") catches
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
//! exceed). A pixel on one side of the edge, with the coordinate of its own surface, lies on
//! its side's extrapolation and is kept. Pixels without two valid neighbours on each side in a
//! direction are not judged in it.
//!
//! Only line-shift axes are tested: a pure Gray axis steps by its unit from stripe to stripe.
//! The pass runs on the host after the settling pass ([`super::settle`]), for either device;
//! its decisions read only that pass's output, so they do not depend on the order of the
//! pixels. It needs one byte a pixel besides the maps (and, before that, 4 bytes a sample for
//! the noise scale on every sixteenth row).

use rayon::prelude::*;

use crate::decode::params::{DecodeConfig, DecodeOutput, DecodeParams, MIXED, VALID};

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
pub const NOISE_ROW_STRIDE: usize = 16;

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
    let mask = &view.mask[..];
    let mut flying = vec![0u8; w * h];
    let n: u64 = flying
        .par_chunks_mut(w.max(1))
        .enumerate()
        .map_init(
            || vec![0u8; w],
            |cand, (y, row)| {
                let mut n = 0;
                for &(c, s, k) in &tested {
                    // The jump alone first, along the row (bit 0) and the column (bit 1), in
                    // loops the compiler vectorises: nearly every pixel fails it.
                    jump_candidates(c, w, h, y, jump, cand);
                    for (x, f) in row.iter_mut().enumerate() {
                        let i = y * w + x;
                        if cand[x] == 0 || *f != 0 || mask[i] != VALID as u8 {
                            continue;
                        }
                        if (cand[x] & 1 != 0 && flies(mask, c, s, k, i, 1, jump, off))
                            || (cand[x] & 2 != 0 && flies(mask, c, s, k, i, w, jump, off))
                        {
                            *f = 1;
                            n += 1;
                        }
                    }
                }
                n
            },
        )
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

/// The variance of a pixel of σ `s` scaled by `k`; 0 where σ is not finite.
#[inline(always)]
fn var_of(s: f32, k: f32) -> f32 {
    if s.is_finite() {
        k * s * s
    } else {
        0.0
    }
}

/// Whether pixel `i` (valid, with two pixels on each side along `step` inside the map) is
/// flying in coordinates `c`, σ `s` scaled by the noise factor `k`, along `step` (1: the row,
/// the width: the column): the cheap test of the jump first, as almost every pixel fails it.
#[expect(
    clippy::too_many_arguments,
    reason = "the maps and thresholds, passed in registers"
)]
#[inline(always)]
fn flies(
    mask: &[u8],
    c: &[f32],
    s: &[f32],
    k: f32,
    i: usize,
    step: usize,
    jump: f32,
    off: f32,
) -> bool {
    let (l2, l1, r1, r2) = (i - 2 * step, i - step, i + step, i + 2 * step);
    let (l, r) = (2.0 * c[l1] - c[l2], 2.0 * c[r1] - c[r2]);
    // NaN (a neighbour not decoded) fails every comparison: not judged.
    let d = (l - r).abs();
    if !(d > jump) {
        return false;
    }
    let valid = |j: usize| mask[j] == VALID as u8;
    if !(valid(l2) && valid(l1) && valid(r1) && valid(r2)) {
        return false;
    }
    let v = c[i];
    let (dl, dr) = ((v - l).abs(), (v - r).abs());
    if !(dl > off && dr > off) {
        return false;
    }
    let var_l = 4.0 * var_of(s[l1], k) + var_of(s[l2], k);
    let var_r = 4.0 * var_of(s[r1], k) + var_of(s[r2], k);
    let var_v = var_of(s[i], k);
    let beyond = |d: f32, sigmas: f32, var: f32| d * d > sigmas * sigmas * var;
    beyond(d, JUMP_SIGMAS, var_l + var_r)
        && beyond(dl, OFF_SIDE_SIGMAS, var_v + var_l)
        && beyond(dr, OFF_SIDE_SIGMAS, var_v + var_r)
}

/// Sets bit 0 of `cand[x]` where the two extrapolations along row `y` of coordinates `c`
/// (`w × h`) differ by more than `jump`, bit 1 where those along the column do; 0 elsewhere and
/// where a pixel lacks two pixels on a side inside the map (NaN fails the comparison).
fn jump_candidates(c: &[f32], w: usize, h: usize, y: usize, jump: f32, cand: &mut [u8]) {
    cand.fill(0);
    let row = &c[y * w..(y + 1) * w];
    if w >= 5 {
        for x in 2..w - 2 {
            let l = 2.0 * row[x - 1] - row[x - 2];
            let r = 2.0 * row[x + 1] - row[x + 2];
            cand[x] = ((l - r).abs() > jump) as u8;
        }
    }
    if y >= 2 && y + 2 < h {
        let at = |k: usize| &c[k * w..(k + 1) * w];
        let (a, b, d, e) = (at(y - 2), at(y - 1), at(y + 1), at(y + 2));
        for x in 0..w {
            let l = 2.0 * b[x] - a[x];
            let r = 2.0 * d[x] - e[x];
            cand[x] |= (((l - r).abs() > jump) as u8) << 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::params::NO_SIGNAL;

    /// A plane's coordinates (0.7 px a camera px along the row) with Gaussian noise of σ
    /// `noise` (px), every pixel valid.
    fn noisy_plane(w: usize, h: usize, noise: f32) -> Vec<f32> {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut uniform = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            ((state >> 40) as f32 + 0.5) / (1u64 << 24) as f32
        };
        (0..w * h)
            .map(|i| {
                let g = (-2.0 * uniform().ln()).sqrt() * (std::f32::consts::TAU * uniform()).cos();
                0.7 * (i % w) as f32 + 0.01 * (i / w) as f32 + noise * g
            })
            .collect()
    }

    #[test]
    fn the_noise_scale_is_the_variance_the_sigma_map_misses() {
        let (w, h) = (256, 256);
        let c = noisy_plane(w, h, 0.3);
        let mask = vec![VALID as u8; w * h];
        // A σ map right to the noise: no scaling.
        let right = noise_scale(&mask, &c, &vec![0.3; w * h], w, h);
        assert!((1.0..1.1).contains(&right), "{right}");
        // A σ map a third of the noise: the variances scaled by about 9 (the median of 4,000
        // samples: within 10 %).
        let low = noise_scale(&mask, &c, &vec![0.1; w * h], w, h);
        assert!((low / 9.0 - 1.0).abs() < 0.1, "{low}");
        // No valid triple (every pixel masked `no_signal`): 1.
        let none = noise_scale(&vec![NO_SIGNAL as u8; w * h], &c, &vec![0.1; w * h], w, h);
        assert_eq!(none, 1.0);
    }
}
