#import bvh
#import bvh_trace
#import distort
#import random
#import texture
// Interreflection pass of scan synthesis (`[material] interreflection`), once per pose after
// the geometry pass: for the pixel-centre surface point X of every camera pixel (the geometry
// pass's truth: position, camera-facing normal n, albedo ρ_x), `SAMPLES` cosine-weighted rays
// over the hemisphere of n are cast into the BVH; where one hits a surface point Y that the
// projector lights (in front of it, facing it, its shadow ray unblocked), the pixel receives
// once-reflected (Lambertian) pattern light from Y, and the pass keeps Y's projector
// coordinates with the weight w = ρ_x·ρ_Y·cos θ_p(Y)·(d_ref/d_Y)² / SAMPLES, the units of the
// direct weight of src/synth/cpu/raycast.rs (a cosine-weighted sample of the irradiance
// π·L_Y = ρ_Y·E_Y needs no cosine or π of its own). Per frame the shading pass adds
// Σ w·(b + (1 − b)·P(u_Y, v_Y)^γ) (shaders/shade.wgsl, `BOUNCES`): a row of the light-transport
// matrix per pixel, so each extra frame costs SAMPLES pattern lookups a pixel. ρ_Y is the
// albedo of Y's mesh times its albedo texture at Y (shaders/shared/texture.wgsl), as the
// geometry pass takes ρ_x at X. The sample
// sequence is deterministic per pixel: sample k takes the stratum (k + ξ₁)/SAMPLES of
// cos²θ and a uniform angle ξ₂ about n, ξ₁ and ξ₂ from PCG hashes of (camera pixel, k).
// Output per pixel: SAMPLES × (u px, v px, w, 0), w = 0 where nothing lit is hit.
// CPU twin: src/synth/cpu/interreflect.rs. The BVH layout and traversal are those of
// shaders/raycast.wgsl: shaders/shared/bvh.wgsl and bvh_trace.wgsl, prepended by src/shaders.rs.

// A pinhole device; must match `DeviceParams` in src/synth/params.rs.
struct Device {
    intrinsics: vec4<f32>,  // fx, fy, cx, cy (px)
    dist0: vec4<f32>,       // k1, k2, k3, p1
    dist1: vec4<f32>,       // p2, width (px), height (px), 0
    axis_x: vec4<f32>,
    axis_y: vec4<f32>,
    axis_z: vec4<f32>,
    origin: vec4<f32>,      // centre of projection (mm)
};

// Must match `InterreflectParams` in src/synth/params.rs.
struct Params {
    projector: Device,
    width: u32,           // camera width (px)
    rows: u32,            // rows of the band
    row0: u32,            // first camera row of the band
    grid_width: u32,      // invocations per dispatch row
    ref_dist_mm: f32,     // projector distance of the nominal white level
    shadow_eps_mm: f32,   // ray origin offset along the normal (mm)
    tex_base: u32,        // first texel entry of `texdata` (2 · triangles)
    _pad0: u32,
    root: Node,           // the BVH's root node
};

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var nodes: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(2) var tri_v0: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(3) var tri_edges: texture_storage_2d<rgba32uint, read>;
@group(0) @binding(4) var<storage, read> albedo: array<f32>;   // per original triangle
// 3 per pixel of the band, as the geometry pass writes them: (x, y, z mm, mask bits),
// (nx, ny, nz, t), (u, v, albedo, 0).
@group(0) @binding(5) var<storage, read> truth: array<vec4<f32>>;
// SAMPLES per pixel: (u px, v px, weight, 0).
@group(0) @binding(6) var<storage, read_write> bounces: array<vec4<f32>>;
// Albedo textures (layout: `Textures` in src/scene.rs), as shaders/raycast.wgsl reads them.
@group(0) @binding(7) var<storage, read> texdata: array<vec4<f32>>;

// Compiled-in: bounce rays per pixel.
override SAMPLES: u32 = 16u;
// Whether any mesh has an albedo texture; false compiles the lookup out.
override TEXTURED: bool = false;

const MASK_HIT: u32 = 1u;

// The weight and projector coordinates of bounce ray `d` from `o` (w = 0: nothing lit hit).
fn bounce(o: vec3<f32>, d: vec3<f32>, albedo_x: f32) -> vec4<f32> {
    let hit = trace(o, d, 0.0, 3.0e38, false);
    if (!hit.found) {
        return vec4<f32>(0.0);
    }
    let y = o + d * hit.t;
    var normal = normalize(hit.cross);
    if (dot(normal, d) > 0.0) {
        normal = -normal;
    }
    let pr = params.projector;
    let rel = y - pr.origin.xyz;
    let lens = vec3<f32>(dot(rel, pr.axis_x.xyz), dot(rel, pr.axis_y.xyz), dot(rel, pr.axis_z.xyz));
    if (lens.z <= 0.0) {
        return vec4<f32>(0.0);
    }
    let uv = distort(pr, lens.xy / lens.z) * pr.intrinsics.xy + pr.intrinsics.zw;
    let to_light = -rel;
    let dist = length(to_light);
    let l = to_light / dist;
    let cos_p = dot(normal, l);
    if (cos_p <= 0.0) {
        return vec4<f32>(0.0);
    }
    let shadow = trace(y + normal * params.shadow_eps_mm, l, 0.0, dist - params.shadow_eps_mm, true);
    if (shadow.found) {
        return vec4<f32>(0.0);
    }
    var albedo_y = albedo[hit.original];
    if (TEXTURED) {
        albedo_y *= texture_factor(hit.original, y, tri(hit.tri));
    }
    let fall = params.ref_dist_mm / dist;
    let w = albedo_x * albedo_y * cos_p * fall * fall / f32(SAMPLES);
    return vec4<f32>(uv, w, 0.0);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    stack_base = lid * STACK_SIZE;
    let i = gid.x + gid.y * params.grid_width;
    if (i >= params.width * params.rows) {
        return;
    }
    let t0 = truth[3u * i];
    let hit = (bitcast<u32>(t0.w) & MASK_HIT) != 0u;
    let n = truth[3u * i + 1u].xyz;
    let albedo_x = truth[3u * i + 2u].z;
    let o = t0.xyz + n * params.shadow_eps_mm;
    // An orthonormal frame (t, b, n) (Duff et al. 2017).
    let sign = select(-1.0, 1.0, n.z >= 0.0);
    let a = -1.0 / (sign + n.z);
    let bb = n.x * n.y * a;
    let tx = vec3<f32>(1.0 + sign * n.x * n.x * a, sign * bb, -sign * n.x);
    let ty = vec3<f32>(bb, sign + n.y * n.y * a, -n.y);
    let pixel = (params.row0 + i / params.width) * params.width + i % params.width;
    for (var k = 0u; k < SAMPLES; k++) {
        var out = vec4<f32>(0.0);
        if (hit) {
            let h1 = pcg(pixel ^ pcg(k + 0x9e3779b9u));
            let h2 = pcg(h1);
            let s = (f32(k) + unit(h1)) / f32(SAMPLES);
            let r = sqrt(s);
            let cs = cos_sin_quadrant(h2);
            let lz = sqrt(max(1.0 - s, 0.0));
            let d = normalize(tx * (r * cs.x) + ty * (r * cs.y) + n * lz);
            out = bounce(o, d, albedo_x);
        }
        bounces[i * SAMPLES + k] = out;
    }
}
