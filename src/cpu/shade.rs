//! CPU twin of shaders/shade.wgsl: per pixel, the mean over its samples of the blurred pattern
//! (the product of its two 1-D profiles, each interpolated linearly) times the direct weight,
//! plus ambient light (electrons); rows of pixels in parallel.

use glam::Vec4;
use rayon::prelude::*;

use crate::gpu::shade::ShadeParams;

fn mix(a: f32, b: f32, t: f32) -> f32 {
    a * (1.0 - t) + b * t
}

/// The blurred pattern at projector coordinates `(u, v)` (px), 0 outside the frame, from its
/// profiles (`render::pattern_profiles`: `proj_width + 1` column pairs, then
/// `proj_height + 1` row pairs).
#[inline(always)]
pub fn pattern_at(p: &ShadeParams, profiles: &[[f32; 2]], u: f32, v: f32) -> f32 {
    let (w, h) = (p.proj_width as f32, p.proj_height as f32);
    let inside = u >= 0.0 && v >= 0.0 && u < w && v < h;
    let (px, py) = (u - 0.5, v - 0.5);
    let (fx, fy) = (px.floor(), py.floor());
    let (tx, ty) = (px - fx, py - fy);
    let ix = (fx + 1.0).clamp(0.0, w) as usize;
    let iy = (fy + 1.0).clamp(0.0, h) as usize;
    let a = profiles[ix];
    let b = profiles[p.proj_width as usize + 1 + iy];
    if inside {
        mix(a[0], a[1], tx) * mix(b[0], b[1], ty)
    } else {
        0.0
    }
}

/// Pixels per parallel task.
const CHUNK: usize = 4096;

/// Irradiance (electrons) of every pixel of the band whose samples are `samples`.
pub fn shade(p: &ShadeParams, samples: &[Vec4], profiles: &[[f32; 2]]) -> Vec<f32> {
    let k = p.samples as usize;
    let mut out = vec![0.0f32; samples.len() / k];
    let (dark, span) = (p.black_level, 1.0 - p.black_level);
    let n = k as f32;
    out.par_chunks_mut(CHUNK)
        .zip(samples.par_chunks(CHUNK * k))
        .for_each(|(out, samples)| {
            for (o, px) in out.iter_mut().zip(samples.chunks_exact(k)) {
                let mut direct = 0.0f32;
                let mut ambient = 0.0f32;
                for s in px {
                    let light = dark + span * pattern_at(p, profiles, s.x, s.y);
                    direct += if s.z > 0.0 { s.z * light } else { 0.0 };
                    ambient += s.w;
                }
                *o = (direct * p.white_e + ambient * p.ambient_e) / n;
            }
        });
    out
}
