//! GPU host of the `interreflect` kernel: the bounce samples of one cast band
//! (`[material] interreflection`) from its geometry-pass truth, left on the device in a
//! [`RowTexture`] for the shade kernel's `BOUNCES` step.

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext, RowTexture};
use crate::shaders;
use crate::synth::gpu::raycast::GpuMesh;

pub use crate::synth::params::InterreflectParams;

/// Encodes the bounce pass of the band in `params` (`samples` rays a pixel) over `truth` (the
/// band's geometry-pass truth, 3 vectors a pixel) into `encoder`; the returned texture holds
/// `samples` texels `(u px, v px, weight, 0)` a pixel once the encoder has run.
pub fn interreflect(
    ctx: &GpuContext,
    mesh: &GpuMesh,
    mut params: InterreflectParams,
    samples: u32,
    truth: &wgpu::Buffer,
    encoder: &mut wgpu::CommandEncoder,
) -> Result<RowTexture> {
    let kernel = shaders::INTERREFLECT;
    let pipeline = ctx.pipeline_with(
        &kernel,
        &[
            ("SAMPLES", f64::from(samples)),
            ("TEXTURED", f64::from(u8::from(mesh.tex_base().is_some()))),
        ],
    )?;
    let pixels = params.width as u64 * params.rows as u64;
    let bounces = RowTexture::new(
        ctx,
        "gcls.interreflect.bounces",
        wgpu::TextureFormat::Rgba32Float,
        16,
        pixels * samples as u64,
    )?;
    let (gx, gy) = dispatch_grid(pixels as u32, kernel.workgroup_size);
    params.grid_width = gx * kernel.workgroup_size;
    params.root = mesh.bvh().root;
    params.tex_base = mesh.tex_base().unwrap_or(0);
    let uniform = ctx.uniform("gcls.interreflect.params", &params);
    let bvh = mesh.bvh();
    let bind = ctx.bind_resources(
        "gcls.interreflect.bind",
        &pipeline,
        &[
            uniform.as_entire_binding(),
            wgpu::BindingResource::TextureView(&bvh.nodes),
            wgpu::BindingResource::TextureView(&bvh.tri_v0),
            wgpu::BindingResource::TextureView(&bvh.tri_edges),
            mesh.albedo().as_entire_binding(),
            truth.as_entire_binding(),
            bounces.buffer.as_entire_binding(),
            mesh.textures().as_entire_binding(),
        ],
    );
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(&pipeline);
    pass.set_bind_group(0, &bind, &[]);
    pass.dispatch_workgroups(gx, gy, 1);
    drop(pass);
    bounces.copy(encoder);
    Ok(bounces)
}
