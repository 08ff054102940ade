#import bvh
// Shared by shaders/raycast.wgsl and shaders/interreflect.wgsl (`#import bvh_trace`,
// which imports shaders/shared/bvh.wgsl): the ray-triangle test and the closest-hit / any-hit
// traversal of `Bvh::intersect` and `Bvh::occluded`. A kernel that imports it declares
// `params` with the BVH's root node as `params.root`.

struct Hit {
    t: f32,
    tri: u32,          // leaf-order index
    found: bool,
    cross: vec3<f32>,  // cross(e1, e2) of the triangle hit (its normal, unnormalised)
    original: u32,     // original triangle index (bits of v0.w)
};

// Möller–Trumbore, no culling: t in (t_min, t_max), or in (t_min, t_max] when `tie`, or -1
// (the tests of `BvhTriangle::intersect_upto`, combined without branches).
fn hit_tri(tr: Tri, o: vec3<f32>, d: vec3<f32>, t_min: f32, t_max: f32, tie: bool) -> f32 {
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
    let ok = !(abs(det) < DET_EPS) && !(u < 0.0 || u > 1.0) && !(v < 0.0 || u + v > 1.0)
        && t > t_min && (t < t_max || (tie && t == t_max));
    return select(-1.0, t, ok);
}

// Closest hit (any_hit = false) or first hit (any_hit = true) in (t_min, t_max). The visit
// order of `Bvh::intersect` / `Bvh::occluded` (near child first, ties to the left, the far
// one pushed and visited, without a new box test, when popped), arranged as while-while
// (Aila & Laine 2009): the inner loop descends interior nodes until every lane holds a leaf (or
// is done), so leaves are tested by all lanes together. A child's node is loaded once, when its
// box is tested; the stack keeps its (left_first, count), so a pop loads nothing. On lavapipe
// both sides of every branch run, so a pop that reloaded the node would cost two texel fetches
// per iteration (docs/benchmarks.md, "BVH traversal on lavapipe").
fn trace(o: vec3<f32>, d: vec3<f32>, t_min: f32, t_max: f32, any_hit: bool) -> Hit {
    var best = Hit(t_max, 0u, false, vec3<f32>(0.0), 0u);
    let r = make_ray(o, d);
    var sp = 0u;
    let root = params.root;
    if (hit_box(root, r, t_min, best.t) < 0.0) {
        return best;
    }
    // The current node as (left_first, count): a node's box is tested when its parent is
    // visited, so the traversal never needs it again, and the stack holds these two words
    // packed (`pack_link`), which makes a pop free of texel fetches.
    var lf = left_first(root);
    var cnt = count(root);
    loop {
        // Interior nodes: down to a leaf, or done.
        var done = false;
        while (cnt == 0u) {
            let a = lf;
            let na = node(a);
            let nb = node(a + 1u);
            let ta = hit_box(na, r, t_min, best.t);
            let tb = hit_box(nb, r, t_min, best.t);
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
        // A leaf.
        let end = lf + cnt;
        for (var i = lf; i < end; i++) {
            let tr = tri(i);
            // Exact ties go to the lower leaf index (as in `Bvh::intersect`), whatever the
            // visit order: the CPU twin's packet traversal visits in another order.
            let t = hit_tri(tr, o, d, t_min, best.t, best.found && i < best.tri);
            if (t >= 0.0) {
                best = Hit(t, i, true, cross(tr.e1.xyz, tr.e2.xyz), bitcast<u32>(tr.v0.w));
                if (any_hit) {
                    return best;
                }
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
    return best;
}
