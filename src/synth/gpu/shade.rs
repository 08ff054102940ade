//! GPU host of the `shade` kernel: the per-frame irradiance of a band from its samples, left
//! on the device for the sensor pass; and the frame's pattern profiles as a texture, which
//! both the shade kernel and the fused sensor kernel read.

use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, GpuContext};
use crate::shaders;

pub use crate::synth::params::ShadeParams;

/// One frame's blurred pattern profiles ([`crate::synth::pattern_profiles`]) on the device:
/// an Rg32Float texture of [`crate::gpu::TEX_WIDTH`] texels a row holding the
/// `proj_width·K + 1` column pairs from row 0 (pair i at `(i % TEX_WIDTH, i / TEX_WIDTH)`), then
/// the `proj_height·K + 1` row pairs from the next free row, `row0 = (proj_width·K + TEX_WIDTH)
/// / TEX_WIDTH` (K = [`crate::synth::params::PROFILE_SUBSAMPLES`]). Lavapipe gathers texels in vector
/// loads, where storage-buffer loads at data-dependent indices go lane by lane.
pub struct PatternTexture {
    /// The texture's view, bound by the shade and sensor kernels.
    pub view: wgpu::TextureView,
}

impl PatternTexture {
    /// Uploads `profiles` (`proj_width·K + 1` column pairs, then `proj_height·K + 1` row pairs).
    pub fn upload(
        ctx: &GpuContext,
        label: &str,
        profiles: &[[f32; 2]],
        proj_width: u32,
        proj_height: u32,
    ) -> Result<PatternTexture> {
        let k = crate::synth::params::PROFILE_SUBSAMPLES;
        let tex = crate::gpu::TEX_WIDTH;
        let (cols, rows) = (
            (proj_width * k + 1) as usize,
            (proj_height * k + 1) as usize,
        );
        assert_eq!(profiles.len(), cols + rows, "pattern profiles");
        let row0 = (proj_width * k + tex) / tex;
        let height = row0 + (rows as u32).div_ceil(tex);
        let max_dim = ctx.limits.max_texture_dimension_2d;
        if tex > max_dim || height > max_dim {
            return Err(Error::limits(
                "projector",
                format!(
                    "{proj_width}x{proj_height} px needs pattern textures of {tex}x{height} texels"
                ),
                format!("this adapter's {max_dim}; use --device cpu"),
            ));
        }
        let mut data = vec![[0.0f32; 2]; (tex * height) as usize];
        data[..cols].copy_from_slice(&profiles[..cols]);
        let start = (row0 * tex) as usize;
        data[start..start + rows].copy_from_slice(&profiles[cols..]);
        Ok(PatternTexture {
            view: ctx.texture_with_data(
                label,
                wgpu::TextureFormat::Rg32Float,
                (tex, height, 8),
                bytemuck::cast_slice(&data),
            ),
        })
    }
}

/// The context's shared 1×1 texture of `format`, bound where a kernel variant reads nothing
/// from it.
pub fn unused_texture(ctx: &GpuContext, format: wgpu::TextureFormat) -> wgpu::TextureView {
    ctx.placeholder_texture(format)
        .create_view(&Default::default())
}

/// Encodes the shading of one frame: `samples` (ss² per pixel, the geometry pass's
/// `samples.view`) and the blurred frame's `pattern` into `irradiance` (electrons per pixel).
pub fn shade(
    ctx: &GpuContext,
    params: ShadeParams,
    samples: &wgpu::TextureView,
    pattern: &PatternTexture,
    irradiance: &wgpu::Buffer,
    encoder: &mut wgpu::CommandEncoder,
) -> Result<()> {
    shade_with_bounces(ctx, params, samples, pattern, None, irradiance, encoder)
}

/// [`shade`], adding the once-reflected light of `bounces` (`(view, n)`: `n` samples a pixel,
/// the interreflection pass's output) when given.
pub fn shade_with_bounces(
    ctx: &GpuContext,
    mut params: ShadeParams,
    samples: &wgpu::TextureView,
    pattern: &PatternTexture,
    bounces: Option<(&wgpu::TextureView, u32)>,
    irradiance: &wgpu::Buffer,
    encoder: &mut wgpu::CommandEncoder,
) -> Result<()> {
    let kernel = shaders::SHADE;
    let pipeline = ctx.pipeline_with(
        &kernel,
        &[
            ("GAMMA", f64::from(u8::from(params.gamma != 1.0))),
            ("BOUNCES", f64::from(bounces.map_or(0, |b| b.1))),
        ],
    )?;
    let no_bounces;
    let bounce_view = match bounces {
        Some((view, _)) => view,
        None => {
            no_bounces = unused_texture(ctx, wgpu::TextureFormat::Rgba32Float);
            &no_bounces
        }
    };
    let (gx, gy) = dispatch_grid(params.width * params.rows, kernel.workgroup_size);
    params.grid_width = gx * kernel.workgroup_size;
    let uniform = ctx.uniform("gcls.shade.params", &params);
    let bind = ctx.bind_resources(
        "gcls.shade.bind",
        &pipeline,
        &[
            uniform.as_entire_binding(),
            wgpu::BindingResource::TextureView(samples),
            wgpu::BindingResource::TextureView(&pattern.view),
            irradiance.as_entire_binding(),
            wgpu::BindingResource::TextureView(bounce_view),
        ],
    );
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(&pipeline);
    pass.set_bind_group(0, &bind, &[]);
    pass.dispatch_workgroups(gx, gy, 1);
    Ok(())
}
