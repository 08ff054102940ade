//! GPU host of the `raycast` kernel, the geometry pass of scan synthesis: uploads the BVH once
//! ([`GpuMesh`]), then casts bands of camera rows whose samples stay on the device for the
//! shading pass.

use crate::bvh::{Bvh, BvhNode, BvhTriangle};
use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, GpuContext, RowTexture};
use crate::shaders;

pub use crate::synth::params::{
    DeviceParams, RaycastParams, MASK_HIT, MASK_IN_FRAME, MASK_IN_FRONT, MASK_VISIBLE,
    SHADOW_EPS_MM,
};

// The traversal stack packs a node's count above its 29-bit left_first (`pack_link` in
// shaders/raycast.wgsl); the BVH textures hold at most 8192 × 4096 entries, under 2^29.
const _: () = assert!(crate::bvh::MAX_LEAF_TRIANGLES < 8);

/// Texels a row of the BVH textures; must match `TEX_SHIFT` / `TEX_MASK` in
/// shaders/raycast.wgsl. Within WebGPU's default `max_texture_dimension_2d` (8192).
pub use crate::gpu::TEX_WIDTH;

/// A mesh's BVH and per-triangle albedo on the device. Nodes and triangles lie in rgba32uint
/// textures of [`TEX_WIDTH`] entries a row (entry i in row `i / TEX_WIDTH`), bound as read-only
/// storage textures: `nodes` two texels an entry (lo, hi), `tri_v0` one, `tri_edges` two (e1,
/// e2); four storage textures are all that WebGPU's default limits allow a kernel.
pub struct GpuMesh {
    bvh: GpuBvh,
    albedo: wgpu::Buffer,
    textures: wgpu::Buffer,
    tex_base: Option<u32>,
}

/// A BVH on the device, as the `raycast` and `plan` kernels read it: `nodes` two
/// rgba32uint texels an entry (lo, hi), `tri_v0` one, `tri_edges` two (e1, e2), in rows of
/// [`TEX_WIDTH`] entries, and the root node for the kernel's parameters.
pub struct GpuBvh {
    /// BVH nodes, two texels an entry (lo, hi).
    pub nodes: wgpu::TextureView,
    /// Triangles' first vertices, one texel each.
    pub tri_v0: wgpu::TextureView,
    /// Triangles' edges e1, e2, two texels each.
    pub tri_edges: wgpu::TextureView,
    /// The root node (box min, left_first bits; box max, count bits).
    pub root: [[u32; 4]; 2],
}

impl GpuBvh {
    /// Uploads `bvh` into textures labelled `gcls.{kernel}.*`; a BVH larger than the adapter's
    /// textures is an error naming `field`.
    pub fn upload(ctx: &GpuContext, bvh: &Bvh, kernel: &str, field: &str) -> Result<GpuBvh> {
        let nodes: Vec<[[u32; 4]; 2]> = bvh.nodes.iter().map(|n| bytemuck::cast(*n)).collect();
        // Field k of a triangle: v0, e1, e2.
        let tri_field =
            |t: &BvhTriangle, k: usize| bytemuck::cast::<BvhTriangle, [[u32; 4]; 3]>(*t)[k];
        let tri_v0: Vec<[[u32; 4]; 1]> = bvh.triangles.iter().map(|t| [tri_field(t, 0)]).collect();
        let tri_edges: Vec<[[u32; 4]; 2]> = bvh
            .triangles
            .iter()
            .map(|t| [tri_field(t, 1), tri_field(t, 2)])
            .collect();
        // An empty BVH gets a root box at +∞ on every axis, which the slab test rejects for
        // every ray (each axis's entry or exit is ±∞, or the origin lies outside a parallel
        // slab); a swapped min > max box would not do, as the test orders t1 and t2.
        let inf = f32::INFINITY.to_bits();
        let root = bvh.nodes.first().map_or([[inf, inf, inf, 0]; 2], |n| {
            bytemuck::cast::<BvhNode, [[u32; 4]; 2]>(*n)
        });
        let texture = |name: &str, entries: &[u8], n: usize, count: usize| {
            entry_texture(ctx, kernel, field, name, entries, n, count)
        };
        Ok(GpuBvh {
            nodes: texture("nodes", bytemuck::cast_slice(&nodes), 2, nodes.len())?,
            tri_v0: texture("tri_v0", bytemuck::cast_slice(&tri_v0), 1, tri_v0.len())?,
            tri_edges: texture(
                "tri_edges",
                bytemuck::cast_slice(&tri_edges),
                2,
                tri_edges.len(),
            )?,
            root,
        })
    }
}

/// An rgba32uint texture holding `count` entries of `n` texels each (`bytes`) in rows of
/// [`TEX_WIDTH`] entries, the last row padded.
fn entry_texture(
    ctx: &GpuContext,
    kernel: &str,
    field: &str,
    name: &str,
    bytes: &[u8],
    n: usize,
    count: usize,
) -> Result<wgpu::TextureView> {
    let rows = (count as u32).div_ceil(TEX_WIDTH).max(1);
    let width = TEX_WIDTH * n as u32;
    let max_dim = ctx.limits.max_texture_dimension_2d;
    if width > max_dim || rows > max_dim {
        return Err(Error::limits(
            field,
            format!("{count} BVH {name} need {width}x{rows} texels"),
            format!("the {max_dim}x{max_dim} textures of this adapter; use --device cpu"),
        ));
    }
    let mut data = Vec::with_capacity((rows * TEX_WIDTH) as usize * n * 16);
    data.extend_from_slice(bytes);
    data.resize((rows * TEX_WIDTH) as usize * n * 16, 0);
    Ok(ctx.texture_with_data(
        &format!("gcls.{kernel}.{name}"),
        wgpu::TextureFormat::Rgba32Uint,
        (width, rows, 16),
        &data,
    ))
}

impl GpuMesh {
    /// Uploads `bvh`, `albedo` (one value per original triangle) and the albedo textures.
    pub fn upload(
        ctx: &GpuContext,
        bvh: &Bvh,
        albedo: &[f32],
        textures: Option<&crate::scene::Textures>,
    ) -> Result<GpuMesh> {
        let gpu_bvh = GpuBvh::upload(ctx, bvh, "raycast", "mesh")?;
        if albedo.len() as u64 * 4 > ctx.max_binding_bytes() {
            return Err(Error::limits(
                "mesh",
                format!(
                    "{} triangles need {} bytes of albedo",
                    albedo.len(),
                    albedo.len() as u64 * 4
                ),
                format!("one storage binding ({} bytes)", ctx.max_binding_bytes()),
            ));
        }
        let albedo_buf = ctx.storage("gcls.raycast.albedo", albedo.len() as u64 * 4);
        ctx.queue
            .write_buffer(&albedo_buf, 0, bytemuck::cast_slice(albedo));
        let tex_data: &[[f32; 4]] = textures.map_or(&[[0.0; 4]], |t| &t.data);
        if tex_data.len() as u64 * 16 > ctx.max_binding_bytes() {
            return Err(Error::limits(
                "mesh.texture",
                format!(
                    "the textures and texture coordinates need {} bytes",
                    tex_data.len() as u64 * 16
                ),
                format!("one storage binding ({} bytes)", ctx.max_binding_bytes()),
            ));
        }
        let tex_buf = ctx.storage("gcls.raycast.textures", tex_data.len() as u64 * 16);
        ctx.queue
            .write_buffer(&tex_buf, 0, bytemuck::cast_slice(tex_data));
        Ok(GpuMesh {
            bvh: gpu_bvh,
            albedo: albedo_buf,
            textures: tex_buf,
            tex_base: textures.map(|t| t.texel_base),
        })
    }
}

impl GpuMesh {
    /// The BVH on the device.
    pub fn bvh(&self) -> &GpuBvh {
        &self.bvh
    }

    /// The albedo of every original triangle.
    pub fn albedo(&self) -> &wgpu::Buffer {
        &self.albedo
    }

    /// The albedo textures (`Textures::data`; one unused entry without textures).
    pub fn textures(&self) -> &wgpu::Buffer {
        &self.textures
    }

    /// `Textures::texel_base` where the mesh has albedo textures.
    pub fn tex_base(&self) -> Option<u32> {
        self.tex_base
    }
}

/// Device buffers of one cast band: `ss²` sample vectors and 3 truth vectors per pixel.
pub struct BandGeometry {
    /// `(u px, v px, direct, ambient)` per sample: written into the buffer, copied into an
    /// Rgba32Float texture (sample j at texel `(j % TEX_WIDTH, j / TEX_WIDTH)`), which the
    /// shading kernels read.
    pub samples: RowTexture,
    /// Truth vectors, 3 per pixel.
    pub truth: crate::gpu::Pooled<wgpu::Buffer>,
    /// Pixels in the band.
    pub pixels: u64,
}

/// Encodes the geometry pass of the band in `params` (row0, rows, ss set) into `encoder`.
pub fn raycast_band(
    ctx: &GpuContext,
    mesh: &GpuMesh,
    mut params: RaycastParams,
    encoder: &mut wgpu::CommandEncoder,
) -> Result<BandGeometry> {
    let kernel = shaders::RAYCAST;
    let pipeline = ctx.pipeline_with(
        &kernel,
        &[
            ("TEXTURED", f64::from(u8::from(mesh.tex_base.is_some()))),
            (
                "UNDISTORT",
                f64::from(u8::from(
                    params.camera.dist0 != [0.0; 4] || params.camera.dist1[0] != 0.0,
                )),
            ),
        ],
    )?;
    let pixels = params.width as u64 * params.rows as u64;
    let ss2 = (params.ss * params.ss) as u64;
    let samples = RowTexture::new(
        ctx,
        "gcls.raycast.samples",
        wgpu::TextureFormat::Rgba32Float,
        16,
        pixels * ss2,
    )?;
    let truth = ctx.pooled_storage("gcls.raycast.truth", pixels * 48);
    let (gx, gy) = dispatch_grid(pixels as u32, kernel.workgroup_size);
    params.grid_width = gx * kernel.workgroup_size;
    params.tex_base = mesh.tex_base.unwrap_or(0);
    params.root = mesh.bvh.root;
    let uniform = ctx.uniform("gcls.raycast.params", &params);
    fn buffer(binding: u32, b: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
        wgpu::BindGroupEntry {
            binding,
            resource: b.as_entire_binding(),
        }
    }
    fn view(binding: u32, v: &wgpu::TextureView) -> wgpu::BindGroupEntry<'_> {
        wgpu::BindGroupEntry {
            binding,
            resource: wgpu::BindingResource::TextureView(v),
        }
    }
    let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("gcls.raycast.bind"),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[
            buffer(0, &uniform),
            view(1, &mesh.bvh.nodes),
            view(2, &mesh.bvh.tri_v0),
            view(3, &mesh.bvh.tri_edges),
            buffer(4, &mesh.albedo),
            buffer(5, &samples.buffer),
            buffer(6, &truth),
            buffer(7, &mesh.textures),
        ],
    });
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(&pipeline);
    pass.set_bind_group(0, &bind, &[]);
    pass.dispatch_workgroups(gx, gy, 1);
    drop(pass);
    samples.copy(encoder);
    Ok(BandGeometry {
        samples,
        truth,
        pixels,
    })
}
