//! GPU host of the `shade` kernel: the per-frame irradiance of a band from its samples, left
//! on the device for the sensor pass.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext};
use crate::shaders;

/// Must match `Params` in shaders/shade.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct ShadeParams {
    /// Camera width (px).
    pub width: u32,
    /// Rows in the band, blur halo included.
    pub rows: u32,
    /// Samples per pixel (ss²).
    pub samples: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Projector width (px).
    pub proj_width: u32,
    /// Projector height (px).
    pub proj_height: u32,
    /// Electrons for albedo 1 facing the projector at the reference distance under full white.
    pub white_e: f32,
    /// Electrons for albedo 1 from ambient light.
    pub ambient_e: f32,
    /// Projector black as a fraction of its white.
    pub black_level: f32,
    /// Padding.
    pub _pad: [u32; 3],
}

const _: () = assert!(std::mem::size_of::<ShadeParams>() == 48);

/// Encodes the shading of one frame: `samples` (ss² per pixel) and the blurred frame's
/// `pattern` profiles ([`crate::render::pattern_profiles`], `[f32; 2]` pairs) into
/// `irradiance` (electrons per pixel).
pub fn shade(
    ctx: &GpuContext,
    mut params: ShadeParams,
    samples: &wgpu::Buffer,
    pattern: &wgpu::Buffer,
    irradiance: &wgpu::Buffer,
    encoder: &mut wgpu::CommandEncoder,
) -> Result<()> {
    let kernel = shaders::SHADE;
    let pipeline = ctx.pipeline(&kernel)?;
    let (gx, gy) = dispatch_grid(params.width * params.rows, kernel.workgroup_size);
    params.grid_width = gx * kernel.workgroup_size;
    let uniform = ctx.uniform("gcls.shade.params", &params);
    let bind = ctx.bind(
        "gcls.shade.bind",
        &pipeline,
        &[&uniform, samples, pattern, irradiance],
    );
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(&pipeline);
    pass.set_bind_group(0, &bind, &[]);
    pass.dispatch_workgroups(gx, gy, 1);
    Ok(())
}
