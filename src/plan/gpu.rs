//! GPU host of the `plan_visibility` kernel: uploads the part's BVH once ([`GpuPlanMesh`], the
//! texture layout of the raycast kernel), then evaluates batches of (facet, view) jobs.

use crate::bvh::{Bvh, BvhNode, BvhTriangle};
use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, GpuContext, TEX_WIDTH};
use crate::shaders;

use super::params::{Facet, ViewDevices, VisParams};

/// The part's BVH and facets on the device.
pub struct GpuPlanMesh {
    nodes: wgpu::TextureView,
    tri_v0: wgpu::TextureView,
    tri_edges: wgpu::TextureView,
    facets: wgpu::Buffer,
    root: [[u32; 4]; 2],
}

/// An rgba32uint texture of `entries` (`N` texels each), [`TEX_WIDTH`] entries a row.
fn entry_texture<const N: usize>(
    ctx: &GpuContext,
    label: &str,
    entries: &[[[u32; 4]; N]],
) -> Result<wgpu::TextureView> {
    let rows = (entries.len() as u32).div_ceil(TEX_WIDTH).max(1);
    let width = TEX_WIDTH * N as u32;
    let max_dim = ctx.limits.max_texture_dimension_2d;
    if width > max_dim || rows > max_dim {
        return Err(Error::param(
            "part",
            format!(
                "{} BVH {label} need {width}x{rows} texels, more than this adapter's {max_dim}x{max_dim} textures; use --device cpu",
                entries.len()
            ),
        ));
    }
    let mut data = Vec::with_capacity((rows * TEX_WIDTH) as usize);
    data.extend_from_slice(entries);
    data.resize((rows * TEX_WIDTH) as usize, [[0; 4]; N]);
    Ok(ctx.texture_with_data(
        &format!("gcls.plan_visibility.{label}"),
        wgpu::TextureFormat::Rgba32Uint,
        (width, rows, 16),
        bytemuck::cast_slice(&data),
    ))
}

impl GpuPlanMesh {
    /// Uploads `bvh` and `facets`.
    pub fn upload(ctx: &GpuContext, bvh: &Bvh, facets: &[Facet]) -> Result<GpuPlanMesh> {
        let nodes: Vec<[[u32; 4]; 2]> = bvh.nodes.iter().map(|n| bytemuck::cast(*n)).collect();
        let field = |t: &BvhTriangle, k: usize| bytemuck::cast::<BvhTriangle, [[u32; 4]; 3]>(*t)[k];
        let tri_v0: Vec<[[u32; 4]; 1]> = bvh.triangles.iter().map(|t| [field(t, 0)]).collect();
        let tri_edges: Vec<[[u32; 4]; 2]> = bvh
            .triangles
            .iter()
            .map(|t| [field(t, 1), field(t, 2)])
            .collect();
        let bytes = std::mem::size_of_val(facets) as u64;
        if bytes > ctx.max_binding_bytes() {
            return Err(Error::param(
                "part",
                format!(
                    "{} facets ({bytes} bytes) exceed one storage binding ({} bytes); use --device cpu",
                    facets.len(),
                    ctx.max_binding_bytes()
                ),
            ));
        }
        let facet_buf = ctx.storage("gcls.plan_visibility.facets", bytes);
        ctx.queue
            .write_buffer(&facet_buf, 0, bytemuck::cast_slice(facets));
        let inf = f32::INFINITY.to_bits();
        let root = bvh.nodes.first().map_or([[inf, inf, inf, 0]; 2], |n| {
            bytemuck::cast::<BvhNode, [[u32; 4]; 2]>(*n)
        });
        Ok(GpuPlanMesh {
            nodes: entry_texture(ctx, "nodes", &nodes)?,
            tri_v0: entry_texture(ctx, "tri_v0", &tri_v0)?,
            tri_edges: entry_texture(ctx, "tri_edges", &tri_edges)?,
            facets: facet_buf,
            root,
        })
    }
}

/// The failure masks of `jobs` (facet index, view index) under `views`, in chunks that fit
/// one storage binding.
pub fn plan_visibility(
    ctx: &GpuContext,
    mesh: &GpuPlanMesh,
    views: &[ViewDevices],
    jobs: &[[u32; 2]],
    params: &VisParams,
) -> Result<Vec<u32>> {
    if jobs.is_empty() {
        return Ok(Vec::new());
    }
    let kernel = shaders::PLAN_VISIBILITY;
    let pipeline = ctx.pipeline(&kernel)?;
    let view_bytes = std::mem::size_of_val(views) as u64;
    if view_bytes > ctx.max_binding_bytes() {
        return Err(Error::param(
            "views",
            format!("{} candidate views exceed one storage binding", views.len()),
        ));
    }
    let view_buf = ctx.storage("gcls.plan_visibility.views", view_bytes);
    ctx.queue
        .write_buffer(&view_buf, 0, bytemuck::cast_slice(views));
    let chunk = (ctx.max_binding_bytes() / 8).min(1 << 22) as usize;
    let mut out = Vec::with_capacity(jobs.len());
    for part in jobs.chunks(chunk) {
        let n = part.len() as u32;
        let job_buf = ctx.storage("gcls.plan_visibility.jobs", n as u64 * 8);
        ctx.queue
            .write_buffer(&job_buf, 0, bytemuck::cast_slice(part));
        let mask_buf = ctx.storage("gcls.plan_visibility.masks", n as u64 * 4);
        let (gx, gy) = dispatch_grid(n, kernel.workgroup_size);
        let mut p = *params;
        p.jobs = n;
        p.grid_width = gx * kernel.workgroup_size;
        p.root = mesh.root;
        let uniform = ctx.uniform("gcls.plan_visibility.params", &p);
        let bind = ctx.bind_resources(
            "gcls.plan_visibility.bind",
            &pipeline,
            &[
                uniform.as_entire_binding(),
                wgpu::BindingResource::TextureView(&mesh.nodes),
                wgpu::BindingResource::TextureView(&mesh.tri_v0),
                wgpu::BindingResource::TextureView(&mesh.tri_edges),
                mesh.facets.as_entire_binding(),
                view_buf.as_entire_binding(),
                job_buf.as_entire_binding(),
                mask_buf.as_entire_binding(),
            ],
        );
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gcls.plan_visibility"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        ctx.queue.submit([encoder.finish()]);
        let bytes = ctx.read_back("plan_visibility", &[(&mask_buf, n as u64 * 4)])?;
        out.extend_from_slice(bytemuck::cast_slice::<u8, u32>(&bytes[0][..n as usize * 4]));
    }
    Ok(out)
}
