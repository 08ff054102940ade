//! Bounding-volume hierarchy over a [`Mesh`]'s triangles, built on the host (binned SAH,
//! parallel at the top levels) and traversed with a fixed stack, no recursion. The traversals
//! here ([`Bvh::intersect`], [`Bvh::occluded`], [`Bvh::closest_point`]) are the reference
//! for their WGSL ports: keep the two step-for-step alike. Units are millimetres.
//!
//! Layout (shared with WGSL, must be kept in sync with the shader structs): [`BvhNode`] 32 B,
//! [`BvhTriangle`] 48 B, [`TrianglePseudoNormals`] 112 B, all arrays of `vec4`-aligned
//! fields; node 0 is the root; triangles are stored in leaf order.

use glam::{BVec3A, Vec3, Vec3A};
use rayon::prelude::*;

use crate::mesh::Mesh;

/// Size of the traversal stack, in node indices; also the largest depth a [`Bvh`] may have
/// (the root has depth 1). The WGSL traversal uses `array<u32, 64>`.
pub const STACK_SIZE: usize = 64;

/// Most triangles in one leaf.
pub const MAX_LEAF_TRIANGLES: usize = 4;

/// Number of SAH bins per axis.
pub const SAH_BINS: usize = 16;

/// Möller–Trumbore rejects a ray/triangle pair when |det| = |e1 · (dir × e2)| is below this
/// (mm² for a unit `dir`): the ray is parallel to the triangle's plane or the triangle is
/// degenerate. It only drops (near-)exactly parallel grazing rays for triangles with edges
/// down to ~1e-5 mm; it is not scaled by triangle size.
pub const DET_EPSILON: f32 = 1e-12;

/// A direction component with |d| below this is treated as exactly zero by the slab test
/// (the ray is parallel to that slab). Keeps `1 / d` and every slab distance finite.
pub const PARALLEL_EPSILON: f32 = 1e-20;

/// Relative slack of the slab test, 2·γ₃ with γ₃ = 3ε/(1 - 3ε) (pbrt's robust ray-box
/// bound): a box is kept if `tnear <= limit + |limit| * SLAB_SLACK`, `limit = min(t_exit,
/// t_best)`, so rounding in `(bound - origin) * inv_dir` never culls a hit lying exactly on a
/// box face, nor a triangle whose Möller–Trumbore `t` rounds a few ulps below `t_best`.
pub const SLAB_SLACK: f32 = 2.0 * (3.0 * f32::EPSILON / (1.0 - 3.0 * f32::EPSILON));

/// Nodes with at least this many triangles are split with both halves built in parallel.
const PARALLEL_MIN_TRIANGLES: usize = 16 * 1024;

/// Traversal cost of one node relative to one ray/triangle test, for the SAH.
const SAH_TRAVERSAL_COST: f32 = 1.0;

/// A BVH node. Must be kept in sync with `BvhNode` in the WGSL traversal.
///
/// `count == 0`: interior node, its children are nodes `left_first` and `left_first + 1`.
/// `count > 0`: leaf holding triangles `[left_first, left_first + count)` of
/// [`Bvh::triangles`].
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BvhNode {
    /// Box minimum corner (mm).
    pub min: [f32; 3],
    /// First child (interior) or first triangle (leaf).
    pub left_first: u32,
    /// Box maximum corner (mm).
    pub max: [f32; 3],
    /// Triangle count; 0 for an interior node.
    pub count: u32,
}
crate::shaders::wgsl_layout!(BvhNode as "Node", size 32, {
    min as "lo": 0,
    left_first as "lo.w": 12,
    max as "hi": 16,
    count as "hi.w": 28,
});

/// A triangle prepared for Möller–Trumbore. Must be kept in sync with `BvhTriangle` in WGSL.
///
/// `v0` is the first vertex (mm), `e1 = v1 - v0`, `e2 = v2 - v0` (mm), as computed in f32.
/// `v0[3]` holds the original triangle index as bits (`f32::from_bits`); `e1[3] = e2[3] = 0`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BvhTriangle {
    /// First vertex (mm); w = original triangle index as bits.
    pub v0: [f32; 4],
    /// Second vertex minus first (mm); w = 0.
    pub e1: [f32; 4],
    /// Third vertex minus first (mm); w = 0.
    pub e2: [f32; 4],
}
crate::shaders::wgsl_layout!(BvhTriangle as "Tri", size 48, {
    v0: 0,
    e1: 16,
    e2: 32,
});

/// Angle-weighted pseudo-normals (Bærentzen & Aanæs 2005) of one triangle's features, unit
/// length (w = 0), in the same (leaf) order as [`Bvh::triangles`]. Used for the sign of
/// [`ClosestPoint::signed_distance_mm`].
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct TrianglePseudoNormals {
    /// The face normal.
    pub face: [f32; 4],
    /// Edge k runs from vertex k to vertex (k + 1) % 3: sum of its faces' normals, normalized.
    pub edges: [[f32; 4]; 3],
    /// Vertex k: its faces' normals weighted by their angle at the vertex, normalized.
    pub vertices: [[f32; 4]; 3],
}
const _: () = assert!(size_of::<TrianglePseudoNormals>() == 112);

/// The closest ray/triangle intersection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit: `origin + t * dir` (mm if `dir` is a unit vector).
    pub t: f32,
    /// Barycentric weight of vertex 1: the hit is `v0 + u * e1 + v * e2`.
    pub u: f32,
    /// Barycentric weight of vertex 2.
    pub v: f32,
    /// Index of the hit triangle in the original [`Mesh::triangles`].
    pub triangle: u32,
    /// Index of the hit triangle in [`Bvh::triangles`] (leaf order).
    pub leaf: u32,
}

/// The point of a mesh closest to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestPoint {
    /// Distance from the query point to the mesh (mm); +∞ for an empty mesh.
    pub distance_mm: f32,
    /// `distance_mm`, negative when the query point is inside the closed mesh (mm). The sign
    /// comes from the angle-weighted pseudo-normal of the closest feature.
    pub signed_distance_mm: f32,
    /// The closest point on the mesh (mm).
    pub point: Vec3,
    /// Index of its triangle in the original [`Mesh::triangles`] (`u32::MAX` if empty).
    pub triangle: u32,
}

/// Which feature of a triangle a closest point lies on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TriangleFeature {
    /// Inside the face.
    Face,
    /// On edge k, from vertex k to vertex (k + 1) % 3.
    Edge(u8),
    /// On vertex k.
    Vertex(u8),
}

/// A bounding-volume hierarchy over a mesh's triangles.
#[derive(Clone, Debug, Default)]
pub struct Bvh {
    /// Nodes; node 0 is the root. Empty for a mesh without triangles.
    pub nodes: Vec<BvhNode>,
    /// Triangles in leaf order.
    pub triangles: Vec<BvhTriangle>,
    /// Pseudo-normals of [`Bvh::triangles`], same order.
    pub pseudo_normals: Vec<TrianglePseudoNormals>,
}

impl BvhTriangle {
    /// Triangle `tri` of `mesh`, with its index stored in `v0[3]`.
    pub fn from_mesh(mesh: &Mesh, tri: usize) -> BvhTriangle {
        let [a, b, c] = mesh.triangles[tri].map(|i| mesh.positions[i as usize]);
        let (e1, e2) = (b - a, c - a);
        BvhTriangle {
            v0: [a.x, a.y, a.z, f32::from_bits(tri as u32)],
            e1: [e1.x, e1.y, e1.z, 0.0],
            e2: [e2.x, e2.y, e2.z, 0.0],
        }
    }

    /// The original triangle index stored in `v0[3]`.
    pub fn index(&self) -> u32 {
        self.v0[3].to_bits()
    }

    /// The three vertices v0, v0 + e1, v0 + e2 (mm), as the traversals see them.
    pub fn vertices(&self) -> [Vec3; 3] {
        let a = Vec3::from_slice(&self.v0[..3]);
        [
            a,
            a + Vec3::from_slice(&self.e1[..3]),
            a + Vec3::from_slice(&self.e2[..3]),
        ]
    }

    /// Möller–Trumbore, no back-face culling, f32: returns `(t, u, v)` if the ray
    /// `origin + t * dir` hits the triangle (u, v ≥ 0, u + v ≤ 1, edges included) with `t`
    /// strictly inside `(t_min, t_max)`. Rejects |det| < [`DET_EPSILON`].
    pub fn intersect(
        &self,
        origin: Vec3,
        dir: Vec3,
        t_min: f32,
        t_max: f32,
    ) -> Option<(f32, f32, f32)> {
        self.intersect_upto(origin, dir, t_min, t_max, false)
    }

    /// [`BvhTriangle::intersect`], also accepting `t == t_max` when `tie` (the traversals'
    /// tie rule: an exact tie goes to the lower leaf index).
    #[inline(always)]
    pub fn intersect_upto(
        &self,
        origin: Vec3,
        dir: Vec3,
        t_min: f32,
        t_max: f32,
        tie: bool,
    ) -> Option<(f32, f32, f32)> {
        let v0 = Vec3::from_slice(&self.v0[..3]);
        let e1 = Vec3::from_slice(&self.e1[..3]);
        let e2 = Vec3::from_slice(&self.e2[..3]);
        // 1. det = e1 · (dir × e2): zero when dir is parallel to the plane.
        let p = dir.cross(e2);
        let det = e1.dot(p);
        if det.abs() < DET_EPSILON {
            return None;
        }
        let inv_det = 1.0 / det;
        // 2. First barycentric coordinate.
        let s = origin - v0;
        let u = s.dot(p) * inv_det;
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        // 3. Second barycentric coordinate.
        let q = s.cross(e1);
        let v = dir.dot(q) * inv_det;
        if v < 0.0 || u + v > 1.0 {
            return None;
        }
        // 4. Ray parameter, strictly inside the open interval.
        let t = e2.dot(q) * inv_det;
        if t > t_min && (t < t_max || (tie && t == t_max)) {
            Some((t, u, v))
        } else {
            None
        }
    }
}

/// Per-ray constants of the slab test.
#[derive(Clone, Copy, Debug)]
struct SlabRay {
    origin: Vec3A,
    /// `1 / dir`, with 1 in place of components treated as zero (see `parallel`).
    inv_dir: Vec3A,
    /// `|dir[a]| < PARALLEL_EPSILON`: the ray never leaves or enters slab `a`.
    parallel: BVec3A,
    /// No component is parallel (the usual case: the slab test needs no origin check).
    none_parallel: bool,
}

impl SlabRay {
    fn new(origin: Vec3, dir: Vec3) -> SlabRay {
        let dir = Vec3A::from(dir);
        let parallel = dir.abs().cmplt(Vec3A::splat(PARALLEL_EPSILON));
        SlabRay {
            origin: Vec3A::from(origin),
            inv_dir: Vec3A::select(parallel, Vec3A::ONE, Vec3A::ONE / dir),
            parallel,
            none_parallel: !parallel.any(),
        }
    }

    /// Slab test: the entry distance `tnear = max(t_enter, t_min)` if the ray meets `node`'s
    /// box with `tnear <= limit + |limit| * SLAB_SLACK`, `limit = min(t_exit, t_best)`, else
    /// `None`. Per axis a: parallel axes reject the box if `origin[a]` is outside
    /// `[min[a], max[a]]` and otherwise constrain nothing; others give `t1`, `t2` (see
    /// [`Bvh::intersect`]). All three axes at once (SIMD); the same values as axis by axis.
    #[inline(always)]
    fn entry(&self, node: &BvhNode, t_min: f32, t_best: f32) -> Option<f32> {
        let lo = Vec3A::from(node.min);
        let hi = Vec3A::from(node.max);
        if !self.none_parallel {
            let outside = self.origin.cmplt(lo) | self.origin.cmpgt(hi);
            if (self.parallel & outside).any() {
                return None;
            }
        }
        let t1 = (lo - self.origin) * self.inv_dir;
        let t2 = (hi - self.origin) * self.inv_dir;
        let t_enter = Vec3A::select(self.parallel, Vec3A::NEG_INFINITY, t1.min(t2)).max_element();
        let t_exit = Vec3A::select(self.parallel, Vec3A::INFINITY, t1.max(t2)).min_element();
        let tnear = t_enter.max(t_min);
        let limit = t_exit.min(t_best);
        if tnear <= limit + limit.abs() * SLAB_SLACK {
            Some(tnear)
        } else {
            None
        }
    }
}

/// Squared distance (mm²) from `p` to the box of `node`; 0 inside.
fn box_distance2(node: &BvhNode, p: Vec3) -> f32 {
    let lo = Vec3::from(node.min);
    let hi = Vec3::from(node.max);
    let d = (lo - p).max(Vec3::ZERO).max(p - hi);
    d.length_squared()
}

/// The point of triangle (a, b, c) closest to `p`, and the feature it lies on (Ericson,
/// Real-Time Collision Detection, 5.1.5). Degenerate triangles fall back to their edges.
pub fn closest_point_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> (Vec3, TriangleFeature) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, TriangleFeature::Vertex(0));
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, TriangleFeature::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 && d1 - d3 > 0.0 {
        let v = d1 / (d1 - d3);
        return (a + v * ab, TriangleFeature::Edge(0));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, TriangleFeature::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 && d2 - d6 > 0.0 {
        let w = d2 / (d2 - d6);
        return (a + w * ac, TriangleFeature::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    let (e4, e5) = (d4 - d3, d5 - d6);
    if va <= 0.0 && e4 >= 0.0 && e5 >= 0.0 && e4 + e5 > 0.0 {
        let w = e4 / (e4 + e5);
        return (b + w * (c - b), TriangleFeature::Edge(1));
    }
    let sum = va + vb + vc;
    if sum > 0.0 {
        let v = vb / sum;
        let w = vc / sum;
        return (a + ab * v + ac * w, TriangleFeature::Face);
    }
    // Degenerate (zero-area) triangle: the closest of its three edges.
    let mut best = (a, TriangleFeature::Vertex(0));
    let mut best_d2 = f32::INFINITY;
    for (k, (s, e)) in [(a, b), (b, c), (c, a)].into_iter().enumerate() {
        let d = e - s;
        let len2 = d.length_squared();
        let t = if len2 > 0.0 {
            ((p - s).dot(d) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = s + t * d;
        let d2 = (p - q).length_squared();
        if d2 < best_d2 {
            best_d2 = d2;
            best = (q, TriangleFeature::Edge(k as u8));
        }
    }
    best
}

impl Bvh {
    /// Builds the hierarchy: binned SAH ([`SAH_BINS`] bins per axis), at most
    /// [`MAX_LEAF_TRIANGLES`] per leaf, depth at most [`STACK_SIZE`] (object-median splits take
    /// over where SAH splits would run too deep), subtrees of large nodes built in parallel.
    /// Ray queries only: [`Bvh::closest_point`] also needs [`Bvh::with_pseudo_normals`].
    pub fn build(mesh: &Mesh) -> Bvh {
        let n = mesh.triangles.len();
        if n == 0 {
            return Bvh::default();
        }
        let prims: Vec<Prim> = (0..n)
            .into_par_iter()
            .map(|t| {
                let [a, b, c] = mesh.triangles[t].map(|i| mesh.positions[i as usize]);
                let lo = a.min(b).min(c);
                let hi = a.max(b).max(c);
                Prim {
                    lo,
                    hi,
                    centre: (lo + hi) * 0.5,
                }
            })
            .collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        let nodes = build_subtree(&prims, &mut order, 0, 1);
        let triangles = order
            .par_iter()
            .map(|&t| BvhTriangle::from_mesh(mesh, t as usize))
            .collect();
        Bvh {
            nodes,
            triangles,
            pseudo_normals: Vec::new(),
        }
    }

    /// Adds the angle-weighted pseudo-normals that [`Bvh::closest_point`] signs distances with
    /// (112 B per triangle); `mesh` must be the mesh this BVH was built from. Vertices at
    /// bit-identical positions are welded, so OBJ seams do not break the topology.
    pub fn with_pseudo_normals(mut self, mesh: &Mesh) -> Bvh {
        let order: Vec<u32> = self.triangles.iter().map(BvhTriangle::index).collect();
        self.pseudo_normals = pseudo_normals(mesh, &order);
        self
    }

    /// Closest hit of the ray `origin + t * dir` with `t` in `(t_min, t_max)`; exact ties go to
    /// the lowest leaf index. `dir` need not be unit length (`t` is then in units of
    /// `|dir|`).
    ///
    /// Steps (the WGSL port follows them one by one):
    /// 1. Empty hierarchy: no hit. Slab constants: `inv_dir = 1 / dir`, components with
    ///    |dir| < [`PARALLEL_EPSILON`] marked parallel (see the slab test).
    /// 2. `t_best = t_max`. Test the root box; a miss means no hit.
    /// 3. Loop on the current node:
    ///    - leaf: Möller–Trumbore ([`BvhTriangle::intersect`]) against each of its triangles
    ///      with `(t_min, t_best)`, or `(t_min, t_best]` for a triangle of lower leaf index
    ///      than the best hit so far (an exact tie goes to the lower leaf index, so the
    ///      result does not depend on the visit order); each accepted hit lowers `t_best`. Then pop the next node
    ///      from the stack, or stop if it is empty.
    ///    - interior: slab-test both children against `(t_min, t_best)`. Both hit: push the
    ///      farther (larger entry distance) and continue with the nearer (ties: left is
    ///      nearer). One hit: continue with it. None: pop, or stop if the stack is empty.
    ///
    /// Slab test per axis a: parallel axes reject the box if `origin[a]` is outside
    /// `[min[a], max[a]]` and otherwise constrain nothing; other axes give
    /// `t1 = (min - origin) * inv_dir`, `t2 = (max - origin) * inv_dir`,
    /// `t_enter = max(t_enter, min(t1, t2))`, `t_exit = min(t_exit, max(t1, t2))`. The box is
    /// hit if `tnear = max(t_enter, t_min) <= limit + |limit| * SLAB_SLACK` with
    /// `limit = min(t_exit, t_best)` ([`SLAB_SLACK`]). No infinity or NaN ever enters the
    /// test (t_exit stays +∞ only if all three axes are parallel, i.e. `dir` is zero). (Replacing a zero component by a tiny one, or
    /// letting `0 * inf` NaN be ignored by min/max, both miss grazing hits when the origin
    /// lies exactly in a box face plane, as axis-parallel rays on a part's grid do.)
    pub fn intersect(&self, origin: Vec3, dir: Vec3, t_min: f32, t_max: f32) -> Option<Hit> {
        self.trace(origin, dir, t_min, t_max, false)
    }

    /// Whether any triangle is hit by `origin + t * dir` with `t` in `(t_min, t_max)`; stops at
    /// the first hit found. Same traversal as [`Bvh::intersect`], which never lowers `t_best`
    /// before that first hit.
    pub fn occluded(&self, origin: Vec3, dir: Vec3, t_min: f32, t_max: f32) -> bool {
        self.trace(origin, dir, t_min, t_max, true).is_some()
    }

    /// The traversal of [`Bvh::intersect`] (closest hit) and [`Bvh::occluded`] (`any_hit`:
    /// the first hit found), as the shader's `trace`.
    fn trace(&self, origin: Vec3, dir: Vec3, t_min: f32, t_max: f32, any_hit: bool) -> Option<Hit> {
        if self.nodes.is_empty() {
            return None;
        }
        let ray = SlabRay::new(origin, dir);
        let mut t_best = t_max;
        let mut hit = None;
        ray.entry(&self.nodes[0], t_min, t_best)?;
        let mut stack = [0u32; STACK_SIZE];
        let mut sp = 0usize;
        let mut node = 0usize;
        loop {
            let n = self.nodes[node];
            if n.count > 0 {
                for i in n.left_first..n.left_first + n.count {
                    let tri = &self.triangles[i as usize];
                    // Exact ties go to the lower leaf index, whatever the visit order, so that
                    // the packet traversal and the shader find the same triangle.
                    let tie = hit.is_some_and(|h: Hit| i < h.leaf);
                    if let Some((t, u, v)) = tri.intersect_upto(origin, dir, t_min, t_best, tie) {
                        t_best = t;
                        hit = Some(Hit {
                            t,
                            u,
                            v,
                            triangle: tri.index(),
                            leaf: i,
                        });
                        if any_hit {
                            return hit;
                        }
                    }
                }
            } else {
                let left = n.left_first as usize;
                let right = left + 1;
                let t_left = ray.entry(&self.nodes[left], t_min, t_best);
                let t_right = ray.entry(&self.nodes[right], t_min, t_best);
                match (t_left, t_right) {
                    (Some(tl), Some(tr)) => {
                        let (near, far) = if tl <= tr {
                            (left, right)
                        } else {
                            (right, left)
                        };
                        stack[sp] = far as u32;
                        sp += 1;
                        node = near;
                        continue;
                    }
                    (Some(_), None) => {
                        node = left;
                        continue;
                    }
                    (None, Some(_)) => {
                        node = right;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            if sp == 0 {
                return hit;
            }
            sp -= 1;
            node = stack[sp] as usize;
        }
    }

    /// The mesh point closest to `p`, with unsigned and signed distance (mm).
    ///
    /// Steps: `best_d2 = +∞`; start at the root. Leaf: closest point on each triangle
    /// ([`closest_point_on_triangle`]), keep it if strictly closer. Interior: squared box
    /// distance of both children; push the farther if it is `< best_d2`, continue with the
    /// nearer if it is `< best_d2` (ties: left is nearer), else pop. Popping skips nodes whose
    /// box distance is no longer `< best_d2`. The sign is that of
    /// `(p - point) · pseudo-normal` of the feature (face, edge or vertex) the point lies on;
    /// positive (outside) on ties.
    ///
    /// Panics unless the BVH carries its pseudo-normals ([`Bvh::with_pseudo_normals`]).
    pub fn closest_point(&self, p: Vec3) -> ClosestPoint {
        assert!(
            self.nodes.is_empty() || self.pseudo_normals.len() == self.triangles.len(),
            "Bvh::closest_point needs Bvh::with_pseudo_normals"
        );
        let mut best = ClosestPoint {
            distance_mm: f32::INFINITY,
            signed_distance_mm: f32::INFINITY,
            point: Vec3::splat(f32::NAN),
            triangle: u32::MAX,
        };
        if self.nodes.is_empty() {
            return best;
        }
        let mut best_d2 = f32::INFINITY;
        let mut best_slot = (0usize, TriangleFeature::Face);
        let mut stack = [0u32; STACK_SIZE];
        let mut sp = 0usize;
        let mut node = 0usize;
        loop {
            let n = self.nodes[node];
            if n.count > 0 {
                for i in n.left_first..n.left_first + n.count {
                    let [a, b, c] = self.triangles[i as usize].vertices();
                    let (q, feature) = closest_point_on_triangle(p, a, b, c);
                    let d2 = (p - q).length_squared();
                    if d2 < best_d2 {
                        best_d2 = d2;
                        best.point = q;
                        best_slot = (i as usize, feature);
                    }
                }
            } else {
                let left = n.left_first as usize;
                let right = left + 1;
                let d_left = box_distance2(&self.nodes[left], p);
                let d_right = box_distance2(&self.nodes[right], p);
                let (near, d_near, far, d_far) = if d_left <= d_right {
                    (left, d_left, right, d_right)
                } else {
                    (right, d_right, left, d_left)
                };
                if d_far < best_d2 {
                    stack[sp] = far as u32;
                    sp += 1;
                }
                if d_near < best_d2 {
                    node = near;
                    continue;
                }
            }
            // Pop the next node still worth visiting.
            let mut next = None;
            while sp > 0 {
                sp -= 1;
                let candidate = stack[sp] as usize;
                if box_distance2(&self.nodes[candidate], p) < best_d2 {
                    next = Some(candidate);
                    break;
                }
            }
            match next {
                Some(c) => node = c,
                None => break,
            }
        }
        let (slot, feature) = best_slot;
        let pn = &self.pseudo_normals[slot];
        let normal = match feature {
            TriangleFeature::Face => pn.face,
            TriangleFeature::Edge(k) => pn.edges[k as usize],
            TriangleFeature::Vertex(k) => pn.vertices[k as usize],
        };
        let distance = best_d2.sqrt();
        let outside = (p - best.point).dot(Vec3::from_slice(&normal[..3])) >= 0.0;
        best.distance_mm = distance;
        best.signed_distance_mm = if outside { distance } else { -distance };
        best.triangle = self.triangles[slot].index();
        best
    }

    /// Depth of the deepest leaf (the root alone has depth 1); at most [`STACK_SIZE`].
    pub fn depth(&self) -> u32 {
        if self.nodes.is_empty() {
            return 0;
        }
        let mut max_depth = 0;
        let mut stack = vec![(0usize, 1u32)];
        while let Some((i, d)) = stack.pop() {
            let n = self.nodes[i];
            if n.count > 0 {
                max_depth = max_depth.max(d);
            } else {
                stack.push((n.left_first as usize, d + 1));
                stack.push((n.left_first as usize + 1, d + 1));
            }
        }
        max_depth
    }
}

/// A triangle's bounds and the centre of its bounds (mm), for the build.
#[derive(Clone, Copy, Debug)]
struct Prim {
    lo: Vec3,
    hi: Vec3,
    centre: Vec3,
}

/// An axis-aligned box under construction.
#[derive(Clone, Copy, Debug)]
struct Aabb {
    lo: Vec3,
    hi: Vec3,
}

impl Aabb {
    const EMPTY: Aabb = Aabb {
        lo: Vec3::splat(f32::INFINITY),
        hi: Vec3::splat(f32::NEG_INFINITY),
    };

    fn grow(&mut self, lo: Vec3, hi: Vec3) {
        self.lo = self.lo.min(lo);
        self.hi = self.hi.max(hi);
    }

    /// Half the surface area (mm²); 0 for an empty box.
    fn half_area(&self) -> f32 {
        let d = (self.hi - self.lo).max(Vec3::ZERO);
        d.x * d.y + d.y * d.z + d.z * d.x
    }
}

/// How a node's triangles are split, or that they form a leaf.
enum Split {
    Leaf,
    /// The first `mid` triangles of the (reordered) range go left.
    At(usize),
}

/// Number of levels object-median splits need to bring `n` triangles down to leaves.
fn median_levels(n: usize) -> u32 {
    let leaves = n.div_ceil(MAX_LEAF_TRIANGLES);
    usize::BITS - (leaves.max(1) - 1).leading_zeros()
}

/// Chooses and performs the split of `order` (triangles of a node at `depth`, root = 1).
fn split(prims: &[Prim], order: &mut [u32], depth: u32, bounds: &Aabb) -> Split {
    let n = order.len();
    if n <= 1 {
        return Split::Leaf;
    }
    let mut centres = Aabb::EMPTY;
    for &t in order.iter() {
        let c = prims[t as usize].centre;
        centres.grow(c, c);
    }
    let extent = centres.hi - centres.lo;
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    // Too close to the depth limit for SAH's possibly lopsided splits: object median.
    if depth + median_levels(n) + 2 >= STACK_SIZE as u32 {
        if n <= MAX_LEAF_TRIANGLES {
            return Split::Leaf;
        }
        let mid = n / 2;
        order.select_nth_unstable_by(mid, |&a, &b| {
            prims[a as usize].centre[axis].total_cmp(&prims[b as usize].centre[axis])
        });
        return Split::At(mid);
    }
    // Binned SAH over all three axes.
    let mut best_cost = f32::INFINITY;
    let mut best = None;
    for a in 0..3 {
        if extent[a].is_nan() || extent[a] <= 0.0 {
            continue;
        }
        let scale = SAH_BINS as f32 / extent[a];
        let lo = centres.lo[a];
        let mut counts = [0u32; SAH_BINS];
        let mut boxes = [Aabb::EMPTY; SAH_BINS];
        for &t in order.iter() {
            let p = &prims[t as usize];
            let b = bin_of(p.centre[a], lo, scale);
            counts[b] += 1;
            boxes[b].grow(p.lo, p.hi);
        }
        // Sweep from the right: cost of everything in bins [i, SAH_BINS).
        let mut right_cost = [0f32; SAH_BINS];
        let mut acc = Aabb::EMPTY;
        let mut count = 0;
        for i in (1..SAH_BINS).rev() {
            acc.grow(boxes[i].lo, boxes[i].hi);
            count += counts[i];
            right_cost[i] = if count > 0 {
                acc.half_area() * count as f32
            } else {
                f32::INFINITY
            };
        }
        let mut acc = Aabb::EMPTY;
        let mut count = 0;
        for i in 0..SAH_BINS - 1 {
            acc.grow(boxes[i].lo, boxes[i].hi);
            count += counts[i];
            if count == 0 {
                continue;
            }
            let cost = acc.half_area() * count as f32 + right_cost[i + 1];
            if cost < best_cost {
                best_cost = cost;
                best = Some((a, i + 1));
            }
        }
    }
    let node_area = bounds.half_area();
    let split_cost = if node_area > 0.0 {
        SAH_TRAVERSAL_COST + best_cost / node_area
    } else {
        SAH_TRAVERSAL_COST + n as f32
    };
    if n <= MAX_LEAF_TRIANGLES && (best.is_none() || n as f32 <= split_cost) {
        return Split::Leaf;
    }
    let Some((a, first_right_bin)) = best else {
        // All centres coincide: split the range in halves.
        return Split::At(n / 2);
    };
    let scale = SAH_BINS as f32 / extent[a];
    let lo = centres.lo[a];
    let goes_left = |t: u32| bin_of(prims[t as usize].centre[a], lo, scale) < first_right_bin;
    let (mut i, mut j) = (0, n);
    while i < j {
        if goes_left(order[i]) {
            i += 1;
        } else {
            j -= 1;
            order.swap(i, j);
        }
    }
    debug_assert!(i > 0 && i < n);
    Split::At(i)
}

/// SAH bin of centre coordinate `c`.
fn bin_of(c: f32, lo: f32, scale: f32) -> usize {
    (((c - lo) * scale) as usize).min(SAH_BINS - 1)
}

/// Bounds of the triangles in `order`.
fn bounds_of(prims: &[Prim], order: &[u32]) -> Aabb {
    let mut b = Aabb::EMPTY;
    for &t in order {
        let p = &prims[t as usize];
        b.grow(p.lo, p.hi);
    }
    b
}

fn node_with_bounds(b: &Aabb) -> BvhNode {
    BvhNode {
        min: b.lo.to_array(),
        max: b.hi.to_array(),
        ..BvhNode::default()
    }
}

/// Builds the subtree over `order` (which starts at triangle `first` in leaf order) and returns
/// its nodes, root first, child indices local to the returned vector. Large nodes build their
/// two halves in parallel and are stitched together.
fn build_subtree(prims: &[Prim], order: &mut [u32], first: u32, depth: u32) -> Vec<BvhNode> {
    if order.len() < PARALLEL_MIN_TRIANGLES {
        let mut nodes = Vec::with_capacity(order.len() / 2 + 1);
        nodes.push(BvhNode::default());
        build_sequential(prims, order, first, depth, &mut nodes, 0);
        return nodes;
    }
    let bounds = bounds_of(prims, order);
    let mut root = node_with_bounds(&bounds);
    let mid = match split(prims, order, depth, &bounds) {
        Split::At(mid) => mid,
        Split::Leaf => unreachable!("a node this large is always split"),
    };
    let (lo, hi) = order.split_at_mut(mid);
    let (left, right) = rayon::join(
        || build_subtree(prims, lo, first, depth + 1),
        || build_subtree(prims, hi, first + mid as u32, depth + 1),
    );
    // Layout: root, left root, right root, left's other nodes, right's other nodes.
    let (nl, nr) = (left.len(), right.len());
    let map_left = |j: u32| if j == 0 { 1 } else { 2 + j };
    let map_right = |j: u32| if j == 0 { 2 } else { nl as u32 + 1 + j };
    let remap = |node: &BvhNode, map: &dyn Fn(u32) -> u32| {
        let mut n = *node;
        if n.count == 0 {
            n.left_first = map(n.left_first);
        }
        n
    };
    let mut nodes = Vec::with_capacity(1 + nl + nr);
    root.left_first = 1;
    nodes.push(root);
    nodes.push(remap(&left[0], &map_left));
    nodes.push(remap(&right[0], &map_right));
    nodes.extend(left[1..].iter().map(|n| remap(n, &map_left)));
    nodes.extend(right[1..].iter().map(|n| remap(n, &map_right)));
    nodes
}

/// Fills `nodes[index]` for the triangles in `order` (starting at `first` in leaf order),
/// appending its descendants, children pairwise adjacent.
fn build_sequential(
    prims: &[Prim],
    order: &mut [u32],
    first: u32,
    depth: u32,
    nodes: &mut Vec<BvhNode>,
    index: usize,
) {
    let bounds = bounds_of(prims, order);
    let mut node = node_with_bounds(&bounds);
    match split(prims, order, depth, &bounds) {
        Split::Leaf => {
            node.left_first = first;
            node.count = order.len() as u32;
            nodes[index] = node;
        }
        Split::At(mid) => {
            let child = nodes.len();
            node.left_first = child as u32;
            nodes[index] = node;
            nodes.push(BvhNode::default());
            nodes.push(BvhNode::default());
            let (lo, hi) = order.split_at_mut(mid);
            build_sequential(prims, lo, first, depth + 1, nodes, child);
            build_sequential(prims, hi, first + mid as u32, depth + 1, nodes, child + 1);
        }
    }
}

/// Pseudo-normals of every triangle, in leaf `order`. Vertices with bit-identical positions
/// are welded first so that the topology is that of the surface, not of the index buffer.
fn pseudo_normals(mesh: &Mesh, order: &[u32]) -> Vec<TrianglePseudoNormals> {
    // Weld: canonical vertex of each vertex.
    let mut keyed: Vec<([u32; 3], u32)> = mesh
        .positions
        .par_iter()
        .enumerate()
        .map(|(i, p)| (p.to_array().map(|c| (c + 0.0).to_bits()), i as u32))
        .collect();
    keyed.par_sort_unstable();
    let mut canon = vec![0u32; mesh.positions.len()];
    let mut start = 0;
    for i in 0..keyed.len() {
        if keyed[i].0 != keyed[start].0 {
            start = i;
        }
        canon[keyed[i].1 as usize] = keyed[start].1;
    }
    let tris: Vec<[u32; 3]> = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| canon[i as usize]))
        .collect();
    let face: Vec<Vec3> = (0..tris.len())
        .into_par_iter()
        .map(|t| mesh.face_normal(t))
        .collect();

    // Vertices: face normals weighted by the corner angle.
    let mut vertex = vec![Vec3::ZERO; mesh.positions.len()];
    for (t, tri) in tris.iter().enumerate() {
        let p = tri.map(|i| mesh.positions[i as usize]);
        for k in 0..3 {
            let e1 = p[(k + 1) % 3] - p[k];
            let e2 = p[(k + 2) % 3] - p[k];
            let angle = e1.angle_between(e2);
            if angle.is_finite() {
                vertex[tri[k] as usize] += angle * face[t];
            }
        }
    }

    // Edges: sum of the normals of the faces sharing the (undirected) edge.
    let mut half_edges: Vec<(u64, u32)> = tris
        .par_iter()
        .enumerate()
        .flat_map_iter(|(t, tri)| {
            (0..3).map(move |k| {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let key = (u64::from(a.min(b)) << 32) | u64::from(a.max(b));
                (key, (t * 3 + k) as u32)
            })
        })
        .collect();
    half_edges.par_sort_unstable();
    let mut edge = vec![Vec3::ZERO; tris.len() * 3];
    let mut i = 0;
    while i < half_edges.len() {
        let mut j = i;
        let mut sum = Vec3::ZERO;
        while j < half_edges.len() && half_edges[j].0 == half_edges[i].0 {
            sum += face[half_edges[j].1 as usize / 3];
            j += 1;
        }
        for &(_, slot) in &half_edges[i..j] {
            edge[slot as usize] = sum;
        }
        i = j;
    }

    let v4 = |v: Vec3| {
        let n = v.normalize_or_zero();
        [n.x, n.y, n.z, 0.0]
    };
    order
        .par_iter()
        .map(|&t| {
            let t = t as usize;
            let tri = tris[t];
            TrianglePseudoNormals {
                face: v4(face[t]),
                edges: [0, 1, 2].map(|k| v4(edge[t * 3 + k])),
                vertices: [0, 1, 2].map(|k| v4(vertex[tri[k] as usize])),
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Packet traversal: eight rays at once, for coherent rays (neighbouring camera samples and
// their shadow rays). The same slab test and Möller–Trumbore as the single-ray traversal,
// lane by lane in the same f32 operations (no fused multiply-add), and the same tie rule, so
// every lane gets the hit [`Bvh::intersect`] gives for its ray: the same triangle, t, u and v
// (`tests/mesh_bvh.rs` checks it). The packet visits a node when any of its lanes' rays
// enters the node's box, in the order most of those lanes prefer.
//
// Two sets of lane kernels (slab test, Möller–Trumbore): AVX2 intrinsics, one 8-wide register
// per lane array, chosen at run time where the CPU has AVX2; and plain `[f32; 8]` loops that
// the compiler vectorises for the target's baseline (SSE2 on x86-64), so any CPU runs it.

/// Rays in a packet.
pub const PACKET_LANES: usize = 8;

/// Eight rays `origin + t * dir`, `t` in `(t_min, t_max)`, structure of arrays (mm).
#[derive(Clone, Copy, Debug)]
pub struct RayPacket {
    /// Origins, per axis then lane (mm).
    pub origin: [[f32; PACKET_LANES]; 3],
    /// Directions, per axis then lane.
    pub dir: [[f32; PACKET_LANES]; 3],
    /// Lower ends of the open intervals.
    pub t_min: [f32; PACKET_LANES],
    /// Upper ends of the open intervals.
    pub t_max: [f32; PACKET_LANES],
    /// Lanes that carry a ray: bit `l` for lane `l`.
    pub active: u32,
}

impl Default for RayPacket {
    fn default() -> RayPacket {
        RayPacket {
            origin: [[0.0; PACKET_LANES]; 3],
            dir: [
                [0.0; PACKET_LANES],
                [0.0; PACKET_LANES],
                [1.0; PACKET_LANES],
            ],
            t_min: [0.0; PACKET_LANES],
            t_max: [0.0; PACKET_LANES],
            active: 0,
        }
    }
}

impl RayPacket {
    /// Puts the ray `origin + t * dir`, `t` in `(t_min, t_max)`, in lane `l`.
    pub fn set(&mut self, l: usize, origin: Vec3, dir: Vec3, t_min: f32, t_max: f32) {
        for a in 0..3 {
            self.origin[a][l] = origin[a];
            self.dir[a][l] = dir[a];
        }
        self.t_min[l] = t_min;
        self.t_max[l] = t_max;
        self.active |= 1 << l;
    }
}

/// The instruction set a packet traversal runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PacketIsa {
    /// The compilation target's baseline (SSE2 on x86-64): 4-wide vectors.
    Portable,
    /// AVX2 (x86-64): 8-wide vectors.
    Avx2,
}

impl PacketIsa {
    /// The best this CPU has, or [`PacketIsa::Portable`] when the environment variable
    /// `GCLS_SIMD` is `portable` (to measure the fallback); read once.
    pub fn detect() -> PacketIsa {
        static ISA: std::sync::OnceLock<PacketIsa> = std::sync::OnceLock::new();
        *ISA.get_or_init(|| {
            if std::env::var("GCLS_SIMD").is_ok_and(|v| v == "portable") {
                return PacketIsa::Portable;
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                return PacketIsa::Avx2;
            }
            PacketIsa::Portable
        })
    }
}

/// Per-lane results of a packet traversal.
#[derive(Clone, Copy, Debug)]
pub struct PacketHits {
    /// Lanes with a hit: bit `l` for lane `l`.
    pub found: u32,
    /// Ray parameters of the hits (mm for unit directions).
    pub t: [f32; PACKET_LANES],
    /// Barycentric weights of vertex 1.
    pub u: [f32; PACKET_LANES],
    /// Barycentric weights of vertex 2.
    pub v: [f32; PACKET_LANES],
    /// Leaf-order triangle indices of the hits.
    pub leaf: [u32; PACKET_LANES],
}

impl PacketHits {
    /// Lane `l`'s hit, as [`Bvh::intersect`] returns it.
    pub fn hit(&self, bvh: &Bvh, l: usize) -> Option<Hit> {
        (self.found >> l & 1 == 1).then(|| Hit {
            t: self.t[l],
            u: self.u[l],
            v: self.v[l],
            triangle: bvh.triangles[self.leaf[l] as usize].index(),
            leaf: self.leaf[l],
        })
    }
}

type Lanes = [f32; PACKET_LANES];

/// `a < b ? a : b`, `a > b ? a : b`: single instructions (no NaN ever enters the slab test).
#[inline(always)]
fn lmin(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}
#[inline(always)]
fn lmax(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// The packet's per-ray slab constants, as [`SlabRay`] lane by lane.
struct PacketSlab {
    origin: [Lanes; 3],
    inv_dir: [Lanes; 3],
    /// Some lane's direction has a component treated as zero (the branch is the same for
    /// the whole packet, so the common case runs without the parallel-axis selects).
    any_parallel: bool,
    parallel: [[bool; PACKET_LANES]; 3],
    /// `parallel` as all-ones / all-zeros f32 bit patterns (the AVX2 kernel's blend masks).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    parallel_bits: [Lanes; 3],
}

impl PacketSlab {
    #[inline(always)]
    fn new(r: &RayPacket) -> PacketSlab {
        let mut inv_dir = [[1.0; PACKET_LANES]; 3];
        let mut parallel = [[false; PACKET_LANES]; 3];
        let mut any = false;
        for a in 0..3 {
            for l in 0..PACKET_LANES {
                let d = r.dir[a][l];
                let p = d.abs() < PARALLEL_EPSILON;
                parallel[a][l] = p;
                inv_dir[a][l] = if p { 1.0 } else { 1.0 / d };
                any |= p;
            }
        }
        let parallel_bits =
            parallel.map(|p| p.map(|b| f32::from_bits(if b { u32::MAX } else { 0 })));
        PacketSlab {
            origin: r.origin,
            inv_dir,
            any_parallel: any,
            parallel,
            parallel_bits,
        }
    }

    /// The slab test of [`SlabRay::entry`] for every lane: the mask of lanes whose ray enters
    /// `node`'s box, and their entry distances.
    #[inline(always)]
    fn entry(&self, node: &BvhNode, t_min: &Lanes, t_best: &Lanes) -> (u32, Lanes) {
        let mut enter = [f32::NEG_INFINITY; PACKET_LANES];
        let mut exit = [f32::INFINITY; PACKET_LANES];
        let mut outside = [false; PACKET_LANES];
        for a in 0..3 {
            let (lo, hi) = (node.min[a], node.max[a]);
            for l in 0..PACKET_LANES {
                let o = self.origin[a][l];
                let t1 = (lo - o) * self.inv_dir[a][l];
                let t2 = (hi - o) * self.inv_dir[a][l];
                if self.any_parallel {
                    // A parallel axis rejects the box if the origin is outside its slab and
                    // constrains nothing otherwise.
                    let par = self.parallel[a][l];
                    outside[l] |= par & ((o < lo) | (o > hi));
                    let (mn, mx) = if par {
                        (f32::NEG_INFINITY, f32::INFINITY)
                    } else {
                        (lmin(t1, t2), lmax(t1, t2))
                    };
                    enter[l] = lmax(enter[l], mn);
                    exit[l] = lmin(exit[l], mx);
                } else {
                    enter[l] = lmax(enter[l], lmin(t1, t2));
                    exit[l] = lmin(exit[l], lmax(t1, t2));
                }
            }
        }
        let mut tnear = [0.0; PACKET_LANES];
        let mut mask = 0u32;
        for l in 0..PACKET_LANES {
            let near = lmax(enter[l], t_min[l]);
            let limit = lmin(exit[l], t_best[l]);
            tnear[l] = near;
            let hit = !outside[l] && near <= limit + limit.abs() * SLAB_SLACK;
            mask |= (hit as u32) << l;
        }
        (mask, tnear)
    }
}

/// Möller–Trumbore of [`BvhTriangle::intersect_upto`] for every lane, the same operations in
/// the same order: the mask of lanes that hit with `t` in `(t_min, t_best)` (or
/// `(t_min, t_best]` where `tie`), and their `(t, u, v)`.
#[inline(always)]
fn intersect_lanes(
    tri: &BvhTriangle,
    r: &RayPacket,
    t_best: &Lanes,
    tie: u32,
) -> (u32, Lanes, Lanes, Lanes) {
    let (v0, e1, e2) = (tri.v0, tri.e1, tri.e2);
    let (mut ts, mut us, mut vs) = ([0.0; 8], [0.0; 8], [0.0; 8]);
    let mut mask = 0u32;
    for l in 0..PACKET_LANES {
        let (dx, dy, dz) = (r.dir[0][l], r.dir[1][l], r.dir[2][l]);
        // p = dir × e2, det = e1 · p
        let px = dy * e2[2] - e2[1] * dz;
        let py = dz * e2[0] - e2[2] * dx;
        let pz = dx * e2[1] - e2[0] * dy;
        let det = (e1[0] * px) + (e1[1] * py) + (e1[2] * pz);
        let inv_det = 1.0 / det;
        // s = origin - v0, u = s · p / det
        let sx = r.origin[0][l] - v0[0];
        let sy = r.origin[1][l] - v0[1];
        let sz = r.origin[2][l] - v0[2];
        let u = ((sx * px) + (sy * py) + (sz * pz)) * inv_det;
        // q = s × e1, v = dir · q / det, t = e2 · q / det
        let qx = sy * e1[2] - e1[1] * sz;
        let qy = sz * e1[0] - e1[2] * sx;
        let qz = sx * e1[1] - e1[0] * sy;
        let v = ((dx * qx) + (dy * qy) + (dz * qz)) * inv_det;
        let t = ((e2[0] * qx) + (e2[1] * qy) + (e2[2] * qz)) * inv_det;
        let tie_l = tie >> l & 1 == 1;
        let ok = !(det.abs() < DET_EPSILON)
            && (0.0..=1.0).contains(&u)
            && !(v < 0.0 || u + v > 1.0)
            && t > r.t_min[l]
            && (t < t_best[l] || (tie_l && t == t_best[l]));
        mask |= (ok as u32) << l;
        ts[l] = t;
        us[l] = u;
        vs[l] = v;
    }
    (mask, ts, us, vs)
}

/// The two lane kernels of the packet traversal, per instruction set.
trait PacketKernels {
    /// [`PacketSlab::entry`].
    ///
    /// # Safety
    /// The CPU must have the kernels' instruction set.
    unsafe fn entry(
        slab: &PacketSlab,
        node: &BvhNode,
        t_min: &Lanes,
        t_best: &Lanes,
    ) -> (u32, Lanes);
    /// [`intersect_lanes`].
    ///
    /// # Safety
    /// The CPU must have the kernels' instruction set.
    unsafe fn intersect(
        tri: &BvhTriangle,
        r: &RayPacket,
        t_best: &Lanes,
        tie: u32,
    ) -> (u32, Lanes, Lanes, Lanes);
}

/// Plain lane loops, vectorised by the compiler for the target's baseline.
struct PortableKernels;

impl PacketKernels for PortableKernels {
    #[inline(always)]
    unsafe fn entry(
        slab: &PacketSlab,
        node: &BvhNode,
        t_min: &Lanes,
        t_best: &Lanes,
    ) -> (u32, Lanes) {
        slab.entry(node, t_min, t_best)
    }
    #[inline(always)]
    unsafe fn intersect(
        tri: &BvhTriangle,
        r: &RayPacket,
        t_best: &Lanes,
        tie: u32,
    ) -> (u32, Lanes, Lanes, Lanes) {
        intersect_lanes(tri, r, t_best, tie)
    }
}

/// The same kernels in AVX2 intrinsics: one 8-wide register per lane array, the same
/// operations in the same order (multiplies and adds apart, as in the scalar code).
#[cfg(target_arch = "x86_64")]
struct Avx2Kernels;

#[cfg(target_arch = "x86_64")]
impl PacketKernels for Avx2Kernels {
    #[inline(always)]
    unsafe fn entry(
        slab: &PacketSlab,
        node: &BvhNode,
        t_min: &Lanes,
        t_best: &Lanes,
    ) -> (u32, Lanes) {
        // SAFETY: the caller guarantees AVX2 (the trait's contract); the loads read whole `Lanes` arrays.
        unsafe {
            use std::arch::x86_64::*;
            let mut enter = _mm256_set1_ps(f32::NEG_INFINITY);
            let mut exit = _mm256_set1_ps(f32::INFINITY);
            let mut outside = _mm256_setzero_ps();
            for a in 0..3 {
                let lo = _mm256_set1_ps(node.min[a]);
                let hi = _mm256_set1_ps(node.max[a]);
                let o = _mm256_loadu_ps(slab.origin[a].as_ptr());
                let inv = _mm256_loadu_ps(slab.inv_dir[a].as_ptr());
                let t1 = _mm256_mul_ps(_mm256_sub_ps(lo, o), inv);
                let t2 = _mm256_mul_ps(_mm256_sub_ps(hi, o), inv);
                let mut mn = _mm256_min_ps(t1, t2);
                let mut mx = _mm256_max_ps(t1, t2);
                if slab.any_parallel {
                    let par = _mm256_loadu_ps(slab.parallel_bits[a].as_ptr());
                    let out = _mm256_or_ps(
                        _mm256_cmp_ps::<_CMP_LT_OQ>(o, lo),
                        _mm256_cmp_ps::<_CMP_GT_OQ>(o, hi),
                    );
                    outside = _mm256_or_ps(outside, _mm256_and_ps(par, out));
                    mn = _mm256_blendv_ps(mn, _mm256_set1_ps(f32::NEG_INFINITY), par);
                    mx = _mm256_blendv_ps(mx, _mm256_set1_ps(f32::INFINITY), par);
                }
                enter = _mm256_max_ps(enter, mn);
                exit = _mm256_min_ps(exit, mx);
            }
            let near = _mm256_max_ps(enter, _mm256_loadu_ps(t_min.as_ptr()));
            let limit = _mm256_min_ps(exit, _mm256_loadu_ps(t_best.as_ptr()));
            let abs_limit = _mm256_andnot_ps(_mm256_set1_ps(-0.0), limit);
            let bound = _mm256_add_ps(limit, _mm256_mul_ps(abs_limit, _mm256_set1_ps(SLAB_SLACK)));
            let hit = _mm256_andnot_ps(outside, _mm256_cmp_ps::<_CMP_LE_OQ>(near, bound));
            let mut tnear = [0.0; PACKET_LANES];
            _mm256_storeu_ps(tnear.as_mut_ptr(), near);
            (_mm256_movemask_ps(hit) as u32, tnear)
        }
    }

    #[inline(always)]
    unsafe fn intersect(
        tri: &BvhTriangle,
        r: &RayPacket,
        t_best: &Lanes,
        tie: u32,
    ) -> (u32, Lanes, Lanes, Lanes) {
        // SAFETY: the caller guarantees AVX2 (the trait's contract); the loads and stores touch whole `Lanes` arrays.
        unsafe {
            use std::arch::x86_64::*;
            let ld = |x: &Lanes| _mm256_loadu_ps(x.as_ptr());
            let s1 = |x: f32| _mm256_set1_ps(x);
            let (mul, sub, add) = (
                |a, b| _mm256_mul_ps(a, b),
                |a, b| _mm256_sub_ps(a, b),
                |a, b| _mm256_add_ps(a, b),
            );
            let (dx, dy, dz) = (ld(&r.dir[0]), ld(&r.dir[1]), ld(&r.dir[2]));
            let (e1x, e1y, e1z) = (s1(tri.e1[0]), s1(tri.e1[1]), s1(tri.e1[2]));
            let (e2x, e2y, e2z) = (s1(tri.e2[0]), s1(tri.e2[1]), s1(tri.e2[2]));
            // p = dir × e2, det = e1 · p
            let px = sub(mul(dy, e2z), mul(e2y, dz));
            let py = sub(mul(dz, e2x), mul(e2z, dx));
            let pz = sub(mul(dx, e2y), mul(e2x, dy));
            let det = add(add(mul(e1x, px), mul(e1y, py)), mul(e1z, pz));
            let inv_det = _mm256_div_ps(s1(1.0), det);
            // s = origin - v0, u = s · p / det
            let sx = sub(ld(&r.origin[0]), s1(tri.v0[0]));
            let sy = sub(ld(&r.origin[1]), s1(tri.v0[1]));
            let sz = sub(ld(&r.origin[2]), s1(tri.v0[2]));
            let u = mul(add(add(mul(sx, px), mul(sy, py)), mul(sz, pz)), inv_det);
            // q = s × e1, v = dir · q / det, t = e2 · q / det
            let qx = sub(mul(sy, e1z), mul(e1y, sz));
            let qy = sub(mul(sz, e1x), mul(e1z, sx));
            let qz = sub(mul(sx, e1y), mul(e1x, sy));
            let v = mul(add(add(mul(dx, qx), mul(dy, qy)), mul(dz, qz)), inv_det);
            let t = mul(add(add(mul(e2x, qx), mul(e2y, qy)), mul(e2z, qz)), inv_det);
            let abs_det = _mm256_andnot_ps(s1(-0.0), det);
            let tb = ld(t_best);
            let ok = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_NLT_UQ>(abs_det, s1(DET_EPSILON)),
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GE_OQ>(u, s1(0.0)),
                        _mm256_cmp_ps::<_CMP_LE_OQ>(u, s1(1.0)),
                    ),
                ),
                _mm256_and_ps(
                    _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_NLT_UQ>(v, s1(0.0)),
                        _mm256_cmp_ps::<_CMP_NGT_UQ>(add(u, v), s1(1.0)),
                    ),
                    _mm256_cmp_ps::<_CMP_GT_OQ>(t, ld(&r.t_min)),
                ),
            );
            let below = _mm256_cmp_ps::<_CMP_LT_OQ>(t, tb);
            let tied = _mm256_cmp_ps::<_CMP_EQ_OQ>(t, tb);
            let mask = _mm256_movemask_ps(ok) as u32
                & (_mm256_movemask_ps(below) as u32 | (tie & _mm256_movemask_ps(tied) as u32));
            let (mut ts, mut us, mut vs) = ([0.0; 8], [0.0; 8], [0.0; 8]);
            _mm256_storeu_ps(ts.as_mut_ptr(), t);
            _mm256_storeu_ps(us.as_mut_ptr(), u);
            _mm256_storeu_ps(vs.as_mut_ptr(), v);
            (mask, ts, us, vs)
        }
    }
}

impl Bvh {
    /// [`Bvh::intersect`] for every active lane of `rays` at once, on the best instruction set
    /// of this CPU ([`PacketIsa::detect`]).
    pub fn intersect_packet(&self, rays: &RayPacket) -> PacketHits {
        self.trace_packet_on(PacketIsa::detect(), rays, false)
    }

    /// [`Bvh::occluded`] for every active lane of `rays`: bit `l` set if lane `l`'s ray hits.
    pub fn occluded_packet(&self, rays: &RayPacket) -> u32 {
        self.trace_packet_on(PacketIsa::detect(), rays, true).found
    }

    /// The packet traversal on instruction set `isa` (which this CPU must have; [`PacketIsa::
    /// Portable`] always runs): closest hits, or with `any_hit` the lanes that hit anything
    /// (their `t`, `u`, `v` and `leaf` are those of the first hit found).
    pub fn trace_packet_on(&self, isa: PacketIsa, rays: &RayPacket, any_hit: bool) -> PacketHits {
        match isa {
            #[cfg(target_arch = "x86_64")]
            PacketIsa::Avx2 => {
                assert!(
                    std::arch::is_x86_feature_detected!("avx2"),
                    "this CPU has no AVX2"
                );
                // SAFETY: the CPU has AVX2 (checked above).
                unsafe { trace_packet_avx2(self, rays, any_hit) }
            }
            // SAFETY: the portable kernels run on any CPU.
            _ => unsafe { trace_packet::<PortableKernels>(self, rays, any_hit) },
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn trace_packet_avx2(bvh: &Bvh, rays: &RayPacket, any_hit: bool) -> PacketHits {
    // SAFETY: this function's target features are the ones `Avx2Kernels` needs.
    unsafe { trace_packet::<Avx2Kernels>(bvh, rays, any_hit) }
}

/// The packet traversal: depth first from the root, one stack of (node, lane mask). At an
/// interior node both children's boxes are tested against every lane still in the node's
/// mask; the packet goes on with the child that most lanes entering both enter first (left on
/// a draw), and pushes the other with its lanes. Leaves test their triangles against the
/// lanes in the mask. With `any_hit`, lanes that hit leave the packet.
///
/// # Safety
/// The CPU must have the instruction set of `K`.
#[inline(always)]
unsafe fn trace_packet<K: PacketKernels>(bvh: &Bvh, rays: &RayPacket, any_hit: bool) -> PacketHits {
    // SAFETY: the caller guarantees the instruction set of `K`, the one condition of its kernels.
    unsafe {
        let mut out = PacketHits {
            found: 0,
            t: rays.t_max,
            u: [0.0; PACKET_LANES],
            v: [0.0; PACKET_LANES],
            leaf: [0; PACKET_LANES],
        };
        if bvh.nodes.is_empty() || rays.active == 0 {
            return out;
        }
        let slab = PacketSlab::new(rays);
        let (root_mask, _) = K::entry(&slab, &bvh.nodes[0], &rays.t_min, &out.t);
        let mut mask = root_mask & rays.active;
        if mask == 0 {
            return out;
        }
        let mut stack = [(0u32, 0u32); STACK_SIZE];
        let mut sp = 0usize;
        let mut node = 0usize;
        loop {
            let n = &bvh.nodes[node];
            if n.count > 0 {
                for i in n.left_first..n.left_first + n.count {
                    let tri = &bvh.triangles[i as usize];
                    let mut tie = 0u32;
                    for l in 0..PACKET_LANES {
                        tie |= ((i < out.leaf[l]) as u32) << l;
                    }
                    let (hit, t, u, v) = K::intersect(tri, rays, &out.t, tie & out.found);
                    let hit = hit & mask;
                    if hit != 0 {
                        for l in 0..PACKET_LANES {
                            if hit >> l & 1 == 1 {
                                out.t[l] = t[l];
                                out.u[l] = u[l];
                                out.v[l] = v[l];
                                out.leaf[l] = i;
                            }
                        }
                        out.found |= hit;
                        if any_hit {
                            mask &= !hit;
                            if mask == 0 {
                                break;
                            }
                        }
                    }
                }
            } else {
                let left = n.left_first as usize;
                let (ml, tl) = K::entry(&slab, &bvh.nodes[left], &rays.t_min, &out.t);
                let (mr, tr) = K::entry(&slab, &bvh.nodes[left + 1], &rays.t_min, &out.t);
                let (ml, mr) = (ml & mask, mr & mask);
                if ml != 0 && mr != 0 {
                    let both = ml & mr;
                    let mut left_first = 0u32;
                    for l in 0..PACKET_LANES {
                        left_first |= ((tl[l] <= tr[l]) as u32) << l;
                    }
                    let left_near = 2 * (left_first & both).count_ones() >= both.count_ones();
                    let (near, m_near, far, m_far) = if left_near {
                        (left, ml, left + 1, mr)
                    } else {
                        (left + 1, mr, left, ml)
                    };
                    stack[sp] = (far as u32, m_far);
                    sp += 1;
                    node = near;
                    mask = m_near;
                    continue;
                } else if ml != 0 {
                    node = left;
                    mask = ml;
                    continue;
                } else if mr != 0 {
                    node = left + 1;
                    mask = mr;
                    continue;
                }
            }
            // Pop the next node that still has lanes (with `any_hit`, lanes that hit are done).
            let done = if any_hit { out.found } else { 0 };
            loop {
                if sp == 0 {
                    return out;
                }
                sp -= 1;
                let (next, m) = stack[sp];
                mask = m & !done;
                if mask != 0 {
                    node = next as usize;
                    break;
                }
            }
        }
    }
}
