//! Height measurement with a pixel-to-pixel calibration (paper 002, eq. 2 and Fig. 6): per
//! camera pixel `L = code − code_ref` (projector px), `h = L·S/(d + L)` (mm) and, where the
//! calibration has exploding vectors, the world point `X0 + h·V` (mm). The math runs in the
//! `measure` kernel (shaders/measure.wgsl) or its CPU twin (src/measure/cpu.rs).
//!
//! Mask reasons ([`MEASURE_REASONS`]): 0 valid; 1 the decode of this stack masked the pixel
//! (see `decode::MASK_REASONS` in the decode's own outputs); 2 the calibration is invalid there
//! (its `reason` plane ≠ 0); 3 `d + L = 0` or another non-finite height.
//!
//! `gcls measure` writes `height.tiff` / `height.npy` (f32 mm, NaN where masked), `height.png`
//! (16-bit: 0 masked, else `h = offset_mm + (value − 1)·scale_mm`, both in `summary.json`),
//! `mask.png`, `xyz.npy` (H×W×3 f32 world mm, NaN where no point; with exploding vectors),
//! `points.ply` (binary little-endian; x, y, z float mm, intensity float = the
//! white frame in LSB; without exploding vectors x, y are camera pixel centres in px, as its
//! header comment says), `preview.png` and `summary.json`.

pub mod cpu;
pub mod gpu;
pub mod params;

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::calibrate::Calibration;
use crate::decode::{DecodeConfig, Timings};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::measure::params::HeightTimings;
use crate::stack::BandReader;

/// Measurement mask reasons. Must be kept in sync with shaders/measure.wgsl.
pub const MEASURE_REASONS: [(u8, &str); 4] = [
    (0, "valid"),
    (1, "decode_invalid"),
    (2, "calibration_invalid"),
    (3, "non_finite"),
];

/// The calibration as the kernel reads it: (d, S, code_ref, 1 valid / 0 invalid) per pixel and
/// the exploding vectors (X0_x, X0_y, V_x, V_y), NaN where they are invalid.
pub struct HeightInputs {
    /// (d, S, code_ref, valid) per pixel.
    pub calib: Vec<[f32; 4]>,
    /// (X0_x, X0_y, V_x, V_y) per pixel, where the calibration has exploding vectors.
    pub ev: Option<Vec<[f32; 4]>>,
}

impl HeightInputs {
    /// Packs `cal` for the kernel.
    pub fn new(cal: &Calibration) -> Self {
        let n = cal.pixels();
        let calib = (0..n)
            .into_par_iter()
            .map(|i| {
                let ok = cal.reason[i] == 0;
                [
                    cal.d_px[i],
                    cal.s_mm[i],
                    cal.code_ref_px[i],
                    if ok { 1.0 } else { 0.0 },
                ]
            })
            .collect();
        let ev = match (&cal.x0_mm, &cal.v, &cal.xyz_reason) {
            (Some(x0), Some(v), Some(r)) => Some(
                (0..n)
                    .into_par_iter()
                    .map(|i| {
                        if r[i] == 0 {
                            [x0[3 * i], x0[3 * i + 1], v[3 * i], v[3 * i + 1]]
                        } else {
                            [f32::NAN; 4]
                        }
                    })
                    .collect(),
            ),
            _ => None,
        };
        HeightInputs { calib, ev }
    }
}

/// A measured height map and point cloud.
#[derive(Clone, Debug)]
pub struct MeasureOutput {
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Height above the reference plane (mm), NaN where masked.
    pub height_mm: Vec<f32>,
    /// See [`MEASURE_REASONS`].
    pub mask: Vec<u8>,
    /// World points (mm, 3 per pixel), where the calibration has exploding vectors; NaN where
    /// masked or where the exploding vectors are invalid.
    pub xyz_mm: Option<Vec<f32>>,
}

/// Measures `code` (projector px along the calibration axis, NaN where the decode is invalid)
/// on `gpu` or the CPU.
pub fn measure_codes(
    width: u32,
    height: u32,
    inputs: &HeightInputs,
    code: &[f32],
    gpu: Option<&GpuContext>,
    timings: &mut HeightTimings,
) -> Result<MeasureOutput> {
    let points = match gpu {
        Some(ctx) => crate::measure::gpu::measure(
            ctx,
            width as usize,
            code,
            &inputs.calib,
            inputs.ev.as_deref(),
            timings,
        )?,
        None => {
            let t = Instant::now();
            let p = crate::measure::cpu::measure(code, &inputs.calib, inputs.ev.as_deref());
            timings.kernel_s += t.elapsed().as_secs_f64();
            p
        }
    };
    Ok(unpack(width, height, &points, inputs.ev.is_some()))
}

/// Measures a stack held in memory (its frames borrowed) with `cal`: decodes it with the default thresholds (as
/// `gcls measure` does), keeps the codes of valid pixels along the calibration's axis and runs
/// the height kernel. `calib_name` names the calibration in errors (its file, or how it was
/// made). The in-memory twin of [`run`], without its files.
pub fn measure_stack(
    stack: &crate::stack::StackView,
    cal: &Calibration,
    calib_name: &Path,
    gpu: Option<&GpuContext>,
) -> Result<(crate::decode::DecodeOutput, MeasureOutput)> {
    let cam = stack.manifest.camera;
    if (cam.width, cam.height) != (cal.width, cal.height) {
        return Err(Error::Calibration {
            path: calib_name.to_path_buf(),
            message: format!(
                "calibrated for {}x{} px, but the stack is {}x{} px",
                cal.width, cal.height, cam.width, cam.height
            ),
        });
    }
    let axis = cal.axis.ok_or_else(|| Error::Calibration {
        path: calib_name.to_path_buf(),
        message: "the header names no axis".into(),
    })?;
    if stack.manifest.pattern.axis(axis).is_none() {
        return Err(Error::Calibration {
            path: calib_name.to_path_buf(),
            message: format!(
                "calibrated along {}, but the stack does not code that axis",
                axis.name()
            ),
        });
    }
    let dec = crate::decode::decode_view(
        stack,
        &DecodeConfig::default(),
        gpu,
        &mut Timings::default(),
    )?;
    let maps = dec.axis(axis).expect("axis checked");
    let code: Vec<f32> = (0..dec.mask.len())
        .into_par_iter()
        .map(|i| {
            if dec.mask[i] == 0 {
                maps.coord_px[i]
            } else {
                f32::NAN
            }
        })
        .collect();
    let out = measure_codes(
        cal.width,
        cal.height,
        &HeightInputs::new(cal),
        &code,
        gpu,
        &mut HeightTimings::default(),
    )?;
    Ok((dec, out))
}

/// Splits the kernel's (X, Y, h, reason) output into maps.
pub fn unpack(width: u32, height: u32, points: &[[f32; 4]], has_xyz: bool) -> MeasureOutput {
    MeasureOutput {
        width,
        height,
        height_mm: points.par_iter().map(|p| p[2]).collect(),
        mask: points.par_iter().map(|p| p[3].to_bits() as u8).collect(),
        xyz_mm: has_xyz.then(|| {
            points
                .par_iter()
                .flat_map_iter(|p| [p[0], p[1], p[2]])
                .collect()
        }),
    }
}

/// Scale and offset of the 16-bit height PNG.
#[derive(Clone, Debug, Serialize)]
pub struct Png16Scale {
    /// Height of PNG value 0 (mm).
    pub offset_mm: f64,
    /// Height of one PNG step (mm).
    pub scale_mm: f64,
    /// The formula from PNG value to height, in words.
    pub formula: String,
}

/// Height statistics and timings of `gcls measure`.
#[derive(Clone, Debug, Serialize)]
pub struct MeasureSummary {
    /// The stack directory.
    pub stack: String,
    /// The calibration file.
    pub calibration: String,
    /// The device that ran the kernels (`gpu` or `cpu`).
    pub device: String,
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Fraction of the pixels with a height.
    pub valid_fraction: f64,
    /// Pixels per reason, by name.
    pub counts: std::collections::BTreeMap<String, u64>,
    /// Smallest height (mm).
    pub height_min_mm: f64,
    /// Largest height (mm).
    pub height_max_mm: f64,
    /// Mean height (mm).
    pub height_mean_mm: f64,
    /// Points in the point cloud.
    pub points: u64,
    /// The point cloud's unit.
    pub point_units: String,
    /// Scale and offset of the 16-bit height PNG.
    pub png16: Png16Scale,
    /// Wall-clock seconds per phase.
    pub timings_s: MeasureTimings,
}

/// The line `gcls measure` prints (the output directory follows it).
impl std::fmt::Display for MeasureSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "measured {}x{} px on {}: {:.1} % valid, height {:.3}..{:.3} mm (mean {:.3}), {} points, {:.3} s",
            self.width,
            self.height,
            self.device,
            100.0 * self.valid_fraction,
            self.height_min_mm,
            self.height_max_mm,
            self.height_mean_mm,
            self.points,
            self.timings_s.total_s,
        )
    }
}

/// Wall-clock seconds per phase.
#[derive(Clone, Debug, Default, Serialize)]
pub struct MeasureTimings {
    /// Reading the stack (s).
    pub read_s: f64,
    /// Decoding it (s).
    pub decode_s: f64,
    /// Height and points.
    pub height: HeightTimings,
    /// Writing the outputs (s).
    pub write_s: f64,
    /// The whole command (s).
    pub total_s: f64,
}

/// Writes `points.ply`: binary little-endian, vertices x, y, z (float) and intensity (float).
/// `points` holds (x, y, z, intensity) per valid point.
pub fn write_ply(path: &Path, points: &[[f32; 4]], comment: &str) -> Result<()> {
    crate::io::write_atomic(path, |w| {
        let header = format!(
            "ply\nformat binary_little_endian 1.0\ncomment {comment}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float intensity\nend_header\n",
            points.len()
        );
        w.write_all(header.as_bytes())
            .map_err(|e| Error::io(path, e))?;
        w.write_all(bytemuck::cast_slice(points))
            .map_err(|e| Error::io(path, e))
    })
}

/// Decodes `stack_path`, measures it with the calibration file `calib_path` and writes the
/// outputs into the directory `out_dir`: the whole `gcls measure` command.
pub fn run(
    stack_path: &Path,
    calib_path: &Path,
    out_dir: &Path,
    gpu: Option<&GpuContext>,
) -> Result<(MeasureSummary, MeasureOutput)> {
    let t_all = Instant::now();
    let mut timings = MeasureTimings::default();
    let t = Instant::now();
    let cal = Calibration::read(calib_path)?;
    let reader = BandReader::open(stack_path)?;
    timings.read_s = t.elapsed().as_secs_f64();
    let manifest = reader.manifest.clone();
    let cam = manifest.camera;
    if (cam.width, cam.height) != (cal.width, cal.height) {
        return Err(Error::Calibration {
            path: calib_path.to_path_buf(),
            message: format!(
                "calibrated for {}x{} px, but the stack {} is {}x{} px",
                cal.width,
                cal.height,
                stack_path.display(),
                cam.width,
                cam.height
            ),
        });
    }
    let axis = cal.axis.ok_or_else(|| Error::Calibration {
        path: calib_path.to_path_buf(),
        message: "the header names no axis".into(),
    })?;
    if manifest.pattern.axis(axis).is_none() {
        return Err(Error::Calibration {
            path: calib_path.to_path_buf(),
            message: format!(
                "calibrated along {}, but the stack {} does not code that axis",
                axis.name(),
                stack_path.display()
            ),
        });
    }
    // The kernel's packed inputs replace the calibration's planes, which are not needed again:
    // only one copy of the calibration is held while the stack is decoded.
    let (cal_width, cal_height) = (cal.width, cal.height);
    let mut cal = cal;
    (cal.theta_rad, cal.theta_reason) = (None, None);
    (cal.pd_d_px, cal.pd_s_mm, cal.pd_residual_mm, cal.pd_reason) = (None, None, None, None);
    (cal.residual_mm, cal.planes_used) = (Vec::new(), Vec::new());
    let inputs = HeightInputs::new(&cal);
    drop(cal);
    let dir = crate::io::OutputDir::create(out_dir)?;
    let t = Instant::now();
    // Streamed: reading the frames overlaps decoding them (its time is in `decode_s`).
    // The white frame (for the point colours) is kept from the bands as they pass.
    let white_index = manifest.roles().white;
    let mut white = vec![0f32; (cam.width * cam.height) as usize];
    let (_, dec) = crate::decode::decode_bands(
        reader,
        crate::stack::stream_band_rows(cam),
        &DecodeConfig::default(),
        gpu,
        &mut Timings::default(),
        &mut |band, row0| {
            let first = (row0 * cam.width) as usize;
            let s = &band.frames[white_index];
            for (i, v) in white[first..first + band.pixels()].iter_mut().enumerate() {
                *v = s.get(i);
            }
        },
    )?;
    timings.decode_s = t.elapsed().as_secs_f64();
    let maps = dec.axis(axis).expect("axis checked");
    let code: Vec<f32> = (0..dec.mask.len())
        .into_par_iter()
        .map(|i| {
            if dec.mask[i] == 0 {
                maps.coord_px[i]
            } else {
                f32::NAN
            }
        })
        .collect();
    // The decoded maps are done with once the codes are out of them.
    drop(dec);
    let out = measure_codes(
        cal_width,
        cal_height,
        &inputs,
        &code,
        gpu,
        &mut timings.height,
    )?;
    drop((code, inputs));
    crate::interrupt::check()?;

    let t = Instant::now();
    let (w, h) = (out.width, out.height);
    let n = out.mask.len();
    let valid: Vec<usize> = (0..n).filter(|&i| out.mask[i] == 0).collect();
    let (mut lo, mut hi, mut sum) = (f64::INFINITY, f64::NEG_INFINITY, 0f64);
    for &i in &valid {
        let v = out.height_mm[i] as f64;
        lo = lo.min(v);
        hi = hi.max(v);
        sum += v;
    }
    if valid.is_empty() {
        (lo, hi) = (0.0, 0.0);
    }
    let scale = if hi > lo { (hi - lo) / 65534.0 } else { 1e-3 };
    let png: Vec<u16> = (0..n)
        .map(|i| {
            if out.mask[i] == 0 {
                (((out.height_mm[i] as f64 - lo) / scale).round() as i64 + 1).clamp(1, 65535) as u16
            } else {
                0
            }
        })
        .collect();
    let (units, points): (&str, Vec<[f32; 4]>) = match &out.xyz_mm {
        Some(xyz) => (
            "x y z in mm (world, Z up, reference plane Z = 0)",
            valid
                .iter()
                .filter(|&&i| xyz[3 * i].is_finite() && xyz[3 * i + 1].is_finite())
                .map(|&i| [xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2], white[i]])
                .collect(),
        ),
        None => (
            "x y in camera px (pixel centres; the calibration has no exploding vectors), z in mm",
            valid
                .iter()
                .map(|&i| {
                    [
                        (i as u32 % w) as f32 + 0.5,
                        (i as u32 / w) as f32 + 0.5,
                        out.height_mm[i],
                        white[i],
                    ]
                })
                .collect(),
        ),
    };
    let valid_count = valid.len();
    drop(valid);
    use crate::io::*;
    write_tiff_f32(&dir.path("height.tiff"), w, h, &out.height_mm)?;
    write_npy(&dir.path("height.npy"), w, h, &out.height_mm)?;
    write_png_gray16(&dir.path("height.png"), w, h, &png)?;
    drop(png);
    write_png_gray8(&dir.path("mask.png"), w, h, &out.mask)?;
    write_ply(&dir.path("points.ply"), &points, units)?;
    let point_count = points.len();
    drop(points);
    if let Some(xyz) = &out.xyz_mm {
        // The pixel grid of the point cloud (gcls errormap reads it): H×W×3, NaN where no point.
        let grid: Vec<f32> = (0..n)
            .into_par_iter()
            .flat_map_iter(|i| {
                if out.mask[i] == 0 && xyz[3 * i].is_finite() && xyz[3 * i + 1].is_finite() {
                    [xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]]
                } else {
                    [f32::NAN; 3]
                }
            })
            .collect();
        write_npy_nd(&dir.path("xyz.npy"), &[h as u64, w as u64, 3], &grid)?;
    }
    let c = crate::preview::false_colour_with(
        &out.height_mm,
        &out.mask,
        w,
        h,
        lo as f32,
        hi as f32,
        "height above the reference plane (mm)",
        &MEASURE_REASONS,
    );
    write_png_rgb8(&dir.path("preview.png"), c.width, c.height, &c.rgb)?;
    timings.write_s = t.elapsed().as_secs_f64();
    timings.total_s = t_all.elapsed().as_secs_f64();
    let device = gpu
        .map(|g| g.describe())
        .unwrap_or_else(|| format!("cpu ({} threads)", rayon::current_num_threads()));
    let summary = MeasureSummary {
        stack: crate::io::recorded_path(stack_path),
        calibration: crate::io::recorded_path(calib_path),
        device,
        width: w,
        height: h,
        valid_fraction: valid_count as f64 / n.max(1) as f64,
        counts: MEASURE_REASONS
            .iter()
            .map(|&(c, name)| {
                (
                    name.to_string(),
                    out.mask.iter().filter(|&&m| m == c).count() as u64,
                )
            })
            .collect(),
        height_min_mm: lo,
        height_max_mm: hi,
        height_mean_mm: sum / valid_count.max(1) as f64,
        points: point_count as u64,
        point_units: units.into(),
        png16: Png16Scale {
            offset_mm: lo,
            scale_mm: scale,
            formula: "h_mm = offset_mm + (value - 1) * scale_mm; value 0 = masked".into(),
        },
        timings_s: timings,
    };
    write_json(&dir.path("summary.json"), &summary)?;
    crate::interrupt::check()?;
    dir.commit()?;
    Ok((summary, out))
}

// ---------------------------------------------------------------------------------------------
// gcls bench height.

/// One path of the height benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct HeightBenchPath {
    /// The device (`gpu` or `cpu`).
    pub device: String,
    /// Best-of-`repeat` seconds for height + point cloud (kernel, with transfers on the GPU).
    pub seconds: f64,
    /// Throughput (Mpix/s).
    pub mpix_per_s: f64,
    /// The phases of the best run.
    pub timings: HeightTimings,
}

/// The height benchmark's report.
#[derive(Clone, Debug, Serialize)]
pub struct HeightBenchReport {
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Runs of each path, the best kept.
    pub repeat: u32,
    /// The CPU model and its threads, as the other benchmarks name them.
    pub machine: String,
    /// The commit gcls was built from ([`crate::provenance::BUILD_COMMIT`]).
    pub commit: String,
    /// The CPU twin's path.
    pub cpu: HeightBenchPath,
    /// The GPU path, where an adapter ran.
    pub gpu: Option<HeightBenchPath>,
    /// Largest |h_gpu − h_cpu| (mm) and mask disagreements.
    pub max_height_difference_mm: Option<f64>,
    /// Pixels whose mask differs between GPU and CPU.
    pub mask_differences: Option<u64>,
}

/// The table `gcls bench height` prints ([`HeightBenchReport::table`]).
impl std::fmt::Display for HeightBenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.table())
    }
}

impl HeightBenchReport {
    /// A plain-text table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "height + point cloud, {}x{} ({:.1} Mpix), best of {}, {}, gcls at commit {}\n",
            self.width,
            self.height,
            (self.width * self.height) as f64 / 1e6,
            self.repeat,
            self.machine,
            self.commit
        );
        let mut row = |name: &str, p: &HeightBenchPath| {
            s += &format!(
                "{name:<5} {:>8.3} s {:>8.1} Mpix/s  (upload {:.3}, kernel {:.3}, readback {:.3})  {}\n",
                p.seconds, p.mpix_per_s, p.timings.upload_s, p.timings.kernel_s, p.timings.readback_s, p.device
            );
        };
        row("cpu", &self.cpu);
        if let Some(g) = &self.gpu {
            row("gpu", g);
        }
        if let (Some(d), Some(m)) = (self.max_height_difference_mm, self.mask_differences) {
            s += &format!("gpu vs cpu: max |dh| {d:.2e} mm, {m} mask differences\n");
        }
        s
    }
}

/// Times height + point cloud on a synthetic `width × height` calibration (d, S, X0, V varying
/// over the image, 1 % of pixels masked) and code map, CPU twin and GPU side by side.
pub fn bench(
    width: u32,
    height: u32,
    repeat: u32,
    gpu: Option<&GpuContext>,
) -> Result<HeightBenchReport> {
    let n = (width * height) as usize;
    let w = width as usize;
    let calib: Vec<[f32; 4]> = (0..n)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let valid = if i % 97 == 0 { 0.0 } else { 1.0 };
            [
                -180.0 - 0.001 * x,
                300.0 + 0.0005 * y,
                100.0 + 0.2 * x,
                valid,
            ]
        })
        .collect();
    let ev: Vec<[f32; 4]> = (0..n)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            [
                0.1 * x - 200.0,
                150.0 - 0.1 * y,
                0.0003 * x - 0.6,
                0.5 - 0.0003 * y,
            ]
        })
        .collect();
    let code: Vec<f32> = (0..n)
        .into_par_iter()
        .map(|i| {
            if i % 101 == 0 {
                f32::NAN
            } else {
                calib[i][2] - 10.0 - 5.0 * ((i % w) as f32 * 0.01).sin()
            }
        })
        .collect();
    let inputs = HeightInputs {
        calib,
        ev: Some(ev),
    };
    let run_path = |g: Option<&GpuContext>| -> Result<(HeightBenchPath, MeasureOutput)> {
        let mut best: Option<(f64, HeightTimings, MeasureOutput)> = None;
        for _ in 0..repeat.max(1) {
            let mut t = HeightTimings::default();
            let t0 = Instant::now();
            let out = measure_codes(width, height, &inputs, &code, g, &mut t)?;
            let s = t0.elapsed().as_secs_f64();
            if best.as_ref().is_none_or(|b| s < b.0) {
                best = Some((s, t, out));
            }
        }
        let (s, t, out) = best.expect("one run");
        let device = g
            .map(|g| g.describe())
            .unwrap_or_else(|| format!("cpu ({} threads)", rayon::current_num_threads()));
        Ok((
            HeightBenchPath {
                device,
                seconds: s,
                mpix_per_s: n as f64 / s / 1e6,
                timings: t,
            },
            out,
        ))
    };
    let (cpu, cpu_out) = run_path(None)?;
    let (gpu_path, diff, masks) = match gpu {
        Some(ctx) => {
            let (g, gout) = run_path(Some(ctx))?;
            let diff = (0..n)
                .into_par_iter()
                .filter(|&i| cpu_out.mask[i] == 0 && gout.mask[i] == 0)
                .map(|i| (cpu_out.height_mm[i] as f64 - gout.height_mm[i] as f64).abs())
                .reduce(|| 0.0, f64::max);
            let masks = (0..n).filter(|&i| cpu_out.mask[i] != gout.mask[i]).count() as u64;
            (Some(g), Some(diff), Some(masks))
        }
        None => (None, None, None),
    };
    Ok(HeightBenchReport {
        width,
        height,
        repeat,
        machine: crate::provenance::machine(),
        commit: crate::provenance::BUILD_COMMIT.into(),
        cpu,
        gpu: gpu_path,
        max_height_difference_mm: diff,
        mask_differences: masks,
    })
}
