//! An analytic stack generator: every camera pixel looks at a known projector coordinate
//! through a Gaussian blur, with Gaussian noise and quantization. It needs no mesh and no
//! renderer, so decode tests and benchmarks have exact truth independent of the synthesis
//! pipeline. The blurred pattern is integrated exactly (erf) across each projector column.

use rayon::prelude::*;

use crate::pattern::{Axis, FrameRole, PatternSet};
use crate::stack::{CameraInfo, Manifest, Samples, Stack};

/// What the analytic camera sees.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct AnalyticScene {
    /// Camera and its bit depth.
    pub camera: CameraInfo,
    /// Projector coordinates (px) seen by camera pixel centre (x + 0.5, y + 0.5):
    /// `u = u0 + ux·x + uy·y + uxx·x²`, `v = v0 + vx·x + vy·y + vyy·y²`.
    pub u: [f64; 4],
    /// See `u`.
    pub v: [f64; 4],
    /// Level of unlit pixels (fraction of full scale).
    pub black: f64,
    /// Level of lit pixels (fraction of full scale).
    pub white: f64,
    /// Projector-side blur (px, Gaussian σ), including the camera pixel footprint.
    pub blur_px: f64,
    /// Gaussian noise (LSB, σ) added before quantization.
    pub noise_lsb: f64,
    /// Noise seed: the same seed gives the same bytes.
    pub seed: u64,
    /// Camera-space discs `[cx, cy, r]` (px) that the projector does not reach (shadows).
    pub shadows: Vec<[f64; 3]>,
}

impl AnalyticScene {
    /// Projector coordinates (px) of camera pixel (x, y).
    pub fn truth(&self, x: u32, y: u32) -> (f64, f64) {
        let (x, y) = (x as f64 + 0.5, y as f64 + 0.5);
        let u = self.u[0] + self.u[1] * x + self.u[2] * y + self.u[3] * x * x;
        let v = self.v[0] + self.v[1] * x + self.v[2] * y + self.v[3] * y * y;
        (u, v)
    }
}

/// Φ, the standard normal CDF (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7).
pub fn normal_cdf(z: f64) -> f64 {
    let x = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.3275911 * x);
    let y = 1.0
        - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t
            + 0.254829592)
            * t
            * (-x * x).exp();
    if z >= 0.0 {
        0.5 * (1.0 + y)
    } else {
        0.5 * (1.0 - y)
    }
}

/// The fraction of `role`'s light reaching coordinate `coord` (px) along its axis, through a
/// Gaussian blur `sigma` (px): Σ over columns c of lit(c)·(Φ((c+1−u)/σ) − Φ((c−u)/σ)).
fn blurred(
    set: &PatternSet,
    role: FrameRole,
    axis: Axis,
    coord: f64,
    sigma: f64,
    extent: u32,
) -> f64 {
    let lit = |c: i64| -> bool {
        if c < 0 || c >= extent as i64 {
            return false;
        }
        let (x, y) = if axis == Axis::Columns {
            (c as u32, 0)
        } else {
            (0, c as u32)
        };
        set.is_lit(role, x, y)
    };
    if sigma <= 1e-6 {
        return lit(coord.floor() as i64) as u8 as f64;
    }
    let reach = (5.0 * sigma).ceil() as i64 + 1;
    let c0 = coord.floor() as i64;
    let first = lit(c0 - reach);
    if (c0 - reach..=c0 + reach).all(|c| lit(c) == first) {
        return first as u8 as f64;
    }
    (c0 - reach..=c0 + reach)
        .filter(|&c| lit(c))
        .map(|c| {
            normal_cdf((c as f64 + 1.0 - coord) / sigma) - normal_cdf((c as f64 - coord) / sigma)
        })
        .sum()
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A standard normal deviate from a counter (Box–Muller over two splitmix64 draws).
pub fn gaussian(seed: u64, counter: u64) -> f64 {
    let a = splitmix(seed ^ splitmix(counter.wrapping_mul(2)));
    let b = splitmix(seed ^ splitmix(counter.wrapping_mul(2) + 1));
    let u1 = ((a >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Generates the stack of `set` seen in `scene`, and the true (u, v) per pixel (px, f32).
pub fn generate(set: &PatternSet, scene: &AnalyticScene) -> (Stack, Vec<f32>, Vec<f32>) {
    let cam = scene.camera;
    let manifest = Manifest::for_pattern(set, cam);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let fs = cam.full_scale() as f64;
    let frames: Vec<Samples> = manifest
        .frames
        .par_iter()
        .enumerate()
        .map(|(f, entry)| {
            let values: Vec<u16> = (0..w * h)
                .into_par_iter()
                .with_min_len(4096)
                .map(|i| {
                    let (x, y) = ((i % w) as u32, (i / w) as u32);
                    let (u, v) = scene.truth(x, y);
                    let shadowed = scene.shadows.iter().any(|&[cx, cy, r]| {
                        let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                        dx * dx + dy * dy < r * r
                    });
                    let light = match entry.role {
                        _ if shadowed => 0.0,
                        // White lights the projector's extent only (blurred at its edges).
                        FrameRole::White => set
                            .axes
                            .iter()
                            .map(|c| {
                                let (coord, extent) = if c.axis == Axis::Columns {
                                    (u, set.projector.width)
                                } else {
                                    (v, set.projector.height)
                                };
                                blurred(set, FrameRole::White, c.axis, coord, scene.blur_px, extent)
                            })
                            .product(),
                        FrameRole::Black => 0.0,
                        FrameRole::Gray { axis, .. } | FrameRole::Line { axis, .. } => {
                            let (coord, extent) = if axis == Axis::Columns {
                                (u, set.projector.width)
                            } else {
                                (v, set.projector.height)
                            };
                            blurred(set, entry.role, axis, coord, scene.blur_px, extent)
                        }
                    };
                    let level = fs * (scene.black + (scene.white - scene.black) * light);
                    let noise = if scene.noise_lsb > 0.0 {
                        scene.noise_lsb * gaussian(scene.seed, (f as u64) << 40 | i as u64)
                    } else {
                        0.0
                    };
                    (level + noise).round().clamp(0.0, fs) as u16
                })
                .collect();
            if cam.bit_depth > 8 {
                Samples::U16(values)
            } else {
                Samples::U8(values.into_iter().map(|v| v as u8).collect())
            }
        })
        .collect();
    let truth: Vec<(f32, f32)> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (u, v) = scene.truth((i % w) as u32, (i / w) as u32);
            (u as f32, v as f32)
        })
        .collect();
    let (tu, tv) = truth.into_iter().unzip();
    (Stack { manifest, frames }, tu, tv)
}
