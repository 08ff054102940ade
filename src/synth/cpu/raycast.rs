//! CPU twin of shaders/raycast.wgsl: the same lens model, BVH traversal ([`Bvh::intersect`] and
//! [`Bvh::occluded`] follow the shader's order step by step), shadow ray and weights, pixels
//! in parallel.

use glam::{Vec2, Vec3, Vec4};
use rayon::prelude::*;

use crate::bvh::Bvh;
use crate::synth::params::{
    DeviceParams, RaycastParams, MASK_HIT, MASK_IN_FRAME, MASK_IN_FRONT, MASK_VISIBLE,
};

/// One camera sample's geometry, as the shader's `Sample`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// Projector coordinates (px).
    pub uv: Vec2,
    /// Direct weight: albedo · cos θ_projector · (d_ref / d)², 0 when unlit.
    pub direct: f32,
    /// Ambient weight: the albedo, 0 without a hit.
    pub ambient: f32,
    /// Hit point (mm).
    pub position: Vec3,
    /// Geometric normal facing the camera.
    pub normal: Vec3,
    /// Ray parameter of the hit (mm).
    pub t: f32,
    /// Mask bits: hit, visible from the projector, inside the projector frame.
    pub mask: u32,
}

fn distort(d: &DeviceParams, p: Vec2) -> Vec2 {
    let (x, y) = (p.x, p.y);
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (d.dist0[0] + r2 * (d.dist0[1] + r2 * d.dist0[2]));
    let (p1, p2) = (d.dist0[3], d.dist1[0]);
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    Vec2::new(xd, yd)
}

fn undistort(d: &DeviceParams, q: Vec2) -> Vec2 {
    let mut p = q;
    if d.dist0 == [0.0; 4] && d.dist1[0] == 0.0 {
        return p;
    }
    let (p1, p2) = (d.dist0[3], d.dist1[0]);
    for _ in 0..crate::rig::UNDISTORT_ITERATIONS {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (d.dist0[0] + r2 * (d.dist0[1] + r2 * d.dist0[2]));
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        p = Vec2::new((q.x - dx) / radial, (q.y - dy) / radial);
    }
    p
}

fn v3(a: [f32; 4]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// The texture factor of original triangle `ti` at hit point `p` (the shader's
/// `texture_factor`): barycentric uv, repeat, nearest texel, 1 when untextured.
fn texture_factor(
    tex: &crate::scene::Textures,
    ti: u32,
    p: Vec3,
    tr: &crate::bvh::BvhTriangle,
) -> f32 {
    let a = tex.data[2 * ti as usize];
    let b = tex.data[2 * ti as usize + 1];
    let offset = b[2].to_bits();
    if offset == u32::MAX {
        return 1.0;
    }
    let wh = b[3].to_bits();
    let (w, h) = (wh & 0xffff, wh >> 16);
    let (e1, e2) = (v3(tr.e1), v3(tr.e2));
    let q = p - v3(tr.v0);
    let (d00, d01, d11) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let (d20, d21) = (q.dot(e1), q.dot(e2));
    let denom = d00 * d11 - d01 * d01;
    let b1 = (d11 * d20 - d01 * d21) / denom;
    let b2 = (d00 * d21 - d01 * d20) / denom;
    let u = a[0] + b1 * (a[2] - a[0]) + b2 * (b[0] - a[0]);
    let v = a[1] + b1 * (a[3] - a[1]) + b2 * (b[1] - a[1]);
    let (fu, fv) = (u - u.floor(), v - v.floor());
    let tx = ((fu * w as f32) as u32).min(w - 1);
    let ty = (((1.0 - fv) * h as f32) as u32).min(h - 1);
    let k = offset + ty * w + tx;
    tex.data[(tex.texel_base + k / 4) as usize][(k % 4) as usize]
}

/// The geometry of the camera sample at continuous pixel `px`.
pub fn shade_sample(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
    px: Vec2,
) -> Sample {
    let mut s = Sample::default();
    let cam = &params.camera;
    let focal = Vec2::new(cam.intrinsics[0], cam.intrinsics[1]);
    let centre = Vec2::new(cam.intrinsics[2], cam.intrinsics[3]);
    let n = undistort(cam, (px - centre) / focal);
    let dir = (v3(cam.axis_x) * n.x + v3(cam.axis_y) * n.y + v3(cam.axis_z)).normalize();
    let o = v3(cam.origin);
    let Some(hit) = bvh.intersect(o, dir, 0.0, 3.0e38) else {
        return s;
    };
    let tr = &bvh.triangles[hit.leaf as usize];
    let p = o + dir * hit.t;
    let mut normal = v3(tr.e1).cross(v3(tr.e2)).normalize();
    if normal.dot(dir) > 0.0 {
        normal = -normal;
    }
    let mut a = albedo[tr.v0[3].to_bits() as usize];
    if let Some(tex) = textures {
        a *= texture_factor(tex, tr.v0[3].to_bits(), p, tr);
    }
    s.position = p;
    s.normal = normal;
    s.t = hit.t;
    s.ambient = a;
    s.mask = MASK_HIT;

    let pr = &params.projector;
    let rel = p - v3(pr.origin);
    let lens = Vec3::new(
        rel.dot(v3(pr.axis_x)),
        rel.dot(v3(pr.axis_y)),
        rel.dot(v3(pr.axis_z)),
    );
    if lens.z <= 0.0 {
        return s;
    }
    s.mask |= MASK_IN_FRONT;
    let uv = distort(pr, Vec2::new(lens.x, lens.y) / lens.z)
        * Vec2::new(pr.intrinsics[0], pr.intrinsics[1])
        + Vec2::new(pr.intrinsics[2], pr.intrinsics[3]);
    s.uv = uv;
    if uv.x >= 0.0 && uv.x < pr.dist1[1] && uv.y >= 0.0 && uv.y < pr.dist1[2] {
        s.mask |= MASK_IN_FRAME;
    }
    let to_light = -rel;
    let dist = to_light.length();
    let l = to_light / dist;
    let cos_p = normal.dot(l);
    if cos_p <= 0.0 {
        return s;
    }
    let origin = p + normal * params.shadow_eps_mm;
    if bvh.occluded(origin, l, 0.0, dist - params.shadow_eps_mm) {
        return s;
    }
    s.mask |= MASK_VISIBLE;
    let fall = params.ref_dist_mm / dist;
    s.direct = a * cos_p * fall * fall;
    s
}

fn truth_of(s: &Sample) -> [Vec4; 3] {
    [
        s.position.extend(f32::from_bits(s.mask)),
        s.normal.extend(s.t),
        Vec4::new(s.uv.x, s.uv.y, 0.0, 0.0),
    ]
}

/// Casts the band `params.row0 .. row0 + rows`: `ss²` samples per pixel as
/// `(u px, v px, direct, ambient)` and three truth vectors per pixel, as the shader writes them.
pub fn raycast_band(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
) -> (Vec<Vec4>, Vec<Vec4>) {
    let ss = params.ss as usize;
    let n = (params.width * params.rows) as usize;
    let mut samples = vec![Vec4::ZERO; n * ss * ss];
    let mut truth = vec![Vec4::ZERO; n * 3];
    let step = 1.0 / params.ss as f32;
    let odd = ss % 2 == 1;
    let centre_index = (ss * ss - 1) / 2;
    samples
        .par_chunks_mut(ss * ss)
        .zip(truth.par_chunks_mut(3))
        .enumerate()
        .for_each(|(i, (out, t))| {
            let x = (i as u32 % params.width) as f32;
            let y = (params.row0 + i as u32 / params.width) as f32;
            for j in 0..ss {
                for k in 0..ss {
                    let px = Vec2::new(x + (k as f32 + 0.5) * step, y + (j as f32 + 0.5) * step);
                    let s = shade_sample(params, bvh, albedo, textures, px);
                    let si = j * ss + k;
                    out[si] = Vec4::new(s.uv.x, s.uv.y, s.direct, s.ambient);
                    if odd && si == centre_index {
                        t.copy_from_slice(&truth_of(&s));
                    }
                }
            }
            if !odd {
                let s = shade_sample(params, bvh, albedo, textures, Vec2::new(x + 0.5, y + 0.5));
                t.copy_from_slice(&truth_of(&s));
            }
        });
    (samples, truth)
}
