#import bvh
#import distort
// Sensor planning: does a facet meet every constraint of paper 002 §IV under a candidate view?
// One invocation per job (facet, view): it tests the facet's centroid and normal against the
// posed camera and projector (backfacing, occlusion by a shadow ray through the BVH, frame,
// resolution, point density, focus, incidence) and writes the bits of the constraints it
// fails (0: all met). CPU twin: src/plan/cpu.rs (the
// same arithmetic in the same order, so the masks are equal); host: src/plan/gpu.rs; conventions: src/plan/params.rs.
// The BVH layout (shaders/shared/bvh.wgsl, prepended by src/shaders.rs) and the any-hit traversal
// are those of shaders/raycast.wgsl.

// A pinhole device; must match `DeviceParams` in src/synth/params.rs.
struct Device {
    intrinsics: vec4<f32>,  // fx, fy, cx, cy (px)
    dist0: vec4<f32>,       // k1, k2, k3, p1
    dist1: vec4<f32>,       // p2, width (px), height (px), 0
    axis_x: vec4<f32>,      // lens x axis (world)
    axis_y: vec4<f32>,      // lens y axis (world)
    axis_z: vec4<f32>,      // lens z axis (world), the viewing direction
    origin: vec4<f32>,      // centre of projection (mm)
};

// Must match `ViewDevices` in src/plan/params.rs.
struct View {
    camera: Device,
    projector: Device,
};

// Must match `Facet` in src/plan/params.rs.
struct Facet {
    centroid: vec4<f32>,  // mm, w: area (mm²)
    normal: vec4<f32>,    // unit, w: 0
};

// Must match `VisParams` in src/plan/params.rs.
struct Params {
    jobs: u32,
    grid_width: u32,
    shadow_eps_mm: f32,
    cos_max_incidence: f32,
    max_footprint_mm: f32,
    min_density_per_mm2: f32,
    near_mm: f32,
    far_mm: f32,
    margin_px: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    root: Node,
};

// Must match `plan::params::fail`.
const FAIL_CAMERA_BACKFACING: u32 = 1u;
const FAIL_PROJECTOR_BACKFACING: u32 = 2u;
const FAIL_CAMERA_OCCLUDED: u32 = 4u;
const FAIL_PROJECTOR_OCCLUDED: u32 = 8u;
const FAIL_CAMERA_FOV: u32 = 16u;
const FAIL_PROJECTOR_FOV: u32 = 32u;
const FAIL_RESOLUTION: u32 = 64u;
const FAIL_DENSITY: u32 = 128u;
const FAIL_FOCUS: u32 = 256u;
const FAIL_INCIDENCE: u32 = 512u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var nodes: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(2) var tri_v0: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(3) var tri_edges: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(4) var<storage, read> facets: array<Facet>;
@group(0) @binding(5) var<storage, read> views: array<View>;
@group(0) @binding(6) var<storage, read> jobs: array<vec2<u32>>;   // (facet, view)
@group(0) @binding(7) var<storage, read_write> masks: array<u32>;

// Möller–Trumbore as `BvhTriangle::intersect`: whether t lies in (t_min, t_max).
fn hit_tri(tr: Tri, o: vec3<f32>, d: vec3<f32>, t_min: f32, t_max: f32) -> bool {
    let e1 = tr.e1.xyz;
    let e2 = tr.e2.xyz;
    let p = cross(d, e2);
    let det = dot(e1, p);
    let inv_det = 1.0 / det;
    let s = o - tr.v0.xyz;
    let u = dot(s, p) * inv_det;
    let q = cross(s, e1);
    let v = dot(d, q) * inv_det;
    let t = dot(e2, q) * inv_det;
    return !(abs(det) < DET_EPS) && !(u < 0.0 || u > 1.0) && !(v < 0.0 || u + v > 1.0)
        && t > t_min && t < t_max;
}

// Whether any triangle is hit in (t_min, t_max): the any-hit traversal of `trace` in
// shaders/raycast.wgsl (while-while, the stack holding packed (left_first, count) links). Any
// hit ends it, so the answer does not depend on the visit order.
fn occluded(o: vec3<f32>, d: vec3<f32>, t_min: f32, t_max: f32) -> bool {
    let r = make_ray(o, d);
    var sp = 0u;
    let root = params.root;
    if (hit_box(root, r, t_min, t_max) < 0.0) {
        return false;
    }
    var lf = left_first(root);
    var cnt = count(root);
    loop {
        var done = false;
        while (cnt == 0u) {
            let a = lf;
            let na = node(a);
            let nb = node(a + 1u);
            let ta = hit_box(na, r, t_min, t_max);
            let tb = hit_box(nb, r, t_min, t_max);
            let b_near = tb < ta;
            if (ta >= 0.0 && tb >= 0.0) {
                if (sp < STACK_SIZE) {
                    stacks[stack_base + sp] = select(pack_link(nb), pack_link(na), b_near);
                    sp++;
                }
                lf = select(left_first(na), left_first(nb), b_near);
                cnt = select(count(na), count(nb), b_near);
            } else if (ta >= 0.0 || tb >= 0.0) {
                lf = select(left_first(nb), left_first(na), ta >= 0.0);
                cnt = select(count(nb), count(na), ta >= 0.0);
            } else {
                if (sp == 0u) {
                    done = true;
                    break;
                }
                sp--;
                let link = stacks[stack_base + sp];
                lf = link & LINK_INDEX_MASK;
                cnt = link >> LINK_COUNT_SHIFT;
            }
        }
        if (done) {
            break;
        }
        let end = lf + cnt;
        for (var i = lf; i < end; i++) {
            if (hit_tri(tri(i), o, d, t_min, t_max)) {
                return true;
            }
        }
        if (sp == 0u) {
            break;
        }
        sp--;
        let link = stacks[stack_base + sp];
        lf = link & LINK_INDEX_MASK;
        cnt = link >> LINK_COUNT_SHIFT;
    }
    return false;
}

// What one device sees of the facet at `p` with unit normal `n`.
struct Look {
    v: vec3<f32>,     // device centre − p (mm)
    d2: f32,          // |v|² (mm²)
    d: f32,           // |v| (mm)
    c: f32,           // n · v = d · cos θ (mm)
    depth: f32,       // depth along the optical axis (mm)
    backfacing: bool,
    incidence: bool,  // θ above the maximum
    outside: bool,    // behind the device or outside its frame (with the margin)
};

fn look(dev: Device, p: vec3<f32>, n: vec3<f32>) -> Look {
    let r = p - dev.origin.xyz;
    let v = dev.origin.xyz - p;
    let d2 = dot(v, v);
    let d = sqrt(d2);
    let c = dot(n, v);
    let lx = dot(r, dev.axis_x.xyz);
    let ly = dot(r, dev.axis_y.xyz);
    let lz = dot(r, dev.axis_z.xyz);
    let z = select(1.0, lz, lz > 0.0);
    let q = distort(dev, vec2<f32>(lx / z, ly / z));
    let px = q.x * dev.intrinsics.x + dev.intrinsics.z;
    let py = q.y * dev.intrinsics.y + dev.intrinsics.w;
    let m = params.margin_px;
    let inside = lz > 0.0 && px >= m && py >= m && px <= dev.dist1.y - m && py <= dev.dist1.z - m;
    return Look(v, d2, d, c, lz, !(c > 0.0), c < params.cos_max_incidence * d, !inside);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    stack_base = lid * STACK_SIZE;
    let j = gid.y * params.grid_width + gid.x;
    if (j >= params.jobs) {
        return;
    }
    let job = jobs[j];
    let facet = facets[job.x];
    let view = views[job.y];
    let p = facet.centroid.xyz;
    let n = facet.normal.xyz;
    let cam = look(view.camera, p, n);
    let prj = look(view.projector, p, n);
    var mask = 0u;
    mask |= select(0u, FAIL_CAMERA_BACKFACING, cam.backfacing);
    mask |= select(0u, FAIL_PROJECTOR_BACKFACING, prj.backfacing);
    mask |= select(0u, FAIL_CAMERA_FOV, cam.outside);
    mask |= select(0u, FAIL_PROJECTOR_FOV, prj.outside);
    mask |= select(0u, FAIL_INCIDENCE, cam.incidence || prj.incidence);
    mask |= select(0u, FAIL_FOCUS, !(cam.depth >= params.near_mm && cam.depth <= params.far_mm));
    // Resolution: d / (f · cos θ) <= max, i.e. d² <= max · f · c (c > 0 where it matters).
    let f_cam = min(view.camera.intrinsics.x, view.camera.intrinsics.y);
    mask |= select(0u, FAIL_RESOLUTION, !(cam.d2 <= params.max_footprint_mm * f_cam * cam.c));
    // Density: f² · cos θ / d² >= min, i.e. f² · c >= min · d² · d.
    let f_prj = min(view.projector.intrinsics.x, view.projector.intrinsics.y);
    mask |= select(0u, FAIL_DENSITY,
                   !(f_prj * f_prj * prj.c >= params.min_density_per_mm2 * prj.d2 * prj.d));
    // Shadow rays from just above the facet to both centres, through one call site (lavapipe
    // runs every inlined copy).
    let o = p + n * params.shadow_eps_mm;
    for (var k = 0u; k < 2u; k++) {
        let first = k == 0u;
        let v = select(prj.v, cam.v, first);
        let d = select(prj.d, cam.d, first);
        let hit = occluded(o, v / d, 0.0, d);
        let bit = select(FAIL_PROJECTOR_OCCLUDED, FAIL_CAMERA_OCCLUDED, first);
        mask |= select(0u, bit, hit && !select(prj.backfacing, cam.backfacing, first));
    }
    masks[j] = mask;
}
