// `#import bvh` (shaders/raycast.wgsl, shaders/interreflect.wgsl, shaders/plan.wgsl): the
// BVH's node and triangle layout in storage textures, the traversal stack, and the slab test,
// as in src/bvh.rs. A kernel that imports it declares the read-only rgba32uint storage
// textures `nodes`, `tri_v0` and `tri_edges`.

// The BVH lives in read-only rgba32uint storage textures, TEX_WIDTH entries a row, entry i in
// row i / TEX_WIDTH: `nodes` holds a node as two texels, lo (min, bits of left_first) then hi
// (max, bits of count), the layout of `BvhNode` in src/bvh.rs; triangle i (`BvhTriangle`) is
// texel i of `tri_v0` and the two texels of entry i of `tri_edges` (e1, e2). On lavapipe a
// textureLoad is one gather per channel where a storage-buffer load is a loop over the lanes,
// and a storage texture's load skips the per-lane mip-level arithmetic of a sampled one.
struct Node {
    lo: vec4<f32>,
    hi: vec4<f32>,
};

struct Tri {
    v0: vec4<f32>,  // w: original triangle index (bits)
    e1: vec4<f32>,
    e2: vec4<f32>,
};

// Must match `TEX_WIDTH` in src/gpu.rs.
const TEX_SHIFT: u32 = 12u;
const TEX_MASK: u32 = 4095u;

const STACK_SIZE: u32 = 64u;

// The traversal stacks, STACK_SIZE entries per invocation (64 per workgroup), in workgroup
// memory: on lavapipe a dynamically indexed private array is far slower.
var<workgroup> stacks: array<u32, 4096>;
var<private> stack_base: u32;   // local_invocation_index · STACK_SIZE

const DET_EPS: f32 = 1e-12;           // bvh::DET_EPSILON
const PARALLEL_EPS: f32 = 1e-20;      // bvh::PARALLEL_EPSILON
const SLAB_SLACK: f32 = 7.152560215217818e-07;  // bvh::SLAB_SLACK, 2·γ₃

fn texel(i: u32) -> vec2<u32> {
    return vec2<u32>(i & TEX_MASK, i >> TEX_SHIFT);
}

// The first of the two texels of entry i.
fn pair_texel(i: u32) -> vec2<u32> {
    return vec2<u32>((i & TEX_MASK) << 1u, i >> TEX_SHIFT);
}

fn node(i: u32) -> Node {
    let c = pair_texel(i);
    return Node(bitcast<vec4<f32>>(textureLoad(nodes, c)),
                bitcast<vec4<f32>>(textureLoad(nodes, c + vec2<u32>(1u, 0u))));
}

fn left_first(n: Node) -> u32 {
    return bitcast<u32>(n.lo.w);
}

fn count(n: Node) -> u32 {
    return bitcast<u32>(n.hi.w);
}

// A stack entry: left_first in the low 29 bits, count (at most bvh::MAX_LEAF_TRIANGLES) above.
const LINK_COUNT_SHIFT: u32 = 29u;
const LINK_INDEX_MASK: u32 = 0x1fffffffu;

fn pack_link(n: Node) -> u32 {
    return left_first(n) | (count(n) << LINK_COUNT_SHIFT);
}

fn tri(i: u32) -> Tri {
    let e = pair_texel(i);
    return Tri(bitcast<vec4<f32>>(textureLoad(tri_v0, texel(i))),
               bitcast<vec4<f32>>(textureLoad(tri_edges, e)),
               bitcast<vec4<f32>>(textureLoad(tri_edges, e + vec2<u32>(1u, 0u))));
}

// Per-ray constants of the slab test (as `SlabRay` in src/bvh.rs): components with
// |d| < PARALLEL_EPS are parallel to that slab and never enter or leave it.
struct Ray {
    o: vec3<f32>,
    d: vec3<f32>,
    inv: vec3<f32>,
    parallel: vec3<bool>,
};

fn make_ray(o: vec3<f32>, d: vec3<f32>) -> Ray {
    let parallel = abs(d) < vec3<f32>(PARALLEL_EPS);
    let inv = vec3<f32>(1.0) / select(d, vec3<f32>(1.0), parallel);
    return Ray(o, d, inv, parallel);
}

// Slab test: the entry distance max(t_enter, t_min) if it is <= limit + |limit|·SLAB_SLACK
// with limit = min(t_exit, t_best), else -1. Branch-free (lavapipe runs both sides of an `if`).
fn hit_box(n: Node, r: Ray, t_min: f32, t_best: f32) -> f32 {
    let outside = r.parallel & ((r.o < n.lo.xyz) | (r.o > n.hi.xyz));
    let t1 = (n.lo.xyz - r.o) * r.inv;
    let t2 = (n.hi.xyz - r.o) * r.inv;
    let lo = select(min(t1, t2), vec3<f32>(-3.0e38), r.parallel);
    let hi = select(max(t1, t2), vec3<f32>(3.0e38), r.parallel);
    let enter = max(max(max(lo.x, lo.y), lo.z), t_min);
    let limit = min(min(min(hi.x, hi.y), hi.z), t_best);
    return select(-1.0, enter, !any(outside) && enter <= limit + abs(limit) * SLAB_SLACK);
}
