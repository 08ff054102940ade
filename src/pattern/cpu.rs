//! CPU twin of shaders/pattern.wgsl: the same integer math, one u32 word of four
//! pixels at a time, rows in parallel.

use rayon::prelude::*;

use super::params::{PatternRenderParams, KIND_BLACK, KIND_GRAY, KIND_WHITE};
use crate::pattern::{FrameRole, PatternSet};

fn is_lit(params: &PatternRenderParams, x: u32, y: u32) -> bool {
    let coord = if params.axis == 1 { y } else { x };
    match params.kind {
        KIND_WHITE => true,
        KIND_BLACK => false,
        KIND_GRAY => {
            let s = coord / params.unit_px;
            let g = s ^ (s >> 1);
            (((g >> params.bit) & 1) == 1) != (params.inverse == 1)
        }
        _ => {
            // KIND_LINE
            let p = params.period_px;
            (coord + p - params.offset_px) % p < params.line_width_px
        }
    }
}

fn render_word(params: &PatternRenderParams, word: u32) -> u32 {
    let mut packed = 0u32;
    for i in 0..4 {
        let pixel = word * 4 + i;
        let x = pixel % params.width;
        let y = params.row0 + pixel / params.width;
        let level = if is_lit(params, x, y) {
            params.level_on
        } else {
            params.level_off
        };
        packed |= (level & 0xff) << (8 * i);
    }
    packed
}

/// Renders `role` as `width * height` 8-bit pixels (row-major).
pub fn render(set: &PatternSet, role: FrameRole, level_on: u8, level_off: u8) -> Vec<u8> {
    let (w, h) = (set.projector.width as usize, set.projector.height as usize);
    let mut params = PatternRenderParams::new(set, role, level_on, level_off);
    params.words = (w * h).div_ceil(4) as u32;
    let mut image = vec![0u8; params.words as usize * 4];
    image
        .par_chunks_mut(4 * 1024)
        .enumerate()
        .for_each(|(chunk, bytes)| {
            for (j, px) in bytes.chunks_mut(4).enumerate() {
                let word = (chunk * 1024 + j) as u32;
                px.copy_from_slice(&render_word(&params, word).to_le_bytes());
            }
        });
    image.truncate(w * h);
    image
}
