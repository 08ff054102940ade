//! Per-pixel decoding of GCLS stacks: the projector coordinate of every camera pixel along
//! each coded axis, its standard uncertainty, the modulation, and a mask saying why a pixel
//! is invalid. The math runs in the `decode` kernel (shaders/decode.wgsl) or its CPU twin
//! (src/decode/cpu/mod.rs); this module runs them and writes the outputs. The thresholds, the
//! output maps, the mask reasons and the kernel's parameter block are in [`params`].
//!
//! # The estimator
//! **Gray code.** Bit `b` is set when `I_b > I_b_inv` (or `> black + e·(white − black)`
//! without inverses, `e` the edge level below, 0.5 for a linear projector); Gray → binary gives
//! the stripe `s`. Codes `≥ stripes` are `OUT_OF_RANGE`. A bit
//! with `|I_b − I_ref| < min_bit_margin` is `AMBIGUOUS`, except the two *boundary bits* of `s`
//! (the bits that flip at its lower and upper edge): near an edge those are legitimately
//! ambiguous. The line shift settles the stripe; on a pure Gray axis the refinement below
//! places the pixel at the edge that both readings of the bit share (with the refinement off,
//! at either stripe's centre: within one stripe of the truth). (Measured on pure Gray codes without
//! inverses, `tests/robustness.rs`: dropping weak boundary bits discarded 5–48 % of pixels
//! that agree with their neighbourhood as the finest stripes blur; exempting them keeps them
//! without outliers. docs/robustness.md has the table.)
//!
//! **Line shift.** With `n` frames the line of frame `k` covers `[k p/n, k p/n + w)` mod `p`.
//! A pixel at projector coordinate `u` sees `s_k = B + A f(v − k p/n)` with `v = u − w/2` and
//! `f` the line profile: a box of width `w` blurred by the optics. Writing `f`'s Fourier
//! coefficients `F_j = sinc_w(j) exp(−β j²)` (`sinc_w(j) = sin(π j w/p)/(π j)`, `β = 2π²σ²/p²`
//! for a Gaussian blur σ px), bin `m` of the n-point DFT of the samples is
//! `X_m = nA e^{−i2πmv/p} [F_m + F_{n−m} e^{iψ} + F_{n+m} e^{−iψ}]`, `ψ = 2πnv/p`:
//! the phase of each harmonic gives `v` modulo `p/m`, biased by aliasing of harmonics `n ∓ m`.
//! gcls takes harmonics `m = 1..3` (below Nyquist), estimates β per pixel from `|X_2|/|X_1|`
//! (or `|X_3|/|X_1|` when the second vanishes, as for `w = p/2`), removes each harmonic's alias
//! phase `arg[...]` exactly, unwraps each harmonic next to the current estimate and averages them
//! with inverse-variance weights `m²|X_m|²`: one refinement of the first-harmonic estimate (each
//! harmonic's residual phase taken as its sine, a second pass measured no better). A plain first-harmonic
//! estimator uses only `m = 1`: for thin lines (`w = 1`, `p = 8`) it wastes most of the signal
//! and its noise is about twice as large (see `tests/decode_accuracy.rs`).
//!
//! **Uncertainty.** `σ_u² = Σ_k σ_k² (∂v/∂s_k)²`, the linearised propagation of the grey-level
//! noise through the estimator (Gühring), with `σ_k² = read² + 1/12 + gain·s_k` in LSB².
//!
//! **Stripe boundaries.** The Gray stripe and the line period share edges. When `u mod p` lies
//! in the first quarter of the period and the upper boundary bit is weak
//! (`|d| < switch_ratio · d_full`), the pixel belongs to the next stripe; symmetrically in the
//! last quarter. In the middle half a weak boundary bit means Gray code and line shift disagree:
//! `INCONSISTENT`. A move also needs the stripe's other boundary bit, whose edge then lies about
//! a period away, near full strength (`|d| ≥ switch_far_ratio · d_full`, default 0.95); where
//! it is weak too, the Gray bits are washed out (light spread over more than a stripe, as under
//! subsurface scattering) and cannot say which edge the pixel is next to: `INCONSISTENT`.
//! (Measured in `tests/robustness.rs`, `subsurface_scattering`: with 50–60 % of the light spread
//! over σ = 2 mm every silent error of 8-px GCLS was such a move, the Gray stripe and the
//! line-shift phase each right; the far bit of the wrong moves kept 0–0.85 of full, of the right
//! ones 0.9–1.1 without spread. docs/robustness.md has the table.) And a move needs the pixel
//! within `switch_reach_sigmas` (default 2) blur σ of the edge, σ the line profile's own
//! (`σ² = β p² / 2π²`, at least a pixel box's 1/12 px²): a Gray bit read wrong farther from its
//! edge would have flipped at nearly full strength, so a boundary bit that reads weak there has
//! lost contrast (the finest bits under spread light), not position, and the pixel is
//! `INCONSISTENT`. (Measured in `tests/decode.rs`, `washed_out_stack`, with settling: where the
//! finest bit keeps 35 % of its contrast everywhere and the coarser ones 36–100 %, the rule
//! without the reach moves pixels next to the coarse bits' edges across the weak finest bit,
//! 2.45 % of the valid pixels a period off; with the reach and the far bit at 0.85, 0.29 %; at
//! the default 0.95, none. What the far-bit check masks, the neighbours settle.)
//!
//! **Settling.** The kernel leaves an `INCONSISTENT` axis's Gray stripe flagged and its
//! coordinate that stripe's with the line-shift phase; the host then settles the stripe from the
//! valid neighbours ([`settle`]: a plane fitted to the 7×7 window's coordinates picks the
//! candidate a period up, down or neither, or leaves the pixel `INCONSISTENT`), after either
//! device's kernel. A later axis is decoded where an earlier one is inconsistent, so that the
//! pixel can settle; a `MIXED` pixel is never settled (mixed outranks inconsistent).
//!
//! **Gray edge level.** Without inverse frames a bit is read against a threshold between the
//! pixel's black and white. A camera pixel centred on a Gray edge sees the mean of the two sides
//! of the blurred step: half the contrast for a linear projector, less for one with a power-law
//! response (`0.5^γ` at a point, lifted by the pixel's footprint: about 0.26 at γ = 2.2 for
//! the paper's rig). Read against half the contrast, every edge moves into the lit side, and
//! the pixels in between take the neighbouring stripe at nearly full strength, which the rule
//! above cannot catch (at γ = 2.2, 1.65 % of the pixels of an 8-px GCLS plane a stripe off).
//! So where a stack has no inverses, a line-shift axis and no level given
//! (`DecodeConfig::gray_edge_level`, `--gray-edge-level`), the decode measures the level
//! ([`edge`]): on every `s`-th camera row (`s` = 1 … 64, about 0.26 Mpix), decoded at 0.5 on the
//! CPU twin,
//! the median normalised value `(I − black) / (white − black)` of the Gray bit that flips at an
//! edge, over the valid pixels whose line-shift coordinate lies within 0.25 px of the edge (the
//! line shift places them whatever stripe the Gray code gave). A measured level more than
//! [`params::EDGE_LEVEL_TOLERANCE`] (0.1) from 0.5 is used: the threshold becomes
//! `black + e·contrast`, and the boundary bits' strengths are taken after linearising the level
//! by the power law that puts the edge at `e` (`v^(ln ½ / ln e)`, the kernel's `linear_diff`),
//! so that the rule's ratios mean what they mean for a linear projector. In memory the level is
//! measured first; a streamed decode measures it on the bands as it decodes them at 0.5 and,
//! where the level is used, reads the stack again (`summary.json` `gray_edge_level`: measured,
//! samples, used, passes). A stack with no line-shift axis (pure Gray) has no position to
//! measure against; there the level is the median normalised value of each Gray bit whose
//! period the decoded coordinates span at least 16 times, over the pixels with signal: such a
//! bit lights half of those pixels, and its median is the level that splits them at its edges,
//! footprint and blur included; it is taken only where at least 20 % of the values lie between
//! 0.1 and 0.9 of the contrast (with edges sharp against the pixels, the median would only say
//! which side holds a few more pixels). (Measured in `tests/robustness.rs`:
//! on synthesized planes a linear projector measures 0.50, γ = 1.5 0.38 and γ = 2.2 0.26; a
//! 40° groove with a linear projector 0.41–0.43, below the tolerance's reach. At γ = 2.2 the
//! stripe errors go from 1.65 % to 0 and the RMS from 1.02 to 0.154 px, that of the same scan
//! with inverses. Pure Gray 1-px planes measure 0.48 (linear), 0.36 (γ = 1.5) and 0.25
//! (γ = 2.2), and their RMS goes from 0.152 and 0.310 px to 0.028 and 0.029 px at γ = 1.5 and
//! 2.2. docs/robustness.md has the table.)
//!
//! **Finer Gray bits.** Scanners often project a Gray code down to one or two projector pixels
//! beside a line shift of a longer period `p` ("full Gray code + line shift"). When the finest
//! projected stripe is `p / 2^k`, the Gray bits above the `k` finest are the Gray code of the
//! period (`gray(s) >> k = gray(s >> k)`) and decode as above; the `k` finer bits continue the
//! running XOR below the period's raw stripe to the full-resolution stripe `s_f`. They are a
//! consistency check only, never a reason to move the stripe: where every one of them is strong
//! (`|d| ≥ min_bit_margin`) and the line-shift coordinate lies more than one fine stripe outside
//! `s_f`'s interval, the pixel is `INCONSISTENT` (a period bit read wrong at full strength flips
//! the parity of the fine bits, so the finer code lands on the mirror position in the period);
//! a weak finer bit, as at every fine edge, skips the check, so the finer bits cannot drop a
//! pixel the period code keeps for lack of strength. Gray bits that were not projected at all
//! (`gray_lowest_bit`) just coarsen the unit: bits `L..B` of the Gray code of `floor(c / U)`
//! are the Gray code of `floor(c / (U << L))`.
//!
//! **Mixed pixels.** A camera pixel on a depth edge sees two surfaces, and its line profile is
//! the blend of two lines at different positions. A single surface's harmonics agree: harmonic
//! `m`'s phase is `m` times the first's (after the alias correction), within noise. The kernel
//! keeps the residual phase sines `s_2`, `s_3` of harmonics 2 and 3 against the first-harmonic
//! estimate and forms `χ² = Σ_m s_m² / (σ_s² (n/2) (1/|X_m|² + m²/|X_1|²))` (the variance of
//! `φ_m − m φ_1` from the grey-level noise); above `mixed_max_chi2` the pixel is `MIXED`. For
//! one surface `χ²` follows a χ² law with two degrees of freedom (mean 2; above 30 with
//! probability 3·10⁻⁷). A blend of two lines whose harmonics keep a common phase (an even mix
//! of two lines less than `p/6` apart) is not detected, and errs by at most half that distance.
//! After the kernel and the settling pass, the neighbourhood jump test ([`flying`],
//! `edge_jump_px`, on by default) masks as `MIXED` a pixel whose row or column neighbours on
//! each side extrapolate to coordinates a jump apart while it lies on neither.
//!
//! **Pure Gray code.** An axis without line shifts decodes to its stripe `s` (unit `U` px), and
//! its boundary bits place the pixel inside it. Across an edge the camera sees the bit's step
//! blurred by a Gaussian of σ_e (`gray_edge_blur_px`: projector defocus and the camera pixel's
//! footprint combined, `σ_e² ≈ σ_defocus² + a²/12` for a footprint of `a` projector px), so the
//! normalised strength `t = |d| / d_full` (`d_full = white − black` with inverse frames,
//! `(white − black)/2` without, as for the line shift's boundary rule) at distance `x ≥ 0` into
//! the stripe is `t = erf(x / (√2 σ_e))`, and `x = √2 σ_e erfinv(t)` (`t ≤ 1 − 10⁻⁶`, `x ≤ U`;
//! erfinv by Giles' single-precision polynomials). The lower edge gives `u_lo = sU + x_lo`, the
//! upper one `u_hi = (s+1)U − x_hi`; they and the centre `(s + ½)U` are averaged with
//! inverse-variance weights: `(dt/dx)² / σ_t² = 2 e^{−x²/σ_e²} / (π σ_e² σ_t²)` per edge (none for
//! the first and last stripe's outer edge), with `σ_t² = (σ_d² + t² σ_full²) / d_full²` from the
//! grey-level noise model below, and `12/U²` for the centre (a uniform prior over the stripe). The
//! result is clamped into the stripe, and `σ_u² = 1 / Σ w ≤ U²/12`. Within about 3 σ_e of an edge
//! its bit carries the position; farther from both (the middle of a stripe wider than about
//! 6 σ_e), both bits saturate and the pixel falls back smoothly to the centre. Limits: the model
//! assumes the lit level equals the white frame's (no interreflection, a linear projector and
//! camera) and a symmetric blur of the known width (a σ_e 30–40 % off scales `x` by as much: at
//! `U = 1` the error grows from 0.004 to 0.03–0.09 px, see `tests/decode_accuracy.rs`); it ignores
//! the boundary bit's next edge (at least one stripe beyond, so `U ≥ 1` px keeps it ≥ 2 σ_e away
//! at the default σ_e); and the linearised `σ_u` cannot describe a noisy pixel in the middle of a
//! wide stripe whose two saturated bits disagree (rare errors of up to half a stripe with a small
//! `σ_u`). `gray_edge_blur_px = 0` turns the refinement off: stripe centres, `σ = U/√12`.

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
    pub axis: Axis,
    pub valid_pixels: u64,
    pub valid_fraction: f64,
    pub rms_error_px: f64,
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
    pub stack: String,
    pub device: String,
    pub width: u32,
    pub height: u32,
    pub valid_fraction: f64,
    pub counts: std::collections::BTreeMap<String, u64>,
    pub axes: Vec<AxisSummary>,
    pub thresholds: Thresholds,
    pub config: DecodeConfig,
    /// Without inverse frames: the Gray edge level measured and used (`DecodeConfig::gray_edge_level`).
    pub gray_edge_level: Option<edge::EdgeLevel>,
    /// Pixels the kernel found `inconsistent` that their neighbours settled ([`settle`]); they
    /// are counted as valid.
    pub settled_pixels: u64,
    pub timings_s: Timings,
    pub total_s: f64,
}

/// Statistics of one axis over valid pixels.
#[derive(Clone, Debug, Serialize)]
pub struct AxisSummary {
    pub axis: Axis,
    pub coord_min_px: f32,
    pub coord_max_px: f32,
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
