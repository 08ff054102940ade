//! GPU host of the `sensor` kernel: camera blur, noise and quantization of one frame's band,
//! written as packed words into a band buffer that holds every frame.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext};
use crate::shaders;

/// Largest camera blur radius the shader's tap table holds (px).
pub const MAX_BLUR_RADIUS: u32 = 15;

/// Must match `Params` in shaders/sensor.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct SensorParams {
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// First camera row written by the band.
    pub row0: u32,
    /// Rows written by the band.
    pub rows: u32,
    /// First camera row held in the irradiance buffer.
    pub irr_row0: u32,
    /// Rows held in the irradiance buffer.
    pub irr_rows: u32,
    /// Blur radius (px).
    pub radius: u32,
    /// Bit depth: 8 packs 4 samples per word, more pack 2.
    pub bits: u32,
    /// Noise seed (32 bits).
    pub seed: u32,
    /// Frame index.
    pub frame: u32,
    /// 1 adds shot and read noise.
    pub noise: u32,
    /// First output word of this frame in the band buffer.
    pub out_offset: u32,
    /// Output words of the band.
    pub words: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Electrons at full scale.
    pub full_well_e: f32,
    /// Read noise (electrons, σ).
    pub read_noise_e: f32,
    /// Normalised 1-D blur taps for offsets 0..=radius.
    pub weights: [[f32; 4]; 4],
}

const _: () = assert!(std::mem::size_of::<SensorParams>() == 128);

impl SensorParams {
    /// Samples per output word.
    pub fn per_word(&self) -> u32 {
        if self.bits == 8 {
            4
        } else {
            2
        }
    }
}

/// Gaussian taps of σ `blur_px` (camera px), radius ⌈3σ⌉ up to [`MAX_BLUR_RADIUS`],
/// normalised so the 2-D kernel sums to 1.
pub fn blur_taps(blur_px: f32) -> (u32, [[f32; 4]; 4]) {
    let mut w = [[0.0f32; 4]; 4];
    if blur_px <= 0.0 {
        w[0][0] = 1.0;
        return (0, w);
    }
    let radius = ((3.0 * blur_px).ceil() as u32).min(MAX_BLUR_RADIUS);
    let raw: Vec<f64> = (0..=radius)
        .map(|k| (-(k as f64).powi(2) / (2.0 * (blur_px as f64).powi(2))).exp())
        .collect();
    let sum: f64 = raw[0] + 2.0 * raw[1..].iter().sum::<f64>();
    for (k, r) in raw.iter().enumerate() {
        w[k / 4][k % 4] = (r / sum) as f32;
    }
    (radius, w)
}

/// Bytes of an irradiance buffer of `pixels` values: padded to whole vec4s, as the kernel
/// reads it.
pub fn irradiance_bytes(pixels: u64) -> u64 {
    (pixels * 4).next_multiple_of(16)
}

/// Encodes the sensor pass of one frame's band into `out` at `params.out_offset`;
/// `irradiance` holds [`irradiance_bytes`] for its pixels.
pub fn sensor(
    ctx: &GpuContext,
    mut params: SensorParams,
    irradiance: &wgpu::Buffer,
    out: &wgpu::Buffer,
    encoder: &mut wgpu::CommandEncoder,
) -> Result<()> {
    let kernel = shaders::SENSOR;
    let bits8 = params.bits == 8;
    let quad =
        params.radius == 0 && bits8 && ((params.row0 - params.irr_row0) * params.width) % 4 == 0;
    let pipeline = ctx.pipeline_with(
        &kernel,
        &[
            ("RADIUS", f64::from(params.radius)),
            ("NOISE", f64::from(u8::from(params.noise == 1))),
            ("BITS8", f64::from(u8::from(bits8))),
            ("QUAD", f64::from(u8::from(quad))),
        ],
    )?;
    let (gx, gy) = dispatch_grid(params.words, kernel.workgroup_size);
    params.grid_width = gx * kernel.workgroup_size;
    let uniform = ctx.uniform("gcls.sensor.params", &params);
    let bind = ctx.bind("gcls.sensor.bind", &pipeline, &[&uniform, irradiance, out]);
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(&pipeline);
    pass.set_bind_group(0, &bind, &[]);
    pass.dispatch_workgroups(gx, gy, 1);
    Ok(())
}
