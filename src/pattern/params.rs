//! The parameter block of shaders/pattern.wgsl (with its layout asserts) and its frame
//! kinds, shared by the CPU twin ([`super::cpu`]) and the GPU host ([`super::gpu`]).

use bytemuck::{Pod, Zeroable};

use crate::pattern::{Axis, FrameRole, PatternSet};

// Frame kinds of `PatternRenderParams::kind`; the same constants are in
// shaders/pattern.wgsl (a test checks them).
/// Every pixel lit.
pub const KIND_WHITE: u32 = 0;
/// Every pixel unlit.
pub const KIND_BLACK: u32 = 1;
/// One Gray-code bit (or its inverse).
pub const KIND_GRAY: u32 = 2;
/// One line-shift frame.
pub const KIND_LINE: u32 = 3;

/// Must be kept in sync with `Params` in shaders/pattern.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq, Eq)]
pub struct PatternRenderParams {
    /// Projector width (px).
    pub width: u32,
    /// Projector height (px).
    pub height: u32,
    /// What the frame shows: one of [`KIND_WHITE`], [`KIND_BLACK`], [`KIND_GRAY`], [`KIND_LINE`].
    pub kind: u32,
    /// 0 columns, 1 rows.
    pub axis: u32,
    /// Gray bit (0 = least significant).
    pub bit: u32,
    /// 1 for the inverse Gray frame.
    pub inverse: u32,
    /// Projector px per Gray step.
    pub unit_px: u32,
    /// Line period (px).
    pub period_px: u32,
    /// Line width (px).
    pub line_width_px: u32,
    /// Line offset of this frame (px), below the period.
    pub offset_px: u32,
    /// 8-bit level of lit pixels.
    pub level_on: u32,
    /// 8-bit level of unlit pixels.
    pub level_off: u32,
    /// First projector row of this band.
    pub row0: u32,
    /// u32 words in this band.
    pub words: u32,
    /// Invocations per dispatch row (workgroups.x × 64).
    pub grid_width: u32,
    /// Padding to the WGSL layout.
    pub _pad: u32,
}
crate::shaders::wgsl_layout!(PatternRenderParams as "Params", size 64, {
    width: 0,
    height: 4,
    kind: 8,
    axis: 12,
    bit: 16,
    inverse: 20,
    unit_px: 24,
    period_px: 28,
    line_width_px: 32,
    offset_px: 36,
    level_on: 40,
    level_off: 44,
    row0: 48,
    words: 52,
    grid_width: 56,
    _pad: 60,
});

impl PatternRenderParams {
    /// The parameters of `role` in `set`, lit at `level_on` and unlit at `level_off` (8-bit).
    pub fn new(set: &PatternSet, role: FrameRole, level_on: u8, level_off: u8) -> Self {
        let mut p = PatternRenderParams {
            width: set.projector.width,
            height: set.projector.height,
            level_on: level_on as u32,
            level_off: level_off as u32,
            unit_px: 1,
            period_px: 1,
            ..Zeroable::zeroed()
        };
        let axis_of = |axis: Axis| set.axis(axis).expect("role of an uncoded axis");
        match role {
            FrameRole::White => p.kind = KIND_WHITE,
            FrameRole::Black => p.kind = KIND_BLACK,
            FrameRole::Gray { axis, bit, inverse } => {
                p.kind = KIND_GRAY;
                p.axis = axis.index() as u32;
                p.bit = bit;
                p.inverse = inverse as u32;
                p.unit_px = axis_of(axis).gray_unit_px;
            }
            FrameRole::Line { axis, shift } => {
                let code = axis_of(axis);
                p.kind = KIND_LINE;
                p.axis = axis.index() as u32;
                p.period_px = code.line_period_px;
                p.line_width_px = code.line_width_px;
                p.offset_px = (shift * code.line_step_px()) % code.line_period_px;
            }
        }
        p
    }
}
