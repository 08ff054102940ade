//! GCLS pattern sets: Gray code plus line shifting, for a projector of any resolution.
//!
//! Conventions (shared by the renderer, the decoder and the manifests):
//! - Projector column `c` covers the continuous coordinate interval `[c, c + 1)` px; rows alike.
//! - Gray code: stripe index `s = floor(c / gray_unit_px)`, code `g = s ^ (s >> 1)`; the frame of
//!   bit `b` (b = 0 is the least significant, finest bit) lights column `c` iff `(g >> b) & 1`.
//!   The inverse frame is its complement. Stripes at or beyond `stripes()` are not projected codes.
//! - Line shift: frame `k` of `n` lights column `c` iff `(c - k * period / n) mod period < width`,
//!   so the line of frame `k` covers `[k * step, k * step + width)` modulo the period.
//! - In a GCLS set the Gray code numbers the line periods and the line shift places the
//!   coordinate inside one. `gcls patterns` makes the Gray step one period; stacks of other
//!   tools may carry a Gray code finer than the period by a power of two (bits below the
//!   period's, [`AxisCode::fine_bits`]: a consistency check in the decoder) and may lack the
//!   least significant bits of their code ([`AxisCode::gray_lowest_bit`]).
//! - Default frame order: white, black, then per axis the Gray bits from the most significant
//!   down (each followed by its inverse when inverses are on), then the line shifts `0..n`.

pub mod cpu;
mod frames;
pub mod gpu;
pub mod params;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

pub use frames::{write_projector_frames, PatternManifest};

/// Largest number of Gray bits per axis (65,536 stripes).
pub const MAX_GRAY_BITS: u32 = 16;
/// Largest number of line-shift frames per axis; bounds the decoder's per-pixel work.
pub const MAX_LINE_SHIFTS: u32 = 32;

/// The direction a code varies along.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// The code varies along projector x: it identifies columns.
    Columns,
    /// The code varies along projector y: it identifies rows.
    Rows,
}

impl Axis {
    /// 0 for columns, 1 for rows: the index used in GPU tables.
    pub fn index(self) -> usize {
        match self {
            Axis::Columns => 0,
            Axis::Rows => 1,
        }
    }

    /// The lowercase name used in manifests and file names.
    pub fn name(self) -> &'static str {
        match self {
            Axis::Columns => "columns",
            Axis::Rows => "rows",
        }
    }
}

/// A projector's resolution in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Projector {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
}

/// The code along one axis: Gray bits and, optionally, line shifts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisCode {
    /// Which projector axis this code identifies.
    pub axis: Axis,
    /// Number of Gray-code bits.
    pub gray_bits: u32,
    /// Projector pixels per Gray-code step (1 for a plain per-pixel Gray code).
    pub gray_unit_px: u32,
    /// Line period (px); 0 when the axis has no line-shift frames.
    #[serde(default)]
    pub line_period_px: u32,
    /// Line width (px).
    #[serde(default)]
    pub line_width_px: u32,
    /// Number of line-shift frames; the line moves by `line_period_px / line_shifts` px a frame.
    #[serde(default)]
    pub line_shifts: u32,
    /// The least significant Gray bit that was projected: bits `0..gray_lowest_bit` of the
    /// code were not (SLStudio projects only the top bits of its code), so the finest stripe
    /// projected is `gray_unit_px << gray_lowest_bit` px wide. A manifest may omit it: when its
    /// frames list only Gray bits `L..gray_bits` of an axis, gcls infers `L`
    /// ([`crate::stack::Manifest::load`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub gray_lowest_bit: u32,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}

impl AxisCode {
    /// True when the axis carries line-shift frames.
    pub fn has_line_shift(&self) -> bool {
        self.line_shifts > 0
    }

    /// The line's step between consecutive shift frames (px).
    pub fn line_step_px(&self) -> u32 {
        self.line_period_px
            .checked_div(self.line_shifts)
            .unwrap_or(0)
    }

    /// The Gray bits that were projected, `gray_lowest_bit..gray_bits`.
    pub fn projected_bits(&self) -> std::ops::Range<u32> {
        self.gray_lowest_bit..self.gray_bits
    }

    /// Number of projected Gray bits.
    pub fn projected_bit_count(&self) -> u32 {
        self.gray_bits.saturating_sub(self.gray_lowest_bit)
    }

    /// Width (px) of the finest projected Gray stripe: `gray_unit_px << gray_lowest_bit`, the
    /// unit the projected bits alone number (bits `L..B` of the Gray code of `floor(c / U)` are
    /// the Gray code of `floor(c / (U << L))`: `gray(s) >> L = gray(s >> L)`).
    pub fn projected_unit_px(&self) -> u64 {
        (self.gray_unit_px as u64) << self.gray_lowest_bit.min(32)
    }

    /// Projected Gray bits finer than the line period (0 without line shift, or when the
    /// finest projected stripe is one period wide): `log2(period / projected unit)`. The
    /// decoder reads the period's Gray code from the bits above them, which are the Gray code
    /// of `floor(c / period)`, and checks the finer ones against the line shift.
    pub fn fine_bits(&self) -> u32 {
        if !self.has_line_shift() {
            return 0;
        }
        let ratio = self.line_period_px as u64 / self.projected_unit_px().max(1);
        ratio.max(1).trailing_zeros()
    }

    /// The step (px) one decoded stripe spans: the line period with line shift, else the
    /// finest projected Gray stripe.
    pub fn decoded_step_px(&self) -> u32 {
        if self.has_line_shift() {
            self.line_period_px
        } else {
            self.projected_unit_px().min(u32::MAX as u64) as u32
        }
    }
}

/// The role of one frame in a stack.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "role", rename_all = "lowercase")]
pub enum FrameRole {
    /// Full illumination: the reference for "lit".
    White,
    /// No illumination: the reference for "unlit".
    Black,
    /// One Gray-code bit (b = 0 is the least significant), or its inverse.
    Gray {
        /// The axis coded.
        axis: Axis,
        /// The bit (0 = least significant).
        bit: u32,
        /// True for the complement frame.
        #[serde(default)]
        inverse: bool,
    },
    /// One line-shift frame.
    Line {
        /// The axis coded.
        axis: Axis,
        /// The shift index, `0..line_shifts`.
        shift: u32,
    },
}

impl FrameRole {
    /// A short name used in file names: `white`, `columns_gray7_inv`, `rows_line3`.
    pub fn file_stem(&self) -> String {
        match *self {
            FrameRole::White => "white".into(),
            FrameRole::Black => "black".into(),
            FrameRole::Gray { axis, bit, inverse } => {
                format!(
                    "{}_gray{}{}",
                    axis.name(),
                    bit,
                    if inverse { "_inv" } else { "" }
                )
            }
            FrameRole::Line { axis, shift } => format!("{}_line{}", axis.name(), shift),
        }
    }
}

/// A complete pattern sequence for one projector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatternSet {
    /// The projector resolution.
    pub projector: Projector,
    /// Whether every Gray frame has an inverse frame.
    pub inverse: bool,
    /// The coded axes (at most one entry per axis).
    pub axes: Vec<AxisCode>,
}

/// Reflected binary Gray code of `s`.
pub fn gray_encode(s: u32) -> u32 {
    s ^ (s >> 1)
}

/// Inverse of [`gray_encode`].
pub fn gray_decode(mut g: u32) -> u32 {
    let mut s = g;
    g >>= 1;
    while g != 0 {
        s ^= g;
        g >>= 1;
    }
    s
}

/// Bits needed to number `n` stripes (at least 1).
pub fn bits_for(n: u32) -> u32 {
    (32 - n.saturating_sub(1).leading_zeros()).max(1)
}

impl PatternSet {
    /// The default GCLS set: for each axis, Gray code with one step per line period, then
    /// `period_px` line shifts of one pixel each.
    pub fn gcls(
        projector: Projector,
        axes: &[Axis],
        period_px: u32,
        line_width_px: u32,
        inverse: bool,
    ) -> Result<Self> {
        let axes = axes
            .iter()
            .map(|&axis| {
                let extent = extent(projector, axis);
                AxisCode {
                    axis,
                    gray_bits: bits_for(extent.div_ceil(period_px.max(1))),
                    gray_unit_px: period_px,
                    line_period_px: period_px,
                    line_width_px,
                    line_shifts: period_px,
                    gray_lowest_bit: 0,
                }
            })
            .collect();
        let set = PatternSet {
            projector,
            inverse,
            axes,
        };
        set.validate()?;
        Ok(set)
    }

    /// A plain Gray-code set (no line shift) with `unit_px` projector pixels per code step.
    pub fn gray_only(
        projector: Projector,
        axes: &[Axis],
        unit_px: u32,
        inverse: bool,
    ) -> Result<Self> {
        let axes = axes
            .iter()
            .map(|&axis| AxisCode {
                axis,
                gray_bits: bits_for(extent(projector, axis).div_ceil(unit_px.max(1))),
                gray_unit_px: unit_px,
                line_period_px: 0,
                line_width_px: 0,
                line_shifts: 0,
                gray_lowest_bit: 0,
            })
            .collect();
        let set = PatternSet {
            projector,
            inverse,
            axes,
        };
        set.validate()?;
        Ok(set)
    }

    /// The set `gcls patterns` flags name: [`PatternSet::gray_only`] with a
    /// `gray_only_unit_px` (`--gray-only-unit`), else [`PatternSet::gcls`]; a zero period,
    /// line width or unit is refused naming its flag.
    pub fn from_flags(
        projector: Projector,
        axes: &[Axis],
        period_px: u32,
        line_width_px: u32,
        inverse: bool,
        gray_only_unit_px: Option<u32>,
    ) -> Result<Self> {
        crate::limits::check_positive_px("--period", period_px)?;
        crate::limits::check_positive_px("--line-width", line_width_px)?;
        if let Some(u) = gray_only_unit_px {
            crate::limits::check_positive_px("--gray-only-unit", u)?;
        }
        match gray_only_unit_px {
            Some(unit) => PatternSet::gray_only(projector, axes, unit, inverse),
            None => PatternSet::gcls(projector, axes, period_px, line_width_px, inverse),
        }
    }

    /// The code of `axis`, if the set codes it.
    pub fn axis(&self, axis: Axis) -> Option<&AxisCode> {
        self.axes.iter().find(|a| a.axis == axis)
    }

    /// Number of projected stripes along `code.axis`: `ceil(extent / gray_unit_px)`.
    pub fn stripes(&self, code: &AxisCode) -> u32 {
        extent(self.projector, code.axis).div_ceil(code.gray_unit_px)
    }

    /// Number of stripes the decoder numbers along `code.axis`: `ceil(extent / step)` with
    /// the step of [`AxisCode::decoded_step_px`] (the period with line shift).
    pub fn decoded_stripes(&self, code: &AxisCode) -> u32 {
        extent(self.projector, code.axis).div_ceil(code.decoded_step_px().max(1))
    }

    /// Checks that the set can be projected and decoded; the message names the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, msg: String| Err(Error::param(field, msg));
        if self.projector.width == 0 || self.projector.height == 0 {
            return bad(
                "projector",
                format!(
                    "{}x{} px is empty",
                    self.projector.width, self.projector.height
                ),
            );
        }
        crate::limits::check_pixels("projector", self.projector.width, self.projector.height)?;
        if self.axes.is_empty() {
            return bad(
                "axes",
                "at least one axis (columns or rows) must be coded".into(),
            );
        }
        for (i, a) in self.axes.iter().enumerate() {
            if self.axes[..i].iter().any(|b| b.axis == a.axis) {
                return bad("axes", format!("axis {} listed twice", a.axis.name()));
            }
            let name = a.axis.name();
            if a.gray_unit_px == 0 {
                return bad(&format!("{name}.gray_unit_px"), "must be at least 1".into());
            }
            if a.gray_bits == 0 || a.gray_bits > MAX_GRAY_BITS {
                return bad(
                    &format!("{name}.gray_bits"),
                    format!("{} is outside 1..={MAX_GRAY_BITS}", a.gray_bits),
                );
            }
            if a.gray_lowest_bit >= a.gray_bits {
                return bad(
                    &format!("{name}.gray_lowest_bit"),
                    format!(
                        "{} leaves none of the {} Gray bits projected",
                        a.gray_lowest_bit, a.gray_bits
                    ),
                );
            }
            let stripes = self.stripes(a);
            if (stripes as u64) > (1u64 << a.gray_bits) {
                return bad(
                    &format!("{name}.gray_bits"),
                    format!(
                        "{} bits number {} stripes, the projector needs {stripes}",
                        a.gray_bits,
                        1u64 << a.gray_bits
                    ),
                );
            }
            if a.has_line_shift() {
                let p = a.line_period_px;
                if a.line_shifts > MAX_LINE_SHIFTS || a.line_shifts < 3 {
                    return bad(
                        &format!("{name}.line_shifts"),
                        format!("{} is outside 3..={MAX_LINE_SHIFTS}", a.line_shifts),
                    );
                }
                if p % a.line_shifts != 0 {
                    return bad(
                        &format!("{name}.line_period_px"),
                        format!(
                            "period {p} px is not a multiple of {} shifts",
                            a.line_shifts
                        ),
                    );
                }
                if a.line_width_px == 0 || a.line_width_px >= p {
                    return bad(
                        &format!("{name}.line_width_px"),
                        format!("{} px must be in 1..{p} (the period)", a.line_width_px),
                    );
                }
                // The period's Gray code must be the bits above the finer ones: the finest
                // projected stripe divides the period by a power of two.
                let unit = a.projected_unit_px();
                if unit > p as u64 || p as u64 % unit != 0 || !(p as u64 / unit).is_power_of_two() {
                    return bad(
                        &format!("{name}.gray_unit_px"),
                        format!(
                            "the finest projected Gray stripe ({} px << gray_lowest_bit {} = \
                             {unit} px) must be the line period {p} px divided by a power of \
                             two (1, 2, 4, ...) in a GCLS set",
                            a.gray_unit_px, a.gray_lowest_bit
                        ),
                    );
                }
                if a.fine_bits() >= a.projected_bit_count() {
                    return bad(
                        &format!("{name}.gray_bits"),
                        format!(
                            "all {} projected Gray bits are finer than the line period {p} px: \
                             no bit numbers the periods",
                            a.projected_bit_count()
                        ),
                    );
                }
            }
        }
        Ok(())
    }

    /// All frame roles in the default order (see the module docs).
    pub fn frames(&self) -> Vec<FrameRole> {
        let mut roles = vec![FrameRole::White, FrameRole::Black];
        for a in &self.axes {
            for bit in a.projected_bits().rev() {
                roles.push(FrameRole::Gray {
                    axis: a.axis,
                    bit,
                    inverse: false,
                });
                if self.inverse {
                    roles.push(FrameRole::Gray {
                        axis: a.axis,
                        bit,
                        inverse: true,
                    });
                }
            }
            for shift in 0..a.line_shifts {
                roles.push(FrameRole::Line {
                    axis: a.axis,
                    shift,
                });
            }
        }
        roles
    }

    /// Whether projector pixel (x, y) is lit in the frame of `role`. This is the reference
    /// definition; the pattern kernel and its CPU twin implement it with integers.
    pub fn is_lit(&self, role: FrameRole, x: u32, y: u32) -> bool {
        match role {
            FrameRole::White => true,
            FrameRole::Black => false,
            FrameRole::Gray { axis, bit, inverse } => {
                let code = self.axis(axis).expect("role of an uncoded axis");
                let coord = if axis == Axis::Columns { x } else { y };
                let g = gray_encode(coord / code.gray_unit_px);
                (((g >> bit) & 1) == 1) != inverse
            }
            FrameRole::Line { axis, shift } => {
                let code = self.axis(axis).expect("role of an uncoded axis");
                let coord = if axis == Axis::Columns { x } else { y };
                let p = code.line_period_px;
                let offset = (shift * code.line_step_px()) % p;
                (coord + p - offset) % p < code.line_width_px
            }
        }
    }
}

/// The projector's extent (px) along `axis`.
pub fn extent(projector: Projector, axis: Axis) -> u32 {
    match axis {
        Axis::Columns => projector.width,
        Axis::Rows => projector.height,
    }
}
