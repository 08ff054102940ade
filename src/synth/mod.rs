//! Scan synthesis: renders the image stack a rig records of a scene, with exact ground truth.
//!
//! Two passes, on the GPU (`raycast`, `shade`, `sensor` kernels) or their CPU twins:
//! - the **geometry pass** ([`crate::synth::cpu::raycast`]) runs once per pose: every camera sample's
//!   ray is cast through the lens distortion into the BVH; the hit's projector coordinates,
//!   shadow ray and radiometric weight `albedo · cos θ_p · (d_ref/d)²` are kept on the device;
//! - per pattern frame, the **shading pass** ([`crate::synth::cpu::shade`]) samples the blurred
//!   pattern at every sample's projector coordinates, and the **sensor pass**
//!   ([`crate::synth::cpu::sensor`]) applies camera defocus (separable: rows, then columns), shot and
//!   read noise, saturation and quantization. Without camera blur the sensor pass shades its own pixels (no irradiance
//!   buffer between the two), and the CPU twins run every frame of a band in one sweep over
//!   its samples.
//!
//! The camera is processed in bands of rows (with a halo for the camera blur) sized so that no
//! buffer exceeds one storage binding; frames of a band are read back together.
//!
//! Radiometry, in electrons `e`: a sample sees `W·(b + (1−b)·P(u,v)^γ)·w_direct + A·albedo`,
//! with `W = white_level · full_well`, `A = ambient_level · full_well`, `b` the projector black
//! level and `P` the pattern blurred by the projector defocus (Gaussian, zero outside the
//! frame). Every GCLS frame is separable, `a(x)·b(y)`, so `P = A(u)·B(v)` with `A`, `B` the 1-D
//! blurred profiles of the box pixels ([`pattern_profiles`]), tabulated at
//! [`PROFILE_SUBSAMPLES`] points per projector pixel; `P` at a sample is the bilinear
//! interpolation of `A·B` between those points, computed as the product of the two linear
//! interpolations (mathematically the same as blurring and sampling the 2-D frame; only the
//! f32 rounding differs); `γ` is the projector's response exponent (`[light] projector_gamma`,
//! 1 by default: linear). With `[material] subsurface = { fraction, radius_mm }` the pixel's
//! irradiance `E` becomes `(1 − fraction)·E + fraction·S(E)` between the shading and sensor
//! passes, `S` a normalised separable Gaussian spread of σ `radius_mm` over the surface
//! ([`crate::synth::cpu::subsurface`]); with `[material] interreflection = { samples }` the
//! geometry pass also keeps `samples` bounce samples a pixel (projector coordinates and weight
//! of the lit surface point a cosine-weighted ray from the pixel's point hits,
//! [`crate::synth::cpu::interreflect`]), whose pattern light the shading pass adds every frame.
//! The pixel is the mean of its samples, times the camera's vignetting
//! `1 + k1·r² + k2·r⁴` when `[sensor] vignetting` is set (after the camera blur); noise
//! adds `√e · g₁ + read_noise · g₂` with
//! `g₁, g₂` standard normal from a PCG hash of (seed, frame, pixel) and Box–Muller (with the
//! polynomial `ln`, `cos` and `sin` of [`crate::synth::cpu::sensor`], the same in the shader); the
//! digital number is `round(e · (2^bits − 1) / full_well)`, clamped.

pub mod cpu;
pub mod gpu;
pub mod params;

use std::time::Instant;

use rayon::prelude::*;

use glam::Vec4;
use serde::Serialize;

use crate::bvh::Bvh;
use crate::error::Result;
use crate::gpu::GpuContext;
use crate::pattern::{FrameRole, PatternSet};
use crate::scene::Scene;
use crate::stack::{CameraInfo, FrameEntry, Manifest, Samples, Stack};
use crate::synth::gpu::raycast::GpuMesh;
pub use crate::synth::params::PROFILE_SUBSAMPLES;
use crate::synth::params::{
    blur_taps, RaycastParams, SensorParams, ShadeParams, MASK_HIT, MASK_IN_FRAME, MASK_IN_FRONT,
    MASK_VISIBLE,
};

/// Exact ground truth of the pixel centres, row-major.
#[derive(Clone, Debug, Default)]
pub struct Truth {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// World position of the hit (mm), NaN without a hit.
    pub xyz: Vec<[f32; 3]>,
    /// Geometric normal facing the camera, NaN without a hit.
    pub normal: Vec<[f32; 3]>,
    /// Projector coordinates of the hit (px), NaN without a hit or behind the projector.
    pub projector_uv: Vec<[f32; 2]>,
    /// Mask bits: 1 hit, 2 sees the projector (not shadowed, facing it), 4 inside the projector
    /// frame, 8 in front of the projector.
    pub mask: Vec<u8>,
}

impl Truth {
    /// Height above the reference plane (mm): the hit's Z, NaN without a hit.
    pub fn height_mm(&self) -> Vec<f32> {
        self.xyz.iter().map(|p| p[2]).collect()
    }

    /// Whether pixel `i` is hit and lit (visible and inside the frame).
    pub fn lit(&self, i: usize) -> bool {
        self.mask[i] as u32 & (MASK_HIT | MASK_VISIBLE | MASK_IN_FRAME)
            == MASK_HIT | MASK_VISIBLE | MASK_IN_FRAME
    }
}

/// Where the time went (s).
#[derive(Clone, Debug, Default, Serialize)]
pub struct RenderTimings {
    /// BVH build on the host.
    pub bvh_s: f64,
    /// Blurred pattern frames on the host (and upload).
    pub patterns_s: f64,
    /// Geometry pass, all bands.
    pub geometry_s: f64,
    /// Shading and sensor passes, all frames and bands.
    pub frames_s: f64,
    /// Shading and sensor passes per frame.
    pub per_frame_s: f64,
    /// Readback of frames and truth.
    pub readback_s: f64,
    /// Everything.
    pub total_s: f64,
}

/// A rendered scan.
#[derive(Clone, Debug)]
pub struct Rendered {
    /// The stack, frames in the pattern set's order.
    pub stack: Stack,
    /// Ground truth.
    pub truth: Truth,
    /// Timings.
    pub timings: RenderTimings,
    /// The device that ran it.
    pub device: String,
    /// Rays cast (camera samples + truth rays, each with its shadow ray).
    pub camera_rays: u64,
    /// With `[sensor] color = "rgb"`: the frames as rendered, 3 interleaved samples a pixel
    /// (R, G, B), written as RGB PNGs; `stack` holds their luma (what the stack reader makes
    /// of them). `None` for one-channel frames.
    pub color_frames: Option<Vec<Samples>>,
}

/// The line `gcls synth` prints (the output directory follows it).
impl std::fmt::Display for Rendered {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = &self.timings;
        write!(
            f,
            "synthesized {} frames of {}x{} px on {}: {:.3} s (bvh {:.3}, geometry {:.3}, frames {:.3} = {:.4} per frame, readback {:.3})",
            self.stack.frames.len(),
            self.stack.manifest.camera.width,
            self.stack.manifest.camera.height,
            self.device,
            t.total_s,
            t.bvh_s,
            t.geometry_s,
            t.frames_s,
            t.per_frame_s,
            t.readback_s,
        )
    }
}

/// `line` (one value per projector pixel, each a box [c, c + 1) px, zero outside) blurred by a
/// Gaussian of σ `blur_px` and sampled at [`PROFILE_SUBSAMPLES`] points per pixel: sample
/// m at s = (m + 0.5) / K is Σ_c line[c]·(Φ((c + 1 − s)/σ) − Φ((c − s)/σ)) over the pixels
/// within 4σ + 1 px (the box itself for σ = 0).
fn blurred_profile(line: &[f32], blur_px: f32) -> Vec<f32> {
    let k = PROFILE_SUBSAMPLES as usize;
    let n = line.len();
    if blur_px <= 0.0 {
        return line
            .iter()
            .flat_map(|&v| std::iter::repeat_n(v, k))
            .collect();
    }
    let sigma = blur_px as f64;
    let reach = (4.0 * sigma).ceil() as i64 + 1;
    // weights[j][r]: the share of pixel c0 + r at sub-sample j of pixel c0 (the same for all c0).
    let weights: Vec<Vec<f64>> = (0..k)
        .map(|j| {
            let s = (j as f64 + 0.5) / k as f64;
            (-reach..=reach)
                .map(|r| {
                    let c = r as f64;
                    crate::synthetic::normal_cdf((c + 1.0 - s) / sigma)
                        - crate::synthetic::normal_cdf((c - s) / sigma)
                })
                .collect()
        })
        .collect();
    (0..n * k)
        .map(|m| {
            let (c0, j) = ((m / k) as i64, m % k);
            let mut sum = 0.0f64;
            for (i, w) in weights[j].iter().enumerate() {
                let c = c0 + i as i64 - reach;
                if (0..n as i64).contains(&c) {
                    sum += w * line[c as usize] as f64;
                }
            }
            sum as f32
        })
        .collect()
}

/// Texel pairs `(f[i − 1], f[i])`, `i` in `0..=len`, indices clamped to the profile.
fn pairs(f: &[f32]) -> impl Iterator<Item = [f32; 2]> + '_ {
    let last = f.len() as i64 - 1;
    (0..=f.len() as i64).map(move |i| {
        let at = |j: i64| f[j.clamp(0, last) as usize];
        [at(i - 1), at(i)]
    })
}

/// A projector frame as the shading pass samples it, blurred by the projector defocus
/// (Gaussian σ `blur_px`, zero outside the frame). Every GCLS frame is separable,
/// `P(x, y) = a(x)·b(y)` (a column code has `b = 1`, a row code `a = 1`, white both, black
/// `a = 0`), and so is the blur: the blurred frame is `A(x)·B(y)` with `A`, `B` the 1-D blurs
/// of the box pixels of `a`, `b`, tabulated at [`PROFILE_SUBSAMPLES`] points per pixel
/// ([`blurred_profile`]). Returned as texel pairs for the shader's two-load lookup:
/// `width·K + 1` pairs `(A[i − 1], A[i])` then `height·K + 1` pairs `(B[j − 1], B[j])`
/// (K = [`PROFILE_SUBSAMPLES`]), indices clamped; the shading pass interpolates each linearly
/// between samples and multiplies them (the bilinear interpolation of `A·B`).
pub fn pattern_profiles(set: &PatternSet, role: FrameRole, blur_px: f32) -> Vec<[f32; 2]> {
    let (w, h) = (set.projector.width, set.projector.height);
    let lit = |b: bool| b as u8 as f32;
    let (a, b): (Vec<f32>, Vec<f32>) = match role {
        FrameRole::White | FrameRole::Black => (
            vec![lit(set.is_lit(role, 0, 0)); w as usize],
            vec![1.0; h as usize],
        ),
        FrameRole::Gray { axis, .. } | FrameRole::Line { axis, .. } => match axis {
            crate::pattern::Axis::Columns => (
                (0..w).map(|x| lit(set.is_lit(role, x, 0))).collect(),
                vec![1.0; h as usize],
            ),
            crate::pattern::Axis::Rows => (
                vec![1.0; w as usize],
                (0..h).map(|y| lit(set.is_lit(role, 0, y))).collect(),
            ),
        },
    };
    let (a, b) = (blurred_profile(&a, blur_px), blurred_profile(&b, blur_px));
    pairs(&a).chain(pairs(&b)).collect()
}

/// One band of camera rows and the rows it casts (with the blur halo).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Band {
    /// First row written.
    pub row0: u32,
    /// Rows written.
    pub rows: u32,
    /// First row cast (halo included).
    pub cast_row0: u32,
    /// Rows cast.
    pub cast_rows: u32,
}

/// The most bytes one band's buffer may hold on a GPU with storage bindings of `max_binding`
/// bytes and 2-D textures of `max_texture_dim` texels: a band's samples also fill a texture of
/// [`crate::synth::gpu::raycast::TEX_WIDTH`] texels a row (16 B each), at most `max_texture_dim`
/// tall, which is the tighter bound on adapters with large bindings.
pub fn band_budget_bytes(max_binding: u64, max_texture_dim: u32) -> u64 {
    let texture_bytes = crate::synth::gpu::raycast::TEX_WIDTH as u64 * max_texture_dim as u64 * 16;
    max_binding.min(texture_bytes)
}

/// Splits `height` rows into bands whose buffers stay within `max_binding` bytes: samples
/// (`ss²` × 16 B per pixel, plus padding to a whole texture row), truth (48 B), irradiance (4 B, halo included) and every frame's
/// packed output. Bands are a multiple of 4 rows, so packed words never straddle bands.
pub fn plan_bands(
    width: u32,
    height: u32,
    ss: u32,
    frames: u32,
    bits: u32,
    radius: u32,
    max_binding: u64,
) -> Vec<Band> {
    plan_bands_with_bounces(width, height, ss, frames, bits, radius, 0, max_binding)
}

/// [`plan_bands`] with `bounces` interreflection samples a pixel (16 B each) in a buffer of
/// their own.
#[expect(
    clippy::too_many_arguments,
    reason = "plan_bands' arguments and one more"
)]
pub fn plan_bands_with_bounces(
    width: u32,
    height: u32,
    ss: u32,
    frames: u32,
    bits: u32,
    radius: u32,
    bounces: u32,
    max_binding: u64,
) -> Vec<Band> {
    let w = width as u64;
    let per_pixel = [
        (ss * ss) as u64 * 16,
        48,
        4,
        frames as u64 * if bits == 8 { 1 } else { 2 },
        bounces as u64 * 16,
    ];
    let worst = *per_pixel.iter().max().unwrap();
    // Cast rows include 2·radius halo rows. The samples buffer is padded to a whole row of
    // the samples texture (`gpu::raycast::TEX_WIDTH` samples), which is held back here.
    let padding = crate::synth::gpu::raycast::TEX_WIDTH as u64 * 16;
    let cast_rows_max = (max_binding.saturating_sub(padding) / (worst * w)).max(1);
    let rows_max = (cast_rows_max.saturating_sub(2 * radius as u64) / 4 * 4).max(4) as u32;
    let mut bands = Vec::new();
    let mut row0 = 0;
    while row0 < height {
        let rows = rows_max.min(height - row0);
        let cast_row0 = row0.saturating_sub(radius);
        let cast_end = (row0 + rows + radius).min(height);
        bands.push(Band {
            row0,
            rows,
            cast_row0,
            cast_rows: cast_end - cast_row0,
        });
        row0 += rows;
    }
    bands
}

/// Renders `scene` (its pattern set, in canonical order) on `gpu`, or on the CPU twins when
/// `gpu` is `None`. `progress` is called with (steps done, steps in all).
pub fn render(
    scene: &Scene,
    gpu: Option<&GpuContext>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Rendered> {
    let t_start = Instant::now();
    let mut timings = RenderTimings::default();
    let t = Instant::now();
    let bvh = Bvh::build(&scene.mesh);
    timings.bvh_s = t.elapsed().as_secs_f64();
    let mut out = render_with_bvh(scene, &bvh, gpu, progress)?;
    out.timings.bvh_s = timings.bvh_s;
    out.timings.total_s = t_start.elapsed().as_secs_f64();
    Ok(out)
}

/// [`render`] with a BVH built beforehand (benchmarks reuse one).
pub fn render_with_bvh(
    scene: &Scene,
    bvh: &Bvh,
    gpu: Option<&GpuContext>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Rendered> {
    let t_start = Instant::now();
    let mut timings = RenderTimings::default();
    let rig = &scene.rig;
    let (w, h) = (rig.camera.width, rig.camera.height);
    let task = crate::progress::Task::new(
        &format!(
            "synthesizing {w}x{h} px, {} frames, {} triangles",
            scene.patterns.frames().len(),
            scene.mesh.triangles.len()
        ),
        "steps",
        0,
    );
    let outer = progress;
    let progress: &mut dyn FnMut(u64, u64) = &mut |done, all| {
        task.set(done, all);
        outer(done, all)
    };
    let ss = scene.file.supersampling;
    let sensor = &scene.file.sensor;
    let light = &scene.file.light;
    let roles = scene.patterns.frames();
    let bits = sensor.bit_depth;
    let (radius, weights) = blur_taps(sensor.blur_px);
    let max_binding = gpu.map_or(128 << 20, |g| {
        band_budget_bytes(g.max_binding_bytes(), g.limits.max_texture_dimension_2d)
    });
    // Sensor planes per frame: one (gray, Bayer mosaic) or a channel each (RGB), plane
    // `q` is channel `q % channels` of frame `q / channels`.
    let color = sensor.color()?;
    let plane_gains = crate::synth::params::plane_gains(color, sensor.channel_gains);
    let channels = plane_gains.len();
    let planes = roles.len() * channels;
    // `[material] subsurface`: the spread's reach widens each band's halo.
    let subsurface = scene.file.material.subsurface;
    let footprint_mm = rig.camera_footprint_mm();
    let reach = subsurface.map_or(0, |s| s.reach_px(footprint_mm));
    // `[material] interreflection`: bounce samples per pixel, cast once per band.
    let bounce_samples = scene.file.material.interreflection.map_or(0, |i| i.samples);
    let bands = plan_bands_with_bounces(
        w,
        h,
        ss,
        planes as u32,
        bits,
        radius + reach,
        bounce_samples,
        max_binding,
    );
    let steps = bands.len() as u64 * (1 + planes as u64);
    let mut done = 0u64;

    let t = Instant::now();
    let patterns: Vec<Vec<[f32; 2]>> = roles
        .iter()
        .map(|&r| pattern_profiles(&scene.patterns, r, light.projector_blur_px))
        .collect();
    let shade_params = ShadeParams {
        width: w,
        rows: 0,
        samples: ss * ss,
        grid_width: 0,
        proj_width: rig.projector.width,
        proj_height: rig.projector.height,
        white_e: light.white_level * sensor.full_well_e,
        ambient_e: light.ambient_level * sensor.full_well_e,
        black_level: light.projector_black_level,
        gamma: light.projector_gamma,
        _pad: [0; 2],
    };
    let (vignetting, vignetting_centre_px) = crate::synth::params::vignetting_params(
        sensor.vignetting,
        w,
        h,
        rig.camera.principal_px.x,
        rig.camera.principal_px.y,
    );
    let seed32 = (scene.file.seed as u32) ^ cpu::sensor::pcg((scene.file.seed >> 32) as u32);
    let full_dn = ((1u32 << bits) - 1) as f32;
    // A channel of an RGB frame has its own noise key.
    let plane_key = |q: usize| {
        let key = cpu::sensor::frame_key(seed32, (q / channels) as u32);
        if channels == 1 {
            key
        } else {
            cpu::sensor::pcg(key ^ cpu::sensor::pcg((q % channels) as u32 + 1))
        }
    };
    let sensor_params = |band: &Band, plane: usize, per: u32| SensorParams {
        width: w,
        height: h,
        row0: band.row0,
        rows: band.rows,
        irr_row0: band.cast_row0,
        irr_rows: band.cast_rows,
        radius,
        bits,
        key: plane_key(plane),
        noise: sensor.noise as u32,
        out_offset: plane as u32 * (band.rows * w).div_ceil(per),
        words: (band.rows * w).div_ceil(per),
        grid_width: 0,
        full_dn,
        dn_per_e: full_dn / sensor.full_well_e,
        read_noise_e: sensor.read_noise_e,
        vignetting,
        vignetting_centre_px,
        gains: plane_gains[plane % channels],
        weights,
    };
    let per = if bits == 8 { 4 } else { 2 };
    // The band buffers and textures are taken from the context's pools for the band, so
    // renders sharing one context each work in their own.
    let gpu_state = match gpu {
        Some(ctx) => {
            let mesh = GpuMesh::upload(ctx, bvh, &scene.albedo, scene.textures.as_ref())?;
            let pattern_bufs = patterns
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    crate::synth::gpu::shade::PatternTexture::upload(
                        ctx,
                        &format!("gcls.shade.pattern{k}"),
                        p,
                        rig.projector.width,
                        rig.projector.height,
                    )
                })
                .collect::<Result<Vec<_>>>()?;
            ctx.wait("pattern upload")?;
            Some((ctx, mesh, pattern_bufs))
        }
        None => None,
    };
    timings.patterns_s = t.elapsed().as_secs_f64();

    let npx = (w * h) as usize;
    // Frames at the stack's own sample type (8-bit stacks never pass through u16), zeroed by
    // the allocator (untouched pages, marked for huge pages: `crate::mem::zeroed`), so that
    // the parallel passes that write them also take their first-touch page faults in
    // parallel, a few per frame.
    let mut frames: Vec<Samples> = (0..planes)
        .map(|_| {
            if bits == 8 {
                Samples::U8(crate::mem::zeroed(npx))
            } else {
                Samples::U16(crate::mem::zeroed(npx))
            }
        })
        .collect();
    let mut truth = Truth {
        width: w,
        height: h,
        xyz: vec![[0.0; 3]; npx],
        normal: vec![[0.0; 3]; npx],
        projector_uv: vec![[0.0; 2]; npx],
        mask: vec![0; npx],
    };
    for band in &bands {
        crate::interrupt::check()?;
        let cast = RaycastParams::new(rig, ss, band.cast_row0, band.cast_rows);
        let mut sp = shade_params;
        sp.rows = band.cast_rows;
        let sub = subsurface.map(|s| {
            crate::synth::params::SubsurfaceParams::new(&s, footprint_mm, w, band.cast_rows)
        });
        // Offset of the written rows inside the cast rows (truth vectors).
        let core = ((band.row0 - band.cast_row0) * w) as usize
            ..((band.row0 - band.cast_row0 + band.rows) * w) as usize;
        // The band's rows of every frame, written in place.
        let pixels = (band.rows * w) as usize;
        let first = (band.row0 * w) as usize;
        match &gpu_state {
            Some((ctx, mesh, pattern_bufs)) => {
                let t = Instant::now();
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                let geo = crate::synth::gpu::raycast::raycast_band(ctx, mesh, cast, &mut enc)?;
                ctx.queue.submit([enc.finish()]);
                // The bounce samples, with the geometry.
                let bounces = if bounce_samples > 0 {
                    let mut enc = ctx.device.create_command_encoder(&Default::default());
                    let params = crate::synth::params::InterreflectParams::new(
                        rig,
                        band.cast_row0,
                        band.cast_rows,
                    );
                    let b = crate::synth::gpu::interreflect::interreflect(
                        ctx,
                        mesh,
                        params,
                        bounce_samples,
                        &geo.truth,
                        &mut enc,
                    )?;
                    ctx.queue.submit([enc.finish()]);
                    Some(b)
                } else {
                    None
                };
                ctx.wait("raycast")?;
                timings.geometry_s += t.elapsed().as_secs_f64();
                done += 1;
                progress(done, steps);
                let t = Instant::now();
                // Without camera blur, subsurface spread or bounce samples the sensor pass
                // shades its own pixels.
                let irr = if radius > 0 || sub.is_some() || bounces.is_some() {
                    Some(crate::synth::gpu::sensor::Irradiance::new(ctx, geo.pixels)?)
                } else {
                    None
                };
                let sub_pass =
                    sub.map(|_| crate::synth::gpu::subsurface::Subsurface::new(ctx, geo.pixels));
                let words_per_frame = (band.rows * w).div_ceil(per) as u64;
                let out =
                    ctx.pooled_storage("gcls.sensor.out", words_per_frame * 4 * planes as u64);
                for q in 0..planes {
                    let pattern = &pattern_bufs[q / channels];
                    let mut enc = ctx.device.create_command_encoder(&Default::default());
                    let params = sensor_params(band, q, per);
                    let input = match &irr {
                        Some(irr) => {
                            crate::synth::gpu::shade::shade_with_bounces(
                                ctx,
                                sp,
                                &geo.samples.view,
                                pattern,
                                bounces.as_ref().map(|b| (&b.view, bounce_samples)),
                                irr.buffer(),
                                &mut enc,
                            )?;
                            if let (Some(p), Some(pass)) = (sub, &sub_pass) {
                                pass.encode(ctx, p, &geo.truth, irr.buffer(), &mut enc)?;
                            }
                            crate::synth::gpu::sensor::Input::Irradiance(irr)
                        }
                        None => crate::synth::gpu::sensor::Input::Shaded(
                            crate::synth::gpu::sensor::ShadeIn {
                                params: sp,
                                samples: &geo.samples.view,
                                pattern,
                            },
                        ),
                    };
                    crate::synth::gpu::sensor::sensor(ctx, params, input, &out, &mut enc)?;
                    ctx.queue.submit([enc.finish()]);
                    done += 1;
                    progress(done, steps);
                }
                ctx.wait("shade")?;
                timings.frames_s += t.elapsed().as_secs_f64();
                let t = Instant::now();
                // Unpacked straight from the mapped readback into the frames and the truth.
                let frame_bytes = words_per_frame as usize * 4;
                ctx.read_back_with(
                    "synthesis readback",
                    &[
                        (&out, frame_bytes as u64 * planes as u64),
                        (&geo.truth, geo.pixels * 48),
                    ],
                    |source, bytes| {
                        if source == 0 {
                            frames
                                .par_iter_mut()
                                .zip(bytes.par_chunks(frame_bytes))
                                .for_each(|(frame, packed)| {
                                    unpack(packed, frame, first..first + pixels)
                                });
                        } else {
                            let bytes = &bytes[core.start * 48..core.end * 48];
                            // Mapped ranges are 4-byte aligned, so this casts in place (the
                            // copy is a fallback, never taken).
                            match bytemuck::try_cast_slice::<u8, [f32; 4]>(bytes) {
                                Ok(vectors) => fill_truth(&mut truth, first, vectors),
                                Err(_) => fill_truth(
                                    &mut truth,
                                    first,
                                    &bytemuck::pod_collect_to_vec::<u8, [f32; 4]>(bytes),
                                ),
                            }
                        }
                    },
                )?;
                timings.readback_s += t.elapsed().as_secs_f64();
            }
            None => {
                let t = Instant::now();
                let (samples, truth_band) =
                    cpu::raycast::raycast_band(&cast, bvh, &scene.albedo, scene.textures.as_ref());
                let bounces = (bounce_samples > 0).then(|| {
                    let params = crate::synth::params::InterreflectParams::new(
                        rig,
                        band.cast_row0,
                        band.cast_rows,
                    );
                    cpu::interreflect::interreflect(
                        &params,
                        bvh,
                        &scene.albedo,
                        scene.textures.as_ref(),
                        bounce_samples,
                        &truth_band,
                    )
                });
                timings.geometry_s += t.elapsed().as_secs_f64();
                done += 1;
                progress(done, steps);
                let t = Instant::now();
                let params: Vec<SensorParams> =
                    (0..planes).map(|q| sensor_params(band, q, per)).collect();
                let plane_patterns: Vec<&[[f32; 2]]> = (0..planes)
                    .map(|q| patterns[q / channels].as_slice())
                    .collect();
                // The band's surface points laid out once for every frame's spread.
                let spread = sub
                    .as_ref()
                    .map(|p| cpu::subsurface::Spread::new(p, &truth_band));
                let effects = CpuEffects {
                    subsurface: spread.as_ref(),
                    bounces: bounces.as_deref().map(|b| (b, bounce_samples as usize)),
                };
                match band_frames(&mut frames, first..first + pixels) {
                    BandFrames::U8(outs) => {
                        cpu_frames(&params, &sp, &samples, &plane_patterns, &effects, outs)
                    }
                    BandFrames::U16(outs) => {
                        cpu_frames(&params, &sp, &samples, &plane_patterns, &effects, outs)
                    }
                }
                done += planes as u64;
                progress(done, steps);
                timings.frames_s += t.elapsed().as_secs_f64();
                fill_truth(
                    &mut truth,
                    first,
                    bytemuck::cast_slice(&truth_band[core.start * 3..core.end * 3]),
                );
            }
        }
    }
    timings.per_frame_s = timings.frames_s / roles.len().max(1) as f64;
    // RGB: the planes interleaved into 3-channel frames; the stack holds their luma, as the
    // stack reader converts the written RGB PNGs.
    let color_frames = (channels == 3).then(|| interleave_rgb(&frames, npx));
    if let Some(rgb) = &color_frames {
        frames = rgb.iter().map(crate::stack::rgb_to_luma).collect();
    }
    if let Some(quality) = scene.file.sensor.jpeg_quality {
        // JPEG artefacts, on the host for the frames of either twin.
        frames.par_iter_mut().try_for_each(|f| match f {
            Samples::U8(v) => jpeg_roundtrip(v, w, h, quality),
            Samples::U16(_) => Err(crate::Error::param(
                "sensor.jpeg_quality",
                "JPEG frames need an 8-bit sensor",
            )),
        })?;
    }
    let camera = CameraInfo {
        width: w,
        height: h,
        bit_depth: bits,
    };
    let stack = Stack {
        manifest: Manifest {
            format: crate::stack::FORMAT.to_string(),
            version: 1,
            camera,
            pattern: scene.patterns.clone(),
            frames: roles
                .iter()
                .enumerate()
                .map(|(k, &role)| FrameEntry {
                    file: format!("{k:02}_{}.png", role_stem(role)),
                    role,
                })
                .collect(),
        },
        frames,
    };
    let truth_rays = if ss % 2 == 1 { 0 } else { 1 };
    let camera_rays = bands
        .iter()
        .map(|b| (b.cast_rows * w) as u64 * (ss as u64 * ss as u64 + truth_rays))
        .sum();
    timings.total_s = t_start.elapsed().as_secs_f64();
    Ok(Rendered {
        stack,
        truth,
        timings,
        device: gpu.map_or_else(|| "cpu".to_string(), |g| g.describe()),
        camera_rays,
        color_frames,
    })
}

/// The RGB frames of sensor planes `planes` (red, green and blue of each frame in turn),
/// `pixels` a plane, interleaved (R, G, B per pixel).
fn interleave_rgb(planes: &[Samples], pixels: usize) -> Vec<Samples> {
    fn mix<T: Copy + Default + Send + Sync>(c: [&[T]; 3], pixels: usize) -> Vec<T> {
        let mut v = vec![T::default(); 3 * pixels];
        v.par_chunks_mut(3).enumerate().for_each(|(i, px)| {
            px.copy_from_slice(&[c[0][i], c[1][i], c[2][i]]);
        });
        v
    }
    planes
        .par_chunks(3)
        .map(|c| match c {
            [Samples::U8(r), Samples::U8(g), Samples::U8(b)] => Samples::U8(mix([r, g, b], pixels)),
            [Samples::U16(r), Samples::U16(g), Samples::U16(b)] => {
                Samples::U16(mix([r, g, b], pixels))
            }
            _ => unreachable!("three planes of one sample type"),
        })
        .collect()
}

fn role_stem(role: FrameRole) -> String {
    match role {
        FrameRole::White => "white".into(),
        FrameRole::Black => "black".into(),
        FrameRole::Gray { axis, bit, inverse } => {
            format!(
                "{}_gray{bit:02}{}",
                axis.name(),
                if inverse { "_inv" } else { "" }
            )
        }
        FrameRole::Line { axis, shift } => format!("{}_line{shift:02}", axis.name()),
    }
}

/// Unpacks the little-endian packed words `bytes` (4 samples per word at 8 bits, 2 otherwise)
/// into samples `range` of `frame`.
fn unpack(bytes: &[u8], frame: &mut Samples, range: std::ops::Range<usize>) {
    let n = range.len();
    match frame {
        Samples::U8(v) => v[range].copy_from_slice(&bytes[..n]),
        Samples::U16(v) => {
            for (o, b) in v[range].iter_mut().zip(bytes[..2 * n].chunks_exact(2)) {
                *o = u16::from_le_bytes([b[0], b[1]]);
            }
        }
    }
}

/// Samples `range` of every frame, all of one sample type.
enum BandFrames<'a> {
    U8(Vec<&'a mut [u8]>),
    U16(Vec<&'a mut [u16]>),
}

fn band_frames(frames: &mut [Samples], range: std::ops::Range<usize>) -> BandFrames<'_> {
    if matches!(frames.first(), Some(Samples::U16(_))) {
        BandFrames::U16(
            frames
                .iter_mut()
                .map(|f| match f {
                    Samples::U16(v) => &mut v[range.clone()],
                    Samples::U8(_) => unreachable!("one sample type"),
                })
                .collect(),
        )
    } else {
        BandFrames::U8(
            frames
                .iter_mut()
                .map(|f| match f {
                    Samples::U8(v) => &mut v[range.clone()],
                    Samples::U16(_) => unreachable!("one sample type"),
                })
                .collect(),
        )
    }
}

/// The `[material]` effects of a band on the CPU twins.
struct CpuEffects<'a> {
    /// The subsurface spread over the band's surface points.
    subsurface: Option<&'a cpu::subsurface::Spread<'a>>,
    /// The interreflection samples and their number per pixel.
    bounces: Option<(&'a [Vec4], usize)>,
}

/// The shading and sensor passes of every frame of a band on the CPU twins, into `outs`: in
/// one sweep over the samples without camera blur or subsurface spread, else frame by frame
/// through the irradiance (spread by `subsurface`'s parameters over the band's truth vectors
/// when set).
fn cpu_frames<T: cpu::sensor::Dn>(
    params: &[SensorParams],
    sp: &ShadeParams,
    samples: &[Vec4],
    patterns: &[&[[f32; 2]]],
    effects: &CpuEffects<'_>,
    outs: Vec<&mut [T]>,
) {
    let plain = effects.subsurface.is_none() && effects.bounces.is_none();
    if params.first().is_some_and(|p| p.radius == 0) && plain {
        let frames: Vec<(SensorParams, &[[f32; 2]])> = params
            .iter()
            .zip(patterns)
            .map(|(p, pattern)| (*p, *pattern))
            .collect();
        cpu::sensor::sensor_shaded(&frames, sp, samples, outs);
    } else {
        for ((p, pattern), out) in params.iter().zip(patterns).zip(outs) {
            let mut irr = cpu::shade::shade(sp, samples, pattern);
            if let Some((bounces, n)) = effects.bounces {
                cpu::shade::add_bounces(sp, bounces, n, pattern, &mut irr);
            }
            if let Some(spread) = effects.subsurface {
                spread.apply(&mut irr);
            }
            cpu::sensor::sensor(p, &irr, out);
        }
    }
}

/// Writes the truth of the pixels from `first` on (three vectors a pixel), in parallel.
fn fill_truth(truth: &mut Truth, first: usize, vectors: &[[f32; 4]]) {
    let n = vectors.len() / 3;
    let r = first..first + n;
    truth.mask[r.clone()]
        .par_iter_mut()
        .zip(&mut truth.xyz[r.clone()])
        .zip(&mut truth.normal[r.clone()])
        .zip(&mut truth.projector_uv[r])
        .zip(vectors.par_chunks_exact(3))
        .for_each(|((((m, xyz), normal), uv), v)| {
            let mask = v[0][3].to_bits();
            let hit = mask & MASK_HIT != 0;
            let nan = f32::NAN;
            *m = mask as u8;
            (*xyz, *normal) = if hit {
                ([v[0][0], v[0][1], v[0][2]], [v[1][0], v[1][1], v[1][2]])
            } else {
                ([nan; 3], [nan; 3])
            };
            let in_front = hit && mask & MASK_IN_FRONT != 0;
            *uv = if in_front {
                [v[2][0], v[2][1]]
            } else {
                [nan; 2]
            };
        });
}

/// What `truth/truth.json` says about a rendered scan.
#[derive(Clone, Debug, Serialize)]
pub struct TruthManifest<'a> {
    /// Always `"gcls-truth"`.
    pub format: &'static str,
    /// Format version, 1.
    pub version: u32,
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Files and what they hold.
    pub files: Vec<(&'static str, &'static str)>,
    /// Valid (hit and lit) pixels.
    pub lit_pixels: u64,
    /// The scene file as rendered (preset expanded).
    pub scene: &'a crate::scene::SceneFile,
    /// Device and timings.
    pub device: &'a str,
    /// Timings (s).
    pub timings: &'a RenderTimings,
}

/// Compresses an 8-bit gray frame (`width`×`height`, row-major) to JPEG at `quality`
/// (1..=100) and decodes it back in place: the artefacts a JPEG-saving camera adds.
pub fn jpeg_roundtrip(v: &mut [u8], width: u32, height: u32, quality: u8) -> Result<()> {
    let err = |e: image::ImageError| {
        crate::Error::param("sensor.jpeg_quality", format!("JPEG round trip: {e}"))
    };
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality)
        .encode(v, width, height, image::ExtendedColorType::L8)
        .map_err(err)?;
    let img = image::load_from_memory_with_format(&buf, image::ImageFormat::Jpeg)
        .map_err(err)?
        .to_luma8();
    v.copy_from_slice(img.as_raw());
    Ok(())
}

/// Writes the stack (PNG frames, `stack.json`) and its ground truth under `truth/` into
/// directory `out`, atomically (assembled under a temporary name, then renamed). The frames and
/// the truth files are encoded and written at the same time on the rayon pool (each frame and
/// each truth file one task); the XYZ and normal maps are written from the truth in place.
pub fn write(
    rendered: &Rendered,
    scene: &Scene,
    out: &std::path::Path,
) -> Result<std::path::PathBuf> {
    use crate::io;
    let dir = io::OutputDir::create(out)?;
    let t = &rendered.truth;
    let truth_dir = dir.subdir("truth")?;
    let (w, h) = (t.width, t.height);
    let (wu, hu) = (w as u64, h as u64);
    let td = &truth_dir;
    let frames = || match &rendered.color_frames {
        Some(rgb) => rendered.stack.write_rgb_into(&dir, rgb),
        None => rendered.stack.write_into(&dir),
    };
    type Job<'a> = Box<dyn Fn() -> Result<()> + Send + Sync + 'a>;
    let uv = |k: usize| t.projector_uv.iter().map(|p| p[k]).collect::<Vec<f32>>();
    let jobs: Vec<Job> = vec![
        Box::new(|| {
            let xyz: &[f32] = bytemuck::cast_slice(&t.xyz);
            io::write_npy_nd(&td.join("xyz.npy"), &[hu, wu, 3], xyz)
        }),
        Box::new(|| {
            let normal: &[f32] = bytemuck::cast_slice(&t.normal);
            io::write_npy_nd(&td.join("normal.npy"), &[hu, wu, 3], normal)
        }),
        Box::new(|| {
            let height = t.height_mm();
            io::write_npy(&td.join("height.npy"), w, h, &height)?;
            io::write_tiff_f32(&td.join("height.tiff"), w, h, &height)
        }),
        Box::new(|| {
            let u = uv(0);
            io::write_npy(&td.join("projector_u.npy"), w, h, &u)?;
            io::write_tiff_f32(&td.join("projector_u.tiff"), w, h, &u)
        }),
        Box::new(|| {
            let v = uv(1);
            io::write_npy(&td.join("projector_v.npy"), w, h, &v)?;
            io::write_tiff_f32(&td.join("projector_v.tiff"), w, h, &v)
        }),
        Box::new(|| io::write_png_gray8(&td.join("mask.png"), w, h, &t.mask)),
    ];
    let (a, b) = rayon::join(frames, || jobs.par_iter().try_for_each(|job| job()));
    a?;
    b?;
    let lit = (0..t.mask.len()).filter(|&i| t.lit(i)).count() as u64;
    io::write_json(
        &truth_dir.join("truth.json"),
        &TruthManifest {
            format: "gcls-truth",
            version: 1,
            width: w,
            height: h,
            files: vec![
                ("xyz.npy", "world position of the pixel-centre hit, H×W×3 f32, mm, NaN without a hit"),
                ("normal.npy", "geometric normal facing the camera, H×W×3 f32, NaN without a hit"),
                ("height.npy / height.tiff", "height above the reference plane Z = 0, f32, mm, NaN without a hit"),
                ("projector_u.npy / .tiff", "projector column coordinate of the hit, f32, projector px (column c spans [c, c+1)), NaN without a hit or behind the projector"),
                ("projector_v.npy / .tiff", "projector row coordinate of the hit, f32, projector px, NaN likewise"),
                ("mask.png", "8-bit mask bits: 1 hit, 2 sees the projector (not shadowed, facing it), 4 inside the projector frame, 8 in front of the projector; lit = 1|2|4"),
            ],
            lit_pixels: lit,
            scene: &scene.file,
            device: &rendered.device,
            timings: &rendered.timings,
        },
    )?;
    dir.commit()
}
