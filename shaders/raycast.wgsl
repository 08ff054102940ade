#import bvh
#import bvh_trace
#import distort
#import texture
// Geometry pass of scan synthesis, once per pose. One invocation per camera pixel of a band:
// for each of its ss×ss samples it casts the camera ray (through the lens distortion) into the
// BVH, and for the hit computes the projector coordinates (through the projector's
// distortion), a shadow ray to the projector centre, and the radiometric weight. It also
// writes the pixel-centre ground truth. CPU twin: src/synth/cpu/raycast.rs. Conventions: src/rig.rs,
// src/bvh.rs (node and triangle layout, traversal order), src/synth/mod.rs (outputs).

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

// Must match `RaycastParams` in src/synth/params.rs.
struct Params {
    camera: Device,
    projector: Device,
    width: u32,           // camera width (px)
    height: u32,          // camera height (px)
    row0: u32,            // first camera row of this band
    rows: u32,            // rows in this band
    ss: u32,              // samples per pixel along each axis
    _pad0: u32,
    _pad2: u32,
    grid_width: u32,      // invocations per dispatch row
    ref_dist_mm: f32,     // projector distance at which a facing surface gets the nominal white
    shadow_eps_mm: f32,   // shadow-ray origin offset along the normal (mm)
    tex_base: u32,        // first texel entry of `texdata` (2 · triangles)
    _pad1: u32,
    // The root node (`node(0)`), read once per ray from here instead of fetched per lane.
    root: Node,
};

// Whether any mesh has an albedo texture; false compiles the lookup out.
override TEXTURED: bool = false;
// Whether the camera has lens distortion; false compiles `undistort` out (lavapipe would run its
// 20 unrolled iterations, masked, for every sample).
override UNDISTORT: bool = true;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var nodes: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(2) var tri_v0: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(3) var tri_edges: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(4) var<storage, read> albedo: array<f32>;   // per original triangle
// ss*ss per pixel: (u px, v px, direct weight, ambient weight)
@group(0) @binding(5) var<storage, read_write> samples: array<vec4<f32>>;
// 3 per pixel: (x, y, z mm, mask bits), (nx, ny, nz, ray t mm), (u px, v px, albedo, 0)
@group(0) @binding(6) var<storage, read_write> truth: array<vec4<f32>>;
// Albedo textures (layout: `Textures` in src/scene.rs): 2 per triangle (uvs, texel offset and
// size), then the gray texels, four per entry.
@group(0) @binding(7) var<storage, read> texdata: array<vec4<f32>>;

const MASK_HIT: u32 = 1u;
const MASK_VISIBLE: u32 = 2u;
const MASK_IN_FRAME: u32 = 4u;
const MASK_IN_FRONT: u32 = 8u;

fn undistort(d: Device, q: vec2<f32>) -> vec2<f32> {
    var p = q;
    if (all(d.dist0 == vec4<f32>(0.0)) && d.dist1.x == 0.0) {
        return p;
    }
    let p1 = d.dist0.w;
    let p2 = d.dist1.x;
    for (var i = 0u; i < 20u; i++) {
        let x = p.x;
        let y = p.y;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (d.dist0.x + r2 * (d.dist0.y + r2 * d.dist0.z));
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        p = vec2<f32>((q.x - dx) / radial, (q.y - dy) / radial);
    }
    return p;
}

struct Sample {
    uv: vec2<f32>,
    direct: f32,
    ambient: f32,
    position: vec3<f32>,
    normal: vec3<f32>,
    t: f32,
    mask: u32,
};

fn shade_sample(px: vec2<f32>) -> Sample {
    var s = Sample(vec2<f32>(0.0), 0.0, 0.0, vec3<f32>(0.0), vec3<f32>(0.0), 0.0, 0u);
    let cam = params.camera;
    var n = (px - cam.intrinsics.zw) / cam.intrinsics.xy;
    if (UNDISTORT) {
        n = undistort(cam, n);
    }
    let dir = normalize(cam.axis_x.xyz * n.x + cam.axis_y.xyz * n.y + cam.axis_z.xyz);
    // One `trace` call site for the camera ray (leg 0) and the shadow ray (leg 1): on
    // lavapipe every inlined traversal costs even when no lane runs it.
    var o = cam.origin.xyz;
    var d = dir;
    var t_max = 3.0e38;
    var a = 0.0;
    var cos_p = 0.0;
    var dist = 0.0;
    for (var leg = 0u; leg < 2u; leg++) {
        let hit = trace(o, d, 0.0, t_max, leg == 1u);
        if (leg == 1u) {
            if (!hit.found) {
                s.mask |= MASK_VISIBLE;
                let fall = params.ref_dist_mm / dist;
                s.direct = a * cos_p * fall * fall;
            }
            break;
        }
        if (!hit.found) {
            break;
        }
        // The hit's normal and triangle come with it: code after `trace` also runs (masked)
        // on the shadow leg, where a texel fetch here would cost its full price again.
        let p = o + dir * hit.t;
        var normal = normalize(hit.cross);
        if (dot(normal, dir) > 0.0) {
            normal = -normal;
        }
        a = albedo[hit.original];
        if (TEXTURED) {
            a *= texture_factor(hit.original, p, tri(hit.tri));
        }
        s.position = p;
        s.normal = normal;
        s.t = hit.t;
        s.ambient = a;
        s.mask = MASK_HIT;

        let pr = params.projector;
        let rel = p - pr.origin.xyz;
        let lens = vec3<f32>(dot(rel, pr.axis_x.xyz), dot(rel, pr.axis_y.xyz), dot(rel, pr.axis_z.xyz));
        if (lens.z <= 0.0) {
            break;
        }
        s.mask |= MASK_IN_FRONT;
        let uv = distort(pr, lens.xy / lens.z) * pr.intrinsics.xy + pr.intrinsics.zw;
        s.uv = uv;
        if (uv.x >= 0.0 && uv.x < pr.dist1.y && uv.y >= 0.0 && uv.y < pr.dist1.z) {
            s.mask |= MASK_IN_FRAME;
        }
        let to_light = -rel;
        dist = length(to_light);
        let l = to_light / dist;
        cos_p = dot(normal, l);
        if (cos_p <= 0.0) {
            break;
        }
        o = p + normal * params.shadow_eps_mm;
        d = l;
        t_max = dist - params.shadow_eps_mm;
    }
    return s;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    stack_base = lid * STACK_SIZE;
    let i = gid.x + gid.y * params.grid_width;
    if (i >= params.width * params.rows) {
        return;
    }
    let x = i % params.width;
    let y = params.row0 + i / params.width;
    let ss = params.ss;
    let step = 1.0 / f32(ss);
    let n = ss * ss;
    let odd = (ss & 1u) == 1u;
    let centre_index = (n - 1u) / 2u;
    // One `shade_sample` call site: lavapipe runs every inlined copy, even one that no lane
    // takes (a second call for the even-ss truth sample was measurably slower). The
    // ss × ss samples in rows, then for even ss one more at the pixel centre for the truth.
    let count = n + select(1u, 0u, odd);
    var j = 0u;
    var k = 0u;
    for (var si = 0u; si < count; si++) {
        let extra = si == n;
        let px = select(vec2<f32>(f32(x) + (f32(k) + 0.5) * step, f32(y) + (f32(j) + 0.5) * step),
                        vec2<f32>(f32(x) + 0.5, f32(y) + 0.5), extra);
        let s = shade_sample(px);
        if (!extra) {
            samples[i * n + si] = vec4<f32>(s.uv, s.direct, s.ambient);
        }
        if ((odd && si == centre_index) || extra) {
            truth[i * 3u] = vec4<f32>(s.position, bitcast<f32>(s.mask));
            truth[i * 3u + 1u] = vec4<f32>(s.normal, s.t);
            truth[i * 3u + 2u] = vec4<f32>(s.uv, s.ambient, 0.0);
        }
        k++;
        if (k == ss) {
            k = 0u;
            j++;
        }
    }
}
