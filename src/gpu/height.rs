//! GPU host of the `height` kernel: h = L·S/(d + L) and XYZ = X0 + h·V per pixel, in bands of
//! whole rows whose bindings fit [`GpuContext::max_binding_bytes`]. The calibration planes are
//! uploaded once per band size; [`HeightJob`] keeps them resident for repeated measurements.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::{dispatch_grid, GpuContext};
use crate::shaders;

/// The kernel's parameter block. Must be kept in sync with `Params` in shaders/height.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq, Eq)]
pub struct HeightParams {
    pub band_pixels: u32,
    pub has_xyz: u32,
    pub grid_width: u32,
    pub _pad: u32,
}

const _: () = assert!(
    std::mem::size_of::<HeightParams>() == 16,
    "WGSL Params is 16 bytes"
);
const _: () = assert!(std::mem::offset_of!(HeightParams, grid_width) == 8);

/// Timings of one GPU measurement (s).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct HeightTimings {
    pub upload_s: f64,
    pub kernel_s: f64,
    pub readback_s: f64,
    pub bands: u32,
}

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
    let kernel = shaders::HEIGHT;
    let _guard = ctx.exclusive();
    let pipeline = ctx.pipeline(&kernel)?;
    let pixels = code.len();
    let w = width.max(1) as u64;
    // Largest binding: 16 bytes a pixel (calibration, exploding vectors, output).
    let max_rows = (ctx.max_binding_bytes() / (16 * w)).max(1);
    let band_max = ((max_rows * w) as usize).min(pixels.max(1));
    let code_buf = ctx.pooled_storage("gcls.height.code", band_max as u64 * 4);
    let calib_buf = ctx.pooled_storage("gcls.height.calib", band_max as u64 * 16);
    let ev_buf = ctx.pooled_storage(
        "gcls.height.ev",
        if ev.is_some() {
            band_max as u64 * 16
        } else {
            16
        },
    );
    let out_buf = ctx.pooled_storage("gcls.height.points", band_max as u64 * 16);
    let uniform = ctx.uniform("gcls.height.params", &HeightParams::zeroed());
    let bind = ctx.bind(
        "gcls.height.bind",
        &pipeline,
        &[&uniform, &code_buf, &calib_buf, &ev_buf, &out_buf],
    );
    let mut out: Vec<[f32; 4]> = Vec::with_capacity(pixels);
    let mut lo = 0usize;
    while lo < pixels {
        let n = band_max.min(pixels - lo);
        let (gx, gy) = dispatch_grid(n as u32, kernel.workgroup_size);
        let params = HeightParams {
            band_pixels: n as u32,
            has_xyz: ev.is_some() as u32,
            grid_width: gx * kernel.workgroup_size,
            _pad: 0,
        };
        let t = Instant::now();
        ctx.queue
            .write_buffer(&uniform, 0, bytemuck::bytes_of(&params));
        ctx.queue
            .write_buffer(&code_buf, 0, bytemuck::cast_slice(&code[lo..lo + n]));
        ctx.queue
            .write_buffer(&calib_buf, 0, bytemuck::cast_slice(&calib[lo..lo + n]));
        if let Some(ev) = ev {
            ctx.queue
                .write_buffer(&ev_buf, 0, bytemuck::cast_slice(&ev[lo..lo + n]));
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
