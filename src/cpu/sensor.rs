//! CPU twin of shaders/sensor.wgsl: camera blur, shot and read noise from the same
//! counter-based RNG, saturation and quantization, packed four 8-bit or two 16-bit samples per
//! u32 word, words in parallel.

use rayon::prelude::*;

use crate::gpu::sensor::SensorParams;

/// The PCG hash (Jarzynski & Olano 2020), as in the shader.
pub fn pcg(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

fn unit(h: u32) -> f32 {
    ((h >> 8) as f32 + 0.5) * (1.0 / 16777216.0)
}

fn tap(p: &SensorParams, k: u32) -> f32 {
    p.weights[(k / 4) as usize][(k % 4) as usize]
}

fn blurred(p: &SensorParams, irr: &[f32], x: u32, y: u32) -> f32 {
    let r = p.radius as i32;
    let w = p.width as usize;
    if r == 0 {
        return irr[(y - p.irr_row0) as usize * w + x as usize];
    }
    let mut sum = 0.0f32;
    for dy in -r..=r {
        let yy = ((y as i32 + dy).clamp(0, p.height as i32 - 1) as u32 - p.irr_row0) as usize;
        let mut row = 0.0f32;
        for dx in -r..=r {
            let xx = (x as i32 + dx).clamp(0, p.width as i32 - 1) as usize;
            row += tap(p, dx.unsigned_abs()) * irr[yy * w + xx];
        }
        sum += tap(p, dy.unsigned_abs()) * row;
    }
    sum
}

/// The digital number of band pixel `i` (row-major from `row0`).
pub fn sample_value(p: &SensorParams, irr: &[f32], i: u32) -> u32 {
    let x = i % p.width;
    let y = p.row0 + i / p.width;
    let mut e = blurred(p, irr, x, y);
    if p.noise == 1 {
        let index = y.wrapping_mul(p.width).wrapping_add(x);
        let h1 = pcg(index ^ pcg(p.frame ^ pcg(p.seed)));
        let h2 = pcg(h1);
        let r = (-2.0 * unit(h1).ln()).sqrt();
        // The shader's literals, in (-π, π) where Vulkan bounds the error of sin and cos.
        #[allow(clippy::approx_constant)]
        let a = 6.2831853 * unit(h2) - 3.1415927;
        let (g1, g2) = (r * a.cos(), r * a.sin());
        e = e + e.max(0.0).sqrt() * g1 + p.read_noise_e * g2;
    }
    let full = ((1u32 << p.bits) - 1) as f32;
    (e / p.full_well_e * full + 0.5).floor().clamp(0.0, full) as u32
}

/// The packed words of one frame's band.
pub fn sensor(p: &SensorParams, irr: &[f32]) -> Vec<u32> {
    let count = p.width * p.rows;
    let per = if p.bits == 8 { 4 } else { 2 };
    let shift = 32 / per;
    (0..p.words)
        .into_par_iter()
        .map(|w| {
            let mut word = 0u32;
            for k in 0..per {
                let i = w * per + k;
                if i < count {
                    word |= sample_value(p, irr, i) << (shift * k);
                }
            }
            word
        })
        .collect()
}
