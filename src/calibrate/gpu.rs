//! GPU host of the `calibrate` kernel (per-pixel least-squares fit of d, S and the exploding
//! vectors), and the parameter block it shares with its CPU twin. Work goes in bands of whole
//! rows whose output bindings fit [`GpuContext::max_binding_bytes`]; the per-plane inputs go
//! into layers of read-only storage textures (rows of [`crate::gpu::TEX_WIDTH`] texels).

use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, GpuContext};
use crate::shaders;

pub use super::params::{CalibrateParams, RawFit, MAX_PLANES};

/// Fits every pixel on the GPU. `codes[k]` is plane k's code map (projector px, NaN where the
/// decode is invalid), `xy[k]` its known world X, Y interleaved (mm, NaN where unknown).
/// Returns the raw outputs and the number of bands.
pub fn fit(
    ctx: &GpuContext,
    pixels: usize,
    width: usize,
    heights_mm: &[f32],
    ref_plane: usize,
    codes: &[&[f32]],
    xy: Option<&[&[f32]]>,
) -> Result<(RawFit, u32)> {
    let kernel = shaders::CALIBRATE;
    let pipeline = ctx.pipeline(&kernel)?;
    let planes = codes.len() as u64;
    let w = width.max(1) as u64;
    let h = (pixels as u64).div_ceil(w);
    // Bytes per pixel of the largest binding, the fit and exploding-vector outputs (16); the
    // per-plane inputs are texture layers of `TEX_WIDTH`-texel rows, at most the adapter's
    // largest 2-D texture tall.
    let limit = ctx.max_binding_bytes();
    if limit < 16 * w {
        return Err(Error::limits(
            "calibration",
            format!("one row of {w} px needs {} bytes", 16 * w),
            format!("the {limit}-byte binding limit"),
        ));
    }
    // At most MAX_PLANES (16) layers, within WebGPU's guaranteed 256.
    let max_rows = ((limit / 16).min(ctx.max_row_texels()) / w).clamp(1, h.max(1));
    let band_max = (max_rows * w) as usize;
    let plane_texture = |label: &str, format, texels: u64, layers: u64| {
        ctx.pooled_row_texture(label, "camera", format, texels, layers as u32)
    };
    let codes_tex = plane_texture(
        "gcls.calibrate.codes",
        wgpu::TextureFormat::R32Float,
        band_max as u64,
        planes,
    )?;
    let xyz_tex = match xy {
        Some(_) => plane_texture(
            "gcls.calibrate.xyz",
            wgpu::TextureFormat::Rg32Float,
            band_max as u64,
            planes,
        )?,
        None => plane_texture(
            "gcls.calibrate.no_xyz",
            wgpu::TextureFormat::Rg32Float,
            1,
            1,
        )?,
    };
    let array_view = |t: &wgpu::Texture| {
        t.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        })
    };
    let (codes_view, xyz_view) = (array_view(&codes_tex), array_view(&xyz_tex));
    let fit_buf = ctx.pooled_storage("gcls.calibrate.fit", band_max as u64 * 16);
    let ev_buf = ctx.pooled_storage("gcls.calibrate.ev", band_max as u64 * 16);
    let info_buf = ctx.pooled_storage("gcls.calibrate.info", band_max as u64 * 4);
    let base = CalibrateParams::new(heights_mm, ref_plane, xy.is_some());
    let uniform = ctx.uniform("gcls.calibrate.params", &base);
    let bind = ctx.bind_resources(
        "gcls.calibrate.bind",
        &pipeline,
        &[
            uniform.as_entire_binding(),
            wgpu::BindingResource::TextureView(&codes_view),
            wgpu::BindingResource::TextureView(&xyz_view),
            fit_buf.as_entire_binding(),
            ev_buf.as_entire_binding(),
            info_buf.as_entire_binding(),
        ],
    );
    let mut raw = RawFit {
        fit: Vec::with_capacity(pixels),
        ev: Vec::with_capacity(pixels),
        info: Vec::with_capacity(pixels),
    };
    let mut bands = 0;
    let mut lo = 0usize;
    while lo < pixels {
        let n = band_max.min(pixels - lo);
        let (gx, gy) = dispatch_grid(n as u32, kernel.workgroup_size);
        let mut params = base;
        params.band_pixels = n as u32;
        params.grid_width = gx * kernel.workgroup_size;
        ctx.queue
            .write_buffer(&uniform, 0, bytemuck::bytes_of(&params));
        for (k, c) in codes.iter().enumerate() {
            ctx.write_rows(
                &codes_tex,
                k as u32,
                4,
                bytemuck::cast_slice(&c[lo..lo + n]),
            );
        }
        if let Some(xy) = xy {
            for (k, c) in xy.iter().enumerate() {
                let values = &c[2 * lo..2 * (lo + n)];
                ctx.write_rows(&xyz_tex, k as u32, 8, bytemuck::cast_slice(values));
            }
        }
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gcls.calibrate"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("gcls.calibrate"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        ctx.queue.submit([encoder.finish()]);
        let n64 = n as u64;
        let out = ctx.read_back(
            "calibrate readback",
            &[
                (&fit_buf, 16 * n64),
                (&ev_buf, 16 * n64),
                (&info_buf, 4 * n64),
            ],
        )?;
        raw.fit.extend_from_slice(bytemuck::cast_slice(&out[0]));
        raw.ev.extend_from_slice(bytemuck::cast_slice(&out[1]));
        raw.info.extend_from_slice(bytemuck::cast_slice(&out[2]));
        bands += 1;
        lo += n;
    }
    Ok((raw, bands))
}
