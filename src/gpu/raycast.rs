//! GPU host of the `raycast` kernel, the geometry pass of scan synthesis: uploads the BVH once
//! ([`GpuMesh`]), then casts bands of camera rows whose samples stay on the device for the
//! shading pass.

use bytemuck::{Pod, Zeroable};

use crate::bvh::{Bvh, BvhNode, BvhTriangle};
use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, GpuContext};
use crate::rig::{Pinhole, Rig};
use crate::shaders;

/// Truth mask bit: the pixel-centre ray hits the mesh.
pub const MASK_HIT: u32 = 1;
/// Truth mask bit: the hit point sees the projector centre (no shadow, facing it).
pub const MASK_VISIBLE: u32 = 2;
/// Truth mask bit: the hit point projects inside the projector frame.
pub const MASK_IN_FRAME: u32 = 4;
/// Truth mask bit: the hit point lies in front of the projector (its coordinates exist).
pub const MASK_IN_FRONT: u32 = 8;
/// Shadow-ray origin offset along the normal (mm): 20× the f32 error of a hit 500 mm away,
/// small against the 6 µm slots it must not fill.
pub const SHADOW_EPS_MM: f32 = 1e-3;

/// A pinhole device as the shader's `Device`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct DeviceParams {
    /// fx, fy, cx, cy (px).
    pub intrinsics: [f32; 4],
    /// k1, k2, k3, p1.
    pub dist0: [f32; 4],
    /// p2, width (px), height (px), 0.
    pub dist1: [f32; 4],
    /// Lens x axis (world).
    pub axis_x: [f32; 4],
    /// Lens y axis (world).
    pub axis_y: [f32; 4],
    /// Lens z axis (world).
    pub axis_z: [f32; 4],
    /// Centre of projection (mm).
    pub origin: [f32; 4],
}

impl DeviceParams {
    /// The shader form of `p`.
    pub fn new(p: &Pinhole) -> Self {
        let d = p.distortion;
        let f = p.frame;
        DeviceParams {
            intrinsics: [
                p.focal_px.x,
                p.focal_px.y,
                p.principal_px.x,
                p.principal_px.y,
            ],
            dist0: [d.k1, d.k2, d.k3, d.p1],
            dist1: [d.p2, p.width as f32, p.height as f32, 0.0],
            axis_x: f.x.extend(0.0).into(),
            axis_y: f.y.extend(0.0).into(),
            axis_z: f.z.extend(0.0).into(),
            origin: f.origin.extend(1.0).into(),
        }
    }
}

/// Must match `Params` in shaders/raycast.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct RaycastParams {
    /// The camera.
    pub camera: DeviceParams,
    /// The projector.
    pub projector: DeviceParams,
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// First camera row of the band.
    pub row0: u32,
    /// Rows in the band.
    pub rows: u32,
    /// Samples per pixel along each axis.
    pub ss: u32,
    /// Triangles in the first triangle binding.
    pub tri_split: u32,
    /// Nodes in the first node binding.
    pub node_split: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Projector distance of the nominal white level (mm).
    pub ref_dist_mm: f32,
    /// Shadow-ray offset (mm).
    pub shadow_eps_mm: f32,
    /// First texel entry of the texture array (2 · triangles).
    pub tex_base: u32,
    /// Padding.
    pub _pad: u32,
}

const _: () = assert!(std::mem::size_of::<DeviceParams>() == 112);
const _: () = assert!(std::mem::size_of::<RaycastParams>() == 272);
const _: () = assert!(std::mem::offset_of!(RaycastParams, ss) == 240);

impl RaycastParams {
    /// Parameters of band `row0 .. row0 + rows` of `rig`'s camera with `ss × ss` samples.
    pub fn new(rig: &Rig, ss: u32, row0: u32, rows: u32) -> Self {
        RaycastParams {
            camera: DeviceParams::new(&rig.camera),
            projector: DeviceParams::new(&rig.projector),
            width: rig.camera.width,
            height: rig.camera.height,
            row0,
            rows,
            ss,
            tri_split: u32::MAX,
            node_split: u32::MAX,
            grid_width: 0,
            ref_dist_mm: rig.projector_reference_distance_mm(),
            shadow_eps_mm: SHADOW_EPS_MM,
            tex_base: 0,
            _pad: 0,
        }
    }
}

/// A mesh's BVH and per-triangle albedo on the device, each array split over two bindings
/// when it exceeds one.
pub struct GpuMesh {
    nodes: [wgpu::Buffer; 2],
    tris: [wgpu::Buffer; 2],
    albedo: wgpu::Buffer,
    textures: wgpu::Buffer,
    tex_base: Option<u32>,
    node_split: u32,
    tri_split: u32,
    node_count: usize,
    tri_count: usize,
}

fn split_upload<T: Pod>(
    ctx: &GpuContext,
    label: &str,
    items: &[T],
) -> Result<([wgpu::Buffer; 2], u32)> {
    let size = std::mem::size_of::<T>() as u64;
    let cap = (ctx.max_binding_bytes() / size) as usize;
    if items.len() > 2 * cap {
        return Err(Error::param(
            "mesh",
            format!(
                "{} {label} need {} MiB, more than two storage bindings of {} MiB on this adapter; use --device cpu",
                items.len(),
                (items.len() as u64 * size) >> 20,
                ctx.max_binding_bytes() >> 20
            ),
        ));
    }
    let split = items.len().min(cap);
    let make = |part: &[T], k: usize| {
        let b = ctx.storage(
            &format!("gcls.raycast.{label}{k}"),
            (part.len() as u64 * size).max(size),
        );
        if !part.is_empty() {
            ctx.queue.write_buffer(&b, 0, bytemuck::cast_slice(part));
        }
        b
    };
    Ok((
        [make(&items[..split], 0), make(&items[split..], 1)],
        split as u32,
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
        let (nodes, node_split) = split_upload::<BvhNode>(ctx, "nodes", &bvh.nodes)?;
        let (tris, tri_split) = split_upload::<BvhTriangle>(ctx, "triangles", &bvh.triangles)?;
        if albedo.len() as u64 * 4 > ctx.max_binding_bytes() {
            return Err(Error::param(
                "mesh",
                "too many triangles for one albedo binding",
            ));
        }
        let albedo_buf = ctx.storage("gcls.raycast.albedo", albedo.len() as u64 * 4);
        ctx.queue
            .write_buffer(&albedo_buf, 0, bytemuck::cast_slice(albedo));
        let tex_data: &[[f32; 4]] = textures.map_or(&[[0.0; 4]], |t| &t.data);
        if tex_data.len() as u64 * 16 > ctx.max_binding_bytes() {
            return Err(Error::param(
                "mesh.texture",
                "the textures and texture coordinates exceed one storage binding",
            ));
        }
        let tex_buf = ctx.storage("gcls.raycast.textures", tex_data.len() as u64 * 16);
        ctx.queue
            .write_buffer(&tex_buf, 0, bytemuck::cast_slice(tex_data));
        Ok(GpuMesh {
            nodes,
            tris,
            albedo: albedo_buf,
            textures: tex_buf,
            tex_base: textures.map(|t| t.texel_base),
            node_split,
            tri_split,
            node_count: bvh.nodes.len(),
            tri_count: bvh.triangles.len(),
        })
    }
}

/// Device buffers of one cast band: `ss²` sample vectors and 3 truth vectors per pixel.
pub struct BandGeometry {
    /// `(u px, v px, direct, ambient)` per sample.
    pub samples: wgpu::Buffer,
    /// Truth vectors, 3 per pixel.
    pub truth: wgpu::Buffer,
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
    // Meshes that fit one binding compile the second binding's loads out.
    let split_nodes = (mesh.node_split as usize) < mesh.node_count;
    let split_tris = (mesh.tri_split as usize) < mesh.tri_count;
    let pipeline = ctx.pipeline_with(
        &kernel,
        &[
            ("SPLIT_NODES", f64::from(u8::from(split_nodes))),
            ("SPLIT_TRIS", f64::from(u8::from(split_tris))),
            ("TEXTURED", f64::from(u8::from(mesh.tex_base.is_some()))),
        ],
    )?;
    let pixels = params.width as u64 * params.rows as u64;
    let ss2 = (params.ss * params.ss) as u64;
    let samples = ctx.pooled_storage("gcls.raycast.samples", pixels * ss2 * 16);
    let truth = ctx.pooled_storage("gcls.raycast.truth", pixels * 48);
    let (gx, gy) = dispatch_grid(pixels as u32, kernel.workgroup_size);
    params.grid_width = gx * kernel.workgroup_size;
    params.node_split = mesh.node_split;
    params.tri_split = mesh.tri_split;
    params.tex_base = mesh.tex_base.unwrap_or(0);
    let uniform = ctx.uniform("gcls.raycast.params", &params);
    let bind = ctx.bind(
        "gcls.raycast.bind",
        &pipeline,
        &[
            &uniform,
            &mesh.nodes[0],
            &mesh.nodes[1],
            &mesh.tris[0],
            &mesh.tris[1],
            &mesh.albedo,
            &samples,
            &truth,
            &mesh.textures,
        ],
    );
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(&pipeline);
    pass.set_bind_group(0, &bind, &[]);
    pass.dispatch_workgroups(gx, gy, 1);
    drop(pass);
    Ok(BandGeometry {
        samples,
        truth,
        pixels,
    })
}
