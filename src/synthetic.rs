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
    generate_with(set, scene, &|x, y| scene.truth(x, y))
}

/// Generates the stack of `set` where camera pixel `i` (row-major) sees projector coordinates
/// `(u[i], v[i])` (px; NaN: the pixel sees no lit surface, so it records black). Levels, blur,
/// noise and shadows come from `scene`; its `u`, `v` polynomials are ignored.
pub fn generate_from_maps(set: &PatternSet, scene: &AnalyticScene, u: &[f32], v: &[f32]) -> Stack {
    let w = scene.camera.width;
    assert_eq!(u.len(), (w * scene.camera.height) as usize, "u map size");
    assert_eq!(v.len(), u.len(), "v map size");
    let truth = |x: u32, y: u32| {
        let i = (y * w + x) as usize;
        (u[i] as f64, v[i] as f64)
    };
    generate_with(set, scene, &truth).0
}

fn generate_with(
    set: &PatternSet,
    scene: &AnalyticScene,
    truth_of: &(dyn Fn(u32, u32) -> (f64, f64) + Sync),
) -> (Stack, Vec<f32>, Vec<f32>) {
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
                    let (u, v) = truth_of(x, y);
                    let shadowed = !(u.is_finite() && v.is_finite())
                        || scene.shadows.iter().any(|&[cx, cy, r]| {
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
            let (u, v) = truth_of((i % w) as u32, (i / w) as u32);
            (u as f32, v as f32)
        })
        .collect();
    let (tu, tv) = truth.into_iter().unzip();
    (Stack { manifest, frames }, tu, tv)
}

/// A pinhole camera and a pinhole projector above the reference plane Z = 0 (world Z up, mm):
/// exact per-pixel projector coordinates and world points for planes at any height, for
/// calibration tests and synthetic plane stacks.
///
/// The camera sits at (0, 0, S) looking straight down (image x along world +X, image y along
/// world −Y), rolled by `camera_roll_rad` about its optical axis. The projector sits at
/// (baseline, 0, projector_height) and is tilted by `projector_tilt_rad` about world Y towards the
/// camera's side; its columns run along its x axis. No lens distortion.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct PinholeRig {
    /// Camera size (px).
    pub camera_width: u32,
    /// Camera size (px).
    pub camera_height: u32,
    /// Camera focal length (px).
    pub camera_focal_px: f64,
    /// Camera height above the reference plane, S (mm).
    pub standoff_mm: f64,
    /// Camera roll about its optical axis (rad): turns the baseline in the image by this angle.
    pub camera_roll_rad: f64,
    /// Projector size (px).
    pub projector: crate::pattern::Projector,
    /// Projector focal length (px).
    pub projector_focal_px: f64,
    /// Projector X offset from the camera, d (mm).
    pub baseline_mm: f64,
    /// Projector height above the reference plane (mm).
    pub projector_height_mm: f64,
    /// Projector tilt about world Y (rad), positive towards −X.
    pub projector_tilt_rad: f64,
}

/// What every camera pixel sees on one plane of a [`PinholeRig`].
#[derive(Clone, Debug)]
pub struct PlaneTruth {
    /// Projector column coordinate (px); NaN outside the projector.
    pub u: Vec<f32>,
    /// Projector row coordinate (px); NaN outside the projector.
    pub v: Vec<f32>,
    /// World point (mm), 3 per pixel; NaN where the projector does not reach.
    pub xyz: Vec<f32>,
}

impl PinholeRig {
    /// The noise-free stack of `set` that this rig's camera records where the projector
    /// coordinates are `u` and `v` (px, one per camera pixel, NaN where no projector pixel
    /// lights it): black level 0.05, white 0.8, a 0.5-px blur, `bit_depth`-bit frames.
    pub fn clean_stack(&self, set: &PatternSet, u: &[f32], v: &[f32], bit_depth: u32) -> Stack {
        let scene = AnalyticScene {
            camera: CameraInfo {
                width: self.camera_width,
                height: self.camera_height,
                bit_depth,
            },
            u: [0.0; 4],
            v: [0.0; 4],
            black: 0.05,
            white: 0.8,
            blur_px: 0.5,
            noise_lsb: 0.0,
            seed: 1,
            shadows: vec![],
        };
        generate_from_maps(set, &scene, u, v)
    }

    /// A 160×120 camera over a 1024×768 projector, 40 mm baseline at 300 mm standoff.
    pub fn small() -> Self {
        PinholeRig {
            camera_width: 160,
            camera_height: 120,
            camera_focal_px: 200.0,
            standoff_mm: 300.0,
            camera_roll_rad: 0.0,
            projector: crate::pattern::Projector {
                width: 1024,
                height: 768,
            },
            projector_focal_px: 1400.0,
            baseline_mm: 40.0,
            projector_height_mm: 300.0,
            projector_tilt_rad: 0.12,
        }
    }

    /// The world point (mm) camera pixel (x, y) sees on the plane Z = `h_mm`.
    pub fn world_point(&self, x: u32, y: u32, h_mm: f64) -> [f64; 3] {
        let a = (x as f64 + 0.5 - self.camera_width as f64 / 2.0) / self.camera_focal_px;
        let b = (y as f64 + 0.5 - self.camera_height as f64 / 2.0) / self.camera_focal_px;
        let (s, c) = self.camera_roll_rad.sin_cos();
        // Camera axes in the world: x_c = (c, s, 0), y_c = (s, −c, 0), optical axis −Z.
        let dir = [a * c + b * s, a * s - b * c, -1.0];
        let t = self.standoff_mm - h_mm;
        [t * dir[0], t * dir[1], h_mm]
    }

    /// The projector coordinates (u, v) (px) of world point `p` (mm).
    pub fn project(&self, p: [f64; 3]) -> (f64, f64) {
        let (s, c) = self.projector_tilt_rad.sin_cos();
        let q = [
            p[0] - self.baseline_mm,
            p[1],
            p[2] - self.projector_height_mm,
        ];
        let xp = [c, 0.0, -s];
        let yp = [0.0, -1.0, 0.0];
        let zp = [-s, 0.0, -c];
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let z = dot(q, zp);
        let u = self.projector.width as f64 / 2.0 + self.projector_focal_px * dot(q, xp) / z;
        let v = self.projector.height as f64 / 2.0 + self.projector_focal_px * dot(q, yp) / z;
        (u, v)
    }

    /// Per-pixel truth on the plane Z = `h_mm`.
    pub fn plane(&self, h_mm: f64) -> PlaneTruth {
        let (w, hh) = (self.camera_width, self.camera_height);
        let n = (w * hh) as usize;
        let (mut u, mut v, mut xyz) = (vec![0f32; n], vec![0f32; n], vec![0f32; 3 * n]);
        for i in 0..n {
            let (x, y) = (i as u32 % w, i as u32 / w);
            let p = self.world_point(x, y, h_mm);
            let (pu, pv) = self.project(p);
            let inside = pu >= 0.0
                && pv >= 0.0
                && pu < self.projector.width as f64
                && pv < self.projector.height as f64;
            let nan = f32::NAN;
            u[i] = if inside { pu as f32 } else { nan };
            v[i] = if inside { pv as f32 } else { nan };
            for k in 0..3 {
                xyz[3 * i + k] = if inside { p[k] as f32 } else { nan };
            }
        }
        PlaneTruth { u, v, xyz }
    }
}
