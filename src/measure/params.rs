//! The parameter block of shaders/measure.wgsl (with its layout asserts) and the GPU
//! measurement's timings.

use bytemuck::{Pod, Zeroable};

/// The kernel's parameter block. Must be kept in sync with `Params` in shaders/measure.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq, Eq)]
pub struct HeightParams {
    /// Pixels in this band.
    pub band_pixels: u32,
    /// Invocations per dispatch row (workgroups.x × 64).
    pub grid_width: u32,
    /// Padding to the WGSL layout.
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
    /// Uploading the inputs (s).
    pub upload_s: f64,
    /// The kernel (s).
    pub kernel_s: f64,
    /// Reading the outputs back (s).
    pub readback_s: f64,
    /// Bands the image was measured in.
    pub bands: u32,
}
