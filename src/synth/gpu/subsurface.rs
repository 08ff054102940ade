//! GPU host of the `subsurface` kernel: the subsurface spread of one frame's band irradiance
//! (`[material] subsurface`) in place, between the shade and sensor passes: a rows pass into a
//! band buffer, then the columns pass mixed back into the irradiance.

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext};
use crate::shaders;

pub use crate::synth::params::SubsurfaceParams;

/// The rows pass's output for one band, allocated once per band.
pub struct Subsurface {
    rows: wgpu::Buffer,
}

impl Subsurface {
    /// A rows buffer for `pixels` values.
    pub fn new(ctx: &GpuContext, pixels: u64) -> Subsurface {
        Subsurface {
            rows: ctx.storage("gcls.subsurface.rows", pixels.max(1) * 4),
        }
    }

    /// Encodes the spread of `irradiance` (the shade kernel's output, `params.rows ×
    /// params.width` values) in place; `truth` is the band's geometry-pass truth (3 vectors a
    /// pixel).
    pub fn encode(
        &self,
        ctx: &GpuContext,
        mut params: SubsurfaceParams,
        truth: &wgpu::Buffer,
        irradiance: &wgpu::Buffer,
        encoder: &mut wgpu::CommandEncoder,
    ) -> Result<()> {
        let kernel = shaders::SUBSURFACE;
        let (gx, gy) = dispatch_grid(params.width * params.rows, kernel.workgroup_size);
        params.grid_width = gx * kernel.workgroup_size;
        let uniform = ctx.uniform("gcls.subsurface.params", &params);
        for (columns, src, dst) in [
            (false, irradiance, &self.rows),
            (true, &self.rows, irradiance),
        ] {
            let pipeline =
                ctx.pipeline_with(&kernel, &[("COLUMNS", f64::from(u8::from(columns)))])?;
            let bind = ctx.bind_resources(
                "gcls.subsurface.bind",
                &pipeline,
                &[
                    uniform.as_entire_binding(),
                    truth.as_entire_binding(),
                    src.as_entire_binding(),
                    dst.as_entire_binding(),
                ],
            );
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        Ok(())
    }
}
