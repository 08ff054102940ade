//! Frame layouts of other structured-light tools: the pattern set a tool projects for a
//! projector and the order of its frames, so that `gcls stack DIR --layout NAME` writes the
//! manifest of a stack captured with that tool. Each preset follows the tool's pattern
//! generator (file and function named in [`Layout::source`]); `docs/layouts.md` describes
//! them for users.
//!
//! All four use gcls's Gray code `g = s ^ (s >> 1)` of the projector column (row) `s` with
//! one-pixel stripes (gcls's own: one stripe per line period), most significant bit first.

use crate::error::{Error, Result};
use crate::pattern::{bits_for, Axis, AxisCode, FrameRole, PatternSet, Projector};

/// A tool whose frame order `gcls stack --layout` knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Layout {
    /// gcls's own order (`gcls patterns`): white, black, per axis the Gray bits from the most
    /// significant down (each followed by its inverse), then the line shifts.
    Gcls,
    /// OpenCV's `structured_light::GrayCodePattern`: per axis (columns, then rows) the
    /// `ceil(log2(extent))` Gray bits from the most significant down, each as a pair whose
    /// first frame is dark where the bit is set (gcls's inverse frame) and whose second is
    /// lit there; then white and black, appended as in OpenCV's `cap_pattern.cpp` sample.
    Opencv,
    /// SLStudio's Gray codec (`EncoderGrayCode`): white, black, then the 10 most significant
    /// bits of the `ceil(log2(width))`-bit column code and the 6 most significant bits of
    /// the `ceil(log2(height))`-bit row code, no inverses.
    Slstudio,
    /// 3DUNDERWORLD's `GrayCode::generateGrayCode`: white, black, then per axis (columns,
    /// then rows) the `ceil(log2(extent))` Gray bits from the most significant down, each
    /// followed by its inverse.
    #[cfg_attr(feature = "cli", value(name = "3dunderworld"))]
    Underworld,
}

/// Column and row bits SLStudio's Gray codec projects (`Nhorz`, `Nvert` in
/// `src/codec/CodecGrayCode.cpp`).
pub const SLSTUDIO_BITS: [u32; 2] = [10, 6];

impl Layout {
    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Gcls => "gcls",
            Layout::Opencv => "opencv",
            Layout::Slstudio => "slstudio",
            Layout::Underworld => "3dunderworld",
        }
    }

    /// Where the layout comes from.
    pub fn source(self) -> &'static str {
        match self {
            Layout::Gcls => "gcls: src/pattern/, PatternSet::frames",
            Layout::Opencv => {
                "opencv/opencv_contrib: modules/structured_light/src/graycodepattern.cpp, \
                 GrayCodePattern_Impl::generate; samples/cap_pattern.cpp appends white, black"
            }
            Layout::Slstudio => "jakobwilm/slstudio: src/codec/CodecGrayCode.cpp, EncoderGrayCode",
            Layout::Underworld => {
                "theICTlab/3DUNDERWORLD-SLS-GPU_CPU: src/lib/GrayCode/GrayCode.cpp, \
                 GrayCode::generateGrayCode"
            }
        }
    }

    /// The pattern set `gcls stack` flags name: with [`Layout::Gcls`], the one `load` reads from
    /// `patterns` (a `gcls patterns` output, which `--patterns` must give); with another tool's
    /// layout, [`Layout::pattern`] on `projector` (which `--projector` must give, and not
    /// `--patterns`). `load` is passed in, since the pattern manifest names stack entries.
    pub fn pattern_from_flags(
        self,
        patterns: Option<&std::path::Path>,
        projector: Option<(u32, u32)>,
        axes: &[Axis],
        load: impl FnOnce(&std::path::Path) -> Result<PatternSet>,
    ) -> Result<PatternSet> {
        match (self, patterns, projector) {
            (Layout::Gcls, Some(patterns), _) => load(patterns),
            (Layout::Gcls, None, _) => Err(Error::param(
                "--patterns",
                "the gcls layout needs the projected pattern set (a `gcls patterns` \
                 directory); other tools' layouts take --layout NAME --projector WxH",
            )),
            (other, None, Some((width, height))) => {
                other.pattern(Projector { width, height }, axes)
            }
            (other, Some(_), _) => Err(Error::param(
                "--patterns",
                format!(
                    "layout {} defines its own pattern set: give --projector WxH, \
                     not --patterns",
                    other.name()
                ),
            )),
            (other, None, None) => Err(Error::param(
                "--projector",
                format!("layout {} needs the projector size, WxH px", other.name()),
            )),
        }
    }

    /// The pattern set the tool projects on `projector` along `axes` (columns and/or rows, in
    /// this order whatever the order given). Not for [`Layout::Gcls`], whose set comes from
    /// `patterns.json`.
    pub fn pattern(self, projector: Projector, axes: &[Axis]) -> Result<PatternSet> {
        let mut coded: Vec<Axis> = [Axis::Columns, Axis::Rows]
            .into_iter()
            .filter(|a| axes.contains(a))
            .collect();
        coded.dedup();
        let inverse = match self {
            Layout::Gcls => {
                return Err(Error::param(
                    "--layout",
                    "gcls's layout takes its pattern set from --patterns (patterns.json)",
                ))
            }
            Layout::Opencv | Layout::Underworld => true,
            Layout::Slstudio => false,
        };
        let mut codes = Vec::new();
        for axis in coded {
            let extent = crate::pattern::extent(projector, axis);
            let bits = bits_for(extent);
            let lowest = if self == Layout::Slstudio {
                let projected = SLSTUDIO_BITS[axis.index()];
                if bits < projected {
                    return Err(Error::param(
                        "--projector",
                        format!(
                            "SLStudio projects the top {projected} bits of the {} code, but \
                             {extent} px need only {bits}",
                            axis.name()
                        ),
                    ));
                }
                bits - projected
            } else {
                0
            };
            codes.push(AxisCode {
                axis,
                gray_bits: bits,
                gray_unit_px: 1,
                line_period_px: 0,
                line_width_px: 0,
                line_shifts: 0,
                gray_lowest_bit: lowest,
            });
        }
        let set = PatternSet {
            projector,
            inverse,
            axes: codes,
        };
        set.validate()?;
        Ok(set)
    }

    /// The tool's frame order for `set`.
    pub fn frames(self, set: &PatternSet) -> Vec<FrameRole> {
        let gray = |axis, bit, inverse| FrameRole::Gray { axis, bit, inverse };
        match self {
            Layout::Gcls => set.frames(),
            Layout::Opencv => {
                let mut roles = Vec::new();
                for a in &set.axes {
                    for bit in a.projected_bits().rev() {
                        roles.push(gray(a.axis, bit, true));
                        roles.push(gray(a.axis, bit, false));
                    }
                }
                roles.push(FrameRole::White);
                roles.push(FrameRole::Black);
                roles
            }
            Layout::Slstudio | Layout::Underworld => {
                let mut roles = vec![FrameRole::White, FrameRole::Black];
                for a in &set.axes {
                    for bit in a.projected_bits().rev() {
                        roles.push(gray(a.axis, bit, false));
                        if set.inverse {
                            roles.push(gray(a.axis, bit, true));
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
        }
    }
}

/// A frame order for error messages: `1 white, 2 black, 3 columns_gray10, …` (1-based, as
/// the files sort).
pub fn describe_order(roles: &[FrameRole]) -> String {
    roles
        .iter()
        .enumerate()
        .map(|(i, r)| format!("{} {}", i + 1, r.file_stem()))
        .collect::<Vec<_>>()
        .join(", ")
}
