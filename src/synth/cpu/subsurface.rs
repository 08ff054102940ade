//! CPU twin of shaders/subsurface.wgsl: the subsurface spread of a band's irradiance
//! (`[material] subsurface`), `E' = (1 − fraction)·E + fraction·S(E)`, with `S` the normalised
//! separable spread along rows, then columns, each tap weighing `exp(−d²/(2σ²))` by the 3-D
//! distance `d` between the pixels' surface points (the pixel-centre truth of the geometry
//! pass); pixels without a hit weigh nothing and keep their irradiance. The same operations
//! in the same order as the shader; rows in parallel.

use glam::Vec4;
use rayon::prelude::*;

use crate::synth::params::{SubsurfaceParams, MASK_HIT};

/// Whether the truth vector `t` (the first of a pixel's three) is a hit.
#[inline(always)]
fn is_hit(t: Vec4) -> bool {
    t.w.to_bits() & MASK_HIT != 0
}

/// The normalised spread of `src` at band pixel `i` = (x, y), along a column when `columns`
/// (the shader's `spread`).
#[inline(always)]
fn spread(p: &SubsurfaceParams, truth: &[Vec4], src: &[f32], columns: bool, x: u32, y: u32) -> f32 {
    let i = (y * p.width + x) as usize;
    let c = truth[3 * i];
    let r = p.reach as i32;
    let (mut sum, mut weights) = (0.0f32, 0.0f32);
    for k in -r..=r {
        let j = if columns {
            let yy = y as i32 + k;
            if yy < 0 || yy >= p.rows as i32 {
                continue;
            }
            yy as usize * p.width as usize + x as usize
        } else {
            let xx = x as i32 + k;
            if xx < 0 || xx >= p.width as i32 {
                continue;
            }
            (y * p.width) as usize + xx as usize
        };
        let t = truth[3 * j];
        if is_hit(t) {
            let (dx, dy, dz) = (t.x - c.x, t.y - c.y, t.z - c.z);
            let w = (-(dx * dx + dy * dy + dz * dz) * p.inv_two_sigma2).exp();
            sum += w * src[j];
            weights += w;
        }
    }
    sum / weights
}

/// The subsurface spread of the band irradiance `irr` (`p.rows × p.width` values, electrons)
/// in place; `truth` holds the band's three truth vectors a pixel, as the geometry pass
/// writes them.
pub fn subsurface(p: &SubsurfaceParams, truth: &[Vec4], irr: &mut [f32]) {
    let w = p.width as usize;
    assert_eq!(irr.len(), w * p.rows as usize, "band irradiance");
    assert_eq!(truth.len(), 3 * irr.len(), "band truth");
    // Rows pass.
    let mut rows = vec![0.0f32; irr.len()];
    rows.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        for (x, o) in out.iter_mut().enumerate() {
            let i = y * w + x;
            *o = if is_hit(truth[3 * i]) {
                spread(p, truth, irr, false, x as u32, y as u32)
            } else {
                irr[i]
            };
        }
    });
    // Columns pass and the mix.
    irr.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        for (x, e) in out.iter_mut().enumerate() {
            if is_hit(truth[3 * (y * w + x)]) {
                *e = (1.0 - p.fraction) * *e
                    + p.fraction * spread(p, truth, &rows, true, x as u32, y as u32);
            }
        }
    });
}
