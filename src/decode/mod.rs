//! Per-pixel decoding of GCLS stacks: the projector coordinate (px) of every camera pixel along
//! each coded axis, its standard uncertainty (px), the modulation, and a mask saying why a pixel
//! is invalid. The math runs in the `decode` kernel (shaders/decode.wgsl) or its CPU twin
//! ([`cpu`]); this module runs them, then the host passes on either device's output (the
//! stripe settling of [`passes::settle`], the jump test for mixed pixels of [`passes::flying`], the Gray edge
//! level of [`passes::edge`]), and writes the outputs. The thresholds, the output maps, the mask
//! reasons and the kernel's parameter block are in [`params`].
//!
//! The estimator (Gray code, line shift, stripe boundaries, settling, Gray edge level, finer
//! Gray bits, mixed pixels, pure Gray code) is derived in docs/algorithms.md, section
//! "Decoding"; what its rules change is measured in docs/robustness.md.

pub mod cpu;
pub mod gpu;
pub mod params;
pub mod passes;

use passes::{edge, flying, settle};

use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::error::Result;
use crate::gpu::GpuContext;
use crate::pattern::Axis;
use crate::stack::{BandReader, Manifest, Stack, StackView};

pub use params::{
    AxisMaps, DecodeConfig, DecodeFlags, DecodeOutput, DecodeParams, MaskReason, Thresholds,
    Timings, MASK_REASONS,
};

/// Accuracy of one axis of a decode against the true projector coordinates, over valid pixels.
#[derive(Clone, Debug, Serialize)]
pub struct Accuracy {
    /// The axis.
    pub axis: Axis,
    /// Valid pixels.
    pub valid_pixels: u64,
    /// Valid pixels over all pixels.
    pub valid_fraction: f64,
    /// RMS error over valid pixels (px).
    pub rms_error_px: f64,
    /// Largest error over valid pixels (px).
    pub max_error_px: f64,
    /// Valid pixels more than 0.5 px off: Gray-code or period errors.
    pub period_errors: u64,
    /// RMS of the reported standard uncertainty (px).
    pub rms_sigma_px: f64,
}

/// Compares `axis` of `out` with `truth` (projector px per camera pixel).
pub fn accuracy(out: &DecodeOutput, axis: Axis, truth: &[f32]) -> Accuracy {
    let m = out.axis(axis).expect("axis decoded");
    let (mut n, mut se, mut mx, mut big, mut ss) = (0u64, 0f64, 0f64, 0u64, 0f64);
    for i in 0..out.mask.len() {
        if out.mask[i] != 0 {
            continue;
        }
        let e = (m.coord_px[i] - truth[i]) as f64;
        n += 1;
        se += e * e;
        ss += (m.sigma_px[i] as f64).powi(2);
        mx = mx.max(e.abs());
        if e.abs() > 0.5 {
            big += 1;
        }
    }
    let nn = n.max(1) as f64;
    Accuracy {
        axis,
        valid_pixels: n,
        valid_fraction: n as f64 / out.mask.len().max(1) as f64,
        rms_error_px: (se / nn).sqrt(),
        max_error_px: mx,
        period_errors: big,
        rms_sigma_px: (ss / nn).sqrt(),
    }
}

/// Decodes `stack` on `gpu`, or on the CPU when `gpu` is `None`; adds to `timings`.
pub fn decode(
    stack: &Stack,
    config: &DecodeConfig,
    gpu: Option<&GpuContext>,
    timings: &mut Timings,
) -> Result<DecodeOutput> {
    decode_view(&stack.view(), config, gpu, timings)
}

/// [`decode`] of frames borrowed from the caller's memory (a [`StackView`]: a numpy array's
/// frames, say), without copying them into a [`Stack`]; the manifest must be valid and every
/// frame `width * height` samples of its bit depth's type.
pub fn decode_view(
    stack: &StackView,
    config: &DecodeConfig,
    gpu: Option<&GpuContext>,
    timings: &mut Timings,
) -> Result<DecodeOutput> {
    if edge::measured_for(stack.manifest, config) {
        // The frames are all here: measure the edge level first, then decode once at it.
        let t = Instant::now();
        let mut stats = edge::EdgeStats::default();
        stats.add_band(stack, 0, edge::row_stride(stack.manifest.camera), config);
        timings.kernel_s += t.elapsed().as_secs_f64();
        let measured = stats.median();
        let used = edge::level_to_use(measured);
        let at_level = DecodeConfig {
            gray_edge_level: Some(used),
            ..config.clone()
        };
        let mut out = decode_view(stack, &at_level, gpu, timings)?;
        out.gray_edge_level = Some(edge::EdgeLevel {
            measured,
            samples: stats.samples(),
            used,
            passes: 1,
        });
        return Ok(out);
    }
    let params = DecodeParams::new(stack.manifest, config);
    let mut out = match gpu {
        Some(ctx) => crate::decode::gpu::decode_view(ctx, stack, config, timings)?,
        None => {
            let t = Instant::now();
            let mut out = DecodeOutput::empty(stack.manifest);
            crate::decode::cpu::decode_view(stack, &params, &mut out, 0);
            timings.kernel_s += t.elapsed().as_secs_f64();
            timings.bands = 1;
            out
        }
    };
    let t = Instant::now();
    settle::settle(&mut out, &params, config);
    flying::mask_jumps(&mut out, &params, config);
    timings.settle_s += t.elapsed().as_secs_f64();
    Ok(out)
}

/// The JSON summary written beside the maps.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// The stack directory.
    pub stack: String,
    /// The device that ran the kernel (`gpu` or `cpu`).
    pub device: String,
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Fraction of the pixels valid.
    pub valid_fraction: f64,
    /// Pixels per mask reason, by name.
    pub counts: std::collections::BTreeMap<String, u64>,
    /// Per-axis statistics.
    pub axes: Vec<AxisSummary>,
    /// The thresholds in force (LSB).
    pub thresholds: Thresholds,
    /// The configuration decoded with.
    pub config: DecodeConfig,
    /// Without inverse frames: the Gray edge level measured and used (`DecodeConfig::gray_edge_level`).
    pub gray_edge_level: Option<edge::EdgeLevel>,
    /// Pixels the kernel found `inconsistent` that their neighbours settled ([`settle`]); they
    /// are counted as valid.
    pub settled_pixels: u64,
    /// Wall-clock time per phase (s).
    pub timings_s: Timings,
    /// The whole decode (s).
    pub total_s: f64,
}

/// Statistics of one axis over valid pixels.
#[derive(Clone, Debug, Serialize)]
pub struct AxisSummary {
    /// The axis.
    pub axis: Axis,
    /// Smallest coordinate (projector px).
    pub coord_min_px: f32,
    /// Largest coordinate (projector px).
    pub coord_max_px: f32,
    /// Median σ of the coordinate (projector px).
    pub sigma_median_px: f32,
}

impl Summary {
    /// Summarises `out`.
    pub fn new(
        out: &DecodeOutput,
        manifest: &Manifest,
        stack: &str,
        device: &str,
        config: &DecodeConfig,
        timings: &Timings,
        total_s: f64,
    ) -> Self {
        let counts = out.counts();
        let n = out.mask.len().max(1) as f64;
        let axes =
            out.axes
                .iter()
                .map(|m| {
                    let (coord_min_px, coord_max_px) =
                        m.coord_px
                            .par_chunks(1 << 16)
                            .zip(out.mask.par_chunks(1 << 16))
                            .map(|(c, k)| {
                                c.iter().zip(k).filter(|p| *p.1 == 0).fold(
                                    (f32::INFINITY, f32::NEG_INFINITY),
                                    |(lo, hi), (&v, _)| (lo.min(v), hi.max(v)),
                                )
                            })
                            .reduce(
                                || (f32::INFINITY, f32::NEG_INFINITY),
                                |a, b| (a.0.min(b.0), a.1.max(b.1)),
                            );
                    AxisSummary {
                        axis: m.axis,
                        coord_min_px,
                        coord_max_px,
                        sigma_median_px: median_where(&m.sigma_px, |i| out.mask[i] == 0),
                    }
                })
                .collect();
        Summary {
            stack: stack.into(),
            device: device.into(),
            width: out.width,
            height: out.height,
            valid_fraction: counts[0] as f64 / n,
            counts: MASK_REASONS
                .iter()
                .map(|&(i, name)| (name.to_string(), counts[i as usize]))
                .collect(),
            axes,
            thresholds: config.thresholds(manifest.camera),
            config: config.clone(),
            gray_edge_level: out.gray_edge_level.clone(),
            settled_pixels: out.settled_pixels,
            timings_s: timings.clone(),
            total_s,
        }
    }
}

/// The line `gcls decode` prints (the output directory follows it).
impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "decoded {}x{} px on {}: {:.1} % valid, {:.3} s (read {:.3}, upload {:.3}, kernel {:.3}, readback {:.3}, write {:.3})",
            self.width,
            self.height,
            self.device,
            100.0 * self.valid_fraction,
            self.total_s,
            self.timings_s.read_s,
            self.timings_s.upload_s,
            self.timings_s.kernel_s,
            self.timings_s.readback_s,
            self.timings_s.write_s,
        )?;
        if let Some(e) = self.gray_edge_level.as_ref().filter(|e| e.used != 0.5) {
            write!(
                f,
                "; Gray bits read at {:.3} of the contrast (the measured edge level; a linear projector gives 0.5)",
                e.used
            )?;
        }
        Ok(())
    }
}

/// The median of the `values[i]` with `keep(i)`: the element a sort by `f32::total_cmp` would
/// put at rank n/2 (NaN when none is kept). Exact and parallel, without copying or sorting:
/// the values' order keys (32 bits) are found 16 bits at a time, by a histogram of the top
/// halves and then one of the bottom halves within the top half that holds rank n/2.
pub fn median_where(values: &[f32], keep: impl Fn(usize) -> bool + Sync) -> f32 {
    // total_cmp's order as an unsigned key, and back.
    let key = |x: f32| {
        let b = x.to_bits();
        b ^ if b >> 31 == 1 { u32::MAX } else { 1 << 31 }
    };
    let unkey = |k: u32| f32::from_bits(k ^ if k >> 31 == 1 { 1 << 31 } else { u32::MAX });
    // Histogram of (key >> shift) & 0xffff over the kept values whose key >> 16 is `top` (any
    // when `top` is None), over chunks of CHUNK values (one 256 KiB histogram per rayon split
    // of at least 4 chunks). Equal bins in a row are counted in a register and added once:
    // decoded maps are smooth, so most neighbours share a bin, and one increment a value to
    // the same bin would be a chain of dependent loads and stores.
    const CHUNK: usize = 1 << 18;
    let histogram = |shift: u32, top: Option<u32>| {
        values
            .par_chunks(CHUNK)
            .enumerate()
            .with_min_len(4)
            .fold(
                || vec![0u32; 1 << 16],
                |mut h, (c, chunk)| {
                    let base = c * CHUNK;
                    let (mut bin, mut run) = (0usize, 0u32);
                    for (j, &v) in chunk.iter().enumerate() {
                        let k = key(v);
                        if !keep(base + j) || top.is_some_and(|t| k >> 16 != t) {
                            continue;
                        }
                        let b = ((k >> shift) & 0xffff) as usize;
                        if b == bin {
                            run += 1;
                        } else {
                            h[bin] += run;
                            (bin, run) = (b, 1);
                        }
                    }
                    h[bin] += run;
                    h
                },
            )
            .reduce(
                || vec![0u32; 1 << 16],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    a
                },
            )
    };
    // The bin holding rank `rank` and the count below it.
    let find = |h: &[u32], rank: u64| {
        let mut below = 0u64;
        let mut bin = 0usize;
        while below + h[bin] as u64 <= rank {
            below += h[bin] as u64;
            bin += 1;
        }
        (bin as u32, below)
    };
    let high = histogram(16, None);
    let n: u64 = high.iter().map(|&c| c as u64).sum();
    if n == 0 {
        return f32::NAN;
    }
    let (top, below) = find(&high, n / 2);
    let low = histogram(0, Some(top));
    let (bottom, _) = find(&low, n / 2 - below);
    unkey((top << 16) | bottom)
}

/// Writes the maps of `out` into the output directory `dir` (already being assembled):
/// `<axis>_coord.tiff/.npy`, `<axis>_sigma.tiff/.npy`, `<axis>_stripe.npy`, `mask.png`,
/// `modulation.tiff`, `preview.png`.
pub fn write_maps(dir: &crate::io::OutputDir, out: &DecodeOutput) -> Result<()> {
    use crate::io::*;
    let (w, h) = (out.width, out.height);
    let mut jobs: Vec<Box<dyn Fn() -> Result<()> + Sync + '_>> = Vec::new();
    for maps in &out.axes {
        let name = maps.axis.name();
        jobs.push(Box::new(move || {
            write_tiff_f32(
                &dir.path(&format!("{name}_coord.tiff")),
                w,
                h,
                &maps.coord_px,
            )
        }));
        jobs.push(Box::new(move || {
            write_npy(
                &dir.path(&format!("{name}_coord.npy")),
                w,
                h,
                &maps.coord_px,
            )
        }));
        jobs.push(Box::new(move || {
            write_tiff_f32(
                &dir.path(&format!("{name}_sigma.tiff")),
                w,
                h,
                &maps.sigma_px,
            )
        }));
        jobs.push(Box::new(move || {
            write_npy(
                &dir.path(&format!("{name}_sigma.npy")),
                w,
                h,
                &maps.sigma_px,
            )
        }));
        jobs.push(Box::new(move || {
            write_npy(&dir.path(&format!("{name}_stripe.npy")), w, h, &maps.stripe)
        }));
    }
    jobs.push(Box::new(move || {
        write_png_gray8(&dir.path("mask.png"), w, h, &out.mask)
    }));
    jobs.push(Box::new(move || {
        write_tiff_f32(&dir.path("modulation.tiff"), w, h, &out.modulation_lsb)
    }));
    jobs.push(Box::new(move || {
        let (pw, ph, rgb) = crate::preview::decode_preview(out);
        write_png_rgb8(&dir.path("preview.png"), pw, ph, &rgb)
    }));
    use rayon::prelude::*;
    jobs.par_iter().try_for_each(|job| job())
}

/// Reads and decodes an opened stack band by band: a reader thread reads band k + 1 (every
/// frame in parallel) while band k is decoded on `gpu` or the CPU, so reading overlaps
/// decoding and at most two bands of frames are held in memory. Adds to `timings`.
pub fn decode_streamed(
    reader: BandReader,
    config: &DecodeConfig,
    gpu: Option<&GpuContext>,
    timings: &mut Timings,
) -> Result<(Manifest, DecodeOutput)> {
    let rows = crate::stack::stream_band_rows(reader.manifest.camera);
    decode_bands(reader, rows, config, gpu, timings, &mut |_, _| {})
}

/// [`decode_streamed`] in bands of `band_rows` rows (fewer where the device limits bands; one
/// band of every row, where the device takes it, when every frame was decoded whole);
/// `on_band(band, first_row)` sees every band's frames after it is decoded (to keep some of
/// them without reading the files again).
///
/// Where the Gray edge level is to be measured ([`edge::measured_for`]), the bands are decoded
/// at 0.5 while it is measured on them; where the measurement calls for another level, the
/// stack is read and decoded a second time at that level (`on_band` then sees every band
/// twice).
pub fn decode_bands(
    reader: BandReader,
    band_rows: u32,
    config: &DecodeConfig,
    gpu: Option<&GpuContext>,
    timings: &mut Timings,
    on_band: &mut dyn FnMut(&Stack, u32),
) -> Result<(Manifest, DecodeOutput)> {
    let (manifest, mut out) =
        decode_bands_unsettled(reader, band_rows, config, gpu, timings, on_band)?;
    // Once, on the output of the last pass: the windows reach across bands.
    let t = Instant::now();
    let params = DecodeParams::new(&manifest, config);
    settle::settle(&mut out, &params, config);
    flying::mask_jumps(&mut out, &params, config);
    timings.settle_s += t.elapsed().as_secs_f64();
    Ok((manifest, out))
}

/// [`decode_bands`] before the settling pass: one pass at the given or measured edge level, or
/// two where the measurement calls for another level.
fn decode_bands_unsettled(
    reader: BandReader,
    band_rows: u32,
    config: &DecodeConfig,
    gpu: Option<&GpuContext>,
    timings: &mut Timings,
    on_band: &mut dyn FnMut(&Stack, u32),
) -> Result<(Manifest, DecodeOutput)> {
    if !edge::measured_for(&reader.manifest, config) {
        return decode_bands_at(reader, band_rows, config, gpu, timings, on_band, None);
    }
    let path = reader.manifest_path.clone();
    let half = DecodeConfig {
        gray_edge_level: Some(0.5),
        ..config.clone()
    };
    let mut stats = edge::EdgeStats::default();
    let (manifest, mut out) = decode_bands_at(
        reader,
        band_rows,
        &half,
        gpu,
        timings,
        on_band,
        Some((&mut stats, config)),
    )?;
    let measured = stats.median();
    let used = edge::level_to_use(measured);
    let mut passes = 1;
    if used != 0.5 {
        let at_level = DecodeConfig {
            gray_edge_level: Some(used),
            ..config.clone()
        };
        let reader = BandReader::open(&path)?;
        out = decode_bands_at(reader, band_rows, &at_level, gpu, timings, on_band, None)?.1;
        passes = 2;
    }
    out.gray_edge_level = Some(edge::EdgeLevel {
        measured,
        samples: stats.samples(),
        used,
        passes,
    });
    Ok((manifest, out))
}

/// [`decode_bands`] at `config`'s edge level, measuring the level on every band into
/// `measure` (with the thresholds of its config) where given.
fn decode_bands_at(
    mut reader: BandReader,
    band_rows: u32,
    config: &DecodeConfig,
    gpu: Option<&GpuContext>,
    timings: &mut Timings,
    on_band: &mut dyn FnMut(&Stack, u32),
    mut measure: Option<(&mut edge::EdgeStats, &DecodeConfig)>,
) -> Result<(Manifest, DecodeOutput)> {
    let manifest = reader.manifest.clone();
    let mut out = DecodeOutput::empty(&manifest);
    let mut on_gpu = match gpu {
        Some(ctx) => Some(crate::decode::gpu::BandDecoder::new(
            ctx, &manifest, config, timings,
        )?),
        None => None,
    };
    let params = DecodeParams::new(&manifest, config);
    let w = manifest.camera.width;
    // Frames decoded whole (JPEG, TIFF, interlaced PNG) are all in memory once the stack is
    // open: one band hands them over uncopied, where the device takes it.
    let mut rows = match reader.frames_whole() {
        true => manifest.camera.height,
        false => band_rows.max(1),
    };
    if let Some(d) = &on_gpu {
        rows = rows.min(d.max_rows);
    }
    let task = crate::progress::Task::new(
        &format!("decoding {w}x{} px", manifest.camera.height),
        "rows",
        u64::from(manifest.camera.height),
    );
    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<(u32, Stack, f64)>>(1);
    std::thread::scope(|scope| {
        // Owned by this closure, so that an early return (an error, an interrupt) drops the
        // receiver and the reader's next send fails instead of blocking the scope forever.
        let rx = rx;
        scope.spawn(move || loop {
            let t = Instant::now();
            let row0 = reader.next_row();
            let band = match reader.next_band(rows) {
                Ok(Some(band)) => Ok((row0, band, t.elapsed().as_secs_f64())),
                Ok(None) => break,
                Err(e) => Err(e),
            };
            let failed = band.is_err();
            if tx.send(band).is_err() || failed {
                break;
            }
        });
        let mut bands = 0;
        loop {
            let t = Instant::now();
            let Ok(msg) = rx.recv() else { break };
            timings.read_wait_s += t.elapsed().as_secs_f64();
            let (row0, band, read_s) = msg?;
            timings.read_s += read_s;
            let band_rows = band.manifest.camera.height;
            match &mut on_gpu {
                Some(d) => d.decode_rows(&band, 0, band_rows, &mut out, row0, timings)?,
                None => {
                    let t = Instant::now();
                    crate::decode::cpu::decode(&band, &params, &mut out, (row0 * w) as usize);
                    timings.kernel_s += t.elapsed().as_secs_f64();
                }
            }
            if let Some((stats, cfg)) = &mut measure {
                let t = Instant::now();
                stats.add_band(&band.view(), row0, edge::row_stride(manifest.camera), cfg);
                timings.kernel_s += t.elapsed().as_secs_f64();
            }
            on_band(&band, row0);
            task.inc(u64::from(band_rows));
            bands += 1;
            crate::interrupt::check()?;
        }
        timings.bands = timings.bands.max(bands);
        Ok::<_, crate::error::Error>(())
    })?;
    Ok((manifest, out))
}

/// Reads, decodes and writes one stack: the whole `gcls decode` command. Frames are streamed
/// band by band (see [`decode_streamed`]).
pub fn run(
    stack_path: &Path,
    out_dir: &Path,
    config: &DecodeConfig,
    gpu: Option<&GpuContext>,
) -> Result<(Summary, DecodeOutput)> {
    let t_all = Instant::now();
    let mut timings = Timings::default();
    let t = Instant::now();
    let reader = BandReader::open(stack_path)?;
    timings.read_s += t.elapsed().as_secs_f64();
    let dir = crate::io::OutputDir::create(out_dir)?;
    let (manifest, out) = decode_streamed(reader, config, gpu, &mut timings)?;
    let t = Instant::now();
    write_maps(&dir, &out)?;
    timings.write_s = t.elapsed().as_secs_f64();
    let device = gpu
        .map(|g| g.describe())
        .unwrap_or_else(|| format!("cpu ({} threads)", rayon::current_num_threads()));
    let summary = Summary::new(
        &out,
        &manifest,
        &stack_path.display().to_string(),
        &device,
        config,
        &timings,
        t_all.elapsed().as_secs_f64(),
    );
    crate::io::write_json(&dir.path("summary.json"), &summary)?;
    crate::interrupt::check()?;
    dir.commit()?;
    Ok((summary, out))
}
