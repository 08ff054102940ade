//! GPU host of the `sensor` kernel: camera blur, vignetting, colour-filter gains, noise and quantization of one frame's band,
//! written as packed words into a band buffer that holds every frame; without camera blur it
//! shades its pixels itself (no irradiance buffer between the passes).

use bytemuck::Zeroable;

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext, RowTexture};
use crate::shaders;
use crate::synth::gpu::shade::{unused_texture, PatternTexture, ShadeParams};

pub use crate::synth::params::{blur_taps, SensorParams, MAX_BLUR_RADIUS};

/// The shade kernel's output under camera blur, the sensor kernel's input: electrons per pixel
/// in a [`RowTexture`] (R32Float), which the sensor pass copies into its texture, blurs along x
/// into a second one (`ROWS_PASS`), then blurs along y.
pub struct Irradiance {
    /// Written by [`crate::synth::gpu::shade::shade`].
    shaded: RowTexture,
    /// The `ROWS_PASS` output.
    rows: RowTexture,
}

impl Irradiance {
    /// Pooled buffers and textures for `pixels` values.
    pub fn new(ctx: &GpuContext, pixels: u64) -> Result<Irradiance> {
        let plane = |label| RowTexture::new(ctx, label, wgpu::TextureFormat::R32Float, 4, pixels);
        Ok(Irradiance {
            shaded: plane("gcls.shade.irradiance")?,
            rows: plane("gcls.sensor.blur_rows")?,
        })
    }

    /// The buffer the shade kernel writes.
    pub fn buffer(&self) -> &wgpu::Buffer {
        &self.shaded.buffer
    }
}

/// The shading pass's inputs when the sensor pass shades its own pixels (no camera blur):
/// the shade kernel's parameters, the band's samples and the frame's pattern profiles.
pub struct ShadeIn<'a> {
    /// As for [`crate::synth::gpu::shade::shade`].
    pub params: ShadeParams,
    /// The band's samples (`params.samples` per pixel): the geometry pass's `samples.view`.
    pub samples: &'a wgpu::TextureView,
    /// The frame's pattern profiles.
    pub pattern: &'a PatternTexture,
}

/// Encodes the sensor pass of one frame's band into `out` at `params.out_offset`: from
/// `Irradiance` (written by the shade kernel), or, with `Shaded` and radius 0, shading each
/// pixel itself (the kernel's `SHADE_IN` variant).
pub enum Input<'a> {
    /// The shade kernel's output.
    Irradiance(&'a Irradiance),
    /// Shade in the sensor pass.
    Shaded(ShadeIn<'a>),
}

/// Encodes the sensor pass of one frame's band (see [`Input`]) into `out` at
/// `params.out_offset`.
pub fn sensor(
    ctx: &GpuContext,
    params: SensorParams,
    input: Input<'_>,
    out: &wgpu::Buffer,
    encoder: &mut wgpu::CommandEncoder,
) -> Result<()> {
    let kernel = shaders::SENSOR;
    let bits8 = params.bits == 8;
    let shade_in = matches!(input, Input::Shaded(_));
    assert!(!shade_in || params.radius == 0, "SHADE_IN needs radius 0");
    let pipeline = ctx.pipeline_with(
        &kernel,
        &[
            ("RADIUS", f64::from(params.radius)),
            ("NOISE", f64::from(u8::from(params.noise == 1))),
            ("BITS8", f64::from(u8::from(bits8))),
            ("SHADE_IN", f64::from(u8::from(shade_in))),
            ("VIGNETTING", f64::from(u8::from(params.vignetting_on()))),
            ("GAINS", f64::from(u8::from(params.gains_on()))),
            (
                "GAMMA",
                f64::from(u8::from(
                    matches!(&input, Input::Shaded(s) if s.params.gamma != 1.0),
                )),
            ),
            (
                "SAMPLES",
                f64::from(match &input {
                    Input::Shaded(s) => s.params.samples,
                    Input::Irradiance(_) => 1,
                }),
            ),
        ],
    )?;
    let no_rows_out = ctx.placeholder_storage();
    // The bindings of every variant (`out` is bound but not written by ROWS_PASS; the inputs a
    // variant does not read get placeholders) and one dispatch.
    let run = |encoder: &mut wgpu::CommandEncoder,
               pipeline: &wgpu::ComputePipeline,
               params: &SensorParams,
               invocations: u32,
               (irradiance, shade_params, samples, pattern, rows_out): (
        &wgpu::TextureView,
        &ShadeParams,
        &wgpu::TextureView,
        &wgpu::TextureView,
        &wgpu::Buffer,
    )| {
        let (gx, gy) = dispatch_grid(invocations, kernel.workgroup_size);
        let mut params = *params;
        params.grid_width = gx * kernel.workgroup_size;
        let uniform = ctx.uniform("gcls.sensor.params", &params);
        let shade_uniform = ctx.uniform("gcls.sensor.shade", shade_params);
        let bind = ctx.bind_resources(
            "gcls.sensor.bind",
            pipeline,
            &[
                uniform.as_entire_binding(),
                wgpu::BindingResource::TextureView(irradiance),
                out.as_entire_binding(),
                shade_uniform.as_entire_binding(),
                wgpu::BindingResource::TextureView(samples),
                wgpu::BindingResource::TextureView(pattern),
                rows_out.as_entire_binding(),
            ],
        );
        let mut pass = encoder.begin_compute_pass(&Default::default());
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups(gx, gy, 1);
    };
    match &input {
        Input::Irradiance(irr) => {
            let no_samples = unused_texture(ctx, wgpu::TextureFormat::Rgba32Float);
            let no_pattern = unused_texture(ctx, wgpu::TextureFormat::Rg32Float);
            let none = ShadeParams::zeroed();
            irr.shaded.copy(encoder);
            let source = if params.radius > 0 {
                // The blur along x, over the whole irradiance band (halo rows included).
                let rows_pipeline = ctx.pipeline_with(
                    &kernel,
                    &[("RADIUS", f64::from(params.radius)), ("ROWS_PASS", 1.0)],
                )?;
                run(
                    encoder,
                    &rows_pipeline,
                    &params,
                    params.width * params.irr_rows,
                    (
                        &irr.shaded.view,
                        &none,
                        &no_samples,
                        &no_pattern,
                        &irr.rows.buffer,
                    ),
                );
                irr.rows.copy(encoder);
                &irr.rows.view
            } else {
                &irr.shaded.view
            };
            run(
                encoder,
                &pipeline,
                &params,
                params.words,
                (source, &none, &no_samples, &no_pattern, &no_rows_out),
            );
        }
        Input::Shaded(s) => {
            let no_irradiance = unused_texture(ctx, wgpu::TextureFormat::R32Float);
            run(
                encoder,
                &pipeline,
                &params,
                params.words,
                (
                    &no_irradiance,
                    &s.params,
                    s.samples,
                    &s.pattern.view,
                    &no_rows_out,
                ),
            );
        }
    }
    Ok(())
}
