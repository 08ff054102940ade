//! The parameter block of shaders/measure.wgsl (with its layout asserts) and the GPU
//! measurement's timings.

use bytemuck::{Pod, Zeroable};

/// The kernel's parameter block. Must be kept in sync with `Params` in shaders/measure.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq, Eq)]
pub struct HeightParams {
    pub band_pixels: u32,
    pub grid_width: u32,
    pub _pad: [u32; 2],
}
crate::shaders::wgsl_layout!(HeightParams as "Params", size 16, {
    band_pixels: 0,
    grid_width: 4,
    _pad: 8,
});

/// Timings of one GPU measurement (s).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct HeightTimings {
    pub upload_s: f64,
    pub kernel_s: f64,
    pub readback_s: f64,
    pub bands: u32,
}
