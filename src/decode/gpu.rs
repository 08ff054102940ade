//! GPU host of the `decode` kernel, and the parameter block it shares with its CPU twin.
//! The stack is processed in bands of rows so that the outputs of one band fit one storage
//! binding (128 MiB on lavapipe) and its frames stay within the same size; the frames go up as
//! the layers of an integer texture array (one texel per 4 pixels), which lavapipe reads with
//! vector gathers. The buffers and the texture are taken from the context's pools for the life
//! of a [`BandDecoder`].

use std::time::Instant;

use super::params::{DecodeConfig, DecodeOutput, Timings};
use crate::error::{Error, Result};
use crate::gpu::{GpuContext, Pooled};
use crate::shaders;
use crate::stack::{Manifest, Stack, StackView};

pub use super::params::{
    canonical_order, harmonics_for, kernel_constants, AxisParams, DecodeParams,
};

/// Decodes `stack` on the GPU, band by band.
pub fn decode(
    ctx: &GpuContext,
    stack: &Stack,
    config: &DecodeConfig,
    timings: &mut Timings,
) -> Result<DecodeOutput> {
    decode_view(ctx, &stack.view(), config, timings)
}

/// [`decode`] of a stack whose frames are borrowed.
pub fn decode_view(
    ctx: &GpuContext,
    stack: &StackView,
    config: &DecodeConfig,
    timings: &mut Timings,
) -> Result<DecodeOutput> {
    let mut decoder = BandDecoder::new(ctx, stack.manifest, config, timings)?;
    let mut out = DecodeOutput::empty(stack.manifest);
    let h = stack.manifest.camera.height;
    let (mut row0, mut bands) = (0, 0);
    while row0 < h {
        let rows = decoder.max_rows.min(h - row0);
        decoder.decode_rows_view(stack, row0, rows, &mut out, row0, timings)?;
        row0 += rows;
        bands += 1;
    }
    timings.bands = timings.bands.max(bands);
    Ok(out)
}

/// The decode kernel set up for one stack's geometry: pipeline, frame texture and output
/// buffers, reused band after band (bands of an in-memory stack, or bands streamed from disk).
pub struct BandDecoder<'a> {
    ctx: &'a GpuContext,
    pipeline: wgpu::ComputePipeline,
    base: DecodeParams,
    uniform: wgpu::Buffer,
    bind: wgpu::BindGroup,
    frames_tex: Pooled<wgpu::Texture>,
    planes_buf: Pooled<wgpu::Buffer>,
    mask_buf: Pooled<wgpu::Buffer>,
    order: Vec<usize>,
    slots: Vec<usize>,
    n_axes: u64,
    bps: u64,
    tex_w: u64,
    wg: u64,
    /// The most rows one band may have (the device's binding and texture limits).
    pub max_rows: u32,
}

impl<'a> BandDecoder<'a> {
    /// Sets the kernel up for stacks shaped like `manifest` (its camera size is the whole image;
    /// bands may be any height up to [`BandDecoder::max_rows`]).
    pub fn new(
        ctx: &'a GpuContext,
        manifest: &Manifest,
        config: &DecodeConfig,
        timings: &mut Timings,
    ) -> Result<Self> {
        let kernel = if manifest.camera.bit_depth > 8 {
            shaders::DECODE_16
        } else {
            shaders::DECODE
        };
        let t0 = Instant::now();
        let base = DecodeParams::new(manifest, config);
        let pipeline = ctx.pipeline_with(&kernel, &kernel_constants(&base))?;
        let cam = manifest.camera;
        let (w, h) = (cam.width as u64, cam.height as u64);
        let n_frames = manifest.frames.len() as u64;
        let n_axes = manifest.pattern.axes.len() as u64;
        let bps: u64 = if cam.bit_depth > 8 { 2 } else { 1 };
        // Largest band: the frames and the output planes (coord, sigma, stripe: 12 bytes a pixel
        // per axis) must each fit one binding; 4 pixels of padding per plane.
        let limit = ctx.max_binding_bytes();
        let row_frames = n_frames * w * bps;
        let row_out = 12 * n_axes * w;
        let max_rows = (limit.saturating_sub(64 * n_axes) / row_frames.max(row_out))
            .min(h)
            .max(1);
        if limit < row_frames {
            return Err(Error::limits(
                "stack",
                format!("one row of {n_frames} frames ({row_frames} bytes)"),
                format!("the {limit}-byte binding limit"),
            ));
        }
        let band_px_max = max_rows * w;
        let quads_max = band_px_max.div_ceil(4);
        // Frames: one layer per frame of a texture array, one texel per 4 pixels, rows of
        // `grid_width` texels so that invocation (x, y) of the dispatch reads texel (x, y).
        let wg = kernel.workgroup_size as u64;
        let max_dim = ctx.limits.max_texture_dimension_2d as u64;
        let tex_w = quads_max.div_ceil(wg).min(max_dim / wg).max(1) * wg;
        let tex_h_max = quads_max.div_ceil(tex_w);
        if tex_h_max > max_dim || n_frames > ctx.limits.max_texture_array_layers as u64 {
            return Err(Error::limits(
                "stack",
                format!("{n_frames} frames of {tex_w}x{tex_h_max} texels"),
                format!(
                    "the texture limits ({max_dim}x{max_dim} texels, {} layers)",
                    ctx.limits.max_texture_array_layers
                ),
            ));
        }
        let format = if bps == 2 {
            wgpu::TextureFormat::Rgba16Uint
        } else {
            wgpu::TextureFormat::Rgba8Uint
        };
        let frames_tex = ctx.pooled_texture(&crate::gpu::fetch_texture_desc(
            "gcls.decode.frames",
            format,
            tex_w as u32,
            tex_h_max as u32,
            n_frames as u32,
        ));
        let frames_view = frames_tex.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        });
        let planes_buf = ctx.pooled_storage("gcls.decode.planes", 3 * n_axes * quads_max * 16);
        let mask_buf = ctx.pooled_storage("gcls.decode.mask", quads_max * 4);
        let order = canonical_order(manifest);
        let uniform = ctx.uniform("gcls.decode.params", &base);
        let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("gcls.decode.bind"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&frames_view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: planes_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: mask_buf.as_entire_binding(),
                },
            ],
        });
        // Output slot of each map: coded axes in axis order (as the kernel writes them).
        let slots: Vec<usize> = manifest
            .pattern
            .axes
            .iter()
            .map(|c| {
                let a = c.axis.index();
                if a == 1 && base.axes_mask & 1 != 0 {
                    1
                } else {
                    0
                }
            })
            .collect();
        timings.setup_s += t0.elapsed().as_secs_f64();
        Ok(BandDecoder {
            ctx,
            pipeline,
            base,
            uniform,
            bind,
            frames_tex,
            planes_buf,
            mask_buf,
            order,
            slots,
            n_axes,
            bps,
            tex_w,
            wg,
            max_rows: max_rows as u32,
        })
    }

    /// Decodes rows `src_row0 .. src_row0 + rows` of `stack` into rows `out_row0 ..` of `out`.
    pub fn decode_rows(
        &mut self,
        stack: &Stack,
        src_row0: u32,
        rows: u32,
        out: &mut DecodeOutput,
        out_row0: u32,
        timings: &mut Timings,
    ) -> Result<()> {
        self.decode_rows_view(&stack.view(), src_row0, rows, out, out_row0, timings)
    }

    /// [`BandDecoder::decode_rows`] of a stack whose frames are borrowed.
    pub fn decode_rows_view(
        &mut self,
        stack: &StackView,
        src_row0: u32,
        rows: u32,
        out: &mut DecodeOutput,
        out_row0: u32,
        timings: &mut Timings,
    ) -> Result<()> {
        use rayon::prelude::*;
        let ctx = self.ctx;
        let (n_axes, bps, tex_w, wg) = (self.n_axes, self.bps, self.tex_w, self.wg);
        let (frames_tex, planes_buf, mask_buf) =
            (&self.frames_tex, &self.planes_buf, &self.mask_buf);
        let (order, slots, base, uniform) = (&self.order, &self.slots, self.base, &self.uniform);
        let texel_bytes = 4 * bps;
        let w = stack.manifest.camera.width as u64;
        let (row0, rows) = (src_row0 as u64, rows.min(self.max_rows) as u64);

        let band_px = rows * w;
        let quads = band_px.div_ceil(4);
        let tex_h = quads.div_ceil(tex_w);
        let (gx, gy) = ((tex_w / wg) as u32, tex_h as u32);

        let t_up = Instant::now();
        let mut params = base;
        params.band_pixels = band_px as u32;
        params.frame_words = (tex_w * tex_h) as u32;
        params.grid_width = tex_w as u32;
        ctx.queue
            .write_buffer(uniform, 0, bytemuck::bytes_of(&params));
        let (lo, hi) = (
            (row0 * w * bps) as usize,
            ((row0 + rows) * w * bps) as usize,
        );
        let row_bytes = (tex_w * texel_bytes) as usize;
        for (f, &m) in order.iter().enumerate() {
            let src = &stack.frames[m].as_bytes()[lo..hi];
            // Whole texel rows straight from the frame, then the last row zero-padded.
            let full = src.len() / row_bytes;
            let copy = |data: &[u8], y: usize, width: u64, height: usize| {
                ctx.queue.write_texture(
                    wgpu::TexelCopyTextureInfo {
                        texture: frames_tex,
                        mip_level: 0,
                        origin: wgpu::Origin3d {
                            x: 0,
                            y: y as u32,
                            z: f as u32,
                        },
                        aspect: wgpu::TextureAspect::All,
                    },
                    data,
                    wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(row_bytes as u32),
                        rows_per_image: Some(height as u32),
                    },
                    wgpu::Extent3d {
                        width: width as u32,
                        height: height as u32,
                        depth_or_array_layers: 1,
                    },
                );
            };
            if full > 0 {
                copy(&src[..full * row_bytes], 0, tex_w, full);
            }
            let rest = &src[full * row_bytes..];
            if !rest.is_empty() {
                let texels = (rest.len() as u64).div_ceil(texel_bytes);
                let mut tail = vec![0u8; (texels * texel_bytes) as usize];
                tail[..rest.len()].copy_from_slice(rest);
                copy(&tail, full, texels, 1);
            }
        }
        ctx.queue.submit([]);
        ctx.wait("decode upload")?;
        timings.upload_s += t_up.elapsed().as_secs_f64();

        let t_k = Instant::now();
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gcls.decode"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("gcls.decode"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        ctx.queue.submit([encoder.finish()]);
        ctx.wait("decode kernel")?;
        timings.kernel_s += t_k.elapsed().as_secs_f64();

        let t_r = Instant::now();
        let plane_bytes = quads * 16;
        let lo = (out_row0 as u64 * w) as usize;
        let src_lo = (row0 * w) as usize;
        let bp = band_px as usize;
        // Straight from the mapped staging memory into the maps, planes in parallel.
        ctx.read_back_with(
            "decode readback",
            &[
                (planes_buf, 3 * n_axes * plane_bytes),
                (mask_buf, quads * 4),
            ],
            |k, bytes| {
                if k == 1 {
                    out.mask[lo..lo + bp].copy_from_slice(&bytes[..bp]);
                    return;
                }
                let plane = |k: usize| &bytes[k * plane_bytes as usize..][..4 * bp];
                let mut jobs: Vec<(&mut [u8], &[u8])> = Vec::new();
                for (maps, &s) in out.axes.iter_mut().zip(slots) {
                    jobs.push((
                        bytemuck::cast_slice_mut(&mut maps.coord_px[lo..lo + bp]),
                        plane(3 * s),
                    ));
                    jobs.push((
                        bytemuck::cast_slice_mut(&mut maps.sigma_px[lo..lo + bp]),
                        plane(3 * s + 1),
                    ));
                    jobs.push((
                        bytemuck::cast_slice_mut(&mut maps.stripe[lo..lo + bp]),
                        plane(3 * s + 2),
                    ));
                }
                jobs.into_par_iter()
                    .for_each(|(dst, src)| dst.copy_from_slice(src));
            },
        )?;
        // White - black, exactly as the kernel forms it.
        let (white, black) = (&stack.frames[order[0]], &stack.frames[order[1]]);
        out.modulation_lsb[lo..lo + bp]
            .par_iter_mut()
            .enumerate()
            .for_each(|(j, m)| *m = white.get(src_lo + j) - black.get(src_lo + j));
        timings.readback_s += t_r.elapsed().as_secs_f64();
        Ok(())
    }
}
