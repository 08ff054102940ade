//! GPU host of the `plan` kernel: uploads the part's BVH once ([`GpuPlanMesh`], the
//! texture layout of the raycast kernel), then evaluates batches of (facet, view) jobs.

use crate::bvh::Bvh;
use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, GpuContext};
use crate::shaders;
use crate::synth::gpu::raycast::GpuBvh;

use super::params::{Facet, ViewDevices, VisParams};

/// The part's BVH and facets on the device.
pub struct GpuPlanMesh {
    bvh: GpuBvh,
    facets: wgpu::Buffer,
}

impl GpuPlanMesh {
    /// Uploads `bvh` and `facets`.
    pub fn upload(ctx: &GpuContext, bvh: &Bvh, facets: &[Facet]) -> Result<GpuPlanMesh> {
        let bytes = std::mem::size_of_val(facets) as u64;
        if bytes > ctx.max_binding_bytes() {
            return Err(Error::limits(
                "part",
                format!("{} facets ({bytes} bytes)", facets.len()),
                format!(
                    "one storage binding ({} bytes); use --device cpu",
                    ctx.max_binding_bytes()
                ),
            ));
        }
        let facet_buf = ctx.storage("gcls.plan.facets", bytes);
        ctx.queue
            .write_buffer(&facet_buf, 0, bytemuck::cast_slice(facets));
        Ok(GpuPlanMesh {
            bvh: GpuBvh::upload(ctx, bvh, "plan", "part")?,
            facets: facet_buf,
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
    let kernel = shaders::PLAN;
    let pipeline = ctx.pipeline(&kernel)?;
    let view_bytes = std::mem::size_of_val(views) as u64;
    if view_bytes > ctx.max_binding_bytes() {
        return Err(Error::limits(
            "views",
            format!("{} candidate views ({view_bytes} bytes)", views.len()),
            format!("one storage binding ({} bytes)", ctx.max_binding_bytes()),
        ));
    }
    let view_buf = ctx.storage("gcls.plan.views", view_bytes);
    ctx.queue
        .write_buffer(&view_buf, 0, bytemuck::cast_slice(views));
    let chunk = (ctx.max_binding_bytes() / 8).min(1 << 22) as usize;
    let mut out = Vec::with_capacity(jobs.len());
    for part in jobs.chunks(chunk) {
        let n = part.len() as u32;
        let job_buf = ctx.storage("gcls.plan.jobs", n as u64 * 8);
        ctx.queue
            .write_buffer(&job_buf, 0, bytemuck::cast_slice(part));
        let mask_buf = ctx.storage("gcls.plan.masks", n as u64 * 4);
        let (gx, gy) = dispatch_grid(n, kernel.workgroup_size);
        let mut p = *params;
        p.jobs = n;
        p.grid_width = gx * kernel.workgroup_size;
        p.root = mesh.bvh.root;
        let uniform = ctx.uniform("gcls.plan.params", &p);
        let bind = ctx.bind_resources(
            "gcls.plan.bind",
            &pipeline,
            &[
                uniform.as_entire_binding(),
                wgpu::BindingResource::TextureView(&mesh.bvh.nodes),
                wgpu::BindingResource::TextureView(&mesh.bvh.tri_v0),
                wgpu::BindingResource::TextureView(&mesh.bvh.tri_edges),
                mesh.facets.as_entire_binding(),
                view_buf.as_entire_binding(),
                job_buf.as_entire_binding(),
                mask_buf.as_entire_binding(),
            ],
        );
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gcls.plan"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        ctx.queue.submit([encoder.finish()]);
        let bytes = ctx.read_back("plan", &[(&mask_buf, n as u64 * 4)])?;
        out.extend_from_slice(bytemuck::cast_slice::<u8, u32>(&bytes[0][..n as usize * 4]));
    }
    Ok(out)
}
