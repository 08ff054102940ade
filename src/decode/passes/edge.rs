//! The Gray edge level of a stack without inverse frames, measured from its line shifts
//! (docs/algorithms.md, "Gray edge level").
//!
//! Without inverses a Gray bit is read against a threshold between the pixel's black and white.
//! A Gray edge is a step of the projected pattern, and a camera pixel centred on it sees the
//! mean of the two sides of the blurred step: half the contrast for a linear projector, `0.5^γ`
//! of it for one whose response is a power law of exponent γ (2.2 for many video projectors).
//! Reading the bits against half the contrast then moves every edge into the lit side by a
//! fraction of the blur, and the pixels in between take the neighbouring stripe at nearly full
//! strength, which the boundary rule cannot catch.
//!
//! A line-shift axis knows where the edges are: its coordinate `c` is exact to a fraction of
//! a pixel whatever stripe the Gray code gave, and the Gray edges of a GCLS code lie on whole
//! multiples of its unit. So on every [`row_stride`]-th camera row the stack is decoded
//! at level 0.5 by the CPU twin, and each valid pixel within [`WINDOW_PX`] of an edge
//! (`|c − U·round(c/U)|`) contributes the normalized value `(I − black) / (white − black)` of the
//! Gray bit that flips there. The flipping bit is the one of `k − 1, k, k + 1` (`k = round(c/U)`:
//! the pixel's stripe may be one off) whose lowest set bit's frame reads closest to half the
//! contrast; the other two bits change a stripe away and read fully lit or dark. The median
//! of those values over the stack is the edge level: the window is symmetric about the edge
//! and the value monotonic across it, so the median is the value at the edge.
//!
//! A stack without a line-shift axis (pure Gray) has no position to measure against. There
//! every Gray bit whose period the valid coordinates span [`MIN_PERIODS`] times lights half of
//! the pixels with signal, so the median of its normalised values over them is the level that
//! splits them at its edges; the medians of those bits' values together are the level.

use rayon::prelude::*;

pub use crate::decode::params::EdgeLevel;
use crate::decode::params::{DecodeConfig, DecodeOutput, DecodeParams, EDGE_LEVEL_TOLERANCE};
use crate::stack::{Manifest, Samples, SamplesRef, Stack, StackView};

/// Pixels measured at most, about: the camera rows sampled are every `s`-th, `s` the
/// smallest power of two up to [`MAX_ROW_STRIDE`] that keeps them below this.
pub const TARGET_PIXELS: u64 = 1 << 18;

/// Largest row stride of the measurement (1/64 of the rows: 47 rows of a 3000-row camera).
pub const MAX_ROW_STRIDE: u32 = 64;

/// The row stride of the measurement on a `camera`: every camera row `y` with `y % stride == 0`
/// is measured, whatever the bands, so that a streamed and an in-memory decode measure the
/// same pixels.
pub fn row_stride(camera: crate::stack::CameraInfo) -> u32 {
    let pixels = camera.width as u64 * camera.height as u64;
    let mut s = 1;
    while s < MAX_ROW_STRIDE && pixels / s as u64 > TARGET_PIXELS {
        s *= 2;
    }
    s
}

/// Half-width (projector px) of the window about a Gray edge whose pixels are measured.
pub const WINDOW_PX: f32 = 0.25;

/// Fewest pixels near an edge from which a level is taken; with fewer the decode stays at 0.5.
pub const MIN_SAMPLES: u64 = 400;

/// Histogram bins of the normalized values over [0, 1].
const BINS: usize = 1024;

/// Whether `config` leaves the level to be measured on `manifest`'s stack: no inverse frames
/// and no level given.
pub fn measured_for(manifest: &Manifest, config: &DecodeConfig) -> bool {
    config.gray_edge_level.is_none() && !manifest.pattern.inverse
}

/// The level a decode uses for a measurement: the measurement where it lies more than
/// [`EDGE_LEVEL_TOLERANCE`] from 0.5, else 0.5.
pub fn level_to_use(measured: Option<f32>) -> f32 {
    match measured {
        Some(m) if (m - 0.5).abs() > EDGE_LEVEL_TOLERANCE => m,
        _ => 0.5,
    }
}

/// Fewest periods of a Gray bit the decoded coordinates must span for the bit to take part in
/// the measurement of a pure Gray stack (its lit and dark camera pixels then split evenly).
pub const MIN_PERIODS: f32 = 16.0;

/// Pure Gray stacks: the fewest of the values that must lie between 0.1 and 0.9 of the
/// contrast. Where the bits' edges are sharp against the pixels, the values sit at 0 and 1,
/// and their median tells only which of the two holds a few more pixels (a bit's lit share
/// is half only over evenly sampled phases): no level is taken then.
pub const MIN_BETWEEN: f64 = 0.2;

/// One Gray bit's normalised values over the sampled pixels (pure Gray stacks).
#[derive(Clone, Debug)]
struct BitStats {
    axis: usize,
    /// Its period along the axis (projector px).
    period_px: f32,
    hist: Vec<u64>,
}

/// The histograms of the measurement, summed over bands: of the edge pixels' normalized values
/// (line-shift axes), or of every Gray bit's over the lit pixels (pure Gray stacks), with the
/// range of the decoded coordinates per axis.
#[derive(Clone, Debug)]
pub struct EdgeStats {
    hist: Vec<u64>,
    bits: Vec<BitStats>,
    range_px: [(f32, f32); 2],
}

impl Default for EdgeStats {
    fn default() -> Self {
        EdgeStats {
            hist: vec![0; BINS],
            bits: Vec::new(),
            range_px: [(f32::INFINITY, f32::NEG_INFINITY); 2],
        }
    }
}

/// The median (bin centre) of `hist`, with at least [`MIN_SAMPLES`] values.
fn hist_median(hist: &[u64]) -> Option<f32> {
    let n: u64 = hist.iter().sum();
    if n < MIN_SAMPLES {
        return None;
    }
    let mut seen = 0;
    for (b, &c) in hist.iter().enumerate() {
        seen += c;
        if 2 * seen >= n {
            return Some((b as f32 + 0.5) / BINS as f32);
        }
    }
    None
}

fn add_hist(a: &mut [u64], b: &[u64]) {
    a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
}

/// The histogram of `value(i)` (clamped to [0, 1]) over the pixels `0..n` where it is given,
/// pixels in parallel: a histogram per chunk, summed.
fn par_hist(n: usize, value: impl Fn(usize) -> Option<f32> + Sync) -> Vec<u64> {
    const CHUNK: usize = 1 << 14;
    (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let mut hist = vec![0u64; BINS];
            for i in c * CHUNK..n.min((c + 1) * CHUNK) {
                if let Some(v) = value(i) {
                    let bin = (v.clamp(0.0, 1.0) * BINS as f32) as usize;
                    hist[bin.min(BINS - 1)] += 1;
                }
            }
            hist
        })
        .reduce(
            || vec![0u64; BINS],
            |mut x, y| {
                add_hist(&mut x, &y);
                x
            },
        )
}

impl EdgeStats {
    /// The pure Gray bits that take part: those whose period the decoded coordinates span
    /// [`MIN_PERIODS`] times, their histograms summed.
    fn gray_hist(&self) -> Vec<u64> {
        let mut sum = vec![0u64; BINS];
        for b in &self.bits {
            let (lo, hi) = self.range_px[b.axis];
            if hi - lo >= MIN_PERIODS * b.period_px {
                add_hist(&mut sum, &b.hist);
            }
        }
        sum
    }

    /// Pixels measured so far (for pure Gray stacks: pixel-bits of the bits that take part).
    pub fn samples(&self) -> u64 {
        if self.bits.is_empty() {
            self.hist.iter().sum()
        } else {
            self.gray_hist().iter().sum()
        }
    }

    /// The measured level, with at least [`MIN_SAMPLES`] values (for pure Gray stacks, also
    /// at least [`MIN_BETWEEN`] of them between fully dark and fully lit).
    pub fn median(&self) -> Option<f32> {
        if self.bits.is_empty() {
            return hist_median(&self.hist);
        }
        let hist = self.gray_hist();
        let n: u64 = hist.iter().sum();
        let between: u64 = hist[BINS / 10..BINS - BINS / 10].iter().sum();
        if (between as f64) < MIN_BETWEEN * n as f64 {
            return None;
        }
        hist_median(&hist)
    }

    /// Measures the sampled rows of `band`, whose first row is camera row `row0`, rows
    /// `stride` apart ([`row_stride`] of the whole camera). `config` gives the thresholds (its
    /// edge level is replaced by 0.5).
    pub fn add_band(&mut self, band: &StackView, row0: u32, stride: u32, config: &DecodeConfig) {
        let m = band.manifest;
        let w = m.camera.width as usize;
        let first = (stride - row0 % stride) % stride;
        let rows: Vec<usize> = (first..m.camera.height)
            .step_by(stride as usize)
            .map(|r| r as usize)
            .collect();
        if rows.is_empty() {
            return;
        }
        let pick = |s: &SamplesRef| -> Samples {
            match s {
                SamplesRef::U8(v) => Samples::U8(
                    rows.iter()
                        .flat_map(|&r| &v[r * w..(r + 1) * w])
                        .copied()
                        .collect(),
                ),
                SamplesRef::U16(v) => Samples::U16(
                    rows.iter()
                        .flat_map(|&r| &v[r * w..(r + 1) * w])
                        .copied()
                        .collect(),
                ),
            }
        };
        let mut manifest = m.clone();
        manifest.camera.height = rows.len() as u32;
        let sub = Stack {
            frames: band.frames.par_iter().map(pick).collect(),
            manifest,
        };
        let half = DecodeConfig {
            gray_edge_level: Some(0.5),
            ..config.clone()
        };
        let params = DecodeParams::new(&sub.manifest, &half);
        let mut out = DecodeOutput::empty(&sub.manifest);
        crate::decode::cpu::decode(&sub, &params, &mut out, 0);
        self.add_decoded(&sub, &params, &out);
    }

    fn add_decoded(&mut self, stack: &Stack, params: &DecodeParams, out: &DecodeOutput) {
        if !stack
            .manifest
            .pattern
            .axes
            .iter()
            .any(|c| c.line_shifts > 0)
        {
            self.add_gray(stack, params, out);
            return;
        }
        let roles = stack.manifest.roles();
        let white = &stack.frames[roles.white];
        let black = &stack.frames[roles.black];
        for code in &stack.manifest.pattern.axes {
            if code.line_shifts == 0 {
                continue;
            }
            let a = code.axis.index();
            let ax = &params.axis[a];
            let maps = out.axis(code.axis).expect("every coded axis has maps");
            let unit = ax.unit_px as f32;
            let hist = par_hist(out.mask.len(), |i| {
                let c = maps.coord_px[i];
                if out.mask[i] != 0 {
                    return None;
                }
                let k = (c / unit).round();
                if (c - k * unit).abs() > WINDOW_PX || k < 1.0 {
                    return None;
                }
                let (b, wt) = (black.get(i), white.get(i));
                let contrast = wt - b;
                let k = k as u32;
                (k.saturating_sub(1)..=k + 1)
                    .filter(|&j| j >= 1 && j < ax.stripes)
                    .map(|j| {
                        let bit = (j.trailing_zeros() + ax.fine_bits) as usize;
                        (stack.frames[roles.gray[a][bit]].get(i) - b) / contrast
                    })
                    .min_by(|x, y| (x - 0.5).abs().total_cmp(&(y - 0.5).abs()))
            });
            add_hist(&mut self.hist, &hist);
        }
    }

    /// Pure Gray stacks: every Gray bit's normalised values over the pixels with signal (not
    /// `no_signal` or `saturated` at level 0.5), and the range of the valid coordinates.
    fn add_gray(&mut self, stack: &Stack, params: &DecodeParams, out: &DecodeOutput) {
        let roles = stack.manifest.roles();
        let white = &stack.frames[roles.white];
        let black = &stack.frames[roles.black];
        for code in &stack.manifest.pattern.axes {
            let a = code.axis.index();
            let ax = &params.axis[a];
            let maps = out.axis(code.axis).expect("every coded axis has maps");
            let (lo, hi) = maps
                .coord_px
                .par_iter()
                .zip(&out.mask)
                .filter(|(_, &m)| m == 0)
                .map(|(&c, _)| (c, c))
                .reduce(
                    || (f32::INFINITY, f32::NEG_INFINITY),
                    |x, y| (x.0.min(y.0), x.1.max(y.1)),
                );
            let r = &mut self.range_px[a];
            *r = (r.0.min(lo), r.1.max(hi));
            for b in ax.fine_bits..ax.bits {
                let frame = &stack.frames[roles.gray[a][b as usize]];
                let period_px = (2u64 << (b - ax.fine_bits)) as f32 * ax.unit_px as f32;
                let hist = par_hist(out.mask.len(), |i| {
                    // 1 no_signal, 2 saturated: no contrast to normalise by.
                    if out.mask[i] == 1 || out.mask[i] == 2 {
                        return None;
                    }
                    let (bl, wt) = (black.get(i), white.get(i));
                    Some((frame.get(i) - bl) / (wt - bl))
                });
                match self
                    .bits
                    .iter_mut()
                    .find(|s| s.axis == a && s.period_px == period_px)
                {
                    Some(s) => add_hist(&mut s.hist, &hist),
                    None => self.bits.push(BitStats {
                        axis: a,
                        period_px,
                        hist,
                    }),
                }
            }
        }
    }
}
