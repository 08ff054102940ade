//! CPU twin of shaders/shade.wgsl: per pixel, the mean over its samples of the bilinear
//! blurred pattern times the direct weight, plus ambient light (electrons), pixels in parallel.

use glam::Vec4;
use rayon::prelude::*;

use crate::gpu::shade::ShadeParams;

fn texel(p: &ShadeParams, pattern: &[f32], x: i32, y: i32) -> f32 {
    let cx = x.clamp(0, p.proj_width as i32 - 1);
    let cy = y.clamp(0, p.proj_height as i32 - 1);
    pattern[cy as usize * p.proj_width as usize + cx as usize]
}

fn mix(a: f32, b: f32, t: f32) -> f32 {
    a * (1.0 - t) + b * t
}

/// The blurred pattern at projector coordinates `(u, v)` (px), 0 outside the frame.
pub fn pattern_at(p: &ShadeParams, pattern: &[f32], u: f32, v: f32) -> f32 {
    if u < 0.0 || v < 0.0 || u >= p.proj_width as f32 || v >= p.proj_height as f32 {
        return 0.0;
    }
    let (px, py) = (u - 0.5, v - 0.5);
    let (fx, fy) = (px.floor(), py.floor());
    let (tx, ty) = (px - fx, py - fy);
    let (x, y) = (fx as i32, fy as i32);
    let top = mix(texel(p, pattern, x, y), texel(p, pattern, x + 1, y), tx);
    let bottom = mix(
        texel(p, pattern, x, y + 1),
        texel(p, pattern, x + 1, y + 1),
        tx,
    );
    mix(top, bottom, ty)
}

/// Irradiance (electrons) of every pixel of the band whose samples are `samples`.
pub fn shade(p: &ShadeParams, samples: &[Vec4], pattern: &[f32]) -> Vec<f32> {
    let k = p.samples as usize;
    samples
        .par_chunks(k)
        .map(|px| {
            let mut direct = 0.0f32;
            let mut ambient = 0.0f32;
            for s in px {
                if s.z > 0.0 {
                    let light =
                        p.black_level + (1.0 - p.black_level) * pattern_at(p, pattern, s.x, s.y);
                    direct += s.z * light;
                }
                ambient += s.w;
            }
            (direct * p.white_e + ambient * p.ambient_e) / k as f32
        })
        .collect()
}
