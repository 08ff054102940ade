//! The decode stage's shared definitions: the mask reasons, the configuration, the output
//! maps and timings, and the parameter block of shaders/decode.wgsl (with its layout asserts)
//! that the CPU twin ([`super::cpu`]) and the GPU host ([`super::gpu`]) both read.

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;
use serde::Serialize;

use crate::pattern::{Axis, MAX_LINE_SHIFTS};
use crate::stack::{CameraInfo, Manifest};

/// Why a pixel is masked: the code written in `mask.png`, counted in `summary.json`, and
/// returned by the kernel. The one definition: the twin's constants below derive from it, and a
/// test checks the constants of shaders/decode.wgsl against it.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MaskReason {
    /// Decoded.
    Valid = 0,
    /// White minus black below the contrast threshold.
    NoSignal = 1,
    /// White at or above the saturation level.
    Saturated = 2,
    /// The decoded coordinate falls outside the projector.
    OutOfRange = 3,
    /// A Gray bit too close to its threshold to trust.
    AmbiguousBit = 4,
    /// The line-shift signal too weak for a phase.
    LineWeak = 5,
    /// The line-shift phase disagrees with the Gray-code stripe.
    Inconsistent = 6,
    /// A mixed ("flying") pixel: its line profile's harmonics disagree
    /// (`DecodeConfig::mixed_max_chi2`).
    Mixed = 7,
}

impl MaskReason {
    /// Every reason, in code order.
    pub const ALL: [MaskReason; 8] = [
        MaskReason::Valid,
        MaskReason::NoSignal,
        MaskReason::Saturated,
        MaskReason::OutOfRange,
        MaskReason::AmbiguousBit,
        MaskReason::LineWeak,
        MaskReason::Inconsistent,
        MaskReason::Mixed,
    ];

    /// The code in masks and in the kernel's output.
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// The name in `summary.json`.
    pub const fn name(self) -> &'static str {
        match self {
            MaskReason::Valid => "valid",
            MaskReason::NoSignal => "no_signal",
            MaskReason::Saturated => "saturated",
            MaskReason::OutOfRange => "out_of_range",
            MaskReason::AmbiguousBit => "ambiguous_bit",
            MaskReason::LineWeak => "line_weak",
            MaskReason::Inconsistent => "inconsistent",
            MaskReason::Mixed => "mixed",
        }
    }

    /// The name of its constant in shaders/decode.wgsl and in the CPU twin.
    pub const fn kernel_name(self) -> &'static str {
        match self {
            MaskReason::Valid => "VALID",
            MaskReason::NoSignal => "NO_SIGNAL",
            MaskReason::Saturated => "SATURATED",
            MaskReason::OutOfRange => "OUT_OF_RANGE",
            MaskReason::AmbiguousBit => "AMBIGUOUS",
            MaskReason::LineWeak => "LINE_WEAK",
            MaskReason::Inconsistent => "INCONSISTENT",
            MaskReason::Mixed => "MIXED",
        }
    }
}

/// Mask reason codes and names, as written in `mask.png` and counted in `summary.json`
/// ([`MaskReason`] in code order).
pub const MASK_REASONS: [(u8, &str); 8] = {
    let mut out = [(0u8, ""); 8];
    let mut i = 0;
    while i < MaskReason::ALL.len() {
        out[i] = (MaskReason::ALL[i] as u8, MaskReason::ALL[i].name());
        i += 1;
    }
    out
};

// The kernel's mask codes under the shader's names, for the twin's line-by-line code.
/// [`MaskReason::Valid`]'s code.
pub const VALID: u32 = MaskReason::Valid.code();
/// [`MaskReason::NoSignal`]'s code.
pub const NO_SIGNAL: u32 = MaskReason::NoSignal.code();
/// [`MaskReason::Saturated`]'s code.
pub const SATURATED: u32 = MaskReason::Saturated.code();
/// [`MaskReason::OutOfRange`]'s code.
pub const OUT_OF_RANGE: u32 = MaskReason::OutOfRange.code();
/// [`MaskReason::AmbiguousBit`]'s code.
pub const AMBIGUOUS: u32 = MaskReason::AmbiguousBit.code();
/// [`MaskReason::LineWeak`]'s code.
pub const LINE_WEAK: u32 = MaskReason::LineWeak.code();
/// [`MaskReason::Inconsistent`]'s code.
pub const INCONSISTENT: u32 = MaskReason::Inconsistent.code();
/// [`MaskReason::Mixed`]'s code.
pub const MIXED: u32 = MaskReason::Mixed.code();
/// The stripe index of a pixel the kernel did not decode (`NO_STRIPE` in the shader).
pub const NO_STRIPE: u32 = u32::MAX;
/// Set by the kernel on the stripe of an axis it found `inconsistent`: the stripe is the Gray
/// code's, the coordinate the Gray stripe's with the line-shift phase, both left for
/// [`super::settle`] to decide from the neighbours (`UNSETTLED_STRIPE` in the shader). No map
/// that leaves the decode carries it.
pub const UNSETTLED_STRIPE: u32 = 1 << 30;

/// Decoding thresholds and the noise model. `None` thresholds default relative to the bit depth.
#[derive(Clone, Debug, Serialize)]
pub struct DecodeConfig {
    /// White − black below this (LSB) is `no_signal` (shadow). Default: 3 % of full scale.
    pub min_contrast_lsb: Option<f32>,
    /// White at or above this (LSB) is `saturated`. Default: full scale.
    pub saturation_lsb: Option<f32>,
    /// `|I − I_ref|` below this (LSB) makes a Gray bit ambiguous. Default: 1 % of full scale.
    pub min_bit_margin_lsb: Option<f32>,
    /// Read noise (LSB, standard deviation) for the uncertainty. Default: 1 LSB of an 8-bit
    /// scale (`full_scale / 255`).
    pub read_noise_lsb: Option<f32>,
    /// Shot-noise variance per unit signal (LSB² per LSB); 0 ignores shot noise.
    pub shot_noise_lsb_per_lsb: f32,
    /// Boundary-bit strength (fraction of full) below which the line shift may move the stripe.
    pub switch_ratio: f32,
    /// Boundary-bit strength below which a mid-period pixel is `inconsistent`.
    pub consistency_ratio: f32,
    /// Strength (fraction of full) the stripe's other boundary bit must keep for the line
    /// shift to move the stripe across a weak one; below it the pixel is `inconsistent`
    /// (docs/algorithms.md, "Stripe boundaries": washed-out Gray bits, as under subsurface scattering,
    /// cannot tell which edge the pixel is next to), left for [`super::settle`]. Default 0.95.
    pub switch_far_ratio: f32,
    /// How near (in blur σ, the line profile's per pixel, at least a camera pixel's box
    /// `1/√12` px) the pixel must lie to the edge for the line shift to move the stripe across
    /// it; a weak boundary bit farther from its edge is `inconsistent` (docs/algorithms.md, "Stripe
    /// boundaries": a bit read wrong that far from its edge would have flipped at nearly its
    /// full strength, and a bit that reads weak there has lost contrast, not position).
    pub switch_reach_sigmas: f32,
    /// First-harmonic amplitude / contrast below which the line is `line_weak`.
    pub min_line_ratio: f32,
    /// Blur (px, Gaussian σ) assumed when it cannot be estimated (fewer than 5 shifts).
    pub assumed_blur_px: f32,
    /// Pure Gray-code axes (no line shift): the blur σ_e (projector px, Gaussian σ) of a stripe
    /// edge as one camera pixel sees it (projector defocus and the pixel's footprint combined),
    /// from which the boundary bits place the pixel inside its stripe (docs/algorithms.md, "Pure Gray
    /// code"). 0 disables the refinement: stripe centres, σ = unit/√12. Default 0.5 px, the
    /// line shift's `assumed_blur_px`: a projector focused to about a third of a pixel seen by
    /// camera pixels of about one projector px (`√(0.33² + 1/12) ≈ 0.44`); a σ_e 30 % off
    /// still leaves the error 3–9 times below the stripe centre's at unit 1 px.
    pub gray_edge_blur_px: f32,
    /// Mixed ("flying") pixels on line-shift axes, where a camera pixel sees two surfaces at
    /// a depth edge: the pixel is `mixed` (reason 7) when the residual phases of harmonics 2
    /// and 3 against the first exceed this χ² in units of their noise (docs/algorithms.md, "Mixed
    /// pixels"). 0 (the default) turns the test off.
    pub mixed_max_chi2: f32,
    /// Without inverse frames, the level at which a Gray bit flips, as a fraction of the
    /// pixel's white − black contrast above black (docs/algorithms.md, "Gray edge level"): 0.5 for a
    /// linear projector, `0.5^γ` for one with a power-law response of exponent γ. `None` (the
    /// default) measures it from the stack's line shifts and uses the measurement where it
    /// lies more than [`EDGE_LEVEL_TOLERANCE`] from 0.5, else 0.5. Ignored with inverse frames
    /// (a bit is read against its inverse, which no response curve moves).
    pub gray_edge_level: Option<f32>,
    /// Settling `inconsistent` pixels from their neighbours (module docs of [`super::settle`]):
    /// the half-width (camera px) of the square window whose valid pixels' coordinates are
    /// fitted by a plane; 0 turns settling off. Default 3 (7×7).
    pub settle_radius_px: u32,
    /// The most (projector px) a settled coordinate may lie from the neighbours' plane. Default
    /// 1 px: an eighth of the shortest line period in use, so that the other candidates lie
    /// 7 px or more from the plane.
    pub settle_tolerance_px: f32,
    /// Flying pixels by the neighbourhood jump test (module docs of [`super::flying`]): a
    /// valid pixel of a line-shift axis is masked `mixed` (reason 7) where, along its row or
    /// column, the linear extrapolations of the two pixels on each side differ by more than
    /// this (projector px) and the pixel lies more than a quarter of it from both (both
    /// thresholds also grow with the pixels' σ). Default 1 px; 0 turns the test off.
    pub edge_jump_px: f32,
}

/// How far (fraction of contrast) a measured Gray edge level must lie from 0.5 before the
/// decode uses it instead of 0.5 ([`DecodeConfig::gray_edge_level`]).
pub const EDGE_LEVEL_TOLERANCE: f32 = 0.1;

impl Default for DecodeConfig {
    fn default() -> Self {
        DecodeConfig {
            min_contrast_lsb: None,
            saturation_lsb: None,
            min_bit_margin_lsb: None,
            read_noise_lsb: None,
            shot_noise_lsb_per_lsb: 0.0,
            switch_ratio: 0.5,
            consistency_ratio: 0.25,
            switch_far_ratio: 0.95,
            switch_reach_sigmas: 2.0,
            min_line_ratio: 0.05,
            assumed_blur_px: 0.5,
            gray_edge_blur_px: 0.5,
            mixed_max_chi2: 0.0,
            gray_edge_level: None,
            settle_radius_px: 3,
            settle_tolerance_px: 1.0,
            edge_jump_px: 1.0,
        }
    }
}

/// The `gcls decode` flags that set a [`DecodeConfig`]; `None` keeps the default.
#[derive(Clone, Copy, Debug, Default)]
pub struct DecodeFlags {
    /// `--min-contrast` (LSB).
    pub min_contrast: Option<f32>,
    /// `--saturation` (LSB).
    pub saturation: Option<f32>,
    /// `--min-bit-margin` (LSB).
    pub min_bit_margin: Option<f32>,
    /// `--read-noise` (LSB).
    pub read_noise: Option<f32>,
    /// `--shot-gain` (LSB² per LSB).
    pub shot_gain: f32,
    /// `--gray-edge-blur` (projector px).
    pub gray_edge_blur: Option<f32>,
    /// `--mixed-max-chi2`.
    pub mixed_max_chi2: Option<f32>,
    /// `--gray-edge-level` (fraction of the contrast; `None`: measured).
    pub gray_edge_level: Option<f32>,
    /// `--settle-radius` (camera px; 0: off).
    pub settle_radius: Option<u32>,
    /// `--edge-jump` (projector px; 0: off).
    pub edge_jump: Option<f32>,
}

impl DecodeConfig {
    /// The defaults with `flags` laid over them; a negative or non-finite threshold, noise or
    /// blur is refused naming its flag.
    pub fn with_flags(flags: &DecodeFlags) -> crate::error::Result<Self> {
        for (flag, v) in [
            ("--min-contrast", flags.min_contrast),
            ("--saturation", flags.saturation),
            ("--min-bit-margin", flags.min_bit_margin),
            ("--read-noise", flags.read_noise),
            ("--shot-gain", Some(flags.shot_gain)),
            ("--gray-edge-blur", flags.gray_edge_blur),
            ("--edge-jump", flags.edge_jump),
        ] {
            if let Some(v) = v {
                crate::limits::check_f64(flag, v as f64, 0.0, f32::MAX as f64)?;
            }
        }
        if let Some(r) = flags.settle_radius {
            crate::limits::check_f64("--settle-radius", r as f64, 0.0, 64.0)?;
        }
        if let Some(e) = flags.gray_edge_level {
            crate::limits::check_f64("--gray-edge-level", e as f64, 0.02, 0.98)?;
        }
        let defaults = DecodeConfig::default();
        Ok(DecodeConfig {
            min_contrast_lsb: flags.min_contrast,
            saturation_lsb: flags.saturation,
            min_bit_margin_lsb: flags.min_bit_margin,
            read_noise_lsb: flags.read_noise,
            shot_noise_lsb_per_lsb: flags.shot_gain,
            gray_edge_blur_px: flags.gray_edge_blur.unwrap_or(defaults.gray_edge_blur_px),
            mixed_max_chi2: flags.mixed_max_chi2.unwrap_or(defaults.mixed_max_chi2),
            gray_edge_level: flags.gray_edge_level,
            settle_radius_px: flags.settle_radius.unwrap_or(defaults.settle_radius_px),
            edge_jump_px: flags.edge_jump.unwrap_or(defaults.edge_jump_px),
            ..defaults
        })
    }
}

/// The thresholds in force for one camera (LSB).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Thresholds {
    /// White − black below this is no signal (LSB).
    pub min_contrast_lsb: f32,
    /// White at or above this is saturated (LSB).
    pub saturation_lsb: f32,
    /// `|I − I_ref|` below this makes a Gray bit ambiguous (LSB).
    pub min_bit_margin_lsb: f32,
    /// Read noise σ (LSB).
    pub read_noise_lsb: f32,
}

impl DecodeConfig {
    /// Resolves the defaults against `camera`'s bit depth.
    pub fn thresholds(&self, camera: CameraInfo) -> Thresholds {
        let fs = camera.full_scale();
        Thresholds {
            min_contrast_lsb: self.min_contrast_lsb.unwrap_or(0.03 * fs),
            saturation_lsb: self.saturation_lsb.unwrap_or(fs),
            min_bit_margin_lsb: self.min_bit_margin_lsb.unwrap_or(0.01 * fs),
            read_noise_lsb: self.read_noise_lsb.unwrap_or(fs / 255.0),
        }
    }
}

/// The maps of one coded axis.
#[derive(Clone, Debug)]
pub struct AxisMaps {
    /// The axis.
    pub axis: Axis,
    /// Projector coordinate (px; column c covers [c, c+1)); NaN where masked.
    pub coord_px: Vec<f32>,
    /// Its standard uncertainty (px); NaN where masked.
    pub sigma_px: Vec<f32>,
    /// The Gray stripe index after the boundary rule (and [`super::settle`]); `u32::MAX` where
    /// not decoded.
    pub stripe: Vec<u32>,
}

/// Wall-clock time per phase (s).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    /// Reading and decoding the frame files. When the stack is streamed, this runs beside the
    /// other phases (see `read_wait_s`).
    pub read_s: f64,
    /// Time the decoder waited for the next band of frames: the part of `read_s` that did not
    /// overlap decoding.
    pub read_wait_s: f64,
    /// Setting up the kernel and its buffers.
    pub setup_s: f64,
    /// Uploading the frames to the device (0 on the CPU).
    pub upload_s: f64,
    /// The kernel.
    pub kernel_s: f64,
    /// Settling `inconsistent` pixels from their neighbours (`super::settle`), on the CPU.
    pub settle_s: f64,
    /// Reading the maps back from the device (0 on the CPU).
    pub readback_s: f64,
    /// Writing the outputs.
    pub write_s: f64,
    /// Bands the stack was decoded in.
    pub bands: u32,
}

/// Everything decoded from one stack.
#[derive(Clone, Debug)]
pub struct DecodeOutput {
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// One entry per coded axis, in the manifest's order.
    pub axes: Vec<AxisMaps>,
    /// Mask reason per pixel (see [`MASK_REASONS`]).
    pub mask: Vec<u8>,
    /// White − black per pixel (LSB).
    pub modulation_lsb: Vec<f32>,
    /// The Gray edge level measured and used, where it was measured
    /// ([`DecodeConfig::gray_edge_level`]).
    pub gray_edge_level: Option<EdgeLevel>,
    /// Pixels the kernel found `inconsistent` that [`super::settle`] made valid.
    pub settled_pixels: u64,
}

/// What the decode measured and used ([`DecodeConfig::gray_edge_level`], measured by `crate::decode::passes::edge`);
/// written to `summary.json` as `gray_edge_level`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct EdgeLevel {
    /// The measured level (fraction of the contrast above black), where enough pixels were
    /// near an edge.
    pub measured: Option<f32>,
    /// Pixels measured.
    pub samples: u64,
    /// The level the decode used.
    pub used: f32,
    /// Decode passes over the frames: 2 where a streamed decode had to read the stack again
    /// at the measured level.
    pub passes: u32,
}

impl DecodeOutput {
    /// Zeroed outputs for `manifest`.
    pub fn empty(manifest: &Manifest) -> Self {
        let n = (manifest.camera.width * manifest.camera.height) as usize;
        DecodeOutput {
            width: manifest.camera.width,
            height: manifest.camera.height,
            axes: manifest
                .pattern
                .axes
                .iter()
                .map(|c| AxisMaps {
                    axis: c.axis,
                    coord_px: crate::mem::zeroed(n),
                    sigma_px: crate::mem::zeroed(n),
                    stripe: crate::mem::zeroed(n),
                })
                .collect(),
            mask: crate::mem::zeroed(n),
            modulation_lsb: crate::mem::zeroed(n),
            gray_edge_level: None,
            settled_pixels: 0,
        }
    }

    /// The maps of `axis`, if coded.
    pub fn axis(&self, axis: Axis) -> Option<&AxisMaps> {
        self.axes.iter().find(|m| m.axis == axis)
    }

    /// Pixel counts per mask reason, in [`MASK_REASONS`] order.
    pub fn counts(&self) -> [u64; 8] {
        self.mask
            .par_chunks(1 << 16)
            .map(|chunk| {
                let mut c = [0u64; 8];
                for &m in chunk {
                    c[(m as usize).min(7)] += 1;
                }
                c
            })
            .reduce(
                || [0u64; 8],
                |mut a, b| {
                    a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                    a
                },
            )
    }
}

/// Per-axis parameters. Must be kept in sync with `AxisParams` in shaders/decode.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct AxisParams {
    /// Gray bits.
    pub bits: u32,
    /// Projector px per Gray step (the period with a line shift).
    pub unit_px: u32,
    /// Projected stripes (codes at or above are out of range).
    pub stripes: u32,
    /// Line-shift frames n (0: Gray only).
    pub shifts: u32,
    /// Line period p (px).
    pub period_px: f32,
    /// Line width w (px).
    pub line_width_px: f32,
    /// Bit m − 1 set when harmonic m (1..3) is used.
    pub harmonics: u32,
    /// Harmonic compared with the first to estimate the blur (0: none).
    pub beta_harmonic: u32,
    /// Blur factor β used without that harmonic.
    pub beta_default: f32,
    /// Upper clamp of the blur factor β.
    pub beta_max: f32,
    /// Frame of Gray bit 0; bit b at +b, its inverse at +bits+b.
    pub gray_frame0: u32,
    /// Frame of line shift 0; shift k at +k.
    pub line_frame0: u32,
    /// Projected Gray bits finer than the line period (`AxisCode::fine_bits`): bits
    /// `0..fine_bits` of the `bits` frames, checked against the line shift; the period's Gray
    /// code is bits `fine_bits..bits`.
    pub fine_bits: u32,
    /// Mixed pixels: the χ² of harmonics 2 and 3 against the first above which the line
    /// profile is not one surface's (`DecodeConfig::mixed_max_chi2`); 0 turns the test off.
    pub mixed_chi2: f32,
    /// Padding to the WGSL layout.
    pub _pad: [u32; 2],
    /// Per harmonic m = 1..3 at [m − 1]: (box_m, box_{n−m}/box_m, box_{n+m}/box_m, sign of box_m), box_j = sin(π j w / p) / (π j).
    pub box_coef: [[f32; 4]; 3],
}
crate::shaders::wgsl_layout!(AxisParams as "AxisParams", size 112, {
    bits: 0,
    unit_px: 4,
    stripes: 8,
    shifts: 12,
    period_px: 16,
    line_width_px: 20,
    harmonics: 24,
    beta_harmonic: 28,
    beta_default: 32,
    beta_max: 36,
    gray_frame0: 40,
    line_frame0: 44,
    fine_bits: 48,
    mixed_chi2: 52,
    _pad: 56,
    box_coef: 64,
});

/// The kernel's parameter block. Must be kept in sync with `Params` in shaders/decode.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct DecodeParams {
    /// Pixels in this band.
    pub band_pixels: u32,
    /// Texels per frame layer (grid_width × the band's rows of texels).
    pub frame_words: u32,
    /// 8 or 16 (Rgba8Uint or Rgba16Uint frames).
    pub bits_per_sample: u32,
    /// Frame index of white (frames uploaded in canonical order).
    pub white: u32,
    /// Frame index of black.
    pub black: u32,
    /// 1 when the Gray bits have inverse frames.
    pub has_inverse: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Bit a set when axis a (0 columns, 1 rows) is coded.
    pub axes_mask: u32,
    /// White − black below this is no signal (LSB).
    pub min_contrast: f32,
    /// White at or above this is saturated (LSB).
    pub saturation: f32,
    /// `|I − I_ref|` below this makes a Gray bit ambiguous (LSB).
    pub min_bit_margin: f32,
    /// Read noise plus quantization variance (LSB²).
    pub read_noise_var: f32,
    /// Shot-noise variance per unit signal (LSB per LSB).
    pub shot_noise_gain: f32,
    /// Boundary bit `|d| / d_full` below which the line shift may move the stripe.
    pub switch_ratio: f32,
    /// Boundary bit `|d| / d_full` below which a mid-period pixel is inconsistent.
    pub consistency_ratio: f32,
    /// First-harmonic amplitude / contrast below which the line is weak.
    pub min_line_ratio: f32,
    /// σ_e (px), the edge blur of pure Gray stripes; 0: no refinement (stripe centres).
    pub gray_edge_blur: f32,
    /// √2 σ_e: the distance from an edge is `gray_erfinv_scale · erfinv(t)`.
    pub gray_erfinv_scale: f32,
    /// 1 / σ_e².
    pub gray_inv_blur2: f32,
    /// 2 / (π σ_e²): (dt/dx)² at the edge.
    pub gray_slope2: f32,
    /// [`DecodeConfig::switch_far_ratio`].
    pub switch_far_ratio: f32,
    /// Without inverses, the Gray bits' threshold as a fraction `e` of the contrast above
    /// black ([`DecodeConfig::gray_edge_level`]); 0.5 with inverses.
    pub gray_edge_level: f32,
    /// `ln ½ / ln e`: the inverse of the power-law response that puts the edge at `e`, with
    /// which the boundary bits are linearised where `e ≠ 0.5` (1 otherwise).
    pub gray_inv_gamma: f32,
    /// [`DecodeConfig::switch_reach_sigmas`], squared.
    pub switch_reach2: f32,
    /// Per-axis parameters (0 columns, 1 rows).
    pub axis: [AxisParams; 2],
    /// (cos, sin) of 2π k / n for axis a, shift k, at entry 32a + k, two per vec4.
    pub dft: [[f32; 4]; 32],
}
crate::shaders::wgsl_layout!(DecodeParams as "Params", size 832, {
    band_pixels: 0,
    frame_words: 4,
    bits_per_sample: 8,
    white: 12,
    black: 16,
    has_inverse: 20,
    grid_width: 24,
    axes_mask: 28,
    min_contrast: 32,
    saturation: 36,
    min_bit_margin: 40,
    read_noise_var: 44,
    shot_noise_gain: 48,
    switch_ratio: 52,
    consistency_ratio: 56,
    min_line_ratio: 60,
    gray_edge_blur: 64,
    gray_erfinv_scale: 68,
    gray_inv_blur2: 72,
    gray_slope2: 76,
    switch_far_ratio: 80,
    gray_edge_level: 84,
    gray_inv_gamma: 88,
    switch_reach2: 92,
    axis: 96,
    dft: 320,
});

/// The order in which frames are handed to the kernel (indices into the manifest's frames):
/// white, black, then per coded axis the projected gray bits from the lowest up, their inverses
/// alike, the line shifts 0...
/// The kernel then finds every frame by arithmetic, with no lookup table.
pub fn canonical_order(manifest: &Manifest) -> Vec<usize> {
    let roles = manifest.roles();
    let mut order = vec![roles.white, roles.black];
    for code in &manifest.pattern.axes {
        let a = code.axis.index();
        order.extend(&roles.gray[a]);
        order.extend(&roles.gray_inverse[a]);
        order.extend(&roles.line[a]);
    }
    order
}

/// Highest harmonic the line-shift estimator may use for `n` shifts: up to 3, below Nyquist
/// (2m < n), so that the harmonics are orthogonal over the period.
pub fn harmonics_for(n: u32) -> u32 {
    ((n.saturating_sub(1)) / 2).clamp(1, 3)
}

/// The kernel's pipeline-overridable constants for `params`: the stack's structure, so that
/// the paths it does not use are compiled out (lavapipe runs both sides of every branch).
pub fn kernel_constants(params: &DecodeParams) -> [(&'static str, f64); 10] {
    let line_axes = (0..2)
        .filter(|&a| params.axes_mask & (1 << a) != 0 && params.axis[a].shifts > 0)
        .fold(0u32, |m, a| m | (1 << a));
    [
        ("AXES_MASK", params.axes_mask as f64),
        ("LINE_AXES", line_axes as f64),
        (
            "HAS_INVERSE",
            if params.has_inverse == 1 { 1.0 } else { 0.0 },
        ),
        ("BITS0", params.axis[0].bits as f64),
        ("BITS1", params.axis[1].bits as f64),
        ("SHIFTS0", params.axis[0].shifts as f64),
        ("SHIFTS1", params.axis[1].shifts as f64),
        ("FINE0", params.axis[0].fine_bits as f64),
        ("FINE1", params.axis[1].fine_bits as f64),
        (
            "GRAY_REFINE",
            if params.gray_edge_blur > 0.0 {
                1.0
            } else {
                0.0
            },
        ),
    ]
}

impl DecodeParams {
    /// The parameters of `manifest` under `config`; band fields (`band_pixels`, `frame_words`,
    /// `grid_width`) are left for the caller.
    pub fn new(manifest: &Manifest, config: &DecodeConfig) -> Self {
        let t = config.thresholds(manifest.camera);
        let mut p = DecodeParams {
            bits_per_sample: if manifest.camera.bit_depth > 8 { 16 } else { 8 },
            white: 0,
            black: 1,
            has_inverse: manifest.pattern.inverse as u32,
            min_contrast: t.min_contrast_lsb,
            saturation: t.saturation_lsb,
            min_bit_margin: t.min_bit_margin_lsb,
            read_noise_var: t.read_noise_lsb * t.read_noise_lsb + 1.0 / 12.0,
            shot_noise_gain: config.shot_noise_lsb_per_lsb,
            switch_ratio: config.switch_ratio,
            consistency_ratio: config.consistency_ratio,
            switch_far_ratio: config.switch_far_ratio,
            switch_reach2: config.switch_reach_sigmas * config.switch_reach_sigmas,
            min_line_ratio: config.min_line_ratio,
            gray_edge_level: 0.5,
            gray_inv_gamma: 1.0,
            ..Zeroable::zeroed()
        };
        if !manifest.pattern.inverse {
            let e = config.gray_edge_level.unwrap_or(0.5).clamp(0.02, 0.98);
            p.gray_edge_level = e;
            p.gray_inv_gamma = 0.5f32.ln() / e.ln();
        }
        let blur = config.gray_edge_blur_px.max(0.0);
        if blur > 0.0 {
            p.gray_edge_blur = blur;
            p.gray_erfinv_scale = std::f32::consts::SQRT_2 * blur;
            p.gray_inv_blur2 = 1.0 / (blur * blur);
            p.gray_slope2 = 2.0 / (std::f32::consts::PI * blur * blur);
        }
        let mut next_frame = 2u32;
        for code in &manifest.pattern.axes {
            let a = code.axis.index();
            p.axes_mask |= 1 << a;
            let n = code.line_shifts;
            let period = code.line_period_px.max(1) as f32;
            let w = code.line_width_px as f32;
            let boxc = |j: u32| -> f32 {
                let j = j as f32;
                (std::f32::consts::PI * j * w / period).sin() / (std::f32::consts::PI * j)
            };
            let k = harmonics_for(n);
            let box1 = boxc(1);
            let mut box_coef = [[0f32; 4]; 3];
            let mut harmonics = 0u32;
            for m in 1..=k {
                let bm = boxc(m);
                // A harmonic whose box coefficient nearly vanishes (m = 2 for w = p/2) carries
                // no position and is left out.
                if bm.abs() >= 0.2 * box1 {
                    harmonics |= 1 << (m - 1);
                    let flip = if bm < 0.0 { -1.0 } else { 1.0 };
                    box_coef[m as usize - 1] = [bm, boxc(n - m) / bm, boxc(n + m) / bm, flip];
                }
            }
            // The harmonic compared with the first to estimate blur: the strongest of 2..=K.
            let beta_harmonic = (2..=k)
                .filter(|&m| harmonics & (1 << (m - 1)) != 0)
                .max_by(|&x, &y| {
                    box_coef[x as usize - 1][0]
                        .abs()
                        .total_cmp(&box_coef[y as usize - 1][0].abs())
                })
                .unwrap_or(0);
            let beta_of = |sigma_px: f32| {
                2.0 * std::f32::consts::PI.powi(2) * sigma_px * sigma_px / (period * period)
            };
            let bits = code.projected_bit_count();
            p.axis[a] = AxisParams {
                bits,
                unit_px: code.decoded_step_px(),
                stripes: manifest.pattern.decoded_stripes(code),
                fine_bits: code.fine_bits(),
                mixed_chi2: config.mixed_max_chi2.max(0.0),
                _pad: [0; 2],
                shifts: n,
                period_px: period,
                line_width_px: w,
                harmonics,
                beta_harmonic,
                beta_default: beta_of(config.assumed_blur_px),
                beta_max: beta_of(period / 4.0),
                gray_frame0: next_frame,
                line_frame0: next_frame + bits * (1 + manifest.pattern.inverse as u32),
                box_coef,
            };
            next_frame = p.axis[a].line_frame0 + n;
            for s in 0..n.min(MAX_LINE_SHIFTS) {
                let angle = std::f64::consts::TAU * s as f64 / n as f64;
                let e = 32 * a + s as usize;
                p.dft[e / 2][2 * (e % 2)] = angle.cos() as f32;
                p.dft[e / 2][2 * (e % 2) + 1] = angle.sin() as f32;
            }
        }
        p
    }
}
