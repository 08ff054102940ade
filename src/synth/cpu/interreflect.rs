//! CPU twin of shaders/interreflect.wgsl: one-bounce interreflection (`[material]
//! interreflection`). For the pixel-centre surface point X of every camera pixel of a band
//! (its truth: position, camera-facing normal, albedo), `samples` cosine-weighted rays over the
//! hemisphere of the normal are traced through the BVH ([`Bvh::intersect`], the shader's
//! traversal); a hit Y in front of the projector, facing it and not shadowed keeps its
//! projector coordinates and the weight `ρ_X·ρ_Y·cos θ_p(Y)·(d_ref/d_Y)² / samples` (ρ_Y the
//! albedo of Y's mesh times its albedo texture at Y, [`texture_factor`]). Per frame the shading adds `Σ w·(b + (1 − b)·P(u, v)^γ)` of white
//! ([`crate::synth::cpu::shade::add_bounces`]). The sample sequence, frame and operations are
//! the shader's; pixels in parallel.

use glam::{Vec2, Vec3, Vec4};
use rayon::prelude::*;

use crate::bvh::Bvh;
use crate::scene::Textures;
use crate::synth::cpu::raycast::texture_factor;
use crate::synth::cpu::sensor::{cos_sin_quadrant, pcg};
use crate::synth::params::{InterreflectParams, MASK_HIT};

fn v3(a: [f32; 4]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// Uniform in (0, 1) from the top 24 bits of `h` (the shader's `unit`).
#[inline(always)]
fn unit(h: u32) -> f32 {
    ((h >> 8) as f32 + 0.5) * (1.0 / 16777216.0)
}

/// The bounce sample of ray `(o, d)`: `(u px, v px, weight, 0)`, zero where nothing lit is
/// hit (the shader's `bounce`).
#[expect(
    clippy::too_many_arguments,
    reason = "the shader's inputs: parameters, mesh, albedo and textures, the ray, X's albedo"
)]
fn bounce(
    p: &InterreflectParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&Textures>,
    samples: u32,
    o: Vec3,
    d: Vec3,
    albedo_x: f32,
) -> Vec4 {
    let Some(hit) = bvh.intersect(o, d, 0.0, 3.0e38) else {
        return Vec4::ZERO;
    };
    let tr = &bvh.triangles[hit.leaf as usize];
    let y = o + d * hit.t;
    let mut normal = v3(tr.e1).cross(v3(tr.e2)).normalize();
    if normal.dot(d) > 0.0 {
        normal = -normal;
    }
    let pr = &p.projector;
    let rel = y - v3(pr.origin);
    let lens = Vec3::new(
        rel.dot(v3(pr.axis_x)),
        rel.dot(v3(pr.axis_y)),
        rel.dot(v3(pr.axis_z)),
    );
    if lens.z <= 0.0 {
        return Vec4::ZERO;
    }
    let uv = pr.distort(Vec2::new(lens.x, lens.y) / lens.z)
        * Vec2::new(pr.intrinsics[0], pr.intrinsics[1])
        + Vec2::new(pr.intrinsics[2], pr.intrinsics[3]);
    let to_light = -rel;
    let dist = to_light.length();
    let l = to_light / dist;
    let cos_p = normal.dot(l);
    if cos_p <= 0.0 {
        return Vec4::ZERO;
    }
    let eps = p.shadow_eps_mm;
    if bvh.occluded(y + normal * eps, l, 0.0, dist - eps) {
        return Vec4::ZERO;
    }
    let mut albedo_y = albedo[tr.v0[3].to_bits() as usize];
    if let Some(tex) = textures {
        albedo_y *= texture_factor(tex, tr.v0[3].to_bits(), y, tr);
    }
    let fall = p.ref_dist_mm / dist;
    let w = albedo_x * albedo_y * cos_p * fall * fall / samples as f32;
    Vec4::new(uv.x, uv.y, w, 0.0)
}

/// The bounce samples of the band whose truth vectors (3 a pixel, as the geometry pass writes
/// them) are `truth`: `samples` per pixel, `(u px, v px, weight, 0)`. `albedo`: one value per
/// original triangle; `textures`: the scene's albedo textures, if any.
pub fn interreflect(
    p: &InterreflectParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&Textures>,
    samples: u32,
    truth: &[Vec4],
) -> Vec<Vec4> {
    let n = samples as usize;
    let pixels = truth.len() / 3;
    let mut out = vec![Vec4::ZERO; pixels * n];
    out.par_chunks_mut(n).enumerate().for_each(|(i, out)| {
        let t0 = truth[3 * i];
        if t0.w.to_bits() & MASK_HIT == 0 {
            return;
        }
        let nrm = truth[3 * i + 1].truncate();
        let albedo_x = truth[3 * i + 2].z;
        let o = t0.truncate() + nrm * p.shadow_eps_mm;
        // An orthonormal frame (t, b, n) (Duff et al. 2017).
        let sign = if nrm.z >= 0.0 { 1.0f32 } else { -1.0 };
        let a = -1.0 / (sign + nrm.z);
        let bb = nrm.x * nrm.y * a;
        let tx = Vec3::new(1.0 + sign * nrm.x * nrm.x * a, sign * bb, -sign * nrm.x);
        let ty = Vec3::new(bb, sign + nrm.y * nrm.y * a, -nrm.y);
        let w = p.width as usize;
        let pixel = (p.row0 + (i / w) as u32) * p.width + (i % w) as u32;
        for (k, o_k) in out.iter_mut().enumerate() {
            let h1 = pcg(pixel ^ pcg(k as u32 + 0x9e37_79b9));
            let h2 = pcg(h1);
            let s = (k as f32 + unit(h1)) / samples as f32;
            let r = s.sqrt();
            let (c, sn) = cos_sin_quadrant(h2);
            let lz = (1.0 - s).max(0.0).sqrt();
            let d = (tx * (r * c) + ty * (r * sn) + nrm * lz).normalize();
            *o_k = bounce(p, bvh, albedo, textures, samples, o, d, albedo_x);
        }
    });
    out
}
