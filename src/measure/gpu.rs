//! GPU host of the `measure` kernel: h = L·S/(d + L) and XYZ = X0 + h·V per pixel, in bands of
//! whole rows whose output binding fits [`GpuContext::max_binding_bytes`]; the inputs go into
//! read-only storage textures (rows of [`crate::gpu::TEX_WIDTH`] texels), band by band.

use bytemuck::Zeroable;

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext};
use crate::shaders;

pub use super::params::{HeightParams, HeightTimings};

/// Measures every pixel on the GPU. `code`: decoded code (projector px, NaN where invalid);
/// `calib`: (d, S, code_ref, 1 valid / 0 invalid); `ev`: (X0_x, X0_y, V_x, V_y) or None.
/// Returns (X, Y, h, reason bits) per pixel.
pub fn measure(
    ctx: &GpuContext,
    width: usize,
    code: &[f32],
    calib: &[[f32; 4]],
    ev: Option<&[[f32; 4]]>,
    timings: &mut HeightTimings,
) -> Result<Vec<[f32; 4]>> {
    use std::time::Instant;
    let kernel = shaders::MEASURE;
    let pipeline = ctx.pipeline_with(&kernel, &[("HAS_XYZ", f64::from(u8::from(ev.is_some())))])?;
    let pixels = code.len();
    let w = width.max(1) as u64;
    // Largest binding: the output, 16 bytes a pixel; the inputs are textures of
    // `TEX_WIDTH`-texel rows, at most the adapter's largest 2-D texture tall.
    let max_rows = (ctx.max_binding_bytes() / 16).min(ctx.max_row_texels()) / w;
    let band_max = ((max_rows.max(1) * w) as usize).min(pixels.max(1));
    let plane =
        |label: &str, format, texels| ctx.pooled_row_texture(label, "camera", format, texels, 1);
    let code_tex = plane(
        "gcls.height.code",
        wgpu::TextureFormat::R32Float,
        band_max as u64,
    )?;
    let calib_tex = plane(
        "gcls.height.calib",
        wgpu::TextureFormat::Rgba32Float,
        band_max as u64,
    )?;
    let ev_tex = plane(
        "gcls.height.ev",
        wgpu::TextureFormat::Rgba32Float,
        if ev.is_some() { band_max as u64 } else { 1 },
    )?;
    let out_buf = ctx.pooled_storage("gcls.height.points", band_max as u64 * 16);
    let uniform = ctx.uniform("gcls.height.params", &HeightParams::zeroed());
    let views = [&code_tex, &calib_tex, &ev_tex].map(|t| t.create_view(&Default::default()));
    let bind = ctx.bind_resources(
        "gcls.height.bind",
        &pipeline,
        &[
            uniform.as_entire_binding(),
            wgpu::BindingResource::TextureView(&views[0]),
            wgpu::BindingResource::TextureView(&views[1]),
            wgpu::BindingResource::TextureView(&views[2]),
            out_buf.as_entire_binding(),
        ],
    );
    let mut out: Vec<[f32; 4]> = Vec::with_capacity(pixels);
    let mut lo = 0usize;
    while lo < pixels {
        let n = band_max.min(pixels - lo);
        let (gx, gy) = dispatch_grid(n as u32, kernel.workgroup_size);
        let params = HeightParams {
            band_pixels: n as u32,
            grid_width: gx * kernel.workgroup_size,
            _pad: [0; 2],
        };
        let t = Instant::now();
        ctx.queue
            .write_buffer(&uniform, 0, bytemuck::bytes_of(&params));
        ctx.write_rows(&code_tex, 0, 4, bytemuck::cast_slice(&code[lo..lo + n]));
        ctx.write_rows(&calib_tex, 0, 16, bytemuck::cast_slice(&calib[lo..lo + n]));
        if let Some(ev) = ev {
            ctx.write_rows(&ev_tex, 0, 16, bytemuck::cast_slice(&ev[lo..lo + n]));
        }
        ctx.queue.submit([]);
        ctx.wait("height upload")?;
        timings.upload_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gcls.height"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("gcls.height"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        ctx.queue.submit([encoder.finish()]);
        ctx.wait("height kernel")?;
        timings.kernel_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let bytes = ctx
            .read_back("height readback", &[(&out_buf, 16 * n as u64)])?
            .remove(0);
        out.extend_from_slice(bytemuck::cast_slice(&bytes));
        timings.readback_s += t.elapsed().as_secs_f64();
        timings.bands += 1;
        lo += n;
    }
    Ok(out)
}
