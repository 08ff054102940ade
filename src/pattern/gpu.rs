//! GPU host of the `pattern` kernel: renders projector frames of a [`PatternSet`].

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext};
use crate::pattern::{FrameRole, PatternSet};
use crate::shaders;

pub use super::params::PatternRenderParams;

/// Renders `role` on the GPU as `width * height` 8-bit pixels (row-major), in bands of rows
/// that fit one storage binding.
pub fn render(
    ctx: &GpuContext,
    set: &PatternSet,
    role: FrameRole,
    level_on: u8,
    level_off: u8,
) -> Result<Vec<u8>> {
    let kernel = shaders::PATTERN;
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
        let uniform = ctx.uniform("gcls.pattern.params", &params);
        let out = ctx.storage("gcls.pattern.out", words as u64 * 4);
        let bind = ctx.bind("gcls.pattern.bind", &pipeline, &[&uniform, &out]);
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        ctx.queue.submit([encoder.finish()]);
        let bytes = ctx
            .read_back("pattern", &[(&out, words as u64 * 4)])?
            .remove(0);
        image.extend_from_slice(&bytes[..(rows * w) as usize]);
        row0 += rows;
    }
    Ok(image)
}
