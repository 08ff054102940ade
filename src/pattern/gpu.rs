//! GPU host of the `pattern_render` kernel: renders projector frames of a [`PatternSet`].

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext};
use crate::pattern::{Axis, FrameRole, PatternSet};
use crate::shaders;

/// Must be kept in sync with `Params` in shaders/pattern_render.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq, Eq)]
pub struct PatternRenderParams {
    pub width: u32,
    pub height: u32,
    pub kind: u32,
    pub axis: u32,
    pub bit: u32,
    pub inverse: u32,
    pub unit_px: u32,
    pub period_px: u32,
    pub line_width_px: u32,
    pub offset_px: u32,
    pub level_on: u32,
    pub level_off: u32,
    pub row0: u32,
    pub words: u32,
    pub grid_width: u32,
    pub _pad: u32,
}

const _: () = assert!(
    std::mem::size_of::<PatternRenderParams>() == 64,
    "WGSL Params is 64 bytes"
);
const _: () = assert!(std::mem::offset_of!(PatternRenderParams, offset_px) == 36);
const _: () = assert!(std::mem::offset_of!(PatternRenderParams, row0) == 48);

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
            FrameRole::White => p.kind = 0,
            FrameRole::Black => p.kind = 1,
            FrameRole::Gray { axis, bit, inverse } => {
                p.kind = 2;
                p.axis = axis.index() as u32;
                p.bit = bit;
                p.inverse = inverse as u32;
                p.unit_px = axis_of(axis).gray_unit_px;
            }
            FrameRole::Line { axis, shift } => {
                let code = axis_of(axis);
                p.kind = 3;
                p.axis = axis.index() as u32;
                p.period_px = code.line_period_px;
                p.line_width_px = code.line_width_px;
                p.offset_px = (shift * code.line_step_px()) % code.line_period_px;
            }
        }
        p
    }
}

/// Renders `role` on the GPU as `width * height` 8-bit pixels (row-major), in bands of rows
/// that fit one storage binding.
pub fn render(
    ctx: &GpuContext,
    set: &PatternSet,
    role: FrameRole,
    level_on: u8,
    level_off: u8,
) -> Result<Vec<u8>> {
    let kernel = shaders::PATTERN_RENDER;
    let _guard = ctx.exclusive();
    let pipeline = ctx.pipeline(&kernel)?;
    let (w, h) = (set.projector.width as u64, set.projector.height as u64);
    // Bands of whole rows, a multiple of 4 rows so every band starts on a word.
    let max_rows = ((ctx.max_binding_bytes() / w.max(1)) / 4 * 4).max(4);
    let mut image = Vec::with_capacity((w * h) as usize);
    let mut row0 = 0u64;
    while row0 < h {
        let rows = max_rows.min(h - row0);
        let words = (rows * w).div_ceil(4) as u32;
        let (gx, gy) = dispatch_grid(words, kernel.workgroup_size);
        let mut params = PatternRenderParams::new(set, role, level_on, level_off);
        params.row0 = row0 as u32;
        params.words = words;
        params.grid_width = gx * kernel.workgroup_size;
        let uniform = ctx.uniform("gcls.pattern_render.params", &params);
        let out = ctx.storage("gcls.pattern_render.out", words as u64 * 4);
        let bind = ctx.bind("gcls.pattern_render.bind", &pipeline, &[&uniform, &out]);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        ctx.queue.submit([encoder.finish()]);
        let bytes = ctx
            .read_back("pattern_render", &[(&out, words as u64 * 4)])?
            .remove(0);
        image.extend_from_slice(&bytes[..(rows * w) as usize]);
        row0 += rows;
    }
    Ok(image)
}
